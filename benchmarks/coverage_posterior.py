"""How often the Laplace posterior's 90 % intervals cover the truth, on synthetic data through the simulator.

    python benchmarks/coverage_posterior.py [--seeds 100] [--first-seed 0] [--sigma-nm 52] [--level 0.9]

``calibrate.coverage.synthetic_coverage`` on ``calibrate.coverage.synthetic_problem``: the return
path and the prestress of preset zhao2018_lugre at known values (45, 2.2e6 N/m), four steps (0.4, 1.6,
4 A at 40 Hz; 4 A at 80 Hz) plus Gaussian noise of sigma each, fitted seed after seed
(Levenberg-Marquardt), each fit's Laplace posterior (``calibrate.posterior.laplace``) asked for
its central interval. Prints, per parameter, the coverage with Wilson's 95 % interval and the mean
of z^2 (z: fitted minus true log-value in posterior sigmas; 1 for a posterior of the right width).
docs/calibration.md ("Posterior", "Coverage") quotes its output.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from msidm_jax.calibrate import coverage  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--sigma-nm", type=float, default=52.0)
    ap.add_argument("--level", type=float, default=0.9)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    out = coverage.synthetic_coverage(coverage.synthetic_problem(args.sigma_nm * 1e-9), coverage.SYNTHETIC_TRUTH,
                                      range(args.first_seed, args.first_seed + args.seeds), level=args.level,
                                      log=print)
    seconds = time.perf_counter() - t0
    k = out["k"]
    print(f"\n{k} seeds ({args.first_seed}-{args.first_seed + k - 1}), sigma {args.sigma_nm:g} nm, "
          f"{100 * args.level:g} % intervals, {int(out['converged'].sum())} fits converged "
          f"(median {np.median(out['steps']):.0f} Levenberg-Marquardt steps), {seconds:.0f} s\n")
    print("| parameter | true | median interval (log width) | covered | coverage (Wilson 95 %) | mean z² |")
    print("|---|---:|---:|---:|---|---:|")
    for j, name in enumerate(out["names"]):
        hits = int(out["covered"][:, j].sum())
        lo, hi = coverage.binomial_interval(hits, k)
        width = np.median(np.log(out["upper"][:, j] / out["lower"][:, j]))
        print(f"| {name} | {out['true_values'][j]:g} | {width:.4f} | {hits}/{k} | {hits / k:.3f} ({lo:.3f}–{hi:.3f}) "
              f"| {np.mean(out['z'][:, j] ** 2):.3f} |")
    both = int(np.all(out["covered"], axis=1).sum())
    print(f"\nboth covered at once: {both}/{k}; binomial sd of a {args.level:g} coverage over {k} seeds: "
          f"{np.sqrt(args.level * (1 - args.level) / k):.3f}")


if __name__ == "__main__":
    main()
