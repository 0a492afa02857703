"""Does the posterior's interval cover the truth as often as it says? A synthetic-data check.

For a calibration problem of step targets whose measured values are replaced, seed after seed,
by the model's steps at known parameter values plus Gaussian noise of each target's sigma, every
data set is fitted (Levenberg-Marquardt as ``fit.fit``: the same residuals with the weak prior,
the same solver and tolerances) and its Laplace posterior formed (``posterior.laplace``: the data
Jacobian at the optimum plus the prior); ``synthetic_coverage`` counts how often each value's
central interval covers its true value. The measured steps enter the compiled fit as an argument,
so one compilation serves every seed (``fit.fit`` bakes a problem's data into its program).
Each fit starts at the true values (as ``msidm calibrate --data`` starts at its base preset's);
a fit that does not converge (``synthetic_coverage``) is reported and counts as a miss.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .fit import FitResult
from .posterior import laplace, prior_log
from .problem import Problem, Targets, data_residuals, from_values, to_values

__all__ = ["synthetic_coverage", "binomial_interval", "synthetic_problem", "SYNTHETIC_NAMES", "SYNTHETIC_TRUTH"]

# The check's problem: the return path and the prestress, pinned by four steps (0.4, 1.6 and 4 A at
# 40 Hz, 4 A at 80 Hz; at 40-80 Hz a cycle is cheaper to simulate than at 10 Hz), three cycles.
SYNTHETIC_NAMES = ("coil.return_permeability", "mechanics.prestress_stiffness")
SYNTHETIC_TRUTH = (45.0, 2.2e6)
SYNTHETIC_CONDITIONS = ((0.4, 40.0), (1.6, 40.0), (4.0, 40.0), (4.0, 80.0))


def synthetic_problem(sigma: float = 52e-9, steps=None, stick_slip=()) -> Problem:
    """The synthetic check's problem on preset zhao2018_lugre (the check's base since it was measured,
    docs/calibration.md; the default zhao2018's wall states would only make it dearer): ``SYNTHETIC_NAMES`` fitted to steps at
    ``SYNTHETIC_CONDITIONS`` with ``sigma`` each (the paper's 52 nm by default; ``steps`` the
    measured values, 0 where not given), 3 cycles with 1 of start-up."""
    from .._params import preset
    from .problem import PARAMETERS, StepTarget

    steps = (0.0,) * len(SYNTHETIC_CONDITIONS) if steps is None else tuple(steps)
    t = Targets(steps=tuple(StepTarget(c, f, float(s), sigma) for (c, f), s in zip(SYNTHETIC_CONDITIONS, steps)),
                stick_slip=tuple(stick_slip), name="synthetic")
    return Problem(base=preset("zhao2018_lugre"), parameters=tuple(PARAMETERS[n] for n in SYNTHETIC_NAMES), targets=t,
                   n_cycles=3, n_transient=1)


def synthetic_coverage(problem: Problem, true_values, seeds, *, level: float = 0.9, n_draws: int = 2000,
                       max_steps: int = 6, rtol: float = 1e-3, atol: float = 1e-3, log=None) -> dict:
    """Fit ``len(seeds)`` synthetic data sets (the problem's step targets at ``true_values``, noise
    of each target's sigma, ``np.random.default_rng(seed)``) and count the ``level`` intervals of
    each Laplace posterior that cover the true values. Returns dict(covered (K, n) bool, lower,
    upper, values (K, n), converged (K,), steps (K,), z (K, n): (log fitted - log true) / the
    posterior's sd, offset (K,): the largest Gauss-Newton step left to the posterior's mode, in
    posterior sds, coverage (n,), k, level, clean (the noise-free steps), sigma).

    Near the optimum the engine's adaptive steps make the residuals rough at ~1e-4, and
    Levenberg-Marquardt, asked for ``fit``'s 1e-5, spends 30-40 steps moving the values by ~0.02 %,
    a hundredth of the posterior's width (measured). So each fit stops after ``max_steps`` and is
    judged by what matters here: a fit *converged* when optimistix says so or when the Gauss-Newton
    step from it to the Laplace posterior's mode (its precision J^T J + prior, its gradient) is
    below 0.1 posterior sd in every value."""
    log = log or (lambda *a: None)
    if problem.targets.stick_slip or problem.targets.trajectory is not None or not problem.targets.steps:
        raise ValueError("synthetic_coverage needs a problem of step targets only")
    true_values = np.asarray(true_values, float)
    steps = problem.targets.steps
    sigma = np.array([t.sigma for t in steps])
    # the residuals with every measured step 0: (model step) / sigma; the data enter as an argument
    zero = dataclasses.replace(problem, targets=Targets(steps=tuple(dataclasses.replace(t, step=0.0) for t in steps),
                                                        name=problem.targets.name))

    def res(u, y):
        model, _ = data_residuals(zero, to_values(zero, u))
        return jnp.concatenate([model - y, problem.prior_weight * u])

    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)

    @jax.jit
    def solve(u0, y):
        sol = optx.least_squares(res, solver, u0, args=y, max_steps=max_steps, throw=False)
        return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]

    jac_log = jax.jit(jax.jacfwd(lambda lv: data_residuals(zero, jnp.exp(lv))[0]))
    res_j = jax.jit(res)
    u_true = jnp.asarray(from_values(problem, true_values))
    clean = np.asarray(res_j(u_true, jnp.zeros(sigma.size)))[:sigma.size] * sigma
    out = dict(covered=[], lower=[], upper=[], values=[], converged=[], steps=[], z=[], offset=[])
    for k, seed in enumerate(seeds):
        meas = clean + sigma * np.random.default_rng(seed).standard_normal(sigma.size)
        u, ok, nsteps = solve(u_true, jnp.asarray(meas / sigma))
        values = np.asarray(to_values(problem, u))
        r = np.asarray(res_j(u, jnp.asarray(meas / sigma)))
        data = r[:-len(values)]
        data_problem = dataclasses.replace(problem, targets=Targets(
            steps=tuple(dataclasses.replace(t, step=float(m)) for t, m in zip(steps, meas)), name=f"synthetic seed {seed}"))
        result = FitResult(problem=data_problem, values=values, cost=0.5 * float(r @ r), data_cost=0.5 * float(data @ data),
                           residuals=data, starts=[], seconds=0.0)
        jac = np.asarray(jac_log(jnp.log(jnp.asarray(values))))
        ident = dict(jacobian=jac, singular_values=np.linalg.svd(jac, compute_uv=False))
        post = laplace(result, ident, n_draws=n_draws, seed=seed)
        m0, s0 = prior_log(post.lo, post.hi)
        gradient = jac.T @ data + (post.mean_log - m0) / s0 ** 2   # of -log posterior, in log-values
        offset = float(np.max(np.abs(post.cov_log @ gradient) / post.sd_log()))
        ok = bool(ok) or offset < 0.1
        lo, hi = post.interval(level)
        covered = (lo <= true_values) & (true_values <= hi) & ok
        z = (np.log(values) - np.log(true_values)) / post.sd_log()
        for key, v in zip(("covered", "lower", "upper", "values", "converged", "steps", "z", "offset"),
                          (covered, lo, hi, values, ok, int(nsteps), z, offset)):
            out[key].append(v)
        log(f"  seed {seed}: {int(nsteps)} steps, {offset:.3f} sd from the mode, covered {covered.astype(int).tolist()}")
    out = {key: np.asarray(v) for key, v in out.items()}
    out.update(coverage=out["covered"].mean(axis=0), k=len(seeds), level=level, clean=clean, sigma=sigma,
               names=problem.names, true_values=true_values)
    return out


def binomial_interval(hits: int, k: int, z: float = 1.96):
    """Wilson's score interval of a binomial proportion (``z`` = 1.96: 95 %)."""
    p = hits / k
    centre = (p + z * z / (2 * k)) / (1 + z * z / k)
    half = z * np.sqrt(p * (1 - p) / k + z * z / (4 * k * k)) / (1 + z * z / k)
    return float(centre - half), float(centre + half)
