"""Running a problem: Adam on all starts together, verification at tight tolerance, the outputs.

Adam with a warm-up/cosine schedule runs on a batch of starts together (``jax.vmap``); the final
designs are re-simulated at tight tolerance (``objectives.TIGHT``) and those numbers are reported
(``report`` writes them).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import objectives as ob
from .envelope import CONSTRAINED_ORDER, envelope_usage
from .problem import (Problem, drawn_values, enforced, from_design, loss_terms, metric_value, robust_terms,
                      term_label, to_design)
from .robust import summarize
from .._params import get_param
from . import report


def _schedule(problem: Problem):
    lr, n = problem.learning_rate, problem.steps
    if problem.schedule == "constant":
        return optax.constant_schedule(lr)
    if problem.schedule == "exponential":
        return optax.exponential_decay(lr, transition_steps=max(n, 1), decay_rate=0.1)
    return optax.warmup_cosine_decay_schedule(0.1 * lr, lr, min(problem.warmup, max(n - 1, 0)), max(n, 1),
                                              end_value=0.02 * lr)


def start_points(problem: Problem):
    """(u0 (B, n), weights (B, n_obj)): the baseline first, then random starts around it."""
    u_base = from_design(problem, problem.baseline)
    rng = np.random.default_rng(problem.seed)
    n_obj = len(problem.objectives)
    if problem.pareto_weights is not None:
        ws = [(w, 1.0 - w) for w in problem.pareto_weights]
        per = problem.starts
        u0, wts = [], []
        for w in ws:
            for s in range(per):
                u0.append(u_base if s == 0 else u_base + problem.spread * rng.standard_normal(u_base.shape))
                wts.append(w)
        return jnp.asarray(np.array(u0)), jnp.asarray(np.array(wts))
    u0 = [u_base] + [u_base + problem.spread * rng.standard_normal(u_base.shape) for _ in range(problem.starts - 1)]
    return jnp.asarray(np.array(u0)), jnp.ones((len(u0), n_obj))


@dataclasses.dataclass
class Result:
    problem: Problem
    u: Any              # (B, n) final coordinates
    best_u: Any         # (B, n) best iterate of each start
    best_loss: Any      # (B,)
    weights: Any        # (B, n_obj)
    history: dict       # loss (steps, B), objectives (steps, B, n_obj), constraints, values (steps, B, n)
    seconds: float
    compile_seconds: float

    def iteration(self, i):
        """The history row of start i's chosen iterate (its loss equals best_loss)."""
        return int(np.argmin(np.abs(self.history["loss"][:, i] - self.best_loss[i])))


_W_ITER, _W_LOSS, _W_TIME = 9, 16, 11  # column widths of the progress log


def progress_header(n_starts: int) -> str:
    """The progress log's header: the Adam iteration, each start's loss (dimensionless: weighted
    log-objectives + penalties) and the wall time since the first step (compile included)."""
    return (f"  {'iteration':>{_W_ITER}}" + "".join(f"  {f'start {s} loss (–)':>{_W_LOSS}}" for s in range(n_starts))
            + f"  {'elapsed (s)':>{_W_TIME}}")


