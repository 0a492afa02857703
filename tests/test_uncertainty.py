"""Posterior predictive uncertainty (msidm_jax.uncertainty): the bands' quantiles against numpy,
a posterior of identical draws against the single run, draws as lanes, and ``msidm simulate
--posterior`` (its output, its exit status and its refusals)."""

import dataclasses
import json

import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax import uncertainty as unc
from msidm_jax.calibrate.posterior import preset_posterior
from msidm_jax.cli import main

CYCLES = 3  # the simulate CLI's runs below use the same program (cycles, first left out)


def test_band_is_numpys_quantiles_over_the_draws_with_a_result():
    rng = np.random.default_rng(4)
    v = rng.lognormal(size=(41, 3))
    v[[2, 7], 1] = np.nan        # two draws without a result at condition 1
    v[:, 2] = np.nan             # none at condition 2
    b = unc.band(v)
    for name, q in unc.QUANTILES.items():
        np.testing.assert_array_equal(b[name][:2], [np.quantile(v[:, 0], q), np.quantile(v[~np.isnan(v[:, 1]), 1], q)])
        assert np.isnan(b[name][2])
    np.testing.assert_array_equal(b["n"], [41, 39, 0])
    s = unc.summary(v[:, 0])
    assert s["median"] == np.median(v[:, 0]) and s["n"] == 41 and isinstance(s["q05"], float)
    assert unc.format_band(s, lambda x: f"{x:.2f}") == f"{s['median']:.2f} [{s['q05']:.2f}, {s['q95']:.2f}]"
    assert unc.format_band(unc.summary(v[:, 2]), str) == "no draw has a result"


def test_resolve_posterior_names_what_it_accepts(tmp_path):
    post = unc.resolve_posterior("zhao2018")
    assert post.method == "laplace+amis" and post.n_draws > 1000 and unc.resolve_posterior(post) is post
    with pytest.raises(ValueError, match="neither a file nor a preset with a shipped posterior.*zhao2018"):
        unc.resolve_posterior("paper")
    with pytest.raises(FileNotFoundError, match="posterior file"):
        unc.resolve_posterior(str(tmp_path / "none.json"))


def identical(n):
    """A posterior whose n draws are all the optimum (the preset's own values)."""
    post = preset_posterior("zhao2018")
    return dataclasses.replace(post, draws=np.repeat(post.optimum[None], n, 0), log_weights=None)


def test_identical_draws_give_a_zero_width_band_equal_to_the_single_run():
    """Four identical draws and the design itself (the nominal lane, not set through the draws) in
    one compiled run: a zero-width band at the nominal result (the same program as the CLI test's)."""
    design = mj.preset("zhao2018")
    pred = unc.predict(design, identical(4), nominal=True, n_cycles=CYCLES, n_transient=1)
    assert pred.n_draws == 4 and pred.n_conditions == 1 and pred.lanes == 5
    for m in ("steady_step", "mean_velocity", "staircase_index", "staircase_departure", "preload_needed", "margin"):
        b = pred.band(m)
        assert b["q05"][0] == b["median"][0] == b["q95"][0] and b["n"][0] == 4, m   # zero width
        np.testing.assert_allclose(pred.per_draw[m][:, 0], pred.nominal[m][0], rtol=1e-12, err_msg=m)
    assert pred.per_draw["steady_step"][0, 0] == pytest.approx(12.70e-6, abs=0.05e-6)
    np.testing.assert_array_equal(pred.per_draw["status"][:, 0], pred.nominal["status"][0])
    assert pred.fractions()["failed"][0] == 0.0
    s = pred.summary(0)
    assert s["draws"] == 4 and s["lanes"] == 5 and s["condition"] == {}
    assert s["metrics"]["steady_step"]["unit"] == "m" and s["compile_seconds"] >= 0 and s["seconds"] > 0


