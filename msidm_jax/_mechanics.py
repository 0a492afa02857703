"""2-DOF slider / counter-mass mechanics (paper eq. 9-10, rederived from free-body diagrams).

Coordinates (docs/model.md, "Conventions"): positive x points from the slider towards the
counter mass (the direction a slow-rise saw-tooth moves the slider). X is the slider's absolute
displacement, Y the counter mass's absolute displacement from its rest position at zero
current, u = Y - X the elongation of the rod assembly from that rest state. The prestress
preload is balanced at u = 0 and cancels from the equations (the rod stays in compression).

    F_int = K_a lambda(I) l_r - K u - C du/dt        (force on the counter mass, reaction on the slider)
    m  d2Y/dt2 = F_int
    M  d2X/dt2 = -F_int - F_mu                       (F_mu: LuGre friction, eq. 12)

parallel (default): K = K_r + K_p, K_a = K_r;   series (eq. 10 as printed): K = K_a = K_r K_p / (K_r + K_p);
C = C_r + C_m (eq. 10); K_r = E A_r / l_r.

State y = (X, V, Y, W, z, B): slider position and velocity, counter-mass position and velocity,
LuGre bristle deflection, and B = integral of max(-V, 0) dt, the backward travel of the slider.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._drive import current
from ._friction import bristle_rate, friction_force
from ._magnetics import free_strain
from ._params import rod_stiffness

N_STATES = 6


def stiffness(design):
    """(K, K_a): restoring stiffness of the rod assembly and stiffness that carries the drive."""
    kr = rod_stiffness(design)
    kp = design.mechanics.prestress_stiffness
    if design.mechanics.spring_arrangement == "series":
        ke = kr * kp / (kr + kp)
        return ke, ke
    return kr + kp, kr


def damping(design):
    """C_e = C_r + C_m (eq. 10)."""
    return design.mechanics.rod_damping + design.mechanics.counter_mass_damping


def drive_force(current_a, design):
    """K_a lambda(I) l_r: the rod assembly's force at u = 0 (blocked force E A_r lambda in parallel)."""
    _, ka = stiffness(design)
    return ka * free_strain(current_a, design) * design.rod.length


def internal_force(t, y, design):
    """F_int: the net force of rod, prestress spring and dampers on the counter mass (N)."""
    x, v, yc, w = y[0], y[1], y[2], y[3]
    k, _ = stiffness(design)
    return drive_force(current(t, design.drive), design) - k * (yc - x) - damping(design) * (w - v)


def vector_field(t, y, args):
    """dy/dt for the state (X, V, Y, W, z, B); args = (design, with_friction)."""
    design, with_friction = args
    x, v, yc, w, z, _ = y
    f_int = internal_force(t, y, design)
    if with_friction:
        f_mu = friction_force(v, z, design)
        dz = bristle_rate(v, z, design)
    else:
        f_mu = jnp.zeros_like(v)
        dz = jnp.zeros_like(z)
    dv = (-f_int - f_mu) / design.mechanics.slider_mass
    dw = f_int / design.mechanics.counter_mass
    return jnp.stack([v, dv, w, dw, dz, jnp.maximum(-v, 0.0)])


def rest_state(design):
    """Equilibrium at the current of phase 0: counter mass displaced by K_a lambda l_r / K, at rest."""
    k, _ = stiffness(design)
    y0 = drive_force(current(0.0, design.drive), design) / k
    zero = jnp.zeros_like(y0)
    return jnp.stack([zero, zero, y0, zero, zero, zero])
