"""``msidm reproduce``: the paper's experiments regenerated with the calibrated model.

Trajectories at 10 Hz for 0.4, 1.6, 3.2 and 4 A (paper Fig. 6), the step against current over
0.4-4 A, trajectories at 20 and 120 Hz (Fig. 7), step and speed against frequency 10-200 Hz
with the mechanism that ends stick-slip (each candidate switched off), the identifiability of
the calibration, and a report (Markdown and JSON) with every number the paper reports beside the
model's value and the error (docs/calibration.md).

With a posterior of the calibration (the shipped one of ``zhao2018``, or ``posterior=FILE``) every
number is also given over its draws: the draws run as lanes of one compiled batch-engine run
(``uncertainty.predict``: draws x (currents at 10 Hz + frequencies at 4 A), the nominal current scan
in the same run), the figures carry the 50 % and 90 % bands, and the report gives each number as
median [5 %, 95 %] beside its point value (docs/calibration.md, "What the bands mean").
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ._metrics import NO_STICK_SLIP, NOT_STEADY, OK, SENSOR_RESOLUTION, STAIRCASE_CLEAR
from ._validation import atomic_write, check_writable

__all__ = ["reproduce", "PAPER", "mechanism_verdict", "paper_misses"]

# The numbers the paper reports (section 5 and the conclusions).
PAPER = dict(step_min=0.78e-6, step_max=12.7e-6, current_min=0.4, current_max=4.0, frequency=10.0,
             model_error=52e-9, resolution=740e-9, f_clear=20.0, f_max=120.0)
FIGURES = ("trajectories_10Hz.png", "step_vs_current.png", "trajectories_20_120Hz.png", "frequency_response.png",
           "identifiability.png")
# Posterior draws: through the batch engine (every band number) and through simulate() (the
# trajectories' bands, at 20 and 120 Hz), for the full run and for --quick.
DRAWS, QUICK_DRAWS = 200, 16
TRAJECTORY_DRAWS, QUICK_TRAJECTORY_DRAWS = 18, 3  # 36 and 6 lanes: whole batches of the six trajectories
BAND_FREQUENCIES = (20.0, 120.0)  # scanned exactly for the bands: the paper's Fig. 7
# The shipped presets calibrated to the paper's results (their targets are fitted, never predicted).
PAPER_CALIBRATED = ("zhao2018", "zhao2018_lugre")


def _trajectories(design, cases, n_cycles, samples):
    """simulate() for each (current, frequency): one vmapped batch (one compiled program).
    Returns (case -> Simulation, the compiled program: a batch of len(cases) designs -> Simulation)."""
    from . import _params
    from ._simulate import simulate

    batch = _params.stack_designs([_params.set_params(design, **{"drive.current_max": i, "drive.frequency": f})
                                   for i, f in cases])
    program = jax.jit(jax.vmap(lambda d: simulate(d, n_cycles, samples_per_cycle=samples)))
    sims = program(batch)
    return {case: jax.tree.map(lambda a: np.asarray(a[k]) if a is not None else None, sims)
            for k, case in enumerate(cases)}, program


def _trajectory_draws(program, design, post, cases, width):
    """The slider's position under each draw of ``post`` at each (current, frequency) of ``cases``,
    through the trajectories' own compiled ``program`` (batches of ``width`` designs, the last one
    padded): case -> (D, samples) positions, case -> the time (samples,), seconds."""
    from ._params import set_params
    from .uncertainty import draw_lanes

    t0 = time.perf_counter()
    per_case = [draw_lanes(set_params(jax.tree.map(lambda x: np.asarray(x, float)[None], design),
                                      **{"drive.current_max": np.array([i]), "drive.frequency": np.array([f])}), post)
                for i, f in cases]
    lanes = jax.tree.map(lambda *a: np.concatenate(a), *per_case)  # case-major: case k, draw s at k * D + s
    n = len(cases) * post.n_draws
    pos, t = [], []
    for k0 in range(0, n, width):
        idx = np.minimum(np.arange(k0, k0 + width), n - 1)
        sims = program(jax.tree.map(lambda a: a[idx], lanes))
        pos.append(np.asarray(sims.slider_position)[: min(width, n - k0)])
        t.append(np.asarray(sims.t)[: min(width, n - k0)])
    pos = np.concatenate(pos).reshape(len(cases), post.n_draws, -1)
    t = np.concatenate(t).reshape(len(cases), post.n_draws, -1)[:, 0]  # a case's draws share its sample times
    return ({case: pos[k] for k, case in enumerate(cases)}, {case: t[k] for k, case in enumerate(cases)},
            time.perf_counter() - t0)


def default_posterior(preset):
    """The posterior shipped with a named preset (``zhao2018``), None for other presets and files."""
    from .calibrate.posterior import preset_posterior

    try:
        return preset_posterior(str(preset))
    except ValueError:
        return None


def band_conditions(currents, frequencies):
    """The conditions of the posterior draws: every third current at 10 Hz (all of up to 7), and at
    4 A every third scanned frequency, the last and ``BAND_FREQUENCIES``. Returns (currents,
    frequencies, the engine conditions: drive.current_max and drive.frequency, currents first)."""
    currents = np.asarray(currents, float)
    cb = currents if currents.size <= 7 else currents[::3]
    fb = np.unique(np.r_[np.asarray(frequencies, float)[::3], frequencies[-1]])
    for f in BAND_FREQUENCIES:  # exactly: in place of a scanned frequency within 5 %, else added
        near = np.abs(np.log(fb / f)) < np.log(1.05)
        fb = np.unique(np.r_[fb[~near], f])
    cond = {"drive.current_max": np.r_[cb, np.full(fb.size, PAPER["current_max"])],
            "drive.frequency": np.r_[np.full(cb.size, PAPER["frequency"]), fb]}
    return cb, fb, cond


def _margin_slope(scan, f0):
    """d(stick margin)/d(log f) at f0, from the two scanned frequencies around it."""
    f, m = np.asarray(scan["frequency"]), np.asarray(scan["margin"])
    k = int(np.clip(np.searchsorted(f, f0), 1, len(f) - 1))
    return float((m[k] - m[k - 1]) / math.log(f[k] / f[k - 1]))


def reproduce(out_dir="reproduce", *, preset="zhao2018", quick=False, progress=None, log=print, posterior=None,
              draws=None, seed=0, mesh=None) -> dict:
    """Regenerate the paper's experiments with a preset; write figures, report.md and report.json.

    ``posterior``: a ``Posterior``, a posterior file or a preset name (``uncertainty.resolve_posterior``);
    default the preset's shipped one (``zhao2018``), else none. ``draws``: how many of its draws run
    (default ``DRAWS``, ``QUICK_DRAWS`` with ``quick``; 0: no bands), chosen with ``seed``; ``mesh``:
    shard the draws' lanes over devices (``lane_mesh``)."""
    from . import plotting
    from ._params import preset as load_preset
    from .calibrate.fit import identifiability, max_working_frequency, staircase_frequency
    from .calibrate.problem import PAPER_TARGETS
    from .calibrate.run import mechanism_summary, paper_problem
    from .objectives import linear_fit
    from .uncertainty import predict, resolve_posterior

    out = Path(out_dir)
    for name in FIGURES + ("report.md", "report.json"):
        check_writable(out / name, make_parents=True)  # before anything is computed
    design = load_preset(preset)
    post = default_posterior(preset) if posterior is None else resolve_posterior(posterior)
    n_draws = (QUICK_DRAWS if quick else DRAWS) if draws is None else int(draws)
    if post is not None and not 0 <= n_draws <= post.n_draws:
        raise ValueError(f"draws = {n_draws} is outside the allowed range [0, {post.n_draws}] "
                         f"(the posterior holds {post.n_draws} draws)")
    post = None if post is None or n_draws == 0 else post.predictive(n_draws, seed)
    t_start = time.perf_counter()
    stages = ["trajectories", "step vs current", "frequency response", "identifiability"]
    stages += ["trajectory bands"] if post is not None else []
    stages += ["report"]
    from tqdm import tqdm

    bar = tqdm(stages, desc="msidm reproduce", unit="stage", disable=not (progress if progress is not None else True))
    n_cycles = 3 if quick else 6
    samples = 100 if quick else 300

    bar.set_postfix_str("trajectories at 10, 20 and 120 Hz")
    cases = [(i, 10.0) for i in (0.4, 1.6, 3.2, 4.0)] + [(4.0, 20.0), (4.0, 120.0)]
    traj, traj_program = _trajectories(design, cases, n_cycles, samples)
    bar.update()

    currents = np.linspace(0.4, 4.0, 7 if quick else 19)
    freqs = np.geomspace(10.0, 200.0, 14 if quick else 28)
    pred = None
    if post is None:
        bar.set_postfix_str("step against current")
        from .calibrate.fit import current_scan

        steps_i = current_scan(design, currents, frequency=10.0, n_cycles=8, n_transient=3)["step"]
    else:
        cb, fb, cond = band_conditions(currents, freqs)
        bar.set_postfix_str(f"step against current, and {post.n_draws} posterior draws x {cb.size + fb.size} "
                            "conditions (one engine run)")
        # the nominal current scan runs as lanes of the same compiled program as the draws
        pred = predict(design, post, conditions=cond, nominal={"drive.current_max": currents,
                                                                "drive.frequency": np.full(currents.size, 10.0)},
                       n_cycles=8, n_transient=3, mesh=mesh)
        steps_i = pred.nominal["steady_step"]
    _, slope, r2, dev = (float(x) for x in linear_fit(jnp.asarray(currents), jnp.asarray(steps_i)))
    bar.update()

    bar.set_postfix_str("step and speed against frequency, each mechanism switched off")
    mech, scans = mechanism_summary(design, frequencies=freqs, both=not quick, log=lambda *a: None)
    scan = scans["as calibrated"]
    scan_ideal = scans["ideal current source"]
    scan_rigid = scans["rigid bristles (no presliding dynamics)"]
    scan_eddy = scans.get("no eddy currents")  # a design with eddy currents only
    f_max = max_working_frequency(scan)
    f_stair = staircase_frequency(scan)
    verdict = mechanism_verdict(scan_ideal, scan_rigid, eddy=design.coil.eddy == "diffusion")
    bar.update()
    bar.set_postfix_str("identifiability and sensitivities")
    problem = paper_problem(design)
    from .calibrate.fit import result_at

    fitres = result_at(problem)
    ident = identifiability(fitres, n_profile=3 if quick else 9)
    # f_max's sensitivity: at the loss condition (margin 0 at 120 Hz), d log f_max / d log p_j =
    # -(d margin / d log p_j) / (d margin / d log f).
    k_loss = len(PAPER_TARGETS.steps) + [t.lost for t in PAPER_TARGETS.stick_slip].index(True)
    tol = [t for t in PAPER_TARGETS.stick_slip if t.lost][0].tolerance
    dm_dp = ident["jacobian"][k_loss] * tol
    dm_dlogf = _margin_slope(scan, PAPER["f_max"])
    elasticity = {p.name: float(-g / dm_dlogf) if dm_dlogf != 0 else float("nan")
                  for p, g in zip(problem.parameters, dm_dp)}
    bar.update()

    traj_bands = None
    if post is not None:
        n_traj = min(post.n_draws, QUICK_TRAJECTORY_DRAWS if quick else TRAJECTORY_DRAWS)
        bar.set_postfix_str(f"trajectories at 20 and 120 Hz under {n_traj} posterior draws")
        traj_cases = [(4.0, f) for f in BAND_FREQUENCIES]
        positions, t_traj, sec = _trajectory_draws(traj_program, design, post.subset(n_traj, seed), traj_cases,
                                                   len(cases))
        traj_bands = dict(draws=n_traj, t=t_traj, positions=positions, seconds=sec)
        bar.update()

    bar.set_postfix_str("figures and report")
    bands = None if pred is None else posterior_bands(pred, cb, fb, float(design.mechanics.preload))
    _figures(out, design, traj, currents, steps_i, slope, scan, scan_ideal, scan_rigid, f_max, f_stair, fitres, ident,
             plotting, bands=bands, traj_bands=traj_bands, scan_eddy=scan_eddy)
    s_min, s_max = float(steps_i[0]), float(steps_i[-1])
    status_20 = int(scan["status"][int(np.argmin(np.abs(freqs - 20.0)))])
    # (quantity, paper, model, unit, a target of zhao2018's calibration: fitted, not predicted, there, band key)
    rows = [
        ("step at 0.4 A, 10 Hz (minimum step)", PAPER["step_min"], s_min, "m", True, "step_min"),
        ("step at 4 A, 10 Hz (maximum step)", PAPER["step_max"], s_max, "m", True, "step_max"),
        ("mean absolute step error at 0.4 and 4 A (paper's model: 52 nm)", None,
         0.5 * (abs(s_min - PAPER["step_min"]) + abs(s_max - PAPER["step_max"])), "m", True, "step_error"),
        ("step-size resolution (paper: 740 nm; read here as the step at the lowest current)", PAPER["resolution"],
         s_min, "m", True, "step_min"),
        ("maximum working frequency, old criterion (stick-slip lost: the slider still moves more than 1 % of "
         "its step over the cycle's closing window)", PAPER["f_max"], f_max, "Hz", True, "f_max"),
        (f"maximum working frequency, paper's criterion (the staircase disappears: index below {STAIRCASE_CLEAR:g} "
         f"or its departure below the {SENSOR_RESOLUTION * 1e9:.0f} nm sensor resolution; or the speed collapses)",
         PAPER["f_max"], f_stair, "Hz", False, "f_stair"),
    ]
    rows = [(q, p, m, u, basis(preset, target), key) for q, p, m, u, target, key in rows]
    staircase = {f"{f:g}": dict(index=float(traj[(4.0, f)].staircase_index),
                                departure_m=float(traj[(4.0, f)].staircase_departure),
                                visible=bool(traj[(4.0, f)].staircase_visible))
                 for f in (10.0, 20.0, 120.0)}
    report = dict(
        preset=preset, seconds=time.perf_counter() - t_start,
        paper=PAPER, steps_vs_current=dict(current_A=currents.tolist(), step_m=steps_i.tolist(),
                                          linear_r2=r2, slope_m_per_A=slope, max_deviation=dev,
                                          monotonic=bool(np.all(np.diff(steps_i) > 0))),
        frequency_response=dict(frequency_Hz=freqs.tolist(), step_m=scan["step"].tolist(),
                                speed_m_s=scan["speed"].tolist(), status=scan["status"].tolist(),
                                margin=scan["margin"].tolist(), max_working_frequency_Hz=f_max,
                                staircase_index=scan["staircase_index"].tolist(),
                                staircase_departure_m=scan["staircase_departure"].tolist(),
                                staircase_visible=scan["staircase_visible"].tolist(),
                                staircase_frequency_Hz=f_stair, staircase_threshold=STAIRCASE_CLEAR,
                                sensor_resolution_m=SENSOR_RESOLUTION,
                                ideal_source_status=scan_ideal["status"].tolist(),
                                rigid_bristles_status=scan_rigid["status"].tolist(),
                                **({} if scan_eddy is None else dict(
                                    no_eddy_status=scan_eddy["status"].tolist(),
                                    no_eddy_staircase_index=scan_eddy["staircase_index"].tolist()))),
        stick_slip_at_20Hz=status_20 in (OK, NOT_STEADY), staircase_4A=staircase,
        stick_slip_lost_at_120Hz_20pc=bool(0.8 * PAPER["f_max"] <= f_max <= 1.2 * PAPER["f_max"]),
        mechanisms=mech, mechanism_verdict=verdict, f_max_elasticity=elasticity,
        preload_needed_N=float(np.max(scan["preload_needed"])), preload_assumed_N=float(design.mechanics.preload),
        identifiability=dict(singular_values=ident["singular_values"].tolist(),
                             directions=np.asarray(ident["directions"]).tolist(),
                             parameters=list(problem.names)),
        rows=[dict(quantity=q, paper=p, model=m, unit=u, basis=b,
                   **({} if bands is None else {"posterior": bands["summary"][key]}))
              for q, p, m, u, b, key in rows],
        posterior=None if bands is None else _posterior_report(pred, post, bands, traj_bands))
    _write_report(out, report, rows)
    bar.update()
    bar.close()
    log(f"msidm reproduce: wrote {', '.join(FIGURES)}, report.md, report.json to {out} "
        f"({report['seconds']:.0f} s)")
    return report


