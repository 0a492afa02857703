"""Calibration: synthetic data made with known parameters plus noise is fitted back through
``msidm calibrate --data`` (step table and laser-style trajectory), and the outputs are usable."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax.calibrate import problem as cp
from msidm_jax.calibrate.data import StepData, TrajectoryData, write_step_table, write_trajectory
from msidm_jax.cli import main

TRUE = {"coil.return_permeability": 45.0, "mechanics.prestress_stiffness": 2.2e6}


def _true_design():
    return mj.set_params(mj.preset("zhao2018"), **TRUE)


def _steps(design, currents, frequencies, n_cycles=3):
    d = mj.set_params(mj.broadcast_design(design, len(currents)),
                           **{"drive.current_max": jnp.asarray(currents), "drive.frequency": jnp.asarray(frequencies)})
    r = jax.jit(lambda d: mj.simulate_batch(d, n_cycles, n_transient=1, smooth=False))(d)  # as --cycles 3
    assert np.all(np.asarray(r.status) == 0)
    return np.asarray(r.steady_step)


@pytest.mark.slow  # about 2 minutes: the whole `msidm calibrate --data` command on a step table
def test_step_table_fit_recovers_known_parameters(tmp_path):
    currents = np.array([0.4, 1.6, 2.8, 4.0, 4.0])
    freqs = np.array([10.0, 10.0, 10.0, 10.0, 40.0])
    clean = _steps(_true_design(), currents, freqs)
    sigma = np.maximum(0.01 * np.abs(clean), 10e-9)
    noisy = clean + np.random.default_rng(1).normal(0.0, 1.0, clean.size) * sigma
    csv = tmp_path / "steps.csv"
    write_step_table(csv, StepData(current=currents, frequency=freqs, step=noisy, sigma=sigma),
                     comment="synthetic: zhao2018 with return permeability 45, prestress 2.2e6 N/m, 1 % noise")
    out = tmp_path / "fit"
    assert main(["calibrate", "--data", str(csv), "--fit", *TRUE, "--starts", "1", "--cycles", "3",
                 "--draws", "40", "--out", str(out)]) == 0
    for name in ("preset.toml", "calibration.md", "calibration.json", "identifiability.png", "posterior.json"):
        assert (out / name).stat().st_size > 0
    # the user's CSV gets a posterior too: Laplace draws with their engine-check weights, which load
    from msidm_jax.calibrate import posterior

    post = posterior.load(out / "posterior.json")
    assert post.names == tuple(TRUE) and post.n_draws == 40 and post.method == "laplace"
    assert post.log_weights is not None and np.all(np.isfinite(post.log_weights))
    chk = post.diagnostics["check"]
    assert chk["mode"] == "weights" and chk["violating_fraction"] == 0.0 and chk["weights_ess"] > 10
    lo, hi = post.interval(0.9)
    assert np.all((lo < post.optimum) & (post.optimum < hi))
    truth = np.array(list(TRUE.values()))
    assert np.all(np.abs(np.log(post.optimum / truth)) < 4 * post.sd_log())  # the truth within 4 sd
    assert "## Posterior" in (out / "calibration.md").read_text()
    assert json.loads((out / "calibration.json").read_text())["posterior"]["draws"] == 40
    designs = posterior.posterior_designs(mj.preset(str(out / "preset.toml")), post, n=5)
    assert np.asarray(designs.coil.return_permeability).shape == (5,)
    fitted = mj.preset(str(out / "preset.toml"))
    for name, value in TRUE.items():
        got = float(mj.get_param(fitted, name))
        assert abs(got / value - 1) < 0.05, (name, got, value)
    summary = json.loads((out / "calibration.json").read_text())
    # two parameters against five steps at 1 % noise: both pinned (no near-zero singular value)
    sv = np.asarray(summary["singular_values"])
    assert sv.size == 2 and sv.min() > 1e-3 * sv.max()
    # the fit reaches the noise floor: chi^2 per point of order 1
    assert 2 * summary["data_cost"] / len(currents) < 4.0
    # the preset is usable by the other commands (a simulation of it: the preset loads as any other)
    assert main(["params", "--preset", str(out / "preset.toml"), "--json"]) == 0


@pytest.mark.slow  # about 2 minutes: the whole command on a trajectory
def test_trajectory_fit_recovers_the_return_permeability(tmp_path):
    """A displacement sampled in time, as from a laser sensor, at 1 A and 10 Hz (at 4 A the rod is
    near saturation and the step hardly depends on the return path: 11.2 to 12.0 um for mu_r 12
    to 200, so a 4 A trajectory cannot pin it)."""
    # only the return path differs from the base preset the fit starts from
    d = mj.set_params(mj.preset("zhao2018"), **{"coil.return_permeability": 45.0, "drive.current_max": 1.0})
    t = np.linspace(0.0, 0.2, 81)
    sim = jax.jit(lambda d: mj.simulate(d, 2, samples_per_cycle=1, n_transient=1, position_at=jnp.asarray(t)))(d)
    x = np.asarray(sim.position_at) - float(sim.position_at[0])
    x = x + np.random.default_rng(2).normal(0.0, 20e-9, x.size)
    csv = tmp_path / "trajectory.csv"
    write_trajectory(csv, TrajectoryData(time=t, displacement=x, current=1.0, frequency=10.0))
    out = tmp_path / "fit"
    assert main(["calibrate", "--data", str(csv), "--fit", "coil.return_permeability", "--starts", "1", "--draws", "40",
                 "--out", str(out)]) == 0
    got = float(mj.get_param(mj.preset(str(out / "preset.toml")), "coil.return_permeability"))
    assert abs(got / 45.0 - 1) < 0.05, got


def test_paper_targets_are_met_by_the_shipped_preset():
    """The zhao2018 preset against the paper's reported results (issue 8, point 4), through the
    calibration's own residuals: each step within the paper's 52 nm, stick-slip margins met."""
    problem = cp.Problem(base=mj.preset("zhao2018"), parameters=(cp.PARAMETERS["coil.return_permeability"],),
                         targets=cp.PAPER_TARGETS)
    values = cp.current_values(problem)
    res, r = jax.jit(lambda v: cp.data_residuals(problem, v))(jnp.asarray(values))
    steps = np.asarray(r.steady_step)
    assert abs(steps[0] - 0.78e-6) < 52e-9 and abs(steps[1] - 12.7e-6) < 52e-9, steps[:2]
    status = np.asarray(r.status)
    assert list(status[2:5]) == [0, 0, 0]          # clear stick-slip at 20, 50 and 80 Hz
    margin = np.asarray(cp.stick_margin(r.steps, r.rest_motion, problem.n_transient))
    assert np.all(margin[2:5] < -0.5)
    assert abs(margin[5]) < 0.25                    # at 120 Hz: on the threshold of its loss
    assert np.all(np.asarray(r.preload_needed) < float(problem.base.mechanics.preload))


def test_the_unconstrained_map_stays_inside_every_range():
    problem = cp.Problem(base=mj.preset("zhao2018"), parameters=tuple(cp.PARAMETERS.values()),
                         targets=cp.PAPER_TARGETS)
    lo = np.array([p.lo for p in problem.parameters])
    hi = np.array([p.hi for p in problem.parameters])
    for u in (np.full(lo.size, -40.0), np.zeros(lo.size), np.full(lo.size, 40.0),
              np.random.default_rng(0).normal(0, 3, lo.size)):
        v = np.asarray(cp.to_values(problem, jnp.asarray(u)))
        assert np.all(v >= lo * (1 - 1e-12)) and np.all(v <= hi * (1 + 1e-12))
    v = np.sqrt(lo * hi) * np.exp(np.random.default_rng(3).uniform(-1, 1, lo.size))
    np.testing.assert_allclose(np.asarray(cp.to_values(problem, jnp.asarray(cp.from_values(problem, v)))), v,
                               rtol=1e-9)


@pytest.mark.parametrize("argv, words", [
    (["calibrate", "--fit", "coil.return_permeability"], "--fit needs --data"),
    (["calibrate", "--starts", "0"], "--starts"),
    (["calibrate", "--cycles", "2"], "--cycles"),
    (["calibrate", "--data", "x.csv", "--fit", "coil.turns"], "invalid choice"),
])
def test_calibrate_rejects_bad_options(argv, words, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:   # argparse's own errors
        code = exc.code
    assert code == 2
    assert words in capsys.readouterr().err


def test_calibrate_rejects_malformed_data_naming_row_and_column(tmp_path, capsys):
    csv = tmp_path / "bad.csv"
    csv.write_text("current_A,frequency_Hz,step_m\n0.4,10,0.78e-6\n-4,10,12.7e-6\n")
    assert main(["calibrate", "--data", str(csv), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "row" in err and "current_A" in err and "-4" in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_max_working_frequency_interpolates_the_margin_crossing():
    from msidm_jax.calibrate.fit import max_working_frequency

    f = np.array([10.0, 50.0, 100.0, 200.0])
    scan = dict(frequency=f, status=np.array([0, 0, 4, 4]), margin=np.array([-2.0, -1.0, 1.0, 2.0]))
    assert max_working_frequency(scan) == pytest.approx(np.sqrt(50.0 * 100.0), rel=1e-12)   # halfway in log f
    assert max_working_frequency(dict(scan, status=np.zeros(4, int))) == 200.0               # a lower bound
    assert np.isnan(max_working_frequency(dict(scan, status=np.array([4, 4, 4, 4]))))
    assert max_working_frequency(dict(scan, status=np.array([0, 0, 2, 4]), margin=np.array([-2, -1, np.nan, 2]))) == 50.0


def test_levenberg_marquardt_stops_at_the_noise_floor():
    """A cost with jitter below the data's sigma (as the engine's stick and slip events give): the
    plain solver shrinks its trust region until the parameters freeze; the fit's solver stops after
    6 rejected steps in a row, at the same optimum, successfully."""
    import optimistix as optx

    from msidm_jax.calibrate.fit import MAX_REJECTIONS, NoiseFloorLevenbergMarquardt

    def res(y, _):  # optimum y = (1, -2); a jitter of 0.01 sigma on a 1e-6 scale in y, no slope
        jitter = 0.01 * jnp.sin(3e6 * jax.lax.stop_gradient(y))
        return jnp.stack([y[0] - 1.0, 3.0 * (y[1] + 2.0), 0.5 * (y[0] - y[1] - 3.0)]) + jitter[0] + jitter[1]

    def run(solver):
        sol = optx.least_squares(res, solver, jnp.array([3.0, 1.0]), max_steps=200, throw=False)
        return np.asarray(sol.value), int(sol.stats["num_steps"]), sol.result == optx.RESULTS.successful

    y_plain, n_plain, _ = run(optx.LevenbergMarquardt(rtol=1e-5, atol=1e-5))
    y, n, ok = run(NoiseFloorLevenbergMarquardt(rtol=1e-5, atol=1e-5))
    assert bool(ok) and n < n_plain and n <= 20, (n, n_plain)
    np.testing.assert_allclose(y, [1.0, -2.0], atol=0.02)
    np.testing.assert_allclose(y, y_plain, atol=0.02)
    assert MAX_REJECTIONS == 6
