"""NUTS on the calibration's posterior, through the simulator's forward-mode derivatives.

The target is the exact posterior of the fitted values (docs/calibration.md, "Posterior"): in
their logs theta, the data's -0.5 |residuals|^2 (``problem.data_residuals``, the batch engine)
plus the prior of ``posterior.laplace`` (each theta normal about its range's log-midpoint with a
quarter of its log-range as sigma), truncated to the ranges. The sampler moves in the fit's
unconstrained coordinates u, theta = log lo + sigmoid(u) (log hi - log lo) (``problem.to_values``),
so it never leaves a range; the density of u carries the map's Jacobian,
log |d theta / d u| = log sigmoid(u) + log sigmoid(-u) + const.

The batch engine is differentiable in forward mode only (a while loop), so the gradient is
``jax.jacfwd`` (n tangents, the fit's own Jacobian) wrapped as a custom VJP for blackjax.
Warm start from the Laplace approximation: the coordinates are whitened by it, u = u_hat + L z
with L L^T the Laplace covariance carried to u (so the mass matrix is that covariance), the
chains start at Laplace draws, and each chain adapts only its step size (dual averaging to an
acceptance of 0.8) over the warm-up. Diagnostics by ArviZ: rank-normalized split R-hat, bulk and
tail effective sample sizes of each log-value; divergences counted by blackjax.

Needs the optional extra ``uq`` (``pip install 'msidm_jax[uq]'``: blackjax and arviz).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from .posterior import Posterior, log_prior
from .problem import data_residuals

__all__ = ["nuts", "run_chains", "log_density", "forward_mode", "require_uq", "diagnose"]

TARGET_ACCEPTANCE = 0.8
INITIAL_STEP_SIZE = 0.5  # in Laplace-whitened coordinates, where the Laplace normal is N(0, I)


def require_uq():
    """Import blackjax and arviz, or say how to install them (a ``RuntimeError``)."""
    try:
        import arviz  # noqa: F401
        import blackjax  # noqa: F401
    except ImportError as exc:
        raise RuntimeError(f"the NUTS sampler needs blackjax and arviz ({exc.name} is not installed): "
                           "pip install 'msidm_jax[uq]'") from None


def log_density(problem, lo, hi):
    """u (n,) -> the log-posterior density of the unconstrained coordinates (up to a constant);
    -inf where a simulation fails."""
    a, b = jnp.log(jnp.asarray(lo, float)), jnp.log(jnp.asarray(hi, float))
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)

    def f(u):
        theta = a + jax.nn.sigmoid(u) * (b - a)
        res, _ = data_residuals(problem, jnp.exp(theta))
        value = (-0.5 * jnp.sum(res ** 2) + log_prior(theta, lo, hi)
                 + jnp.sum(jax.nn.log_sigmoid(u) + jax.nn.log_sigmoid(-u)))
        return jnp.where(jnp.isfinite(value), value, -jnp.inf)

    return f


def forward_mode(f):
    """f with its gradient by forward mode (jacfwd), as a function reverse mode can differentiate."""
    value_and_grad = jax.jacfwd(lambda x: (lambda y: (y, y))(f(x)), has_aux=True)

    @jax.custom_vjp
    def g(x):
        return f(x)

    def fwd(x):
        grad, value = value_and_grad(x)
        return value, jnp.where(jnp.isfinite(grad), grad, 0.0)

    g.defvjp(fwd, lambda grad, ct: (ct * grad,))
    return g


def diagnose(draws_log, names):
    """ArviZ's rank-normalized split R-hat and bulk / tail ESS of (chains, draws, n) log-values."""
    import arviz as az

    out = dict(rhat={}, ess_bulk={}, ess_tail={})
    for j, name in enumerate(names):
        x = np.asarray(draws_log[:, :, j])
        out["rhat"][name] = float(az.rhat(x))
        out["ess_bulk"][name] = float(az.ess(x, method="bulk"))
        out["ess_tail"][name] = float(az.ess(x, method="tail"))
    return out


