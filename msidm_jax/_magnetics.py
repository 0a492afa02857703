"""Magnetic field, Langevin magnetization and magnetostriction (paper eq. 1-8, 11).

Chain: coil current I -> rod field H (implicit, eq. 4 corrected) -> magnetization M (eq. 7)
-> free magnetostriction lambda (eq. 6) -> blocked force E A_r lambda (eq. 11 corrected).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

MU0 = 4e-7 * math.pi  # vacuum permeability, H/m

# Below this |x| the Langevin function and its derivative use their Taylor series: the closed
# forms cancel catastrophically near 0. At x = 0.1 the truncation error of both series is
# below 1e-16 relative (next terms ~x^11 / x^10 with coefficients < 1e-5).
_SERIES_X = 0.1


def _langevin_over_x_series(x2):
    """L(x)/x = 1/3 - x^2/45 + 2 x^4/945 - ... at x2 = x^2 (|x| < _SERIES_X)."""
    return 1 / 3 + x2 * (-1 / 45 + x2 * (2 / 945 + x2 * (-1 / 4725 + x2 * (2 / 93555))))


def _dlangevin_series(x2):
    """L'(x) = 1/3 - x^2/15 + 2 x^4/189 - ... at x2 = x^2 (|x| < _SERIES_X)."""
    return 1 / 3 + x2 * (-1 / 15 + x2 * (2 / 189 + x2 * (-1 / 675 + x2 * (2 / 10395))))


@jax.custom_jvp
def langevin(x):
    """L(x) = coth(x) - 1/x, odd, L(0) = 0, L'(0) = 1/3 (eq. 7)."""
    small = jnp.abs(x) < _SERIES_X
    xs = jnp.where(small, 1.0, x)  # keeps the unused branch finite (and its gradient)
    return jnp.where(small, x * _langevin_over_x_series(x * x), 1.0 / jnp.tanh(xs) - 1.0 / xs)


def dlangevin(x):
    """L'(x) = 1/x^2 - 1/sinh^2(x), even, L'(0) = 1/3."""
    small = jnp.abs(x) < _SERIES_X
    xs = jnp.where(small, 1.0, x)
    series = _dlangevin_series(x * x)
    # 1/sinh^2 written through exp(-2|x|) so that it underflows to 0 instead of overflowing.
    e = jnp.exp(-2.0 * jnp.abs(xs))
    inv_sinh2 = 4.0 * e / (1.0 - e) ** 2
    return jnp.where(small, series, 1.0 / (xs * xs) - inv_sinh2)


def langevin_pair(x):
    """(L(x), L'(x)) with one exponential: the equations of motion need both at every stage.

    |x| >= 0.1: e = exp(-2|x|), coth|x| = (1 + e)/(1 - e), L = sign(x) coth|x| - 1/x,
    L' = 1/x^2 - 4e/(1 - e)^2; below, the Taylor series of ``langevin`` and ``dlangevin``.
    """
    small = jnp.abs(x) < _SERIES_X
    xs = jnp.where(small, 1.0, x)
    x2 = x * x
    ser = x * _langevin_over_x_series(x2)
    dser = _dlangevin_series(x2)
    e = jnp.exp(-2.0 * jnp.abs(xs))
    inv = 1.0 / xs
    r = 1.0 / (1.0 - e)
    coth = jnp.sign(xs) * (1.0 + e) * r
    return (jnp.where(small, ser, coth - inv),
            jnp.where(small, dser, inv * inv - 4.0 * e * r * r))


@langevin.defjvp
def _langevin_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return langevin(x), dlangevin(x) * dx


def magnetization(h, material):
    """Anhysteretic magnetization M(H) = Ms L(k H), k = 3 chi_m / Ms (eq. 7)."""
    ms = material.saturation_magnetization
    k = 3.0 * material.initial_susceptibility / ms
    return ms * langevin(k * h)