def run_adam(problem: Problem, *, log=print) -> Result:
    """Run Adam on all starts together; returns the history and the best iterate of each start."""
    u, weights = start_points(problem)
    opt = optax.adam(_schedule(problem))
    state = opt.init(u)
    loss = lambda uu, w: loss_terms(problem, uu, w)  # noqa: E731
    # diffrax.ForwardMode (fidelity mode "forward") is forward-differentiable only: jacfwd, one tangent per variable
    value_and_grad = ob.forward_value_and_grad if problem.fidelity.mode == "forward" else jax.value_and_grad
    vg = jax.vmap(value_and_grad(loss, has_aux=True))

    @jax.jit
    def step(u, state, weights):
        (loss, aux), g = vg(u, weights)
        ok = jnp.isfinite(loss)
        g = jnp.where(ok[:, None] & jnp.isfinite(g), g, 0.0)
        g_raw = g
        if problem.clip > 0:
            # Per start: a penalty's huge early gradient would otherwise sit in Adam's momentum for
            # tens of steps and carry the start far past the optimum (seen in problem a).
            norm = jnp.linalg.norm(g, axis=1, keepdims=True)
            g = g * jnp.minimum(1.0, problem.clip / jnp.maximum(norm, 1e-300))
        updates, state = opt.update(g, state, u)
        u_new = jnp.where(ok[:, None], u + updates, u)
        return u_new, state, loss, aux, g_raw

    hist = {"loss": [], "objectives": [], "constraints": [], "values": [], "grad_norm": []}
    best_u, best_loss = np.array(u), np.full(u.shape[0], np.inf)
    feas_u, feas_loss = np.array(u), np.full(u.shape[0], np.inf)  # best iterate meeting the constraints
    applies = set(enforced(problem, problem.baseline))  # and the validity limits (static: the amplifier mode)
    limit_cols = [j for j, name in enumerate(problem.validity) if name in applies]
    t0 = time.perf_counter()
    compile_s = 0.0
    for it in range(problem.steps + 1):
        u_prev = np.array(u)
        u, state, loss, aux, g = step(u, state, weights)
        loss = np.asarray(loss)
        if it == 0:
            compile_s = time.perf_counter() - t0
        better = np.isfinite(loss) & (loss < best_loss)
        best_loss = np.where(better, loss, best_loss)
        best_u[better] = u_prev[better]
        cons = np.asarray(aux["constraints"])
        feas = np.isfinite(loss)
        for j, t in enumerate(problem.constraints):
            if t.minimum is not None:
                feas &= cons[:, j] >= t.minimum
            if t.maximum is not None:
                feas &= cons[:, j] <= t.maximum
        ratios = np.asarray(aux["limits"])
        for j in limit_cols:
            feas &= ratios[:, j] <= 1.0
        fbetter = feas & (loss < feas_loss)
        feas_loss = np.where(fbetter, loss, feas_loss)
        feas_u[fbetter] = u_prev[fbetter]
        hist["loss"].append(loss)
        hist["objectives"].append(np.asarray(aux["objectives"]))
        hist["constraints"].append(np.asarray(aux["constraints"]))
        hist["values"].append(np.asarray(aux["values"]))
        hist["grad_norm"].append(np.linalg.norm(np.asarray(g), axis=1))
        if log and (it % max(problem.steps // 10, 1) == 0 or it == problem.steps):
            if it == 0:
                log(progress_header(len(loss)))
            log(f"  {it:>{_W_ITER}d}" + "".join(f"  {x:>{_W_LOSS}.5g}" for x in loss)
                + f"  {time.perf_counter() - t0:>{_W_TIME}.1f}")
    hist = {k: np.stack(v) for k, v in hist.items()}
    # Prefer each start's best iterate that meets the metric constraints and the validity limits (at
    # the fast fidelity).
    found = np.isfinite(feas_loss)
    best_u[found] = feas_u[found]
    best_loss = np.where(found, feas_loss, best_loss)
    return Result(problem, np.asarray(u), best_u, best_loss, np.asarray(weights), hist,
                  time.perf_counter() - t0, compile_s)


# ------------------------------------------------------------------------------------ verify

_VERIFY_CACHE: dict = {}


def verify_terms(problem: Problem, design, nominal: bool = False):
    """Objective and constraint metrics of a design at the verification fidelity (floats); for a
    robust problem their robust values over the optimizer's draws (``problem.robust_terms``), unless
    ``nominal`` (the design's own calibrated values, no draws)."""
    if problem.robust is not None and not nominal:
        o, c, _ = verify_robust(problem, design)
        return [float(x) for x in np.concatenate([o, c])]
    # Everything the compiled function reads from the problem (a wrong key reuses another's function).
    key = (problem.objectives, problem.constraints, problem.verify, problem.amplifier_current)
    if key not in _VERIFY_CACHE:
        terms = problem.objectives + problem.constraints
        _VERIFY_CACHE[key] = jax.jit(lambda d: jnp.stack(
            [jnp.asarray(metric_value(t, d, problem.verify, problem.amplifier_current), dtype=float)
             for t in terms]))
    return [float(x) for x in _VERIFY_CACHE[key](ob.as_arrays(design))]


def _drawn_function(problem: Problem, names, kind):
    """The jitted per-draw ``design_values`` at the verification fidelity (``kind`` "robust": reduced to
    ``robust_terms``; "draws": the per-draw values), cached on everything it reads from the problem."""
    key = (kind, problem.objectives, problem.constraints, problem.verify, problem.amplifier_current,
           problem.validity, names, problem.robust)
    if key not in _VERIFY_CACHE:
        def f(d, draws):
            per = drawn_values(problem, d, problem.verify, names, draws)
            return robust_terms(problem, *per) if kind == "robust" else per
        _VERIFY_CACHE[key] = jax.jit(f)
    return _VERIFY_CACHE[key]


def verify_robust(problem: Problem, design):
    """(objectives, constraints, limit ratios) of a robust problem's design at the verification
    fidelity: its robust values over the optimizer's own fixed draws (numpy)."""
    names, draws = problem.robust_draws()
    out = _drawn_function(problem, names, "robust")(ob.as_arrays(design), jnp.asarray(draws))
    return tuple(np.asarray(x) for x in out)


def evaluate_posterior(problem: Problem, design, log=None) -> dict:
    """A design under the ``[posterior]`` table's evaluation draws at the verification fidelity (vmapped
    in chunks of ``posterior.chunk`` draws): every objective and constraint metric's median and
    central ``posterior.level`` interval over the draws, each constraint's fraction of draws within
    its bounds, each enforced validity limit's ratio (median, interval, fraction within)."""
    unc = problem.posterior
    names, draws = problem.evaluation_draws()
    f = _drawn_function(problem, names, "draws")
    n, chunk = draws.shape[0], min(unc.chunk, draws.shape[0])
    d = ob.as_arrays(design)
    parts = []
    t0 = time.perf_counter()
    for start in range(0, n, chunk):
        block = draws[start:start + chunk]
        pad = chunk - block.shape[0]
        if pad:  # one compiled shape: repeat the last draw, then drop the copies
            block = np.concatenate([block, np.repeat(block[-1:], pad, axis=0)])
        out = f(d, jnp.asarray(block))
        parts.append([np.asarray(x)[:chunk - pad] for x in out])
    obj, con, ratios = (np.concatenate([p[j] for p in parts]) for j in range(3))
    seconds = time.perf_counter() - t0
    labels = [term_label(t) for t in problem.objectives + problem.constraints]
    terms = {}
    for j, t in enumerate(problem.objectives):
        terms[labels[j]] = summarize(obj[:, j], unc.level)
    for j, t in enumerate(problem.constraints):
        v = con[:, j]
        row = summarize(v, unc.level)
        ok = np.isfinite(v)
        if t.minimum is not None:
            ok &= v >= t.minimum
        if t.maximum is not None:
            ok &= v <= t.maximum
        row["fraction_met"] = float(np.mean(ok))
        if t.p is not None:
            row["p"] = t.p
        terms[labels[len(problem.objectives) + j]] = row
    applies = set(enforced(problem, design))
    limits = {}
    for j, name in enumerate(problem.validity):
        if name in applies:
            row = summarize(ratios[:, j], unc.level)
            row["fraction_within"] = float(np.mean(np.isfinite(ratios[:, j]) & (ratios[:, j] <= 1.0)))
            limits[name] = row
    if log:
        log(f"  under the posterior: {n} draws in {seconds:.0f} s")
    return {"draws": int(n), "seed": unc.seed, "level": unc.level, "varied": list(names), "terms": terms,
            "limits": limits, "seconds": seconds}


_LIMITS_CACHE: dict = {}
ACTIVE_RATIO = 0.95  # a validity limit is reported active at an optimum within 5 % of its bound


def verify_limits(problem: Problem, design) -> dict:
    """The validity limits of a design at the verification fidelity: {"rows": describe_limits rows,
    "active": enforced limits at >= ACTIVE_RATIO of their bound, "broken": enforced limits past it}."""
    from .._limits import Measured, describe_limits

    key = problem.verify
    if key not in _LIMITS_CACHE:
        def measure(d):
            sim = ob.run(d, problem.verify, track_tension=True)
            return sim.preload_needed, sim.compression_peak
        _LIMITS_CACHE[key] = jax.jit(measure)
    d = ob.as_arrays(design)
    rows = describe_limits(d, Measured(*_LIMITS_CACHE[key](d)))
    enforced_names = set(enforced(problem, design))
    for r in rows:
        r["enforced"] = r["name"] in enforced_names
    return {"rows": rows,
            "active": [r["name"] for r in rows if r["enforced"] and r["ratio"] >= ACTIVE_RATIO],
            "broken": [r["name"] for r in rows if r["enforced"] and r["ratio"] > 1.0]}


def constraint_met(term, value) -> bool:
    """A metric constraint's verified value within its bounds (relative slack 1e-9)."""
    return bool((term.minimum is None or value >= term.minimum * (1 - 1e-9))
                and (term.maximum is None or value <= term.maximum * (1 + 1e-9)))


def verified_score(problem: Problem, design, weights):
    """(violations, loss) of a design at the verification fidelity: the metric constraints not met
    plus the enforced validity limits broken, and the weighted objective terms plus penalties."""
    from .problem import objective_term, penalty

    values = verify_terms(problem, design)
    if problem.robust is not None:  # the limits at their chance level over the optimizer's draws
        ratios = verify_robust(problem, design)[2]
        applies = set(enforced(problem, design))
        broken = sum(1 for name, r in zip(problem.validity, ratios) if name in applies and r > 1.0)
    else:
        broken = len(verify_limits(problem, design)["broken"])
    n_obj = len(problem.objectives)
    loss = sum(float(w) * t.weight * float(objective_term(t, v))
               for w, t, v in zip(weights, problem.objectives, values[:n_obj]))
    loss += sum(float(penalty(t, v)) for t, v in zip(problem.constraints, values[n_obj:]))
    unmet = sum(not constraint_met(t, v) for t, v in zip(problem.constraints, values[n_obj:]))
    return unmet + broken, loss


def pick_built(problem: Problem, design, weights, log=print):
    """The as-built design (``Problem.as_built``) that breaks the fewest constraints and limits at the
    verification fidelity, then has the lowest verified loss."""
    log = log or (lambda *a: None)
    candidates = problem.as_built(design)
    if len(candidates) == 1:
        return candidates[0]
    scores = [verified_score(problem, d, weights) for d in candidates]
    k = min(range(len(candidates)), key=lambda j: scores[j])
    for d, (bad, loss) in zip(candidates, scores):
        log(f"  as built with {float(d.winding.wire_diameter) * 1e3:g} mm wire ({float(d.coil.turns):.0f} turns): "
            f"{bad} constraints/limits not met, verified loss {loss:.5g}")
    log(f"  kept the {float(candidates[k].winding.wire_diameter) * 1e3:g} mm wire")
    return candidates[k]


def _statistic_text(term) -> str:
    """How a robust term enters the loss, in words (report and summary)."""
    if term.goal == "constraint":
        return f"chance: P(within) >= {term.p:g} (the metric's {1 - term.p if term.minimum is not None else term.p:g}-quantile)"
    if term.statistic == "quantile":
        return f"{term.q:g}-quantile of the loss contribution"
    return f"mean + {term.k:g} sd of the loss contribution"


def run_problem(problem: Problem, out_dir: str, *, log=print, progress=True) -> dict:
    """Optimize, verify at tight tolerance, write parameters, history, plots and metric tables.

    ``out_dir`` is created, and it and every output file in it are checked for writability
    (raising OSError) before anything is computed. ``log=None``: silent; ``progress=False``: no
    per-iteration table (the rest of the log stays).
    """
    iterations = log is not None and progress
    log = log or (lambda *a: None)
    report.check_outputs(problem, out_dir)  # before anything is computed
    log(f"{problem.name}: {len(problem.variables)} variables, {problem.n_starts} starts, {problem.steps} Adam steps at fidelity {problem.fidelity.n_cycles} cycles / rtol "
        f"{problem.fidelity.rtol:g}")
    res = run_adam(problem, log=log if iterations else None)
    base = problem.baseline
    freq = next((t.frequency for t in problem.objectives + problem.constraints if t.frequency is not None), None)

    # Pick the verified design(s): each Pareto weight's best start, or the overall best start.
    B = res.u.shape[0]
    if problem.pareto_weights is None:
        groups = [list(range(B))]
    else:
        per = problem.starts
        groups = [list(range(k * per, (k + 1) * per)) for k in range(len(problem.pareto_weights))]
    picks = []
    for g in groups:
        finite = [i for i in g if np.isfinite(res.best_loss[i])]
        picks.append(min(finite, key=lambda i: res.best_loss[i]) if finite else g[0])
    log("verifying at tight tolerance "
        f"({problem.verify.n_cycles} cycles, rtol {problem.verify.rtol:g}, atol {problem.verify.atol:g}) ...")
    designs = [pick_built(problem, to_design(problem, jnp.asarray(res.best_u[i]))[0], res.weights[i], log)
               for i in picks]
    base_report = ob.report(base, freq, fidelity=problem.verify)
    base_terms = verify_terms(problem, base)
    reports, terms_v = [], []
    for d in designs:
        reports.append(ob.report(d, freq, fidelity=problem.verify))
        terms_v.append(verify_terms(problem, d))

    labels = [term_label(t) for t in problem.objectives + problem.constraints]
    summary = {
        "problem": problem.name, "description": problem.description,
        "fidelity": problem.fidelity._asdict(), "verify": problem.verify._asdict(),
        "envelope": dataclasses.asdict(problem.envelope), "amplifier_current_A": problem.amplifier_current,
        "optimizer": dict(steps=problem.steps, learning_rate=problem.learning_rate, schedule=problem.schedule,
                          starts=int(B), seed=problem.seed, clip=problem.clip),
        "seconds": res.seconds, "compile_seconds": res.compile_seconds,
        "validity_limits_enforced": list(problem.validity), "validity_weight": problem.validity_weight,
        "baseline": {"parameters": report.design_row(problem, base), "metrics": base_report,
                     "coil": report.coil_row(problem, base),
                     "terms": dict(zip(labels, base_terms)), "limits": verify_limits(problem, base),
                     "envelope": {k: float(v) for k, v in envelope_usage(
                         {n: float(get_param(base, n)) for n in CONSTRAINED_ORDER}, problem.envelope,
                         base.winding).items()}},
        "optimized": [],
    }
    if problem.robust is not None:
        names, draws = problem.robust_draws()
        summary["robust"] = {**dataclasses.asdict(problem.robust), "varied": list(names), "posterior": problem.posterior.source,
                             "statistics": {lab: _statistic_text(t) for lab, t in
                                            zip(labels, problem.objectives + problem.constraints)}}
    if problem.posterior is not None:
        summary["posterior"] = {"source": problem.posterior.source, "method": problem.posterior.post.method,
                                "posterior_draws": problem.posterior.post.n_draws, "draws": problem.posterior.draws,
                                "seed": problem.posterior.seed, "level": problem.posterior.level}
        log(f"evaluating the baseline and the optimized design(s) under the posterior "
            f"({min(problem.posterior.draws, problem.posterior.post.n_draws)} draws, verification fidelity) ...")
        summary["baseline"]["posterior"] = evaluate_posterior(problem, base, log)
    for k, (i, d) in enumerate(zip(picks, designs)):
        cons_ok = [constraint_met(t, v) for t, v in zip(problem.constraints, terms_v[k][len(problem.objectives):])]
        summary["optimized"].append({
            "start": int(i), "weights": [float(x) for x in res.weights[i]],
            "optimizer_loss": float(res.best_loss[i]),
            "optimizer_terms": dict(zip(labels, [float(x) for x in np.concatenate(
                [res.history["objectives"][res.iteration(i), i],
                 res.history["constraints"][res.iteration(i), i]])])),
            "parameters": report.design_row(problem, d), "metrics": reports[k], "coil": report.coil_row(problem, d),
            "terms": dict(zip(labels, terms_v[k])), "constraints_met": cons_ok,
            "limits": verify_limits(problem, d),
            "envelope": {kk: float(v) for kk, v in envelope_usage(
                {n: float(get_param(d, n)) for n in CONSTRAINED_ORDER}, problem.envelope,
                d.winding).items()},
        })
        if problem.posterior is not None:
            summary["optimized"][-1]["posterior"] = evaluate_posterior(problem, d, log)
        if problem.robust is not None:
            summary["optimized"][-1]["nominal_terms"] = dict(zip(labels, verify_terms(problem, d, nominal=True)))
            summary["optimized"][-1]["robust_limits"] = dict(zip(problem.validity, map(float, verify_robust(problem, d)[2])))
    if problem.robust is not None:
        summary["baseline"]["nominal_terms"] = dict(zip(labels, verify_terms(problem, base, nominal=True)))
        summary["baseline"]["robust_limits"] = dict(zip(problem.validity, map(float, verify_robust(problem, base)[2])))
    report.write_all(problem, res, summary, base, designs, out_dir, log)
    return summary
