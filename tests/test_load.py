"""Axial load and pipe inclination (docs/model.md, "Load, inclination and validity limits").

Analytic limits of the load terms, the defaults leaving every result unchanged, the batch engine
against the adaptive simulator under load, and the stall load: its root, its implicit gradient
against finite differences, and the vertical pipe.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax import LIMIT_NAMES

from simhelpers import jitted_simulate, short_run, with_params

PAPER = mj.Design()
G = PAPER.friction.gravity
M, m = PAPER.mechanics.slider_mass, PAPER.mechanics.counter_mass
# Stall-load tests: the paper preset at 40 Hz (short cycles), a coarser search (fast to compile).
STALL_OPTIONS = dict(points=6, rounds=3)
STALL_DESIGN = with_params(PAPER, **{"drive.frequency": 40.0})


def test_load_parameters_have_units_ranges_and_an_alias():
    d = with_params(PAPER, **{"load.inclination_deg": 90.0})
    assert float(d.load.inclination) == math.pi / 2
    assert float(mj.get_param(d, "load.inclination_deg")) == pytest.approx(90.0, rel=1e-15)
    with pytest.raises(mj.ParameterError, match=r"load\.inclination_deg.*90"):
        with_params(PAPER, **{"load.inclination_deg": 91.0})
    with pytest.raises(mj.ParameterError, match=r"load\.inclination"):
        with_params(PAPER, **{"load.inclination": 2.0})
    rows = {r["name"]: r for r in mj.parameter_table(PAPER)}
    assert rows["load.force"]["unit"] == "N" and rows["load.inclination"]["unit"] == "rad"
    assert rows["load.force"]["value"] == 0.0 and rows["load.inclination"]["value"] == 0.0


def test_normal_force_follows_the_inclination():
    d = with_params(PAPER, **{"load.inclination_deg": 60.0})
    assert float(mj.normal_force(d)) == pytest.approx((M + m) * G * 0.5, rel=1e-14)
    vertical = with_params(PAPER, **{"load.inclination": math.pi / 2})
    assert float(mj.normal_force(vertical)) == 0.0  # exactly: no 1e-16 N of friction in a vertical pipe
    pressed = with_params(vertical, **{"friction.extra_normal_force": 30.0})
    assert float(mj.normal_force(pressed)) == 30.0
    assert float(mj.normal_force(PAPER)) == (M + m) * G  # horizontal: unchanged


def test_defaults_leave_the_results_unchanged():
    """The numbers of the commit before load and inclination existed (the engine's: below)."""
    sim = short_run(PAPER)
    assert float(sim.steady_step) == pytest.approx(1.1346349245507282e-07, rel=1e-9)
    assert float(sim.preload_needed) == pytest.approx(33.69155989520495, rel=1e-6)  # jit vs eager: last digits


def test_frictionless_load_and_gravity_accelerate_the_centre_of_mass():
    """No friction, no drive: M X + m Y moves as -(F + (M + m) g sin theta) t^2 / 2, and the slider
    starts at -(F + (M + m) g sin theta) t^2 / (2 M) (it carries the counter mass's weight through
    the rod; before the rod mode, 0.75 ms, responds)."""
    force, theta = 2.0, math.radians(10.0)
    d = with_params(PAPER, **{"load.force": force, "load.inclination": theta, "drive.current_max": 0.0})
    t_early = 2e-5
    sim = jitted_simulate(2, 1, friction=False, position_at=(t_early,))(d)
    assert int(sim.status) in (0, 3, 4)
    t = np.asarray(sim.t)
    cm = (M * np.asarray(sim.slider_position) + m * np.asarray(sim.counter_position)) / (M + m)
    a = (force + (M + m) * G * math.sin(theta)) / (M + m)
    np.testing.assert_allclose(cm - cm[0], -0.5 * a * t ** 2, rtol=1e-7, atol=1e-12)
    assert t[-1] == pytest.approx(0.2)
    a_slider = (force + (M + m) * G * math.sin(theta)) / M
    assert float(sim.position_at[0]) == pytest.approx(-0.5 * a_slider * t_early ** 2, rel=1e-2)


@pytest.mark.parametrize("offset_deg, holds", [(-1.0, True), (1.0, False)])
def test_static_friction_holds_until_tan_theta_exceeds_mu_static(offset_deg, holds):
    """No drive: at rest on an incline, static friction mu_s (M + m) g cos(theta) holds the weight's
    component (M + m) g sin(theta) while tan(theta) < mu_s (26.57 deg for mu_s = 0.5)."""
    theta = math.atan(PAPER.friction.mu_static) + math.radians(offset_deg)
    d = with_params(PAPER, **{"load.inclination": theta, "drive.current_max": 0.0, "drive.frequency": 100.0})
    x_end = float(short_run(d).slider_position[-1])
    if holds:
        assert abs(x_end) < 1e-10  # within the solver's noise (the presliding range is 80 nm)
    else:  # sliding at g (sin - mu_c cos) ~ 2 m/s^2 for 30 ms
        assert x_end < -2e-4


def test_engine_and_simulate_agree_under_load():
    loads = [(0.0, 0.0), (1.0, 5.0), (-1.0, -5.0), (0.3, 0.0)]
    designs = [with_params(PAPER, **{"load.force": f, "load.inclination_deg": th}) for f, th in loads]
    batch = mj.simulate_batch(mj.stack_designs(designs), 3)
    got = np.asarray(batch.steady_step)
    ref = np.array([float(short_run(d).steady_step) for d in designs])
    assert ref[1] < -4e-7 and ref[2] > 7e-7  # the load turns the 113 nm step back; a pull adds to it
    np.testing.assert_array_less(np.abs(got - ref), np.maximum(0.01 * np.abs(ref), 10e-9))
    assert np.all(np.asarray(batch.status) == 0)
    # lane 0 has the defaults: the engine's numbers of the commit before load and inclination existed
    assert got[0] == pytest.approx(1.1342679302058328e-07, rel=1e-9)
    assert float(batch.preload_needed[0]) == pytest.approx(33.70213194048638, rel=1e-6)


@pytest.fixture(scope="module")
def stall():
    return mj.stall_load(STALL_DESIGN, gradient=False, **STALL_OPTIONS)


def test_the_stall_load_is_where_the_steady_step_vanishes(stall):
    assert int(stall.status) == 0
    f_star = float(stall.force)
    lo, hi = (float(x) for x in stall.bracket)
    assert lo <= f_star <= hi and hi - lo < 0.2
    s0 = float(short_run(STALL_DESIGN).steady_step)
    s_star = float(short_run(with_params(STALL_DESIGN, **{"load.force": f_star})).steady_step)
    assert s0 > 1e-7
    assert abs(s_star) < 0.01 * s0  # the adaptive simulator, not the engine the root was found on
    below = float(short_run(with_params(STALL_DESIGN, **{"load.force": f_star - 0.05})).steady_step)
    above = float(short_run(with_params(STALL_DESIGN, **{"load.force": f_star + 0.05})).steady_step)
    assert below > 0 > above


def test_the_stall_load_gradient_is_the_implicit_function_theorem(stall):
    """dF*/dI by the IFT (jax.jvp through stall_load) against central differences of the root."""
    def f(i):
        return mj.stall_load(mj.set_params(STALL_DESIGN, **{"drive.current_max": i}), mode="forward",
                                **STALL_OPTIONS).force

    value, slope = jax.jvp(f, (jnp.asarray(4.0),), (jnp.asarray(1.0),))
    assert float(value) == pytest.approx(float(stall.force), rel=1e-12)
    h = 0.02
    up = float(mj.stall_load(with_params(STALL_DESIGN, **{"drive.current_max": 4.0 + h}), gradient=False, **STALL_OPTIONS).force)
    down = float(mj.stall_load(with_params(STALL_DESIGN, **{"drive.current_max": 4.0 - h}), gradient=False, **STALL_OPTIONS).force)
    fd = (up - down) / (2 * h)
    assert fd > 0.1  # more current, more load capacity
    assert float(slope) == pytest.approx(fd, rel=0.02)


def test_the_batched_stall_search_finds_the_single_searchs_roots(stall):
    """stall_load_batch over two designs at once (the paper preset at 40 Hz, at 4 A and at 3 A), from
    the full bracket and from a known unloaded step: the roots of stall_load within 1 % of it."""
    from msidm_jax._load import STALL_SETTINGS

    low = with_params(STALL_DESIGN, **{"drive.current_max": 3.0})
    ref = np.array([float(stall.force), float(mj.stall_load(low, gradient=False, **STALL_OPTIONS).force)])
    designs = mj.stack_designs([STALL_DESIGN, low])
    full = mj.stall_load_batch(designs, points=4, rounds=3)
    unloaded = mj.simulate_batch(designs, 3, settings=STALL_SETTINGS).steady_step
    started = mj.stall_load_batch(designs, start=(jnp.zeros(2), unloaded), points=4, rounds=3)
    for res in (full, started):
        assert np.all(np.asarray(res.status) == 0)
        np.testing.assert_allclose(np.asarray(res.force), ref, rtol=0.01)
        lo, hi = np.asarray(res.bracket).T
        assert np.all((lo <= np.asarray(res.force)) & (np.asarray(res.force) <= hi))
    width = np.asarray(started.bracket[:, 1] - started.bracket[:, 0])
    lo, hi = (np.asarray(x) for x in mj.load_bracket(STALL_DESIGN))
    np.testing.assert_allclose(width, (hi - 0.0) / 4 / 5 / 5, rtol=1e-9)  # [0, hi], then 5x per round
    assert float(ref[1]) < float(ref[0])  # less current, less load capacity


def test_a_vertical_pipe_without_wall_preload_needs_a_tether_for_its_weight():
    """F_N = 0: no friction, no stick-slip; the stall load is minus the weight, exactly, with its gradient."""
    vertical = with_params(STALL_DESIGN, **{"load.inclination_deg": 90.0})

    def f(mass):
        return mj.stall_load(mj.set_params(vertical, **{"mechanics.slider_mass": mass}), gradient=False, **STALL_OPTIONS)

    res = f(M)
    assert int(res.status) == 3 and mj.STALL_STATUS[3].startswith("frictionless")
    assert float(res.force) == pytest.approx(-(M + m) * G, rel=1e-14)
    assert float(jax.grad(lambda mass: f(mass).force)(jnp.asarray(M))) == pytest.approx(-G, rel=1e-12)


def test_a_vertical_pipe_with_wall_preload_has_a_searched_stall_load():
    pressed = with_params(STALL_DESIGN, **{"load.inclination_deg": 90.0, "friction.extra_normal_force": 40.0})
    res = mj.stall_load(pressed, gradient=False, **STALL_OPTIONS)
    assert int(res.status) == 0
    lo, hi = mj.load_bracket(pressed)
    assert float(lo) < float(res.force) < float(hi)
    # static friction 20 N holds the 16 N weight: the robot can climb and pull a little
    assert float(res.force) > -(M + m) * G


def test_simulate_cli_reports_load_stall_load_and_limits(capsys):
    """msidm simulate --load --inclination --stall-load --json: a vertical pipe without wall preload
    (the closed form, no search) and the limits block."""
    import json

    from msidm_jax.cli import main

    rc = main(["simulate", "--frequency", "40", "--cycles", "2", "--samples-per-cycle", "1", "--inclination", "90",
               "--load", "0.5", "--stall-load", "--json"])
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    # it falls without coming to rest: status 4, a result that needs care (exit 5, one line on stderr)
    assert rc == 5 and out["status_code"] == 4 and "no stick-slip" in captured.err
    assert out["inclination_deg"] == pytest.approx(90.0) and out["load_N"] == 0.5
    assert out["stall_load_N"] == pytest.approx(-(M + m) * G, rel=1e-14)
    assert out["stall_load_status_code"] == 3
    assert out["steady_step_m"] < -1e-3  # it falls
    assert [r["name"] for r in out["limits"]] == list(LIMIT_NAMES)
