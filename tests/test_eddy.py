"""Eddy currents in the rod and the body's tube wall (coil.eddy = 'lumped'; docs/model.md, "Eddy
currents"): the conductances against hand formulas, the field step into a conducting cylinder
against the exact diffusion series, the thin wall against the plate, the default and zero
conductivity unchanged, the ideal source's rate cap, and (slow) the zhao2018 steps and both drivers."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import jn_zeros

import msidm_jax as mj
from msidm_jax import _dynamics, _electrics
from msidm_jax._magnetics import WALL_SHELLS, langevin_pair

from simhelpers import jitted_simulate, stack_designs, with_params

MU0 = 4e-7 * math.pi
LUMPED = {"coil.eddy": "lumped"}
INSULATING = {"material.conductivity": 0.0, "housing.conductivity": 0.0}


def test_option_is_validated_and_off_by_default():
    """Off in a bare design and in zhao2018_lugre; on (the wall's diffusion, with the current amplifier)
    in the shipped default zhao2018, the option set that predicts the held-out observations best."""
    assert mj.Design().coil.eddy == "none"
    assert mj.preset("zhao2018_lugre").coil.eddy == "none"
    shipped = mj.preset("zhao2018")
    assert (shipped.coil.eddy, shipped.amplifier.mode) == ("diffusion", "current")
    with pytest.raises(mj.ParameterError, match="coil.eddy"):
        with_params(mj.Design(), **{"coil.eddy": "distributed"})
    assert _dynamics.coefficients(mj.Design()).electric.eddy is None
    with pytest.raises(mj.ParameterError, match="material.coupling = 'magnetoelastic' with coil.eddy = 'lumped'"):
        with_params(mj.Design(), **{"coil.eddy": "lumped", "material.coupling": "magnetoelastic"})


def test_conductances_against_hand_formulas():
    """Rod sigma l / (8 pi); tube wall sigma l_h / (2 pi) integral of f^2 / r, f = (r_h^2 - r^2) / (r_h^2 - r_b^2),
    by quadrature on the paper's body (Phi 40 / Phi 17 x 100 mm)."""
    d = with_params(mj.Design(), **LUMPED)
    g = mj.eddy_conductances(d)
    assert float(g.rod) == pytest.approx((1 / 6e-7) * 0.080 / (8 * math.pi), rel=1e-12)
    r = np.linspace(0.0085, 0.020, 200001)
    f = (0.020 ** 2 - r ** 2) / (0.020 ** 2 - 0.0085 ** 2)
    w = np.trapezoid(f * f / r, r)
    assert float(g.wall) == pytest.approx((1 / 1.6e-7) * 0.100 * w / (2 * math.pi), rel=1e-8)
    # referred to the coil: 146 ohm (rod) and 18.8 ohm (wall) across the coil's EMF
    assert 880.0 ** 2 / float(g.rod) == pytest.approx(146.0, rel=1e-3)
    assert 880.0 ** 2 / float(g.wall) == pytest.approx(18.79, rel=1e-3)
    # the rod's own lag at low field: mu0 (1 + chi_m) sigma r^2 / 8 = 0.465 ms; saturated (H = 36 kA/m) 10 us
    assert float(mj.eddy_time_constant(0.0, d)) == pytest.approx(MU0 * 111 * (1 / 6e-7) * 50.24e-6 / math.pi / 8, rel=1e-12)
    assert float(mj.eddy_time_constant(36e3, d)) == pytest.approx(9.9e-6, rel=0.02)


def test_thin_wall_is_the_plate():
    """A wall of thickness d << r: G = sigma l d / (6 pi r), and its own lag G / R_tube = mu sigma d^2 / 3,
    the first moment of the flux entering a plate of thickness d from one face (the mean of the
    series 1 - sum 8 / ((2n+1)^2 pi^2) exp(-(2n+1)^2 pi^2 t / (4 mu sigma d^2)) integrates to 1/3)."""
    r_b, t = 0.050, 0.5e-3
    d = with_params(mj.Design(), **LUMPED, **{"housing.inner_diameter": 2 * r_b, "housing.outer_diameter": 2 * (r_b + t)})
    sigma, mu = float(d.housing.conductivity), MU0 * float(d.housing.permeability)
    g = float(mj.eddy_conductances(d).wall)
    assert g == pytest.approx(sigma * 0.100 * t / (6 * math.pi * r_b), rel=0.01)
    r_tube = float(mj.return_reluctances(d).tube)
    n = 2 * np.arange(20000) + 1
    moment = np.sum(8 / (n * n * math.pi ** 2) * 4 / (n * n * math.pi ** 2))  # in units of mu sigma d^2
    assert moment == pytest.approx(1 / 3, rel=1e-6)
    assert g / r_tube == pytest.approx(moment * mu * sigma * t * t, rel=0.01)


def test_wall_diffusion_limits():
    """The tube wall's exact radial diffusion (wall_eddy_impedance): at w = 0 the tube's reluctance; at
    low frequency Z(0) + jw G_wall (so the lumped G_wall is the diffusion's first moment, derived here
    independently of its ring construction); at high frequency the surface impedance
    l k / (2 pi r_b mu) of a skin; and a thin wall is the plate, l k coth(k d) / (2 pi r_b mu)."""
    d = with_params(mj.preset("zhao2018_lugre"), **LUMPED)
    h = d.housing
    r_b, mu, sigma, length = 0.5 * float(h.inner_diameter), MU0 * float(h.permeability), float(h.conductivity), float(h.length)
    z0 = mj.wall_eddy_impedance(d, 0.0)
    assert z0 == pytest.approx(float(mj.return_reluctances(d).tube), rel=1e-12)
    g = float(mj.eddy_conductances(d).wall)
    tau = g / z0.real  # 0.21 s: the wall's own first moment
    for w in (1e-4 / tau, 1e-3 / tau):
        assert (mj.wall_eddy_impedance(d, w) - z0) / (1j * w * g) == pytest.approx(1.0, abs=3 * w * tau)
    for w in (1e6, 1e8):
        k = np.sqrt(1j * w * mu * sigma)
        assert mj.wall_eddy_impedance(d, w) == pytest.approx(length * k / (2 * math.pi * r_b * mu), rel=2e-3)
    r_b, t = 0.050, 0.5e-3
    thin = with_params(d, **{"housing.inner_diameter": 2 * r_b, "housing.outer_diameter": 2 * (r_b + t)})
    w = np.array([10.0, 1e3, 1e4, 1e5])
    k = np.sqrt(1j * w * mu * sigma)
    plate = length * k / np.tanh(k * t) / (2 * math.pi * r_b * mu)
    np.testing.assert_allclose(mj.wall_eddy_impedance(thin, w), plate, rtol=6e-3)


def test_wall_share_of_a_sinusoid():
    """wall_share of a sinusoidal flux at w is Im(Z(jw) - Z(0)) / (w G_wall): the diffusing wall's loss over
    the lumped wall's; 1 at low frequency, and for two harmonics the rate-weighted mean of the two."""
    d = with_params(mj.preset("zhao2018_lugre"), **LUMPED)
    g, z0 = float(mj.eddy_conductances(d).wall), mj.wall_eddy_impedance(d, 0.0)
    t = np.arange(4096) / 4096
    for period in (1e3, 0.1, 1e-3):
        w = 2 * math.pi / period
        expect = (mj.wall_eddy_impedance(d, w) - z0).imag / (w * g)
        assert mj.wall_share(d, 1e-4 * np.sin(2 * math.pi * t) + 3e-5, period) == pytest.approx(expect, rel=1e-9)
    assert mj.wall_share(d, np.sin(2 * math.pi * t), 1e3) == pytest.approx(1.0, abs=1e-3)
    period = 0.1
    w1, w3 = 2 * math.pi / period, 6 * math.pi / period
    s1, s3 = ((mj.wall_eddy_impedance(d, w) - z0).imag / (w * g) for w in (w1, w3))
    a1, a3 = 1.0, 0.5  # rate amplitudes w a: weights (w1 a1)^2 and (w3 a3)^2
    flux = a1 * np.sin(2 * math.pi * t) + a3 * np.cos(6 * math.pi * t)
    e1, e3 = (w1 * a1) ** 2, (w3 * a3) ** 2
    assert mj.wall_share(d, flux, period) == pytest.approx((s1 * e1 + s3 * e3) / (e1 + e3), rel=1e-9)
    with pytest.raises(ValueError, match="housing.conductivity = 0.0"):
        mj.wall_share(with_params(d, **{"housing.conductivity": 0.0}), flux, period)
    with pytest.raises(ValueError, match="period = -0.1"):
        mj.wall_share(d, flux, -0.1)


def test_wall_eddy_spectrum_gives_the_eddy_mmf_of_a_sinusoid():
    """MMF_e(t) from wall_eddy_spectrum (inverse FFT of (Z(jw) - Z(0)) Phi) for Phi = a sin(w t) + c is
    a |dZ| sin(w t + arg dZ), dZ = Z(jw) - Z(0): no MMF from the constant flux."""
    d = with_params(mj.preset("zhao2018_lugre"), **LUMPED)
    n, period, a = 1024, 0.01, 1e-4
    t = np.arange(n) * period / n
    w, spec, z = mj.wall_eddy_spectrum(d, a * np.sin(2 * math.pi * t / period) + 3e-5, period)
    assert w[1] == pytest.approx(2 * math.pi / period) and z[0] == 0.0 and len(w) == n // 2 + 1
    dz = mj.wall_eddy_impedance(d, w[1]) - mj.wall_eddy_impedance(d, 0.0)
    mmf = np.fft.irfft(z * spec, n=n)
    np.testing.assert_allclose(mmf, a * abs(dz) * np.sin(w[1] * t + np.angle(dz)), rtol=0, atol=1e-9 * a * abs(dz))
    with pytest.raises(ValueError, match="at least 4"):
        mj.wall_eddy_spectrum(d, [1.0, 2.0], period)


def _ladder_impedance(design, w):
    """Z(jw) of the wall's shells (coil.eddy = 'diffusion') as the model integrates them: _magnetics.wall_rates
    linearised (it is linear in the rod flux and the shells' fluxes), plus the static tube reluctance it is
    the excess over and the bore's half shell, a conductance across the EMF (in q)."""
    from msidm_jax._magnetics import wall_ladder, wall_rates

    lad = wall_ladder(design)
    k = lad.rate.shape[-1]
    jac = jax.jacfwd(lambda phi, psi: wall_rates(phi, psi, lad), argnums=(0, 1))(jnp.float64(0.0), jnp.zeros(k))
    (d_mmf_phi, d_mmf_psi), (d_psi_phi, d_psi_psi) = (np.asarray(a) for a in jac[0]), (np.asarray(a) for a in jac[1])
    out = []
    for wi in np.atleast_1d(w):
        psi = np.linalg.solve(1j * wi * np.eye(k) - d_psi_psi, d_psi_phi)
        out.append(float(lad.tube) + d_mmf_phi + d_mmf_psi @ psi + 1j * wi * float(lad.bore))
    return np.array(out)


def test_wall_shells_against_the_exact_diffusion():
    """coil.eddy = 'diffusion': the wall's WALL_SHELLS shells against its exact radial diffusion
    (wall_eddy_impedance), over steel permeabilities 100-1000: the tube's reluctance at DC, the eddy part
    Z - Z(0) within 2.5 % up to 10 Hz, 9 % at the current fall's 455 Hz and 14 % at 1 kHz (an overestimate:
    the bore shell is 0.18 mm at mu_s = 400, set by the engine's step, not by accuracy); the lumped wall,
    one mode, is 15x too strong at 455 Hz. At rest the shells carry the DC distribution: no excess MMF."""
    from msidm_jax._magnetics import wall_ladder, wall_rates

    for mu in (100.0, 400.0, 1000.0):
        d = with_params(mj.preset("zhao2018_lugre"), **{"coil.eddy": "diffusion", "housing.permeability": mu})
        z0 = mj.wall_eddy_impedance(d, 0.0)
        assert _ladder_impedance(d, 0.0)[0] == pytest.approx(z0, rel=1e-9)
        f = np.array([0.1, 1.0, 10.0, 455.0, 1000.0])
        exact = mj.wall_eddy_impedance(d, 2 * math.pi * f) - z0
        ratio = np.abs((_ladder_impedance(d, 2 * math.pi * f) - z0) / exact)
        assert np.all(ratio[:3] < 1.025) and ratio[3] < 1.09 and ratio[4] < 1.14, (mu, ratio)
        assert np.all(ratio > 0.99), (mu, ratio)
        lad = wall_ladder(d)
        phi = 3e-5
        mmf, dpsi = wall_rates(jnp.float64(phi), lad.rest * phi, lad)
        h_wall = float(lad.tube) * phi / float(lad.length)  # the uniform field at DC
        assert abs(float(mmf)) < 1e-9 * float(lad.tube) * phi
        assert np.all(np.abs(np.asarray(dpsi)) < 1e-9 * np.asarray(lad.rate) * h_wall)
    d = with_params(mj.preset("zhao2018_lugre"), **LUMPED)
    w = 2 * math.pi * 455.0
    lumped = 1j * w * float(mj.eddy_conductances(d).wall)
    assert abs(lumped) > 10 * abs(mj.wall_eddy_impedance(d, w) - mj.wall_eddy_impedance(d, 0.0))


def test_diffusion_option_needs_an_amplifier_and_keeps_the_default():
    with pytest.raises(mj.ParameterError, match="coil.eddy = 'diffusion' with amplifier.mode = 'ideal'"):
        with_params(mj.preset("paper"), **{"coil.eddy": "diffusion"})
    with pytest.raises(mj.ParameterError, match="housing.conductivity = 0 S/m with coil.eddy = 'diffusion'"):
        with_params(mj.preset("zhao2018_lugre"), **{"coil.eddy": "diffusion", "housing.conductivity": 0.0})
    d = with_params(mj.preset("zhao2018_lugre"), **{"coil.eddy": "diffusion"})
    p = _dynamics.coefficients(d)
    s = _dynamics.rest_state(d, p)
    assert s.wall.shape == (WALL_SHELLS - 1,)
    plain = _dynamics.rest_state(mj.preset("zhao2018_lugre"), _dynamics.coefficients(mj.preset("zhao2018_lugre")))
    assert type(plain) is _dynamics.State and len(plain) == 7  # the default state keeps its seven fields
    assert _dynamics.unstack_state(_dynamics.stack_state(s)).wall.shape == s.wall.shape
    with pytest.raises(ValueError, match="engine_inputs: coil.eddy = 'diffusion'"):
        mj.engine_inputs(mj.broadcast_design(d, 1), 2)


def _field_step(design, current, t_end):
    """H(t) of the ideal source stepped from 0 to ``current`` at t = 0 (dI/dt = 0 after the step)."""
    p = _dynamics.coefficients(design)
    m, e = p.magnetic, p.electric
    rate = jax.jit(lambda h: _dynamics.magnetic_rates(h, (current, 0.0), p)[1])
    sol = solve_ivp(lambda t, h: [float(rate(h[0]))], (0.0, t_end), [0.0], method="DOP853", rtol=1e-11,
                    atol=1e-14, dense_output=True)
    return sol, float(m.turns_per_length) * current / float(1.0 + m.a * (1.0 + m.chi3 / 3.0)), e


def test_field_step_into_the_rod_against_the_diffusion_series():
    """Linear regime (1 mA, H << Ms / (3 chi)), no return-path reluctance (mu_m = 1e6), no wall: the
    exact mean field of a cylinder whose surface field steps is 1 - sum 4 / j_n^2 exp(-j_n^2 t / tau0),
    tau0 = mu sigma r^2. The lumped model gives 1 - exp(-8 t / tau0): the same first moment (tau0 / 8,
    since sum 4 / j_n^4 = 1/8), the largest error 0.151 at t = 0.021 tau0 (the series rises as sqrt(t)).
    A single exponential at the first mode's rate j_1^2 / tau0 would miss the moment by 38 % and
    err by 0.20."""
    d = with_params(mj.Design(), **LUMPED, **{"housing.conductivity": 0.0, "coil.return_permeability": 1e6})
    tau0 = MU0 * 111.0 * float(d.material.conductivity) * float(d.rod.area) / math.pi
    sol, h_inf, _ = _field_step(d, 1e-3, 2.0 * tau0)
    x = np.linspace(0.0, 2.0, 4001)[1:]
    got = sol.sol(x * tau0)[0] / h_inf
    np.testing.assert_allclose(got, 1.0 - np.exp(-8.0 * x), atol=2e-4)  # the lumped first mode, as designed
    j = jn_zeros(0, 3000)
    exact = 1.0 - np.sum(4.0 / j[:, None] ** 2 * np.exp(-j[:, None] ** 2 * x[None, :]), axis=0)
    err = np.abs(got - exact)
    assert 0.14 < err.max() < 0.155
    assert x[np.argmax(err)] == pytest.approx(0.021, abs=0.002)
    assert np.trapezoid(1.0 - got, x) == pytest.approx(np.trapezoid(1.0 - exact, x), rel=2e-3)  # tau0 / 8
    assert err[x > 0.5].max() < 0.025


def test_zero_conductivity_is_the_default_to_the_bit():
    """With an amplifier (current, voltage) the option's field rate at zero conductivity is today's, bit for
    bit, clipped or not; for the ideal source the capped relaxation adds (N / l_r)(I - i_m) / tau_x, zero
    on the trajectory (the start is the exact field solve)."""
    base = mj.preset("zhao2018_lugre")
    h = jnp.linspace(-4e4, 4e4, 41)
    for mode, tol in (("current", 0.0), ("voltage", 0.0), ("ideal", 1e-9)):
        for vmax in (80.6, 5.0):  # unclipped and clipped
            d0 = with_params(base, **{"amplifier.mode": mode, "amplifier.voltage_limit": vmax})
            d1 = with_params(d0, **LUMPED, **INSULATING)
            p0, p1 = _dynamics.coefficients(d0), _dynamics.coefficients(d1)
            for i_cmd, di in ((2.0, 40.0), (4.0, -4e4), (0.4, 4.0)):
                i0 = mj.rod_field(i_cmd, d0)  # on the field equation: the ideal source's residual is zero
                r0 = _dynamics.magnetic_rates(h, (i_cmd, di), p0)[1]
                r1 = _dynamics.magnetic_rates(h, (i_cmd, di), p1)[1]
                if tol == 0.0:
                    assert np.array_equal(np.asarray(r0), np.asarray(r1)), (mode, vmax, i_cmd)
                    c0 = _electrics.electrics(h, (i_cmd, di), p0.magnetic, p0.electric, mode)
                    c1 = _electrics.electrics(h, (i_cmd, di), p1.magnetic, p1.electric, mode)
                    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(c0, c1))
                else:
                    a0 = _dynamics.magnetic_rates(i0, (i_cmd, di), p0)[1]
                    a1 = _dynamics.magnetic_rates(i0, (i_cmd, di), p1)[1]
                    assert float(a1) == pytest.approx(float(a0), rel=tol, abs=1e-6 * abs(float(a0)))


