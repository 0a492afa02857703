"""Held-out validation (``calibrate.heldout``), the sensor model (``_metrics.sensor_trace``) and the
regime of a step (``heldout.sliding_regime``): the filter against analytic responses, the regime
on a constructed trajectory, and a quick run of ``msidm validate``."""

import json
import math

import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax._metrics import sensor_trace, trace_staircase
from msidm_jax.calibrate import heldout
from msidm_jax.cli import main


def _stage_corner(bandwidth, order):
    return bandwidth / math.sqrt(2.0 ** (1.0 / order) - 1.0)


def test_first_order_low_pass_is_exact_on_a_ramp():
    # uneven samples: the exact response of y' = a (x - y), y(0) = 0, to x = r t is r (t - (1 - e^{-a t}) / a)
    t = np.sort(np.r_[0.0, np.random.default_rng(0).uniform(0.0, 0.05, 400)])
    r, fc = 2e-3, 40.0
    a = 2 * math.pi * fc
    y = np.asarray(sensor_trace(t, r * t, fc, order=1))
    np.testing.assert_allclose(y, r * (t - (1 - np.exp(-a * t)) / a), rtol=1e-10, atol=1e-15)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("ratio", [0.3, 1.0, 3.0])
def test_low_pass_gain_and_phase_on_a_sine(order, ratio):
    # n identical stages of corner fs: gain (1 + (f/fs)^2)^(-n/2), phase -n atan(f/fs); -3 dB at the bandwidth
    bw = 50.0
    f = ratio * bw
    fs = _stage_corner(bw, order)
    t = np.linspace(0.0, 40.0 / f + 0.5, 200_000)  # long enough for the start-up to die out
    y = np.asarray(sensor_trace(t, np.sin(2 * math.pi * f * t), bw, order=order))
    gain, phase = (1 + (f / fs) ** 2) ** (-order / 2), -order * math.atan(f / fs)
    late = t > t[-1] - 2.0 / f
    np.testing.assert_allclose(y[late], gain * np.sin(2 * math.pi * f * t[late] + phase), atol=2e-4)
    if ratio == 1.0:
        assert gain == pytest.approx(2 ** -0.5)


def test_moving_average_of_a_sine():
    f, w = 30.0, 7e-3
    om = 2 * math.pi * f
    t = np.linspace(0.0, 0.2, 40_001)
    y = np.asarray(sensor_trace(t, np.sin(om * t), math.inf, average=w))
    exact = (np.cos(om * (t - w)) - np.cos(om * t)) / (om * w)
    np.testing.assert_allclose(y[t >= w], exact[t >= w], atol=1e-6)
    # a window of one period removes the sine altogether
    y1 = np.asarray(sensor_trace(t, np.sin(om * t), math.inf, average=1.0 / f))
    assert np.max(np.abs(y1[t >= 1.0 / f])) < 1e-6


def test_trace_staircase_of_a_staircase_a_line_and_a_sensed_staircase():
    f, spc, n = 100.0, 200, 30
    t = np.arange(n * spc + 1) / (spc * f)
    s = 1e-6
    stair = s * np.floor(t * f + 0.5)                       # the jump mid-cycle
    st = trace_staircase(t, stair, spc, f, 1)
    assert float(st["index"]) == pytest.approx(0.5, abs=1.0 / spc)  # sampled: the jump falls between two samples
    assert float(trace_staircase(t, s * f * t, spc, f, 1)["index"]) == pytest.approx(0.0, abs=1e-9)
    # a slow sensor flattens the staircase but keeps the mean speed
    sensed = sensor_trace(t, stair, 10.0, order=1)
    st2 = trace_staircase(t, sensed, spc, f, 15)  # the sensor's start-up (16 ms) gone
    assert float(st2["index"]) < 0.1
    assert float(st2["mean_speed"]) == pytest.approx(s * f, rel=1e-3)


