"""The coil and its amplifier: how the source moves the rod field (docs/model.md, "Coil and amplifier").

The coil current that holds the rod field H follows from the field equation (eq. 1-4 corrected,
``_magnetics.field_equation``): i = g(H) l_r / N. The coil's flux linkage is
psi = N mu0 A_r (H + M(H)). By ``amplifier.mode``:

- ideal: the coil current is the command I, so dH/dt = (N / l_r) dI/dt / g'(H);
- current, voltage: the amplifier's output voltage v (``coil_voltage``) drives the coil,
  dpsi/dt = v - R i, so dH/dt = (v - R i) / (N mu0 A_r (1 + dM/dH)).

With eddy currents (coil.eddy = 'lumped', docs/model.md "Eddy currents") the rod and the tube
wall are a shorted secondary of conductance G (``_magnetics.eddy_conductances``): Ampere reads
N i = l_r g(H) + G dPhi/dt, i.e. the coil current is the magnetizing current i_m = g(H) l_r / N
plus q dpsi/dt, q = G / N^2 (a conductance across the coil's EMF). H stays the only state:
with an amplifier i follows algebraically (``eddy_source``); for the ideal source the field
relaxes, tau_e dH/dt = (N / l_r) (I - i_m), tau_e = q N^2 mu0 A_r (1 + dM/dH) / l_r, with its
rate capped at ``EDDY_RATE_LIMIT`` (``ideal_eddy_rate``).

Every function takes L(k H) and L'(k H) from the caller (``_dynamics`` evaluates them once per
stage for the drive force as well), and works for any leading batch shape.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax.numpy as jnp

from ._magnetics import (MU0, MagneticCoefficients, eddy_conductances, field_equation, langevin_pair, low_field_inductance,
                         wall_ladder, wall_rates)

# The ideal source's eddy relaxation is integrated as it is while its rate g'(H) / tau_e stays below
# this (1/s: 50 us); faster, its rate is held here and the lag keeps its first moment (docs/model.md,
# "Eddy currents", the stiffness). The rod mode is ~8e3 rad/s, so the mechanics is not changed.
EDDY_RATE_LIMIT = 2.0e4


class ElectricCoefficients(NamedTuple):
    """Constants of the coil and its amplifier."""

    resistance: Any      # R, ohm
    flux_per_field: Any  # N mu0 A_r: flux linkage psi = N mu0 A_r (H + M(H)), V s m / A
    gain: Any            # L0 omega_bw: the current loop's proportional gain, V/A
    v_max: Any           # output-voltage limit, V
    eddy: Any = None     # coil.eddy = 'lumped': q = G / N^2, the eddy conductance across the coil's EMF, S; None: no eddy currents
    wall: Any = None     # coil.eddy = 'diffusion': the tube wall's shells (_magnetics.WallLadder); q is then the rod's and the bore's


def electric_coefficients(design) -> ElectricCoefficients:
    """The coil's and the amplifier's constants of a design (the loop is tuned to L0)."""
    amp = design.amplifier
    n = design.coil.turns
    eddy, wall = None, None
    if design.coil.eddy == "lumped":
        eddy = eddy_conductances(design).total / (n * n)
    elif design.coil.eddy == "diffusion":
        wall = wall_ladder(design)
        eddy = (eddy_conductances(design).rod + wall.bore) / (n * n)
    return ElectricCoefficients(
        resistance=design.coil.resistance, flux_per_field=n * MU0 * design.rod.area,
        gain=low_field_inductance(design) * 2.0 * math.pi * amp.bandwidth, v_max=amp.voltage_limit, eddy=eddy,
        wall=wall)


def coil_current(field, lv, m: MagneticCoefficients):
    """i = g(H) l_r / N (A): the coil current that holds the rod field H, L(k H) = ``lv`` given."""
    return field_equation(field, m.a, m.a * m.chi3 / m.k * lv) / m.turns_per_length  # M = (3 chi_m / k) L


def coil_voltage(i, i_command, e: ElectricCoefficients, mode: str):
    """The amplifier's output voltage (V) at coil current i and commanded current ``i_command``.

    current mode: v = R i + G (I_cmd - i), G = L0 omega_bw (the loop is tuned to the low-field
    inductance L0, so its small-signal bandwidth is omega_bw there, higher where the rod
    saturates); voltage mode: v = R I_cmd (the DC current is the command); both clipped to
    [-v_max, v_max].
    """
    if mode == "current":
        v = e.resistance * i + e.gain * (i_command - i)
    else:
        v = e.resistance * i_command
    return jnp.clip(v, -e.v_max, e.v_max)


def eddy_source(i_mag, i_command, e: ElectricCoefficients, mode: str):
    """(coil current i in A, output voltage v in V) of an amplifier with eddy currents.

    The coil current is i = i_m + q (v - R i) (the magnetizing current i_m = g(H) l_r / N plus the
    eddy currents referred to the coil), so i = (i_m + q v) / (1 + q R). Current mode, unclipped:
    v = R i + G_a (I_cmd - i) gives i = (i_m + q G_a I_cmd) / (1 + q G_a); where that v passes the
    limit, v = +-v_max and i the first form (i - q v rises with i and v falls, so the root is unique).
    Voltage mode: v = R I_cmd. With q = 0 both are i_m and today's voltage, to the bit.
    """
    q = e.eddy
    if mode == "current":
        i = (i_mag + q * e.gain * i_command) / (1.0 + q * e.gain)
        v = coil_voltage(i, i_command, e, mode)
        return jnp.where(jnp.abs(v) >= e.v_max, (i_mag + q * v) / (1.0 + q * e.resistance), i), v
    v = coil_voltage(i_mag, i_command, e, mode)
    return (i_mag + q * v) / (1.0 + q * e.resistance), v


def ideal_eddy_rate(i_mag, dlv, command, m: MagneticCoefficients, e: ElectricCoefficients):
    """dH/dt (A/(m s)) of the ideal current source with eddy currents.

    tau_e dH/dt = (N / l_r) (I - i_m), tau_e = q N^2 mu0 A_r (1 + dM/dH) / l_r; its rate g'(H) / tau_e
    is capped at r = EDDY_RATE_LIMIT: with rho = min(1, r tau_e / g'), tau_x = max(tau_e, g' / r),
    dH/dt = (1 - rho) (N / l_r) dI/dt / g' + (N / l_r) (I - i_m) / tau_x: exact where rho = 1; faster
    lags keep their steady value and their first moment, tau_e / g', at a rate r (docs/model.md).
    """
    slope = 1.0 + m.a * (1.0 + m.chi3 * dlv)  # g'(H)
    tau = e.eddy * e.flux_per_field * m.turns_per_length * (1.0 + m.chi3 * dlv)
    rho = jnp.minimum(1.0, EDDY_RATE_LIMIT * tau / slope)
    tau_x = jnp.maximum(tau, slope / EDDY_RATE_LIMIT)
    return m.turns_per_length * ((1.0 - rho) * command[1] / slope + (command[0] - i_mag) / tau_x)


def wall_current(field, lv, wall_state, m: MagneticCoefficients, e: ElectricCoefficients):
    """(the wall's share of the magnetizing current (l_h H_1 - R_tube Phi) / N in A, dpsi/dt of its
    shells in V) at rod field H and the shells' states (coil.eddy = 'diffusion')."""
    w = e.wall
    mmf, dwall = wall_rates(w.rod_flux * (field + m.chi3 / m.k * lv), wall_state, w)  # Phi = mu0 A_r (H + Ms L)
    return mmf * w.inv_turns, dwall