def relative_permeability(h, material):
    """mu_r = B / (mu0 H) = 1 + M(H)/H (eq. 8 corrected: the printed form drops Ms).

    At H = 0 the limit 1 + chi_m is returned, with finite gradient.
    """
    ms = material.saturation_magnetization
    chi = material.initial_susceptibility
    k = 3.0 * chi / ms
    x = k * h
    small = jnp.abs(x) < _SERIES_X
    xs = jnp.where(small, 1.0, x)
    # M/H = Ms k L(x)/x = 3 chi L(x)/x, with L(x)/x from its series near 0.
    l_over_x = jnp.where(small, _langevin_over_x_series(x * x), langevin(xs) / xs)
    return 1.0 + 3.0 * chi * l_over_x


class ReturnReluctances(NamedTuple):
    """The outer magnetic circuit's reluctances (A/Wb) in series, from the housing's geometry."""

    tube: Any   # the steel tube's wall, axial flux over housing.length
    caps: Any   # the two end caps, radial flux from the rod's radius to the bore (both caps)
    gaps: Any   # the two air gaps over the rod's end faces (both ends)

    @property
    def total(self):
        return self.tube + self.caps + self.gaps


def return_reluctances(design) -> ReturnReluctances:
    """The housing as the coil's return path (coil.return_path = 'geometry'; docs/model.md).

    tube: l_h / (mu0 mu_s pi (r_h^2 - r_b^2)); each cap, an annular disc of the cap's thickness t_c
    carrying the flux radially from the rod's radius r_r to the bore r_b: ln(r_b / r_r) / (2 pi mu0
    mu_s t_c); each gap g over the rod's end face: g / (mu0 A_r). r_r = sqrt(A_r / pi), r_b = D_b / 2,
    r_h = D_h / 2, mu_s = housing.permeability, g = housing.gap. Saturation of the steel is ignored.
    """
    h = design.housing
    mu_s = MU0 * h.permeability
    r_rod = jnp.sqrt(design.rod.area / math.pi)
    r_b, r_h = 0.5 * h.inner_diameter, 0.5 * h.outer_diameter
    tube = h.length / (mu_s * math.pi * (r_h * r_h - r_b * r_b))
    cap = jnp.log(r_b / r_rod) / (2.0 * math.pi * mu_s * h.end_cap_thickness)
    gap = h.gap / (MU0 * design.rod.area)
    return ReturnReluctances(tube=tube, caps=2.0 * cap, gaps=2.0 * gap)


class EddyConductances(NamedTuple):
    """The eddy-current paths as shorted secondaries of the coil: the eddy MMF is G dPhi/dt (G in S = A s/Wb)."""

    rod: Any   # the rod, sigma_r l_r / (8 pi)
    wall: Any  # the body's tube wall, sigma_s l_h w / (2 pi)

    @property
    def total(self):
        return self.rod + self.wall


def eddy_conductances(design) -> EddyConductances:
    """G of the rod and of the tube wall (coil.eddy = 'lumped'; docs/model.md, "Eddy currents").

    Each conductor is cut into azimuthal rings; a ring at radius r links the flux f(r) Phi and
    carries sigma f(r) dPhi/dt / (2 pi r) per unit area. With the flux spread uniformly over each
    cross-section (the low-frequency limit), the rings' dissipation is G (dPhi/dt)^2 with
    G = sigma l / (2 pi) * integral of f(r)^2 / r dr: rod (f = r^2 / r_r^2) sigma_r l_r / (8 pi);
    tube wall (the return flux crossed so far, f = (r_h^2 - r^2) / (r_h^2 - r_b^2))
    sigma_s l_h w / (2 pi), w = (r_h^4 ln(r_h / r_b) - r_h^2 D + (r_h^4 - r_b^4) / 4) / D^2,
    D = r_h^2 - r_b^2. The end caps are left out.
    """
    h = design.housing
    r_b, r_h = 0.5 * h.inner_diameter, 0.5 * h.outer_diameter
    d = r_h * r_h - r_b * r_b
    r4 = r_h ** 4
    w = (r4 * jnp.log(r_h / r_b) - r_h * r_h * d + 0.25 * (r4 - r_b ** 4)) / (d * d)
    return EddyConductances(rod=design.material.conductivity * design.rod.length / (8.0 * math.pi),
                            wall=h.conductivity * h.length * w / (2.0 * math.pi))