def test_ideal_source_rate_is_capped_and_keeps_the_steady_lag():
    """Saturated rod (tau_e / g' = 10 us, rate 1e5 /s): the field's relaxation rate -d(dH/dt)/dH is
    capped at EDDY_RATE_LIMIT, and under a constant dI/dt the field still lags by the exact tau_e dH/dt."""
    d = with_params(mj.preset("zhao2018_lugre"), **LUMPED, **{"amplifier.mode": "ideal", "housing.conductivity": 0.0})
    p = _dynamics.coefficients(d)
    m, e = p.magnetic, p.electric
    i_cmd, di = 4.0, 40.0
    h = mj.rod_field(i_cmd, d)
    dlv = langevin_pair(m.k * h)[1]
    slope = 1.0 + m.a * (1.0 + m.chi3 * dlv)
    tau = e.eddy * e.flux_per_field * m.turns_per_length * (1.0 + m.chi3 * dlv)
    assert float(slope / tau) > 5 * _electrics.EDDY_RATE_LIMIT  # the physical rate is faster than the cap
    rate = lambda hh: _dynamics.magnetic_rates(hh, (i_cmd, di), p)[1]  # noqa: E731
    assert -float(jax.grad(rate)(h)) == pytest.approx(_electrics.EDDY_RATE_LIMIT, rel=1e-3)
    # steady lag: g(H) = N I / l_r - tau_e dH/dt with dH/dt = (N / l_r) dI/dt / g'
    h_qs = m.turns_per_length * di / slope
    lagged = h - tau * h_qs / slope  # to first order in the lag
    assert float(rate(lagged)) == pytest.approx(float(h_qs), rel=1e-3)
    # slow (low field): exact, rho = 1
    d_low = with_params(d, **{"amplifier.mode": "ideal"})
    p_low = _dynamics.coefficients(d_low)
    h0 = 10.0
    rate0 = float(_dynamics.magnetic_rates(h0, (0.0, 0.0), p_low)[1])
    tau0 = float(mj.eddy_time_constant(h0, d_low))
    assert rate0 == pytest.approx(-h0 * float(1.0 + m.a * (1.0 + m.chi3 / 3.0)) / tau0, rel=1e-3)


