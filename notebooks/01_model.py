# %% [markdown]
# # 01 · The model, stage by stage
#
# What the simulator computes between the amplifier's command and the slider's step, for the
# calibrated preset `zhao2018` (the paper's Φ8 × 80 mm Terfenol-D rod, 880 turns, a 0–4 A saw-tooth
# at 10 Hz through a current-controlled amplifier):
#
# 1. the magnetic chain against the coil current: rod field H, magnetization M, free strain λ and
#    the rod's blocked force (eq. 1–8, 11 as corrected in docs/model.md);
# 2. the coil current and voltage against the command: the amplifier's current loop (bandwidth,
#    voltage limit) lags on the fast edge;
# 3. one trajectory with its stick and slip phases marked;
# 4. the closed-form step of eq. 13 (rederived: an instant release against Coulomb friction)
#    against the simulation.
#
# **Run time** (2 CPU cores): about 30 s at the small size (`MSIDM_SMALL=1`, as the tests run it)
# and at full size alike: most of it is compiling the simulator and the batch engine once.
# Figures go to `MSIDM_FIG_DIR` (default `notebooks/figures`), one PNG each.

# %% tags=["parameters"]
# Parameters: the only cell to change. MSIDM_SMALL=1 selects the small size (as the tests run it).
import os
from pathlib import Path

SMALL = os.environ.get("MSIDM_SMALL", "") not in ("", "0")
CYCLES = 3 if SMALL else 6                 # drive cycles of the trajectory
SAMPLES = 2000 if SMALL else 20000         # saved samples per cycle (a quarter of them in the 0.1 ms fall)
CURRENTS = 8 if SMALL else 19              # peak currents of the step-against-current comparison
SWEEP_CYCLES = 4 if SMALL else 8           # drive cycles per variant of the current sweep
TRANSIENT = 1 if SMALL else 3              # start-up cycles left out of its steady step
CHUNK = 16 if SMALL else 0                 # variants per compiled chunk of the sweep (0: automatic)
FIG_DIR = Path(os.environ.get("MSIDM_FIG_DIR") or (Path(__file__).resolve().parent / "figures"
                                                    if "__file__" in globals() else "figures"))

# %%
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64 physics: the entry point switches it on
import msidm_jax as mj
from msidm_jax import plotting

FIG_DIR.mkdir(parents=True, exist_ok=True)
T_START = time.perf_counter()
design = mj.preset("zhao2018")
paper = mj.preset("paper")  # Tables 1-2 as printed: no magnetic return path (mu_m = 1), ideal source


def save(fig, name):
    """One PNG per figure; kept open so that the notebook shows it."""
    plotting.savefig(fig, FIG_DIR / f"{name}.png", close=False)


# %% [markdown]
# ## 1. Field, magnetization, strain and force against the coil current
#
# The rod field solves H (1 + a) + a M(H) = N I / l_r (a = A_r / (µ_m A_m), the rod's flux
# returning through an outer path of permeability µ_m). The calibrated return path (µ_m = 43.9,
# the pipe) lets the rod approach saturation at 4 A; without it (preset `paper`, µ_m = 1) most
# of the ampere-turns drop across the air path and the rod barely strains.

# %%
@jax.jit
def chain(d, i):
    """Rod field (A/m), M / Ms, free strain and blocked force (N) at coil currents i (A)."""
    h = mj.rod_field(i, d)
    return dict(field=h, magnetization=mj.magnetization(h, d.material) / d.material.saturation_magnetization,
                strain=mj.free_strain(i, d), force=mj.blocked_force(i, d))


current = np.linspace(0.0, 4.0, 81)
stages = {}
for name, d in ((f"zhao2018: return path μr = {float(design.coil.return_permeability):.1f} (calibrated)", design),
                ("paper: no return path (μr = 1)", paper)):
    stages[name] = jax.tree.map(np.asarray, chain(d, jnp.asarray(current)))

