"""The equations of motion, written once: ``rhs(state, command, coefficients)``.

Both drivers call this function and nothing else for the dynamics: the adaptive diffrax
simulator (``_simulate``) and the batch engine (``_engine``). Everything that does not change
along a trajectory is computed once per design by ``coefficients``: stiffness, damping, inverse
masses, the friction constants (``_friction.FrictionCoefficients``), the magnetic constants
(``_magnetics.MagneticCoefficients``) and the coil's (``_electrics.ElectricCoefficients``).
Every function works for any leading batch shape: a single design has scalar coefficients, a
batch of B designs has (B,) coefficients and (B,) states.

The rod field H is a state. The field equation (eq. 1-4 corrected) is algebraic,
g(H) = H (1 + a) + a M(H) = N I / l_r, so along a trajectory
dH/dt = (N / l_r) dI/dt / g'(H),  g'(H) = 1 + a (1 + dM/dH), which is explicit: no implicit
solve runs inside the time loop (``_electrics.field_rate``, which also holds the amplifier
modes). The start value comes from the exact solve (``_magnetics.rod_field``), and
g(H) = N I / l_r then holds to the integration tolerance (tests/test_electrics.py: the coil
current g(H) l_r / N of the ideal source equals the command). The drive force
K_a lambda l_r = K_a l_r lambda_s L(k H)^2 (eq. 6-7, 11 corrected) follows from H without a solve.

State (``State``): X, V slider position and velocity; Y, W counter-mass position and velocity;
z LuGre bristle deflection; b = integral of max(-V, 0) dt, the slider's backward travel; H the
rod field; with coil.eddy = 'diffusion' a ``WallState``: those and the tube wall's shell fluxes
(``wall``, K - 1 rows; ``stack_state`` puts them after the seven).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from . import _friction, _magnetoelastic
from ._drive import command as drive_command
from ._electrics import ElectricCoefficients, electric_coefficients, electrics, field_rate, wall_current
from ._magnetics import MagneticCoefficients, langevin_pair, magnetic_coefficients, magnetization, rod_field
from ._mechanics import damping, external_accelerations, internal_force, rod_element, stiffness


class State(NamedTuple):
    x: Any      # slider position, m
    v: Any      # slider velocity, m/s
    y: Any      # counter-mass position, m (from its rest position at zero current)
    w: Any      # counter-mass velocity, m/s
    z: Any      # LuGre bristle deflection, m
    b: Any      # backward travel of the slider, m
    field: Any  # rod field H, A/m


class WallState(NamedTuple):
    """``State`` with the tube wall's shells (coil.eddy = 'diffusion'): State's fields, then ``wall``."""

    x: Any
    v: Any
    y: Any
    w: Any
    z: Any
    b: Any
    field: Any
    wall: Any  # (K-1, ...) the return flux outside each shell boundary of the tube wall, Wb


N_ROWS = len(State._fields)  # the state's rows without the wall's


def make_state(wall=None, **fields):
    """A ``State``, or a ``WallState`` where ``wall`` is given."""
    return State(**fields) if wall is None else WallState(**fields, wall=wall)


def wall_of(s):
    """The wall's shell fluxes of a state, or None."""
    return getattr(s, "wall", None)


def stack_state(s):
    """The state as one (rows, ...) array: State's fields in order, then the wall's K - 1 rows (if any)."""
    rows = jnp.stack([getattr(s, f) for f in State._fields])
    return rows if wall_of(s) is None else jnp.concatenate([rows, s.wall])


def unstack_state(y):
    """``stack_state``'s inverse."""
    return make_state(**dict(zip(State._fields, y[:N_ROWS])), wall=y[N_ROWS:] if y.shape[0] > N_ROWS else None)


class Coefficients(NamedTuple):
    """Per-design constants of the equations of motion (computed once, outside the time loop)."""

    k: Any              # K, N/m
    c: Any              # C, N s/m
    inv_m_slider: Any   # 1/M, 1/kg
    inv_m_counter: Any  # 1/m, 1/kg
    k_rod: Any          # K_r (parallel) or K_e (series): the stiffness of the element that carries the rod's force
    c_rod: Any          # C_r (parallel) or C (series)
    accel_slider: Any   # -F_L / M - g sin(theta): load and gravity on the slider, m/s^2
    accel_counter: Any  # -g sin(theta): gravity on the counter mass, m/s^2
    friction: _friction.FrictionCoefficients
    magnetic: MagneticCoefficients
    electric: ElectricCoefficients
    drive: Any          # the Drive group: the commanded current I(t)
    amplifier: Any      # the Amplifier group: its mode (static)
    coupling: Any = None  # _magnetoelastic.CouplingCoefficients, or None (material.coupling = 'none')


