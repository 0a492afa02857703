"""``msidm calibrate``: fit the values the paper does not give to its results, or a model to your data.

    msidm calibrate [--out DIR]                                  # the paper's reported results
    msidm calibrate --data FILE.csv [--preset P] [--fit NAME ...] [--out DIR]
    ... [--draws N] [--sampler laplace|nuts] [--chains N] [--warmup N] [--draw-check weights|reject|none]

Writes DIR/preset.toml (usable as ``--preset DIR/preset.toml`` by every command),
DIR/posterior.json (draws of the fitted values, ``calibrate.posterior``), calibration.md, calibration.json and identifiability.png (docs/calibration.md).
"""

from __future__ import annotations

import dataclasses
import math

from ._common import EXIT_CARE, EXIT_OK, UserError, finish, int_at_least, non_negative_int, positive_int


def add_parser(sub):
    from ..calibrate.problem import PARAMETERS

    c = sub.add_parser("calibrate", help="fit unknown parameters to the paper's results or to measured data")
    c.add_argument("--data", metavar="FILE.csv", help="measured step table or displacement trajectory "
                                                       "(docs/calibration.md); default: the paper's reported results")
    c.add_argument("--preset", default=None, metavar="NAME|FILE.toml",
                   help="base design: for --data (default zhao2018); for the paper fit its physics and the first "
                        "start at its values (default: paper with the default physics, current amplifier and "
                        "coil.eddy = diffusion, started from the middle of every range; --preset zhao2018 "
                        "re-fits the shipped preset from its own values)")
    c.add_argument("--fit", nargs="+", metavar="NAME", choices=sorted(PARAMETERS),
                   help="parameters to fit to --data (default: coil.return_permeability "
                        "mechanics.prestress_stiffness mechanics.rod_damping)")
    c.add_argument("--starts", type=positive_int, default=4, metavar="N",
                   help="Levenberg-Marquardt starts (default 4)")
    c.add_argument("--cycles", type=int_at_least(3), default=8, metavar="N",
                   help="drive cycles simulated per step target, at least 3; the first min(3, N/2) are left out "
                        "as start-up (default 8)")
    c.add_argument("--seed", type=non_negative_int, default=0, metavar="N",
                   help="random seed of the starts after the first (default 0)")
    c.add_argument("--draws", type=positive_int, default=1000, metavar="N",
                   help="draws of the posterior written to DIR/posterior.json, which --posterior options read; with "
                        "--sampler nuts the total over the chains (default 1000)")
    c.add_argument("--sampler", choices=("laplace", "nuts"), default="laplace",
                   help="laplace: the Laplace approximation at the optimum (data Jacobian plus prior, cheap); nuts: "
                        "NUTS on the exact posterior through the simulator's gradients, warm-started from it (needs "
                        "pip install 'msidm_jax[uq]'; ~2 s of CPU per gradient on the paper problem, days at the "
                        "defaults: docs/calibration.md) (default laplace)")
    c.add_argument("--chains", type=int_at_least(2), default=4, metavar="N",
                   help="NUTS chains, at least 2 (R-hat compares them) (default 4)")
    c.add_argument("--warmup", type=non_negative_int, default=100, metavar="N",
                   help="NUTS step-size adaptation steps per chain before its draws (default 100)")
    c.add_argument("--draw-check", choices=("weights", "reject", "none"), default="weights",
                   help="with --sampler laplace, its draws simulated through the engine: weights keeps them with "
                        "importance weights (exact over Laplace density), reject also drops those that break a "
                        "one-sided stick-slip condition, none skips the check (default weights)")
    c.add_argument("--adapt", type=non_negative_int, default=0, metavar="N",
                   help="with --sampler laplace and --draw-check weights: N rounds of adaptive importance sampling "
                        "after the check: each round a normal refitted to the weighted draws and 1 x --draws new "
                        "draws simulated (one check's cost); every draw is kept, weighed against the mixture of "
                        "the proposals (default 0)")
    c.add_argument("--out", default="calibration", metavar="DIR", help="output folder (default ./calibration)")
    c.set_defaults(func=cmd_calibrate)
    return c


def cmd_calibrate(args):
    from .._validation import enable_x64

    if args.data is None and args.fit:
        raise UserError("--fit needs --data: the paper calibration fits its own parameter set")
    if args.adapt and (args.sampler != "laplace" or args.draw_check != "weights"):
        raise UserError(f"argument --adapt: {args.adapt} rounds need --sampler laplace and --draw-check weights "
                        f"(given --sampler {args.sampler}, --draw-check {args.draw_check})")
    if args.sampler == "nuts":
        from ..calibrate.sampler import require_uq

        try:
            require_uq()  # before the fit: an hour of fitting is not lost to a missing package
        except RuntimeError as exc:
            raise UserError(f"--sampler nuts: {exc}") from None
    enable_x64()
    from .._params import preset
    from ..calibrate import run
    from ..calibrate.data import describe, load_data

    if args.data is None:
        base = None if args.preset is None else preset(args.preset)
        problem = run.paper_problem(base, n_cycles=args.cycles)
        if base is not None:  # the first start at the preset's own values (the others random, seeded)
            problem = dataclasses.replace(problem, start_from_base=True)
        name, description = "zhao2018", "paper preset calibrated to Zhao (2018)'s reported results"
    else:
        data = load_data(args.data)  # validated: errors name the row and column
        if not args.quiet:
            print(f"msidm calibrate: {describe(data)}")
        base = preset(args.preset or "zhao2018")
        try:
            problem = run.data_problem(data, base, tuple(args.fit) if args.fit else run.DEFAULT_DATA_FIT,
                                       n_cycles=args.cycles)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        name, description = "calibrated", f"{args.preset or 'zhao2018'} calibrated to {args.data}"
    lines = []
    result, _, _, _ = run.run_calibration(problem, args.out, starts=args.starts, seed=args.seed, preset_name=name,
                        description=description, frequency_scan=args.data is None, n_draws=args.draws,
                        sampler=args.sampler, chains=args.chains, warmup=args.warmup, draw_check=args.draw_check,
                        adapt_rounds=args.adapt,
                        log=calibration_log(args.progress, args.quiet, lines))
    if args.quiet and lines:
        print(lines[-1])  # the last line of the log: what was written where
    return finish("calibrate", *calibration_outcome(result))


def calibration_outcome(result):
    """(exit code, reason): ``EXIT_CARE`` when the best start did not converge (its values are the
    last Levenberg-Marquardt iterate, not a minimum) or no start has a finite cost."""
    best = min(result.starts, key=lambda s: s["cost"])
    if not math.isfinite(best["cost"]):
        return EXIT_CARE, "no start reached a finite cost (every start's simulation failed)"
    if not best["converged"]:
        return EXIT_CARE, (f"the best start (cost {best['cost']:.4g}) did not converge in {best['steps']} "
                           "Levenberg-Marquardt steps: its values are not a minimum")
    return EXIT_OK, None


def calibration_log(progress, quiet, lines):
    """The log for ``run_calibration``: everything with progress; without it, all but the
    per-start lines of the fit (``calibrate.fit``: "  start k/N: cost ...") and the sampler's progress
    lines ("  nuts: ..."); ``quiet``: collected
    into ``lines``, of which the command prints the last."""
    if quiet:
        return lines.append
    if progress:
        return print
    return lambda msg: None if str(msg).startswith(("  start ", "  nuts: ")) else print(msg)