def posterior_bands(pred, currents, frequencies, preload, paper=PAPER) -> dict:
    """Every number of the report over the draws of a ``Prediction`` at ``band_conditions``
    (currents at 10 Hz first, then frequencies at 4 A; ``preload``: the design's, N): per-draw values (``per_draw``: name -> (S,)),
    their ``uncertainty.summary`` (``summary``), the fraction of draws that meet each of the
    paper's yes/no results (``fractions``), and the bands over currents and frequencies."""
    import jax

    from ._metrics import FAILED
    from .calibrate.fit import max_working_frequency, staircase_frequency
    from .objectives import linear_fit
    from .uncertainty import band, summary

    nc = len(currents)
    f = np.asarray(frequencies, float)
    per = pred.per_draw
    steps = per["steady_step"][:, :nc]
    fr = {k: v[:, nc:] for k, v in per.items()}
    scans = [dict(frequency=f, status=fr["status"][s], margin=fr["margin"][s], speed=fr["mean_velocity"][s],
                  staircase_index=fr["staircase_index"][s], staircase_visible=np.nan_to_num(fr["staircase_visible"][s]) > 0.5)
             for s in range(pred.n_draws)]
    f_max = np.array([max_working_frequency(sc) for sc in scans])
    f_stair = np.array([staircase_frequency(sc) for sc in scans])
    r2 = np.asarray(jax.vmap(lambda st: linear_fit(jnp.asarray(currents), st)[2])(jnp.asarray(steps)))
    at = {g: int(np.argmin(np.abs(f - g))) for g in (10.0, 20.0, 120.0)}
    index = {f"{g:g}": fr["staircase_index"][:, k] for g, k in at.items()}
    visible = {f"{g:g}": np.nan_to_num(fr["staircase_visible"][:, k]) > 0.5 for g, k in at.items()}
    ok = ~np.isin(per["status"], FAILED).any(axis=1)  # the draws with a result at every condition
    draws = dict(step_min=steps[:, 0], step_max=steps[:, -1],
                 step_error=0.5 * (np.abs(steps[:, 0] - paper["step_min"]) + np.abs(steps[:, -1] - paper["step_max"])),
                 f_max=np.where(ok, f_max, np.nan), f_stair=np.where(ok, f_stair, np.nan), linear_r2=r2,
                 preload_needed=np.nanmax(np.where(np.isfinite(fr["preload_needed"]), fr["preload_needed"], -np.inf),
                                          axis=1),
                 **{f"staircase_index_{k}": v for k, v in index.items()})
    draws["preload_needed"] = np.where(np.isfinite(draws["preload_needed"]), draws["preload_needed"], np.nan)
    status20 = fr["status"][:, at[20.0]]
    top = float(f[-1])
    fractions = dict(
        monotonic=float(np.mean(np.all(np.diff(steps, axis=1) > 0, axis=1))),
        stick_slip_at_20Hz=float(np.mean(np.isin(status20, (OK, NOT_STEADY)))),
        stick_slip_lost_at_120Hz_20pc=float(np.mean((0.8 * paper["f_max"] <= f_max) & (f_max <= 1.2 * paper["f_max"]))),
        stick_slip_at_every_frequency=float(np.mean(f_max >= top)),
        staircase_at_every_frequency=float(np.mean(f_stair >= top)),
        preload_kept=float(np.mean(draws["preload_needed"] <= preload)),
        # how many draws still meet both fitted 10 Hz steps within 2 sigma (the paper's 52 nm model error)
        steps_within_2sigma=float(np.mean((np.abs(steps[:, 0] - paper["step_min"]) <= 2 * paper["model_error"])
                                          & (np.abs(steps[:, -1] - paper["step_max"]) <= 2 * paper["model_error"]))),
        **{f"clear_steps_{k}Hz": float(np.mean((index[k] >= STAIRCASE_CLEAR) & visible[k])) for k in index},
        **{f"{k}_fraction": v for k, v in
           ((k, float(np.mean(v))) for k, v in pred.fractions().items())})
    speed = np.abs(fr["mean_velocity"])
    return dict(per_draw=draws, summary={k: summary(v) for k, v in draws.items()}, fractions=fractions,
                currents=np.asarray(currents, float), frequencies=f, step_vs_current=band(steps),
                frequency_step=band(fr["steady_step"]), frequency_speed=band(speed),
                frequency_index=band(fr["staircase_index"]),
                frequency_no_stick_slip=np.mean(fr["status"] == NO_STICK_SLIP, axis=0),
                frequency_failed=np.mean(np.isin(fr["status"], FAILED), axis=0))


