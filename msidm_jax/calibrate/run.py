"""Calibration runs: to the paper's reported results, or to a user's measured data."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .._validation import atomic_write, check_writable
from .data import StepData, TrajectoryData
from .problem import PAPER_TARGETS, PARAMETERS, Problem, StepTarget, Targets, TrajectoryTarget

__all__ = ["paper_problem", "data_problem", "run_calibration", "DEFAULT_DATA_FIT"]

# Fitted by default against a user's step table or trajectory: the magnetic return path and the
# mechanics that set the step size (more need more data: see the identifiability report).
DEFAULT_DATA_FIT = ("coil.return_permeability", "mechanics.prestress_stiffness", "mechanics.rod_damping")


# The physics of the shipped zhao2018 preset: the paper's current-controlled amplifier (section 4) and
# the option set that predicts the held-out observations best (docs/heldout/heldout.md: eddy_diffusion,
# the rod's eddy currents lumped and the tube wall's flux diffusing through its shells).
DEFAULT_PHYSICS = {"amplifier.mode": "current", "coil.eddy": "diffusion"}


def paper_problem(base=None, n_cycles: int = 8) -> Problem:
    """Every value the paper does not give, fitted to its reported results, on ``base`` (default:
    the paper preset with ``DEFAULT_PHYSICS``)."""
    from .._params import preset, set_params

    base = set_params(preset("paper"), **DEFAULT_PHYSICS) if base is None else base
    return Problem(base=base, parameters=tuple(PARAMETERS.values()), targets=PAPER_TARGETS,
                   n_cycles=n_cycles, n_transient=_transient(n_cycles))


def _transient(n_cycles):
    """Start-up cycles left out of the steady step: 3, fewer for short runs."""
    return min(3, n_cycles // 2)


def data_problem(data, base, fit_names=DEFAULT_DATA_FIT, n_cycles: int = 8) -> Problem:
    """A problem fitting ``fit_names`` (from ``PARAMETERS``) of ``base`` to measured data; the
    first start is the base design's values."""
    unknown = [n for n in fit_names if n not in PARAMETERS]
    if unknown:
        from .._validation import did_you_mean

        raise ValueError(f"cannot fit {unknown[0]!r}{did_you_mean(unknown[0], PARAMETERS) or ''}; "
                         f"fittable: {', '.join(PARAMETERS)}")
    params = tuple(PARAMETERS[n] for n in fit_names)
    if isinstance(data, StepData):
        steps = tuple(StepTarget(float(i), float(f), float(s), float(e), str(lab or ""))
                      for i, f, s, e, lab in zip(data.current, data.frequency, data.step, data.sigma,
                                                 data.label or [""] * len(data.step)))
        return Problem(base=base, parameters=params, targets=Targets(steps=steps, name=str(data.source)),
                       n_cycles=n_cycles, n_transient=_transient(n_cycles), start_from_base=True)
    if isinstance(data, TrajectoryData):
        t = np.asarray(data.time) - float(data.time[0])
        x = np.asarray(data.displacement) - float(data.displacement[0])
        cycles = max(int(math.ceil(t[-1] * data.frequency - 1e-9)), 2)
        target = TrajectoryTarget(current=float(data.current), frequency=float(data.frequency), time=tuple(t),
                                  displacement=tuple(x), sigma=max(10e-9, 0.01 * float(np.ptp(x))), n_cycles=cycles)
        return Problem(base=base, parameters=params, targets=Targets(trajectory=target, name=str(data.source)),
                       start_from_base=True)
    raise TypeError(f"unsupported data {type(data).__name__}")