def test_amplifier_sees_a_conductance_across_the_coil():
    """Current mode, unclipped: the coil current i = i_m + q (v - R i) with v = R i + G_a (I - i)."""
    d = with_params(mj.preset("zhao2018_lugre"), **LUMPED)
    e = _dynamics.coefficients(d).electric
    i, v = _electrics.eddy_source(1.0, 1.5, e, "current")
    assert float(v) == pytest.approx(float(e.resistance * i + e.gain * (1.5 - i)), rel=1e-12)
    assert float(i) == pytest.approx(1.0 + float(e.eddy) * float(v - e.resistance * i), rel=1e-12)
    i, v = _electrics.eddy_source(1.0, 20.0, e, "current")  # clipped at the voltage limit
    assert float(v) == pytest.approx(float(e.v_max))
    assert float(i) == pytest.approx(1.0 + float(e.eddy) * float(v - e.resistance * i), rel=1e-12)


CASES = ((10.0, 0.4), (10.0, 4.0), (120.0, 4.0))


@pytest.mark.slow
def test_zhao2018_steps_and_engine_steps_per_cycle():
    """The option's effect on the zhao2018 steps and on the engine's steps per cycle (printed with -s;
    docs/model.md, "Eddy currents" has the table). Asserted: the eddy lag does not make the engine
    step at its microsecond scale (fewer steps per cycle with it: it slows the current loop), and it
    shrinks the 10 Hz 0.4 A step."""
    n = 6
    rows = {}
    for name, extra in (("none", {}), ("rod", {**LUMPED, "housing.conductivity": 0.0}), ("lumped", LUMPED),
                        ("diffusion", {"coil.eddy": "diffusion"})):
        ds = [with_params(mj.preset("zhao2018_lugre"), **extra, **{"drive.frequency": f, "drive.current_max": i})
              for f, i in CASES]
        r = mj.simulate_batch(stack_designs(ds), n, n_transient=1, lanes=3)
        rows[name] = r
        for (f, i), st, k, si, s in zip(CASES, np.asarray(r.steady_step), np.asarray(r.num_steps),
                                        np.asarray(r.staircase_index), np.asarray(r.status)):
            print(f"{name:7s} {f:4.0f} Hz {i:3.1f} A  step {st * 1e6:8.4f} um  steps/cycle {k / n:7.1f}  "
                  f"staircase {si:.3f}  status {s}")
    assert np.all(np.asarray(rows["lumped"].num_steps) <= np.asarray(rows["none"].num_steps))
    assert np.all(np.asarray(rows["rod"].num_steps) <= np.asarray(rows["none"].num_steps))
    assert np.all(np.asarray(rows["diffusion"].num_steps) <= np.asarray(rows["none"].num_steps))
    assert float(rows["lumped"].steady_step[0]) < 0.5 * float(rows["none"].steady_step[0])
    # the diffusing wall is weaker than the lumped one at the fall (its skin): the 0.4 A step lies between
    assert (float(rows["lumped"].steady_step[0]) < float(rows["diffusion"].steady_step[0])
            < float(rows["rod"].steady_step[0]))