fig, axes = plotting.figure(2, 2, panel=(5.0, 3.6))
panels = [("field", "rod field H", "A/m", 3, "kA/m"), ("magnetization", "magnetization M / Ms", "1", 0, None),
          ("strain", "free strain λ", "ppm", -6, None), ("force", "blocked force E A_r λ", "N", 0, None)]
for ax, (key, quantity, unit, power, shown) in zip(axes.ravel(), panels):
    for name, s in stages.items():
        ax.plot(current, s[key] / 10.0 ** power, label=name)
    ax.set_xlabel(plotting.label("coil current", "A"))
    ax.set_ylabel(plotting.label(quantity, shown or unit))
axes[0, 0].legend()
sat = axes[1, 0].axhline(design.material.saturation_magnetostriction * 1e6, color="k", ls=":", lw=0.9,
                         label="λs, the strain at saturation")
axes[1, 0].legend(handles=[sat], loc="center right")
fig.suptitle("The magnetic chain, I → H → M → λ → force (static)")
save(fig, "01_magnetic_chain")

# %% [markdown]
# ## 2. One trajectory: the command, the coil and the slider
#
# The full simulator (`mj.simulate`, diffrax) at 4 A, 10 Hz. The amplifier holds the coil current
# on the command during the slow rise; on the 0.1 ms fall it runs into its voltage limit
# (back-EMF of the coil's inductance), so the coil current falls later and slower than commanded.

# %%
simulate = jax.jit(mj.simulate, static_argnums=1, static_argnames=("samples_per_cycle",))
sim = jax.tree.map(np.asarray, simulate(mj.objectives.as_arrays(design), CYCLES, samples_per_cycle=SAMPLES))
assert int(sim.status) == 0, mj.STATUS_MESSAGES[int(sim.status)]
print(f"steady step {float(sim.steady_step) * 1e6:.3f} µm per cycle at 4 A, 10 Hz "
      f"(paper: 12.7 µm), {int(sim.num_steps)} solver steps")

