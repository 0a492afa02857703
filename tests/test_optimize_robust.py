"""Optimization under the calibration's posterior: the robust statistics, the chance constraints,
the draws as lanes of one batch, the [posterior]/[robust] config tables and the report's intervals.

The fast tests replace the simulator by a smooth function of the design (``fake_run``), so that
the statistics and their gradients are checked exactly against numpy and finite differences; the
slow ones run the real simulator.
"""

import dataclasses
import json
import math
import tomllib
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msidm_jax import cli
from msidm_jax import objectives as ob
from msidm_jax import optimize as op
from msidm_jax._friction import critical_damping
from msidm_jax._params import get_param
from msidm_jax.calibrate.posterior import preset_posterior
from msidm_jax.optimize import problem as pm
from msidm_jax.optimize import robust as rb
from msidm_jax.optimize import run as rn

from test_optimize import TINY

# test_optimize's two-variable problem on the zhao2018 preset, with a constraint, two Adam steps
POINT = (TINY.replace("[variables]", '[baseline]\npreset = "zhao2018"\n[variables]')
         .replace("[fidelity]", '[limits]\nvalidity = false\n[[constraint]]\nmetric = "step"\ncurrent = 0.4\n'
                                'min = 5e-7\n[fidelity]')
         .replace("steps = 3", "steps = 2"))
ROBUST = POINT + """
[posterior]
source = "zhao2018"
draws = 9
chunk = 4
[robust]
draws = 7
seed = 1
"""


def fake_run(design, fidelity=None, *, track_tension=False):
    """A smooth, non-separable stand-in for the simulator: the 'step' grows with the current, the
    turns, the voltage limit and the counter mass, falls with the rod damping and the bristle damping."""
    d = design
    step = (1e-6 * d.drive.current_max * (d.coil.turns / 880.0) * jnp.sqrt(d.amplifier.voltage_limit / 80.0)
            + 2e-7 * (d.mechanics.counter_mass / 0.31) * (500.0 / d.mechanics.rod_damping)
            - 1e-7 * d.friction.bristle_damping / 1500.0 * (880.0 / d.coil.turns))
    return SimpleNamespace(steady_step=step, preload_needed=80.0 * d.drive.current_max * d.mechanics.counter_mass,
                           compression_peak=10.0 * d.drive.current_max, status=0)


@pytest.fixture
def fake(monkeypatch):
    monkeypatch.setattr(ob, "run", fake_run)
    monkeypatch.setattr(rn, "_VERIFY_CACHE", {})


def problem_of(text, **replace):
    p = op.parse_config(tomllib.loads(text), "robust.toml")
    return dataclasses.replace(p, **replace) if replace else p


def per_draw_steps(p, u, current):
    """The fake step of each of the optimizer's draws, computed one design at a time (no vmap)."""
    design, _ = op.to_design(p, u)
    names, draws = p.robust_draws()
    return np.array([float(fake_run(ob.at_drive(rb.with_draw(design, names, v), current)).steady_step)
                     for v in draws])


# ------------------------------------------------------------------------------------ statistics

def test_quantile_and_mean_std_equal_numpy_and_their_gradients_are_the_interpolation():
    x = np.random.default_rng(3).standard_normal(11) * 2.0
    for q in (0.0, 0.1, 0.25, 0.5, 0.9, 0.95, 1.0):
        assert float(rb.quantile(jnp.asarray(x), q)) == pytest.approx(np.quantile(x, q), rel=1e-14, abs=1e-15)
        g = np.asarray(jax.grad(lambda v: rb.quantile(v, q))(jnp.asarray(x)))
        pos = q * (len(x) - 1)
        order = np.argsort(x)
        want = np.zeros_like(x)
        want[order[int(math.floor(pos))]] += 1 - (pos - math.floor(pos))
        if pos > math.floor(pos):
            want[order[int(math.floor(pos)) + 1]] += pos - math.floor(pos)
        np.testing.assert_allclose(g, want, atol=1e-15)
    for k in (0.0, 1.0, 2.5):
        assert float(rb.mean_std(jnp.asarray(x), k)) == pytest.approx(np.mean(x) + k * np.std(x), rel=1e-13)
    # identical draws: the deviation is 0 and its gradient is finite (the mean's)
    g = np.asarray(jax.grad(lambda v: rb.mean_std(v, 2.0))(jnp.full(5, 0.7)))
    np.testing.assert_allclose(g, np.full(5, 0.2))
    # a failed draw is the worst: +inf past the quantile's two order statistics leaves it finite
    y = jnp.asarray(np.append(x[:9], np.nan))
    xs = np.sort(x[:9])
    assert float(rb.quantile(rb.adverse(y, 1.0), 0.5)) == pytest.approx(0.5 * (xs[4] + xs[5]), rel=1e-14)
    assert float(rb.quantile(rb.adverse(y, 1.0), 1.0)) == math.inf