WALL_SHELLS = 12          # shells of the tube wall with coil.eddy = 'diffusion'
WALL_RATE_LIMIT = 2.0e4   # 1/s: the bore shell is no thinner than sqrt(2 / (r mu_s sigma_s)), its own rate <= r


class WallLadder(NamedTuple):
    """The tube wall as WALL_SHELLS shells (coil.eddy = 'diffusion'; docs/model.md, "The wall as
    flux-diffusion states"). Design axes first, the shell axis last."""

    inv_permeance: Any  # (..., K) 1/(mu_s A_j), A/(m Wb): H_j = (psi_{j-1} - psi_j) / (mu_s A_j)
    rate: Any           # (..., K-1) 2 pi / (sigma_s ln(c_{j+1} / c_j)), ohm m: dpsi_j/dt = rate_j (H_j - H_{j+1})
    rest: Any           # (..., K-1) psi_j / Phi at DC: (r_h^2 - rho_j^2) / (r_h^2 - r_b^2)
    length: Any         # l_h, m
    tube: Any           # the tube's DC reluctance l_h / (mu_s pi (r_h^2 - r_b^2)), A/Wb (in the static return path)
    bore: Any           # sigma_s l_h ln(c_1 / r_b) / (2 pi), S: the bore's half shell, a conductance beside the rod's
    rod_flux: Any       # mu0 A_r, Wb m / A: Phi = mu0 A_r (H + M)
    inv_turns: Any      # 1 / N


def wall_ladder(design) -> WallLadder:
    """The shells of the tube wall (coil.eddy = 'diffusion').

    Boundaries rho_j = r_b + d (j / K)^p, j = 0..K (d = r_h - r_b): graded towards the bore, where the
    flux crowds, with p = log(d / t_1) / log(K) in [1, 3] so that the bore shell is t_1 =
    sqrt(2 / (WALL_RATE_LIMIT mu_s sigma_s)) thick (0.18 mm for the paper's steel; its own rate
    then ~WALL_RATE_LIMIT). Shell j carries the axial flux psi_{j-1} - psi_j (psi_j: the return flux
    outside rho_j, psi_0 = Phi, psi_K = 0) at a uniform field H_j; the eddy current between the
    shell centres c_j and c_{j+1} steps the field, H_j - H_{j+1} = sigma_s ln(c_{j+1} / c_j)
    dpsi_j/dt / (2 pi).
    """
    h = design.housing
    r_b, r_h = 0.5 * h.inner_diameter, 0.5 * h.outer_diameter
    d = r_h - r_b
    mu, sigma = MU0 * h.permeability, h.conductivity
    k = WALL_SHELLS
    thin = jnp.sqrt(2.0 / (WALL_RATE_LIMIT * mu * sigma))
    p = jnp.clip(jnp.log(d / thin) / math.log(k), 1.0, 3.0)
    ex = lambda a: jnp.expand_dims(a, -1)  # noqa: E731  (design axes, then the shell axis)
    rho = ex(r_b) + ex(d) * (jnp.arange(k + 1) / k) ** ex(p)
    area = math.pi * (rho[..., 1:] ** 2 - rho[..., :-1] ** 2)
    c = 0.5 * (rho[..., 1:] + rho[..., :-1])
    dd = r_h * r_h - r_b * r_b
    return WallLadder(
        inv_permeance=1.0 / (ex(mu) * area), rate=2.0 * math.pi / (ex(sigma) * jnp.log(c[..., 1:] / c[..., :-1])),
        rest=(ex(r_h) ** 2 - rho[..., 1:-1] ** 2) / ex(dd), length=h.length, tube=h.length / (mu * math.pi * dd),
        bore=sigma * h.length * jnp.log(c[..., 0] / r_b) / (2.0 * math.pi), rod_flux=MU0 * design.rod.area,
        inv_turns=1.0 / design.coil.turns)


