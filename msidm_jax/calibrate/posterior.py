"""The calibration's posterior: a Laplace approximation at the optimum, its draws, and their file.

In the log of the fitted values, theta = log(values), the posterior is approximated by a normal
centred at the fit's optimum theta_hat with precision

    H = J^T J + diag(1 / s0^2),

J the Jacobian of the data residuals (already divided by each target's sigma) with respect to
theta at the optimum (``identifiability``'s), and the prior on each theta_j a normal centred on
the log-midpoint of its documented range with s0 = (log hi - log lo) / 4, i.e. the range is the
prior's +-2 sigma (docs/calibration.md, "Posterior"). Draws outside a range are redrawn (the
prior is truncated to the box the fit searches). Directions the data do not see keep the
prior's width; the ones they pin shrink to the data's sigma.

The normal knows the data only through J at the optimum, where the one-sided stick-slip
conditions are flat; ``check_draws`` simulates every draw (``draw_residuals``: all draws'
conditions as lanes of one batch-engine run) and reports the draws that violate one, with
importance log-weights (exact log-posterior minus the normal's log-density) and their effective
sample size; ``apply_check`` attaches the weights or rejects the violating draws (``msidm
calibrate --draw-check``). ``adapt`` corrects the draws by adaptive multiple importance sampling
(``msidm calibrate --adapt N``; the shipped zhao2018 posterior); NUTS on the exact posterior:
``calibrate.sampler``.

``Posterior`` holds the draws as parameter values with their names (and, for checked Laplace
draws, their log-weights); ``save`` / ``load`` write and read a JSON file (``msidm calibrate``
writes ``posterior.json`` beside ``preset.toml``) and ``posterior_designs`` sets a design's fitted
values to each draw (a batch of designs for the batch engine, one lane per draw).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

__all__ = ["Posterior", "laplace", "adapt", "log_target", "weighted_moments", "save", "load", "preset_posterior",
           "posterior_designs", "FORMAT", "log_prior", "draw_residuals", "residuals_program", "check_draws",
           "weights_ess", "apply_check", "CHECK_MODES"]

FORMAT = "msidm-posterior/1"


@dataclasses.dataclass(frozen=True)
class Posterior:
    """Draws of the fitted values given the data and the priors."""

    names: tuple            # dotted parameter names (calibrate.problem.PARAMETERS)
    lo: np.ndarray          # (n,) each range's lower end
    hi: np.ndarray          # (n,) upper end
    optimum: np.ndarray     # (n,) the fit's values
    mean_log: np.ndarray    # (n,) the normal's centre in log(values)
    cov_log: np.ndarray     # (n, n) its covariance in log(values)
    draws: np.ndarray       # (S, n) values, inside [lo, hi]
    method: str = "laplace"
    source: str = ""        # what was fitted to what
    diagnostics: dict = dataclasses.field(default_factory=dict)
    log_weights: np.ndarray | None = None  # (S,) importance log-weights of the draws (``check_draws``), or None

    def __post_init__(self):
        n = len(self.names)
        if self.draws.ndim != 2 or self.draws.shape[1] != n:
            raise ValueError(f"posterior draws have shape {self.draws.shape}, expected (S, {n}) for {n} names")
        if self.draws.shape[0] < 1:
            raise ValueError("a posterior needs at least one draw")
        if self.log_weights is not None and np.shape(self.log_weights) != (self.draws.shape[0],):
            raise ValueError(f"posterior log_weights have shape {np.shape(self.log_weights)}, "
                             f"expected ({self.draws.shape[0]},), one per draw")

    @property
    def n_draws(self) -> int:
        return int(self.draws.shape[0])

    def sd_log(self):
        """Each log-value's posterior standard deviation."""
        return np.sqrt(np.diag(self.cov_log))

    def interval(self, level: float = 0.9):
        """(lo, hi) of each value's central ``level`` interval over the draws."""
        q = (1 - level) / 2
        return np.quantile(self.draws, q, axis=0), np.quantile(self.draws, 1 - q, axis=0)

    def weights(self):
        """The draws' normalized importance weights (equal without ``log_weights``)."""
        if self.log_weights is None:
            return np.full(self.n_draws, 1 / self.n_draws)
        lw = np.asarray(self.log_weights, float)
        w = np.exp(lw - np.max(lw[np.isfinite(lw)])) if np.any(np.isfinite(lw)) else np.zeros_like(lw)
        w = np.where(np.isfinite(w), w, 0.0)
        return w / w.sum() if w.sum() > 0 else np.full(self.n_draws, 1 / self.n_draws)

    def weighted_interval(self, level: float = 0.9):
        """(lo, hi) of each value's central ``level`` interval with the importance weights."""
        w = self.weights()
        q = (1 - level) / 2
        lo, hi = [], []
        for j in range(self.draws.shape[1]):
            order = np.argsort(self.draws[:, j])
            cdf = np.cumsum(w[order]) - w[order] / 2
            x = self.draws[order, j]
            lo.append(np.interp(q, cdf, x))
            hi.append(np.interp(1 - q, cdf, x))
        return np.array(lo), np.array(hi)

    def resample(self, n: int | None = None, seed: int = 0) -> "Posterior":
        """``n`` draws (default S) drawn with replacement in proportion to the importance weights
        (sampling-importance-resampling): an unweighted sample of the corrected posterior, with
        repeats; worth as many distinct draws as the weights' ``weights_ess``."""
        n = self.n_draws if n is None else n
        idx = np.sort(np.random.default_rng(seed).choice(self.n_draws, n, replace=True, p=self.weights()))
        return dataclasses.replace(self, draws=self.draws[idx], log_weights=None,
                                   diagnostics={**self.diagnostics, "resampled": dict(seed=int(seed), draws=int(n))})

    def predictive(self, n: int | None = None, seed: int = 0) -> "Posterior":
        """The draws a prediction runs (``uncertainty.predict``, sweeps, the robust optimizer,
        ``msidm reproduce``): with importance weights, ``n`` draws (default S) resampled in
        proportion to them (``resample``: an unweighted sample of the engine-corrected posterior,
        with repeats, worth about ``weights_ess`` distinct draws), so that every quantile and share
        downstream is the corrected posterior's; without weights, ``subset(n, seed)``."""
        if self.log_weights is None:
            return self if n is None else self.subset(n, seed)
        ess = weights_ess(self.log_weights)
        out = self.resample(n, seed)
        distinct = int(np.unique(out.draws, axis=0).shape[0])
        return dataclasses.replace(out, diagnostics={**out.diagnostics, "resampled": dict(
            out.diagnostics["resampled"], weights_ess=float(ess), distinct=distinct, of=int(self.n_draws))})

    def pruned(self, rel: float = 1e-6) -> "Posterior":
        """The draws whose importance weight is at least ``rel`` times the largest (all of them
        without weights): the rest carry a negligible share of the mass (reported in the
        diagnostics as ``pruned``), and the file is smaller."""
        if self.log_weights is None:
            return self
        w = self.weights()
        keep = w >= rel * w.max()
        lw = np.asarray(self.log_weights, float)[keep]
        return dataclasses.replace(self, draws=self.draws[keep], log_weights=lw, diagnostics={
            **self.diagnostics, "pruned": dict(rel=float(rel), kept=int(keep.sum()), of=int(keep.size),
                                               mass_dropped=float(w[~keep].sum()))})

    def subset(self, n: int, seed: int = 0) -> "Posterior":
        """``n`` of the draws (the first n if n >= S: all), chosen without replacement (seeded)."""
        if n >= self.n_draws:
            return self
        idx = np.sort(np.random.default_rng(seed).choice(self.n_draws, n, replace=False))
        lw = None if self.log_weights is None else self.log_weights[idx]
        return dataclasses.replace(self, draws=self.draws[idx], log_weights=lw)