def test_robust_objective_is_the_numpy_statistic_of_the_per_draw_metric(fake):
    """Maximize log step: the loss is the q-quantile (or mean + k sd) over the draws of -log step, each
    draw's step computed on its own; the batch (vmap over the draws) gives the same."""
    p = problem_of(ROBUST)
    p = dataclasses.replace(p, constraints=())
    u = jnp.asarray(op.from_design(p, p.baseline)) + jnp.array([0.3, -0.2])
    steps = per_draw_steps(p, u, 4.0)
    assert len(steps) == 7 and np.ptp(steps) > 0.05 * np.mean(steps)
    loss, aux = op.loss_terms(p, u, jnp.ones(1))
    assert float(loss) == pytest.approx(np.quantile(-np.log(steps), 0.9), rel=1e-12)
    # the reported robust value is the step 90 % of the draws reach (log interpolation between two draws)
    assert float(aux["objectives"][0]) == pytest.approx(np.exp(np.quantile(np.log(steps), 0.1)), rel=1e-12)
    ms = dataclasses.replace(p, objectives=(dataclasses.replace(p.objectives[0], statistic="mean_std", q=None, k=2.0),))
    assert float(op.loss_terms(ms, u, jnp.ones(1))[0]) == pytest.approx(
        np.mean(-np.log(steps)) + 2.0 * np.std(np.log(steps)), rel=1e-12)
    # minimize: the adverse side is the large steps
    mn = dataclasses.replace(p, objectives=(dataclasses.replace(p.objectives[0], goal="minimize", q=0.75),))
    assert float(op.loss_terms(mn, u, jnp.ones(1))[0]) == pytest.approx(np.quantile(np.log(steps), 0.75), rel=1e-12)


def test_robust_loss_gradient_matches_central_differences(fake):
    p = problem_of(ROBUST)
    u = jnp.asarray(op.from_design(p, p.baseline)) + jnp.array([0.4, 0.1])
    f = jax.jit(lambda uu: op.loss_terms(p, uu, jnp.ones(1))[0])
    g = np.asarray(jax.grad(lambda uu: op.loss_terms(p, uu, jnp.ones(1))[0])(u))
    assert np.all(np.isfinite(g)) and np.all(g != 0)
    h = 1e-5
    for j in range(len(u)):
        e = jnp.zeros_like(u).at[j].set(h)
        fd = (float(f(u + e)) - float(f(u - e))) / (2 * h)
        assert g[j] == pytest.approx(fd, rel=1e-6), j


def forward_only_run(design, fidelity=None, *, track_tension=False):
    """fake_run, differentiable in forward mode only when the fidelity asks for it, as diffrax's
    ForwardMode is: the step passes through a while loop of one iteration, which reverse mode refuses."""
    out = fake_run(design, fidelity, track_tension=track_tension)
    if fidelity is not None and fidelity.mode == "forward":
        step = jax.lax.while_loop(lambda c: c[0] < 1, lambda c: (c[0] + 1, c[1] * (1.0 + 0.0 * c[0])),
                                  (0, out.steady_step))[1]
        out = SimpleNamespace(**{**vars(out), "steady_step": step})
    return out


def test_forward_mode_fidelity_optimizes_as_reverse_mode(monkeypatch):
    """[fidelity] mode = "forward" (docs/optimization.md): the optimizer differentiates its loss by
    jacfwd, not reverse mode (which raised through diffrax's ForwardMode until this was fixed), and
    takes the same Adam steps as the reverse-mode run (point and robust problems)."""
    monkeypatch.setattr(ob, "run", forward_only_run)
    monkeypatch.setattr(rn, "_VERIFY_CACHE", {})
    for text in (POINT, ROBUST):
        runs = {}
        for mode in ("reverse", "forward"):
            p = problem_of(text.replace("[fidelity]\n", f'[fidelity]\nmode = "{mode}"\n'))
            assert p.fidelity.mode == mode
            runs[mode] = rn.run_adam(p, log=lambda *a: None)
        np.testing.assert_allclose(runs["forward"].history["loss"], runs["reverse"].history["loss"], rtol=1e-12)
        np.testing.assert_allclose(runs["forward"].best_u, runs["reverse"].best_u, rtol=1e-12, atol=1e-15)
        assert np.all(np.asarray(runs["forward"].history["grad_norm"]) > 0)