def _posterior_report(pred, post, bands, traj_bands) -> dict:
    """The report's ``posterior`` block: what ran (draws, lanes, seconds) and every band, JSON-able."""
    def arr(b):
        return {k: np.asarray(v).tolist() for k, v in b.items()}

    return dict(
        source=post.source, method=post.method, parameters=list(post.names), draws=pred.n_draws,
        resampled=dict(pred.resampled),
        lanes=pred.lanes, draw_lanes=pred.n_draws * pred.n_conditions, nominal_lanes=pred.lanes - pred.n_draws * pred.n_conditions,
        conditions=dict(current_A=bands["currents"].tolist(), frequency_Hz=bands["frequencies"].tolist()),
        n_cycles=pred.n_cycles, n_transient=pred.n_transient, compile_seconds=pred.compile_seconds,
        seconds=pred.seconds, summary=bands["summary"], fractions=bands["fractions"],
        per_draw={k: np.asarray(v).tolist() for k, v in bands["per_draw"].items()},
        step_vs_current=arr(bands["step_vs_current"]),
        frequency_response=dict(step_m=arr(bands["frequency_step"]), speed_m_s=arr(bands["frequency_speed"]),
                                staircase_index=arr(bands["frequency_index"]),
                                no_stick_slip_fraction=bands["frequency_no_stick_slip"].tolist(),
                                failed_fraction=bands["frequency_failed"].tolist()),
        trajectories=None if traj_bands is None else dict(draws=traj_bands["draws"], seconds=traj_bands["seconds"],
                                                          frequencies_Hz=list(BAND_FREQUENCIES)))