def prior_log(lo, hi):
    """(mean, sd) of the prior on log(values): the log-midpoint, a quarter of the log-range."""
    a, b = np.log(np.asarray(lo, float)), np.log(np.asarray(hi, float))
    return (a + b) / 2, (b - a) / 4


def laplace(result, ident=None, *, n_draws: int = 1000, seed: int = 0) -> Posterior:
    """The Laplace approximation at a ``FitResult``'s optimum (``ident``: its ``identifiability``
    report, computed when not given) and ``n_draws`` draws of it, truncated to the ranges."""
    if n_draws < 1:
        raise ValueError(f"n_draws = {n_draws}: at least 1 draw")
    if ident is None:
        from .fit import identifiability

        ident = identifiability(result, n_profile=2)
    problem = result.problem
    lo = np.array([p.lo for p in problem.parameters])
    hi = np.array([p.hi for p in problem.parameters])
    jac = np.asarray(ident["jacobian"], float)
    if not np.all(np.isfinite(jac)):
        raise ValueError("the residuals' Jacobian at the optimum is not finite: no Laplace approximation")
    _, s0 = prior_log(lo, hi)
    precision = jac.T @ jac + np.diag(1 / s0 ** 2)
    cov = np.linalg.inv(precision)
    cov = (cov + cov.T) / 2
    mean = np.log(np.asarray(result.values, float))
    draws, redrawn = _truncated_normal(mean, cov, np.log(lo), np.log(hi), n_draws, seed)
    diag = dict(seed=int(seed), redrawn_fraction=float(redrawn),
                data_singular_values=[float(v) for v in np.asarray(ident["singular_values"])],
                data_cost=float(result.data_cost))
    return Posterior(names=tuple(problem.names), lo=lo, hi=hi, optimum=np.asarray(result.values, float),
                     mean_log=mean, cov_log=cov, draws=np.exp(draws), method="laplace",
                     source=str(problem.targets.name or "data"), diagnostics=diag)


