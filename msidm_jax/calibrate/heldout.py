"""Held-out validation: calibrate on the paper's two 10 Hz steps only, predict the rest.

For each physics option set (``OPTION_SETS``: name -> ``set_params`` overrides of the base
design; add one by one line) the values the paper does not give (``problem.PARAMETERS``) are
fitted to the 0.4 A and 4 A steps at 10 Hz alone, with the calibration's weak prior (2 data, 8
values: the prior decides the directions the data do not see), and then, without fitting, the
model predicts what the paper reports elsewhere: the 20 Hz steps and their staircase, the
frequency where the staircase disappears (paper: 120 Hz), and the shape of the step against
current (paper: "nonlinear"). Beside it: the paper's laser sensor as a candidate explanation of
the straight line at 120 Hz (``sensor_study``), and the regime of the smallest step
(``sliding_regime``: gross sliding or presliding). docs/calibration.md, "Held-out validation".
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .problem import PAPER_TARGETS, PARAMETERS, FitParameter, Problem, Targets, design_of

__all__ = ["OPTION_SETS", "HOUSING_GAP", "HELDOUT_TARGETS", "Settings", "FULL", "QUICK", "fit_parameters",
           "heldout_problem", "predict", "prediction_rows", "sliding_regime", "regime_of", "sensor_study",
           "run_heldout", "best_option_set", "fitted_design"]

# Physics option sets: name -> set_params overrides of the base design (docs/model.md). One line each.
OPTION_SETS = {
    "lugre": {},
    "lugre_vd": {"friction.model": "lugre_vd"},
    "elastoplastic": {"friction.model": "elastoplastic"},
    "return_path_geometry": {"coil.return_path": "geometry"},
    "eddy_lumped": {"coil.eddy": "lumped"},
    "eddy_rod": {"coil.eddy": "lumped", "housing.conductivity": 0.0},  # the rod's eddy currents alone: the lower bound
    "eddy_diffusion": {"coil.eddy": "diffusion"},  # the rod's lumped, the tube wall's flux diffusing through its shells
    "magnetoelastic": {"material.coupling": "magnetoelastic"},
}

# With the return path from its geometry the effective permeability is unused; the air gap at each
# rod end is the return path's free value instead (its range: a machined face to the parameter's 10 mm).
HOUSING_GAP = FitParameter("housing.gap", 1e-5, 1e-2, "m",
                           "air gap per rod end: 10 um (machined faces) to 10 mm (the parameter's range); "
                           "docs/model.md, 'The return path from its geometry'")

# The calibration data of the held-out fit: the paper's two 10 Hz steps, nothing else.
HELDOUT_TARGETS = Targets(steps=PAPER_TARGETS.steps, name="zhao2018 10 Hz steps only (held-out)")

PAPER_F_MAX = 120.0          # Hz, Fig. 7b: a straight line, the maximum working frequency
F_MAX_TOLERANCE = 0.2        # +-20 %, as msidm reproduce
REGIME_MODELS = ("lugre", "lugre_vd", "elastoplastic")


@dataclasses.dataclass(frozen=True)
class Settings:
    """How much a held-out run computes. ``parameters``: the names fitted (None: every one)."""

    n_cycles: int = 6
    max_steps: int = 40
    starts: int = 1
    frequencies: tuple = tuple(float(f) for f in np.round(np.geomspace(10.0, 200.0, 28), 2))
    currents: tuple = (0.4, 1.0, 1.6, 2.0, 3.0, 3.2, 4.0)
    parameters: tuple | None = None
    regime_models: tuple = REGIME_MODELS
    regime_cycles: int = 5
    regime_samples: int = 4000
    sensor: bool = True
    jacobian: bool = True          # the data Jacobian's singular values at the optimum (one more compile)


FULL = Settings()
QUICK = Settings(n_cycles=4, max_steps=2, frequencies=(10.0, 40.0, 120.0), currents=(0.4, 2.0, 4.0),
                 parameters=("coil.return_permeability", "mechanics.rod_damping"), regime_models=(),
                 sensor=False, jacobian=False)


def fit_parameters(overrides, names=None):
    """The fitted parameters of an option set: ``PARAMETERS`` (or ``names`` of them), with the return
    path's gap in place of the effective permeability where the return path is computed."""
    params = [PARAMETERS[n] for n in (names or PARAMETERS)]
    if overrides.get("coil.return_path") == "geometry":
        params = [HOUSING_GAP if p.name == "coil.return_permeability" else p for p in params]
    return tuple(params)