def coefficients(design, *, with_friction: bool = True, smooth: bool = True) -> Coefficients:
    """The coefficients of one design (scalar leaves) or of a batch (leaves of shape (B,)).

    ``smooth=False``: see ``_friction.friction_coefficients`` (the caller guarantees
    friction.smooth_velocity = 0 in every lane).
    """
    k, ka = stiffness(design)
    mech = design.mechanics
    k_rod, c_rod = rod_element(design)
    a_slider, a_counter = external_accelerations(design)
    return Coefficients(
        k=k, c=damping(design), inv_m_slider=1.0 / mech.slider_mass, inv_m_counter=1.0 / mech.counter_mass,
        k_rod=k_rod, c_rod=c_rod, accel_slider=a_slider, accel_counter=a_counter,
        friction=_friction.friction_coefficients(design, with_friction, smooth),
        magnetic=magnetic_coefficients(design, ka), electric=electric_coefficients(design),
        drive=design.drive, amplifier=design.amplifier, coupling=_magnetoelastic.coupling_coefficients(design))


def magnetic_rates(field, command, p: Coefficients, wall=None):
    """(drive force K_a lambda(H) l_r in N, dH/dt in A/(m s), d(wall)/dt in V or None) at rod field H
    (and the wall's shells, coil.eddy = 'diffusion'), ``command = (I, dI/dt)``.

    One Langevin evaluation serves all: the force needs L(k H), the field's rate L'(k H) (and,
    with an amplifier, L(k H) again for the coil current and the rod flux the wall carries).
    """
    m = p.magnetic
    lv, dlv = langevin_pair(m.k * field)
    i_wall, dwall = (None, None) if p.electric.wall is None else wall_current(field, lv, wall, m, p.electric)
    return (m.force_saturated * lv * lv, field_rate(field, lv, dlv, command, m, p.electric, p.amplifier.mode, i_wall),
            dwall)


def rhs(s: State, command, p: Coefficients) -> State:
    """d(state)/dt for the commanded coil current ``command = (I, dI/dt)`` (eq. 1-12 assembled).

    F_int = K_a lambda(H) l_r - K u - C du/dt (force of the rod assembly on the counter mass),
    m dW/dt = F_int - m g sin(theta), M dV/dt = -F_int - F_mu - F_L - M g sin(theta) (load and
    gravity as the constant accelerations of ``Coefficients``), (F_mu, dz/dt) from the LuGre law,
    dH/dt from the coil's source (``_electrics.field_rate``).

    With material.coupling = 'magnetoelastic' the field state is the effective field H_e, F_int comes
    from ``_magnetoelastic.coupled_rod`` (K_r = E(M) A_r / l_r) and dH_e/dt from
    ``_magnetoelastic.coupled_field_rate``, which needs d2u/dt2 = dW/dt - dV/dt.
    """
    dwall = None
    if p.coupling is None:
        f_drive, dfield, dwall = magnetic_rates(s.field, command, p, wall_of(s))
        f_int = internal_force(f_drive, s.y - s.x, s.w - s.v, p.k, p.c)
    else:
        rod = _magnetoelastic.coupled_rod(s.field, s.y - s.x, s.w - s.v, p.magnetic, p.coupling, p.c, p.c_rod)
        f_int = rod.f_int
    f_mu, dz = _friction.law(s.v, s.z, p.friction)
    dv = (-f_int - f_mu) * p.inv_m_slider + p.accel_slider
    dw = f_int * p.inv_m_counter + p.accel_counter
    if p.coupling is not None:
        dfield = _magnetoelastic.coupled_field_rate(rod, s.w - s.v, dw - dv, command, p.magnetic, p.electric,
                                                    p.amplifier.mode, p.coupling, p.c_rod)[0]
    return make_state(x=s.v, v=dv, y=s.w, w=dw, z=dz, b=jnp.maximum(-s.v, 0.0), field=dfield, wall=dwall)


def field_rate_at(s: State, command, p: Coefficients):
    """d(field)/dt of a state (the batch engine's FSAL after a kink): the uncoupled dH/dt needs only H."""
    if p.coupling is None:
        return magnetic_rates(s.field, command, p, wall_of(s))[1]
    return rhs(s, command, p).field


def rod_field_of(s: State, p: Coefficients):
    """The rod field H (A/m) of a state: the field state itself, or H_e - c sigma M with the coupling."""
    if p.coupling is None:
        return s.field
    return _magnetoelastic.coupled_rod(s.field, s.y - s.x, s.w - s.v, p.magnetic, p.coupling, p.c, p.c_rod).field