def field_rate(field, lv, dlv, command, m: MagneticCoefficients, e: ElectricCoefficients, mode: str, i_wall=None):
    """dH/dt (A/(m s)) at rod field H under the source ``mode``, ``command = (I, dI/dt)``; ``i_wall``:
    the wall's share of the magnetizing current (coil.eddy = 'diffusion', ``wall_current``)."""
    if mode == "ideal":
        if e.eddy is not None:
            return ideal_eddy_rate(coil_current(field, lv, m), dlv, command, m, e)
        return m.turns_per_length * command[1] / (1.0 + m.a * (1.0 + m.chi3 * dlv))  # g'(H)
    i = coil_current(field, lv, m)
    if i_wall is not None:
        i = i + i_wall
    if e.eddy is not None:
        i, v = eddy_source(i, command[0], e, mode)
    else:
        v = coil_voltage(i, command[0], e, mode)
    return (v - e.resistance * i) / (e.flux_per_field * (1.0 + m.chi3 * dlv))


def electrics(field, command, m: MagneticCoefficients, e: ElectricCoefficients, mode: str, wall_state=None):
    """(coil current i in A, coil voltage v in V) at rod field H and ``command = (I, dI/dt)``
    (``wall_state``: the wall's shells, coil.eddy = 'diffusion').

    v = R i + dpsi/dt, the amplifier's output (for the ideal source, the voltage an amplifier would
    have to supply).
    """
    lv, dlv = langevin_pair(m.k * field)
    i = coil_current(field, lv, m)
    i_wall = None if e.wall is None else wall_current(field, lv, wall_state, m, e)[0]
    if i_wall is not None:
        i = i + i_wall
    dfield = field_rate(field, lv, dlv, command, m, e, mode, i_wall)
    if e.eddy is not None:  # the magnetizing current plus the eddy currents referred to the coil
        i = command[0] + 0.0 * i if mode == "ideal" else eddy_source(i, command[0], e, mode)[0]
    return i, e.resistance * i + e.flux_per_field * (1.0 + m.chi3 * dlv) * dfield