def run_chains(logdensity, z_starts, *, draws: int, warmup: int, seed: int = 0, max_doublings: int = 7, log=None,
               on_chain=None):
    """NUTS chains (blackjax) on ``logdensity`` (jax-differentiable, of z (n,)) with a unit mass
    matrix, one chain per row of ``z_starts`` (chains, n), one after another; each adapts its step
    size by dual averaging over ``warmup`` steps, then keeps it for its ``draws``. Returns
    (z (chains, draws, n), dict of per-chain step sizes and per-draw divergences, acceptance and
    leapfrog steps, warm-up divergences, gradient evaluations, seconds). ``on_chain(c, z, info)`` is
    called after each chain (a long run that is stopped keeps the chains it finished)."""
    require_uq()
    import blackjax

    log = log or (lambda *a: None)
    z_starts = np.atleast_2d(np.asarray(z_starts, float))
    chains, n = z_starts.shape
    kernel = blackjax.nuts.build_kernel()
    da_init, da_update, da_final = blackjax.adaptation.step_size.dual_averaging_adaptation(TARGET_ACCEPTANCE)
    unit = jnp.ones(n)

    @jax.jit
    def init(z):
        return blackjax.nuts.init(z, logdensity)

    @jax.jit
    def step(key, state, step_size):
        state, info = kernel(key, state, logdensity, step_size, unit, max_num_doublings=max_doublings)
        return state, (info.acceptance_rate, info.is_divergent, info.num_integration_steps)

    keys = jax.random.split(jax.random.PRNGKey(seed), chains)
    z = np.empty((chains, draws, n))
    info = dict(divergent=np.zeros((chains, draws), bool), acceptance=np.zeros((chains, draws)),
                leapfrog_steps=np.zeros((chains, draws), int), warmup_divergences=np.zeros(chains, int),
                step_size=np.zeros(chains), gradient_evaluations=0)
    t0 = time.perf_counter()
    total = chains * (warmup + draws)
    for c in range(chains):
        state = init(jnp.asarray(z_starts[c]))
        info["gradient_evaluations"] += 1
        da = da_init(INITIAL_STEP_SIZE)
        step_size = np.float64(INITIAL_STEP_SIZE)
        for k, key in enumerate(jax.random.split(keys[c], warmup + draws)):
            if k < warmup:
                # a numpy float64 every time: dual averaging's first step size is weakly typed, its later
                # ones and da_final's are not, and each type would compile the NUTS step again (9 s each)
                state, (acc, div, nsteps) = step(key, state, np.float64(jnp.exp(da.log_step_size)))
                da = da_update(da, acc)
                info["warmup_divergences"][c] += int(div)
                if k == warmup - 1:
                    step_size = np.float64(da_final(da))
            else:
                state, (acc, div, nsteps) = step(key, state, step_size)
                j = k - warmup
                z[c, j] = np.asarray(state.position)
                info["divergent"][c, j], info["acceptance"][c, j] = bool(div), float(acc)
                info["leapfrog_steps"][c, j] = int(nsteps)
            info["gradient_evaluations"] += int(nsteps)
            done = c * (warmup + draws) + k + 1
            if done % 10 == 0 or done == total:
                el, g = time.perf_counter() - t0, info["gradient_evaluations"]
                log(f"  nuts: chain {c + 1}/{chains}, {'warm-up' if k < warmup else 'draw'} "
                    f"{k + 1 if k < warmup else k - warmup + 1}, {g} gradients, {el:.0f} s "
                    f"({el / g:.2f} s per gradient, about {el / done * (total - done):.0f} s left)")
        info["step_size"][c] = step_size
        info["seconds"] = time.perf_counter() - t0
        if on_chain is not None:
            on_chain(c, z[:c + 1], info)
    return z, info


