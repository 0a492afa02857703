"""The coil's return path from the housing's geometry (coil.return_path = 'geometry'; docs/model.md,
"The return path from its geometry"): the reluctances against a hand calculation, the ideal limit,
the default mode unchanged, the inductance, the gradient of the step and the drivers."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax._magnetics import area_ratio, rod_field
from msidm_jax.cli import main

from simhelpers import jitted_simulate, stack_designs, with_params

MU0 = 4e-7 * math.pi
GEOMETRY = {"coil.return_path": "geometry"}


def hand_reluctances(mu_s, gap):
    """The paper's dimensions written out (Phi 8 x 80 mm rod, Phi 40 / Phi 17 body, 100 mm tube,
    20 mm caps): the tube's wall, two annular caps (radial flux, r 4 -> 8.5 mm), two face gaps."""
    r_rod = math.sqrt(50.24e-6 / math.pi)       # 3.99898 mm
    wall = math.pi * (0.020 ** 2 - 0.0085 ** 2)  # 1029.6 mm^2
    tube = 0.100 / (MU0 * mu_s * wall)
    cap = math.log(0.0085 / r_rod) / (2 * math.pi * MU0 * mu_s * 0.020)
    gaps = 2 * gap / (MU0 * 50.24e-6)
    return tube, 2 * cap, gaps


@pytest.mark.parametrize("mu_s, gap", [(400.0, 0.1e-3), (200.0, 0.2e-3), (1000.0, 0.05e-3)])
def test_reluctances_against_a_hand_calculation(mu_s, gap):
    d = with_params(mj.preset("zhao2018"), **GEOMETRY, **{"housing.permeability": mu_s, "housing.gap": gap})
    got = mj.return_reluctances(d)
    want = hand_reluctances(mu_s, gap)
    for g, w in zip(got, want):
        assert float(g) == pytest.approx(w, rel=1e-12)
    total = sum(want)
    assert float(mj.return_reluctance(d)) == pytest.approx(total, rel=1e-12)
    # a = mu0 A_r R / l_r (Ampere over the loop: N I = H l_r + Phi R, Phi = B_r A_r)
    assert float(area_ratio(d)) == pytest.approx(MU0 * 50.24e-6 * total / 0.080, rel=1e-12)
    # the equivalent mu_m on Table 2's A_m = 157 mm^2
    assert float(mj.equivalent_return_permeability(d)) == pytest.approx(0.080 / (MU0 * total * 157e-6), rel=1e-12)


def test_paper_numbers_at_the_default_housing():
    """400 / 0.1 mm: the gaps carry 95 % of the reluctance; mu_m equivalent 119.8 (calibrated: 32.5)."""
    d = with_params(mj.preset("zhao2018"), **GEOMETRY)
    r = mj.return_reluctances(d)
    assert float(r.tube) == pytest.approx(1.932e5, rel=1e-3)
    assert float(r.caps) == pytest.approx(2.388e4, rel=1e-3)
    assert float(r.gaps) == pytest.approx(3.168e6, rel=1e-3)
    assert float(mj.equivalent_return_permeability(d)) == pytest.approx(119.8, rel=1e-3)


def test_ideal_return_path_is_the_limit():
    """gap -> 0 and mu_s -> inf: a -> 0, the rod field tends to N I / l_r (no outer reluctance)."""
    base = with_params(mj.preset("paper"), **GEOMETRY, **{"housing.gap": 0.0})
    a = [float(area_ratio(with_params(base, **{"housing.permeability": mu}))) for mu in (1e3, 1e5, 1e7)]
    assert a[0] > a[1] > a[2] > 0
    assert a[1] / a[0] == pytest.approx(1e-2, rel=1e-12) and a[2] / a[0] == pytest.approx(1e-4, rel=1e-12)
    assert a[2] < 1e-7
    ideal = with_params(base, **{"housing.permeability": 1e7})
    drive = float(ideal.coil.turns) * 1.0 / float(ideal.rod.length)
    assert float(rod_field(1.0, ideal)) == pytest.approx(drive, rel=1e-4)
    # gap alone: a -> the gap's share only, linear in the gap
    g1 = float(area_ratio(with_params(base, **{"housing.permeability": 1e7, "housing.gap": 1e-4})))
    assert g1 == pytest.approx(MU0 * 50.24e-6 * 2e-4 / (MU0 * 50.24e-6) / 0.080, rel=1e-5)


def test_effective_is_the_default_and_unchanged():
    """'effective' is today's a = A_r / (mu_m A_m), bit for bit, and ignores the housing's magnetics
    (without eddy currents: zhao2018's diffusing wall has the housing's permeability in its skin)."""
    assert mj.Design().coil.return_path == "effective"
    for name in ("paper", "printed", "zhao2018", "zhao2018_lugre"):
        d = mj.preset(name)
        assert d.coil.return_path == "effective"
        assert float(area_ratio(d)) == float(d.rod.area / (d.coil.return_permeability * d.coil.field_area))
    d = mj.preset("zhao2018_lugre")
    other = with_params(d, **{"housing.permeability": 37.0, "housing.gap": 3e-3})
    assert float(area_ratio(other)) == float(area_ratio(d))
    assert float(mj.equivalent_return_permeability(d)) == float(d.coil.return_permeability)
    run = jitted_simulate(3, 1)
    np.testing.assert_array_equal(np.asarray(run(d).steps), np.asarray(run(other).steps))