def wall_rates(phi, psi, w: WallLadder):
    """(the wall's excess MMF l_h H_1 - R_tube Phi in A, dpsi/dt in V) at rod flux ``phi`` and shell
    states ``psi`` (shell axis first, then the batch axes: (K-1, ...)). The excess is 0 at DC, where
    the wall's field is uniform and its reluctance is the static return path's tube."""
    def shells(a):  # (..., K) -> (K, ..., 1, ...): the shell axis first, broadcast over any trailing axes of phi
        a = jnp.moveaxis(a, -1, 0)
        return a.reshape(a.shape + (1,) * (jnp.ndim(phi) - a.ndim + 1))

    full = jnp.concatenate([phi[None], psi, jnp.zeros_like(phi)[None]])
    hs = (full[:-1] - full[1:]) * shells(w.inv_permeance)
    return w.length * hs[0] - w.tube * phi, shells(w.rate) * (hs[:-1] - hs[1:])


def wall_eddy_impedance(design, omega):
    """Z(jw) (A/Wb, complex; numpy, not traced): the MMF the body's tube wall takes per unit flux
    Phi e^{jwt} returning through it, from the exact radial diffusion in the linear steel
    (docs/model.md, "Eddy currents": the wall's diffusion).

    Rings at radius r link the return flux outside r, psi(r) (psi(r_b) = Phi, psi(r_h) = 0), carry
    J = sigma dpsi/dt / (2 pi r) and step the axial field by dH/dr = -J; with B = mu_s H this is
    r d/dr((1/r) dpsi/dr) = k^2 psi, k^2 = j w mu_s sigma_s, so psi = r (a I1(kr) + b K1(kr)) and
    Z = l_h H(r_b) / Phi. Limits (tests/test_eddy.py): Z(0) = the tube's reluctance
    l_h / (mu_s pi D); Z = Z(0) + jw G_wall + O(w^2) (the lumped wall: its first moment); at high w
    the surface impedance l_h k / (2 pi r_b mu_s). Scaled Bessel functions keep it finite at any w.
    """
    from scipy.special import ive, kve

    h = design.housing
    r_b, r_h = 0.5 * float(h.inner_diameter), 0.5 * float(h.outer_diameter)
    mu, sigma, length = MU0 * float(h.permeability), float(h.conductivity), float(h.length)
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    dc = length / (mu * math.pi * (r_h * r_h - r_b * r_b))
    k = np.sqrt(1j * w * mu * sigma)
    zb, zh = k * r_b, k * r_h
    # I(z) = ive(z) e^{Re z}, K(z) = kve(z) e^{-z}: both terms divided by I1(zh) K0(zb)'s growth
    rho = np.exp((zb - zh) + (zb - zh).real)
    num = ive(0, zb) * kve(1, zh) * rho + ive(1, zh) * kve(0, zb)
    den = ive(1, zb) * kve(1, zh) * rho - ive(1, zh) * kve(1, zb)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = -(length * k / (2.0 * math.pi * r_b * mu)) * num / den
    z = np.where(w * mu * sigma * (r_h - r_b) ** 2 < 1e-8, dc, z)  # w -> 0: the 0/0 of the Bessel form
    return z if np.ndim(omega) else z[0]


def wall_eddy_spectrum(design, flux, period):
    """(omega in rad/s, the rod flux's one-sided spectrum Phi(jw), the wall's excess impedance
    Z(jw) - Z(0) in A/Wb) of one period of a periodic rod flux (``flux``: uniform samples without
    the closing point, Wb): MMF_e = (Z(jw) - Z(0)) Phi is the diffusing wall's eddy MMF."""
    flux = np.asarray(flux, dtype=float)
    if flux.ndim != 1 or flux.size < 4 or not np.all(np.isfinite(flux)):
        raise ValueError(f"flux: one period of finite samples (at least 4) expected, got shape {flux.shape}")
    if not period > 0.0:
        raise ValueError(f"period = {period!r} s must be > 0")
    phi = np.fft.rfft(flux)
    w = 2.0 * math.pi * np.arange(len(phi)) / period
    z = wall_eddy_impedance(design, w)
    return w, phi, z - z[0]