def log_prior(theta, lo, hi):
    """The prior's log-density of log-values ``theta`` (..., n), up to a constant, inside the
    ranges: each log-value normal about its range's log-midpoint with a quarter of its log-range
    as sigma (the truncation to the box is left to the caller: the draws and the sampler's map
    never leave it)."""
    m0, s0 = prior_log(lo, hi)
    return -0.5 * (((theta - m0) / s0) ** 2).sum(axis=-1)


def draw_residuals(problem, draws):
    """(S, m) data residuals (``problem.data_residuals``' vector) of each of the (S, n) draws: every
    draw's target conditions as lanes of one batch-engine run (a trajectory target, if any, one
    draw after another through ``simulate``). A draw whose simulation fails has NaN residuals."""
    return residuals_program(problem)(draws)


def residuals_program(problem):
    """``draw_residuals`` of ``problem`` as one callable, draws (S, n) -> (S, m), whose jitted
    programs are traced and compiled once for every batch of the same size (``adapt``'s rounds)."""
    import jax
    import jax.numpy as jnp

    from .._engine import broadcast_design, simulate_batch
    from .._params import set_params
    from .problem import condition_residuals, trajectory_residuals, with_fitted

    conds = problem.targets.conditions()
    c = len(conds)
    trajectory = jax.jit(lambda vs: jax.lax.map(lambda v: trajectory_residuals(problem, v), vs))

    @jax.jit
    def at_conditions(vs):
        s, n = vs.shape
        flat = jnp.repeat(vs, c, axis=0)  # lane k * c + i: draw k at condition i
        d = with_fitted(broadcast_design(problem.base, s * c), problem.names, [flat[:, j] for j in range(n)])
        d = set_params(d, **{"drive.current_max": jnp.tile(jnp.array([i for i, _ in conds]), s),
                             "drive.frequency": jnp.tile(jnp.array([f for _, f in conds]), s)})
        r = simulate_batch(d, problem.n_cycles, n_transient=problem.n_transient, smooth=False)
        r = jax.tree.map(lambda x: x.reshape((s, c) + x.shape[1:]), r)
        return condition_residuals(problem, r)

    def run(draws):
        vs = jnp.asarray(np.asarray(draws, float))
        parts = []
        if problem.targets.trajectory is not None:
            parts.append(np.asarray(trajectory(vs)))
        if conds:
            parts.append(np.asarray(at_conditions(vs)))
        return np.concatenate(parts, axis=1)

    return run


def hinge_rows(problem):
    """Indices, in the data residual vector, of the one-sided stick-slip conditions ("clear
    stick-slip": zero below margin -0.5), with their labels."""
    k = (len(problem.targets.trajectory.time) if problem.targets.trajectory is not None else 0) \
        + len(problem.targets.steps)
    rows = [(k + j, t) for j, t in enumerate(problem.targets.stick_slip) if not t.lost]
    return [r for r, _ in rows], [f"clear stick-slip at {t.current:g} A, {t.frequency:g} Hz" for _, t in rows]


