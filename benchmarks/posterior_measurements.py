"""Which measurement would pin which direction of the paper calibration: the Laplace posterior's
widths at preset zhao2018 with the paper's data, and with hypothetical measurements added.

    python benchmarks/posterior_measurements.py [--sigma-nm 52] [--resistance-percent 1]

The data Jacobian (log-values, ``calibrate.fit.identifiability``'s) of the paper's targets at the
zhao2018 values, then of the same plus each hypothetical measurement: steps at 4 A at 20, 50 and
80 Hz; steps at 1, 2 and 3 A at 10 Hz; steps at 0.4 A at 50 and 120 Hz; the coil resistance
measured to a percent (a row 1 / 0.01 on log R). For each, the posterior's sd of every log-value
(``calibrate.posterior``'s precision J^T J + prior) and the singular values of J. Linear: it says
what the data would pin near the optimum, not what a full posterior would show.
docs/calibration.md ("Posterior", "Which measurement pins which direction") quotes its output.
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import msidm_jax as mj  # noqa: E402
from msidm_jax.calibrate import posterior  # noqa: E402
from msidm_jax.calibrate import problem as cp  # noqa: E402
from msidm_jax.calibrate.run import paper_problem, static_options  # noqa: E402

EXTRA = {
    "paper data": (),
    "+ steps at 4 A, 20/50/80 Hz": ((4.0, 20.0), (4.0, 50.0), (4.0, 80.0)),
    "+ steps at 1/2/3 A, 10 Hz": ((1.0, 10.0), (2.0, 10.0), (3.0, 10.0)),
    "+ steps at 0.4 A, 50/120 Hz": ((0.4, 50.0), (0.4, 120.0)),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigma-nm", type=float, default=52.0)
    ap.add_argument("--resistance-percent", type=float, default=1.0)
    ap.add_argument("--preset", default="zhao2018", help="a preset calibrated to the paper (default zhao2018; the "
                    "docs' numbers are of zhao2018_lugre)")
    args = ap.parse_args(argv)
    base = mj.set_params(mj.preset("paper"), **static_options(mj.preset(args.preset)))  # the preset's physics
    paper = paper_problem(base)
    values = cp.current_values(paper, mj.preset(args.preset))
    lo = np.array([p.lo for p in paper.parameters])
    hi = np.array([p.hi for p in paper.parameters])
    _, s0 = posterior.prior_log(lo, hi)
    # every hypothetical step in one problem, one Jacobian: rows are picked per scenario
    extra = [c for conds in EXTRA.values() for c in conds]
    steps = paper.targets.steps + tuple(cp.StepTarget(i, f, 0.0, args.sigma_nm * 1e-9) for i, f in extra)
    problem = cp.Problem(base=base, parameters=paper.parameters, n_cycles=paper.n_cycles,
                         n_transient=paper.n_transient, targets=cp.Targets(steps=steps, stick_slip=paper.targets.stick_slip))
    jac = np.asarray(jax.jit(jax.jacfwd(lambda lv: cp.data_residuals(problem, jnp.exp(lv))[0]))(jnp.log(values)))
    n_paper_steps = len(paper.targets.steps)
    stick = jac[len(steps):]
    rows_paper = np.vstack([jac[:n_paper_steps], stick])
    r_row = np.zeros((1, len(values)))
    r_row[0, paper.names.index("coil.resistance")] = 100.0 / args.resistance_percent
    scenarios, k = {}, n_paper_steps
    for name, conds in EXTRA.items():
        scenarios[name] = np.vstack([rows_paper, jac[k:k + len(conds)]])
        k += len(conds)
    scenarios[f"+ coil resistance measured to {args.resistance_percent:g} %"] = np.vstack([rows_paper, r_row])
    scenarios["all of the above"] = np.vstack([rows_paper, jac[n_paper_steps:len(steps)], r_row])
    short = [n.split(".")[-1] for n in paper.names]
    print("posterior sd of each log-value (prior: " + ", ".join(f"{s:.2f}" for s in s0) + ")\n")
    print("| data | " + " | ".join(short) + " | singular values of J |")
    print("|---|" + "---:|" * len(short) + "---|")
    for name, j in scenarios.items():
        sd = np.sqrt(np.diag(np.linalg.inv(j.T @ j + np.diag(1 / s0 ** 2))))
        sv = np.linalg.svd(j, compute_uv=False)
        print(f"| {name} | " + " | ".join(f"{x:.3f}" for x in sd) + " | " + ", ".join(f"{x:.3g}" for x in sv if x > 1e-6 * sv[0]) + " |")


if __name__ == "__main__":
    main()