def mechanism_verdict(scan_ideal, scan_rigid, eddy: bool = False) -> str:
    """Which mechanism ends stick-slip, from the frequency scans (``calibrate.run.mechanism_summary``)
    with the amplifier (an ideal current source) and the bristle dynamics (rigid bristles) each switched off
    (``eddy``: the ideal source's scan has no eddy currents either, coil.eddy = 'diffusion')."""
    from .calibrate.fit import max_working_frequency

    src = "an ideal current source" + (" and no eddy currents" if eddy else "")
    lag = "the amplifier's lag and the eddy currents" if eddy else "the amplifier's lag"
    lost_ideal = bool(np.any(scan_ideal["status"] == NO_STICK_SLIP))
    lost_rigid = bool(np.any(scan_rigid["status"] == NO_STICK_SLIP))
    top = float(scan_ideal["frequency"][-1])
    if lost_ideal and not lost_rigid:
        return (f"The friction's presliding (bristle) dynamics: with {src} stick-slip is still lost "
                f"above {max_working_frequency(scan_ideal):.0f} Hz, with rigid bristles it holds up to {top:.0f} Hz.")
    if lost_rigid and not lost_ideal:
        return (f"The coil and amplifier{' with the eddy currents' if eddy else ''}: with rigid bristles stick-slip "
                f"is still lost above {max_working_frequency(scan_rigid):.0f} Hz, with {src} it holds up to {top:.0f} Hz.")
    if lost_rigid and lost_ideal:
        return (f"Neither alone: stick-slip is lost with {src} (above "
                f"{max_working_frequency(scan_ideal):.0f} Hz) and with rigid bristles (above "
                f"{max_working_frequency(scan_rigid):.0f} Hz).")
    return (f"Both together: switching off either {lag} or the bristle dynamics keeps stick-slip "
            f"up to {top:.0f} Hz.")


