"""material.coupling = 'magnetoelastic': the stress field (Villari), the Delta-E modulus, the coupled
field rate, and the default left bit for bit as it was (docs/model.md, "Magnetomechanical coupling")."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import msidm_jax as mj
from msidm_jax import _dynamics as dy
from msidm_jax import _magnetics as mg
from msidm_jax import _magnetoelastic as me
from msidm_jax._drive import rest_phase
from simhelpers import jitted_simulate, with_params

STATE = dy.State(x=1e-6, v=-2e-4, y=3e-6, w=5e-4, z=2e-8, b=0.0, field=2.1e4)
COMMAND = (jnp.asarray(2.5), 40.0)
# rhs(STATE, COMMAND) and rest_state of the code before the option (commit a942756), as float.hex
GOLDEN = {
    "paper": (["-0x1.a36e2eb1c432dp-13", "-0x1.cc3adcbfe2044p+9", "0x1.0624dd2f1a9fcp-11", "0x1.ef5d6254bcf44p+11",
               "-0x1.1ee5d61272214p-12", "0x1.a36e2eb1c432dp-13", "0x1.49a9f4d1bd0d6p+17"],
              ["0x1.6c4de4ed6204bp-19", "0x1.3293104748eb2p+10"]),
    "zhao2018_lugre": (["-0x1.a36e2eb1c432dp-13", "-0x1.cdc77bb87e6bfp+9", "0x1.0624dd2f1a9fcp-11", "0x1.ef65e7eb25c2ep+11",
                  "-0x1.a7a705a69b29dp-13", "0x1.a36e2eb1c432dp-13", "-0x1.85b27b4df8253p+25"],
                 ["0x1.4c2d4701e13bfp-14", "0x1.1dde19e97f9edp+15"]),
}


def _rest(design, p):
    return dy.rest_state(design, p, rest_phase(design.drive) / design.drive.frequency)


@pytest.mark.parametrize("name", list(GOLDEN))
def test_default_is_bit_for_bit_the_model_before_the_option(name):
    design = mj.preset(name)
    assert design.material.coupling == "none"
    p = dy.coefficients(design)
    assert p.coupling is None
    rates, rest = GOLDEN[name]
    assert [float(x).hex() for x in dy.rhs(STATE, COMMAND, p)] == rates
    s0 = _rest(design, p)
    assert [float(s0.y).hex(), float(s0.field).hex()] == rest


def test_the_option_is_validated_and_listed():
    with pytest.raises(mj.ParameterError, match="material.coupling"):
        mj.set_params(mj.preset(), **{"material.coupling": "villari"})
    from msidm_jax._params import STATIC_OPTIONS

    assert STATIC_OPTIONS["material.coupling"] == ("none", "magnetoelastic")


def _stress_free(design):
    """The coupling on with no stress in the magnetization (f = 0) and a constant modulus (E_s = E_0)."""
    return with_params(design, **{"material.coupling": "magnetoelastic", "material.stress_field_factor": 0.0,
                                  "material.saturated_modulus": design.material.youngs_modulus})


@pytest.mark.parametrize("name", ["paper", "zhao2018_lugre"])
@pytest.mark.parametrize("arrangement", ["parallel", "series"])
def test_stress_free_coupling_reduces_to_the_uncoupled_equations(name, arrangement):
    base = with_params(mj.preset(name), **{"mechanics.spring_arrangement": arrangement})
    p0, p1 = dy.coefficients(base), dy.coefficients(_stress_free(base))
    rng = np.random.default_rng(0)
    for _ in range(5):
        s = dy.State(*(np.asarray(STATE) * rng.uniform(-2, 2, 7)))
        for a, b in zip(dy.rhs(s, COMMAND, p0), dy.rhs(s, COMMAND, p1)):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-30)
        np.testing.assert_allclose(dy.rod_field_of(s, p1), s.field, rtol=0, atol=0)
    for a, b in zip(_rest(base, p0), _rest(_stress_free(base), p1)):
        np.testing.assert_allclose(b, a, rtol=1e-13, atol=1e-20)


def _langevin_np(x):
    return 1.0 / np.tanh(x) - 1.0 / x if abs(x) > 1e-4 else x / 3.0


@pytest.mark.parametrize("sigma", [-15e6, -10e6, -5e6, 0.0, 1e6])
def test_stressed_magnetization_solves_the_implicit_relation(sigma):
    """M = Ms L(k (H + c sigma M)) against scipy's brentq on M itself."""
    mat = mj.preset().material
    ms, k = mat.saturation_magnetization, 3 * mat.initial_susceptibility / mat.saturation_magnetization
    c = float(mg.stress_field_coefficient(mat))
    # (3/2)(sigma/mu0) d/dM [lambda_s (M/Ms)^2] = c sigma M
    assert c == pytest.approx(3 * mat.saturation_magnetostriction / (mg.MU0 * ms**2), rel=1e-15)
    for h in (-2e4, 30.0, 500.0, 5e3, 4e4, 2e5):
        want = brentq(lambda m: m - ms * _langevin_np(k * (h + c * sigma * m)), -ms, ms, xtol=1e-9, rtol=1e-15)
        got = float(mg.stressed_magnetization(jnp.asarray(h), sigma, mat))
        assert got == pytest.approx(want, rel=1e-11, abs=1e-6)


