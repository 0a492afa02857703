"""``msidm reproduce`` (the README's main job) on its quick setting: every figure written, and the
report consistent with its own runs. The shipped preset against the paper's reported numbers is
tested once, through the calibration's residuals (test_calibration.py)."""

import json

import numpy as np
import pytest

from msidm_jax.calibrate.problem import PAPER_TARGETS
from msidm_jax.cli import main
from msidm_jax.reproduce import FIGURES, PAPER, paper_misses


@pytest.mark.slow  # about a minute: every stage of the command, with its figures and the posterior's bands
def test_reproduce_quick_writes_a_consistent_report(tmp_path, capsys):
    out = tmp_path / "reproduce"
    code = main(["reproduce", "--quick", "--out", str(out)])
    captured = capsys.readouterr()
    printed = captured.out
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name   # a real figure, not an empty axes
    report = json.loads((out / "report.json").read_text())
    # the exit status says whether the paper's results are met, with the misses on stderr
    misses = paper_misses(report)
    assert code == (5 if misses else 0), (code, misses)
    assert all(m in captured.err for m in misses)
    rows = {r["quantity"]: r for r in report["rows"]}
    step_min = next(r for q, r in rows.items() if q.startswith("step at 0.4 A"))
    step_max = next(r for q, r in rows.items() if q.startswith("step at 4 A"))
    # the table's rows are the step-against-current run's ends, the paper's values beside them
    steps = np.asarray(report["steps_vs_current"]["step_m"])
    currents = np.asarray(report["steps_vs_current"]["current_A"])
    assert currents[0] == 0.4 and currents[-1] == 4.0
    assert step_min["model"] == steps[0] and step_max["model"] == steps[-1]
    assert step_min["paper"] == PAPER["step_min"] and step_max["paper"] == PAPER["step_max"]
    mae = next(r for q, r in rows.items() if q.startswith("mean absolute step error"))["model"]
    assert mae == pytest.approx(0.5 * (abs(steps[0] - PAPER["step_min"]) + abs(steps[-1] - PAPER["step_max"])))
    # the step grows monotonically with current over 0.4-4 A
    assert report["steps_vs_current"]["monotonic"] and np.all(np.diff(steps) > 0)
    # clear stick-slip at 20 Hz; lost at 120 Hz +- 20 %, and the frequency response says why
    assert report["stick_slip_at_20Hz"]
    f_max = report["frequency_response"]["max_working_frequency_Hz"]
    assert 0.8 * 120 <= f_max <= 1.2 * 120, f_max
    # the verdict names the mechanism the switched-off runs single out: with an ideal current source
    # stick-slip is still lost, with rigid bristles it is not (README: the presliding dynamics)
    fr = report["frequency_response"]
    lost_ideal, lost_rigid = 4 in fr["ideal_source_status"], 4 in fr["rigid_bristles_status"]
    assert (lost_ideal, lost_rigid) == (True, False), fr
    assert report["mechanism_verdict"].startswith("The friction's presliding (bristle) dynamics")
    assert f"holds up to {fr['frequency_Hz'][-1]:.0f} Hz" in report["mechanism_verdict"]
    assert report["preload_needed_N"] < report["preload_assumed_N"]
    # the identifiability block: a singular value per direction of the 8 fitted parameters, the
    # directions an orthonormal basis; the 6 target residuals (2 steps, 4 stick-slip conditions) can
    # see at most 6 directions, and see at least the 3 combinations the paper pins (README)
    names = report["identifiability"]["parameters"]
    sv = np.asarray(report["identifiability"]["singular_values"])
    n_residuals = len(PAPER_TARGETS.steps) + len(PAPER_TARGETS.stick_slip)
    assert len(names) == 8 and len(sv) == 8 and np.all(np.diff(sv) <= 0) and sv[-1] >= 0
    assert 3 <= int(np.sum(sv > 1e-12 * sv[0])) <= n_residuals, sv
    v = np.asarray(report["identifiability"]["directions"])
    np.testing.assert_allclose(v @ v.T, np.eye(8), atol=1e-10)
    assert sorted(report["f_max_elasticity"]) == sorted(names)
    assert np.all(np.isfinite(list(report["f_max_elasticity"].values())))
    md = (out / "report.md").read_text()
    assert "| quantity | paper | model | error |" in md and "12.700 µm" in md
    # the paper's criterion (docs/model.md, "The staircase index") beside the old one, from the same scan
    from msidm_jax.calibrate.fit import staircase_frequency

    scan = dict(frequency=np.asarray(fr["frequency_Hz"]), speed=np.asarray(fr["speed_m_s"]),
                status=np.asarray(fr["status"]), staircase_index=np.asarray(fr["staircase_index"]),
                staircase_visible=np.asarray(fr["staircase_visible"]))
    assert fr["staircase_frequency_Hz"] == staircase_frequency(scan)
    old = next(r for q, r in rows.items() if q.startswith("maximum working frequency, old criterion"))
    new = next(r for q, r in rows.items() if q.startswith("maximum working frequency, paper's criterion"))
    assert old["model"] == f_max and new["model"] == fr["staircase_frequency_Hz"] and new["paper"] == 120.0
    np.testing.assert_allclose(fr["staircase_departure_m"], np.asarray(fr["staircase_index"]) * np.abs(fr["step_m"]),
                               rtol=1e-12)
    assert set(report["staircase_4A"]) == {"10", "20", "120"}
    assert report["staircase_4A"]["20"]["index"] > 0.25 and report["staircase_4A"]["20"]["visible"]
    assert "The paper sees a straight line at 120 Hz" in md and "| 120 Hz |" in md
    assert "step at 4 A, 10 Hz" in printed
    # the posterior's bands (docs/calibration.md, "What the bands mean"): the shipped posterior's draws
    # as lanes of one engine run with the nominal current scan, every row's band numpy's quantiles of
    # its per-draw values
    from msidm_jax.reproduce import QUICK_DRAWS, QUICK_TRAJECTORY_DRAWS

    post = report["posterior"]
    cond = post["conditions"]
    assert post["draws"] == QUICK_DRAWS and post["source"] == "paper calibration at preset zhao2018"
    assert post["draw_lanes"] == QUICK_DRAWS * (len(cond["current_A"]) + len(cond["frequency_Hz"]))
    assert post["nominal_lanes"] == len(currents) and post["lanes"] == post["draw_lanes"] + len(currents)
    assert post["compile_seconds"] >= 0 and post["seconds"] > 0
    assert post["trajectories"]["draws"] == QUICK_TRAJECTORY_DRAWS
    for key, values in post["per_draw"].items():
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v)]
        assert len(v) == post["summary"][key]["n"], key
        for q, level in (("median", 0.5), ("q05", 0.05), ("q95", 0.95)):
            assert post["summary"][key][q] == pytest.approx(np.quantile(v, level), rel=1e-12), (key, q)
    assert rows[step_min["quantity"]]["posterior"] == post["summary"]["step_min"]
    assert new["posterior"] == post["summary"]["f_stair"]
    band = post["step_vs_current"]
    assert np.all(np.asarray(band["q05"]) <= np.asarray(band["median"])) and len(band["median"]) == len(cond["current_A"])
    assert 0 <= post["fractions"]["steps_within_2sigma"] <= 1
    assert "## Over the posterior" in md and "over the posterior: median [5 %, 95 %]" in md
    assert "spread of a fitted number" in md
    assert "posterior bands:" in printed
    assert any(line.startswith("step at 4 A") and "posterior " in line for line in printed.splitlines())