def wall_share(design, flux, period):
    """The lumped wall's equivalent share s (1) for a periodic rod flux: the eddy energy the
    diffusing wall dissipates per period over the lumped wall's, <MMF_e dPhi/dt> / (G_wall
    <(dPhi/dt)^2>), MMF_e = (Z(jw) - Z(0)) Phi by FFT (``wall_eddy_spectrum``). ``flux``: one period
    of Phi (Wb), uniform samples without the closing point. With housing.conductivity scaled by s,
    the lumped model's wall dissipates as much per period as the diffusing wall (docs/model.md)."""
    g = float(eddy_conductances(design).wall)
    if not g > 0.0:
        raise ValueError(f"housing.conductivity = {float(design.housing.conductivity)!r}: the wall's share needs "
                         "a conducting wall (> 0 S/m)")
    w, phi, z = wall_eddy_spectrum(design, flux, period)
    # Parseval over the one-sided spectrum: <a b> ~ sum of weight Re(A conj B), every term twice but the
    # Nyquist one (the DC term carries no rate)
    weight = np.full(len(phi), 2.0)
    if np.size(flux) % 2 == 0:
        weight[-1] = 1.0
    rate = 1j * w * phi
    loss = np.sum(weight * np.real(z * phi * np.conj(rate)))
    lumped = g * np.sum(weight * np.abs(rate) ** 2)
    return float(loss / lumped)


def eddy_time_constant(h, design):
    """tau_r(H) = mu0 (1 + dM/dH) sigma_r r_r^2 / 8 (s): the rod's own eddy lag at field H (its
    conductance times its differential permeance, G_rod mu0 (1 + dM/dH) A_r / l_r)."""
    mat = design.material
    k = 3.0 * mat.initial_susceptibility / mat.saturation_magnetization
    return MU0 * (1.0 + 3.0 * mat.initial_susceptibility * dlangevin(k * h)) * mat.conductivity * design.rod.area / (8.0 * math.pi)


def return_reluctance(design):
    """R_m (A/Wb): the reluctance of the coil's flux path outside the rod.

    ``effective``: l_r / (mu0 mu_m A_m) (coil.return_permeability, coil.field_area); ``geometry``:
    the sum of ``return_reluctances``.
    """
    if design.coil.return_path == "geometry":
        return return_reluctances(design).total
    return design.rod.length / (MU0 * design.coil.return_permeability * design.coil.field_area)


def equivalent_return_permeability(design):
    """mu_m that gives the return path's reluctance on coil.field_area: l_r / (mu0 R_m A_m)
    (in mode ``effective`` coil.return_permeability itself)."""
    if design.coil.return_path == "geometry":
        return design.rod.length / (MU0 * return_reluctance(design) * design.coil.field_area)
    return design.coil.return_permeability


def area_ratio(design):
    """a = A_r / (mu_m A_m): the rod's flux, B_r A_r, spread over the outer path of permeability mu_m.

    In general a = mu0 A_r R_m / l_r (Ampere: N I = H_r l_r + Phi R_m, Phi = B_r A_r), with R_m
    ``return_reluctance``; for coil.return_path = 'effective' that is A_r / (mu_m A_m), written so
    (bit for bit today's value).
    """
    if design.coil.return_path == "geometry":
        return MU0 * design.rod.area * return_reluctance(design) / design.rod.length
    return design.rod.area / (design.coil.return_permeability * design.coil.field_area)


def low_field_inductance(design):
    """L0 = N^2 mu0 A_r (1 + chi_m) / (l_r (1 + a (1 + chi_m))): the coil's inductance at H = 0 (H).

    The flux linkage psi = N mu0 A_r (H + M(H)) and the field equation g(H) = N I / l_r give the
    differential inductance dpsi/dI = N mu0 A_r (1 + dM/dH) (N / l_r) / g'(H); at H = 0,
    dM/dH = chi_m.
    """
    chi = design.material.initial_susceptibility
    n = design.coil.turns
    return n * n * MU0 * design.rod.area * (1.0 + chi) / (design.rod.length * (1.0 + area_ratio(design) * (1.0 + chi)))


