# %% [markdown]
# # 04 · The paper: the calibrated model against every number Zhao (2018) reports
#
# The preset `zhao2018` is the paper's Tables 1–2, with the eddy currents of the rod and of the
# body's diffusing wall (`coil.eddy = diffusion`, the option set that predicts the held-out
# observations best), and the eight values the paper does not give fitted to its reported results
# (docs/calibration.md). This notebook puts it
# against the paper, with the functions `msidm reproduce` uses (`msidm_jax/reproduce.py`,
# `msidm_jax/calibrate/`):
#
# 1. every reported number beside the model's, in one table;
# 2. the trajectories of the paper's Figures 6 (10 Hz, 0.4–4 A) and 7 (20 and 120 Hz);
# 3. the step against the current;
# 4. the frequency limit, and which mechanism sets it (each candidate switched off in turn);
# 5. the identifiability of the calibration: which of the fitted values the paper's four results
#    pin down.
#
# **Run time** (2 CPU cores): about 70 s at the small size (`MSIDM_SMALL=1`: 8 frequencies, the
# identifiability of 2 of the 8 fitted values, as the tests run it) and about 4 minutes at full
# size (28 frequencies, all 8 values with 9-point profiles). Figures go to `MSIDM_FIG_DIR` (default
# `notebooks/figures`).

# %% tags=["parameters"]
# Parameters: the only cell to change. MSIDM_SMALL=1 selects the small size (as the tests run it).
import os
from pathlib import Path

SMALL = os.environ.get("MSIDM_SMALL", "") not in ("", "0")
CYCLES = 3 if SMALL else 6              # drive cycles of the trajectories
SAMPLES = 2000 if SMALL else 300        # saved samples per cycle of the trajectories
CURRENTS = 8 if SMALL else 19           # peak currents of the step-against-current sweep
FREQUENCIES = 8 if SMALL else 28        # drive frequencies of the frequency scans, 10-200 Hz
PROFILED = 2 if SMALL else 8            # fitted values whose identifiability is computed
PROFILE_POINTS = 2 if SMALL else 9      # points of each profile (plus the optimum)
FIT_CYCLES = 4 if SMALL else 8          # drive cycles of the calibration's residuals
SWEEP_CYCLES = 4 if SMALL else 8        # drive cycles of the current sweep
CHUNK = 16 if SMALL else 0              # variants per compiled chunk of the sweep (0: automatic)
FIG_DIR = Path(os.environ.get("MSIDM_FIG_DIR") or (Path(__file__).resolve().parent / "figures"
                                                    if "__file__" in globals() else "figures"))

# %%
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64 physics: the entry point switches it on
import msidm_jax as mj
from msidm_jax import plotting
from msidm_jax.calibrate.fit import FitResult, identifiability, max_working_frequency
from msidm_jax.calibrate.problem import current_values
from msidm_jax.calibrate.report import plot_identifiability
from msidm_jax.calibrate.run import mechanism_summary, paper_problem
from msidm_jax.reproduce import PAPER, mechanism_verdict

FIG_DIR.mkdir(parents=True, exist_ok=True)
T_START = time.perf_counter()
design = mj.preset("zhao2018")
simulate = jax.jit(mj.simulate, static_argnums=1, static_argnames=("samples_per_cycle",))


def trajectory(current, frequency):
    d = mj.objectives.as_arrays(mj.set_params(design, **{"drive.current_max": current, "drive.frequency": frequency}))
    return jax.tree.map(np.asarray, simulate(d, CYCLES, samples_per_cycle=SAMPLES))


# %% [markdown]
# ## Step against current (10 Hz), the frequency scans and the mechanism
#
# The step over 0.4–4 A comes from the batch sweep engine. The frequency scans (4 A, 10–200 Hz,
# `calibrate.run.mechanism_summary`) run the design as calibrated, with an ideal current source
# (no amplifier lag; for `zhao2018`'s diffusing wall no eddy currents either), with no eddy currents
# alone, and with rigid bristles (no presliding dynamics in the friction): the
# mechanism whose removal keeps stick-slip alive is the one that ends it.

# %%
currents = np.linspace(PAPER["current_min"], PAPER["current_max"], CURRENTS)
source = (f'[sweep]\nname = "paper_currents"\npreset = "zhao2018"\ncycles = {SWEEP_CYCLES}\ntransient = 1\n'
          f'chunk = {CHUNK}\n[grid]\n"drive.current_max" = [{", ".join(repr(float(i)) for i in currents)}]\n')
ds, _ = mj.run_sweep(mj.sweep.parse_config(source, "paper_currents.toml"), FIG_DIR / "sweeps" / "paper_currents.nc",
                     progress=False, log=lambda m: None)
steps = ds.steady_step.values
_, slope, r2, _ = (float(x) for x in mj.objectives.linear_fit(jnp.asarray(currents), jnp.asarray(steps)))

