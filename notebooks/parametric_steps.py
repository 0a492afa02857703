# %% [markdown]
# # Step size of the paper's MS-IDM: current, frequency, masses
#
# Parametric plots from the full simulator (`msidm_jax.simulate`, vmapped over designs).
# Jupytext percent format: open it as a notebook with jupytext, or run it as a script.
# `MSIDM_SMALL=1` runs it on a coarse grid (as the tests do); `MSIDM_FIG_DIR` sets where the
# figures go (default: `notebooks/figures`).

# %%
import os
from pathlib import Path

import jax
import matplotlib

jax.config.update("jax_enable_x64", True)  # float64 physics: the entry point switches it on
if os.environ.get("MSIDM_SMALL"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import msidm_jax as mj

SMALL = bool(os.environ.get("MSIDM_SMALL"))
FIG_DIR = Path(os.environ.get("MSIDM_FIG_DIR", Path(__file__).resolve().parent / "figures"
                              if "__file__" in globals() else "figures"))
FIG_DIR.mkdir(parents=True, exist_ok=True)
CYCLES = 4 if SMALL else 8
base = mj.preset("paper")


def variants(**grid):
    """Designs on a 1-D list of values per parameter (all lists the same length), stacked for vmap."""
    names = list(grid)
    designs = [mj.set_params(base, **dict(zip(names, values))) for values in zip(*grid.values())]
    return mj.stack_designs(designs)


run = jax.jit(jax.vmap(lambda d: mj.simulate(d, CYCLES, samples_per_cycle=1)))

# %% [markdown]
# ## Step size against peak current (10 Hz)
# The paper reports 0.78 µm at 0.4 A and 12.7 µm at 4 A; the uncalibrated model (docs/model.md)
# is far below, but the shape and the kinematic bound m/(M+m)·u0 show where the loss is.

# %%
currents = np.linspace(0.4, 4.0, 5 if SMALL else 19)
sim = run(variants(**{"drive.current_max": currents}))
bound = [float(mj.kinematic_step(mj.set_params(base, **{"drive.current_max": i}))) for i in currents]
fig, ax = plt.subplots(figsize=(6, 4))
ax.semilogy(currents, np.asarray(sim.steady_step) * 1e9, "o-", label="simulated steady step")
ax.semilogy(currents, np.asarray(bound) * 1e9, "--", label="kinematic bound m/(M+m)·u0")
ax.semilogy([0.4, 4.0], [780, 12700], "k^", label="paper (experiment)")
ax.set_xlabel("peak current (A)")
ax.set_ylabel("step per cycle (nm)")
ax.legend()
fig.tight_layout()
fig.savefig(FIG_DIR / "step_vs_current.png", dpi=110)
assert np.all(np.asarray(sim.status) == 0)

# %% [markdown]
# ## Step size and speed against frequency (4 A and 1.6 A)
# The fall time is a fixed fraction of the period (rise_fraction 0.999), so it shortens with f.

# %%
freqs = np.array([10.0, 40.0, 120.0]) if SMALL else np.geomspace(10.0, 120.0, 12)
fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
for current in (1.6, 4.0):
    sim = run(variants(**{"drive.frequency": freqs, "drive.current_max": np.full_like(freqs, current)}))
    a1.plot(freqs, np.asarray(sim.steady_step) * 1e9, "o-", label=f"{current:g} A")
    a2.plot(freqs, np.asarray(sim.mean_velocity) * 1e6, "o-", label=f"{current:g} A")
a1.set_xlabel("frequency (Hz)")
a1.set_ylabel("step per cycle (nm)")
a2.set_xlabel("frequency (Hz)")
a2.set_ylabel("mean speed (µm/s)")
a1.legend()
fig.tight_layout()
fig.savefig(FIG_DIR / "step_vs_frequency.png", dpi=110)

# %% [markdown]
# ## Counter mass (slider 1.33 kg, 4 A, 10 Hz)

# %%
masses = np.array([0.1, 0.31, 1.0]) if SMALL else np.geomspace(0.05, 2.0, 12)
sim = run(variants(**{"mechanics.counter_mass": masses}))
fig, ax = plt.subplots(figsize=(6, 4))
ax.plot(masses, np.asarray(sim.steady_step) * 1e9, "o-")
ax.axvline(0.31, color="k", lw=0.5)
ax.set_xscale("log")
ax.set_xlabel("counter mass (kg)")
ax.set_ylabel("step per cycle (nm)")
fig.tight_layout()
fig.savefig(FIG_DIR / "step_vs_counter_mass.png", dpi=110)

# %% [markdown]
# ## Trajectories at 0.4, 1.6, 3.2 and 4 A (the paper's Figure 3 conditions)

# %%
fig, ax = plt.subplots(figsize=(7, 4))
for current in (0.4, 1.6, 3.2, 4.0):
    s = mj.simulate(mj.set_params(base, **{"drive.current_max": current}), 4, samples_per_cycle=100)
    ax.plot(np.asarray(s.t), np.asarray(s.slider_position) * 1e9, label=f"{current:g} A")
ax.set_xlabel("time (s)")
ax.set_ylabel("slider displacement (nm)")
ax.legend()
fig.tight_layout()
fig.savefig(FIG_DIR / "trajectories.png", dpi=110)
print(f"figures written to {FIG_DIR}")
