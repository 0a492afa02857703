"""The coil winding and the mass budget (msidm_jax/_winding.py; docs/model.md, "Coil winding and mass budget")."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax import _winding as W
from msidm_jax import ParameterError

from simhelpers import short_run

PAPER = mj.preset("paper")


def geometry(design=PAPER, **values):
    return mj.set_params(design, **{"winding.mode": "geometry", **values})


# ------------------------------------------------------------------ turns, wire, resistance

def test_turns_that_fit_the_paper_window_by_hand():
    # Window: rod r = 4 mm (50.24 mm^2) + 1 mm frame -> r_i = 4.9990 mm; bore 17 mm - 0.1 mm clearance
    # -> r_o = 8.4 mm; length 80 - 2 x 2 = 76 mm. Wire 0.544 mm overall: a_o = 0.232428 mm^2.
    r_i = math.sqrt(50.24 / math.pi) + 1.0
    n_hand = 0.80 * (8.4 - r_i) * 76.0 / (math.pi / 4 * 0.544**2)
    assert n_hand == pytest.approx(889.66, abs=0.01)
    assert float(W.turns_that_fit(PAPER, whole=False)) == pytest.approx(n_hand, rel=1e-12)
    assert float(W.turns_that_fit(PAPER)) == 889.0  # whole turns (floor)
    # The paper's 880 turns fit its (assumed) housing: 98.9 % of the window, coil Phi 16.73 mm < bore 17 mm.
    rep = W.coil_report(PAPER)
    assert float(rep.turns_fit) >= 880 and 0.98 < float(rep.window_used) <= 1.0
    assert float(rep.outer_diameter) == pytest.approx(2 * (r_i + 880 * math.pi / 4 * 0.544**2 / (0.8 * 76)) * 1e-3,
                                                      rel=1e-12)
    assert float(rep.outer_diameter) + 2 * 0.1e-3 <= 17e-3


def test_packing_limit_matches_an_explicit_orthocyclic_layout():
    """At the hexagonal packing pi/sqrt(12), N_fit equals the count of a real orthocyclic layout
    (layers sqrt(3)/2 d_o apart, alternately n and n - 1 turns) to within its edge losses."""
    d = geometry(**{"winding.packing": W.HEXAGONAL_PACKING, "winding.wire_diameter": 0.2e-3,
                    "winding.insulation_build": 0.026e-3, "housing.inner_diameter": 30e-3})
    win = W.window(d)
    d_o = 0.226e-3
    per_layer = math.floor(float(win.length) / d_o)
    layers = 1 + math.floor((float(win.r_outer - win.r_inner) - d_o) / (math.sqrt(3) / 2 * d_o))
    counted = sum(per_layer - (k % 2) for k in range(layers))
    n_fit = float(W.turns_that_fit(d, whole=False))
    assert n_fit == pytest.approx(counted, rel=0.02)
    assert n_fit > counted  # the count loses half a wire at each edge; the area formula does not


def test_wire_length_is_the_sum_of_the_layer_circumferences_and_resistance_follows():
    d = PAPER
    b = W.build(d, 880.0)
    win = W.window(d)
    d_o = 0.544e-3
    # Explicit layers: each layer holds L_w p' turns at its own radius; sum 2 pi r over the turns.
    pitch = (float(b.depth)) / round(float(b.depth) / (math.sqrt(3) / 2 * d_o))
    n_layers = round(float(b.depth) / pitch)
    radii = float(win.r_inner) + pitch * (np.arange(n_layers) + 0.5)
    length = np.sum(2 * math.pi * radii) * 880.0 / n_layers
    assert float(b.wire_length) == pytest.approx(length, rel=1e-9)  # uniform layers: mean radius exact
    a = math.pi / 4 * 0.5e-3**2
    r20 = 1.7241e-8 * float(b.wire_length) / a
    assert float(W.wire_resistance(d, 880.0)) == pytest.approx(r20, rel=1e-12)
    assert r20 == pytest.approx(3.24, abs=0.01)  # 36.9 m of 0.5 mm copper
    hot = float(W.wire_resistance(d, 880.0, temperature=293.15 + 100.0))
    assert hot == pytest.approx(r20 * 1.393, rel=1e-12)
    assert float(W.copper_mass(d, 880.0)) == pytest.approx(8960 * float(b.wire_length) * a, rel=1e-12)


def test_wire_tables():
    assert W.awg_diameter(24) == pytest.approx(0.511e-3, abs=0.5e-6)
    assert W.awg_diameter(36) == pytest.approx(0.127e-3, rel=1e-12)
    d, build = W.iec60317_wire(0.5e-3, grade=2)
    assert (d, d + build) == pytest.approx((0.5e-3, 0.566e-3))
    with pytest.raises(ValueError, match="not in the IEC 60317 table"):
        W.iec60317_wire(0.55e-3)


# ------------------------------------------------------------------ drive rms, heat

@pytest.mark.parametrize("waveform,rise", [("sawtooth", 0.999), ("sawtooth", 0.3), ("triangle", 0.5), ("sine", 0.5),
                                           ("arbitrary", 0.5)])
def test_rms_current_equals_the_mean_square_of_the_sampled_wave(waveform, rise):
    extra = {"samples": jnp.array([0.0, 0.2, 1.0, 0.4])} if waveform == "arbitrary" else {}
    drive = mj.Drive(current_min=0.5, current_max=4.0, frequency=10.0, rise_fraction=rise, waveform=waveform, **extra)
    t = (np.arange(40000) + 0.5) / 40000 / 10.0
    i = np.asarray(jax.jit(lambda tt: mj.current(tt, drive))(jnp.asarray(t)))
    assert float(W.current_rms(drive)) == pytest.approx(math.sqrt(np.mean(i * i)), rel=1e-6)
    zero_to_i = mj.Drive(current_min=0.0, current_max=4.0)
    assert float(W.current_rms(zero_to_i)) == pytest.approx(4 / math.sqrt(3), rel=1e-12)


def test_temperature_rise_of_the_paper_coil_against_a_hand_calculation():
    # The paper's coil at the 0-4 A saw-tooth, from its dimensions by hand: 880 turns of 0.5 mm
    # wire (0.544 mm enamelled) at packing 0.8 on the rod of 50.24 mm^2 (Phi 8.0 mm), 1 mm coil frame,
    # 80 - 2*2 mm long.
    d_o, length = 0.544e-3, 0.076
    depth = 880 * math.pi / 4 * d_o**2 / (0.8 * length)             # 3.364 mm
    r_i = math.sqrt(50.24e-6 / math.pi) + 1.0e-3
    r_c = r_i + depth
    wire = 880 * math.pi * (r_i + r_c)                                # 36.95 m
    r20 = 1.7241e-8 * wire / (math.pi / 4 * 0.5e-3**2)                # 3.244 ohm at 20 degC
    # Gap (still air, 0.026 W/mK) to the Phi 17 mm bore, then h = 12 W/m^2K from the Phi 40 x 140 mm body.
    r_th = math.log(8.5e-3 / r_c) / (2 * math.pi * 0.026 * length) + 1 / (
        12 * (math.pi * 0.04 * 0.14 + 2 * math.pi * 0.02**2))         # 5.45 K/W
    p_cold = (4 / math.sqrt(3)) ** 2 * r20                            # 17.3 W
    rise = p_cold * r_th / (1 - 0.00393 * p_cold * r_th)              # ~ +150 K
    assert 145 < rise < 155
    for design in (PAPER, mj.preset("zhao2018")):   # coil.resistance 3.9 and 4.52 ohm: not heated again
        rep = W.coil_report(design)
        assert float(rep.wire_length) == pytest.approx(wire, rel=1e-6)
        assert float(rep.cold_resistance) == pytest.approx(r20, rel=1e-6)
        assert float(rep.power) == pytest.approx(p_cold, rel=1e-6)
        assert float(rep.temperature_rise) == pytest.approx(rise, rel=1e-4)
        assert float(rep.hot_resistance) == pytest.approx(r20 * (1 + 0.00393 * rise), rel=1e-4)
        assert float(rep.hot_power) == pytest.approx(rise / r_th, rel=1e-4)
        assert float(rep.resistance) == float(design.coil.resistance)
    # The simulated 3.9 ohm is the wire at 71 degC, the calibrated 4.52 ohm at 121 degC.
    assert float(W.coil_report(PAPER).resistance_temperature) - 273.15 == pytest.approx(20 + (3.9 / r20 - 1) / 0.00393, abs=0.1)
    assert 65 < float(W.coil_report(PAPER).resistance_temperature) - 273.15 < 75
    # Ambient 40 degC: the cold wire and its coefficient both move with it.
    warm = W.coil_report(mj.set_params(PAPER, **{"winding.ambient_temperature": 313.15}))
    r40 = r20 * (1 + 0.00393 * 20)
    p40 = (4 / math.sqrt(3)) ** 2 * r40
    assert float(warm.temperature_rise) == pytest.approx(p40 * r_th / (1 - 0.00393 / (1 + 0.00393 * 20) * p40 * r_th),
                                                         rel=1e-4)


def test_temperature_rise_is_the_steady_balance_and_runaway_is_inf():
    rep = W.coil_report(PAPER)
    r_th = float(W.thermal_resistance(PAPER))
    # Balance: dT = I_rms^2 R(T_a + dT) R_th, with R(T) linear (alpha 0.00393 /K at 20 degC).
    dt = float(rep.temperature_rise)
    assert dt == pytest.approx(float(rep.current_rms) ** 2 * float(rep.cold_resistance) * (1 + 0.00393 * dt) * r_th,
                               rel=1e-10)
    assert float(rep.hot_power) == pytest.approx(dt / r_th, rel=1e-10)
    # Surface: pi 40 mm (100 + 40 mm) + 2 pi 20^2 mm^2.
    assert float(W.housing_surface(PAPER)) == pytest.approx(math.pi * 0.04 * 0.14 + 2 * math.pi * 0.02**2, rel=1e-12)
    cold = W.coil_report(mj.set_params(PAPER, **{"winding.heat_transfer": 0.1}))
    assert math.isinf(float(cold.temperature_rise))
    assert float(rep.current_density) == pytest.approx(4 / math.sqrt(3) / (math.pi / 4 * 0.5e-3**2), rel=1e-12)


# ------------------------------------------------------------------ mass budget

def test_mass_budget_of_the_paper_design_is_near_table_2():
    m = W.mass_budget(PAPER)
    assert float(m.slider) == pytest.approx(1.33, rel=0.03)   # 1.305 kg: -1.9 %
    assert float(m.counter) == pytest.approx(0.31, rel=0.01)  # 0.3101 kg of copper
    assert float(m.rod) == pytest.approx(9250 * 50.24e-6 * 0.08, rel=1e-12)
    steel = 7850 * math.pi / 4 * ((0.04**2 - 0.017**2) * 0.1 + 2 * 0.04**2 * 0.02)
    assert float(m.housing) == pytest.approx(steel, rel=1e-12)
    assert float(m.slider) == pytest.approx(float(m.housing + m.copper + m.rod + m.payload), rel=1e-12)
    loaded = W.mass_budget(mj.set_params(PAPER, **{"housing.payload": 0.5}))
    assert float(loaded.slider - m.slider) == pytest.approx(0.5, rel=1e-12)


# ------------------------------------------------------------------ geometry mode

def test_geometry_mode_derives_turns_resistance_and_masses():
    g = geometry()
    assert float(g.coil.turns) == 889.0
    assert float(g.coil.resistance) == pytest.approx(float(W.wire_resistance(g, 889.0)), rel=1e-12)
    assert float(g.mechanics.slider_mass) == pytest.approx(float(W.mass_budget(g).slider), rel=1e-12)
    assert float(g.mechanics.counter_mass) == pytest.approx(0.3101, abs=1e-4)
    # Every later change re-derives them: 0.4 mm wire (0.439 mm overall) gives (0.544/0.439)^2 times
    # the turns on the same mean turn, each of (0.5/0.4)^2 times the resistance.
    fine = mj.set_params(g, **{"winding.wire_diameter": 0.4e-3, "winding.insulation_build": 0.039e-3})
    assert float(fine.coil.turns) == math.floor(889.6605 * (0.544 / 0.439) ** 2) == 1366
    assert float(fine.coil.resistance) == pytest.approx(3.2853 * 1366 / 889 * (0.5 / 0.4) ** 2, rel=1e-3)  # mean turn +0.02 %
    cont = mj.set_params(g, **{"winding.whole_turns": False})
    assert float(cont.coil.turns) == pytest.approx(889.66, abs=0.01)
    with pytest.raises(ParameterError, match="coil.turns follows from the winding"):
        mj.set_params(g, **{"coil.turns": 500.0})
    with pytest.raises(ParameterError, match="cannot hold one turn"):
        mj.set_params(g, **{"housing.inner_diameter": 10.5e-3})
    with pytest.raises(ParameterError, match="housing.inner_diameter = 0.05 m must be smaller"):
        mj.set_params(PAPER, **{"housing.inner_diameter": 0.05})


def test_the_dynamics_see_the_derived_turns_resistance_and_masses():
    from msidm_jax import _dynamics

    g = geometry(**{"housing.payload": 0.2})
    p = _dynamics.coefficients(g)
    budget = W.mass_budget(g)
    assert float(p.inv_m_slider) == pytest.approx(1.0 / float(budget.slider), rel=1e-12)
    assert float(budget.slider) == pytest.approx(1.3059 + 0.2, abs=1e-4)
    assert float(p.inv_m_counter) == pytest.approx(1.0 / float(budget.counter), rel=1e-12)
    assert float(p.electric.resistance) == pytest.approx(float(W.wire_resistance(g, 889.0)), rel=1e-12)
    assert float(p.magnetic.turns_per_length) == pytest.approx(889.0 / 0.08, rel=1e-12)


def test_gradients_of_copper_and_resistance_match_finite_differences():
    base = geometry(**{"winding.whole_turns": False})

    def quantities(x):
        d = mj.set_params(base, **{"rod.diameter": x[0], "housing.inner_diameter": x[1], "winding.wire_diameter": x[2]})
        return jnp.stack([W.copper_mass(d), d.coil.resistance, d.mechanics.slider_mass])

    x0 = jnp.array([8e-3, 17e-3, 0.5e-3])
    jac = np.asarray(jax.jit(jax.jacfwd(quantities))(x0))
    quantities = jax.jit(quantities)
    for k in range(3):
        h = 1e-6 * float(x0[k])
        e = jnp.zeros(3).at[k].set(h)
        fd = (np.asarray(quantities(x0 + e)) - np.asarray(quantities(x0 - e))) / (2 * h)
        np.testing.assert_allclose(jac[:, k], fd, rtol=1e-6)
        assert np.all(jac[:, k] != 0)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.jacrev(quantities))(x0)), jac, rtol=1e-12)


# ------------------------------------------------------------------ msidm simulate

def test_simulate_prints_the_coil_and_the_mass_budget(capsys):
    import json

    from msidm_jax.cli._common import build_design
    from msidm_jax.cli.simulate import coil_and_masses, print_coil_and_masses

    extra = coil_and_masses(PAPER)
    json.dumps(extra, allow_nan=False)
    assert extra["coil"]["wire_resistance"] == pytest.approx(3.2437, abs=1e-4)
    print_coil_and_masses(extra)
    out = capsys.readouterr().out
    for text in ("880 turns (given; 889 fit the window, fits)", "16.73 mm outer diameter", "R 3.900 ohm",
                 "J_rms 11.8 A/mm^2", "17.3 W cold", "+150 K steady", "slider 1.305 kg = housing 1.203 + copper 0.065 + rod 0.037",
                 "(simulated 1.330)", "counter mass 0.310 kg"):
        assert text in out, (text, out)
    runaway = coil_and_masses(mj.set_params(PAPER, **{"winding.heat_transfer": 0.1}))
    assert runaway["coil"]["temperature_rise"] is None
    json.dumps(runaway, allow_nan=False)
    print_coil_and_masses(runaway)
    assert "runaway (no steady state)" in capsys.readouterr().out
    g = build_design("paper", {}, winding="geometry")
    assert float(g.coil.turns) == 889.0 and coil_and_masses(g)["coil"]["winding_mode"] == "geometry"


# ------------------------------------------------------------------ optimizer envelope

def test_envelope_rejects_the_3018_turn_design_of_issue_9():
    from msidm_jax import objectives as ob
    from msidm_jax import optimize as op

    # Problem (c)'s optimum before the winding model: 3018 turns of 0.5 mm wire on a Phi 4.87 x 62 mm rod.
    c = mj.set_params(PAPER, **{"coil.turns": 3018.4, "rod.diameter": 4.87e-3, "rod.length": 0.062,
                                "coil.field_area": 191e-6, "mechanics.counter_mass": 0.691,
                                "mechanics.slider_mass": 0.335})
    vals = {n: float(mj.get_param(c, n)) for n in op.CONSTRAINED_ORDER}
    usage = op.envelope_usage(vals, op.Envelope(), c.winding)
    rep = W.coil_report(c)
    assert float(rep.outer_diameter) == pytest.approx(37.1e-3, abs=0.1e-3)  # 15.1 mm deep winding
    assert float(usage["outer_diameter"]) > 1e-3  # 41.3 mm with the 2 mm wall: over Phi 40
    assert float(rep.copper_mass) > 0.335  # heavier than the slider that carries it
    assert float(rep.wire_resistance) == pytest.approx(18.3, abs=0.1) and float(rep.power) > 90
    hi = op.envelope.interval("coil.turns", vals, op.Envelope(), c.winding)[1]
    assert 2800 < float(hi) < 3018
    base = {n: float(mj.get_param(PAPER, n)) for n in op.CONSTRAINED_ORDER}
    assert all(float(v) < 0 for v in op.envelope_usage(base, op.Envelope(), PAPER.winding).values())


# ------------------------------------------------------------------ nothing changed

# Steady steps (m) of the shipped presets at 4 A, 10 Hz through ``short_run`` (3 cycles, jitted), computed
# with the code before the winding model (commit 2745e57): turns given directly must simulate exactly as
# before, bit for bit (abs=0: pytest.approx's default absolute 1e-12 would hide any change of a 1e-7 step).
BEFORE = {"paper": 1.134634862288588e-07, "printed": 7.42145581904512e-08, "zhao2018_lugre": 1.2700037474795513e-05}  # zhao2018_lugre: the calibrated preset file of 2026-12-13 (zhao2018 until 12-23)


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_presets_simulate_as_before_the_winding_model(name):
    d = mj.set_params(mj.preset(name), **{"drive.current_max": 4.0, "drive.frequency": 10.0})
    assert d.winding.mode == "given"
    assert float(short_run(d).steady_step) == pytest.approx(BEFORE[name], rel=1e-12, abs=0.0)
