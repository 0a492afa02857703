"""``msidm optimize CONFIG.toml --out DIR``: optimize a design from a TOML config."""

from __future__ import annotations

import dataclasses
import os

from .._validation import ConfigError, enable_x64
from ._common import EXIT_CARE, EXIT_OK, finish, non_negative_int, positive_int


def add_parser(sub):
    """Add the ``optimize`` subcommand to the CLI's subparsers."""
    o = sub.add_parser("optimize", help="optimize a design from a TOML config (configs/optimize/*.toml)")
    o.add_argument("config", metavar="CONFIG.toml", help="optimization problem (docs/optimization.md)")
    o.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    o.add_argument("--steps", type=non_negative_int, metavar="N",
                   help="override optimizer.steps (Adam steps; 0 verifies the starting design)")
    o.add_argument("--starts", type=positive_int, metavar="N",
                   help="override optimizer.starts (per Pareto weight for [pareto])")
    o.set_defaults(func=cmd_optimize)
    return o


def outcome(summary):
    """(exit code, reason) for a finished optimization: 5 if a constraint is not met, or an enforced
    validity limit is broken, on a verified design (each Pareto point counts), else 0."""
    unmet, broken = [], []
    for o in summary["optimized"]:
        met = o["constraints_met"]
        labels = list(o["terms"])[len(o["terms"]) - len(met):]  # the terms: objectives, then constraints
        if len(labels) != len(met):  # labels repeated: the terms dict merged them
            labels = [f"constraint {j + 1}" for j in range(len(met))]
        unmet += [label for label, ok in zip(labels, met) if not ok]
        broken += list(o.get("limits", {}).get("broken", ()))
    why = []
    if unmet:
        why.append("constraint(s) not met on the verified design: " + "; ".join(dict.fromkeys(unmet)))
    if broken:
        why.append("validity limit(s) broken on the verified design: " + ", ".join(dict.fromkeys(broken)))
    return (EXIT_CARE, "; ".join(why)) if why else (EXIT_OK, None)


def cmd_optimize(args):
    from ..optimize import load_config, run_problem

    problem = load_config(args.config)
    over = {k: getattr(args, k) for k in ("steps", "starts") if getattr(args, k) is not None}
    try:
        problem = dataclasses.replace(problem, **over)  # validated again on construction
    except ConfigError as exc:
        raise exc.located("command line (--steps/--starts)") from None
    enable_x64()
    summary = run_problem(problem, args.out, log=None if args.quiet else print, progress=args.progress)
    print(f"wrote {', '.join(sorted(os.listdir(args.out)))} to {args.out}")
    return finish("optimize", *outcome(summary))