freqs = np.geomspace(10.0, 200.0, FREQUENCIES)
mech, scans = mechanism_summary(design, frequencies=freqs, both=False, log=print)
scan, scan_ideal, scan_rigid = (scans[k] for k in ("as calibrated", "ideal current source",
                                                  "rigid bristles (no presliding dynamics)"))
f_max = max_working_frequency(scan)
verdict = mechanism_verdict(scan_ideal, scan_rigid, eddy=design.coil.eddy == "diffusion")
print(verdict)

# %% [markdown]
# ## Every reported number

# %%
traj = {(i, 10.0): trajectory(i, 10.0) for i in (0.4, 1.6, 3.2, 4.0)}
traj.update({(4.0, f): trajectory(4.0, f) for f in (20.0, 120.0)})
s_min, s_max = float(steps[0]), float(steps[-1])
preload_needed = float(np.max(scan["preload_needed"]))
rows = [
    ("step at 0.4 A, 10 Hz (minimum step)", "0.780 µm", f"{s_min * 1e6:.3f} µm", f"{(s_min - PAPER['step_min']) * 1e9:+.1f} nm"),
    ("step at 4 A, 10 Hz (maximum step)", "12.700 µm", f"{s_max * 1e6:.3f} µm", f"{(s_max - PAPER['step_max']) * 1e9:+.1f} nm"),
    ("mean absolute step error (the paper's own model: 52 nm)", "—",
     f"{0.5 * (abs(s_min - PAPER['step_min']) + abs(s_max - PAPER['step_max'])) * 1e9:.1f} nm", ""),
    ("step-size resolution (read as the step at 0.4 A)", "0.740 µm", f"{s_min * 1e6:.3f} µm",
     f"{(s_min - PAPER['resolution']) / PAPER['resolution']:+.1%}"),
    ("step grows with current over 0.4-4 A", "yes", "yes" if np.all(np.diff(steps) > 0) else "NO", ""),
    ("linearity ('nonlinear'; R² of a straight line)", "—", f"R² = {r2:.3f}", ""),
    ("clear stick-slip at 20 Hz (4 A)", "yes", "yes" if int(traj[(4.0, 20.0)].status) in (0, 3) else "NO", ""),
    ("maximum working frequency (stick-slip lost above; 4 A)", "120 Hz", f"{f_max:.0f} Hz",
     f"{(f_max - PAPER['f_max']) / PAPER['f_max']:+.1%}"),
    (f"preload needed to keep the rod on the counter mass ({float(design.mechanics.preload):.0f} N assumed)", "—",
     f"{preload_needed:.0f} N", "kept" if preload_needed <= float(design.mechanics.preload) else "LOST"),
]
width = max(len(r[0]) for r in rows)
print(f"{'quantity':<{width}}  {'paper':>10}  {'model':>12}  error")
for q, p, m, e in rows:
    print(f"{q:<{width}}  {p:>10}  {m:>12}  {e}")
print("\nWhat ends stick-slip:", verdict)
for k, v in mech.items():
    print(f"  {k}: {v}")

# %% [markdown]
# ## The paper's Figures 6 and 7: trajectories
#
# At 10 Hz every cycle ends at rest (the circles: the rest instants between which the steps are
# measured). At 120 Hz the paper saw a straight line (Fig. 7b); the model still makes clear steps
# there (staircase index about 1, departures of about 8 µm against the sensor's 120 nm): the
# prediction it misses (docs/calibration.md, "Held-out validation").

# %%
fig, axes = plotting.figure(2, 2, panel=(5.2, 3.6))
for ax, i in zip(axes.ravel(), (0.4, 1.6, 3.2, 4.0)):
    s = traj[(i, 10.0)]
    twin = plotting.trajectory(ax, s.t, s.slider_position, {"commanded current": s.current,
                                                            "coil current": s.coil_current},
                               rest_every=SAMPLES, own_legend=False)
    ax.set_title(f"{i:g} A, 10 Hz: step {float(s.steady_step) * 1e6:.3g} µm", loc="left")
plotting.figure_legend(fig, ax, twin)
fig.suptitle("Trajectories at 10 Hz (paper Fig. 6: 0.78 µm at 0.4 A, 12.7 µm at 4 A)")
plotting.savefig(fig, FIG_DIR / "04_trajectories_10Hz.png", close=False)

fig, axes = plotting.figure(1, 2, panel=(5.4, 3.9))
for ax, f in zip(axes, (20.0, 120.0)):
    s = traj[(4.0, f)]
    twin = plotting.trajectory(ax, s.t, s.slider_position, {"commanded current": s.current,
                                                            "coil current": s.coil_current},
                               rest_every=SAMPLES, own_legend=False)
    state = {0: "stick-slip", 3: "stick-slip, steps not settled", 4: "no stick-slip"}.get(int(s.status), "failed")
    ax.set_title(f"4 A, {f:g} Hz: {state}", loc="left")