def f_max_text(report):
    return f"{report['frequency_response']['max_working_frequency_Hz']:.0f} Hz"


def basis(preset, target: bool) -> str:
    """'fitted' for a number the preset was calibrated to (zhao2018 and zhao2018_lugre: the paper's
    targets, calibrate.problem.PAPER_TARGETS), else 'predicted': a fitted number is never a prediction."""
    return "fitted (a calibration target)" if target and preset in PAPER_CALIBRATED else "predicted"


def _fmt(v, unit):
    if v is None:
        return "—"
    if unit == "m":
        return f"{v * 1e6:.3f} µm" if abs(v) >= 1e-7 else f"{v * 1e9:.1f} nm"
    return f"{v:.0f} {unit}"


def _band(summary, unit) -> str:
    """'median [5 %, 95 %]' of a ``uncertainty.summary`` in the report's units."""
    from .uncertainty import format_band

    if unit == "1":
        return format_band(summary, lambda v: f"{v:.3f}")
    return format_band(summary, lambda v: _fmt(v, unit))


def _pct(x) -> str:
    return f"{100 * x:.0f} % of draws"


def _write_report(out, report, rows):
    post = report.get("posterior")
    head = "| quantity | paper | model | error | fitted or predicted |" + (
        " over the posterior: median [5 %, 95 %] |" if post else "")
    lines = [f"# The paper's experiments with preset `{report['preset']}`", "",
             "Zhao (2018), section 5, against the model (`msidm reproduce`). Steps: mean step per cycle after the "
             "start-up cycles, measured between rest instants."
             + (f" The last column: the same number under {post['draws']} draws of the calibration's posterior "
                "(section \"Over the posterior\"); for a fitted number its spread, not a prediction." if post else ""),
             "", head, "|---|---:|---:|---:|---|" + ("---|" if post else "")]

    def cell(text):
        return f" {text} |" if post else ""

    for (q, p, m, u, b, key), row in zip(rows, report["rows"]):
        err = "" if p is None else (f"{(m - p) * 1e9:+.1f} nm ({(m - p) / p:+.1%})" if u == "m" else f"{(m - p) / p:+.1%}")
        band = ""
        if post:
            band = _band(row["posterior"], u) + (" (spread of a fitted number)" if b.startswith("fitted") else "")
            if key == "f_stair" and post["fractions"]["staircase_at_every_frequency"] > 0:
                band += (f"; ≥ {post['conditions']['frequency_Hz'][-1]:.0f} Hz (clear steps at every scanned "
                         f"frequency) in {_pct(post['fractions']['staircase_at_every_frequency'])}")
        lines.append(f"| {q} | {_fmt(p, u)} | {_fmt(m, u)} | {err} | {b} |" + cell(band))
    sc = report["steps_vs_current"]
    calibrated = report["preset"] in PAPER_CALIBRATED
    one_sided = "a one-sided condition of the calibration" if calibrated else "predicted"
    fr_ = post["fractions"] if post else {}
    sm = post["summary"] if post else {}
    lines += [f"| step grows monotonically with current over 0.4-4 A | yes | {'yes' if sc['monotonic'] else 'NO'} | | predicted |"
              + cell(post and f"yes in {_pct(fr_['monotonic'])}"),
              f"| linearity of step against current (paper, section 5: 'the change of step-size is nonlinear') | — | R² = {sc['linear_r2']:.4f} | | predicted |"
              + cell(post and f"R² = {_band(sm['linear_r2'], '1')} (on {len(post['conditions']['current_A'])} currents)"),
              f"| clear stick-slip steps at 20 Hz (4 A) | yes | {'yes' if report['stick_slip_at_20Hz'] else 'NO'} | | {one_sided} |"
              + cell(post and f"yes in {_pct(fr_['stick_slip_at_20Hz'])}"),
              f"| stick-slip lost at 120 Hz ± 20 % (4 A; the maximum working frequency in 96-144 Hz) | yes | "
              f"{'yes' if report['stick_slip_lost_at_120Hz_20pc'] else 'NO'} ({f_max_text(report)}) | | {basis(report['preset'], True)} |"
              + cell(post and f"yes in {_pct(fr_['stick_slip_lost_at_120Hz_20pc'])} (spread of a fitted result)"),
              f"| preload needed to keep the rod in contact (assumed {report['preload_assumed_N']:.0f} N) | — | "
              f"{report['preload_needed_N']:.0f} N ({'kept' if report['preload_needed_N'] <= report['preload_assumed_N'] else 'LOST'}) | | predicted |"
              + cell(post and f"{_band(sm['preload_needed'], 'N')}; kept in {_pct(fr_['preload_kept'])}"),
              "", "## Clear steps or a straight line (the paper's criterion, Fig. 7b)", "",
              "The staircase index (docs/model.md): the slider's largest departure from the straight line through "
              "its steady motion, over the step; 0.5 for a clean staircase, 0 for a straight line (above 0.5: "
              f"the slider slips back within a cycle). Steps are clear while it is at least {STAIRCASE_CLEAR:g} and "
              f"the departure exceeds the laser sensor's {SENSOR_RESOLUTION * 1e9:.0f} nm resolution (paper, section 4).",
              "", "| 4 A | staircase index | departure | visible to the sensor |"
              + (" over the posterior: index median [5 %, 95 %] | draws with clear steps |" if post else ""),
              "|---|---:|---:|---|" + ("---:|---:|" if post else "")]
    lines += [f"| {f} Hz | {v['index']:.3f} | {_fmt(v['departure_m'], 'm')} | {'yes' if v['visible'] else 'no'} |"
              + (cell(_band(sm[f'staircase_index_{f}'], '1')) + cell(_pct(fr_[f'clear_steps_{f}Hz'])) if post else "")
              for f, v in report["staircase_4A"].items()]
    fr = report["frequency_response"]
    at120 = report["staircase_4A"]["120"]
    clear120 = at120["visible"] and at120["index"] >= STAIRCASE_CLEAR
    lines += ["", f"The paper sees a straight line at 120 Hz. By the old criterion the model's maximum working "
              f"frequency is {f_max_text(report)}; by the paper's own criterion it is "
              f"{fr['staircase_frequency_Hz']:.0f} Hz"
              + (" (a lower bound: the staircase never disappears in the scan)"
                 if fr["staircase_frequency_Hz"] >= fr["frequency_Hz"][-1] else "")
              + ". " + (f"At 120 Hz the model still shows clear steps (index {at120['index']:.2f}, departure "
                        f"{_fmt(at120['departure_m'], 'm')}, far above the sensor's resolution): it does not "
                        "reproduce the paper's straight line." if clear120 else
                        f"At 120 Hz the model's staircase has disappeared (index {at120['index']:.2f}, departure "
                        f"{_fmt(at120['departure_m'], 'm')}), as in the paper.")
              + (f" Over the posterior, {_pct(fr_['clear_steps_120Hz'])} still make clear steps at 120 Hz." if post else ""),
              "", "| frequency | step | speed | staircase index | departure |", "|---:|---:|---:|---:|---:|"]
    lines += [f"| {f:.1f} Hz | {_fmt(st, 'm')} | {sp * 1e3:.3f} mm/s | {ix:.3f} | {_fmt(dp, 'm')} |"
              for f, st, sp, ix, dp in zip(fr["frequency_Hz"], fr["step_m"], fr["speed_m_s"], fr["staircase_index"],
                                           fr["staircase_departure_m"])]
    if post:
        lines += _posterior_section(post)
    lines += ["", "## What ends stick-slip", "", report["mechanism_verdict"], ""]
    if report["mechanisms"]:
        lines += [f"- {k}: {v}" for k, v in report["mechanisms"].items()]
    lines += ["", "Sensitivity of the maximum working frequency to the fitted parameters (elasticity "
              "d log f_max / d log p at 120 Hz):", "", "| parameter | elasticity |", "|---|---:|"]
    lines += [f"| {k} | {v:+.3f} |" for k, v in sorted(report["f_max_elasticity"].items(), key=lambda kv: -abs(kv[1]))]
    lines += ["", "Figures: " + ", ".join(FIGURES) + ".", ""]
    atomic_write(out / "report.md", lambda tmp: tmp.write_bytes("\n".join(lines).encode()))
    atomic_write(out / "report.json", lambda tmp: tmp.write_bytes(json.dumps(report, indent=2, default=float).encode()))