def _scan(statuses, frequencies=(10.0, 50.0, 100.0, 200.0)):
    f = np.asarray(frequencies)
    status = np.asarray(statuses)
    return dict(frequency=f, status=status, margin=np.where(status == 4, 1.0, -1.0))


@pytest.mark.parametrize("ideal, rigid, opening", [
    ([0, 0, 4, 4], [0, 0, 0, 0], "The friction's presliding (bristle) dynamics"),
    ([0, 0, 0, 0], [0, 4, 4, 4], "The coil and amplifier"),
    ([0, 0, 4, 4], [0, 4, 4, 4], "Neither alone"),
    ([0, 0, 0, 0], [0, 0, 0, 0], "Both together"),
])
def test_mechanism_verdict_follows_the_switched_off_scans(ideal, rigid, opening):
    """Each combination of lost / kept stick-slip with the amplifier and the bristles switched off
    names its mechanism, with the frequency where the loss is (the margin's crossing in log f)."""
    from msidm_jax.reproduce import mechanism_verdict

    text = mechanism_verdict(_scan(ideal), _scan(rigid))
    assert text.startswith(opening), text
    lost = [np.asarray(s) for s in (ideal, rigid) if 4 in s]
    for s in lost:   # the crossing between the last kept and the first lost frequency
        k = int(np.argmax(s == 4))
        f = (10.0, 50.0, 100.0, 200.0)
        assert f"{np.sqrt(f[k - 1] * f[k]):.0f} Hz" in text, text
    if not lost or len(lost) == 1:
        assert "200 Hz" in text, text
    # a coil.eddy = 'diffusion' design's ideal-source scan has no eddy currents either: the text says so
    eddy = mechanism_verdict(_scan(ideal), _scan(rigid), eddy=True)
    assert eddy.startswith(opening) and "eddy currents" in eddy and "eddy currents" not in text, eddy


