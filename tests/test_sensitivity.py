"""Global sensitivity (msidm_jax.sensitivity, msidm sensitivity): the Sobol' indices against analytic
cases through the engine-free path, the posterior's whitened coordinates, the box file's checks,
and one small engine run (plumbing, and the physics' answer: the current dominates the step)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax import sensitivity as sens
from msidm_jax.calibrate import posterior


def ishigami(x, a=7.0, b=0.1):
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def test_ishigami_indices_match_the_analytic_values():
    """Ishigami (a = 7, b = 0.1) over [-pi, pi]^3: the textbook first- and total-order indices."""
    a, b = 7.0, 0.1
    v1 = 0.5 * (1 + b * math.pi ** 4 / 5) ** 2
    v2 = a ** 2 / 8
    v13 = b ** 2 * math.pi ** 8 * (1 / 18 - 1 / 50)
    var = v1 + v2 + v13
    s1 = np.array([v1, v2, 0.0]) / var
    st = np.array([v1 + v13, v2, v13]) / var
    factors = [sens.Factor(f"x{j}", -math.pi, math.pi) for j in range(3)]
    res = sens.function_sensitivity(ishigami, factors, 4096, seed=3, n_resamples=100)["y"]
    np.testing.assert_allclose(res["S1"], s1, atol=0.03)
    np.testing.assert_allclose(res["ST"], st, atol=0.03)
    # the confidence intervals are honest: the analytic values within ~3 half-widths
    assert np.all(np.abs(res["S1"] - s1) < 3 * res["S1_conf"] + 0.01)
    assert np.all(np.abs(res["ST"] - st) < 3 * res["ST_conf"] + 0.01)
    assert res["n_used"] == 4096 and res["n_dropped"] == 0


def test_an_additive_model_has_s1_equal_to_st_equal_to_the_variance_shares():
    """y = 3 x0 + log(x1) + 0 x2: x0 uniform on [0, 1] (variance 9/12), x1 log-uniform on [1, e^2]
    (log x1 uniform on [0, 2], variance 4/12), x2 irrelevant. S1 = ST = the shares."""
    factors = [sens.Factor("a", 0.0, 1.0), sens.Factor("b", 1.0, math.e ** 2, "log"), sens.Factor("c", 5.0, 6.0)]
    res = sens.function_sensitivity(lambda x: 3 * x[:, 0] + np.log(x[:, 1]), factors, 1024, seed=1)["y"]
    share = np.array([9.0, 4.0, 0.0]) / 13.0
    np.testing.assert_allclose(res["S1"], share, atol=0.02)
    np.testing.assert_allclose(res["ST"], share, atol=0.02)
    assert abs(res["ST"][2]) < 1e-12  # exactly: the output never changes with x2


def test_base_points_with_a_failed_output_are_dropped_whole():
    k, n = 2, 64
    u = sens.unit_sample(k, n, seed=0)
    assert u.shape == (n * (k + 2), k) and np.all((u > 0) & (u < 1))
    y = u[:, 0] + 0.5 * u[:, 1]
    y_bad = y.copy()
    y_bad[5] = np.nan            # block 1 (rows 4..7)
    y_bad[4 * 10 + 2] = np.inf   # block 10
    full = sens.sobol_indices(y, k)
    part = sens.sobol_indices(y_bad, k)
    assert part["n_dropped"] == 2 and part["n_used"] == n - 2
    keep = np.ones(n, bool)
    keep[[1, 10]] = False
    ref = sens.sobol_indices(y.reshape(n, k + 2)[keep].ravel(), k)
    np.testing.assert_array_equal(part["S1"], ref["S1"])
    assert np.all(np.isfinite(full["S1"]))
    const = sens.sobol_indices(np.ones_like(y), k)
    assert np.all(np.isnan(const["ST"]))
    with pytest.raises(ValueError, match="power of 2"):
        sens.unit_sample(2, 12)


def test_whitened_coordinates_reproduce_the_posterior_covariance():
    post = posterior.preset_posterior("zhao2018")
    w, eig, vec = sens.whitened(post)
    np.testing.assert_allclose(w @ w.T, post.cov_log, atol=1e-12)
    np.testing.assert_allclose(vec.T @ vec, np.eye(len(post.names)), atol=1e-12)
    assert np.all(np.diff(eig) <= 0) and eig[0] > 0
    assert np.all(vec[np.argmax(np.abs(vec), axis=0), np.arange(vec.shape[1])] > 0)  # sign convention
    # the standard normals through the quantile map: the sample's covariance is the posterior's
    z = sens._normal_quantile(sens.unit_sample(len(post.names), 1024, seed=2))
    theta = post.mean_log + z @ w.T
    np.testing.assert_allclose(np.cov(theta.T), post.cov_log, atol=0.03 * np.max(np.diag(post.cov_log)))


def test_correlation_ratio_of_a_linear_gaussian_is_the_squared_correlation():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((4000, 2)) @ np.linalg.cholesky([[1.0, 0.6], [0.6, 1.0]]).T
    y = x[:, 0]
    assert sens.correlation_ratio(x[:, 0], y) == pytest.approx(1.0, abs=0.02)
    assert sens.correlation_ratio(x[:, 1], y) == pytest.approx(0.36, abs=0.05)  # through the correlation
    assert abs(sens.correlation_ratio(rng.standard_normal(4000), y)) < 0.02


BOX = """
[sensitivity]
name = "tiny"
preset = "zhao2018"
samples = 16
cycles = 3
transient = 1
outputs = ["step", "speed", "stall_load"]
[base]
"drive.frequency" = 40.0
[box]
"drive.current_max" = [0.4, 4.0]
"mechanics.counter_mass" = { low = 0.30, high = 0.32, scale = "log" }
"mechanics.slider_mass" = [1.32, 1.34]
[stall]
points = 3
rounds = 2
"""


@pytest.mark.parametrize("edit, match", [
    (("samples = 16", "samples = 12"), "power of 2"),
    (("cycles = 3", "cycles = 1"), "'cycles'"),
    (('outputs = ["step", "speed", "stall_load"]', 'outputs = ["step", "sped"]'), "unknown output"),
    (('"drive.current_max" = [0.4, 4.0]', '"drive.curent_max" = [0.4, 4.0]'), "did you mean drive.current_max"),
    (('"drive.current_max" = [0.4, 4.0]', '"drive.current_max" = [4.0, 0.4]'), "low < high"),
    (('"drive.current_max" = [0.4, 4.0]', '"drive.current_max" = [0.4, 400.0]'), "outside the allowed range"),
    (('scale = "log"', 'scale = "logarithmic"'), "'linear' or 'log'"),
    (('"drive.current_max" = [0.4, 4.0]', '"rod.diameter" = [0.004, 0.016]'), "coil.field_area"),
    (("[stall]", "[stal]"), "unknown section"),
    (("points = 3", "points = 1"), "'points'"),
])
def test_box_file_errors_name_the_file_and_key(edit, match):
    with pytest.raises(mj.ConfigError, match=match) as info:
        sens.parse_box(BOX.replace(*edit), "tiny.toml")
    assert str(info.value).startswith("tiny.toml")


def test_the_shipped_box_parses():
    box = sens.load_box(Path(__file__).resolve().parents[1] / "sweeps" / "sensitivity_box.toml")
    assert box.preset == "zhao2018" and box.samples == 256 and len(box.factors) == 9
    assert {"drive.current_max", "mechanics.slider_mass", "rod.diameter"} <= {f.name for f in box.factors}


@pytest.fixture(scope="module")
def tiny():
    """16 base points x 5 = 80 lanes (40 Hz, 3 cycles; the posterior test's lane count, so one compiled
    program serves both) and the stall load's 3 x 2 lanes each."""
    return sens.box_sensitivity(sens.parse_box(BOX, "tiny.toml"), n_resamples=50)


