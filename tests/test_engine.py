"""The batch engine against the adaptive diffrax simulator across the design space.

A fixed-seed random sample of 256 designs over the ranges a designer uses (return-path
permeability 1-1000, peak current 0.4-4 A, frequency 10-200 Hz, slider 0.5-3 kg, counter mass
0.1-1 kg, prestress 1e5-1e8 N/m, rod damping 100-5000 N s/m), every waveform and both spring
arrangements (the triangle and the arbitrary wave with one arrangement each, in the slow tier's
sample; the saw-tooth and the sine with both): no lane may fail where the adaptive solver succeeds, and every lane's steady step
must lie within max(1 %, 10 nm) of an rtol 1e-10 solve of the same equations. The slow tier runs
the whole sample; the fast tier 16 designs of two groups (it fails, 2.4 times over the bar, when the
engine's DP5 error estimate is scaled by 0.01).
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax import _engine as en
from msidm_jax import FAILED

N_CYCLES = 6
N_TRANSIENT = 2
PER_GROUP = 32
WAVEFORMS = ("sawtooth", "triangle", "sine", "arbitrary")
ARRANGEMENTS = ("parallel", "series")
# One period of an arbitrary wave: a slow ramp up over 7/8 of the period, a fast drop.
ARBITRARY = np.concatenate([np.linspace(0.0, 1.0, 15), [0.5]])


def sample(n, seed):
    """Random designs (log-uniform where the range spans decades)."""
    rng = np.random.default_rng(seed)
    logu = lambda lo, hi: np.exp(rng.uniform(np.log(lo), np.log(hi), n))  # noqa: E731
    return {
        "coil.return_permeability": logu(1.0, 1000.0),
        "drive.current_max": rng.uniform(0.4, 4.0, n),
        "drive.frequency": logu(10.0, 200.0),
        "mechanics.slider_mass": rng.uniform(0.5, 3.0, n),
        "mechanics.counter_mass": rng.uniform(0.1, 1.0, n),
        "mechanics.prestress_stiffness": logu(1e5, 1e8),
        "mechanics.rod_damping": logu(100.0, 5000.0),
    }


def group_design(waveform, arrangement, values):
    extra = {"drive.samples": ARBITRARY} if waveform == "arbitrary" else {}
    base = mj.set_params(mj.preset(), **{"drive.waveform": waveform, "mechanics.spring_arrangement": arrangement},
                         **extra)
    n = len(next(iter(values.values())))
    batch = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), (n,) + jnp.shape(x)), base)
    return mj.set_params(batch, **values)


@functools.cache
def reference(waveform, arrangement):
    # one design after another (lax.map), not vmapped: a vmapped adaptive solve steps every design
    # until the slowest finishes (16 designs: 3.9 s vmapped, 0.7 s mapped, same steps to 1e-7)
    return jax.jit(lambda ds: jax.lax.map(lambda d: mj.simulate(d, N_CYCLES, samples_per_cycle=1, n_transient=N_TRANSIENT,
                                                                rtol=1e-10, atol=1e-14, atol_velocity=1e-10), ds))


@functools.cache
def engine(waveform, arrangement):
    return jax.jit(lambda d: en.simulate_batch(d, N_CYCLES, n_transient=N_TRANSIENT, smooth=False))


GROUPS = list(itertools.product(WAVEFORMS, ARRANGEMENTS))
# The fast tier's sample: two of the groups (a waveform with a fast fall and a smooth one, both spring
# arrangements), 8 designs each; the slow tier's: 256 designs in the four other pairings, so that each
# waveform meets each arrangement somewhere (each group is its own compiled program: four of them,
# 64 designs each, cost ~40 s less than eight of 32).
SAMPLES = {"small": ([("sawtooth", "parallel"), ("sine", "series")], 8),
           "full": ([("sawtooth", "series"), ("triangle", "parallel"), ("sine", "parallel"), ("arbitrary", "series")],
                    2 * PER_GROUP)}


@pytest.fixture(scope="module", params=["small", pytest.param("full", marks=pytest.mark.slow)])
def results(request):
    groups, per_group = SAMPLES[request.param]
    out = []
    for waveform, arrangement in groups:
        d = group_design(waveform, arrangement, sample(per_group, seed=GROUPS.index((waveform, arrangement))))
        ref = reference(waveform, arrangement)(d)
        got = engine(waveform, arrangement)(d)
        out.append((waveform, arrangement, ref, got))
    return out


def test_the_sample_exercises_both_regimes(results):
    """The comparison is not vacuous: the reference finds designs in stick-slip (steady steps) and
    designs past it, and steady steps spanning at least two decades."""
    status = np.concatenate([np.asarray(ref.status) for _, _, ref, _ in results])
    steps = np.concatenate([np.abs(np.asarray(ref.steady_step))[np.asarray(ref.status) == 0]
                            for _, _, ref, _ in results])
    assert np.sum(status == 0) >= 0.25 * status.size, np.unique(status, return_counts=True)
    assert np.any(status != 0), np.unique(status, return_counts=True)
    assert steps.max() > 100 * steps.min(), (steps.min(), steps.max())


def test_no_lane_fails_where_the_adaptive_solver_succeeds(results):
    for waveform, arrangement, ref, got in results:
        solved = ~np.isin(np.asarray(ref.status), FAILED)
        failed = np.isin(np.asarray(got.status), FAILED)
        assert not np.any(solved & failed), (waveform, arrangement, np.asarray(got.status))


def test_every_steady_step_is_within_the_accuracy_bar(results):
    worst = 0.0
    for waveform, arrangement, ref, got in results:
        s_ref, s = np.asarray(ref.steady_step), np.asarray(got.steady_step)
        bar = np.maximum(0.01 * np.abs(s_ref), 10e-9)
        ratio = np.abs(s - s_ref) / bar
        assert np.all(ratio <= 1.0), (waveform, arrangement, ratio.max(), s_ref[np.argmax(ratio)])
        worst = max(worst, float(ratio.max()))
    print(f"worst error: {worst:.3g} of the bar")


def test_result_codes_agree_with_the_adaptive_solver(results):
    """Steady / not steady / no stick-slip are read from the same rest instants in both."""
    agree = total = 0
    for _, _, ref, got in results:
        agree += int(np.sum(np.asarray(ref.status) == np.asarray(got.status)))
        total += np.asarray(ref.status).size
    assert agree >= 0.95 * total


def test_staircase_index_agrees_with_the_adaptive_solver(results):
    """The staircase (docs/model.md): the engine's running max/min over its accepted steps against
    simulate's over its saved samples and every solver step, within max(2 %, 10 nm) of the departure
    on the lanes both call ok (the engine's 1e-6 steps are coarser, so it may miss a little of a peak)."""
    worst, compared = 0.0, 0
    for waveform, arrangement, ref, got in results:
        ok = (np.asarray(ref.status) == 0) & (np.asarray(got.status) == 0)
        d_ref, d = np.asarray(ref.staircase_departure)[ok], np.asarray(got.staircase_departure)[ok]
        ratio = np.abs(d - d_ref) / np.maximum(0.02 * d_ref, 10e-9)
        assert np.all(ratio <= 1.0), (waveform, arrangement, ratio.max(), d_ref[np.argmax(ratio)])
        np.testing.assert_array_equal(np.asarray(got.staircase_visible)[ok], np.asarray(ref.staircase_visible)[ok])
        worst, compared = max(worst, float(ratio.max(initial=0.0))), compared + int(ok.sum())
    assert compared >= 4
    print(f"staircase departure: worst {worst:.3g} of the bar over {compared} lanes")


@pytest.mark.slow  # ~1 min: 24 designs through both drivers with the wall's 11 flux states
def test_the_default_physics_across_the_design_space():
    """The shipped default (zhao2018: current amplifier, the rod's eddy currents and the wall's 12
    diffusion shells) over the designer's ranges, the steel's permeability 100-1000 as well: no
    engine lane fails where the adaptive solver succeeds, every steady step within max(1 %, 10 nm)
    of an rtol 1e-10 solve of the same equations, and the result codes agree."""
    values = sample(24, seed=99)
    values["housing.permeability"] = np.exp(np.random.default_rng(7).uniform(np.log(100.0), np.log(1000.0), 24))
    base = mj.preset("zhao2018")
    assert base.coil.eddy == "diffusion" and base.amplifier.mode == "current"
    d = mj.set_params(mj.broadcast_design(base, 24), **{k: jnp.asarray(v) for k, v in values.items()})
    ref = jax.jit(lambda ds: jax.lax.map(lambda x: mj.simulate(x, N_CYCLES, samples_per_cycle=1, n_transient=N_TRANSIENT,
                                                               rtol=1e-10, atol=1e-14, atol_velocity=1e-10), ds))(d)
    got = jax.jit(lambda x: en.simulate_batch(x, N_CYCLES, n_transient=N_TRANSIENT, smooth=False))(d)
    st_ref, st = np.asarray(ref.status), np.asarray(got.status)
    assert np.sum(st_ref == 0) >= 6 and not np.any(~np.isin(st_ref, FAILED) & np.isin(st, FAILED)), (st_ref, st)
    s_ref, s = np.asarray(ref.steady_step), np.asarray(got.steady_step)
    ratio = np.abs(s - s_ref) / np.maximum(0.01 * np.abs(s_ref), 10e-9)
    print(f"default physics: worst error {ratio.max():.3g} of the bar; statuses {np.unique(st_ref, return_counts=True)}")
    assert np.all(ratio <= 1.0), (ratio.max(), s_ref[np.argmax(ratio)])
    assert np.sum(st_ref == st) >= 0.9 * st.size, (st_ref, st)


def test_engine_inputs_are_the_engines_per_variant_values():
    """``engine_inputs`` (what benchmarks/peer_numba.py integrates from): the coefficients by
    dotted name, the start state, the stops and the split atol of the settings."""
    mass = np.array([1.0, 1.5, 2.0])
    d = mj.set_params(mj.broadcast_design(mj.preset(), 3), **{"mechanics.slider_mass": jnp.asarray(mass)})
    inp = mj.engine_inputs(d, 4)
    np.testing.assert_allclose(inp["inv_m_slider"], 1.0 / mass, rtol=1e-15)
    assert inp["friction.on"].tolist() == [1.0, 1.0, 1.0] and inp["magnetic.k"].shape == (3,)
    assert inp["y0"].shape == inp["k0"].shape == (3, 7) and np.all(inp["y0"][:, 1] == 0.0)
    np.testing.assert_allclose(inp["stop_phases"], np.broadcast_to([0.0, 0.001, 0.9], (3, 3)), atol=1e-12)
    np.testing.assert_allclose(inp["t0"], 0.999 / inp["drive.frequency"], rtol=1e-15)
    assert inp["total"].tolist() == [12.0] * 3
    np.testing.assert_array_equal(inp["atol"], [1e-12, 1e-8, 1e-12, 1e-8, 1e-12, 1e-12, 1e-4])


def test_numpy_leaves_run_outside_jit():
    """A batch built the way the README shows (broadcast_design, then set_params with numpy arrays)
    runs through simulate_batch without jit: the loop indexes every leaf by traced lane numbers, which
    a numpy leaf refused (TracerArrayConversionError) until simulate_batch took its leaves as JAX
    arrays; the result is that of the same batch with JAX leaves."""
    currents = np.linspace(0.4, 4.0, 8)
    batch = mj.broadcast_design(mj.preset(), currents.size)
    as_numpy = mj.set_params(batch, **{"drive.current_max": currents})
    assert isinstance(as_numpy.drive.current_max, np.ndarray)
    as_jax = mj.set_params(batch, **{"drive.current_max": jnp.asarray(currents)})
    got, ref = (mj.simulate_batch(d, 3, n_transient=1) for d in (as_numpy, as_jax))
    np.testing.assert_array_equal(np.asarray(got.steady_step), np.asarray(ref.steady_step))
    assert np.all(np.asarray(got.status) == 0) and np.all(np.diff(np.asarray(got.steady_step)) > 0)


def _compiles(fn):
    """(fn(), the number of XLA compilations it started)."""
    events = []

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            events.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        out = jax.block_until_ready(fn())
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    return out, len(events)


def test_eager_calls_compile_one_program_and_repeated_calls_none():
    """simulate and simulate_batch called outside jit run as one compiled program per call signature:
    before, the engine's loop was compiled again on every call (3.3 s of a 3.3 s repeat) and the
    code around either solve ran as ~170 programs of single operations, one per array shape."""
    batch = mj.set_params(mj.broadcast_design(mj.preset(), 3), **{"drive.current_max": jnp.array([1.0, 2.0, 3.0])})
    first, n_first = _compiles(lambda: mj.simulate_batch(batch, 3, n_transient=1))
    again, n_again = _compiles(lambda: mj.simulate_batch(batch, 3, n_transient=1))
    assert 1 <= n_first <= 3 and n_again == 0, (n_first, n_again)  # measured before: 171, then 2
    np.testing.assert_array_equal(np.asarray(again.steady_step), np.asarray(first.steady_step))
    one, n_one = _compiles(lambda: mj.simulate(mj.preset(), 3, samples_per_cycle=20))
    assert 1 <= n_one <= 3, n_one  # before: 173
    assert _compiles(lambda: mj.simulate(mj.preset(), 3, samples_per_cycle=20))[1] == 0
    # inside jit, the same numbers as the eager call
    jitted = jax.jit(lambda d: mj.simulate_batch(d, 3, n_transient=1, smooth=False))(batch)
    np.testing.assert_array_equal(np.asarray(jitted.steady_step), np.asarray(first.steady_step))