def test_band_conditions_scan_20_and_120_Hz_exactly():
    from msidm_jax.reproduce import BAND_FREQUENCIES, band_conditions

    for n_i, n_f in ((19, 28), (7, 14)):
        currents, freqs = np.linspace(0.4, 4.0, n_i), np.geomspace(10.0, 200.0, n_f)
        cb, fb, cond = band_conditions(currents, freqs)
        assert cb[0] == 0.4 and cb[-1] == 4.0 and len(cb) == 7 and set(cb) <= set(currents)
        assert fb[0] == 10.0 and fb[-1] == 200.0 and set(BAND_FREQUENCIES) <= set(fb)
        assert np.all(np.diff(np.log(fb)) > np.log(1.05) * 0.99)   # no near-duplicate frequency
        np.testing.assert_array_equal(cond["drive.frequency"], np.r_[np.full(7, 10.0), fb])
        np.testing.assert_array_equal(cond["drive.current_max"], np.r_[cb, np.full(len(fb), 4.0)])


def test_posterior_bands_are_the_report_numbers_of_each_draw():
    """``posterior_bands`` on a synthetic prediction (no engine): each row's band is numpy's quantiles
    of that number computed draw by draw, the yes/no rows are shares of the draws."""
    from msidm_jax.calibrate.fit import max_working_frequency, staircase_frequency
    from msidm_jax.reproduce import band_conditions, posterior_bands
    from msidm_jax.uncertainty import Prediction

    rng = np.random.default_rng(0)
    cb, fb, cond = band_conditions(np.linspace(0.4, 4.0, 7), np.geomspace(10.0, 200.0, 14))
    s, nc, nf = 40, len(cb), len(fb)
    step_i = np.sort(rng.uniform(0.3e-6, 13e-6, (s, nc)), axis=1)
    step_i[:3, 2] = 0.0                       # three draws not monotonic
    step_f = rng.uniform(4e-6, 13e-6, (s, nf))
    status = np.zeros((s, nc + nf), int)
    status[:, nc:][:, fb > 100] = 4           # stick-slip lost above 100 Hz ...
    status[:10, nc:][:, fb > 30] = 4          # ... above 30 Hz in 10 draws
    margin = np.where(status == 4, 0.5, -0.5)
    per = dict(steady_step=np.c_[step_i, step_f], mean_velocity=np.c_[step_i * 10, step_f * fb],
               staircase_index=rng.uniform(0.2, 2.0, (s, nc + nf)), staircase_departure=np.ones((s, nc + nf)),
               staircase_visible=np.ones((s, nc + nf)), preload_needed=rng.uniform(100, 800, (s, nc + nf)),
               compression_peak=np.ones((s, nc + nf)), margin=margin, status=status,
               num_steps=np.ones((s, nc + nf), int))
    pred = Prediction(names=("coil.resistance",), draws=np.ones((s, 1)), conditions=cond, per_draw=per, n_cycles=8,
                      n_transient=3, compile_seconds=0.0, seconds=0.0)
    b = posterior_bands(pred, cb, fb, preload=500.0)
    np.testing.assert_array_equal(b["per_draw"]["step_min"], step_i[:, 0])
    assert b["summary"]["step_max"]["median"] == np.median(step_i[:, -1])
    assert b["summary"]["step_min"]["q05"] == np.quantile(step_i[:, 0], 0.05)
    f_max = [max_working_frequency(dict(frequency=fb, status=status[k, nc:], margin=margin[k, nc:]))
             for k in range(s)]
    np.testing.assert_array_equal(b["per_draw"]["f_max"], f_max)
    f_stair = [staircase_frequency(dict(frequency=fb, status=status[k, nc:], speed=per["mean_velocity"][k, nc:],
                                        staircase_index=per["staircase_index"][k, nc:],
                                        staircase_visible=np.ones(nf, bool))) for k in range(s)]
    np.testing.assert_array_equal(b["per_draw"]["f_stair"], f_stair)
    assert b["summary"]["f_max"]["q95"] == np.quantile(f_max, 0.95)
    k20, k120 = list(fb).index(20.0), list(fb).index(120.0)
    np.testing.assert_array_equal(b["per_draw"]["staircase_index_120"], per["staircase_index"][:, nc + k120])
    assert b["fractions"]["monotonic"] == (s - 3) / s
    assert b["fractions"]["stick_slip_at_20Hz"] == 1.0 and status[0, nc + k20] == 0
    assert b["fractions"]["preload_kept"] == np.mean(per["preload_needed"][:, nc:].max(axis=1) <= 500.0)
    np.testing.assert_array_equal(b["frequency_no_stick_slip"], np.mean(status[:, nc:] == 4, axis=0))
    np.testing.assert_array_equal(b["step_vs_current"]["q25"], np.quantile(step_i, 0.25, axis=0))