@pytest.mark.slow
def test_both_drivers_agree_with_the_option():
    """simulate (diffrax) and simulate_batch (engine) on the option (lumped, and the wall's shells):
    zhao2018 (current mode), 10 Hz 4 A: steady steps within max(1 %, 10 nm). (The ideal source's capped rate lives in the one rhs both
    drivers call; it is checked against its own limits by test_ideal_source_rate_is_capped_and_keeps_the_steady_lag.)"""
    designs = [with_params(mj.preset("zhao2018_lugre"), **eddy, **{"drive.current_max": 4.0})
               for eddy in (LUMPED, {"coil.eddy": "diffusion"})]
    n = 4
    for d in designs:  # the amplifier's mode is static: one batch each
        batch = mj.simulate_batch(stack_designs([d]), n, n_transient=1, lanes=1)
        sim = jitted_simulate(n, 1)(d)
        assert int(sim.status) in (0, 3) and int(batch.status[0]) == int(sim.status)
        a, b = float(sim.steady_step), float(batch.steady_step[0])
        print(d.amplifier.mode, a * 1e6, b * 1e6)
        assert abs(a - b) <= max(0.01 * abs(a), 10e-9)


def test_cli_summary_reports_the_option(capsys):
    """msidm simulate's coil summary: coil.eddy, and with 'lumped' the conductances and the rod's lag."""
    from msidm_jax.cli._common import build_design
    from msidm_jax.cli.simulate import coil_and_masses, print_coil_and_masses

    d = build_design("zhao2018_lugre", {}, eddy="lumped")
    assert d.coil.eddy == "lumped"
    extra = coil_and_masses(d)
    assert extra["coil"]["eddy"] == "lumped"
    assert extra["coil"]["eddy_conductance_S"]["rod"] == pytest.approx(5305.2, rel=1e-4)
    assert extra["coil"]["eddy_rod_time_constant_s"] == pytest.approx(4.647e-4, rel=1e-3)
    print_coil_and_masses(extra)
    assert "eddy currents     lumped: G rod 5.31e+03 + wall 4.12e+04 S (across the coil 16.6 ohm)" in capsys.readouterr().out
    assert coil_and_masses(build_design("zhao2018_lugre", {}))["coil"]["eddy"] == "none"
    extra = coil_and_masses(build_design("zhao2018_lugre", {}, eddy="diffusion"))
    assert extra["coil"]["eddy"] == "diffusion" and extra["coil"]["eddy_wall_shells"] == WALL_SHELLS
    print_coil_and_masses(extra)
    assert "eddy currents     diffusion: G rod 5.31e+03 S (lumped), the wall's flux diffusing through 12 shells" in \
        capsys.readouterr().out