def state_electrics(s: State, command, p: Coefficients):
    """(coil current i in A, coil voltage v in V) of a state (``_electrics.electrics``)."""
    if p.coupling is None:
        return electrics(s.field, command, p.magnetic, p.electric, p.amplifier.mode, wall_of(s))
    d = rhs(s, command, p)
    rod = _magnetoelastic.coupled_rod(s.field, s.y - s.x, s.w - s.v, p.magnetic, p.coupling, p.c, p.c_rod)
    return _magnetoelastic.coupled_electrics(rod, s.w - s.v, d.w - d.v, command, p.magnetic, p.electric,
                                             p.amplifier.mode, p.coupling, p.c_rod)


def vector_field(t, s: State, p: Coefficients) -> State:
    """diffrax form ``f(t, y, args)``: ``rhs`` at the commanded current of time t."""
    return rhs(s, drive_command(t, p.drive), p)


def drive_force(s: State, p: Coefficients):
    """K_a lambda(H) l_r (N) of a state (with the coupling K_rod(M) lambda l_r)."""
    if p.coupling is not None:
        rod = _magnetoelastic.coupled_rod(s.field, 0.0, 0.0, p.magnetic, p.coupling, p.c, p.c_rod)
        return rod.f_int
    lv, _ = langevin_pair(p.magnetic.k * s.field)
    return p.magnetic.force_saturated * lv * lv


def rod_force(s: State, p: Coefficients):
    """F_int (N) of a state."""
    if p.coupling is not None:
        return _magnetoelastic.coupled_rod(s.field, s.y - s.x, s.w - s.v, p.magnetic, p.coupling, p.c, p.c_rod).f_int
    return internal_force(drive_force(s, p), s.y - s.x, s.w - s.v, p.k, p.c)


def slider_friction(s: State, p: Coefficients):
    """F_mu (N) of a state: the pipe's force on the slider, against its motion."""
    return _friction.law(s.v, s.z, p.friction)[0]


def rod_tension_demand(s: State, p: Coefficients, f_int=None):
    """How far the rod's compression drops below its static preload (N).

    The rod carries the preload plus the dynamic force K_r (lambda l_r - u) - C_r du/dt
    (parallel; in series, the chain's F_int with K_e and C); it stays in contact with the counter
    mass while minus this force, the demand, stays below the preload. Written through the internal
    force, F_int + (K - K_rod) u + (C - C_rod) du/dt: ``f_int`` is F_int where the caller has it
    already (the batch engine reads it off the counter mass's acceleration, m (dW/dt + g sin
    theta), without another Langevin evaluation), by default ``rod_force``.
    """
    f_int = rod_force(s, p) if f_int is None else f_int
    return -(f_int + (p.k - p.k_rod) * (s.y - s.x) + (p.c - p.c_rod) * (s.w - s.v))


def rest_state(design, p: Coefficients, t=0.0) -> State:
    """Equilibrium at the commanded current of time t: the rod field from the exact solve, the
    counter mass displaced by (K_a lambda l_r - m g sin theta) / K, everything at rest.

    The bristles hold the slider against the load and gravity: sigma0 z = M a_slider + m a_counter
    (= -F_L - (M + m) g sin theta), clipped to the static friction g(0) / sigma0 (0 without
    friction). Where the clip acts, static friction cannot hold the mechanism and it starts to slide
    backward.
    """
    i, _ = drive_command(t + 0.0 * p.k, p.drive)
    field = rod_field(i, design) if p.coupling is None else _magnetoelastic.rest_field(i, design, p)
    zero = jnp.zeros_like(field)
    wall = None
    if p.electric.wall is not None:  # the wall's DC flux distribution (uniform field): psi_j = Phi (r_h^2 - rho_j^2) / D
        w = p.electric.wall
        phi = w.rod_flux * (field + magnetization(field, design.material))
        wall = jnp.moveaxis(w.rest, -1, 0) * phi[None]
    s = make_state(x=zero, v=zero, y=zero, w=zero, z=zero, b=zero, field=field, wall=wall)
    fr = p.friction
    hold = (p.accel_slider / p.inv_m_slider + p.accel_counter / p.inv_m_counter) / fr.s0
    z_max = jnp.where(fr.on, (fr.g_c + fr.g_d) / fr.s0, 0.0)
    y = ((drive_force(s, p) + p.accel_counter / p.inv_m_counter) / p.k if p.coupling is None
         else _magnetoelastic.rest_elongation(field, p))
    return s._replace(y=y, z=jnp.clip(hold, -z_max, z_max) + zero)
