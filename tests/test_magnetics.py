"""Magnetics chain: Langevin function, magnetization, permeability, implicit rod field, strain, force.

References are independent of the package: mpmath at 60 digits for the Langevin function and a
bracketing root solve (scipy brentq on an mpmath residual) for the rod field.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax import _magnetics

from simhelpers import drive_field, independent_rod_field, mp_langevin

mp.mp.dps = 60  # low precision mpmath cancels catastrophically in coth(x) - 1/x near 0

DESIGN = mj.Design()
MAT = DESIGN.material


def mp_dlangevin(x):
    x = mp.mpf(x)
    return 1 / x**2 - 1 / mp.sinh(x) ** 2


XS = np.concatenate([np.logspace(-6, 3, 301), [0.0999999, 0.1, 0.1000001, 1e-6, 1e3]])


def test_langevin_matches_mpmath_positive():
    got = np.asarray(jax.vmap(mj.langevin)(jnp.asarray(XS)))
    ref = np.array([float(mp_langevin(x)) for x in XS])
    rel = np.abs(got - ref) / np.abs(ref)
    assert rel.max() < 1e-12, (XS[rel.argmax()], rel.max())


def test_langevin_is_odd_and_zero_at_zero():
    x = jnp.asarray(XS)
    pos = np.asarray(jax.vmap(mj.langevin)(x))
    neg = np.asarray(jax.vmap(mj.langevin)(-x))
    np.testing.assert_array_equal(neg, -pos)
    ref = np.array([float(mp_langevin(-xx)) for xx in XS])
    assert np.max(np.abs(neg - ref) / np.abs(ref)) < 1e-12
    assert float(mj.langevin(0.0)) == 0.0


def test_langevin_derivative_matches_mpmath():
    x = jnp.asarray(np.concatenate([XS, -XS]))
    got = np.asarray(jax.vmap(jax.grad(mj.langevin))(x))
    ref = np.array([float(mp_dlangevin(xx)) for xx in np.asarray(x)])
    rel = np.abs(got - ref) / np.abs(ref)
    # at x = 1e3 L' = 1e-6 (sinh term underflows): still relative 1e-12
    assert rel.max() < 1e-12, (np.asarray(x)[rel.argmax()], rel.max())


def test_langevin_gradient_at_zero_is_one_third():
    g = jax.grad(mj.langevin)(0.0)
    assert np.isfinite(g) and abs(float(g) - 1 / 3) < 1e-15
    g2 = jax.grad(jax.grad(mj.langevin))(0.0)  # odd function: L''(0) = 0, and finite
    assert np.isfinite(g2) and abs(float(g2)) < 1e-15


def test_magnetization_limits():
    chi, ms = MAT.initial_susceptibility, MAT.saturation_magnetization
    k = 3 * chi / ms
    # small field: M = chi H (1 - (kH)^2/15 + ...)
    for h in [1e-6, 1e-3, 1.0]:
        m = float(mj.magnetization(h, MAT))
        assert abs(m / (chi * h) - 1) <= (k * h) ** 2 / 15 * 1.01 + 1e-15
    # large field: M -> Ms with Ms - M = Ms (1/(kH) - ...) (coth -> 1 exponentially)
    for h in [1e5, 1e6, 1e8]:
        m = float(mj.magnetization(h, MAT))
        assert m < ms
        assert abs((ms - m) / (ms / (k * h)) - 1) < 1e-9
    assert float(mj.magnetization(-1e6, MAT)) == -float(mj.magnetization(1e6, MAT))


def test_magnetization_gradient_at_zero_is_chi():
    g = jax.grad(mj.magnetization)(0.0, MAT)
    assert np.isfinite(g)
    assert abs(float(g) - MAT.initial_susceptibility) < 1e-12 * MAT.initial_susceptibility


def test_relative_permeability():
    chi = MAT.initial_susceptibility
    mu0 = mj.relative_permeability(0.0, MAT)
    assert abs(float(mu0) - (1 + chi)) < 1e-12 * chi
    g = jax.grad(mj.relative_permeability)(0.0, MAT)
    assert np.isfinite(g) and abs(float(g)) < 1e-12  # even in H: zero slope at H = 0
    # away from zero it is 1 + M/H (eq. 8 corrected), on both sides of the series switch
    k = 3 * chi / MAT.saturation_magnetization
    for x in [1e-4, 0.0999, 0.1001, 1.0, 30.0, -2.0]:
        h = x / k
        ref = 1 + float(MAT.saturation_magnetization * mp_langevin(x) / h)
        assert abs(float(mj.relative_permeability(h, MAT)) - ref) < 1e-12 * ref
        # gradient: d(1 + Ms L(kH)/H)/dH = Ms (k H L'(kH) - L(kH)) / H^2, evaluated in mpmath
        ms = MAT.saturation_magnetization
        # (in exact arithmetic on the float k and h: k h L'(kh) - L(kh) cancels like (kh)^2)
        xm = mp.mpf(k) * mp.mpf(h)
        dref = float(ms * (xm * mp_dlangevin(xm) - mp_langevin(xm)) / mp.mpf(h) ** 2)
        ad = float(jax.grad(mj.relative_permeability)(h, MAT))
        assert abs(ad - dref) <= 1e-9 * abs(dref), (x, ad, dref)


# ---------------------------------------------------------------- rod field (implicit solve)

CURRENTS = np.concatenate([[0.0], np.logspace(-6, 4, 121)])


def test_rod_field_residual_machine_precision():
    """|r(H)| relative to N I / l_r at rounding level, for I = 0 .. 1e4 A and negative I.

    The bound 1e-13 (450 ulp) is the evaluation noise of r itself: r adds a M ~ N I / l_r, and
    the Langevin closed form just above its series switch (x = 0.1) carries a relative rounding
    error ~ 3 eps / x^2 ~ 7e-14 from coth(x) - 1/x. Newton cannot do better than that noise; the
    residual is also evaluated in mpmath (exact arithmetic) at the returned H.
    """
    a = DESIGN.rod.area / DESIGN.coil.field_area
    ms, chi = MAT.saturation_magnetization, MAT.initial_susceptibility
    k = 3 * chi / ms
    for sign in (1.0, -1.0):
        i = jnp.asarray(sign * CURRENTS)
        h = jax.vmap(mj.rod_field, in_axes=(0, None))(i, DESIGN)
        res = jax.vmap(_magnetics.field_residual, in_axes=(0, 0, None))(h, i, DESIGN)
        scale = np.abs(np.asarray(drive_field(i, DESIGN)))
        res = np.abs(np.asarray(res))
        assert res[0] == 0.0 and float(h[0]) == 0.0  # I = 0 -> H = 0 exactly
        assert np.all(res[1:] <= 1e-13 * scale[1:]), (res / np.maximum(scale, 1e-300)).max()
        for hh, ii, sc in zip(np.asarray(h)[1:], np.asarray(i)[1:], scale[1:]):
            exact = mp.mpf(hh) * (1 + a) + a * ms * mp_langevin(k * hh) - drive_field(mp.mpf(ii), DESIGN)
            assert abs(float(exact)) <= 1e-13 * sc, (ii, float(exact) / sc)


def test_rod_field_matches_independent_solve():
    for i in [1e-3, 0.4, 4.0, 30.0, 1e3]:
        ref = independent_rod_field(i, DESIGN)
        got = float(mj.rod_field(i, DESIGN))
        assert abs(got - ref) < 1e-12 * ref, (i, got, ref)
    # the rod field is below the drive field and the flux-path relation holds: H (1 + mu_r a) = N I / l_r
    a = DESIGN.rod.area / DESIGN.coil.field_area
    h = float(mj.rod_field(4.0, DESIGN))
    mur = float(mj.relative_permeability(h, MAT))
    assert abs(h * (1 + mur * a) / drive_field(4.0, DESIGN) - 1) < 1e-13


def test_rod_field_is_odd_in_current():
    i = jnp.asarray(CURRENTS)
    hp = np.asarray(jax.vmap(mj.rod_field, in_axes=(0, None))(i, DESIGN))
    hn = np.asarray(jax.vmap(mj.rod_field, in_axes=(0, None))(-i, DESIGN))
    np.testing.assert_allclose(hn, -hp, rtol=1e-15, atol=0)
    assert np.all(np.diff(hp) > 0)  # increasing in current


def test_rod_field_current_gradient_is_implicit_function_value():
    """dH/dI = -r_I / r_H = (N / l_r) / ((1 + a) + a dM/dH), with dM/dH from mpmath."""
    a = DESIGN.rod.area / DESIGN.coil.field_area
    ms, chi = MAT.saturation_magnetization, MAT.initial_susceptibility
    k = 3 * chi / ms
    for i in [0.0, 1e-3, 0.4, 4.0, -4.0, 100.0, 1e4]:
        h = float(mj.rod_field(i, DESIGN))
        dmdh = chi if h == 0 else float(ms * k * mp_dlangevin(k * h))
        ref = (DESIGN.coil.turns / DESIGN.rod.length) / ((1 + a) + a * dmdh)
        got = float(jax.grad(mj.rod_field)(i, DESIGN))
        assert abs(got - ref) < 1e-12 * ref, (i, got, ref)


GRAD_PARAMS = [
    "coil.turns", "rod.area", "coil.field_area", "rod.length", "coil.return_permeability",
    "material.saturation_magnetization", "material.initial_susceptibility",
]


def _replace(design, name, value):
    group, field = name.split(".")
    return dataclasses.replace(design, **{group: dataclasses.replace(getattr(design, group), **{field: value})})


@pytest.mark.parametrize("current", [0.4, 4.0, 50.0])
def test_rod_field_parameter_gradients_vs_finite_differences(current):
    names = ["current"] + GRAD_PARAMS

    def field(p, name):
        if name == "current":
            return mj.rod_field(p, DESIGN)
        return mj.rod_field(current, _replace(DESIGN, name, p))

    for name in names:
        p0 = current if name == "current" else float(mj.get_param(DESIGN, name))
        if name == "coil.return_permeability":
            p0 = 1.5  # the default 1 is the lower bound of its range: differentiate inside it
        ad = float(jax.grad(field)(p0, name))
        dp = 1e-5 * p0
        fd = (float(field(p0 + dp, name)) - float(field(p0 - dp, name))) / (2 * dp)
        assert np.isfinite(ad)
        assert abs(ad - fd) <= 1e-6 * abs(fd), (name, ad, fd)


def test_free_strain_and_blocked_force():
    lam_s, ms, e = MAT.saturation_magnetostriction, MAT.saturation_magnetization, MAT.youngs_modulus
    for i in [0.0, 0.4, 4.0, -4.0]:
        h = independent_rod_field(abs(i), DESIGN)
        m = float(ms * mp_langevin(3 * MAT.initial_susceptibility / ms * h)) if h else 0.0
        lam = lam_s * (m / ms) ** 2  # eq. 6 with lambda_s the strain at M = Ms
        assert abs(float(mj.free_strain(i, DESIGN)) - lam) <= 1e-12 * lam
        assert abs(float(mj.blocked_force(i, DESIGN)) - e * DESIGN.rod.area * lam) <= 1e-12 * e * DESIGN.rod.area * lam
    # saturation: the free strain tends to lambda_s, never above
    big = float(mj.free_strain(1e6, DESIGN))
    assert big <= lam_s and abs(big / lam_s - 1) < 1e-3
