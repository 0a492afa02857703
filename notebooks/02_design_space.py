# %% [markdown]
# # 02 · The design space: step and speed maps with their validity limits
#
# Five two-parameter studies around the calibrated design (preset `zhao2018`: 4 A saw-tooth at
# 10 Hz, current-controlled amplifier), each computed by the batch sweep engine (`mj.run_sweep`,
# the engine behind `msidm sweep`, docs/sweeps.md) from a TOML configuration written here:
#
# | study | grid |
# |---|---|
# | mass ratio | slider mass M × counter mass m |
# | prestress | prestress-spring stiffness K_p × preload on the rod |
# | coil | wire diameter × housing bore (the turns that fit follow: winding.mode = "geometry") |
# | rod | rod length × rod diameter |
# | drive | peak current × drive frequency |
#
# Each map shows the steady step and the mean speed; grey cells have no stick-slip (or failed).
# The validity limits (msidm_jax/_limits.py: the rod's contact with the counter mass, its stress,
# the coil window, current density and temperature in continuous duty) are drawn where they cross
# value / bound = 1, hatched on the broken side; a limit broken over the whole map is named in the
# legend instead.
#
# **Run time** (2 CPU cores): about 45 s at the small size (`MSIDM_SMALL=1`, 4 × 4 grids, 4 cycles,
# as the tests run it; 15 s with `JAX_COMPILATION_CACHE_DIR` set, which lets the five sweeps share
# one compiled engine) and about 75 s at full size (16 × 16 grids, 8 cycles). A sweep whose file
# is already there is not recomputed. Figures go to `MSIDM_FIG_DIR` (default `notebooks/figures`).

# %% tags=["parameters"]
# Parameters: the only cell to change. MSIDM_SMALL=1 selects the small size (as the tests run it).
import os
from pathlib import Path

SMALL = os.environ.get("MSIDM_SMALL", "") not in ("", "0")
GRID = 4 if SMALL else 16          # points per axis of every map
CYCLES = 4 if SMALL else 8         # drive cycles per variant
TRANSIENT = 1 if SMALL else 2      # start-up cycles left out of the steady step
CHUNK = 16 if SMALL else 0         # variants per compiled chunk (0: automatic)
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


def study(name, grid, base="", title=""):
    """Run (or reuse) the sweep ``name`` over the [grid] lines ``grid``; returns its dataset."""
    source = (f'[sweep]\nname = "{name}"\npreset = "zhao2018"\ncycles = {CYCLES}\ntransient = {TRANSIENT}\n'
              f'chunk = {CHUNK}\ndescription = "{title}"\n[base]\n{base}\n[grid]\n{grid}\n')
    cfg = mj.sweep.parse_config(source, f"{name}.toml")
    t0 = time.perf_counter()
    ds, summary = mj.run_sweep(cfg, FIG_DIR / "sweeps" / f"{name}.nc", progress=False, log=lambda m: None)
    ok = int((ds.status == 0).sum())
    print(f"{name}: {cfg.n_variants} variants, {ok} with stick-slip, {time.perf_counter() - t0:.1f} s")
    return ds


def axis(name, lo, hi, scale="linear"):
    return f'"{name}" = {{ start = {lo!r}, stop = {hi!r}, num = {GRID}, scale = "{scale}" }}'


BASE = mj.preset("zhao2018")


def show(ds, x, y, title, name, **options):
    """Step and speed maps of a study, the preset's design marked; saved as 02_NAME.png."""
    mark = {"label": "zhao2018 design", x: float(mj.get_param(BASE, x)), y: float(mj.get_param(BASE, y))}
    fig, axes = plotting.sweep_maps(ds, x, y, frequency="10 Hz" if "drive.frequency" not in (x, y) else None,
                                    mark=mark, **options)
    fig.suptitle(title)
    plotting.savefig(fig, FIG_DIR / f"02_{name}.png", close=False)
    return fig, axes


# %% [markdown]
# ## Mass ratio
#
# The counter mass m carries the impact: the kinematic step m/(M + m) · u0 grows with m/M, but a
# heavy counter mass also loads the rod in tension as it flies back (rod contact: the preload of
# 500 N must hold it on the counter mass).