def nuts(problem, laplace_post: Posterior, *, chains: int = 4, draws: int = 200, warmup: int = 100, seed: int = 0,
         max_doublings: int = 7, log=None, on_chain=None) -> Posterior:
    """``chains`` NUTS chains of ``draws`` draws each after ``warmup`` step-size adaptation steps,
    warm-started from ``laplace_post`` (``posterior.laplace`` of the same problem); returns the
    draws (chain after chain) as a ``Posterior`` with method "nuts", its mean and covariance in
    log-values those of the draws, and the diagnostics. ``on_chain(c, z, info)``: ``run_chains``'s,
    z in the whitened coordinates."""
    require_uq()
    if chains < 1 or draws < 1 or warmup < 0:
        raise ValueError(f"chains = {chains}, draws = {draws}, warmup = {warmup}: need chains >= 1, draws >= 1, "
                         "warmup >= 0")
    if tuple(laplace_post.names) != tuple(problem.names):
        raise ValueError(f"the Laplace posterior's parameters {laplace_post.names} are not the problem's {problem.names}")
    if problem.base.material.coupling == "magnetoelastic":
        (log or print)("msidm calibrate: note: with material.coupling = magnetoelastic the engine's forward-mode "
                       "gradient is checked at 0.4 and 4 A, not with a slow amplifier and stiff bristles, where the "
                       "field mode oscillates with the rod (docs/sweeps.md, Derivatives); NUTS follows it")
    lo, hi = np.asarray(laplace_post.lo, float), np.asarray(laplace_post.hi, float)
    a, b = np.log(lo), np.log(hi)
    n = lo.size

    def to_u(theta):
        s = np.clip((theta - a) / (b - a), 1e-9, 1 - 1e-9)
        return np.log(s / (1 - s))

    # the Laplace normal carried to u: u_hat, and d theta / d u = (b - a) s (1 - s) at u_hat
    u_hat = to_u(np.asarray(laplace_post.mean_log, float))
    s_hat = 1 / (1 + np.exp(-u_hat))
    scale = (b - a) * s_hat * (1 - s_hat)
    chol = np.linalg.cholesky(np.asarray(laplace_post.cov_log) / np.outer(scale, scale))
    log_u = log_density(problem, lo, hi)
    u_hat_j, chol_j = jnp.asarray(u_hat), jnp.asarray(chol)
    logdensity = forward_mode(lambda z: log_u(u_hat_j + chol_j @ z))
    rng = np.random.default_rng(seed)
    starts = laplace_post.draws[rng.choice(laplace_post.n_draws, chains, replace=laplace_post.n_draws < chains)]
    z0 = np.linalg.solve(chol, (to_u(np.log(starts)) - u_hat).T).T
    z, info = run_chains(logdensity, z0, draws=draws, warmup=warmup, seed=seed, max_doublings=max_doublings, log=log,
                         on_chain=on_chain)
    theta = a + (b - a) / (1 + np.exp(-(u_hat + z @ chol.T)))  # (chains, draws, n)
    diag = diagnose(theta, problem.names) if chains > 1 else dict(rhat={}, ess_bulk={}, ess_tail={})
    grads = info["gradient_evaluations"]
    diag.update(sampler="blackjax NUTS, Laplace-whitened, step size by dual averaging", chains=int(chains),
                draws_per_chain=int(draws), warmup=int(warmup), seed=int(seed), max_doublings=int(max_doublings),
                step_size=info["step_size"].tolist(), divergences=int(info["divergent"].sum()),
                warmup_divergences=int(info["warmup_divergences"].sum()),
                acceptance=float(info["acceptance"].mean()), mean_leapfrog_steps=float(info["leapfrog_steps"].mean()),
                gradient_evaluations=int(grads), seconds=float(info["seconds"]),
                seconds_per_gradient=float(info["seconds"] / max(grads, 1)),
                max_rhat=float(max(diag["rhat"].values(), default=np.nan)),
                min_ess_bulk=float(min(diag["ess_bulk"].values(), default=np.nan)),
                laplace_mean_log=[float(x) for x in laplace_post.mean_log])
    flat = theta.reshape(-1, n)
    return Posterior(names=tuple(problem.names), lo=lo, hi=hi, optimum=np.asarray(laplace_post.optimum, float),
                     mean_log=flat.mean(axis=0), cov_log=np.atleast_2d(np.cov(flat.T)), draws=np.exp(flat),
                     method="nuts", source=laplace_post.source, diagnostics=diag)