def test_conditions_are_lanes_and_the_bands_are_numpys_quantiles_of_the_draws():
    """Two draws at two conditions and the design itself at a condition of its own (5 lanes: the
    program of the tests around): per-condition bands are numpy's quantiles of the per-draw results."""
    design = mj.preset("zhao2018")
    post = preset_posterior("zhao2018").subset(2, seed=5)
    cond = {"drive.current_max": np.array([0.4, 4.0]), "drive.frequency": np.array([10.0, 10.0])}
    pred = unc.predict(design, post, conditions=cond, nominal={"drive.current_max": 4.0, "drive.frequency": 10.0},
                       n_cycles=CYCLES, n_transient=1)
    assert pred.per_draw["steady_step"].shape == (2, 2) and pred.lanes == 2 * 2 + 1
    assert pred.resampled["of"] == 2 and pred.summary(0)["resampled"] == pred.resampled  # the draws carry weights
    for m in ("steady_step", "staircase_index"):
        b = pred.band(m)
        for q, level in unc.QUANTILES.items():
            np.testing.assert_array_equal(b[q], np.quantile(pred.per_draw[m], level, axis=0))
    # the nominal lane is the preset at 4 A (its calibrated 12.7 µm); 0.4 A steps less than 4 A under every draw
    assert pred.nominal["steady_step"][0] == pytest.approx(12.70e-6, abs=0.05e-6)
    assert pred.nominal_conditions == {"drive.current_max": np.array([4.0]), "drive.frequency": np.array([10.0])}
    assert np.all(pred.per_draw["steady_step"][:, 0] < pred.per_draw["steady_step"][:, 1])


def test_draws_as_lanes_set_each_draw_and_keep_the_rest():
    post = preset_posterior("zhao2018").subset(3, seed=2)
    base = mj.broadcast_design(mj.set_params(mj.preset("zhao2018"), **{"drive.frequency": 20.0}), 2)
    base = mj.set_params(base, **{"mechanics.slider_mass": np.array([1.0, 2.0])})
    lanes = unc.draw_lanes(base, post)
    j = post.names.index("coil.resistance")
    np.testing.assert_array_equal(np.asarray(lanes.coil.resistance), np.tile(post.draws[:, j], 2))  # lane b*S + s
    np.testing.assert_array_equal(np.asarray(lanes.mechanics.slider_mass), [1.0] * 3 + [2.0] * 3)
    np.testing.assert_array_equal(np.asarray(lanes.drive.frequency), np.full(6, 20.0))


def test_simulate_posterior_prints_median_and_interval_and_exits_as_the_run(capsys, tmp_path):
    path = tmp_path / "same.json"
    from msidm_jax.calibrate import posterior

    posterior.save(path, identical(5))   # 5 lanes: the program of the identical-draws test above
    code = main(["simulate", "--cycles", str(CYCLES), "--posterior", str(path), "--draws", "5", "--json"])
    out = json.loads(capsys.readouterr().out)
    # the shipped preset's drive breaks the coil's continuous-duty limits: exit 5, as without --posterior
    assert code == 5
    p = out["posterior"]
    assert p["draws"] == 5 and p["lanes"] == 5 and p["fractions"] == {"failed": 0.0, "not_steady": 0.0,
                                                                       "no_stick_slip": 0.0}
    step = p["metrics"]["steady_step"]
    assert step["q05"] == step["median"] == step["q95"]   # identical draws: a zero-width interval
    assert step["median"] == pytest.approx(out["steady_step_m"], rel=2e-3)   # the engine against diffrax
    # the text block: every metric as median [5 %, 95 %] with its 50 % band, and the status shares
    from msidm_jax.cli.simulate import print_posterior

    print_posterior(p)
    text = capsys.readouterr().out
    nm = step["median"] * 1e9
    assert f"steady step     {nm:.3f} [{nm:.3f}, {nm:.3f}] nm (50 %: [{nm:.3f}, {nm:.3f}])" in text, text
    assert "5 draws of" in text and "0.0 % failed, 0.0 % not steady, 0.0 % without stick-slip" in text
    print_posterior(p, quiet=True)
    assert "staircase index" not in capsys.readouterr().out


@pytest.mark.parametrize("argv, needles", [
    (["--posterior", "nosuch.json"], ["--posterior", "nosuch.json", "not found"]),
    (["--posterior", "paper"], ["--posterior", "'paper'", "zhao2018"]),
    (["--posterior", "zhao2018", "--draws", "99999"], ["--draws", "99999", f"[1, {preset_posterior('zhao2018').n_draws}]"]),
    (["--posterior", "zhao2018", "--draws", "0"], ["--draws", "0", ">= 1"]),
    (["--draws", "10"], ["--draws", "needs --posterior"]),
    (["--seed", "1"], ["--seed", "needs --posterior"]),
])
def test_simulate_posterior_refusals_name_the_option_and_range(capsys, argv, needles):
    assert main(["simulate", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(n in err for n in needles), err
