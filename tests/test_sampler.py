"""The calibration's posterior beyond the Laplace normal (calibrate.sampler, calibrate.posterior):
NUTS through forward-mode gradients, its diagnostics, the check of the Laplace draws through the
engine (stick-slip violations, importance weights) and msidm calibrate's options for them."""

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msidm_jax.calibrate import coverage, posterior, sampler
from msidm_jax.calibrate import problem as cp
from msidm_jax.cli import main



def needs_uq():
    pytest.importorskip("blackjax")
    pytest.importorskip("arviz")

NAMES = coverage.SYNTHETIC_NAMES
TRUE = np.array(coverage.SYNTHETIC_TRUTH)
small_problem = coverage.synthetic_problem  # two values the four steps pin, three cycles: cheap


def test_forward_mode_gradient_is_reverse_modes():
    f = lambda x: jnp.sum(jnp.sin(x) * x ** 2) + x[0] * x[1]  # noqa: E731
    g = sampler.forward_mode(f)
    x = jnp.array([0.3, -1.2, 2.0])
    v, grad = jax.value_and_grad(g)(x)
    assert float(v) == pytest.approx(float(f(x)))
    np.testing.assert_allclose(np.asarray(grad), np.asarray(jax.grad(f)(x)), rtol=1e-12)


def test_nuts_chains_recover_a_correlated_normal():
    """run_chains on a known target: the mean and covariance within their Monte-Carlo error, and
    ArviZ's diagnostics of converged chains."""
    needs_uq()
    cov = np.array([[1.0, 0.8], [0.8, 1.0]]) * np.array([[1.0, 2.0], [2.0, 4.0]])
    prec = jnp.asarray(np.linalg.inv(cov))
    mean = jnp.array([1.0, -2.0])
    logdensity = sampler.forward_mode(lambda z: -0.5 * (z - mean) @ prec @ (z - mean))
    z, info = sampler.run_chains(logdensity, np.zeros((4, 2)), draws=200, warmup=60, seed=1)
    assert z.shape == (4, 200, 2)
    flat = z.reshape(-1, 2)
    d = sampler.diagnose(z, ("a", "b"))
    ess = min(d["ess_bulk"].values())
    assert max(d["rhat"].values()) < 1.05 and ess > 150  # of 800 draws
    assert info["divergent"].sum() == 0
    np.testing.assert_allclose(flat.mean(axis=0), np.asarray(mean), atol=5 * np.sqrt(np.diag(cov) / ess).max())
    # each (co)variance within 4 of its Monte-Carlo sds, sqrt(2 / ESS) relative to the scale
    np.testing.assert_allclose(np.cov(flat.T), cov, atol=4 * np.sqrt(2 / ess) * np.max(np.diag(cov)))


def test_nuts_step_is_traced_once_through_warmup_and_draws():
    """The NUTS step is compiled once per run: the step sizes of dual averaging and the kept one
    (weakly and strongly typed scalars) must not each trace it again (9 s of compile each on the
    simulator's gradient). Counted by the traces of the log-density."""
    needs_uq()
    traces = []

    def f(z):
        traces.append(1)
        return -0.5 * jnp.sum(z ** 2)

    def count(**kw):
        traces.clear()
        sampler.run_chains(sampler.forward_mode(f), np.zeros((kw.pop("chains"), 2)), seed=0, **kw)
        return len(traces)

    # draws only (one step size) against two chains with a warm-up: the same traces
    assert count(chains=1, warmup=0, draws=2) == count(chains=2, warmup=4, draws=3)


def _linear_case(shift=0.0, n_draws=4000):
    """A posterior whose exact log-density is the Laplace normal's (linear residuals, the normal
    centred on the exact mode), or that normal shifted by ``shift`` posterior sigmas."""
    names = list(NAMES)
    lo = np.array([cp.PARAMETERS[n].lo for n in names])
    hi = np.array([cp.PARAMETERS[n].hi for n in names])
    m0, s0 = posterior.prior_log(lo, hi)
    jac = np.array([[20.0, 5.0], [0.0, 10.0], [0.0, 0.0]])  # the third row: a hinge, flat here
    target = np.log([45.0, 2.2e6])
    prec = jac.T @ jac + np.diag(1 / s0 ** 2)
    mode = np.linalg.solve(prec, jac.T @ jac @ target + m0 / s0 ** 2)
    cov = np.linalg.inv(prec)
    mean = mode + shift * np.sqrt(np.diag(cov))
    theta = np.random.default_rng(0).multivariate_normal(mean, cov, n_draws)
    res = (theta - target) @ jac.T
    post = posterior.Posterior(names=tuple(names), lo=lo, hi=hi, optimum=np.exp(mean), mean_log=mean, cov_log=cov,
                               draws=np.exp(theta))
    problem = types.SimpleNamespace(targets=types.SimpleNamespace(
        trajectory=None, steps=(object(), object()), stick_slip=(cp.StickSlip(4.0, 80.0, False),)))
    return problem, post, res