def test_cli_simulate_flag(monkeypatch):
    """msidm simulate --eddy lumped reaches the design (the simulation itself is stubbed; the option's
    runs are checked above, its coil summary by test_cli_summary_reports_the_option)."""
    import msidm_jax._simulate
    from msidm_jax.cli import main

    seen = {}

    def stub(design, *args, **kwargs):
        seen["eddy"] = design.coil.eddy
        raise KeyboardInterrupt

    monkeypatch.setattr(msidm_jax._simulate, "simulate", stub)
    assert main(["simulate", "--cycles", "2", "--samples-per-cycle", "20", "--eddy", "lumped"]) == 130
    assert seen == {"eddy": "lumped"}


@pytest.mark.slow  # ~30 s: two tight engine compiles with the wall's states
def test_gradient_through_the_wall_states_matches_central_differences():
    """Forward mode through the engine on the shipped default (zhao2018, the wall's diffusion shells):
    d step / d log of the steel's permeability and conductivity, the wall's own parameters, against
    central differences of the same engine (tight tolerances, so the differences are clean)."""
    d = mj.preset("zhao2018")
    tight = mj.EngineSettings(rtol=1e-9, atol_position=1e-14, atol_velocity=1e-10, atol_flux=1e-16)
    names = ("housing.permeability", "housing.conductivity")
    x0 = np.log([float(d.housing.permeability), float(d.housing.conductivity)])

    @jax.jit
    def step(x):
        design = mj.broadcast_design(mj.set_params(d, **dict(zip(names, jnp.exp(x)))), 1)
        return mj.simulate_batch(design, 3, n_transient=1, smooth=False, settings=tight).steady_step[0]

    g = np.asarray(jax.jit(jax.jacfwd(step))(jnp.asarray(x0)))
    for j in range(2):
        e = np.zeros(2)
        e[j] = 1e-3
        fd = (float(step(jnp.asarray(x0 + e))) - float(step(jnp.asarray(x0 - e)))) / 2e-3
        print(names[j], g[j], fd)
        assert abs(fd) > 1e-10 and g[j] == pytest.approx(fd, rel=1e-2), (names[j], g[j], fd)