def test_bad_return_path_is_refused():
    with pytest.raises(mj.ParameterError, match="coil.return_path"):
        mj.set_params(mj.Design(), **{"coil.return_path": "steel"})
    with pytest.raises(mj.ParameterError, match="housing.gap"):
        mj.set_params(mj.Design(), **{"housing.gap": -1e-4})
    with pytest.raises(mj.ParameterError, match="housing.inner_diameter"):
        mj.set_params(mj.Design(), **GEOMETRY, **{"housing.inner_diameter": 7e-3})
    mj.set_params(mj.Design(), **{"housing.inner_diameter": 7e-3})  # only the geometric return path needs it
    # coil.field_area spreads the flux of the effective path only: the geometric one takes a rod wider
    with pytest.raises(mj.ParameterError, match="coil.field_area"):
        mj.set_params(mj.Design(), **{"rod.area": 2e-4})
    assert float(mj.set_params(mj.Design(), **GEOMETRY, **{"rod.area": 2e-4}).rod.area) == 2e-4


def flux_linkage(i, design):
    h = rod_field(i, design)
    return design.coil.turns * MU0 * design.rod.area * (h + mj.magnetization(h, design.material))


@pytest.mark.parametrize("mu_s, gap", [(400.0, 0.1e-3), (200.0, 0.0)])
def test_low_field_inductance_is_the_flux_linkage_slope(mu_s, gap):
    d = with_params(mj.preset(), **GEOMETRY, **{"housing.permeability": mu_s, "housing.gap": gap})
    i = 1e-6
    slope = float((flux_linkage(i, d) - flux_linkage(-i, d)) / (2 * i))
    assert float(mj.low_field_inductance(d)) == pytest.approx(slope, rel=1e-6)
    # N^2 over the rod's reluctance (at 1 + chi_m) and the hand-calculated outer path in series
    rod = 0.080 / (MU0 * (1 + 110.0) * 50.24e-6)
    assert slope == pytest.approx(880.0 ** 2 / (rod + sum(hand_reluctances(mu_s, gap))), rel=1e-9)


def _step(values):
    d = mj.set_params(mj.preset("paper"), **GEOMETRY, **{"drive.current_max": 1.0}, **values)
    return mj.simulate(d, 3, samples_per_cycle=1, adjoint=mj_forward()).steady_step


def mj_forward():
    import diffrax

    return diffrax.ForwardMode()


@pytest.mark.parametrize("name, x0, h", [("housing.permeability", 400.0, 4.0), ("housing.gap", 0.1e-3, 2e-6)])
def test_gradient_of_the_steady_step_against_central_differences(name, x0, h):
    """Forward mode through simulate (1 A, 10 Hz, ideal source, 3 cycles) against central differences.

    At 1 A the rod is below saturation, so more permeable steel or a thinner gap gives more field
    and a larger step; at 4 A the rod is saturated and the step hardly depends on the return path
    (0.01 % from mu_s = 200 to 1e5, slightly falling)."""
    f = jax.jit(lambda x: _step({name: x}))
    g = float(jax.jit(jax.jacfwd(lambda x: _step({name: x})))(jnp.asarray(x0)))
    fd = (float(f(jnp.asarray(x0 + h))) - float(f(jnp.asarray(x0 - h)))) / (2 * h)
    assert fd != 0.0
    assert g == pytest.approx(fd, rel=2e-2), (g, fd)
    # a stiffer (more permeable) steel or a thinner gap gives more field and a larger step
    assert (g > 0) if name == "housing.permeability" else (g < 0)


def test_batch_engine_runs_geometry_designs():
    """simulate_batch broadcasts and stacks geometry designs (the static option rides in the treedef)."""
    from msidm_jax._engine import simulate_batch

    base = with_params(mj.preset("paper"), **GEOMETRY, **{"drive.current_max": 1.0})
    ds = [with_params(base, **{"housing.gap": g}) for g in (0.05e-3, 0.2e-3)]
    res = jax.jit(lambda d: simulate_batch(d, 3, n_transient=1, smooth=False))(stack_designs(ds))
    steps = np.asarray(res.steady_step)
    single = [float(jitted_simulate(3, 1)(d).steady_step) for d in ds]
    np.testing.assert_allclose(steps, single, rtol=5e-3)
    assert steps[0] > steps[1]


def test_cli_sets_the_return_path(capsys):
    assert main(["simulate", "--cycles", "2", "--samples-per-cycle", "1", "--json", "--current", "1.6",
                 "--set", "coil.return_path=geometry", "--set", "housing.gap=2e-4"]) in (0, 5)
    out = json.loads(capsys.readouterr().out)
    assert out["coil"]["return_path"] == "geometry"
    assert out["coil"]["return_reluctance_A_Wb"] == pytest.approx(sum(hand_reluctances(400.0, 2e-4)), rel=1e-9)
    assert main(["simulate", "--cycles", "2", "--set", "coil.return_path=steel"]) == 2
    assert "coil.return_path" in capsys.readouterr().err
