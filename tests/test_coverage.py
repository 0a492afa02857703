"""The Laplace posterior's intervals against the truth on synthetic data, through the simulator
(calibrate.coverage; the full measurement, 100+ seeds, is benchmarks/coverage_posterior.py, its
numbers in docs/calibration.md)."""

import numpy as np
import pytest

from msidm_jax.calibrate import coverage


def test_wilson_interval():
    lo, hi = coverage.binomial_interval(90, 100)
    assert lo == pytest.approx(0.826, abs=1e-3) and hi == pytest.approx(0.945, abs=1e-3)
    assert coverage.binomial_interval(10, 10)[1] == pytest.approx(1.0)


def test_coverage_refuses_stick_slip_targets():
    from msidm_jax.calibrate.problem import StickSlip

    with pytest.raises(ValueError, match="step targets only"):
        coverage.synthetic_coverage(coverage.synthetic_problem(stick_slip=(StickSlip(4.0, 80.0, False),)),
                                    coverage.SYNTHETIC_TRUTH, [0])


@pytest.mark.slow  # ~1 minute: one compiled fit (Levenberg-Marquardt through the engine), 12 seeds
def test_laplace_intervals_cover_the_truth_on_synthetic_data():
    """12 seeds of 52 nm noise on four steps: every fit converges, the 90 % intervals cover each true
    value in at least 9 of 12 (a binomial(12, 0.9) falls below 9 with probability 2.6 %; a posterior
    half as wide as it should be covers 59 %, and passes this count with probability 20 %), and the z-scores
    have the width the posterior claims: the mean of z^2 over the 24 values (chi^2_24 / 24 for a
    right posterior) inside [0.41, 1.90], its 99 % range (a half-width posterior: ~4)."""
    seeds = range(12)
    out = coverage.synthetic_coverage(coverage.synthetic_problem(), coverage.SYNTHETIC_TRUTH, seeds)
    assert out["k"] == 12 and np.all(out["converged"])
    assert np.all(out["covered"].sum(axis=0) >= 9), out["covered"].sum(axis=0)
    z2 = float(np.mean(out["z"] ** 2))
    assert 0.41 < z2 < 1.90, z2
    # the fitted values scatter about the truth by the posterior's width, not more
    assert np.all(np.abs(out["z"]) < 4.0)