def test_compressive_prestress_lowers_the_low_field_susceptibility():
    """Low field: M = chi (H + c sigma M), so dM/dH = chi / (1 - c sigma chi); compression lowers it, tension raises
    it, and the magnetization's energy is lowest where the magnetostriction works with the load."""
    mat = mj.preset().material
    chi, c, h = mat.initial_susceptibility, float(mg.stress_field_coefficient(mat)), 1.0
    chis = {}
    for sigma in (-10e6, 0.0, 0.5e6):
        chis[sigma] = float(mg.stressed_magnetization(jnp.asarray(h), sigma, mat)) / h
        assert chis[sigma] == pytest.approx(chi / (1 - c * sigma * chi), rel=1e-6)
    assert chis[-10e6] < chis[0.0] < chis[0.5e6]
    assert chis[-10e6] == pytest.approx(17.3, abs=0.1)  # 10 MPa: 110 -> 17.3
    # the gradient through the solve (implicit-function step) against central differences
    g = jax.grad(lambda s: mg.stressed_magnetization(jnp.asarray(5e3), s, mat))(-10e6)
    fd = (mg.stressed_magnetization(jnp.asarray(5e3), -10e6 + 1e3, mat)
          - mg.stressed_magnetization(jnp.asarray(5e3), -10e6 - 1e3, mat)) / 2e3
    assert float(g) == pytest.approx(float(fd), rel=1e-6)
    assert float(g) > 0  # less compression, more magnetization


def test_delta_e_modulus_limits_and_slope():
    e0, es = 26.5e9, 55e9
    m = jnp.linspace(-1.0, 1.0, 201)
    e, de = mg.delta_e_modulus(m, e0, es)
    assert float(e[100]) == pytest.approx(e0, rel=1e-15)
    assert float(e[0]) == pytest.approx(es, rel=1e-15) and float(e[-1]) == pytest.approx(es, rel=1e-15)
    assert np.all(np.diff(np.asarray(e[100:])) > 0) and np.all((e >= e0) & (e <= es))
    np.testing.assert_allclose(1 / e, 1 / es + (1 / e0 - 1 / es) * (1 - m**2), rtol=1e-14)
    np.testing.assert_allclose(de, jax.vmap(jax.grad(lambda x: mg.delta_e_modulus(x, e0, es)[0]))(m), rtol=1e-12)
    np.testing.assert_allclose(mg.delta_e_modulus(m, e0, e0)[0], e0, rtol=1e-15)


def _coupled(name, mode=None):
    design = with_params(mj.preset(name), **{"material.coupling": "magnetoelastic"})
    return design if mode is None else with_params(design, **{"amplifier.mode": mode})


@pytest.mark.parametrize("mode", ["ideal", "current", "voltage"])
def test_the_field_rate_differentiates_the_algebraic_relation(mode):
    """Along the vector field, d/dt of g(H, M) = (1 + a) H + a M is (N / l_r) dI/dt (ideal), and of the flux
    linkage N mu0 A_r (H + M) is v - R i (amplifier): the rate includes dM/dsigma dsigma/dt."""
    design = _coupled("zhao2018_lugre", mode)
    p = dy.coefficients(design)
    mag, el = p.magnetic, p.electric

    def linkage(y):
        s = dy.State(*y)
        h = dy.rod_field_of(s, p)
        m = design.material.saturation_magnetization * mg.langevin(mag.k * s.field)
        return (1 + mag.a) * h + mag.a * m if mode == "ideal" else el.flux_per_field * (h + m)

    rng = np.random.default_rng(1)
    for _ in range(4):
        y = jnp.asarray(np.asarray(STATE) * rng.uniform(0.2, 2.0, 7))
        rate = jnp.stack(list(dy.rhs(dy.State(*y), COMMAND, p)))
        got = jax.jvp(linkage, (y,), (rate,))[1]
        if mode == "ideal":
            want = mag.turns_per_length * COMMAND[1]
        else:
            i, v = dy.state_electrics(dy.State(*y), COMMAND, p)
            want = v - el.resistance * i
            assert float(jnp.abs(got - want)) <= 1e-9 * float(jnp.abs(v) + el.resistance * jnp.abs(i))
            # the same without the stress-rate term would miss: it is not negligible here
        assert float(got) == pytest.approx(float(want), rel=1e-9)


