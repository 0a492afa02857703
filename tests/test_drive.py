"""Coil current waveforms, their kinks, and simulate() with non-default waveforms."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import msidm_jax as mj

from simhelpers import jitted_simulate, short_run

F = 10.0
I_MIN, I_MAX = 0.5, 4.0


def drive(**kw):
    return mj.Drive(**{"current_min": I_MIN, "current_max": I_MAX, "frequency": F, **kw})


def at_phase(d, phi, cycle=2):
    return float(mj.current((cycle + phi) / d.frequency, d))


def test_sawtooth_values():
    r = 0.8
    d = drive(rise_fraction=r)
    mid = 0.5 * (I_MIN + I_MAX)
    assert at_phase(d, 0.0) == pytest.approx(I_MIN, abs=1e-12)
    assert at_phase(d, r) == pytest.approx(I_MAX, rel=1e-12)
    assert at_phase(d, r / 2) == pytest.approx(mid, rel=1e-12)
    assert at_phase(d, r + (1 - r) / 2) == pytest.approx(mid, rel=1e-12)
    assert at_phase(d, r / 4) == pytest.approx(I_MIN + 0.25 * (I_MAX - I_MIN), rel=1e-12)


def test_triangle_values():
    d = drive(waveform="triangle")
    mid = 0.5 * (I_MIN + I_MAX)
    for phi, want in [(0.0, I_MIN), (0.25, mid), (0.5, I_MAX), (0.75, mid), (0.125, I_MIN + 0.25 * (I_MAX - I_MIN))]:
        assert at_phase(d, phi) == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_sine_values():
    d = drive(waveform="sine")
    mid = 0.5 * (I_MIN + I_MAX)
    for phi, want in [(0.0, I_MIN), (0.25, mid), (0.5, I_MAX), (0.75, mid),
                      (1 / 6, I_MIN + (I_MAX - I_MIN) * 0.25)]:  # (1 - cos 60 deg) / 2 = 1/4
        assert at_phase(d, phi) == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_arbitrary_values():
    s = np.array([0.0, 1.0, 0.5, 0.25])
    d = drive(waveform="arbitrary", samples=jnp.asarray(s))
    span = I_MAX - I_MIN
    for k in range(4):
        assert at_phase(d, k / 4) == pytest.approx(I_MIN + span * s[k], rel=1e-12, abs=1e-12)
    # linear in between, and periodic: the last interval runs from s[3] back to s[0]
    assert at_phase(d, 1 / 8) == pytest.approx(I_MIN + span * 0.5, rel=1e-12)
    assert at_phase(d, 7 / 8) == pytest.approx(I_MIN + span * 0.125, rel=1e-12)


@pytest.mark.parametrize("kw", [dict(rise_fraction=0.999), dict(rise_fraction=0.3), dict(waveform="triangle"),
                                dict(waveform="sine"),
                                dict(waveform="arbitrary", samples=jnp.array([0.2, 1.0, 0.0, 0.7]))])
def test_current_stays_in_range(kw):
    d = drive(**kw)
    t = jnp.linspace(0.0, 3.0 / F, 30001)
    i = np.asarray(mj.current(t, d))
    lo, hi = I_MIN, I_MAX
    assert i.min() >= lo - 1e-12 and i.max() <= hi + 1e-12
    assert i.min() == pytest.approx(lo, abs=1e-3 * (hi - lo))
    assert i.max() == pytest.approx(hi, abs=1e-3 * (hi - lo))


def slopes(d, t, dt=1e-9):
    left = (float(mj.current(t, d)) - float(mj.current(t - dt, d))) / dt
    right = (float(mj.current(t + dt, d)) - float(mj.current(t, d))) / dt
    return left, right


def test_sawtooth_kink_times_are_its_corners():
    r = 0.999
    d = drive(rise_fraction=r)
    n = 3
    kt = np.asarray(mj.kink_times(d, n))
    want = np.sort(np.concatenate([np.arange(n + 1) / F, (np.arange(n + 1) + r) / F]))
    np.testing.assert_allclose(kt, want, rtol=1e-14, atol=0)
    assert np.all(np.diff(kt) > 0)
    span = I_MAX - I_MIN
    # slope changes from rise (span f / r) to fall (-span f / (1 - r)) at the corner ...
    left, right = slopes(d, (1 + r) / F)
    assert left == pytest.approx(span * F / r, rel=1e-4)
    assert right == pytest.approx(-span * F / (1 - r), rel=1e-4)
    # ... and back at the cycle start; in mid-rise there is no kink
    left, right = slopes(d, 2 / F)
    assert left == pytest.approx(-span * F / (1 - r), rel=1e-4) and right == pytest.approx(span * F / r, rel=1e-4)
    left, right = slopes(d, 1.5 / F)
    assert left == pytest.approx(right, rel=1e-4)


def test_other_kink_times():
    n = 2
    np.testing.assert_allclose(np.asarray(mj.kink_times(drive(waveform="triangle"), n)),
                               [0.0, 0.05, 0.1, 0.15, 0.2, 0.25], rtol=1e-14, atol=1e-16)
    assert mj.kink_times(drive(waveform="sine"), n).shape == (0,)
    d = drive(waveform="arbitrary", samples=jnp.array([0.0, 1.0, 0.5, 0.25]))
    kt = np.asarray(mj.kink_times(d, n))
    np.testing.assert_allclose(kt, np.arange(4 * (n + 1)) / (4 * F), rtol=1e-14, atol=1e-16)
    # a triangle's corner at phase 1/2
    left, right = slopes(drive(waveform="triangle"), 0.5 / F)
    assert left == pytest.approx(2 * (I_MAX - I_MIN) * F, rel=1e-4)
    assert right == pytest.approx(-2 * (I_MAX - I_MIN) * F, rel=1e-4)


@pytest.mark.parametrize("waveform", ["triangle", "sine"])
def test_simulate_with_other_waveforms(waveform):
    design = mj.Design(drive=mj.Drive(waveform=waveform))
    sim = jitted_simulate(2, 8)(design)
    assert int(sim.status) == 0
    assert np.all(np.isfinite(np.asarray(sim.slider_position)))
    # the saved current is the drive's current at the saved times
    np.testing.assert_allclose(np.asarray(sim.current), np.asarray(mj.current(sim.t, design.drive)), rtol=1e-14)
    assert float(jnp.max(sim.current)) <= design.drive.current_max + 1e-12


def test_arbitrary_sawtooth_samples_reproduce_the_sawtooth():
    """Samples k/99, k = 0..99, interpolated periodically ARE the saw-tooth with rise_fraction 0.99
    (rise over 99/100 of the period, fall back to 0 over the last 1/100), so both must step alike."""
    n = 100
    samples = jnp.arange(n) / (n - 1.0)
    ref = mj.set_params(mj.Design(), **{"drive.rise_fraction": 0.99})
    arb = mj.Design(drive=mj.Drive(waveform="arbitrary", samples=samples))
    t = jnp.linspace(0.0, 0.3, 3001)
    np.testing.assert_allclose(np.asarray(mj.current(t, arb.drive)), np.asarray(mj.current(t, ref.drive)),
                               rtol=1e-12, atol=1e-12)
    sim = jitted_simulate(3, 1)(arb)
    assert int(sim.status) == 0
    want = short_run(ref)
    assert int(want.status) == 0 and float(want.steady_step) > 0
    np.testing.assert_allclose(np.asarray(sim.steps), np.asarray(want.steps), rtol=1e-4)