def weights_ess(log_weights):
    """Kish's effective sample size of importance weights, (sum w)^2 / sum w^2 (0 if none is finite)."""
    lw = np.asarray(log_weights, float)
    if not np.any(np.isfinite(lw)):
        return 0.0
    w = np.exp(lw - np.max(lw[np.isfinite(lw)]))
    w = np.where(np.isfinite(w), w, 0.0)
    return float(w.sum() ** 2 / np.sum(w ** 2))


def check_draws(problem, post: Posterior, residuals=None) -> dict:
    """The Laplace draws against the model itself: each draw's data residuals through the batch
    engine (``draw_residuals``, or ``residuals`` when already computed), the fraction that violate
    a one-sided stick-slip condition (its hinge residual > 0: the model no longer shows clear
    stick-slip there; the Laplace normal cannot know, the hinge is flat at the optimum) or whose
    simulation fails, and importance log-weights: the exact log-posterior (-0.5 |residuals|^2 +
    ``log_prior``) minus the Laplace normal's log-density (both up to constants; the truncation to
    the ranges is common to both), -inf for a failed draw. Kish's effective sample size of the
    weights says how far the normal is from the exact posterior (S: identical)."""
    res = draw_residuals(problem, post.draws) if residuals is None else np.asarray(residuals, float)
    theta = np.log(post.draws)
    failed = ~np.all(np.isfinite(res), axis=1)
    rows, labels = hinge_rows(problem)
    hinge = np.nan_to_num(res[:, rows], nan=np.inf) > 0 if rows else np.zeros((len(res), 0), bool)
    violating = np.any(hinge, axis=1) & ~failed
    d = theta - post.mean_log
    log_q = -0.5 * np.einsum("si,ij,sj->s", d, np.linalg.inv(post.cov_log), d)
    log_w = log_target(res, theta, post.lo, post.hi) - log_q  # -inf where the simulation failed
    finite = np.isfinite(log_w)
    if np.any(finite):
        log_w = np.where(finite, log_w - np.max(log_w[finite]), -np.inf)
    ess = weights_ess(log_w)
    return dict(residuals=res, violating=violating, failed=failed, log_weights=log_w,
                summary=dict(draws=int(len(res)), violating_fraction=float(np.mean(violating)),
                             failed_fraction=float(np.mean(failed)),
                             violating_by_condition={lab: float(np.mean(hinge[:, j] & ~failed))
                                                     for j, lab in enumerate(labels)},
                             weights_ess=ess, weights_ess_fraction=ess / len(res)))


CHECK_MODES = ("weights", "reject", "none")


def apply_check(problem, post: Posterior, mode: str = "weights", log=None, residuals=None) -> Posterior:
    """``check_draws`` on a Laplace posterior and what it does to the draws (``mode``):
    ``weights`` keeps every draw and attaches its importance log-weight; ``reject`` also drops the
    draws that violate a one-sided stick-slip condition or whose simulation fails (the rest keep
    their weights); ``none`` checks nothing. The check's summary goes into the diagnostics
    (``residuals``: the draws' residuals when already computed, as for ``check_draws``)."""
    log = log or (lambda *a: None)
    if mode not in CHECK_MODES:
        raise ValueError(f"draw check {mode!r}: one of {', '.join(CHECK_MODES)}")
    if mode == "none":
        return post
    chk = check_draws(problem, post, residuals)
    summary = dict(chk["summary"], mode=mode)
    log(f"msidm calibrate: {summary['draws']} Laplace draws simulated: {100 * summary['violating_fraction']:.1f} % "
        f"violate a one-sided stick-slip condition, {100 * summary['failed_fraction']:.1f} % fail; importance "
        f"weights' effective sample size {summary['weights_ess']:.1f} ({100 * summary['weights_ess_fraction']:.1f} %)")
    if summary["weights_ess_fraction"] < POOR_ESS_FRACTION:
        log("msidm calibrate: the Laplace normal is far from the exact posterior here (weights' effective sample "
            f"size below {100 * POOR_ESS_FRACTION:.0f} %): --adapt N corrects its draws, --sampler nuts samples "
            "the exact one")
    keep = np.ones(post.n_draws, bool)
    if mode == "reject":
        keep = ~(chk["violating"] | chk["failed"])
        if not np.any(keep):
            raise RuntimeError("every Laplace draw violates a stick-slip condition or fails: nothing left to keep "
                               "(--draw-check weights keeps them with their weights)")
        summary["kept"] = int(keep.sum())
    return dataclasses.replace(post, draws=post.draws[keep], log_weights=chk["log_weights"][keep],
                               diagnostics={**post.diagnostics, "check": summary})