def field_equation(h, a, am):
    """g(H) = H (1 + a) + a M(H): the coil's drive N I / l_r that holds the rod field H (eq. 1-4
    corrected), a = ``area_ratio``, given am = a M(H).

    Ampere (eq. 2, l_m = l_r): H_m + H_r = N I / l_r. Flux continuity B_m A_m = B_r A_r with
    B_m = mu0 mu_m H_m and B_r = mu0 (H_r + M) gives H_m = a (H_r + M), a = Ar / (mu_m Am).
    Equivalent to H_r = N I / (l_r (1 + mu_r a)), the corrected eq. 4 (mu_m = 1 in the paper).
    Each caller forms a M from what it holds (``field_residual``: a times ``magnetization``; the
    coil current of the equations of motion, ``_electrics.coil_current``: a (3 chi_m / k) L(k H)
    from the coefficients), in the operation order its results were fixed with.
    """
    return h * (1.0 + a) + am


def field_residual(h, current, design):
    """r(H) = g(H) - N I / l_r, zero at the rod field (``field_equation``)."""
    a = area_ratio(design)
    drive = design.coil.turns * current / design.rod.length
    return field_equation(h, a, a * magnetization(h, design.material)) - drive


def _residual_slope(h, design):
    """g'(H) = 1 + a (1 + dM/dH) (the equations of motion write it so, ``_electrics.field_rate``)."""
    mat = design.material
    a = area_ratio(design)
    k = 3.0 * mat.initial_susceptibility / mat.saturation_magnetization
    return (1.0 + a) + a * mat.saturation_magnetization * k * dlangevin(k * h)


class MagneticCoefficients(NamedTuple):
    """Constants of the rod's magnetic chain (eq. 1-8, 11 corrected), for the equations of motion."""

    k: Any                  # Langevin factor 3 chi_m / Ms, m/A (argument x = k H)
    a: Any                  # area ratio A_r / (mu_m A_m)
    chi3: Any               # 3 chi_m: dM/dH = 3 chi_m L'(k H)
    turns_per_length: Any   # N / l_r, 1/m
    force_saturated: Any    # K_a l_r lambda_s: drive force at M = Ms, N


def magnetic_coefficients(design, k_drive) -> MagneticCoefficients:
    """The magnetic constants of a design; ``k_drive`` = K_a, the stiffness that carries the drive."""
    mat = design.material
    chi = mat.initial_susceptibility
    return MagneticCoefficients(
        k=3.0 * chi / mat.saturation_magnetization, a=area_ratio(design), chi3=3.0 * chi,
        turns_per_length=design.coil.turns / design.rod.length,
        force_saturated=k_drive * design.rod.length * mat.saturation_magnetostriction)


NEWTON_ITERATIONS = 8


def rod_field(current, design):
    """Rod field H_r (A/m) for a coil current (A): root of ``field_residual`` (eq. 4 corrected).

    r(H) is odd, increasing and concave for H > 0, so Newton started below the root converges
    monotonically and quadratically. The start is the larger of two lower bounds, the low-field
    solution N I / (l_r (1 + (1 + chi_m) Ar/Am)) and the saturated one (N I / l_r - Ms Ar/Am) /
    (1 + Ar/Am); 8 iterations reach
    machine precision over the whole Langevin curve (tested). The derivative is taken by the
    implicit-function theorem: the iterations run under stop_gradient and one final Newton step
    H = H* - r(H*, p) / r_H(H*) carries dH/dp = -r_p / r_H exactly (r(H*) = 0 at the root).
    """
    a = area_ratio(design)
    chi = design.material.initial_susceptibility
    drive = design.coil.turns * current / design.rod.length
    # Both bounds lie below the root (M <= chi_m H and M <= Ms); the larger one is closer.
    mag = jnp.abs(drive)
    ms = design.material.saturation_magnetization
    h0 = jnp.sign(drive) * jnp.maximum(mag / (1.0 + a * (1.0 + chi)), (mag - a * ms) / (1.0 + a))
    cur_c, design_c = jax.lax.stop_gradient((current, design))

    def newton(_, h):
        return h - field_residual(h, cur_c, design_c) / _residual_slope(h, design_c)

    h_star = jax.lax.stop_gradient(jax.lax.fori_loop(0, NEWTON_ITERATIONS, newton, jax.lax.stop_gradient(h0)))
    slope = jax.lax.stop_gradient(_residual_slope(h_star, design_c))
    return h_star - field_residual(h_star, current, design) / slope