def test_check_weights_are_flat_where_the_laplace_normal_is_exact():
    problem, post, res = _linear_case()
    chk = posterior.check_draws(problem, post, residuals=res)
    assert chk["summary"]["weights_ess_fraction"] == pytest.approx(1.0, abs=1e-9)
    assert chk["summary"]["violating_fraction"] == 0.0
    # a normal off the mode by one sigma in each value: the weights see it
    problem, post, res = _linear_case(shift=1.0)
    assert posterior.check_draws(problem, post, residuals=res)["summary"]["weights_ess_fraction"] < 0.6


def test_check_counts_stick_slip_violations_and_failures():
    problem, post, res = _linear_case(n_draws=10)
    res[:3, 2] = [0.5, 0.0, 2.0]    # draws 0 and 2 break the hinge (clear stick-slip lost)
    res[5, 0] = np.nan              # draw 5's simulation failed
    chk = posterior.check_draws(problem, post, residuals=res)
    assert chk["violating"].tolist() == [True, False, True] + [False] * 7
    assert chk["summary"]["violating_fraction"] == 0.2 and chk["summary"]["failed_fraction"] == 0.1
    assert chk["summary"]["violating_by_condition"] == {"clear stick-slip at 4 A, 80 Hz": 0.2}
    assert chk["log_weights"][5] == -np.inf and post.n_draws == 10
    weighted = dataclasses.replace(post, log_weights=chk["log_weights"])
    assert weighted.weights()[5] == 0.0 and weighted.weights().sum() == pytest.approx(1.0)
    assert not np.any(np.all(weighted.resample(50, seed=2).draws == post.draws[5], axis=1))


def test_weights_survive_the_file(tmp_path):
    problem, post, res = _linear_case(n_draws=6)
    res[1, 0] = np.nan
    lw = posterior.check_draws(problem, post, residuals=res)["log_weights"]
    path = tmp_path / "p.json"
    posterior.save(path, dataclasses.replace(post, log_weights=lw))
    back = posterior.load(path)
    np.testing.assert_array_equal(back.log_weights, lw)
    lo, hi = back.weighted_interval(0.9)
    assert np.all(lo <= hi)


def test_draw_residuals_as_lanes_are_each_draws_own():
    """All draws' conditions as lanes of one engine run give each draw's data_residuals."""
    problem = small_problem(steps=(1.15e-6, 9.19e-6, 10.7e-6, 8.21e-6), stick_slip=(cp.StickSlip(4.0, 80.0, False),))
    draws = TRUE * np.array([[1.0, 1.0], [0.8, 1.3]])
    lanes = posterior.draw_residuals(problem, draws)
    one = jax.jit(lambda v: cp.data_residuals(problem, v)[0])
    each = np.stack([np.asarray(one(jnp.asarray(v))) for v in draws])
    assert lanes.shape == (2, 5)
    # the engine's lanes step each variant on its own: equal to a fraction of a nanometre (0.02 sigma = 1 nm)
    np.testing.assert_allclose(lanes, each, rtol=1e-6, atol=0.02)


@pytest.mark.slow  # minutes: the engine's forward-mode gradient compiled inside NUTS's trajectories, ~600 gradients
def test_nuts_through_the_simulator_agrees_with_the_laplace_normal():
    """Two values pinned by four steps: the exact posterior is near-normal, so NUTS (through the
    engine's jacfwd) and the Laplace approximation agree; the chains mix without divergences."""
    needs_uq()
    from msidm_jax.calibrate.fit import result_at

    clean = posterior.draw_residuals(small_problem(), TRUE[None])[0] * 52e-9
    problem = small_problem(steps=tuple(clean))
    result = result_at(problem, TRUE)
    jac = np.asarray(jax.jit(jax.jacfwd(lambda lv: cp.data_residuals(problem, jnp.exp(lv))[0]))(jnp.log(TRUE)))
    lap = posterior.laplace(result, dict(jacobian=jac, singular_values=np.linalg.svd(jac, compute_uv=False)),
                            n_draws=200)
    post = sampler.nuts(problem, lap, chains=2, draws=25, warmup=15, seed=0)
    d = post.diagnostics
    assert post.method == "nuts" and post.n_draws == 50
    assert d["divergences"] == 0 and d["max_rhat"] < 1.1 and d["min_ess_bulk"] > 20
    np.testing.assert_allclose(np.sqrt(np.diag(post.cov_log)), lap.sd_log(), rtol=0.35)
    np.testing.assert_allclose(post.mean_log, lap.mean_log, atol=3 * lap.sd_log().max() / np.sqrt(d["min_ess_bulk"]))


@pytest.mark.parametrize("argv, words", [
    (["calibrate", "--sampler", "mcmc"], ["--sampler", "invalid choice"]),
    (["calibrate", "--chains", "1"], ["--chains", ">= 2"]),
    (["calibrate", "--warmup", "-1"], ["--warmup", "-1"]),
    (["calibrate", "--draw-check", "drop"], ["--draw-check", "invalid choice"]),
    (["calibrate", "--adapt", "2", "--draw-check", "reject"], ["--adapt", "--draw-check weights", "reject"]),
    (["calibrate", "--adapt", "2", "--sampler", "nuts"], ["--adapt", "--sampler laplace", "nuts"]),
    (["calibrate", "--adapt", "-1"], ["--adapt", "-1"]),
])
def test_calibrate_refuses_bad_posterior_options(argv, words, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err