def _posterior_section(post) -> list:
    """report.md's section on the posterior draws: what ran, and the bands over frequency."""
    fr, c = post["frequency_response"], post["conditions"]
    traj = post["trajectories"]
    lines = ["", "## Over the posterior (posterior predictive bands)", "",
             f"Posterior: {post['source'] or 'unnamed'} ({post['method']}; {len(post['parameters'])} fitted values: "
             f"{', '.join(post['parameters'])}). {post['draws']} draws, each the design with its fitted values set to "
             f"the draw, at {len(c['current_A'])} currents (10 Hz) and {len(c['frequency_Hz'])} frequencies (4 A): "
             f"{post['draw_lanes']} lanes, plus the {post['nominal_lanes']} lanes of the nominal current scan, in one "
             f"compiled batch-engine run ({post['n_cycles']} cycles, the first {post['n_transient']} left out): "
             f"{post['compile_seconds']:.1f} s to compile, {post['seconds']:.1f} s to run."
             + (f" Trajectory bands: {traj['draws']} draws at 4 A, "
                + " and ".join(f"{f:g}" for f in traj["frequencies_Hz"])
                + f" Hz, through the trajectories' own simulate() program ({traj['seconds']:.1f} s)." if traj else ""),
             "",
             "Every band is over the draws that have a result (status not failed; "
             f"{100 * post['fractions']['failed_fraction']:.1f} % of the draw lanes failed): the median, the 50 % band "
             "[25 %, 75 %] and the 90 % band [5 %, 95 %]. It says how far the numbers move within what the paper's "
             "results leave open (the posterior: the data through the engine plus a prior of the documented "
             "ranges); a fitted number's spread is the fit's own tolerance together with the directions the data do "
             "not see, not a prediction (docs/calibration.md, \"What the bands mean\"). "
             f"{_pct(post['fractions']['steps_within_2sigma'])} meet both fitted 10 Hz steps within 2 σ "
             "(104 nm). " + _resampling_text(post.get("resampled") or {}), "",
             "| frequency (4 A) | step | speed | staircase index | draws without stick-slip |",
             "|---:|---:|---:|---:|---:|"]

    def at(b, k):
        return {q: b[q][k] for q in ("median", "q05", "q95")} | {"n": b["n"][k]}

    for k, f in enumerate(c["frequency_Hz"]):
        lines.append(f"| {f:.1f} Hz | {_band(at(fr['step_m'], k), 'm')} | {_speed_band(at(fr['speed_m_s'], k))} | "
                     f"{_band(at(fr['staircase_index'], k), '1')} | {100 * fr['no_stick_slip_fraction'][k]:.0f} % |")
    return lines