def test_a_small_engine_run_finds_the_current_dominating_the_step(tiny):
    res = tiny
    assert res.lanes == {"main": 80, "stall": 80 * 3 * 2}
    assert res.outputs == ("step", "speed", "stall_load") and res.cases == ("box",)
    for o in res.outputs:
        idx = res.index(o)
        assert np.all(np.isfinite(idx["S1"])) and np.all(np.isfinite(idx["ST"])), o
        # the first-order indices sum to at most 1, within the estimate's own bootstrap confidence (at 16
        # base points about +-0.7 on the current's S1: a fixed 1.2 failed on zhao2018's eddy-current preset)
        assert np.sum(idx["S1"]) <= 1.0 + np.sqrt(np.sum(idx["S1_conf"] ** 2)), (o, idx)
        assert res.n_dropped[res.outputs.index(o), 0] == 0
    # physics: over 0.4-4 A against 7 % and 1.5 % spreads of the masses, the current sets the step and the stall load
    # (16 base points: the estimates scatter by +-0.3 about ST = 1, but the order is not in doubt)
    for o in ("step", "stall_load"):
        st = res.index(o)["ST"]
        assert res.ranking(o)[0] == "drive.current_max", o
        assert st[0] > 0.5 and st[0] > 20 * max(st[1], st[2]), (o, st)
    np.testing.assert_allclose(res.index("speed")["ST"], res.index("step")["ST"], rtol=1e-12)  # speed = step x 40 Hz
    step = res.values[("step", "box")]
    stall = res.values[("stall_load", "box")]
    assert np.all(step > 0) and np.all(stall > 0)
    # more current, a larger step and a larger stall load (the step saturates above ~2 A)
    current = res.inputs[:, 0]
    low, high = current < 1.2, current > 2.4
    assert np.mean(step[low]) < 0.7 * np.mean(step[high]) and np.mean(stall[low]) < 0.9 * np.mean(stall[high])