def identical_posterior(design, n=4):
    """The zhao2018 posterior's names with every draw (and the optimum) at the design's own values."""
    post = preset_posterior("zhao2018")
    vals = []
    for name in post.names:
        if name == "friction.bristle_damping_ratio":
            vals.append(float(design.friction.bristle_damping / critical_damping(design)))
        else:
            vals.append(float(get_param(design, name)))
    vals = np.array(vals)
    return dataclasses.replace(post, optimum=vals, draws=np.tile(vals, (n, 1)), log_weights=None)


@pytest.mark.parametrize("statistic", ["quantile", "mean_std"])
def test_identical_draws_reduce_to_the_point_problem(fake, statistic):
    point = problem_of(POINT)
    robust = problem_of(ROBUST)
    post = identical_posterior(robust.baseline)
    robust = dataclasses.replace(robust, posterior=dataclasses.replace(robust.posterior, post=post))
    if statistic == "mean_std":
        robust = dataclasses.replace(robust, objectives=(dataclasses.replace(
            robust.objectives[0], statistic="mean_std", q=None, k=2.0),))
    names, draws = robust.robust_draws()
    np.testing.assert_array_equal(draws, np.tile([float(get_param(robust.baseline, n)) for n in names], (4, 1)))
    u = jnp.asarray(op.from_design(point, point.baseline)) + jnp.array([0.2, -0.4])
    lp, ap = op.loss_terms(point, u, jnp.ones(1))
    lr, ar = op.loss_terms(robust, u, jnp.ones(1))
    assert float(lr) == pytest.approx(float(lp), rel=1e-13)
    np.testing.assert_allclose(ar["objectives"], ap["objectives"], rtol=1e-13)
    np.testing.assert_allclose(ar["constraints"], ap["constraints"], rtol=1e-13)
    gp = jax.grad(lambda uu: op.loss_terms(point, uu, jnp.ones(1))[0])(u)
    gr = jax.grad(lambda uu: op.loss_terms(robust, uu, jnp.ones(1))[0])(u)
    np.testing.assert_allclose(gr, gp, rtol=1e-10)


def test_chance_constraint_sign_and_level():
    """P(metric >= min) >= p is the metric's (1 - p)-quantile meeting min: 8 of 10 draws above the
    bound meet p = 0.8 and miss p = 0.9; the penalty's gradient raises the draws at that quantile
    (lowers them for a max bound) and touches no other draw."""
    v = jnp.arange(1.0, 11.0) * 1e-6  # 1..10 um
    lo = pm.Term("step", minimum=2.5e-6, goal="constraint", p=0.8)
    assert float(rb.chance_value(lo, v)) == pytest.approx(2.8e-6)
    assert float(pm.penalty(lo, rb.chance_value(lo, v))) == 0.0
    lo9 = dataclasses.replace(lo, p=0.9)
    assert float(rb.chance_value(lo9, v)) == pytest.approx(1.9e-6)
    assert float(pm.penalty(lo9, rb.chance_value(lo9, v))) > 0.0
    g = np.asarray(jax.grad(lambda x: pm.penalty(lo9, rb.chance_value(lo9, x)))(v))
    assert np.all(g[:2] < 0) and np.all(g[2:] == 0)  # descent raises draws 1 and 2 (1 and 2 um)
    hi = pm.Term("step", maximum=8.5e-6, goal="constraint", p=0.8)
    assert float(pm.penalty(hi, rb.chance_value(hi, v))) == 0.0
    hi9 = dataclasses.replace(hi, p=0.9)
    g = np.asarray(jax.grad(lambda x: pm.penalty(hi9, rb.chance_value(hi9, x)))(v))
    assert float(pm.penalty(hi9, rb.chance_value(hi9, v))) > 0 and np.all(g[-2:] > 0) and np.all(g[:-2] == 0)
    # a failed draw counts against the bound
    nan = v.at[9].set(jnp.nan)
    assert float(rb.chance_value(dataclasses.replace(lo, p=1.0), nan)) == -math.inf