def test_sliding_regime_on_a_constructed_trajectory():
    spc, n, period = 100, 3, 0.1
    t = np.arange(n * spc + 1) * period / spc
    phase = np.arange(t.size) % spc
    z_ss = np.full(t.size, 2e-6)
    v = np.where(phase < 30, 1e-3, 0.0)
    z = np.where(phase < 30, 2e-6, 0.5e-6)                   # at its sliding deflection over 30 % of each cycle
    r = heldout.sliding_regime(t, v, z, z_ss, spc, 1, z_static=3e-6)
    assert r["regime"] == "gross sliding"
    assert r["sliding_share"] == pytest.approx(0.30, abs=1.0 / spc)
    assert r["sliding_time_s"] == pytest.approx(0.30 * period, abs=period / spc)
    assert r["max_z_over_z_ss"] == pytest.approx(1.0)
    assert r["max_z_over_z_static"] == pytest.approx(2.0 / 3.0)
    # the bristles below their sliding deflection, or loaded against the motion: presliding
    for zz, vv in ((np.where(phase < 30, 1.2e-6, 0.5e-6), v), (z, -v)):
        r = heldout.sliding_regime(t, vv, zz, z_ss, spc, 1)
        assert r["regime"] == "presliding" and r["sliding_time_s"] == 0.0
    assert heldout.sliding_regime(t, v, np.where(phase < 30, 1.2e-6, 0.5e-6), z_ss, spc)["max_z_over_z_ss"] == \
        pytest.approx(0.6)


def test_every_option_set_builds_its_problem():
    for name, overrides in heldout.OPTION_SETS.items():
        p = heldout.heldout_problem(overrides)
        assert p.targets.stick_slip == () and len(p.targets.steps) == 2
        assert all(t.frequency == 10.0 for t in p.targets.steps)
        assert ("housing.gap" in p.names) == (overrides.get("coil.return_path") == "geometry")
        assert len(p.names) == 8


@pytest.mark.slow  # the whole `msidm validate --quick` command: one fit, scans, report (~30 s cold)
def test_quick_validate_run_predicts_and_marks_fitted_and_predicted(tmp_path, capsys):
    code = main(["validate", "--quick", "--option-set", "lugre", "--out", str(tmp_path), "--quiet"])
    assert code in (0, 5)  # 2 Levenberg-Marquardt steps need not meet the targets
    report = json.loads((tmp_path / "heldout.json").read_text())
    assert (tmp_path / "heldout.md").read_text().startswith("# Held-out validation")
    for entry in (report["option_sets"]["lugre"], report["zhao2018"]):
        rows = entry["rows"]
        fitted = [r["quantity"] for r in rows if r["basis"] == "fitted"]
        assert fitted == ["step at 0.4 A, 10 Hz", "step at 4 A, 10 Hz"]
        assert all(r["basis"] == "predicted" for r in rows if "10 Hz" not in r["quantity"] or "chord" in r["quantity"])
        assert all(math.isfinite(r["model"]) for r in rows)
        p = entry["predictions"]
        assert math.isfinite(p["staircase_frequency_Hz"]) and math.isfinite(p["staircase_120Hz"]["index"])
    assert "staircase frequency" in capsys.readouterr().out


def test_eddy_wall_scan_checks_its_fractions_and_passes_one_option_set_each(monkeypatch, tmp_path):
    """sweeps/heldout_eddy_wall.py: a share outside (0, 1] is refused at parse (exit 2); each share
    becomes a lumped-eddy option set with the steel's conductivity scaled, handed to run_heldout
    (the fits themselves are the script's run, docs/calibration.md)."""
    import runpy
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "sweeps" / "heldout_eddy_wall.py"
    scan = runpy.run_path(str(script))
    with pytest.raises(SystemExit) as exc:
        scan["main"](["--fractions", "0.1", "0"])
    assert exc.value.code == 2
    seen = {}

    def fake_run(out, option_sets, settings):  # what the script asks of run_heldout, without the fits
        seen.update(sets=dict(option_sets), settings=settings)
        entry = dict(residuals_sigma=[0.0, 0.0], predictions=dict(staircase_120Hz=dict(index=1.0),
                                                                  staircase_20Hz=dict(index=0.8)))
        return dict(option_sets={n: entry for n in option_sets})

    registry = dict(heldout.OPTION_SETS)
    monkeypatch.setattr(heldout, "run_heldout", fake_run)
    assert scan["main"](["--fractions", "0.25", "--out", str(tmp_path)]) == 0
    sigma = float(mj.Design().housing.conductivity)
    assert seen["sets"] == {"eddy_wall_0.25": {"coil.eddy": "lumped", "housing.conductivity": 0.25 * sigma}}
    assert not seen["settings"].sensor and seen["settings"].regime_models == ()
    assert heldout.OPTION_SETS == registry  # the shipped option sets are left as they are