def test_reports_table_json_samples_and_figure(tiny, tmp_path):
    import xarray as xr

    paths = sens.save(tiny, tmp_path)
    md = paths["markdown"].read_text()
    assert "| drive.current_max [0.4, 4] A |" in md and "stall load" in md
    doc = json.loads(paths["json"].read_text())
    assert doc["format"] == "msidm-sensitivity/1" and doc["n_base"] == 16 and doc["samples_per_case"] == 80
    assert set(doc["indices"]) == {"step", "speed", "stall_load"}
    assert doc["indices"]["step"]["box"]["ST"] == pytest.approx(dict(zip(tiny.factors, tiny.index("step")["ST"])))
    ds = xr.open_dataset(paths["samples"])
    assert ds.inputs.shape == (80, 3) and ds["step @ box"].attrs["units"] == "m"
    ds.close()
    assert paths["figure"].stat().st_size > 10_000


def test_cli_runs_a_box_and_refuses_bad_input(tmp_path, capsys):
    from msidm_jax.cli import main

    box = tmp_path / "tiny.toml"
    box.write_text(BOX.replace('outputs = ["step", "speed", "stall_load"]', 'outputs = ["step", "speed"]'))
    rc = main(["sensitivity", "--box", str(box), "--out", str(tmp_path / "out"), "--quiet", "--resamples", "20"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert out.out.strip().startswith("msidm sensitivity: wrote") and (tmp_path / "out" / "sensitivity.png").exists()
    out_dir = ["--out", str(tmp_path / "refused")]
    assert main(["sensitivity", "--box", str(box), "--samples", "12", *out_dir]) == 2
    assert "power of 2" in capsys.readouterr().err
    assert main(["sensitivity", "--box", str(box), "--posterior", "zhao2018", *out_dir]) == 2
    assert main(["sensitivity", "--box", str(box), "--drive", "4:10", *out_dir]) == 2
    assert "go with --posterior" in capsys.readouterr().err
    assert main(["sensitivity", "--posterior", "paper", *out_dir]) == 2
    assert "no shipped posterior" in capsys.readouterr().err
    assert main(["sensitivity", "--posterior", "zhao2018", "--drive", "4", *out_dir]) == 2
    assert "CURRENT:FREQUENCY" in capsys.readouterr().err
    assert main(["sensitivity", "--posterior", "zhao2018", "--drive", "400:10", *out_dir]) == 2
    assert "drive.current_max" in capsys.readouterr().err
    assert main(["sensitivity", "--posterior", "zhao2018", "--drive", "4:10", "--stall-drive", "4:20", *out_dir]) == 2
    assert "not one of the --drive points" in capsys.readouterr().err
    assert main(["sensitivity", "--box", str(tmp_path / "missing.toml"), *out_dir]) == 2
    assert not (tmp_path / "refused").exists()  # refused before the output folder is made


def test_a_small_posterior_run_over_the_whitened_coordinates():
    """4 base points x 10 = 40 posterior samples at two drive points (40 Hz): 80 lanes, no stall load;
    the plumbing."""
    post = posterior.preset_posterior("zhao2018")
    res = sens.posterior_sensitivity(mj.preset("zhao2018"), post, 4, drive_points=((4.0, 40.0), (0.4, 40.0)),
                                     stall_points=(), outputs=("step", "log_staircase_index"), n_resamples=20)
    assert res.factors == tuple(f"z{j}" for j in range(1, 9)) and res.cases == ("4 A, 40 Hz", "0.4 A, 40 Hz")
    assert res.lanes == {"main": 80, "stall": 0} and res.inputs.shape == (40, 8)
    step, small = res.values[("step", "4 A, 40 Hz")], res.values[("step", "0.4 A, 40 Hz")]
    assert np.all(np.isfinite(step)) and np.all(step > small) and np.all(small > 0)
    d = res.info["directions"]
    assert [x["label"] for x in d] == list(res.factors) and sum(x["variance_share"] for x in d) == pytest.approx(1.0)
    assert len(res.info["parameter_view"]) == 4 and "step @ 0.4 A, 40 Hz" in res.info["parameter_view"]
    assert "## Directions" in sens.to_markdown(res)
    with pytest.raises(ValueError, match="stall points"):
        sens.posterior_sensitivity(mj.preset("zhao2018"), post, 2, drive_points=((4.0, 40.0),))
