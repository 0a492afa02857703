"""The calibration's posterior (calibrate.posterior): the Laplace algebra, the truncation to the
ranges, the file round trip, and the shipped zhao2018 posterior as lanes of designs."""

import dataclasses
import types

import numpy as np
import pytest

from msidm_jax import get_param, preset
from msidm_jax.calibrate import posterior
from msidm_jax.calibrate.problem import BRISTLE_DAMPING_RATIO, PARAMETERS


def fake_result(names, values, jac):
    params = tuple(PARAMETERS[n] for n in names)
    problem = types.SimpleNamespace(parameters=params, names=tuple(names), targets=types.SimpleNamespace(name="synthetic"))
    result = types.SimpleNamespace(problem=problem, values=np.asarray(values, float), data_cost=0.0)
    sv = np.linalg.svd(jac, compute_uv=False)
    return result, dict(jacobian=np.asarray(jac, float), singular_values=sv)


def test_laplace_covariance_is_data_plus_prior_precision():
    names = ["coil.resistance", "mechanics.rod_damping"]
    jac = np.array([[40.0, 0.0], [0.0, 0.0], [10.0, 0.0]])  # the data see only the first log-value
    result, ident = fake_result(names, [4.0, 500.0], jac)
    post = posterior.laplace(result, ident, n_draws=20000, seed=3)
    lo = np.array([PARAMETERS[n].lo for n in names])
    hi = np.array([PARAMETERS[n].hi for n in names])
    s0 = np.log(hi / lo) / 4
    expected = np.linalg.inv(jac.T @ jac + np.diag(1 / s0 ** 2))
    np.testing.assert_allclose(post.cov_log, expected, rtol=1e-12)
    # the pinned direction shrinks to ~1/|J column|, the unseen one keeps the prior's width
    assert post.sd_log()[0] == pytest.approx(1 / np.hypot(40, 10), rel=1e-3)
    assert post.sd_log()[1] == pytest.approx(s0[1], rel=1e-12)
    # draws: centred on the optimum, with the covariance (the pinned direction is far from the bounds)
    logd = np.log(post.draws)
    assert np.all((post.draws >= lo) & (post.draws <= hi))
    assert np.mean(logd[:, 0]) == pytest.approx(np.log(4.0), abs=4 * post.sd_log()[0] / np.sqrt(20000))
    assert np.std(logd[:, 0]) == pytest.approx(post.sd_log()[0], rel=0.03)
    # the unseen direction is truncated at the range (+-2 prior sigma about the midpoint): ~5 % redrawn
    assert 0.02 < post.diagnostics["redrawn_fraction"] < 0.12


def test_save_load_round_trip_and_errors(tmp_path):
    post = posterior.preset_posterior("zhao2018")
    path = tmp_path / "p.json"
    posterior.save(path, post)
    back = posterior.load(path)
    assert back.names == post.names and back.method == post.method == "laplace+amis"
    np.testing.assert_array_equal(back.draws, post.draws)
    np.testing.assert_array_equal(back.log_weights, post.log_weights)
    assert back.diagnostics == post.diagnostics
    np.testing.assert_array_equal(back.cov_log, post.cov_log)
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="format"):
        posterior.load(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="posterior file"):
        posterior.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="no shipped posterior"):
        posterior.preset_posterior("paper")


def test_shipped_zhao2018_posterior_as_lanes():
    post = posterior.preset_posterior("zhao2018")
    base = preset("zhao2018")
    # 1000 Laplace draws and 10 rounds of adaptive importance sampling, those with a weight kept
    assert post.method == "laplace+amis" and set(post.names) == set(PARAMETERS)
    ess = [h["weights_ess"] for h in post.diagnostics["adaptation"]]
    assert len(ess) == 11 and ess[0] < 20 and posterior.weights_ess(post.log_weights) > 100
    assert post.diagnostics["pruned"]["mass_dropped"] < 1e-4 and post.n_draws == post.diagnostics["pruned"]["kept"]
    # the optimum is the preset's values; the three data directions pin the return permeability best
    assert post.optimum[post.names.index("coil.resistance")] == pytest.approx(float(base.coil.resistance), rel=1e-6)
    w, t = post.weights(), np.log(post.draws)
    assert np.argmin(np.sqrt(w @ (t - w @ t) ** 2)) == post.names.index("coil.return_permeability")
    assert np.all((post.draws >= post.lo) & (post.draws <= post.hi))
    d = posterior.posterior_designs(base, post, n=7, seed=1)
    sub = post.subset(7, seed=1)
    np.testing.assert_allclose(np.asarray(d.coil.resistance), sub.draws[:, post.names.index("coil.resistance")])
    # the damping ratio sets sigma1 from each draw's own bristle stiffness
    k = np.asarray(get_param(d, "friction.bristle_stiffness"))
    c = np.asarray(get_param(d, "friction.bristle_damping"))
    ratio = sub.draws[:, post.names.index(BRISTLE_DAMPING_RATIO)]
    np.testing.assert_allclose(c, ratio * 2 * np.sqrt(k * float(base.mechanics.slider_mass)), rtol=1e-12)
    # what is not fitted stays the design's
    np.testing.assert_allclose(np.asarray(d.drive.frequency), float(base.drive.frequency))