def test_zhao2018_on_eddy_diffusion_fits_zhao2018s_targets_from_the_heldout_fit(monkeypatch, capsys):
    """sweeps/zhao2018_on_eddy_diffusion.py: --max-steps below 1 is refused (exit 2); it fits zhao2018's own
    targets (steps and stick-slip) on coil.eddy = 'diffusion', starting from the held-out fit's values
    (the fit itself is the script's run, docs/calibration.md)."""
    import runpy
    import types
    from pathlib import Path

    script = runpy.run_path(str(Path(__file__).resolve().parents[1] / "sweeps" / "zhao2018_on_eddy_diffusion.py"))
    with pytest.raises(SystemExit) as exc:
        script["main"](["--max-steps", "0"])
    assert exc.value.code == 2
    seen = {}

    from msidm_jax.calibrate.problem import current_values

    def fake_fit(problem, starts, max_steps, log):
        seen.update(problem=problem, starts=starts, max_steps=max_steps)
        return types.SimpleNamespace(values=np.asarray(current_values(problem)), residuals=[0.0] * 6, cost=0.0)

    monkeypatch.setitem(script["main"].__globals__, "fit", fake_fit)
    monkeypatch.setattr(heldout, "predict", lambda design, settings: dict(
        staircase_120Hz=dict(index=1.0), staircase_20Hz=dict(index=0.7), staircase_frequency_Hz=200.0,
        max_working_frequency_Hz=120.0))
    assert script["main"](["--max-steps", "3"]) == 0
    p = seen["problem"]
    assert p.base.coil.eddy == "diffusion" and p.base.amplifier.mode == "current" and p.start_from_base
    assert p.targets.stick_slip and len(p.targets.steps) == 2 and seen["max_steps"] == 3 and seen["starts"] == 1
    entry = json.loads((Path(__file__).resolve().parents[1] / "docs/heldout/heldout.json").read_text())
    fitted = [f["value"] for f in entry["option_sets"]["eddy_diffusion"]["fitted"]]
    assert [f["name"] for f in entry["option_sets"]["eddy_diffusion"]["fitted"]] == [q.name for q in p.parameters]
    np.testing.assert_allclose(current_values(p), fitted, rtol=1e-12)  # the start: the held-out fit
    assert "120 Hz index 1.000" in capsys.readouterr().out


def test_the_shipped_default_is_the_option_set_that_predicts_best():
    """Issue 16, point 5: zhao2018 is calibrated on the physics of the option set that predicts the
    held-out observations best (docs/heldout/heldout.json: eddy_diffusion, 120 Hz index 1.07); the
    ranking follows the report (a set that misses a 10 Hz step is out however low its index)."""
    import copy
    from pathlib import Path

    from msidm_jax.calibrate import run

    report = json.loads((Path(__file__).resolve().parents[1] / "docs/heldout/heldout.json").read_text())
    best = heldout.best_option_set(report)
    assert best == "eddy_diffusion"
    assert heldout.OPTION_SETS[best].items() <= run.static_options(mj.preset("zhao2018")).items()
    assert run.DEFAULT_PHYSICS.items() <= run.static_options(mj.preset("zhao2018")).items()
    mutated = copy.deepcopy(report)
    mutated["option_sets"]["lugre"]["predictions"]["staircase_120Hz"]["index"] = 0.3
    assert heldout.best_option_set(mutated) == "lugre"
    assert report["option_sets"]["eddy_lumped"]["predictions"]["staircase_120Hz"]["index"] < 1.0  # misses 10 Hz
    for v in mutated["option_sets"].values():
        v["residuals_sigma"] = [2.0, 0.0]
    with pytest.raises(ValueError, match="meets both 10 Hz steps"):
        heldout.best_option_set(mutated)