def magnetostriction(m, material):
    """Free strain lambda = lambda_s (M/Ms)^2 (eq. 6; lambda_s is the strain at M = Ms)."""
    return material.saturation_magnetostriction * (m / material.saturation_magnetization) ** 2


def free_strain(current, design):
    """Magnetostrictive free strain of the rod for a coil current: I -> H -> M -> lambda."""
    h = rod_field(current, design)
    return magnetostriction(magnetization(h, design.material), design.material)


def blocked_force(current, design):
    """Blocked force of the rod F_r = E A_r lambda = K_r lambda l_r (eq. 11 corrected)."""
    return design.material.youngs_modulus * design.rod.area * free_strain(current, design)


# --- Magnetomechanical coupling (material.coupling = 'magnetoelastic'; docs/model.md) ---------


def stress_field_coefficient(material):
    """c = 2 f lambda_s / (mu0 Ms^2) (1/Pa), so that H_sigma = c sigma M (``stress_field``)."""
    ms = material.saturation_magnetization
    return 2.0 * material.stress_field_factor * material.saturation_magnetostriction / (MU0 * ms * ms)


def stress_field(sigma, m, c):
    """H_sigma = f (sigma / mu0) dlambda/dM = c sigma M (A/m), dlambda/dM = 2 lambda_s M / Ms^2 from eq. 6
    (Sablik & Jiles 1993 with f = 3/2); sigma the rod's axial stress, tension positive, c from
    ``stress_field_coefficient``. Compression (sigma < 0) lowers the effective field H + H_sigma."""
    return c * sigma * m


def delta_e_modulus(m_ratio, e_demag, e_sat):
    """(E, dE/d(M/Ms)): the rod's modulus at magnetization M (Delta-E effect).

    Compliance linear in the unrotated fraction 1 - (M/Ms)^2: 1/E = 1/E_s + (1/E_0 - 1/E_s)(1 - (M/Ms)^2),
    i.e. E = E_s / (1 + (E_s/E_0 - 1)(1 - (M/Ms)^2)); E_0 at M = 0, E_s at M = Ms.
    """
    r = e_sat / e_demag - 1.0
    e = e_sat / (1.0 + r * (1.0 - m_ratio * m_ratio))
    return e, 2.0 * r * m_ratio * e * e / e_sat


BISECTIONS = 80


def solve_increasing(residual, lo, hi, args):
    """Root of an increasing elementwise ``residual(h, args)`` bracketed by [lo, hi] (r(lo) <= 0 <= r(hi)).

    Bisection under stop_gradient (BISECTIONS halvings: below float64's spacing of any bracket up to
    1e12 A/m), then one Newton step h* - r(h*, args) / r_h(h*) with r_h held constant: the value stays
    h*, the derivative is the implicit-function theorem's -r_p / r_h (as ``rod_field``).
    """
    args_c = jax.lax.stop_gradient(args)

    def halve(_, bounds):
        a, b = bounds
        mid = 0.5 * (a + b)
        below = residual(mid, args_c) < 0.0
        return jnp.where(below, mid, a), jnp.where(below, b, mid)

    a, b = jax.lax.fori_loop(0, BISECTIONS, halve, jax.lax.stop_gradient((lo, hi)))
    h_star = jax.lax.stop_gradient(0.5 * (a + b))
    slope = jax.lax.stop_gradient(jax.jvp(lambda h: residual(h, args_c), (h_star,), (jnp.ones_like(h_star),))[1])
    return h_star - residual(h_star, args) / slope


def stressed_magnetization(h, sigma, material):
    """M(H, sigma) (A/m) at a given axial stress: M = Ms L(k H_e), H_e = H + c sigma M, solved for H_e.

    r(H_e) = H_e - c sigma Ms L(k H_e) - H; |M| <= Ms puts the root in [H - |c sigma| Ms, H + |c sigma| Ms].
    """
    c = stress_field_coefficient(material)
    half = jnp.abs(c * sigma) * material.saturation_magnetization

    def residual(he, args):
        h_, s_, mat = args
        return he - stress_field(s_, magnetization(he, mat), stress_field_coefficient(mat)) - h_

    he = solve_increasing(residual, h - half, h + half, (h, sigma, material))
    return magnetization(he, material)