def _resampling_text(r) -> str:
    """What the draws are: Laplace draws resampled by their importance weights, or taken as they are."""
    if r:
        return (f"The draws are {r['draws']} resampled, in proportion to their importance weights (the exact "
                f"posterior over the Laplace normal, from the engine check of the posterior's {r['of']} draws), "
                f"from the posterior's draws: {r['distinct']} distinct, the weights' effective sample size "
                f"{r['weights_ess']:.1f}. The bands are then the engine-corrected posterior's, up to a Monte-Carlo "
                "error that so few effective draws make large: read the 5 % and 95 % ends as rough.")
    return ("The draws are the posterior's as they are (no importance weights): a Laplace approximation's cover the "
            "directions the data do not see over their whole prior, where the model is no longer linear in them, "
            "so many break the data the fit met and the bands are wider than the data alone allow.")


def _speed_band(s):
    from .uncertainty import format_band

    return format_band(s, lambda v: f"{v * 1e3:.3f}") + " mm/s"


def _figures(out, design, traj, currents, steps_i, slope, scan, scan_ideal, scan_rigid, f_max, f_stair, fitres, ident,
             plotting, bands=None, traj_bands=None, scan_eddy=None):
    from .calibrate.report import plot_identifiability

    samples = None
    fig, axes = plotting.figure(2, 2)
    for ax, i in zip(np.ravel(axes), (0.4, 1.6, 3.2, 4.0)):
        s = traj[(i, 10.0)]
        samples = samples or (len(s.t) - 1) // len(s.steps)
        twin = plotting.trajectory(ax, s.t, s.slider_position, {"commanded current": s.current,
                                                                "coil current": s.coil_current},
                                   rest_every=samples, own_legend=False)
        ax.set_title(f"{i:g} A, 10 Hz: step {float(s.steady_step) * 1e6:.3g} µm")
    plotting.figure_legend(fig, ax, twin)
    fig.suptitle("Slider trajectories at 10 Hz (paper Fig. 6: 0.78 µm at 0.4 A, 12.7 µm at 4 A)")
    plotting.savefig(fig, out / "trajectories_10Hz.png")

    fig, ax = plotting.figure()
    if bands is not None:
        plotting.bands(ax, bands["currents"], bands["step_vs_current"], scale=1e-6, color="C0",
                       label=f"posterior ({len(bands['per_draw']['step_min'])} draws)")
    ax.plot(currents, steps_i * 1e6, "o-", color="C0", label="model (10 Hz)")
    ax.plot([PAPER["current_min"], PAPER["current_max"]], [PAPER["step_min"] * 1e6, PAPER["step_max"] * 1e6], "s",
            color="k", ms=7, mfc="none", label="paper (experiment)")
    ax.set_xlabel(plotting.label("peak current", "A"))
    ax.set_ylabel(plotting.label("step per cycle", "µm"))
    ax.set_title(f"Step against current (slope {slope * 1e6:.2f} µm/A)")
    ax.legend()
    plotting.savefig(fig, out / "step_vs_current.png")

    fig, axes = plotting.figure(1, 2)
    for ax, f in zip(axes, (20.0, 120.0)):
        s = traj[(4.0, f)]
        n = (len(s.t) - 1) // len(s.steps)
        unit = None
        if traj_bands is not None:
            # the draws' displacement x(t) - x(0), its 50 % and 90 % bands at every sample time
            from .uncertainty import band

            pos = np.asarray(traj_bands["positions"][(4.0, f)])
            d = pos - pos[:, :1]
            _, unit = plotting.length_axis(np.asarray(s.slider_position) - float(s.slider_position[0]))
            ts, _ = plotting.scaled(np.asarray(traj_bands["t"][(4.0, f)]), "s", lowest=-6)
            plotting.bands(ax, ts, band(plotting.to_unit(d, unit, "m")), color="C0",
                           label=f"posterior ({traj_bands['draws']} draws)")
        twin = plotting.trajectory(ax, s.t, s.slider_position, {"commanded current": s.current,
                                                                "coil current": s.coil_current},
                                   rest_every=n, own_legend=False, unit=unit)
        state = {OK: "stick-slip", NOT_STEADY: "stick-slip, steps not settled",
                 NO_STICK_SLIP: "no stick-slip"}.get(int(s.status), "failed")
        ax.set_title(f"4 A, {f:g} Hz: {state}, staircase index {float(s.staircase_index):.2f}")
    plotting.figure_legend(fig, ax, twin)
    fig.suptitle("Trajectories at 20 and 120 Hz (paper Fig. 7: clear steps at 20 Hz, a straight line at 120 Hz)"
                 + ("" if traj_bands is None else "; shaded: the posterior's 50 % and 90 % bands"))
    plotting.savefig(fig, out / "trajectories_20_120Hz.png")

    fig, (a1, a2, a3) = plotting.figure(1, 3)
    if bands is not None:
        lab = f"as calibrated, posterior ({len(bands['per_draw']['step_min'])} draws)"
        plotting.bands(a1, bands["frequencies"], bands["frequency_step"], scale=1e-6, color="C0", label=lab)
        plotting.bands(a2, bands["frequencies"], bands["frequency_speed"], scale=1e-3, color="C0", label=lab)
        plotting.bands(a3, bands["frequencies"], bands["frequency_index"], color="C0", label=lab)
    ideal_name = "ideal current source" + (", no eddy currents" if design.coil.eddy == "diffusion" else "")
    curves = [(scan, "as calibrated", "o-"), (scan_ideal, ideal_name, "^--"), (scan_rigid, "rigid bristles", "s:")]
    if scan_eddy is not None:
        curves.append((scan_eddy, "no eddy currents", "d-."))
    for sc, name, style in curves:
        lost = sc["status"] == NO_STICK_SLIP
        line, = a1.semilogx(sc["frequency"], sc["step"] * 1e6, style, ms=3.5, label=name)
        a1.semilogx(sc["frequency"][lost], sc["step"][lost] * 1e6, "x", color=line.get_color(), ms=7)
        a2.loglog(sc["frequency"], np.abs(sc["speed"]) * 1e3, style, ms=3.5, label=name, color=line.get_color())
        a3.semilogx(sc["frequency"], sc["staircase_index"], style, ms=3.5, label=name, color=line.get_color())
    a3.axhline(STAIRCASE_CLEAR, color="0.5", ls="-.", lw=1, label=f"no clear steps below {STAIRCASE_CLEAR:g}")
    a3.axhline(0.5, color="0.7", ls=":", lw=1, label="a clean staircase (0.5)")
    a3.axvline(f_stair, color="C2", ls="--", lw=1, label=f"model: clear steps up to {f_stair:.0f} Hz")
    a3.set_ylabel(plotting.label("staircase index (departure / step)", "1"))
    a3.set_ylim(bottom=0.0)
    for a in (a1, a2, a3):
        a.axvline(PAPER["f_max"], color="k", ls=":", lw=1, label="paper: 120 Hz limit")
        a.axvline(f_max, color="C3", ls="--", lw=1, label=f"model: stick-slip up to {f_max:.0f} Hz")
        a.set_xlabel(plotting.label("drive frequency", "Hz"))
    a1.set_ylabel(plotting.label("step per cycle (x: no stick-slip)", "µm"))
    a2.set_ylabel(plotting.label("mean speed", "mm/s"))
    a1.legend(fontsize=7)
    a2.legend(fontsize=7)
    a3.legend(fontsize=7)
    fig.suptitle("Step, speed and staircase index against frequency at 4 A"
                 + ("" if bands is None else "; shaded: the posterior's 50 % and 90 % bands"))
    plotting.savefig(fig, out / "frequency_response.png")

    plot_identifiability(out / "identifiability.png", fitres, ident)