def test_rest_state_is_an_equilibrium_of_the_coupled_field():
    design = with_params(_coupled("zhao2018_lugre"), **{"drive.current_max": 4.0})
    p = dy.coefficients(design)
    s0 = _rest(design, p)
    i = design.drive.current_max
    rod = me.coupled_rod(s0.field, s0.y - s0.x, 0.0, p.magnetic, p.coupling, p.c, p.c_rod)
    g = mg.field_equation(rod.field, p.magnetic.a, p.magnetic.a * rod.m)
    assert float(g) == pytest.approx(float(p.magnetic.turns_per_length * i), rel=1e-13)
    rates = dy.rhs(s0, (jnp.asarray(i), 0.0), p)
    assert abs(float(rates.w)) < 1e-9 and abs(float(rates.field)) < 1e-6
    # 10 MPa of preload: the effective field is well below the rod field
    assert float(rod.sigma) < -9e6 and float(s0.field) < 0.3 * float(rod.field)


@pytest.mark.slow
def test_engine_and_simulate_agree_with_the_coupling():
    d = with_params(_coupled("zhao2018_lugre"), **{"drive.frequency": 120.0, "drive.current_max": 4.0})
    b = mj.simulate_batch(mj.stack_designs([d]), 5, n_transient=2)
    s = jitted_simulate(5, 200, n_transient=2)(d)
    assert int(b.status[0]) == 0 and int(s.status) == 0
    assert float(b.steady_step[0]) == pytest.approx(float(s.steady_step), rel=1e-3)
    assert float(b.staircase_index[0]) == pytest.approx(float(s.staircase_index), rel=2e-2)
    # the coupled ideal-source run holds g(H, M) = N I / l_r: the coil current equals the command
    di = with_params(d, **{"amplifier.mode": "ideal"})
    si = jitted_simulate(5, 200, n_transient=2)(di)
    np.testing.assert_allclose(si.coil_current, si.current, atol=1e-6 * 4.0)


def test_cli_coupling_flag_sets_the_option(monkeypatch, capsys):
    """msidm simulate --coupling magnetoelastic reaches the design (the simulation itself is stubbed)."""
    import msidm_jax._simulate
    from msidm_jax.cli import main

    seen = {}

    def stub(design, *args, **kwargs):
        seen["coupling"] = design.material.coupling
        raise KeyboardInterrupt

    monkeypatch.setattr(msidm_jax._simulate, "simulate", stub)
    main(["simulate", "--preset", "zhao2018_lugre", "--cycles", "2", "--coupling", "magnetoelastic"])
    assert seen == {"coupling": "magnetoelastic"}
    from msidm_jax.cli._common import build_design

    assert build_design("zhao2018_lugre", {}).material.coupling == "none"


def test_engine_forward_derivative_of_the_4A_step_matches_central_differences():
    """The batch engine's jacfwd of the 4 A, 10 Hz step with the coupling on equals central differences
    in log parameters (2 %; measured 0.2 % and 0.7 %). It used to explode (~1e40 by the second cycle):
    the PI controller held the coupled field mode just outside DP5's stability interval (amplification
    R(h lambda) = 1.04 per step), which the solution survives through the controller's feedback but the
    tangent at the stop_gradient-ed steps does not; the engine now keeps h |d(dH_e/dt)/dH_e| <=
    _engine.FIELD_STABILITY (docs/sweeps.md, "Derivatives"). One compiled program: lane 0 gives the
    derivative, lanes 1-4 the differences (+-0.1 in log: the engine's step-size noise stays below
    0.2 % of them; they agree with a tight-tolerance engine's +-0.01 differences to 0.1 %)."""
    names = ("coil.return_permeability", "mechanics.prestress_stiffness")
    base = with_params(_coupled("zhao2018_lugre"), **{"drive.current_max": 4.0, "drive.frequency": 10.0})
    x0 = jnp.log(jnp.asarray([float(mj.get_param(base, n)) for n in names]))
    rel = 0.1
    shifts = jnp.concatenate([jnp.zeros((1, len(names))), rel * jnp.repeat(jnp.eye(len(names)), 2, axis=0)
                              * jnp.tile(jnp.asarray([1.0, -1.0]), len(names))[:, None]])

    def steps(logx):  # the steady step of every lane, lanes at logx + shifts
        lx = logx[None] + shifts
        d = mj.set_params(mj.broadcast_design(base, lx.shape[0]), **{n: jnp.exp(lx[:, j]) for j, n in enumerate(names)})
        return mj.simulate_batch(d, 2, n_transient=1, smooth=False).steady_step

    def with_value(x):
        s = steps(x)
        return s, s

    jac, value = jax.jit(jax.jacfwd(with_value, has_aux=True))(x0)  # one loop: the values are its primal
    value, jac = np.asarray(value), np.asarray(jac)[0]
    fd = (value[1::2] - value[2::2]) / (2 * rel)
    assert np.all(np.isfinite(jac))
    np.testing.assert_allclose(jac, fd, rtol=0.02)