# %%
ds = study("mass_ratio", axis("mechanics.slider_mass", 0.3, 3.0, "log") + "\n"
           + axis("mechanics.counter_mass", 0.05, 1.0, "log"), title="slider mass x counter mass")
show(ds, "mechanics.slider_mass", "mechanics.counter_mass", "Mass ratio (4 A, 10 Hz)", "mass_ratio",
     xscale="log", yscale="log")

# %% [markdown]
# ## Prestress
#
# The prestress spring K_p (parallel to the rod, stiffness K_r = E A_r / l_r = 17 MN/m) sets how
# much of the rod's free stroke reaches the counter mass; the preload does not change the
# dynamics but decides whether the rod stays in contact (too little) or is overstressed (too much).

# %%
ds = study("prestress", axis("mechanics.prestress_stiffness", 1e5, 1e8, "log") + "\n"
           + axis("mechanics.preload", 50.0, 20000.0, "log"), title="prestress stiffness x preload")
show(ds, "mechanics.prestress_stiffness", "mechanics.preload", "Prestress (4 A, 10 Hz)", "prestress",
     xscale="log", yscale="log")

# %% [markdown]
# ## Coil: wire and winding window
#
# With `winding.mode = "geometry"` the turns are those of the wire that fit between the rod and
# the housing bore, and the coil's resistance, the copper and the slider's mass follow. Thin wire
# and a wide window give many turns: more field per ampere, but an inductance the amplifier's
# 80 V cannot drive down fast enough (the step turns backward, blue), and a current density the
# coil cannot carry continuously. The colour scale is linear here, centred on zero.

# %%
ds = study("coil", axis("winding.wire_diameter", 0.25e-3, 1.0e-3, "log") + "\n"
           + axis("housing.inner_diameter", 0.014, 0.032), base='"winding.mode" = "geometry"',
           title="wire diameter x housing bore, turns that fit")
fig, axes = show(ds, "winding.wire_diameter", "housing.inner_diameter", "Coil wire and winding window "
                 "(4 A, 10 Hz; dotted: the turns that fit)", "coil", xscale="log", log=False)
# the turns that fit, over the step map
xv, _ = plotting.sweep_axis(ds, "winding.wire_diameter")
yv, _ = plotting.sweep_axis(ds, "housing.inner_diameter")
turns = ds.coil_turns.transpose("housing.inner_diameter", "winding.wire_diameter").values
levels = [lv for lv in (200, 500, 1000, 2000, 5000, 10000) if turns.min() < lv < turns.max()]
if levels and min(turns.shape) > 1:
    for ax in axes:
        ax.clabel(ax.contour(xv, yv, turns, levels=levels, colors="k", linestyles=":", linewidths=1.0),
                  fontsize=7, fmt="N = %d")
plotting.savefig(fig, FIG_DIR / "02_coil.png", close=False)

# %% [markdown]
# ## Rod geometry
#
# A thicker rod gives more force but leaves less room for the coil (the winding window), and a
# shorter rod a shorter coil: 880 turns stop fitting. The 500 N preload over a thin rod's area is
# the compressive-stress side.

# %%
ds = study("rod", axis("rod.length", 0.04, 0.12) + "\n" + axis("rod.diameter", 4e-3, 12e-3),
           title="rod length x rod diameter")
show(ds, "rod.length", "rod.diameter", "Rod geometry (880 turns, 4 A, 10 Hz)", "rod")

# %% [markdown]
# ## Current and frequency
#
# The step grows with the peak current and falls with frequency; above about 120 Hz the slider no
# longer comes to rest within a cycle (grey: no stick-slip; notebook 04 finds the mechanism). The
# current density and temperature limits of continuous duty bound the current.

# %%
ds = study("drive", axis("drive.current_max", 0.4, 4.0) + "\n" + axis("drive.frequency", 10.0, 200.0, "log"),
           title="peak current x frequency")
show(ds, "drive.frequency", "drive.current_max", "Peak current and drive frequency", "drive", xscale="log")
print(f"notebook run time {time.perf_counter() - T_START:.0f} s")
