"""LuGre friction with Stribeck curve between slider and pipe (paper eq. 12, corrected).

F = sigma0 z + sigma1 dz/dt + sigma2 v,   dz/dt = v - sigma0 |v| z / g(v),
g(v) = F_N [mu_c + (mu_s - mu_c) exp(-|v| / v_s)]   (a force, N),   F_N = (M + m) g + F_extra.

F is the force the pipe exerts on the slider *against* its motion (M dV/dt = ... - F).
"""

from __future__ import annotations

import jax.numpy as jnp


def abs_velocity(v, friction):
    """|v|, or sqrt(v^2 + eps^2) when friction.smooth_velocity = eps > 0 (for gradient work)."""
    eps = friction.smooth_velocity
    # The square root gets a positive argument on both branches so that its gradient stays finite.
    smooth = jnp.sqrt(v * v + jnp.where(eps > 0, eps * eps, 1.0))
    return jnp.where(eps > 0, smooth, jnp.abs(v))


def normal_force(design):
    """F_N = (M + m) g + F_extra: the whole mechanism rests on the pipe through the slider."""
    mech, fr = design.mechanics, design.friction
    return (mech.slider_mass + mech.counter_mass) * fr.gravity + fr.extra_normal_force


def stribeck_force(v, design):
    """Steady sliding friction g(v) (N): mu_s F_N at rest falling to mu_c F_N at high speed."""
    fr = design.friction
    speed = abs_velocity(v, fr)
    mu = fr.mu_coulomb + (fr.mu_static - fr.mu_coulomb) * jnp.exp(-speed / fr.stribeck_velocity)
    return mu * normal_force(design)


def bristle_rate(v, z, design):
    """dz/dt = v - sigma0 |v| z / g(v) (eq. 12, second line)."""
    fr = design.friction
    return v - fr.bristle_stiffness * abs_velocity(v, fr) * z / stribeck_force(v, design)


def friction_force(v, z, design):
    """F = sigma0 z + sigma1 dz/dt + sigma2 v (eq. 12, first line; the printed 'F_r dot' is F_mu)."""
    fr = design.friction
    return fr.bristle_stiffness * z + fr.bristle_damping * bristle_rate(v, z, design) + fr.viscous * v


def steady_friction(v, design):
    """Steady-state LuGre force at constant v: z_ss = g(v) sign(v) / sigma0, so F = g(v) sign(v) + sigma2 v."""
    return jnp.sign(v) * stribeck_force(v, design) + design.friction.viscous * v