def heldout_problem(overrides, settings: Settings = FULL) -> Problem:
    """The 10 Hz steps, fitted from the middle of every range on the preset ``paper`` (current
    amplifier, as ``calibrate.run.paper_problem``) with the option set's overrides."""
    from .._params import preset, set_params

    base = set_params(preset("paper"), **{"amplifier.mode": "current", **overrides})
    return Problem(base=base, parameters=fit_parameters(overrides, settings.parameters), targets=HELDOUT_TARGETS,
                   n_cycles=settings.n_cycles, n_transient=min(3, settings.n_cycles // 2))


def _conditions(settings):
    return ([(4.0, f) for f in settings.frequencies] + [(i, 10.0) for i in settings.currents]
            + [(0.4, 20.0), (4.0, 20.0), (4.0, 120.0)])


def predict(design, settings: Settings = FULL) -> dict:
    """What the paper reports besides the 10 Hz steps, from one batch-engine run: the frequency
    scan at 4 A (staircase frequency, stick-slip's loss), the 10 Hz steps against current and
    their departure from the 0.4-4 A chord (over the chord's rise), the 20 Hz steps and the
    staircase at 20 and 120 Hz (4 A)."""
    from .._engine import broadcast_design
    from .._params import set_params
    from .fit import engine_run, max_working_frequency, staircase_frequency
    from .problem import stick_margin

    conds = _conditions(settings)
    n_t = min(3, settings.n_cycles // 2)
    d = set_params(broadcast_design(design, len(conds)), **{"drive.current_max": np.array([c for c, _ in conds]),
                                                              "drive.frequency": np.array([f for _, f in conds])})
    r = engine_run(d, settings.n_cycles, n_t)
    col = {k: np.asarray(getattr(r, k)) for k in ("steady_step", "mean_velocity", "status", "staircase_index",
                                                  "staircase_departure", "staircase_visible")}
    margin = np.asarray(stick_margin(r.steps, r.rest_motion, n_t))
    nf, ni = len(settings.frequencies), len(settings.currents)
    fs = slice(0, nf)
    scan = dict(frequency=np.asarray(settings.frequencies), step=col["steady_step"][fs], speed=col["mean_velocity"][fs],
                status=col["status"][fs], margin=margin[fs], staircase_index=col["staircase_index"][fs],
                staircase_departure=col["staircase_departure"][fs], staircase_visible=col["staircase_visible"][fs])
    i = np.asarray(settings.currents)
    s = col["steady_step"][nf:nf + ni]
    lo, hi = s[int(np.argmin(i))], s[int(np.argmax(i))]
    i_lo, i_hi = i.min(), i.max()
    chord = lo + (i - i_lo) / (i_hi - i_lo) * (hi - lo)
    k20a, k20, k120 = nf + ni, nf + ni + 1, nf + ni + 2
    return dict(
        frequency_scan={k: v.tolist() for k, v in scan.items()},
        staircase_frequency_Hz=staircase_frequency(scan), max_working_frequency_Hz=max_working_frequency(scan),
        current_A=i.tolist(), step_10Hz_m=s.tolist(), status_10Hz=col["status"][nf:nf + ni].tolist(),
        chord_departure=((s - chord) / (hi - lo)).tolist(),
        step_20Hz_m={"0.4": float(col["steady_step"][k20a]), "4": float(col["steady_step"][k20])},
        status_20Hz={"0.4": int(col["status"][k20a]), "4": int(col["status"][k20])},
        staircase_20Hz=dict(index=float(col["staircase_index"][k20]), departure_m=float(col["staircase_departure"][k20]),
                            visible=bool(col["staircase_visible"][k20])),
        staircase_120Hz=dict(index=float(col["staircase_index"][k120]),
                             departure_m=float(col["staircase_departure"][k120]),
                             visible=bool(col["staircase_visible"][k120]),
                             speed_m_s=float(col["mean_velocity"][k120])))


def _clear(st):
    from .._metrics import STAIRCASE_CLEAR

    return bool(st["visible"] and st["index"] >= STAIRCASE_CLEAR)


def _near(f):
    return bool(abs(f - PAPER_F_MAX) <= F_MAX_TOLERANCE * PAPER_F_MAX)


def prediction_rows(p: dict) -> list:
    """Rows (quantity, basis, model, unit, paper, verdict) of one design's predictions ``predict``;
    basis 'fitted' for the two 10 Hz steps (the held-out fit's only data), 'predicted' for the rest."""
    from .._metrics import STAIRCASE_CLEAR

    i = p["current_A"]
    rows = []
    for cur, paper in ((0.4, 0.78e-6), (4.0, 12.7e-6)):
        if cur in i:
            s = p["step_10Hz_m"][i.index(cur)]
            rows.append((f"step at {cur:g} A, 10 Hz", "fitted", s, "m", paper,
                         "agrees" if abs(s - paper) <= 52e-9 else "misses (beyond the paper's 52 nm)"))
    for cur in ("0.4", "4"):
        rows.append((f"step at {cur} A, 20 Hz", "predicted", p["step_20Hz_m"][cur], "m",
                     "no number (Fig. 7a: clear steps)", "—"))
    st20, st120 = p["staircase_20Hz"], p["staircase_120Hz"]
    rows.append(("staircase index at 4 A, 20 Hz", "predicted", st20["index"], "1",
                 f"clear steps (index >= {STAIRCASE_CLEAR:g}, visible)", "agrees" if _clear(st20) else "misses"))
    rows.append(("staircase index at 4 A, 120 Hz", "predicted", st120["index"], "1",
                 f"a straight line (index < {STAIRCASE_CLEAR:g} or invisible)",
                 "misses" if _clear(st120) else "agrees"))
    rows.append(("mean speed at 4 A, 120 Hz", "predicted", st120["speed_m_s"], "m/s", "moves (no number)",
                 "agrees" if st120["speed_m_s"] > 0 else "misses"))
    top = p["frequency_scan"]["frequency"][-1]
    for key, what in (("staircase_frequency_Hz", "frequency where the staircase disappears (staircase_frequency)"),
                      ("max_working_frequency_Hz", "frequency where stick-slip is lost (max_working_frequency)")):
        f = p[key]
        rows.append((what + (" (a lower bound)" if f >= top else ""), "predicted", f, "Hz", PAPER_F_MAX,
                     "agrees (within 20 %)" if _near(f) else "misses (beyond 20 %)"))
    for cur, dev in zip(i, p["chord_departure"]):
        if 0.4 < cur < 4.0:
            rows.append((f"step at {cur:g} A, 10 Hz, above the 0.4-4 A chord (of the chord's rise)", "predicted",
                         dev, "1", "'nonlinear' (no number; abstract: 'good linearity')", "—"))
    return [dict(quantity=q, basis=b, model=float(m), unit=u, paper=pp, verdict=v) for q, b, m, u, pp, v in rows]


# --- the regime of a step: gross sliding or presliding ------------------------------------------

def sliding_regime(t, v, z, z_ss, samples_per_cycle: int, n_transient: int = 1, z_static=None,
                   fraction: float = 0.9) -> dict:
    """Gross sliding or presliding, from a sampled trajectory. The slider slides grossly where the
    bristle deflection has reached its steady sliding value and is loaded the way it moves:
    |z| >= ``fraction`` z_ss(v) and z v > 0 (z_ss(v) = g(v) / sigma0, docs/model.md "Friction
    options"). t, v, z, z_ss (m,): samples, cycle k from sample k * samples_per_cycle to the next.
    Over the cycles after ``n_transient``: the time in sliding per cycle (s, the mean; trapezoid
    on the indicator), its share of the cycle, max |z| (m), max |z| / z_ss(v) (at the same
    sample), max |z| / ``z_static`` (g(0) / sigma0) and the verdict ('gross sliding' where any
    steady cycle has sliding time, else 'presliding')."""
    t, v, z, z_ss = (np.asarray(a, dtype=float) for a in (t, v, z, z_ss))
    n = samples_per_cycle
    n_cycles = (t.size - 1) // n
    on = ((np.abs(z) >= fraction * z_ss) & (z * v > 0)).astype(float)
    seg = 0.5 * (on[1:] + on[:-1]) * np.diff(t)
    per_cycle = seg[:n_cycles * n].reshape(n_cycles, n).sum(axis=1)[n_transient:]
    steady = slice(n_transient * n, n_cycles * n + 1)
    zs, zss = np.abs(z[steady]), z_ss[steady]
    period = (t[n_cycles * n] - t[0]) / n_cycles
    out = dict(sliding_time_s=float(per_cycle.mean()), sliding_share=float(per_cycle.mean() / period),
               max_abs_z_m=float(zs.max()), max_z_over_z_ss=float(np.max(zs / zss)),
               regime="gross sliding" if np.any(per_cycle > 0) else "presliding")
    if z_static is not None:
        out["max_z_over_z_static"] = float(zs.max() / z_static)
    return out


def regime_of(sim, design, samples_per_cycle: int, n_transient: int = 1) -> dict:
    """``sliding_regime`` of a ``simulate`` trajectory of ``design`` (its friction law's g(v))."""
    from .._friction import friction_coefficients, stribeck

    fc = friction_coefficients(design, smooth=False)
    v = np.asarray(sim.slider_velocity)
    z_ss = np.asarray(stribeck(jnp.asarray(v), fc)) / float(fc.s0)
    z_static = float(fc.g_c + fc.g_d) / float(fc.s0)
    out = sliding_regime(sim.t, v, sim.bristle, z_ss, samples_per_cycle, n_transient, z_static)
    out.update(steady_step_m=float(sim.steady_step), z_static_m=z_static)
    return out


def regime_table(design, settings: Settings = FULL, *, current=0.4, frequency=10.0, log=print) -> dict:
    """``regime_of`` for each friction model (``settings.regime_models``) on ``design`` at one drive."""
    from .._params import set_params
    from .._simulate import simulate

    out = {}
    for model in settings.regime_models:
        d = set_params(design, **{"friction.model": model, "drive.current_max": current, "drive.frequency": frequency})
        sim = jax.jit(lambda dd: simulate(dd, settings.regime_cycles, samples_per_cycle=settings.regime_samples,
                                          track_tension=False))(d)
        out[model] = regime_of(sim, d, settings.regime_samples, n_transient=1)
        log(f"  regime at {current:g} A, {frequency:g} Hz, {model}: {out[model]['regime']}")
    return out


# --- the sensor as a candidate explanation of the straight line at 120 Hz -----------------------

# Each frequency's run: cycles and start-up cycles (the first 0.2 s at least: the sensor's own
# start-up, 6 time constants at 5 Hz, has died out) and samples per cycle.
SENSOR_RUNS = {10.0: (6, 2, 1000), 20.0: (10, 4, 600), 120.0: (48, 24, 200)}
SENSOR_BANDWIDTHS = tuple(float(b) for b in np.geomspace(2.0, 2000.0, 31))
SENSOR_AVERAGES = tuple(float(w) for w in np.geomspace(0.5e-3, 50e-3, 21))


def _sensor_windows(grid, ok):
    """[lo, hi] of the grid points where ``ok`` holds, as contiguous runs."""
    runs, start = [], None
    for k, good in enumerate(list(ok) + [False]):
        if good and start is None:
            start = k
        if not good and start is not None:
            runs.append([float(grid[start]), float(grid[k - 1])])
            start = None
    return runs


def sensor_study(design, *, current=4.0, log=print) -> dict:
    """Which sensor turns the 120 Hz trajectory into a line while 10 and 20 Hz keep clear steps:
    the staircase index (``_metrics.trace_staircase``) of each trace through a first- and a
    second-order low-pass over ``SENSOR_BANDWIDTHS`` and a moving average over ``SENSOR_AVERAGES``.
    Returns the indices, the windows where the sensor explains the paper, and the traces."""
    from .._metrics import STAIRCASE_CLEAR, sensor_trace, trace_staircase
    from .._params import set_params
    from .._simulate import simulate

    traces, raw = {}, {}
    for f, (n, n_t, spc) in SENSOR_RUNS.items():
        d = set_params(design, **{"drive.current_max": current, "drive.frequency": f})
        sim = jax.jit(lambda dd, n=n, spc=spc: simulate(dd, n, samples_per_cycle=spc, n_transient=n_t))(d)
        t, x = np.asarray(sim.t), np.asarray(sim.slider_position)
        traces[f] = (t, x, spc, n_t)
        st = trace_staircase(t, x, spc, f, n_t)
        raw[f"{f:g}"] = dict(index=float(st["index"]), departure_m=float(st["departure"]), speed_m_s=float(st["mean_speed"]),
                      simulate_index=float(sim.staircase_index), status=int(sim.status))
        log(f"  sensor study: {f:g} Hz unfiltered, staircase index {raw[f'{f:g}']['index']:.3f}")

    def indices(kind, grid):
        out = {}
        for f, (t, x, spc, n_t) in traces.items():
            rows = []
            for b in grid:
                y = (sensor_trace(t, x, b, order=kind) if kind in (1, 2) else sensor_trace(t, x, math.inf, average=b))
                st = trace_staircase(t, y, spc, f, n_t)
                rows.append((float(st["index"]), bool(st["visible"]), float(st["mean_speed"])))
            out[f] = rows
        ok = [(not (out[120.0][k][1] and out[120.0][k][0] >= STAIRCASE_CLEAR))
              and all(out[f][k][1] and out[f][k][0] >= STAIRCASE_CLEAR for f in (10.0, 20.0))
              for k in range(len(grid))]
        return dict(grid=list(grid), index={f"{f:g}": [r[0] for r in v] for f, v in out.items()},
                    visible={f"{f:g}": [r[1] for r in v] for f, v in out.items()},
                    speed_m_s={f"{f:g}": [r[2] for r in v] for f, v in out.items()},
                    explains=ok, windows=_sensor_windows(grid, ok))

    result = dict(current_A=current, unfiltered=raw,
                  low_pass_1=indices(1, SENSOR_BANDWIDTHS), low_pass_2=indices(2, SENSOR_BANDWIDTHS),
                  moving_average=indices(0, SENSOR_AVERAGES))
    return result, traces


def _pick(study, key):
    """A representative setting of a sensor: the geometric middle of its first window (or None)."""
    w = study[key]["windows"]
    return math.sqrt(w[0][0] * w[0][1]) if w else None


def plot_sensor(path_traces, path_index, study, traces):
    """Unfiltered and sensed traces at 10, 20, 120 Hz (two rows), and the index against bandwidth."""
    from .. import plotting
    from .._metrics import STAIRCASE_CLEAR, sensor_trace, trace_staircase

    bw, avg = _pick(study, "low_pass_1"), _pick(study, "moving_average")
    fig, axes = plotting.figure(2, 3, panel=(4.6, 3.4))
    for c, (f, (t, x, spc, n_t)) in enumerate(traces.items()):
        k0 = n_t * spc
        tt, xx = t[k0:] - t[k0], x[k0:]
        span = min(len(tt) - 1, 6 * spc)  # six cycles shown
        ax = axes[0, c]
        plotting.trajectory(ax, tt[:span + 1], xx[:span + 1], name="simulated (unfiltered)", rest_every=spc,
                            own_legend=False)
        ax.set_title(f"4 A, {f:g} Hz, unfiltered: index {study['unfiltered'][f'{f:g}']['index']:.2f}")
        ax = axes[1, c]
        lines = [("simulated", x, "0.6", "-")]
        title = []
        if bw is not None:
            y = sensor_trace(t, x, bw, order=1)
            lines.append((f"1st-order low-pass {bw:.0f} Hz", np.asarray(y), "C0", "-"))
            title.append(f"low-pass {float(trace_staircase(t, y, spc, f, n_t)['index']):.2f}")
        if avg is not None:
            y = sensor_trace(t, x, math.inf, average=avg)
            lines.append((f"moving average {avg * 1e3:.1f} ms", np.asarray(y), "C3", "--"))
            title.append(f"average {float(trace_staircase(t, y, spc, f, n_t)['index']):.2f}")
        for name, y, color, ls in lines:
            d = y[k0:k0 + span + 1] - x[k0]
            ds, unit = plotting.length_axis(d)
            ts, tu = plotting.scaled(tt[:span + 1], "s", lowest=-6)
            ax.plot(ts, ds, color=color, ls=ls, label=name, lw=1.0 if color == "0.6" else 1.4)
        ax.set_xlabel(plotting.label("time", tu))
        ax.set_ylabel(plotting.label("slider displacement", unit))
        ax.set_title(f"{f:g} Hz, sensed: index " + ", ".join(title))
    plotting.figure_legend(fig, axes[1, 2])
    fig.suptitle("The paper's laser sensor as a filter: 4 A, preset zhao2018 (rows: simulated; as a sensor records it)")
    plotting.savefig(fig, path_traces)

    fig, axes = plotting.figure(1, 3, panel=(4.6, 3.6))
    for ax, key, what, scale in ((axes[0], "low_pass_1", "1st-order low-pass bandwidth", 1.0),
                                 (axes[1], "low_pass_2", "2nd-order low-pass bandwidth", 1.0),
                                 (axes[2], "moving_average", "moving-average window", 1e3)):
        s = study[key]
        g = np.asarray(s["grid"]) * scale
        for f, style in (("10", "o-"), ("20", "s-"), ("120", "^-")):
            ax.semilogx(g, s["index"][f], style, ms=3, label=f"{f} Hz")
        ax.axhline(STAIRCASE_CLEAR, color="0.4", ls="-.", lw=1, label=f"clear steps above {STAIRCASE_CLEAR:g}")
        for lo, hi in s["windows"]:
            ax.axvspan(lo * scale, hi * scale, color="C2", alpha=0.15, label="explains the paper")
        ax.set_xlabel(plotting.label(what, "Hz" if scale == 1.0 else "ms"))
        ax.set_ylabel(plotting.label("staircase index of the sensed trace", "1"))
        ax.set_ylim(bottom=0.0)
        ax.legend(fontsize=7)
    fig.suptitle("Staircase index of the sensed 4 A trajectory against the sensor's bandwidth or averaging window")
    plotting.savefig(fig, path_index)


# --- the run --------------------------------------------------------------------------------------

def fitted_design(entry):
    """The design of one option set's entry of a held-out report (``report["option_sets"][name]``,
    e.g. from docs/heldout/heldout.json): the base with its overrides and its fitted values, every
    scalar a plain float (a design usable as a ``Problem``'s static, hashed base)."""
    problem = heldout_problem(entry["overrides"])
    design = design_of(problem, np.array([f["value"] for f in entry["fitted"]]))
    return jax.tree.map(lambda a: np.float64(a) if isinstance(a, jax.Array) and a.ndim == 0 else a, design)


def best_option_set(report) -> str:
    """The option set of a held-out report (``run_heldout``'s, or docs/heldout/heldout.json) that
    predicts the held-out observations best: among the sets whose fit meets both 10 Hz steps (every
    residual within 1 sigma), the one nearest the paper's straight line at 120 Hz (the smallest
    staircase index there), ties broken by the loss of stick-slip nearest the paper's 120 Hz. The
    shipped zhao2018 is calibrated on its physics (``run.DEFAULT_PHYSICS``, docs/calibration.md)."""
    fits = {n: v for n, v in report["option_sets"].items() if np.all(np.abs(v["residuals_sigma"]) < 1.0)}
    if not fits:
        raise ValueError("no option set of the report meets both 10 Hz steps")
    return min(fits, key=lambda n: (fits[n]["predictions"]["staircase_120Hz"]["index"],
                                    abs(fits[n]["predictions"]["max_working_frequency_Hz"] - PAPER_F_MAX)))


def run_heldout(out_dir, *, option_sets=None, settings: Settings = FULL, seed: int = 0, log=print) -> dict:
    """Fit each option set to the two 10 Hz steps, predict, and write heldout.md / heldout.json
    (with the sensor study's figures and the smallest step's regime where ``settings`` asks).
    ``option_sets``: names of ``OPTION_SETS`` (default all), or a {name: overrides} mapping of
    option sets of one's own."""
    from .._params import preset
    from .._validation import atomic_write, check_writable
    from .fit import fit

    out = Path(out_dir)
    names = ("heldout.md", "heldout.json") + (("sensor_traces.png", "sensor_bandwidth.png") if settings.sensor else ())
    for name in names:
        check_writable(out / name, make_parents=True)
    if option_sets is None:
        option_sets = OPTION_SETS
    elif not isinstance(option_sets, dict):
        option_sets = {name: OPTION_SETS[name] for name in option_sets}
    t0 = time.perf_counter()
    report = dict(settings=dataclasses.asdict(settings), option_sets={}, seed=seed)
    for name, overrides in option_sets.items():
        problem = heldout_problem(overrides, settings)
        log(f"msidm validate: {name}: fitting {len(problem.parameters)} values to the two 10 Hz steps")
        res = fit(problem, starts=settings.starts, seed=seed, max_steps=settings.max_steps, log=log)
        best = min(res.starts, key=lambda s: s["cost"])
        sv = np.array([])
        if settings.jacobian:  # the data's Jacobian in log parameters: how many directions the two steps see
            from .problem import data_residuals

            logv = jnp.log(jnp.asarray(res.values))
            jac = np.asarray(jax.jit(jax.jacfwd(lambda lv: data_residuals(problem, jnp.exp(lv))[0]))(logv))
            sv = np.linalg.svd(jac, compute_uv=False)
        design = design_of(problem, jnp.asarray(res.values))
        log(f"msidm validate: {name}: predicting (cost {res.cost:.3g})")
        pred = predict(design, settings)
        rows = prediction_rows(pred)
        fitted = [dict(name=p.name, value=float(v), lo=p.lo, hi=p.hi, unit=p.unit,
                       position=float(math.log(v / p.lo) / math.log(p.hi / p.lo)))
                  for p, v in zip(problem.parameters, res.values)]
        report["option_sets"][name] = dict(
            overrides=overrides, fitted=fitted, cost=res.cost, data_cost=res.data_cost,
            residuals_sigma=res.residuals.tolist(), converged=bool(best["converged"]), lm_steps=int(best["steps"]),
            singular_values=sv.tolist(), predictions=pred, rows=rows)
        # each finished option set is kept: a long run that is stopped keeps what it has
        atomic_write(out / "heldout.json", lambda tmp: tmp.write_text(json.dumps(report, indent=2, default=float)))
    log("msidm validate: the reference, preset zhao2018 (fitted to the 120 Hz loss as well)")
    ref = predict(preset("zhao2018"), settings)
    report["zhao2018"] = dict(predictions=ref, rows=prediction_rows(ref))
    if settings.regime_models:
        log("msidm validate: the smallest step's regime (0.4 A, 10 Hz, zhao2018)")
        report["regime_0.4A_10Hz"] = regime_table(preset("zhao2018"), settings, log=log)
    if settings.sensor:
        log("msidm validate: the sensor study (zhao2018, 4 A)")
        study, traces = sensor_study(preset("zhao2018"), log=log)
        report["sensor"] = study
        plot_sensor(out / "sensor_traces.png", out / "sensor_bandwidth.png", study, traces)
    report["seconds"] = time.perf_counter() - t0
    atomic_write(out / "heldout.json", lambda tmp: tmp.write_text(json.dumps(report, indent=2, default=float)))
    atomic_write(out / "heldout.md", lambda tmp: tmp.write_text(report_markdown(report)))
    log(f"msidm validate: wrote {', '.join(names)} to {out}")
    return report


def _fmt(v, unit):
    if isinstance(v, str):
        return v
    if v is None or not math.isfinite(v):
        return "—" if v is None else "nan"
    if unit == "m":
        return f"{v * 1e6:.3f} µm"
    if unit == "m/s":
        return f"{v * 1e3:.3f} mm/s"
    if unit == "Hz":
        return f"{v:.0f} Hz"
    return f"{v:.3f}"


def report_markdown(report) -> str:
    """heldout.md: per option set the fitted values and the fitted / predicted / paper table, the
    comparison over option sets, the regime of the smallest step and the sensor study."""
    from .._metrics import STAIRCASE_CLEAR

    lines = ["# Held-out validation: fitted on the two 10 Hz steps, the rest predicted", "",
             "Each option set's unknown values are fitted to the paper's 0.4 A and 4 A steps at 10 Hz only "
             "(σ = 52 nm, the weak prior 0.05 u of `msidm calibrate`, from the middle of every range); every "
             "other number is a prediction (docs/calibration.md, \"Held-out validation\").", ""]
    sets = report["option_sets"]
    if sets:
        lines += ["## Summary", "",
                  "| option set | 10 Hz steps (fitted) | 20 Hz index | 120 Hz index | 120 Hz speed | staircase frequency "
                  "| stick-slip lost | largest chord departure |", "|---|---|---:|---:|---:|---:|---:|---:|"]
        entries = [(n, v["predictions"]) for n, v in sets.items()] + [("zhao2018 (reference: fitted to 120 Hz too)",
                                                                      report["zhao2018"]["predictions"])]
        for n, p in entries:
            s = p["step_10Hz_m"]
            dev = max((abs(x) for x in p["chord_departure"]), default=float("nan"))
            top = p["frequency_scan"]["frequency"][-1]
            fs = ("≥ " if p["staircase_frequency_Hz"] >= top else "") + f"{p['staircase_frequency_Hz']:.0f} Hz"
            lines.append(f"| {n} | {s[0] * 1e6:.3f} / {s[-1] * 1e6:.3f} µm | {p['staircase_20Hz']['index']:.2f} | "
                         f"{p['staircase_120Hz']['index']:.2f} | {p['staircase_120Hz']['speed_m_s'] * 1e3:.2f} mm/s | "
                         f"{fs} | {p['max_working_frequency_Hz']:.0f} Hz | {dev:.3f} |")
        lines += ["", f"Paper: 0.780 / 12.700 µm; clear steps at 20 Hz (index ≥ {STAIRCASE_CLEAR:g}); a straight line at "
                  f"120 Hz (index < {STAIRCASE_CLEAR:g}); the staircase gone at 120 Hz; step against current "
                  "\"nonlinear\" (no number). Chord departure: (s(I) − chord(I)) / (s(4 A) − s(0.4 A)).", ""]
    for n, v in sets.items():
        lines += [f"## Option set `{n}` ({', '.join(f'{k} = {val}' for k, val in v['overrides'].items()) or 'defaults'})",
                  "", f"Fit: cost {v['cost']:.3g} (data {v['data_cost']:.3g}), residuals "
                  f"{', '.join(f'{r:+.3f}' for r in v['residuals_sigma'])} σ, {v['lm_steps']} Levenberg-Marquardt steps, "
                  f"{'converged' if v['converged'] else 'NOT converged'}"
                  + (f"; singular values of the data Jacobian (log parameters): "
                     f"{', '.join(f'{s:.3g}' for s in v['singular_values'])} (two data: the other "
                     f"{len(v['fitted']) - len(v['singular_values'])} directions are held by the prior only)"
                     if v["singular_values"] else "") + ".", "",
                  "| fitted value | value | range | position in range (log; 0.5 the prior's middle) |",
                  "|---|---:|---|---:|"]
        lines += [f"| `{f['name']}` | {f['value']:.4g} {f['unit']} | {f['lo']:g}–{f['hi']:g} | {f['position']:.2f} |"
                  for f in v["fitted"]]
        lines += ["", "| quantity | fitted or predicted | model | paper | verdict |", "|---|---|---:|---|---|"]
        lines += [f"| {r['quantity']} | {r['basis']} | {_fmt(r['model'], r['unit'])} | {_fmt(r['paper'], r['unit'])} | "
                  f"{r['verdict']} |" for r in v["rows"]]
        lines.append("")
    reg = report.get("regime_0.4A_10Hz")
    if reg:
        lines += ["## The smallest step's regime (zhao2018, 0.4 A, 10 Hz, each friction model, not re-fitted)", "",
                  "Gross sliding: |z| ≥ 0.9 z_ss(v) with z v > 0, z_ss(v) = g(v)/σ0; g(0)/σ0 the static deflection.", "",
                  "| friction model | step | regime | time in sliding per cycle | share of the cycle | max \\|z\\| | "
                  "max \\|z\\| / z_ss(v) | max \\|z\\| / (g(0)/σ0) |", "|---|---:|---|---:|---:|---:|---:|---:|"]
        for m, r in reg.items():
            lines.append(f"| `{m}` | {r['steady_step_m'] * 1e9:.1f} nm | {r['regime']} | {r['sliding_time_s'] * 1e3:.3f} ms | "
                         f"{r['sliding_share']:.2%} | {r['max_abs_z_m'] * 1e6:.3f} µm | {r['max_z_over_z_ss']:.2f} | "
                         f"{r['max_z_over_z_static']:.2f} |")
        lines.append("")
    sen = report.get("sensor")
    if sen:
        lines += ["## The sensor as a candidate explanation (zhao2018, 4 A)", "",
                  "| | 10 Hz | 20 Hz | 120 Hz |", "|---|---:|---:|---:|",
                  "| unfiltered staircase index | " + " | ".join(f"{sen['unfiltered'][f]['index']:.2f}"
                                                          for f in ("10", "20", "120")) + " |",
                  "| mean speed | " + " | ".join(f"{sen['unfiltered'][f]['speed_m_s'] * 1e3:.3f} mm/s"
                                                for f in ("10", "20", "120")) + " |", ""]
        for key, what, unit in (("low_pass_1", "1st-order low-pass", "Hz"), ("low_pass_2", "2nd-order low-pass", "Hz"),
                                ("moving_average", "moving average", "s")):
            w = sen[key]["windows"]
            text = ", ".join((f"{lo:.3g}–{hi:.3g} Hz" if unit == "Hz" else f"{lo * 1e3:.3g}–{hi * 1e3:.3g} ms")
                             for lo, hi in w) or "none in the scanned range"
            lines.append(f"- {what}: the 120 Hz trace is a line and 10, 20 Hz keep clear steps for {text}")
        lines += ["", "Figures: sensor_traces.png, sensor_bandwidth.png.", ""]
    return "\n".join(lines)