def paper_misses(report) -> list:
    """The paper's reported results that a ``reproduce`` report misses (empty: all met), one
    phrase each: the steps at the lowest and highest current (10 Hz) within the paper's own model
    error (52 nm) of what it measured, the step growing monotonically with current, clear
    stick-slip at 20 Hz, stick-slip lost at 120 Hz +- 20 %, the preload keeping the rod in
    contact, and the straight line at 120 Hz (the staircase index below STAIRCASE_CLEAR or its
    departure below the sensor's resolution). ``msidm reproduce`` exits 5 when this is not empty."""
    tol = PAPER["model_error"]
    steps = report["steps_vs_current"]["step_m"]
    misses = [f"{what} {model * 1e6:.3f} µm, {abs(model - paper) * 1e9:.0f} nm from the paper's {paper * 1e6:.3f} µm "
              f"(more than its {tol * 1e9:.0f} nm model error)"
              for what, model, paper in (("step at the lowest current", steps[0], PAPER["step_min"]),
                                         ("step at the highest current", steps[-1], PAPER["step_max"]))
              if not abs(model - paper) <= tol]
    if not report["steps_vs_current"]["monotonic"]:
        misses.append("the step does not grow monotonically with current")
    if not report["stick_slip_at_20Hz"]:
        misses.append("no clear stick-slip at 20 Hz")
    if not report["stick_slip_lost_at_120Hz_20pc"]:
        misses.append(f"maximum working frequency {f_max_text(report)}, not 120 Hz +- 20 %")
    at120 = report["staircase_4A"]["120"]
    if at120["visible"] and at120["index"] >= STAIRCASE_CLEAR:
        misses.append(f"at 120 Hz the model makes clear steps (staircase index {at120['index']:.2f}, departure "
                      f"{at120['departure_m'] * 1e6:.1f} µm) where the paper saw a straight line")
    if not report["preload_needed_N"] <= report["preload_assumed_N"]:
        misses.append(f"the rod loses contact: preload needed {report['preload_needed_N']:.0f} N > "
                      f"{report['preload_assumed_N']:.0f} N assumed")
    return misses
