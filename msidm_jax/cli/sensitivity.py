"""``msidm sensitivity``: Sobol' first- and total-order indices of the step, the speed and the stall load.

    msidm sensitivity --box FILE.toml [--samples N] [--seed N] [--out DIR]
    msidm sensitivity --posterior FILE.json|PRESET [--preset P] [--drive A:HZ ...] [--stall-drive A:HZ ...]
                      [--samples N] [--out DIR]

Over a design-space box (which design variables matter most; sweeps/sensitivity_box.toml) or over
the calibration's posterior in its whitened coordinates (which model uncertainties dominate a
prediction). Writes DIR/sensitivity.md (the tables), sensitivity.json, samples.nc (every sample's
inputs and outputs) and sensitivity.png (S1 and ST bars with their confidence intervals);
docs/sensitivity.md. A command of its own: its input is a box or a posterior, not a sweep's grid.
"""

from __future__ import annotations

import argparse
import math
import sys

from ._common import EXIT_CARE, EXIT_OK, UserError, finish, non_negative_int, positive_int, power_of_two


def drive_point(text):
    """An argparse type: ``CURRENT:FREQUENCY`` (A, Hz), the frequency a finite number > 0 (the current is
    checked against its range by ``set_params``)."""
    current, sep, frequency = text.partition(":")
    try:
        i, f = float(current), float(frequency)
    except ValueError:
        i = f = math.nan
    if not sep or not (math.isfinite(i) and math.isfinite(f) and f > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be CURRENT:FREQUENCY (A:Hz), e.g. 4:10")
    return i, f


def add_parser(sub):
    s = sub.add_parser("sensitivity", help="Sobol' indices of the step, speed and stall load over a design box "
                                           "or the calibration's posterior")
    what = s.add_mutually_exclusive_group(required=True)
    what.add_argument("--box", metavar="FILE.toml",
                      help="a design-space box: the factors, their ranges and scales (sweeps/sensitivity_box.toml; "
                           "docs/sensitivity.md)")
    what.add_argument("--posterior", metavar="FILE.json|PRESET",
                      help="a posterior file (msidm calibrate's posterior.json) or a preset with a shipped posterior "
                           "(zhao2018): the indices over its whitened coordinates")
    s.add_argument("--preset", metavar="NAME|FILE.toml",
                   help="with --posterior: the design whose fitted values the posterior replaces (default: the "
                        "posterior's preset, else zhao2018)")
    s.add_argument("--drive", nargs="+", type=drive_point, metavar="A:HZ",
                   help="with --posterior: drive points, peak current and frequency (default 0.4:10 4:10 4:120)")
    s.add_argument("--stall-drive", nargs="*", type=drive_point, metavar="A:HZ",
                   help="with --posterior: the drive points (among --drive) of the stall load (default those of "
                        "0.4:10 and 4:10 that are drive points; none: no stall load)")
    s.add_argument("--no-stall", action="store_true", help="leave the stall load out (its search is most of the cost)")
    s.add_argument("--samples", type=power_of_two, metavar="N",
                   help="base points N, a power of 2: N (k + 2) samples for k factors (default: the box's; 128 for "
                        "a posterior)")
    s.add_argument("--seed", type=non_negative_int, metavar="N", help="seed of the scrambled Sobol' sequence and the "
                                                                       "bootstrap (default: the box's, or 0)")
    s.add_argument("--resamples", type=positive_int, default=200, metavar="N",
                   help="bootstrap resamples of the confidence intervals (default 200)")
    s.add_argument("--devices", type=positive_int, default=1, metavar="N",
                   help="JAX CPU devices to deal the lanes to, each running its share as its own computation "
                        "(default 1: on a shared or loaded machine a second device only adds a compile)")
    s.add_argument("--out", default="sensitivity", metavar="DIR", help="output folder (default ./sensitivity)")
    s.set_defaults(func=cmd_sensitivity)
    return s


def outcome(res):
    """(exit code, reason): 5 where base points were left out of an output's indices (a failed lane, a
    stall load not bracketed) or an index is not finite, else 0."""
    import numpy as np

    bad = []
    for i, o in enumerate(res.outputs):
        for c, case in enumerate(res.cases):
            if res.n_used[i, c] == 0 and res.n_dropped[i, c] == 0:
                continue  # not computed at this case
            if res.n_dropped[i, c]:
                bad.append(f"{o} at {case}: {res.n_dropped[i, c]} of {res.n_base} base points left out "
                           f"(a failed lane or an unbracketed stall load in their block)")
            elif not np.all(np.isfinite(res.ST[i, c])):
                bad.append(f"{o} at {case}: indices not finite (a constant output?)")
    return (EXIT_CARE, "; ".join(bad)) if bad else (EXIT_OK, None)


def summary_lines(res):
    """One line per output and case: the factors with the largest total-order indices."""
    import numpy as np

    from ..sensitivity import OUTPUTS

    lines = []
    for i, o in enumerate(res.outputs):
        for c, case in enumerate(res.cases):
            st = res.ST[i, c]
            if not np.any(np.isfinite(st)):
                continue
            top = [(res.factors[j], res.S1[i, c, j], st[j]) for j in np.argsort(-np.nan_to_num(st, nan=-1))[:3]]
            lines.append(f"{OUTPUTS[o][0]} ({case}): " + ", ".join(f"{f} ST {t:.2f} (S1 {s:.2f})" for f, s, t in top))
    return lines


def cmd_sensitivity(args):
    from .._validation import check_writable, enable_x64

    if args.box and (args.preset or args.drive or args.stall_drive is not None):
        raise UserError("--preset, --drive and --stall-drive go with --posterior (a box file names its preset)")
    from .. import sensitivity as sens

    # everything is validated before JAX starts or the output folder is made
    if args.box:
        box = sens.load_box(args.box)
        if args.no_stall:
            import dataclasses

            box = dataclasses.replace(box, outputs=tuple(o for o in box.outputs if o != "stall_load"))
    else:
        from .._params import preset, set_params

        post, preset_name = _posterior(args.posterior)
        design = preset(args.preset or preset_name)
        drive = tuple(args.drive) if args.drive else sens.DRIVE_POINTS
        if args.stall_drive is not None:
            stall = tuple(args.stall_drive)
        else:
            stall = tuple(p for p in sens.STALL_POINTS if p in drive) if not args.drive else drive
        missing = [p for p in stall if p not in drive]
        if missing:
            raise UserError(f"--stall-drive {missing[0][0]:g}:{missing[0][1]:g} is not one of the --drive points")
        for i, f in drive:  # a current outside its range is refused here (exit 2)
            set_params(design, **{"drive.current_max": i, "drive.frequency": f})
        # the speed at a drive point is step x frequency: its indices are the step's
        outputs = ("step", "log_staircase_index") + (() if args.no_stall or not stall else ("stall_load",))
    check_writable(args.out, folder=True)
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", args.devices)  # before the backend starts
    except RuntimeError:
        pass
    enable_x64()
    devices = jax.local_devices()[:args.devices]
    log = (lambda msg: print(f"msidm sensitivity: {msg}", file=sys.stderr, flush=True)) if args.progress else None
    if args.box:
        res = sens.box_sensitivity(box, samples=args.samples, seed=args.seed, devices=devices, n_resamples=args.resamples,
                                   log=log)
    else:
        res = sens.posterior_sensitivity(design, post, args.samples or 128, drive_points=drive, stall_points=stall,
                                         outputs=outputs, seed=args.seed or 0, devices=devices,
                                         n_resamples=args.resamples, name=args.posterior, log=log)
    paths = sens.save(res, args.out)
    if not args.quiet:
        for line in summary_lines(res):
            print(line)
        print(f"msidm sensitivity: {res.lanes['main']} engine lanes (one run) + {res.lanes['stall']} stall-search "
              f"lanes in {res.seconds['total']:.0f} s", file=sys.stderr)
    print(f"msidm sensitivity: wrote {paths['markdown']}, {paths['json']}, {paths['samples']}, {paths['figure']}")
    return finish("sensitivity", *outcome(res))


def _posterior(text):
    """(Posterior, the name of the preset it belongs to) of a file path or a preset's shipped posterior."""
    from pathlib import Path

    from ..calibrate import posterior as post

    if Path(text).suffix == ".json" or Path(text).exists():
        try:
            return post.load(text), "zhao2018"
        except (FileNotFoundError, ValueError) as exc:
            raise UserError(str(exc)) from None
    try:
        return post.preset_posterior(text), text
    except ValueError as exc:
        raise UserError(f"--posterior {text}: {exc}") from None