def log_target(residuals, theta, lo, hi):
    """The exact log-posterior of draws (log-values ``theta`` (S, n), their data ``residuals`` (S, m)),
    up to a constant common to every draw: -0.5 |r|^2 + ``log_prior``; -inf where a simulation failed."""
    res = np.asarray(residuals, float)
    ok = np.all(np.isfinite(res), axis=1)
    return np.where(ok, -0.5 * np.sum(np.where(np.isfinite(res), res, 0.0) ** 2, axis=1) + log_prior(theta, lo, hi),
                    -np.inf)


def _log_normal(theta, mean, cov):
    """The normalized log-density of N(mean, cov) at each row of ``theta``."""
    chol = np.linalg.cholesky(cov)
    z = np.linalg.solve(chol, (theta - mean).T)
    return -0.5 * np.sum(z ** 2, axis=0) - np.sum(np.log(np.diag(chol))) - 0.5 * mean.size * np.log(2 * np.pi)


def adapt(problem, post: Posterior, rounds: int = 4, *, residuals=None, inflate: float = 1.5, seed: int = 0,
          log=None, residuals_fn=None) -> Posterior:
    """Adaptive multiple importance sampling (AMIS, Cornuet, Marin, Mira & Robert 2012) from the
    Laplace posterior ``post``: each round fits a normal proposal in log(values) to every draw so far
    with its weight (the weighted mean; the weighted covariance, shrunk towards the previous
    proposal's by d / (ESS + d) when few draws carry the weight, d the number of values, and
    widened by ``inflate``), draws as many new ones inside the ranges and simulates them (one
    batch-engine run of their conditions, as the check: ``residuals_fn``, default
    ``residuals_program``, compiled once for all rounds); then every draw of every round is re-weighed against the mixture of all
    the proposals so far (each truncated normal normalized by its share inside the ranges), so no
    draw is wasted and a poor round cannot make a few weights explode. ``residuals``: the Laplace
    draws' residuals when already computed. Returns all the draws with their log-weights (method
    ``laplace+amis``; ``mean_log``/``cov_log`` the weighted moments, ``weighted_moments``), the effective sample size after
    each round in ``diagnostics["adaptation"]``. docs/calibration.md, "Adaptive importance sampling"."""
    log = log or (lambda *a: None)
    simulate = residuals_fn or residuals_program(problem)  # one compiled program for every round
    if rounds < 1:
        raise ValueError(f"rounds = {rounds}: at least 1")
    a, b = np.log(post.lo), np.log(post.hi)
    dim = len(post.names)
    res0 = simulate(post.draws) if residuals is None else np.asarray(residuals, float)
    thetas = [np.log(post.draws)]
    log_p = [log_target(res0, thetas[0], post.lo, post.hi)]
    # the Laplace draws' share inside the box: its truncation constant (redrawn_fraction of laplace)
    proposals = [(post.mean_log, post.cov_log, 1.0 - float(post.diagnostics.get("redrawn_fraction", 0.0)))]

    def weigh():
        theta = np.concatenate(thetas)
        comps = np.stack([_log_normal(theta, m, c) - np.log(z) for m, c, z in proposals])
        log_q = np.logaddexp.reduce(comps, axis=0) - np.log(len(proposals))
        lw = np.concatenate(log_p) - log_q
        finite = np.isfinite(lw)
        return theta, np.where(finite, lw - (lw[finite].max() if finite.any() else 0.0), -np.inf)

    theta, lw = weigh()
    history = [dict(round=0, draws=int(theta.shape[0]), weights_ess=weights_ess(lw))]
    hinges = hinge_rows(problem)[0]
    for k in range(1, rounds + 1):
        ess = weights_ess(lw)
        mean, wcov = weighted_moments(theta, lw)
        shrink = ess / (ess + dim)
        cov = inflate * (shrink * wcov + (1 - shrink) * proposals[-1][1])
        cov = (cov + cov.T) / 2 + 1e-12 * np.eye(dim)
        draws, redrawn = _truncated_normal(mean, cov, a, b, post.n_draws, seed + 7919 * k)
        res = simulate(np.exp(draws))
        thetas.append(draws)
        log_p.append(log_target(res, draws, post.lo, post.hi))
        proposals.append((mean, cov, 1.0 - float(redrawn)))
        theta, lw = weigh()
        violating = float(np.mean(np.any(np.nan_to_num(res[:, hinges], nan=np.inf) > 0, axis=1))) if hinges else 0.0
        history.append(dict(round=k, draws=int(theta.shape[0]), weights_ess=weights_ess(lw),
                            new_violating_fraction=violating, new_failed_fraction=float(np.mean(~np.isfinite(log_p[-1])))))
        log(f"msidm calibrate: adaptive importance sampling, round {k}/{rounds}: {theta.shape[0]} draws, weights' "
            f"effective sample size {history[-1]['weights_ess']:.1f}; {100 * violating:.1f} % of the new draws "
            "violate a stick-slip condition")
    mean, cov = weighted_moments(theta, lw)
    return dataclasses.replace(post, draws=np.exp(theta), log_weights=lw, mean_log=mean, cov_log=cov,
                               method="laplace+amis", diagnostics={**post.diagnostics, "adaptation": history})


