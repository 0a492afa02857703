"""The diffrax simulator against an independent integrator: scipy's Radau on the same vector field.

scipy integrates msidm_jax.vector_field (jitted, with its jitted Jacobian) piecewise between the
drive's kink times, so no step straddles a corner of the saw-tooth, at rtol 1e-11. The slider
positions at the cycle boundaries of 3 cycles at the default 4 A must agree to 0.1 % of the step.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import msidm_jax as mj
from msidm_jax._mechanics import rest_state

from simhelpers import short_run

N_CYCLES = 3
DESIGN = mj.Design()


@pytest.fixture(scope="module")
def scipy_boundaries():
    d = DESIGN
    f = jax.jit(lambda t, y: mj.vector_field(t, y, (d, True)))
    jac = jax.jit(jax.jacfwd(lambda t, y: mj.vector_field(t, y, (d, True)), argnums=1))
    t_end = N_CYCLES / d.drive.frequency
    kinks = np.asarray(mj.kink_times(d.drive, N_CYCLES))
    edges = np.unique(np.concatenate([kinks[kinks < t_end], [0.0, t_end]]))
    # the cycle boundaries k / f are kink times of the saw-tooth, so they are segment edges
    boundaries = np.arange(N_CYCLES + 1) / d.drive.frequency
    assert np.all(np.min(np.abs(edges[None, :] - boundaries[:, None]), axis=1) < 1e-15)
    # per-state absolute tolerances: positions ~ 1e-7 m, velocities ~ 1e-3 m/s, bristle ~ 1e-8 m
    atol = np.array([1e-16, 1e-13, 1e-16, 1e-13, 1e-18, 1e-16])
    y = np.asarray(rest_state(d))
    states = {0.0: y}
    for a, b in zip(edges[:-1], edges[1:]):
        sol = solve_ivp(lambda t, yy: np.asarray(f(t, yy)), (a, b), y, method="Radau", rtol=1e-11, atol=atol,
                        jac=lambda t, yy: np.asarray(jac(t, yy)))
        assert sol.success, sol.message
        y = sol.y[:, -1]
        states[b] = y
    return np.array([states[min(states, key=lambda t: abs(t - tb))] for tb in boundaries])


def test_slider_positions_match_scipy(scipy_boundaries):
    sim = short_run(DESIGN)
    assert int(sim.status) == 0
    x_sim = np.asarray(sim.slider_position)  # one sample per cycle: the boundaries, and the end
    x_ref = scipy_boundaries[:, 0]
    step = float(sim.steady_step)
    assert step > 0
    np.testing.assert_allclose(x_sim, x_ref, rtol=0, atol=1e-3 * step)
    np.testing.assert_allclose(np.asarray(sim.steps), np.diff(x_ref), rtol=0, atol=1e-3 * step)


def test_counter_mass_and_bristle_match_scipy(scipy_boundaries):
    sim = short_run(DESIGN)
    stroke = float(mj.kinematic_step(DESIGN))
    np.testing.assert_allclose(np.asarray(sim.counter_position), scipy_boundaries[:, 2], rtol=0, atol=1e-3 * stroke)
    z_scale = float(mj.stribeck_force(0.0, DESIGN)) / DESIGN.friction.bristle_stiffness  # presliding range
    np.testing.assert_allclose(np.asarray(sim.bristle), scipy_boundaries[:, 4], rtol=0, atol=1e-3 * z_scale)
