"""What the commands share: the user-error type, argument types, the verbosity switch and the exit codes.

Exit codes (README, "Command line"), the same for every command:

- 0 ``EXIT_OK``: finished, nothing to flag.
- 1 ``EXIT_FAILED``: the run failed, no result (``simulate`` status 1 or 2).
- 2 ``EXIT_USAGE``: bad input: unknown option or parameter, out-of-range value, malformed file,
  unreadable or unwritable path; one line, nothing run.
- 5 ``EXIT_CARE``: finished, but the result needs care (one line on stderr says why): a
  ``simulate`` status other than ok or a broken validity limit, failed sweep lanes, optimizer constraints not met on the
  verified design, the paper's numbers missed by ``reproduce``, a calibration whose best start did
  not converge, a sensitivity study with base points left out of an output's indices.
- 130 ``EXIT_INTERRUPTED``: interrupted (Ctrl-C).

5 is the first code above the result statuses a run can report (``_metrics.STATUS_MESSAGES`` 0-4 and
``_load.STALL_STATUS`` 0-3), so an exit code is never mistaken for one of them.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_CARE = 5
EXIT_INTERRUPTED = 130
EXIT_CODES = {EXIT_OK: "ok", EXIT_FAILED: "the run failed (no result)", EXIT_USAGE: "bad input (usage)",
              EXIT_CARE: "finished; the result needs care", EXIT_INTERRUPTED: "interrupted"}


class UserError(Exception):
    """An error in what the user asked for: reported in one line, exit status 2."""


def int_at_least(minimum, name=None):
    """An argparse type: an integer >= ``minimum``, refused at parse time otherwise (exit status 2,
    ``argument --flag: ...``)."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} must be an integer >= {minimum}")
        return value

    parse.__name__ = name or f"int_at_least_{minimum}"
    return parse


positive_int = int_at_least(1, "positive_int")
non_negative_int = int_at_least(0, "non_negative_int")


def power_of_two(text):
    """An argparse type: an integer power of 2, at least 2 (a Sobol' sequence's balanced sizes)."""
    value = int_at_least(2)(text)
    if value & (value - 1):
        raise argparse.ArgumentTypeError(f"{value} must be a power of 2 (2, 4, 8, ...)")
    return value


def number(text):
    """An argparse type: any float (ranges are checked by ``set_params``, which names the parameter)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def positive_float(text):
    """An argparse type: a finite float > 0."""
    value = number(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number > 0")
    return value


class Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UserError(message)


# --- verbosity: one switch for every command ------------------------------------------------

def add_verbosity(parser):
    """``--progress/--no-progress`` and ``--quiet``, the same on every command."""
    g = parser.add_argument_group("output")
    g.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress display on long runs: a bar, or the optimizer's and the fit's per-step log "
                        "(default: on when stderr is a terminal and CI is not set)")
    g.add_argument("--quiet", action="store_true",
                   help="no progress and only the essential result lines (warnings and the exit-status line stay)")
    return parser


def default_progress():
    """Progress on by default where someone watches: stderr a terminal and ``CI`` not set."""
    return bool(sys.stderr.isatty() and not os.environ.get("CI"))


def resolve_verbosity(args):
    """Turn ``args.progress`` (None, True, False) into a bool, with ``--quiet`` meaning no progress."""
    if getattr(args, "quiet", False) and args.progress:
        raise UserError("--quiet and --progress contradict each other (--quiet turns progress off)")
    if args.quiet:
        args.progress = False
    elif args.progress is None:
        args.progress = default_progress()
    return args


# --- exit status -----------------------------------------------------------------------------

def finish(command, code, reason=None):
    """Return ``code``; for a code other than 0, print the one line that says why on stderr."""
    if code != EXIT_OK and reason:
        what = "needs care" if code == EXIT_CARE else "failed"
        print(f"msidm {command}: {what} (exit {code}): {reason}", file=sys.stderr)
    return code


# --- a calibration's posterior: the same three flags on simulate, sweep and reproduce ---------

POSTERIOR_SOURCES = ("a posterior.json that msidm calibrate writes, or a preset with a shipped posterior: zhao2018; "
                     "draws with importance weights are resampled in proportion to them")


def add_posterior_options(parser, use, draws_help, *, lowest=1, seed=True, seed_default=None):
    """``--posterior FILE|PRESET`` (help: ``use``, then what it accepts), ``--draws N`` (at least
    ``lowest``; help ``draws_help``) and, with ``seed``, ``--seed N`` (default ``seed_default``)."""
    parser.add_argument("--posterior", metavar="FILE|PRESET", help=f"{use} ({POSTERIOR_SOURCES})")
    parser.add_argument("--draws", type=int_at_least(lowest), metavar="N", help=draws_help)
    if seed:
        parser.add_argument("--seed", type=int_at_least(0), default=seed_default, metavar="N",
                            help="which draws, when --draws is below the posterior's count or its draws carry "
                                 "importance weights (the resampling's seed), integer >= 0 (default 0)")


def load_posterior(spec, draws=None, option="--posterior", lowest=1):
    """The posterior of ``--posterior FILE|PRESET`` (``uncertainty.resolve_posterior``), refused in
    one line (exit 2) if unreadable, or if ``draws`` exceeds the draws it holds."""
    from ..uncertainty import resolve_posterior

    try:
        post = resolve_posterior(spec)
    except (OSError, ValueError) as exc:
        raise UserError(f"argument {option}: {exc}") from None
    if draws is not None and draws > post.n_draws:
        raise UserError(f"argument --draws: {draws} is outside the allowed range [{lowest}, {post.n_draws}] "
                        f"(the posterior holds {post.n_draws} draws)")
    return post


def build_design(preset_name, sets, current=None, frequency=None, waveform=None, spring=None, amplifier=None,
                 winding=None, friction_model=None, coupling=None, eddy=None):
    """A validated design from a preset, ``--set`` overrides and the shortcut options."""
    from .._params import preset, set_params

    design = preset(preset_name)
    values = dict(sets)
    for name, value in [("drive.current_max", current), ("drive.frequency", frequency),
                        ("drive.waveform", waveform), ("mechanics.spring_arrangement", spring),
                        ("amplifier.mode", amplifier), ("winding.mode", winding),
                        ("friction.model", friction_model), ("material.coupling", coupling),
                        ("coil.eddy", eddy)]:
        if value is not None:
            values[name] = value
    return set_params(design, **values) if values else design