def weighted_moments(theta, log_weights):
    """The mean and covariance of log-values ``theta`` (S, n) under importance ``log_weights``: the
    normal that matches a weighted posterior (``Posterior.mean_log``/``cov_log`` of adapted draws,
    which ``sd_log`` and the posterior sensitivity read)."""
    w = np.exp(np.asarray(log_weights, float) - np.max(log_weights))
    w = np.where(np.isfinite(w), w, 0.0)
    w = w / w.sum()
    mean = w @ theta
    d = theta - mean
    cov = (w[:, None] * d).T @ d
    return mean, (cov + cov.T) / 2


# Below this fraction of effective draws the importance weights say the Laplace normal misses the
# exact posterior's shape (and a weighted estimate rests on few draws).
POOR_ESS_FRACTION = 0.1


def _truncated_normal(mean, cov, a, b, n, seed):
    """n draws of N(mean, cov) inside the box [a, b] by redrawing those outside; returns (draws,
    fraction of draws that had to be redrawn)."""
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(cov)
    out, tried, kept = [], 0, 0
    while kept < n:
        z = mean + rng.standard_normal((max(n, 64), mean.size)) @ chol.T
        inside = z[np.all((z >= a) & (z <= b), axis=1)]
        tried, kept = tried + len(z), kept + len(inside)
        out.append(inside)
        if tried > 1000 * n:
            raise RuntimeError("the posterior's mass lies outside the parameter ranges: cannot draw inside them")
    return np.concatenate(out)[:n], 1 - kept / tried


def _array(x):
    return np.asarray(x, float).tolist()


def save(path, post: Posterior):
    """Write ``post`` as JSON (``FORMAT``), atomically."""
    from .._validation import atomic_write

    doc = dict(format=FORMAT, method=post.method, source=post.source, names=list(post.names),
               lo=_array(post.lo), hi=_array(post.hi), optimum=_array(post.optimum),
               mean_log=_array(post.mean_log), cov_log=_array(post.cov_log), draws=_array(post.draws),
               diagnostics=post.diagnostics)
    if post.log_weights is not None:
        doc["log_weights"] = [float(w) if np.isfinite(w) else None for w in post.log_weights]  # None: weight 0
    atomic_write(Path(path), lambda tmp: tmp.write_text(json.dumps(doc)))


def load(path) -> Posterior:
    """Read a posterior file written by ``save`` (``msidm calibrate``'s posterior.json); errors
    name the file and what is wrong with it."""
    from .problem import PARAMETERS

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"posterior file {path} not found (msidm calibrate writes posterior.json)") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"posterior file {path} is not JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"posterior file {path}: format {doc.get('format') if isinstance(doc, dict) else None!r}, "
                         f"expected {FORMAT!r}")
    unknown = [n for n in doc["names"] if n not in PARAMETERS]
    if unknown:
        raise ValueError(f"posterior file {path}: unknown parameter {unknown[0]!r}; known: {', '.join(PARAMETERS)}")
    draws = np.asarray(doc["draws"], float)
    if not np.all(np.isfinite(draws)) or np.any(draws <= 0):
        raise ValueError(f"posterior file {path}: draws must be finite and positive")
    lw = doc.get("log_weights")
    lw = None if lw is None else np.array([-np.inf if w is None else w for w in lw], float)
    try:
        return Posterior(names=tuple(doc["names"]), lo=np.asarray(doc["lo"], float), hi=np.asarray(doc["hi"], float),
                         optimum=np.asarray(doc["optimum"], float), mean_log=np.asarray(doc["mean_log"], float),
                         cov_log=np.asarray(doc["cov_log"], float), draws=draws, method=str(doc.get("method", "")),
                         source=str(doc.get("source", "")), diagnostics=dict(doc.get("diagnostics", {})),
                         log_weights=lw)
    except ValueError as exc:
        raise ValueError(f"posterior file {path}: {exc}") from None