def run_calibration(problem: Problem, out_dir, *, starts: int = 4, seed: int = 0, preset_name="calibrated",
                    description="", log=print, frequency_scan=True, n_draws: int = 1000, sampler: str = "laplace",
                    chains: int = 4, warmup: int = 100, draw_check: str = "weights", adapt_rounds: int = 0):
    """Fit, analyse identifiability, write preset.toml, posterior.json, calibration.md/.json and
    identifiability.png. The posterior (``calibrate.posterior``, docs/calibration.md "Posterior"):
    ``sampler="laplace"``: ``n_draws`` draws of the Laplace approximation at the optimum, checked
    through the engine as ``draw_check`` says (``posterior.apply_check``: importance weights, or
    rejection of the draws that break a stick-slip condition, or nothing), then ``adapt_rounds``
    rounds of adaptive importance sampling (``posterior.adapt``; weights only); ``"nuts"``: NUTS
    (``calibrate.sampler``) warm-started from it, ``chains`` chains of ceil(n_draws / chains) draws
    after ``warmup`` adaptation steps."""
    from . import posterior
    from .fit import fit, identifiability
    from .report import plot_identifiability, write_preset, write_report

    out = Path(out_dir)
    for name in ("preset.toml", "posterior.json", "calibration.md", "calibration.json", "identifiability.png",
                 "starts.json"):
        check_writable(out / name, make_parents=True)  # before anything is computed
    log(f"msidm calibrate: {len(problem.parameters)} parameters ({', '.join(problem.names)}), "
        f"{starts} Levenberg-Marquardt starts")
    def save_start(k, done):
        rows = [dict(start=j + 1, cost=d["cost"], steps=d["steps"], values=dict(zip(problem.names, map(float, d["values"]))))
                for j, d in enumerate(done)]
        atomic_write(out / "starts.json", lambda tmp: tmp.write_text(json.dumps(rows, indent=2)))

    result = fit(problem, starts=starts, seed=seed, log=log, on_start=save_start)
    static = static_options(problem.base)
    write_preset(out / "preset.toml", result, name=preset_name, description=description,
                 source=f"msidm calibrate to {problem.targets.name or 'data'}", static=static)
    log(f"msidm calibrate: wrote {out / 'preset.toml'}; identifiability (Jacobian and profiles at the optimum)")
    ident = identifiability(result)
    post = posterior.laplace(result, ident, n_draws=n_draws, seed=seed)
    if sampler == "nuts":
        from .sampler import nuts

        per_chain = -(-n_draws // chains)
        log(f"msidm calibrate: NUTS, {chains} chains of {warmup} warm-up steps and {per_chain} draws, from the "
            "Laplace approximation")
        post = nuts(problem, post, chains=chains, draws=per_chain, warmup=warmup, seed=seed, log=log)
        d = post.diagnostics
        log(f"msidm calibrate: NUTS: largest R-hat {d['max_rhat']:.3f}, smallest bulk ESS {d['min_ess_bulk']:.0f}, "
            f"{d['divergences']} divergences, {d['gradient_evaluations']} gradients in {d['seconds']:.0f} s")
        what = f"{post.n_draws} NUTS draws"
    elif sampler == "laplace":
        res = None
        if adapt_rounds:
            if draw_check != "weights":
                raise ValueError(f"adapt_rounds = {adapt_rounds} needs draw_check 'weights', not {draw_check!r}")
            res = posterior.draw_residuals(problem, post.draws)  # the check's, reused by the adaptation
        post_checked = posterior.apply_check(problem, post, draw_check, log=log, residuals=res)
        post = posterior.adapt(problem, post_checked, adapt_rounds, residuals=res, seed=seed, log=log) \
            if adapt_rounds else post_checked
        what = f"{post.n_draws} draws of the Laplace approximation" + (" and adaptive importance sampling"
                                                                      if adapt_rounds else "") + (
            {"weights": ", with importance weights", "reject": ", those that break a stick-slip condition rejected"}
            .get(draw_check, ""))
    else:
        raise ValueError(f"sampler {sampler!r}: one of laplace, nuts")
    posterior.save(out / "posterior.json", post)
    log(f"msidm calibrate: wrote {out / 'posterior.json'} ({what})")
    extra = {}
    if frequency_scan:
        extra.update(mechanism_summary(result.design, log=log)[0])
    write_report(out, result, ident, extra, post=post)
    plot_identifiability(out / "identifiability.png", result, ident)
    log(f"msidm calibrate: wrote preset.toml, calibration.md, calibration.json, identifiability.png to {out}")
    return result, ident, extra, post


def static_options(design) -> dict:
    """The design's static (non-numeric) options that differ from the paper preset's: what a written
    preset must carry besides its fitted values."""
    from .._params import STATIC_OPTIONS, get_param, preset

    paper = preset("paper")
    return {k: get_param(design, k) for k in STATIC_OPTIONS if get_param(design, k) != get_param(paper, k)}


SCAN_FREQUENCIES = tuple(float(f) for f in np.round(np.geomspace(10.0, 200.0, 28), 2))


def mechanism_variants(design, *, both: bool = True) -> dict:
    """The design with each candidate mechanism of stick-slip's loss switched off: the amplifier
    (an ideal current source), the bristle (presliding) dynamics (rigid bristles, critically
    damped), and both; for a design with eddy currents also the eddy currents alone (``coil.eddy =
    'none'``, the amplifier as calibrated). The ideal source of a ``coil.eddy = 'diffusion'`` design
    has no eddy currents either: it carries no wall states (``_params``: that pair is refused), so there
    it switches off the whole electrical lag, the amplifier's and the eddy currents'."""
    from .._params import set_params

    stiff = {"friction.bristle_stiffness": 1e10,
             "friction.bristle_damping": 2 * math.sqrt(1e10 * float(design.mechanics.slider_mass))}
    ideal = {"amplifier.mode": "ideal"} | ({"coil.eddy": "none"} if design.coil.eddy == "diffusion" else {})
    out = {
        "as calibrated": design,
        "ideal current source": set_params(design, **ideal),
        "rigid bristles (no presliding dynamics)": set_params(design, **stiff),
    }
    if both:
        out["ideal source and rigid bristles"] = set_params(design, **ideal, **stiff)
    if design.coil.eddy != "none":
        out["no eddy currents"] = set_params(design, **{"coil.eddy": "none"})
    return out


def mechanism_summary(design, *, current: float = 4.0, frequencies=SCAN_FREQUENCIES, both: bool = True,
                      log=print):
    """The maximum working frequency of a design and what sets it: frequency scans with the
    amplifier and the bristle dynamics each switched off (docs/calibration.md), each by both
    criteria (the ring-down, ``max_working_frequency``; the paper's staircase, ``staircase_frequency``).
    Returns (summary: name -> text, scans: name -> ``frequency_scan`` result)."""
    from .._metrics import NO_STICK_SLIP
    from .fit import frequency_scan, max_working_frequency, staircase_frequency

    summary, scans = {}, {}
    for name, d in mechanism_variants(design, both=both).items():
        scan = scans[name] = frequency_scan(d, frequencies, current=current)
        f_max = max_working_frequency(scan)
        key = f"maximum working frequency, {name}"
        summary[key] = (f"{f_max:.0f} Hz" if np.any(scan["status"] == NO_STICK_SLIP)
                        else f"above {frequencies[-1]:.0f} Hz (stick-slip at every scanned frequency)")
        f_line = staircase_frequency(scan)
        key_line = f"staircase frequency (the paper's straight line), {name}"
        summary[key_line] = (f"{f_line:.0f} Hz" if f_line < frequencies[-1]
                             else f"above {frequencies[-1]:.0f} Hz (clear steps at every scanned frequency)")
        log(f"  {name}: maximum working frequency {summary[key]}; staircase frequency {summary[key_line]}")
    return summary, scans
