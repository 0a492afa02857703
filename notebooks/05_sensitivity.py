# %% [markdown]
# # 05 · Sensitivity and tolerances: how the step moves with each parameter
#
# For the calibrated design (preset `zhao2018`, 10 Hz):
#
# 1. the gradient of the steady step with respect to every design parameter, through the
#    simulator (`mj.value_and_grad`, forward mode), shown as elasticities d ln s / d ln p: the
#    percent change of the step per percent change of the parameter, at the smallest (0.4 A) and
#    the largest (4 A) step;
# 2. the spread of the step over manufacturing tolerances: a random sweep (the batch engine,
#    `[sample]` in a sweep configuration) of the parameters a build scatters, against the spread
#    the elasticities predict to first order;
# 3. global sensitivity (`msidm_jax.sensitivity`, SALib): Sobol' first- and total-order indices of
#    the step, the speed and the stall load over a designer's box (which design variables matter
#    most) and over the calibration's posterior (which model uncertainties dominate a prediction),
#    every sample a lane of one engine run (docs/sensitivity.md).
#
# **Run time** (2 CPU cores, measured 2026-12-17 on the shared machine): 75 s at the small size
# (`MSIDM_SMALL=1`: 16 random designs, 40 and 40 Sobol' samples, as the tests run it) and 2 min at
# full size (512 designs, the box at N = 64, the posterior at N = 32); compiling the gradient and the
# engine is most of the small run. Figures go to `MSIDM_FIG_DIR` (default `notebooks/figures`).

# %% tags=["parameters"]
# Parameters: the only cell to change. MSIDM_SMALL=1 selects the small size (as the tests run it).
import os
from pathlib import Path

SMALL = os.environ.get("MSIDM_SMALL", "") not in ("", "0")
GRAD_CYCLES = 2 if SMALL else 4    # drive cycles of the gradient's simulation (the first left out)
SAMPLES = 16 if SMALL else 512     # random designs of the tolerance sweep, per current
CYCLES = 4 if SMALL else 8         # drive cycles per design of the sweep
TRANSIENT = 1 if SMALL else 2
CHUNK = 16 if SMALL else 0         # variants per compiled chunk of the sweep (0: automatic)
BOX_N = 8 if SMALL else 64         # Sobol' base points of the design box: N (k + 2) designs
POST_N = 4 if SMALL else 32        # ... of the posterior study: N (8 + 2) samples per drive point
BOX_FILE = (Path(__file__).resolve().parent.parent if "__file__" in globals() else Path.cwd().parent) / "sweeps" / \
    "sensitivity_box.toml"           # the design box of section 3 (docs/sensitivity.md)
FIG_DIR = Path(os.environ.get("MSIDM_FIG_DIR") or (Path(__file__).resolve().parent / "figures"
                                                    if "__file__" in globals() else "figures"))

# %%
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64 physics: the entry point switches it on
import msidm_jax as mj
from msidm_jax import plotting

FIG_DIR.mkdir(parents=True, exist_ok=True)
T_START = time.perf_counter()
design = mj.preset("zhao2018")
CURRENTS = (0.4, 4.0)

# %% [markdown]
# ## 1. Elasticities of the step
#
# One forward-mode pass gives the derivative with respect to all 17 parameters of
# `mj.objectives.DESIGN_PARAMETERS` (masses, springs, damping, coil, rod, friction, drive current).
# The drive current is a design variable too, so one compiled gradient serves both currents.

# %%
names = mj.objectives.DESIGN_PARAMETERS
fidelity = mj.Fidelity(n_cycles=GRAD_CYCLES, mode="forward")
grad = jax.jit(lambda d: mj.value_and_grad(mj.steady_step, d, names, fidelity=fidelity))
elasticity, nominal = {}, {}
for i in CURRENTS:
    d = mj.objectives.as_arrays(mj.set_params(design, **{"drive.current_max": i}))
    step, g = grad(d)
    elasticity[i] = np.array([float(g[n]) * float(mj.get_param(d, n)) / float(step) for n in names])
    nominal[i] = float(step)
    print(f"{i:g} A: step {float(step) * 1e6:.3f} µm")