def paper_preset_problem(name: str = "zhao2018"):
    """The paper calibration's problem on preset paper with ``name``'s static options (its amplifier
    mode and physics options: those ``msidm calibrate`` fitted ``name`` with)."""
    from .._params import preset, set_params
    from .run import paper_problem, static_options

    return paper_problem(set_params(preset("paper"), **static_options(preset(name))))


def paper_preset_laplace(name: str = "zhao2018", n_draws: int = 1000, seed: int = 0, draw_check: str = "weights",
                         residuals=None, adapt_rounds: int = 0, log=None) -> Posterior:
    """The Laplace approximation of the paper calibration at a calibrated preset's values (no fit),
    its draws checked through the engine (``apply_check``, as ``msidm calibrate`` does): what
    presets/zhao2018.posterior.json holds (``python -m msidm_jax.calibrate.posterior`` writes it)."""
    from .._params import preset
    from .fit import result_at
    from .problem import current_values

    problem = paper_preset_problem(name)
    result = result_at(problem, current_values(problem, preset(name)))
    post = laplace(result, n_draws=n_draws, seed=seed)
    if adapt_rounds:
        residuals = draw_residuals(problem, post.draws) if residuals is None else residuals
    checked = apply_check(problem, post, draw_check, residuals=residuals, log=log)
    post = adapt(problem, checked, adapt_rounds, residuals=residuals, seed=seed, log=log) if adapt_rounds else checked
    return dataclasses.replace(post, source=f"paper calibration at preset {name}")


# Rounds of adaptive importance sampling behind the shipped zhao2018 posterior (docs/calibration.md).
SHIPPED_ADAPT_ROUNDS = 10


def preset_posterior(name: str) -> Posterior:
    """The posterior shipped with a calibrated preset (``zhao2018``: presets/zhao2018.posterior.json,
    the Laplace approximation at the preset's values, its check and ``SHIPPED_ADAPT_ROUNDS`` rounds of
    adaptive importance sampling, the draws with a weight kept (``pruned``),
    written by ``msidm calibrate``'s code)."""
    path = Path(__file__).resolve().parent.parent / "presets" / f"{name}.posterior.json"
    if not path.exists():
        shipped = sorted(p.name.split(".")[0] for p in path.parent.glob("*.posterior.json"))
        raise ValueError(f"preset {name!r} has no shipped posterior; presets with one: {', '.join(shipped) or 'none'}")
    return load(path)


def posterior_designs(design, post: Posterior, n: int | None = None, seed: int = 0):
    """``design`` with its fitted values set to each draw: a batch of designs (leaves of shape
    (S,), or (n,) for ``n`` of the draws), lane k the k-th draw; everything not fitted stays the
    design's (so a design variant's geometry, drive and load carry over to every draw)."""
    import jax.numpy as jnp

    from .._engine import broadcast_design
    from .problem import with_fitted

    post = post if n is None else post.subset(n, seed)
    d = broadcast_design(design, post.n_draws)
    return with_fitted(d, post.names, [jnp.asarray(post.draws[:, j]) for j in range(len(post.names))])


if __name__ == "__main__":  # regenerate the shipped posterior of a calibrated preset (default zhao2018)
    from .._validation import enable_x64

    enable_x64()
    import sys

    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else SHIPPED_ADAPT_ROUNDS  # adaptive importance sampling
    name = sys.argv[2] if len(sys.argv) > 2 else "zhao2018"
    out = Path(__file__).resolve().parent.parent / "presets" / f"{name}.posterior.json"
    save(out, paper_preset_laplace(name, adapt_rounds=rounds, log=print).pruned())
    print(f"wrote {out}")
