"""The numba peer of benchmarks/peer_numba.py integrates the same equations as the batch engine:
on a Latin-hypercube sample of the benchmark's box (benchmarks/bench_sweep.py, both return
permeabilities), its steady steps lie within max(1 %, 10 nm) of ``simulate_batch``'s and its
steps per cycle within 1 % (they differ in roundoff only: the two take the same steps until
their floating-point results part)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import numpy as np
import pytest

import msidm_jax as mj

pytest.importorskip("numba")

PEER = Path(__file__).resolve().parents[1] / "benchmarks" / "peer_numba.py"
N_DESIGNS = 32
N_CYCLES = 10


def load_peer():
    spec = importlib.util.spec_from_file_location("peer_numba", PEER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow  # about 20-30 s: numba's compilation and two engine compilations
@pytest.mark.parametrize("mu", [1.0, 33.26])
def test_the_peer_matches_the_engine(mu):
    peer_numba = load_peer()
    design = peer_numba.benchmark_designs(N_DESIGNS, mu, seed=1)
    peer = peer_numba.simulate(design, N_CYCLES)
    res = mj.simulate_batch(design, N_CYCLES, smooth=False)
    engine_step = np.asarray(res.steady_step)
    engine_per_cycle = np.asarray(res.num_steps).mean() / N_CYCLES
    peer_per_cycle = peer["num_steps"].mean() / N_CYCLES
    print(f"mu_m = {mu:g}: steps per cycle engine {engine_per_cycle:.1f}, peer {peer_per_cycle:.1f}")
    assert np.all(np.asarray(res.status) != mj.FAILED_SOLVER) and np.all(peer["ok"])
    ratio = np.abs(peer["steady_step"] - engine_step) / np.maximum(0.01 * np.abs(engine_step), 10e-9)
    assert np.all(ratio <= 1.0), ratio
    assert abs(peer_per_cycle / engine_per_cycle - 1.0) < 0.01
    per_lane = peer["num_steps"] / np.asarray(res.num_steps)
    assert np.all(np.abs(per_lane - 1.0) < 0.05), per_lane


@pytest.mark.slow  # about 30 s: numba's compilation and an engine compilation
def test_the_table_peer_matches_the_engine():
    """The expert's variant (the drive force read from a table of the current, no field state)
    integrates the same model: steady steps within max(1 %, 10 nm) of the engine's in both
    regimes, steps per cycle within 2 % (its error norm has six rows, not seven)."""
    peer_numba = load_peer()
    for mu in (1.0, 33.26):
        design = peer_numba.benchmark_designs(N_DESIGNS, mu, seed=2)
        peer = peer_numba.simulate(design, N_CYCLES, table=256)
        res = mj.simulate_batch(design, N_CYCLES, smooth=False)
        engine_step = np.asarray(res.steady_step)
        assert np.all(peer["ok"])
        ratio = np.abs(peer["steady_step"] - engine_step) / np.maximum(0.01 * np.abs(engine_step), 10e-9)
        assert np.all(ratio <= 1.0), (mu, ratio)
        per_cycle = peer["num_steps"].mean() / np.asarray(res.num_steps).mean()
        assert abs(per_cycle - 1.0) < 0.02, (mu, per_cycle)


def test_the_force_table_is_the_field_solve():
    """``force_table`` holds F_sat L(k H(I))^2 of the exact field solve at its nodes, and its cubic
    Hermite interpolation converges to the solve at fourth order between them: with 256 nodes
    within 3e-9 of the largest force (return permeability 33.26, where the force is steepest) and
    about (256 / 64)^4 = 256 times more accurate than with 64 (asserted > 100; a wrong slope column
    would leave second order, 16 times)."""
    peer_numba = load_peer()
    design = peer_numba.benchmark_designs(3, 33.26, seed=3)
    coef = peer_numba.prepare(design, 2)[0]
    coef_j = jax.numpy.asarray(coef)

    @jax.jit
    def exact(currents, i):  # the drive force of variant i at an array of currents
        one = jax.tree.map(lambda a: a[i], design)
        return coef_j[i, peer_numba.FSAT] * mj.langevin(coef_j[i, peer_numba.MK] * mj.rod_field(currents, one)) ** 2

    worst = {}
    for nodes in (64, 256):
        _, _, _, _, _, _, tf, td = peer_numba.prepare(design, 2, table=nodes)
        worst[nodes] = 0.0
        for i in range(3):
            i_min, i_max = coef[i, peer_numba.IMIN], coef[i, peer_numba.IMAX]
            at_nodes = np.asarray(exact(np.linspace(i_min, i_max, nodes), i))
            np.testing.assert_allclose(tf[i], at_nodes, rtol=1e-12, atol=1e-12 * at_nodes.max())
            between = np.linspace(i_min, i_max, 151)
            got = np.array([peer_numba._table_force.py_func(c, tf, td, coef, i) for c in between])
            worst[nodes] = max(worst[nodes], np.max(np.abs(got - np.asarray(exact(between, i)))) / at_nodes.max())
    assert worst[256] <= 3e-9, worst
    assert worst[64] / worst[256] > 100, worst
    with pytest.raises(ValueError, match="table = 1"):
        peer_numba.prepare(design, 2, table=1)