order = np.argsort(-np.maximum(np.abs(elasticity[0.4]), np.abs(elasticity[4.0])))
labels = [names[k].split(".", 1)[1].replace("_", " ") + f"  ({names[k].split('.')[0]})" for k in order]
fig, ax = plotting.figure(panel=(7.4, 6.2))
ypos = np.arange(len(names))
for j, (i, off) in enumerate(zip(CURRENTS, (-0.2, 0.2))):
    ax.barh(ypos + off, elasticity[i][order], height=0.38, label=f"at {i:g} A (step {'resolution' if j == 0 else 'at full drive'})")
ax.set_yticks(ypos, labels, fontsize=8)
ax.invert_yaxis()
ax.axvline(0.0, color="k", lw=0.8)
ax.set_xlabel(plotting.label("elasticity of the steady step d ln s / d ln p", "1"))
ax.set_ylabel(plotting.label("design parameter", "1"))
ax.set_title("How the step moves with each parameter (10 Hz; sorted by the larger |elasticity|)", loc="left", fontsize=9)
ax.legend(loc="lower right")
plotting.savefig(fig, FIG_DIR / "05_elasticities.png", close=False)

# %% [markdown]
# ## 2. Spread over manufacturing tolerances
#
# Each parameter is drawn uniformly within its tolerance (below) around the preset's value; the
# same random designs run at 0.4 A and at 4 A. The first-order prediction of the relative spread
# is sqrt(Σ (e_p σ_p)²), with e_p the elasticity and σ_p = tolerance / √3 the standard deviation of
# a uniform draw.

# %%
TOLERANCES = {  # relative half-widths of a build's scatter
    "mechanics.counter_mass": 0.01,          # machined copper cylinder
    "mechanics.prestress_stiffness": 0.10,   # disc springs, ±10 % on their stiffness
    "mechanics.rod_damping": 0.20,           # material scatter of Terfenol-D's loss
    "coil.turns": 0.02,                      # winding count
    "coil.return_permeability": 0.10,        # the pipe's steel and its air gaps
    "rod.length": 0.0025,                    # ±0.2 mm on 80 mm
    "rod.area": 0.0125,                      # ±0.05 mm on the Φ8 mm diameter
    "friction.mu_coulomb": 0.10,             # surface finish of the pipe
    "friction.mu_static": 0.10,
}
lines = []
for n, tol in TOLERANCES.items():
    v = float(mj.get_param(design, n))
    lines.append(f'"{n}" = [{v * (1 - tol)!r}, {v * (1 + tol)!r}]')
sweeps = {}
for i in CURRENTS:
    source = (f'[sweep]\nname = "tolerance_{i:g}A"\npreset = "zhao2018"\ncycles = {CYCLES}\ntransient = {TRANSIENT}\n'
              f'chunk = {CHUNK}\n[base]\n"drive.current_max" = {i}\n[sample]\nmethod = "random"\nn = {SAMPLES}\n'
              f'seed = 1\n[sample.ranges]\n' + "\n".join(lines))
    sweeps[i], _ = mj.run_sweep(mj.sweep.parse_config(source, f"tolerance_{i:g}A.toml"),
                                FIG_DIR / "sweeps" / f"tolerance_{i:g}A.nc", progress=False, log=lambda m: None)