period = 1.0 / float(design.drive.frequency)
k0 = SAMPLES  # the second cycle: its first sample is a rest instant, just before the fall
window = slice(k0, k0 + SAMPLES // 4 + SAMPLES // 100)  # the fall and the first 1 % of the rise
t_ms = (sim.t - sim.t[k0]) * 1e3  # from the second cycle's fall
fig, (a1, a2) = plotting.figure(1, 2, panel=(5.4, 3.8))
for ax, t, sl, title in ((a1, sim.t * 1e3, slice(0, None), f"{CYCLES} cycles"),
                         (a2, t_ms, window, "the fall of the second cycle (zoom)")):
    ax.plot(t[sl], sim.current[sl], label="commanded current", color="0.3", ls="--")
    ax.plot(t[sl], sim.coil_current[sl], label="coil current", color="C1")
    twin = ax.twinx()
    twin.plot(t[sl], sim.coil_voltage[sl], color="C0", lw=1.0, label="coil voltage (amplifier output)")
    twin.axhline(-float(design.amplifier.voltage_limit), color="C0", ls=":", lw=0.9, label="amplifier voltage limit")
    twin.set_ylabel(plotting.label("coil voltage", "V"))
    twin.grid(False)
    ax.set_ylabel(plotting.label("current", "A"))
    ax.set_title(title, loc="left")
    for a in (ax, twin):  # the twin's x axis is hidden: every axes stays labelled
        a.set_xlabel(plotting.label("time" if ax is a1 else "time from the fall", "ms"))
plotting.legend(a2, twin, loc="center right")
fig.suptitle("Coil current and voltage against the command (current-controlled amplifier, 4 A, 10 Hz)")
save(fig, "01_coil_current_voltage")

# %% [markdown]
# ## 3. Stick and slip
#
# In the LuGre law the slider's velocity V is shared by the bristles' bending (dz/dt, presliding)
# and the sliding of their tips, V − dz/dt = σ0 |V| z / g(V). The slider *slips* while its
# contact slides faster than the Stribeck velocity v_s, and *sticks* otherwise: it then only
# rocks on its bristles (µm at most) while the slow rise pushes the counter mass away. The step of
# each cycle is made in the few milliseconds after the fall.

# %%
v_s = float(design.friction.stribeck_velocity)
sliding = (float(design.friction.bristle_stiffness) * np.abs(sim.slider_velocity) * sim.bristle
           / np.asarray(mj.stribeck_force(jnp.asarray(sim.slider_velocity), design)))
slipping = np.abs(sliding) > v_s


def shade_slip(ax, t, slip):
    """Grey spans where ``slip``; returns one handle for the legend."""
    edges = np.flatnonzero(np.diff(np.r_[0, slip.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="C3", alpha=0.18, lw=0)
    return plotting.pyplot().Rectangle((0, 0), 1, 1, color="C3", alpha=0.18, label="slip (contact sliding faster than v_s)")


x_um = (sim.slider_position - sim.slider_position[0]) * 1e6
y_um = (sim.counter_position - sim.slider_position[0]) * 1e6
fig, (a1, a2) = plotting.figure(1, 2, panel=(5.4, 3.9))
a1.plot(sim.t * 1e3, x_um, label="slider X")
a1.plot(sim.t[::SAMPLES] * 1e3, x_um[::SAMPLES], "o", color="k", mfc="w", ms=4,
        label="rest instants (steps measured between)")
patch = shade_slip(a1, sim.t * 1e3, slipping)
a1.set_xlabel(plotting.label("time", "ms"))
a1.set_ylabel(plotting.label("slider displacement", "µm"))
a1.legend(handles=a1.get_lines() + [patch], loc="upper left")
a1.set_title(f"{CYCLES} cycles: a step of {float(sim.steady_step) * 1e6:.3g} µm each", loc="left")
zoom = slice(k0, k0 + SAMPLES // 4 + SAMPLES // 25)  # the fall and 4 ms
a2.plot(t_ms[zoom], x_um[zoom] - x_um[k0], label="slider X")
a2.plot(t_ms[zoom], y_um[zoom] - y_um[k0], label="counter mass Y", color="C2")
patch = shade_slip(a2, t_ms[zoom], slipping[zoom])
a2.set_xlabel(plotting.label("time from the fall", "ms"))
a2.set_ylabel(plotting.label("displacement from the rest instant", "µm"))
a2.legend(handles=a2.get_lines() + [patch], loc="lower right")
a2.set_title("one fall: the counter mass flies back, the slider slips", loc="left")
fig.suptitle("Stick-slip at 4 A, 10 Hz (preset zhao2018)")
save(fig, "01_stick_slip")
one = slice(k0, 2 * k0 + 1)
slip_time = np.sum(np.diff(sim.t[one]) * slipping[one][:-1])
print(f"the slider slips for {slip_time * 1e3:.2f} ms of the {period * 1e3:.0f} ms cycle")

# %% [markdown]
# ## 4. The closed-form step (eq. 13) against the simulation
#
# Eq. 13 as rederived (`mj.eq13_rederived`, docs/model.md): the drive force vanishes at t = 0
# and the slider slides against Coulomb friction µc F_N until it stops. Its step is X where the
# slider's velocity first returns to zero; without friction it is the kinematic bound
# m/(M + m) · u0, the mean of its ring-down (the rod rings, so the first stop is near twice that).
# The printed eq. 13 is not dimensionally consistent (kg·m) and is left out.
# The simulation (the batch engine, through a sweep over the current) has the amplifier's slow
# current fall and the LuGre friction, and lies below the closed form.

# %%
T_CLOSED = np.linspace(0.0, 5e-3, 20001)
eq13 = jax.jit(jax.vmap(lambda i, d: mj.eq13_rederived(jnp.asarray(T_CLOSED), d, i), in_axes=(0, None)))


def closed_form(x):
    """(t, X) of eq. 13 rederived up to the slider's first stop (where the closed form ends), SI."""
    stop = int(np.argmax(np.diff(x) <= 0)) if np.any(np.diff(x) <= 0) else len(x) - 1
    return T_CLOSED[:stop + 1], x[:stop + 1]


currents = np.linspace(0.4, 4.0, CURRENTS)
source = (f'[sweep]\nname = "model_currents"\npreset = "zhao2018"\ncycles = {SWEEP_CYCLES}\ntransient = {TRANSIENT}\n'
          f'chunk = {CHUNK}\n[grid]\n"drive.current_max" = [{", ".join(repr(float(i)) for i in currents)}]\n')
res, _ = mj.run_sweep(mj.sweep.parse_config(source, "model_currents.toml"), FIG_DIR / "sweeps" / "model_currents.nc",
                      progress=False, log=lambda m: None)
assert np.all(res.status.values == 0), res.status.values
x_all = np.asarray(eq13(jnp.asarray(np.r_[currents, 4.0]), design))
closed = np.array([closed_form(x)[1][-1] for x in x_all[:-1]])
kinematic = np.asarray(jax.jit(jax.vmap(mj.kinematic_step, in_axes=(None, 0)))(design, jnp.asarray(currents)))

t_fast = np.linspace(0.0, 3e-3, 601)
t_closed, x_closed = closed_form(x_all[-1])
x_free = np.asarray(mj.eq13_rederived(jnp.asarray(t_fast), design, 4.0, friction=False)) * 1e6

fig, (a1, a2) = plotting.figure(1, 2, panel=(5.4, 3.9))
fast = slice(k0, k0 + SAMPLES // 4 + SAMPLES // 33)
a1.plot(t_ms[fast], x_um[fast] - x_um[k0], label="simulation (amplifier, LuGre)")
line, = a1.plot(t_closed * 1e3, x_closed * 1e6, "--", label="eq. 13 rederived (instant release, Coulomb), to its stop")
a1.plot(t_closed[-1:] * 1e3, x_closed[-1:] * 1e6, "o", color=line.get_color(), label="its step: the first stop")
a1.plot(t_fast * 1e3, x_free, ":", color="0.4", label="eq. 13 without friction (rings about m/(M+m)·u0)")
a1.set_xlabel(plotting.label("time from the fall", "ms"))
a1.set_ylabel(plotting.label("slider displacement", "µm"))
a1.set_title("the fast phase at 4 A", loc="left")
a1.legend(loc="lower right")
a2.plot(currents, res.steady_step.values * 1e6, "o-", label="simulation: steady step")
a2.plot(currents, closed * 1e6, "s--", ms=3.5, label="eq. 13 rederived: step at the first stop")
a2.plot(currents, kinematic * 1e6, ":", color="0.4", label="kinematic step m/(M+m)·u0 (frictionless mean)")
a2.plot([0.4, 4.0], [0.78, 12.7], "k^", ms=7, label="paper (experiment)")
a2.set_xlabel(plotting.label("peak current", "A"))
a2.set_ylabel(plotting.label("step per cycle", "µm"))
plotting.autoscale(a2, np.r_[res.steady_step.values, closed, kinematic] * 1e6, "y")
a2.set_title("step against peak current, 10 Hz", loc="left")
a2.legend(loc="lower right")
fig.suptitle("Closed form against the simulation (preset zhao2018)")
save(fig, "01_closed_form")
print("current (A)   simulated (µm)   eq. 13 rederived (µm)   kinematic (µm)")
for i, s, c, k in zip(currents, res.steady_step.values, closed, kinematic):
    print(f"{i:10.2f}   {s * 1e6:14.3f}   {c * 1e6:21.3f}   {k * 1e6:14.3f}")
print(f"notebook run time {time.perf_counter() - T_START:.0f} s")