plotting.figure_legend(fig, ax, twin)
fig.suptitle("Trajectories at 20 and 120 Hz (paper Fig. 7: clear steps at 20 Hz, a straight line at 120 Hz)")
plotting.savefig(fig, FIG_DIR / "04_trajectories_20_120Hz.png", close=False)

# %% [markdown]
# ## Step against current

# %%
fig, ax = plotting.figure()
ax.plot(currents, steps * 1e6, "o-", label="model (zhao2018, 10 Hz)")
ax.plot([PAPER["current_min"], PAPER["current_max"]], [PAPER["step_min"] * 1e6, PAPER["step_max"] * 1e6], "s",
        color="k", ms=7, mfc="none", label="paper (experiment)")
ax.set_xlabel(plotting.label("peak current", "A"))
ax.set_ylabel(plotting.label("step per cycle", "µm"))
ax.set_title(f"Step against current (mean slope {slope * 1e6:.2f} µm/A, R² of a line {r2:.2f})", loc="left")
ax.legend()
plotting.savefig(fig, FIG_DIR / "04_step_vs_current.png", close=False)

# %% [markdown]
# ## The frequency limit and its mechanism
#
# The stick margin (docs/calibration.md) is log10 of the slider's travel over the last tenth of a
# cycle against what counts as at rest: stick-slip holds below 0. Crosses: no stick-slip.

# %%
fig, (a1, a2, a3) = plotting.figure(1, 3, panel=(4.4, 3.8))
ideal_name = "ideal current source" + (", no eddy currents" if design.coil.eddy == "diffusion" else "")
curves = [(scan, "as calibrated", "o-"), (scan_ideal, ideal_name, "^--"), (scan_rigid, "rigid bristles", "s:")]
if "no eddy currents" in scans:
    curves.append((scans["no eddy currents"], "no eddy currents", "d-."))
for sc, name, style in curves:
    lost = sc["status"] == 4
    line, = a1.plot(sc["frequency"], sc["step"] * 1e6, style, ms=3.5, label=name)
    a1.plot(sc["frequency"][lost], sc["step"][lost] * 1e6, "x", color=line.get_color(), ms=7)
    a2.plot(sc["frequency"], np.abs(sc["speed"]) * 1e3, style, ms=3.5, label=name, color=line.get_color())
    a3.plot(sc["frequency"], sc["margin"], style, ms=3.5, label=name, color=line.get_color())
a3.axhline(0.0, color="k", lw=0.8, label="stick-slip lost above 0")
for a in (a1, a2, a3):
    a.axvline(PAPER["f_max"], color="k", ls=":", lw=1, label="paper: 120 Hz limit")
    a.axvline(f_max, color="C3", ls="--", lw=1, label=f"model: stick-slip up to {f_max:.0f} Hz")
    a.set_xscale("log")
    plotting.plain_log_ticks(a.xaxis, freqs)
    a.set_xlabel(plotting.label("drive frequency", "Hz"))
a2.set_yscale("log")
plotting.plain_log_ticks(a2.yaxis, np.abs(np.concatenate([sc["speed"] for sc in scans.values()])) * 1e3)
a1.set_ylabel(plotting.label("step per cycle (x: no stick-slip)", "µm"))
a2.set_ylabel(plotting.label("mean speed", "mm/s"))
a3.set_ylabel(plotting.label("stick margin", "1"))
for a in (a1, a2, a3):
    a.legend(fontsize=7)
fig.suptitle("Step, speed and stick margin against frequency at 4 A, each mechanism switched off in turn")
plotting.savefig(fig, FIG_DIR / "04_frequency_limit.png", close=False)

# %% [markdown]
# ## Identifiability of the calibration
#
# The singular values of the Jacobian of the residuals (the paper's four results) with respect to
# the log of each fitted value, and the objective's profile along each value with the others held:
# a flat profile, or a tiny singular value, is a value (or combination) the paper's data do not
# pin. At the small size only the first fitted values are profiled.

# %%
problem = paper_problem(design, n_cycles=FIT_CYCLES)
problem = dataclasses.replace(problem, parameters=problem.parameters[:PROFILED])
values = current_values(problem)
fitted = FitResult(problem=problem, values=values, cost=float("nan"), data_cost=float("nan"),
                   residuals=np.zeros(0), starts=[], seconds=0.0)
t0 = time.perf_counter()
ident = identifiability(fitted, n_profile=PROFILE_POINTS)
print(f"identifiability of {PROFILED} values: {time.perf_counter() - t0:.0f} s; singular values",
      np.round(ident["singular_values"], 3))
fig = plot_identifiability(FIG_DIR / "04_identifiability.png", fitted, ident, close=False)
print(f"notebook run time {time.perf_counter() - T_START:.0f} s")