# ------------------------------------------------------------------------------------ draws

def test_the_draws_leave_out_what_the_design_sets():
    """A calibrated value that the design chooses is not uncertain: design variables and, in winding
    mode 'geometry', the coil resistance (from the wire) are not drawn; the damping ratio becomes an
    absolute bristle damping that is the baseline's at the posterior's optimum."""
    p = op.load_config("configs/optimize/a_finest_resolution_robust.toml")
    names, draws = p.robust_draws()
    assert names == ("mechanics.rod_damping", "friction.bristle_stiffness", "friction.bristle_damping",
                     "amplifier.bandwidth", "amplifier.voltage_limit")
    assert draws.shape == (p.robust.draws, 5) and np.all(draws > 0)
    post = p.posterior.post
    sub = post.predictive(p.robust.draws, p.robust.seed)  # resampled by the importance weights
    col = {n: j for j, n in enumerate(post.names)}
    r = sub.draws[:, col["friction.bristle_damping_ratio"]] / post.optimum[col["friction.bristle_damping_ratio"]]
    s = np.sqrt(sub.draws[:, col["friction.bristle_stiffness"]] / post.optimum[col["friction.bristle_stiffness"]])
    np.testing.assert_allclose(draws[:, 2], float(p.baseline.friction.bristle_damping) * r * s, rtol=1e-14)
    np.testing.assert_array_equal(draws[:, 0], sub.draws[:, col["mechanics.rod_damping"]])
    # the report's draws: more of them, the same names
    e_names, e_draws = p.evaluation_draws()
    assert e_names == names and e_draws.shape[0] == p.posterior.draws > p.robust.draws


# ------------------------------------------------------------------------------------ config

def _bad(text, key, fragment):
    with pytest.raises(op.ConfigError) as exc:
        op.parse_config(tomllib.loads(text), "robust.toml")
    msg = str(exc.value)
    assert msg.startswith("robust.toml: ") and key in msg and fragment in msg, msg


@pytest.mark.parametrize("edit, key, fragment", [
    (lambda t: t.replace("draws = 7", "draws = 0"), "robust.draws", "0 is outside the allowed range [1, 4096]"),
    (lambda t: t.replace("draws = 7", "draws = 2.5"), "robust.draws", "not an integer"),
    (lambda t: t + "q = 1.5\n", "robust.q", "1.5 is outside the allowed range [0, 1]"),
    (lambda t: t + "p = 0\n", "robust.p", "0 is outside the allowed range (0, 1]"),
    (lambda t: t + "k = -1\n", "robust.k", "-1 is outside the allowed range [0, 10]"),
    (lambda t: t + 'statistic = "median"\n', "robust.statistic", "'median' is not allowed; use one of quantile, mean_std"),
    (lambda t: t + "typo = 1\n", "robust.typo", "unknown key"),
    (lambda t: t.replace('goal = "maximize"', 'goal = "maximize"\nq = -0.1'), "objective[0].q",
     "-0.1 is outside the allowed range [0, 1]"),
    (lambda t: t.replace("min = 5e-7", "min = 5e-7\np = 1.2"), "constraint[0].p", "1.2 is outside the allowed range (0, 1]"),
    (lambda t: t.replace('goal = "maximize"', 'goal = "maximize"\nstatistic = "mean_std"\nq = 0.5'),
     "objective[0].q", "not used with statistic = 'mean_std'"),
    (lambda t: t.replace("min = 5e-7", "min = 5e-7\nmax = 1e-5"), "constraint[0]", "min or max, not both"),
    (lambda t: t.replace('goal = "maximize"', 'goal = "target"\ntarget = 1e-6'), "objective[0].goal", "no robust form"),
    (lambda t: t.replace('source = "zhao2018"', 'source = "paper"'), "posterior.source", "no shipped posterior"),
    (lambda t: t.replace('source = "zhao2018"', 'source = "missing/posterior.json"'), "posterior.source", "not found"),
    (lambda t: t.replace("draws = 9", "draws = 0"), "posterior.draws", "0 is outside the allowed range [1, 100000]"),
    (lambda t: t.replace('[posterior]\nsource = "zhao2018"', "[posterior]"), "posterior.source", "missing"),
    (lambda t: t.replace('[posterior]\nsource = "zhao2018"\ndraws = 9\nchunk = 4\n', ""), "posterior",
     "missing: [robust] draws from the [posterior]"),
])
def test_bad_robust_configs_name_the_key_the_value_and_the_range(edit, key, fragment):
    _bad(edit(ROBUST), key, fragment)