def test_weighted_draws_are_resampled_for_prediction():
    """A posterior with importance weights gives predictions draws resampled in proportion to them
    (every quantile downstream is then the corrected posterior's); one without gives its subset."""
    post = posterior.preset_posterior("zhao2018")
    lw = np.full(post.n_draws, -np.inf)
    lw[[3, 10]] = [0.0, np.log(3.0)]  # weights 1/4 and 3/4, every other draw 0
    r = dataclasses.replace(post, log_weights=lw).predictive(4000, seed=0)
    assert r.n_draws == 4000 and r.log_weights is None
    hit10 = np.all(r.draws == post.draws[10], axis=1)
    assert np.all(hit10 | np.all(r.draws == post.draws[3], axis=1))
    assert abs(hit10.mean() - 0.75) < 0.03  # binomial sd 0.007
    res = r.diagnostics["resampled"]
    assert res["distinct"] == 2 and res["of"] == post.n_draws and res["weights_ess"] == pytest.approx(1.6)
    plain = dataclasses.replace(post, log_weights=None)
    assert plain.predictive() is plain
    np.testing.assert_array_equal(plain.predictive(5, seed=2).draws, plain.subset(5, seed=2).draws)


def test_adaptive_multiple_importance_sampling_corrects_a_cut_and_curved_posterior():
    """As on the paper's data: the data pin one log-value (a = 1 + 0.3 b^2, sigma 0.05), a one-sided
    condition cuts the other (b <= -0.3: a hinge residual, flat at the mode, so the Laplace normal
    knows nothing of it) and the prior alone sees b. Few Laplace draws carry the weight (ESS 4-44 of
    1000 over three seeds); after 4 rounds many more do (> 10x), and the weighted means and sds are
    the exact posterior's (by quadrature on a grid over the box) to within 0.2 sd and 25 %, where
    the Laplace draws' weighted ones are further off."""
    lo, hi = np.exp(np.full(2, -2.0)), np.exp(np.full(2, 2.0))   # prior: N(0, 1) in each log-value

    def residuals(values):
        t = np.log(values)
        return np.stack([(t[:, 0] - 1.0 - 0.3 * t[:, 1] ** 2) / 0.05, np.maximum(t[:, 1] + 0.3, 0.0) / 0.01], 1)

    g = np.linspace(-2, 2, 1601)
    ta, tb = np.meshgrid(g, g, indexing="ij")
    logp = -0.5 * (((ta - 1 - 0.3 * tb ** 2) / 0.05) ** 2 + (np.maximum(tb + 0.3, 0) / 0.01) ** 2 + ta ** 2 + tb ** 2)
    p = np.exp(logp - logp.max())
    p /= p.sum()
    exact_mean = np.array([(p * ta).sum(), (p * tb).sum()])
    exact_sd = np.sqrt(np.array([(p * ta ** 2).sum(), (p * tb ** 2).sum()]) - exact_mean ** 2)

    def errors(post):  # (mean error in exact sds, relative sd error), each value's worst
        w, t = post.weights(), np.log(post.draws)
        m = w @ t
        return np.max(np.abs(m - exact_mean) / exact_sd), np.max(np.abs(np.sqrt(w @ (t - m) ** 2) / exact_sd - 1))

    problem = types.SimpleNamespace(targets=types.SimpleNamespace(trajectory=None, steps=(), stick_slip=()))
    mean, cov = np.array([1.0, 0.0]), np.linalg.inv(np.diag([1 / 0.05 ** 2 + 1.0, 1.0]))
    for seed in range(3):
        draws, redrawn = posterior._truncated_normal(mean, cov, np.log(lo), np.log(hi), 1000, seed)
        lap = posterior.Posterior(names=("a", "b"), lo=lo, hi=hi, optimum=np.exp(mean), mean_log=mean, cov_log=cov,
                                  draws=np.exp(draws), diagnostics=dict(redrawn_fraction=redrawn))
        checked = posterior.apply_check(problem, lap, "weights", residuals=residuals(lap.draws))
        amis = posterior.adapt(problem, checked, 4, seed=seed + 1, residuals_fn=residuals)
        ess = [h["weights_ess"] for h in amis.diagnostics["adaptation"]]
        assert amis.method == "laplace+amis" and len(ess) == 5 and amis.n_draws == 5000
        assert ess[0] == pytest.approx(posterior.weights_ess(checked.log_weights), rel=1e-9)
        assert ess[-1] > 10 * ess[0], ess  # every round's draws count, each against the mixture of proposals
        w = amis.weights()
        np.testing.assert_allclose(amis.mean_log, w @ np.log(amis.draws), rtol=1e-12)  # the weighted moments
        e_mean, e_sd = errors(amis)
        assert e_mean < 0.2 and e_sd < 0.25, (seed, e_mean, e_sd)
        assert max(errors(checked)) > max(e_mean, e_sd), seed
    with pytest.raises(ValueError, match="rounds = 0"):
        posterior.adapt(problem, lap, 0, residuals_fn=residuals)


def test_pruning_keeps_the_weighted_mass():
    post = posterior.preset_posterior("zhao2018")
    p = post.pruned(1e-3)
    d = p.diagnostics["pruned"]
    w = post.weights()
    keep = w >= 1e-3 * w.max()
    assert d["of"] == post.n_draws and d["kept"] == p.n_draws == keep.sum() < post.n_draws
    # each dropped draw weighs less than 1e-3 of the largest: the dropped mass is bounded by that
    assert d["mass_dropped"] == pytest.approx(w[~keep].sum()) and d["mass_dropped"] <= (~keep).sum() * 1e-3 * w.max()
    np.testing.assert_allclose(p.weights(), w[w >= 1e-3 * w.max()] / w[w >= 1e-3 * w.max()].sum(), rtol=1e-12)
    plain = dataclasses.replace(post, log_weights=None)
    assert plain.pruned() is plain
