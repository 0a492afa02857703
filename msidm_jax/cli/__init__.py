"""The ``msidm`` command line: ``reproduce``, ``params``, ``simulate``, ``sweep``, ``optimize``, ``calibrate``,
``validate``, ``sensitivity``.

One module per command, each with ``add_parser(subparsers)`` and its ``cmd_*`` function. This
package is the top layer: only the console-script entry point imports it, nothing in
``msidm_jax`` does. User errors (unknown parameter, out-of-range value, malformed number, bad
configuration, unreadable or unwritable file) exit with status 2 and one line on stderr, never a
traceback.
"""

from __future__ import annotations

import sys

from ._common import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, Parser, UserError, add_verbosity, resolve_verbosity


def make_parser():
    from . import calibrate, optimize, params, reproduce, sensitivity, simulate, sweep, validate

    p = Parser(prog="msidm", description="Magnetostrictive impact drive mechanism simulator (SI units).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser, metavar="COMMAND",
                           help="what to do (msidm COMMAND --help for its options)")
    for command in (reproduce, params, simulate, sweep, optimize, calibrate, validate, sensitivity):
        add_verbosity(command.add_parser(sub))  # the same verbosity options on every command
    return p


def main(argv=None):
    from .._params import ParameterError
    from .._validation import ConfigError

    try:
        args = resolve_verbosity(make_parser().parse_args(argv))
        return args.func(args) or EXIT_OK
    except (UserError, ParameterError, ConfigError) as exc:
        print(f"msidm: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        return EXIT_OK
    except OSError as exc:
        print(f"msidm: error: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("msidm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


__all__ = ["main", "make_parser", "UserError"]