def test_robust_keys_need_a_robust_table():
    _bad(POINT.replace('goal = "maximize"', 'goal = "maximize"\nstatistic = "quantile"'), "objective[0].statistic",
         "only used in a robust problem")
    _bad(POINT.replace("min = 5e-7", "min = 5e-7\np = 0.9"), "constraint[0].p", "only used in a robust problem")
    # a [posterior] table alone is a point problem evaluated under the posterior
    p = problem_of(POINT + '\n[posterior]\nsource = "zhao2018"\n')
    assert p.robust is None and p.posterior.draws == 200 and p.objectives[0].statistic is None


def test_shipped_robust_configs():
    a = op.load_config("configs/optimize/a_finest_resolution_robust.toml")
    point = op.load_config("configs/optimize/a_finest_resolution.toml")
    assert a.robust is not None and a.posterior is not None and point.robust is None
    assert [t.metric for t in a.objectives + a.constraints] == [t.metric for t in point.objectives + point.constraints]
    assert a.names == point.names and a.steps == point.steps
    c = op.load_config("configs/optimize/c_max_speed_envelope_robust.toml")
    assert c.robust is not None and c.objectives[0].goal == "maximize"


# ------------------------------------------------------------------------------------ report

def test_posterior_evaluation_is_the_per_draw_metric(fake):
    """The report's evaluation: each term's median and 5-95 % interval over the evaluation draws (in
    chunks, the last padded) and the fraction of draws meeting each constraint."""
    p = problem_of(ROBUST)
    d = p.baseline
    ev = rn.evaluate_posterior(p, d)
    names, draws = p.evaluation_draws()
    assert ev["draws"] == 9 and tuple(ev["varied"]) == names
    s4 = np.array([float(fake_run(ob.at_drive(rb.with_draw(d, names, v), 4.0)).steady_step) for v in draws])
    s04 = np.array([float(fake_run(ob.at_drive(rb.with_draw(d, names, v), 0.4)).steady_step) for v in draws])
    row = ev["terms"]["maximize step at 4 A"]
    np.testing.assert_allclose([row["lo"], row["median"], row["hi"]], np.quantile(s4, [0.05, 0.5, 0.95]), rtol=1e-12)
    con = ev["terms"]["step at 0.4 A >= 5e-07"]
    assert con["fraction_met"] == pytest.approx(np.mean(s04 >= 5e-7)) and con["p"] == 0.9


@pytest.mark.slow  # the whole command, robust, on the real simulator (2 + 3 draws, 1 step)
def test_cli_robust_end_to_end(tmp_path):
    text = ROBUST.replace("draws = 9", "draws = 3").replace("draws = 7", "draws = 2").replace("steps = 2", "steps = 1")
    cfg = tmp_path / "robust.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    rc = cli.main(["optimize", str(cfg), "--out", str(out), "--quiet"])
    assert rc in (0, 5)
    s = json.loads((out / "summary.json").read_text())
    assert s["robust"]["draws"] == 2 and s["posterior"]["draws"] == 3
    for e in [s["baseline"]] + s["optimized"]:
        row = e["posterior"]["terms"]["maximize step at 4 A"]
        assert row["finite"] == 3 and row["lo"] <= row["median"] <= row["hi"]
        assert set(e["nominal_terms"]) == set(e["terms"])
    md = (out / "metrics.md").read_text()
    assert "## Under the posterior (3 draws of zhao2018" in md and "robust over the optimizer's 2 draws" in md


@pytest.mark.slow  # the real simulator under two draws: value and gradient of the robust loss
def test_robust_loss_on_the_simulator_matches_central_differences():
    p = problem_of(ROBUST.replace("draws = 7", "draws = 2"))
    u = jnp.asarray(op.from_design(p, p.baseline)) + jnp.array([0.3, 0.2])
    f = jax.jit(lambda uu: op.loss_terms(p, uu, jnp.ones(1))[0])
    g = np.asarray(jax.jit(jax.grad(lambda uu: op.loss_terms(p, uu, jnp.ones(1))[0]))(u))
    h = 1e-4
    for j in range(len(u)):
        e = jnp.zeros_like(u).at[j].set(h)
        fd = (float(f(u + e)) - float(f(u - e))) / (2 * h)
        assert g[j] == pytest.approx(fd, rel=2e-2), j