index = {n: k for k, n in enumerate(names)}
fig, axes = plotting.figure(1, 2, panel=(5.2, 3.9))
for ax, i in zip(axes, CURRENTS):
    ds = sweeps[i]
    steps = ds.steady_step.where(ds.status == 0).values
    ok = np.isfinite(steps)
    values, unit = plotting.length_axis(steps[ok])
    sigma_lin = np.sqrt(sum((elasticity[i][index[n]] * tol / np.sqrt(3)) ** 2 for n, tol in TOLERANCES.items()
                            if n in index))
    ax.hist(values, bins=max(5, min(30, int(ok.sum() // 8))), color="C0", alpha=0.75,
            label=f"{int(ok.sum())} random builds (of {steps.size})")
    mean, std = float(np.mean(steps[ok])), float(np.std(steps[ok]))
    nom = plotting.to_unit(nominal[i], unit, "m")
    ax.axvline(nom, color="k", lw=1.2, label="nominal design")
    for sgn in (-1, 1):
        ax.axvline(nom * (1 + sgn * sigma_lin), color="C3", ls="--", lw=1.0,
                   label=f"first-order ±σ (elasticities): ±{sigma_lin:.1%}" if sgn > 0 else None)
    ax.set_xlabel(plotting.label(f"steady step at {i:g} A, 10 Hz", unit))
    ax.set_ylabel(plotting.label("builds", "1"))
    ax.set_title(f"{i:g} A: spread σ = {std / mean:.1%} of the mean step", loc="left")
    ax.legend(fontsize=7)
    print(f"{i:g} A: mean {mean * 1e6:.3f} µm, σ {std / mean:.2%} sampled, {sigma_lin:.2%} first order")
fig.suptitle("Step size over manufacturing tolerances (uniform draws; preset zhao2018)")
plotting.savefig(fig, FIG_DIR / "05_tolerance_spread.png", close=False)

# %% [markdown]
# ## 3. Global sensitivity: Sobol' indices over a design box and over the posterior
#
# The elasticities above are local (at one design). Sobol' indices are global: over a range of
# every input at once, the first-order index S1 is the share of an output's variance that an input
# explains alone, the total-order index ST the share it takes part in, interactions included
# (ST − S1). The box is `sweeps/sensitivity_box.toml` (slider and counter mass, prestress, turns,
# rod length and diameter, the friction coefficient, current and frequency; the small size keeps
# three of them); all N (k + 2) designs run as lanes of one engine run, and the stall load is a
# bracketed search batched over all of them (`mj.stall_load_batch`). The bars carry SALib's 95 %
# bootstrap intervals: at the small size they are wide, the numbers a smoke test; docs/sensitivity.md
# has the full-size tables (N = 256).

# %%
import dataclasses

from msidm_jax import sensitivity
from msidm_jax.calibrate import posterior

box = sensitivity.load_box(BOX_FILE)
if SMALL:  # three factors, a coarser stall search
    keep = ("drive.current_max", "mechanics.counter_mass", "mechanics.prestress_stiffness")
    box = dataclasses.replace(box, factors=tuple(f for f in box.factors if f.name in keep), stall_points=3,
                              stall_rounds=2, outputs=("step", "speed", "stall_load"))
t0 = time.perf_counter()
box_res = sensitivity.box_sensitivity(box, samples=BOX_N, n_resamples=100)
print(f"box: {box_res.lanes['main']} lanes in one engine run + {box_res.lanes['stall']} stall-search lanes, "
      f"{time.perf_counter() - t0:.0f} s")
for o in box_res.outputs:
    print(f"  {o}: by total-order index {', '.join(box_res.ranking(o)[:3])}")
plotting.savefig(sensitivity.plot(box_res, headless=False), FIG_DIR / "05_sobol_box.png", close=False)

# %% [markdown]
# Over the posterior the fitted values are correlated, and Sobol' indices need independent inputs:
# the indices are taken over the posterior's whitened coordinates z1…z8 (the eigen-directions of
# its covariance in log values, each a standard normal; the normal of the shipped posterior's
# importance-weighted moments, not truncated to the ranges). Each bar's label names the parameters that load on that direction (share of its squared
# length, sign). The small size runs only the 4 A, 10 Hz step and speed.

# %%
post = posterior.preset_posterior("zhao2018")
t0 = time.perf_counter()
post_res = sensitivity.posterior_sensitivity(
    design, post, POST_N, n_resamples=100,
    **(dict(drive_points=((4.0, 10.0),), stall_points=(), outputs=("step", "speed")) if SMALL else {}))
print(f"posterior: {post_res.lanes['main']} lanes in one engine run + {post_res.lanes['stall']} stall-search lanes, "
      f"{time.perf_counter() - t0:.0f} s")
for d in post_res.info["directions"][:3]:
    print(f"  {d['label']}: {d['variance_share']:.0%} of the log-variance; "
          + ", ".join(f"{t['name']} {t['share']:.0%}" for t in d["top"]))
plotting.savefig(sensitivity.plot(post_res, headless=False), FIG_DIR / "05_sobol_posterior.png", close=False)
print(f"notebook run time {time.perf_counter() - T_START:.0f} s")
