"""Energy balance of the 2-DOF model with LuGre friction, integrated alongside the state.

Kinetic + elastic energy E = M V^2/2 + m W^2/2 + K u^2/2 + sigma0 z^2/2 changes by the work of
the magnetostrictive drive, K_a lambda(I) l_r du/dt, minus the dissipation
C du/dt^2 + sigma2 V^2 + sigma1 (dz/dt) V + sigma0 z (V - dz/dt). A sign error between the forces
on slider and counter mass, or in the friction law, breaks the balance.
"""

import diffrax
import jax
import jax.numpy as jnp
import pytest

import msidm_jax as mj
from msidm_jax._drive import current
from msidm_jax._friction import bristle_rate
from msidm_jax._mechanics import damping, drive_force, rest_state, stiffness, vector_field


def _energy(y, design):
    x, v, yc, w, z = y[0], y[1], y[2], y[3], y[4]
    k, _ = stiffness(design)
    mech = design.mechanics
    return (0.5 * mech.slider_mass * v**2 + 0.5 * mech.counter_mass * w**2
            + 0.5 * k * (yc - x) ** 2 + 0.5 * design.friction.bristle_stiffness * z**2)


def _augmented(t, state, design):
    y = state[:6]
    dy = vector_field(t, y, (design, True))
    x, v, yc, w, z = y[0], y[1], y[2], y[3], y[4]
    du = w - v
    dz = bristle_rate(v, z, design)
    fr = design.friction
    work_in = drive_force(current(t, design.drive), design) * du
    loss = (damping(design) * du**2 + fr.viscous * v**2 + fr.bristle_damping * dz * v
            + fr.bristle_stiffness * z * (v - dz))
    return jnp.concatenate([dy, jnp.stack([work_in, loss])])


@pytest.mark.parametrize("arrangement", ["parallel", "series"])
def test_energy_balance_over_cycles(arrangement):
    design = mj.set_params(mj.preset(), **{"mechanics.spring_arrangement": arrangement})
    y0 = rest_state(design)
    state0 = jnp.concatenate([y0, jnp.zeros(2)])
    t1 = 3 / design.drive.frequency
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, s, a: _augmented(t, s, a)), diffrax.Tsit5(), 0.0, t1, None, state0,
        args=design, saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, t1, 31)),
        stepsize_controller=diffrax.ClipStepSizeController(
            diffrax.PIDController(rtol=1e-10, atol=1e-14), jump_ts=mj.kink_times(design.drive, 3)),
        max_steps=2**20)
    ys = sol.ys
    e = jax.vmap(_energy, in_axes=(0, None))(ys[:, :6], design)
    balance = e - e[0] - (ys[:, 6] - ys[:, 7])
    scale = jnp.max(jnp.abs(ys[:, 6])) + jnp.max(jnp.abs(ys[:, 7]))
    assert float(scale) > 1e-6  # the drive did real work and something dissipated it
    assert float(jnp.max(jnp.abs(balance))) < 1e-7 * float(scale)
    # Net dissipation over whole cycles is positive (the passive parts only take energy out).
    assert float(ys[-1, 7]) > 0
