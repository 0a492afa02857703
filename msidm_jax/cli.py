"""The ``msidm`` command line: ``params`` and ``simulate``.

User errors (unknown parameter, out-of-range value, malformed number, unreadable file) exit
with status 2 and one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys

import numpy as np


class UserError(Exception):
    """An error in what the user asked for: reported in one line, exit status 2."""


def _enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)


def _parse_set(items):
    values = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise UserError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            values[name.strip()] = float(text)
        except ValueError:
            raise UserError(f"--set {name.strip()}: {text!r} is not a number") from None
    return values


def build_design(preset_name, sets, current=None, frequency=None, waveform=None, spring=None):
    """A validated design from a preset, ``--set`` overrides and the shortcut options."""
    from ._params import preset, set_params

    design = preset(preset_name)
    values = dict(sets)
    for name, value in [("drive.current_max", current), ("drive.frequency", frequency),
                        ("drive.waveform", waveform), ("mechanics.spring_arrangement", spring)]:
        if value is not None:
            values[name] = value
    return set_params(design, **values) if values else design


def cmd_params(args):
    from ._params import parameter_table

    rows = parameter_table(build_design(args.preset, {}))
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    width = max(len(r["name"]) for r in rows)
    for r in rows:
        print(f"{r['name']:<{width}}  {r['value']:<12.6g} {r['unit']:<7} {r['range']:<18} {r['source']}")


def _summary(sim, design, n_transient):
    from ._simulate import STATUS_MESSAGES

    status = int(sim.status)
    return {
        "status": STATUS_MESSAGES.get(status, f"failed ({status})"),
        "status_code": status,
        "current_max_A": float(design.drive.current_max),
        "current_min_A": float(design.drive.current_min),
        "frequency_Hz": float(design.drive.frequency),
        "cycles": int(np.size(sim.steps)),
        "transient_cycles": n_transient,
        "steps_m": [float(s) for s in np.asarray(sim.steps)],
        "steady_step_m": float(sim.steady_step),
        "mean_velocity_m_s": float(sim.mean_velocity),
        "backward_slip_m": [float(s) for s in np.asarray(sim.backward_slip)],
        "solver_steps": int(sim.num_steps),
    }


TRAJECTORY_COLUMNS = [
    ("time_s", "t"), ("current_A", "current"),
    ("slider_position_m", "slider_position"), ("slider_velocity_m_s", "slider_velocity"),
    ("counter_mass_position_m", "counter_position"), ("counter_mass_velocity_m_s", "counter_velocity"),
    ("rod_force_N", "rod_force"), ("friction_force_N", "friction_force"),
]


def write_trajectory(path, sim):
    cols = [np.asarray(getattr(sim, attr)) for _, attr in TRAJECTORY_COLUMNS]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([name for name, _ in TRAJECTORY_COLUMNS])
        for row in zip(*cols):
            w.writerow([f"{v:.12g}" for v in row])


def plot_trajectory(path, sim, summary):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(sim.t)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(t, np.asarray(sim.slider_position) * 1e6, color="C0", label="slider")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("slider displacement (µm)", color="C0")
    ax2 = ax.twinx()
    ax2.plot(t, np.asarray(sim.current), color="C1", lw=0.8, alpha=0.7, label="current")
    ax2.set_ylabel("coil current (A)", color="C1")
    ax.set_title(f"{summary['current_max_A']:g} A, {summary['frequency_Hz']:g} Hz: "
                 f"steady step {summary['steady_step_m'] * 1e9:.1f} nm ({summary['status']})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cmd_simulate(args):
    if args.cycles < 2:
        raise UserError(f"--cycles = {args.cycles} must be at least 2 (the first cycle is the start-up transient)")
    if args.samples_per_cycle < 1:
        raise UserError(f"--samples-per-cycle = {args.samples_per_cycle} must be at least 1")
    design = build_design(args.preset, _parse_set(args.set), args.current, args.frequency,
                          args.waveform, args.spring_arrangement)
    _enable_x64()
    from ._simulate import simulate

    sim = simulate(design, args.cycles, samples_per_cycle=args.samples_per_cycle, n_transient=1,
                   solver=args.solver, rtol=args.rtol, atol=args.atol)
    summary = _summary(sim, design, 1)
    if args.trajectory:
        write_trajectory(args.trajectory, sim)
    if args.plot:
        plot_trajectory(args.plot, sim, summary)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"status            {summary['status']}")
        print(f"drive             {summary['current_min_A']:g}-{summary['current_max_A']:g} A, "
              f"{summary['frequency_Hz']:g} Hz, {summary['cycles']} cycles")
        print(f"steady step       {summary['steady_step_m'] * 1e9:.3f} nm")
        print(f"mean velocity     {summary['mean_velocity_m_s'] * 1e6:.4f} µm/s")
        print("steps (nm)        " + " ".join(f"{s * 1e9:.2f}" for s in summary["steps_m"]))
        print("backward slip (nm) " + " ".join(f"{s * 1e9:.2f}" for s in summary["backward_slip_m"]))
    return 0 if summary["status_code"] == 0 else 1


def _positive_int(text):
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _number(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UserError(message)


def make_parser():
    from ._params import PRESETS
    from ._simulate import SOLVERS

    p = _Parser(prog="msidm", description="Magnetostrictive impact drive mechanism simulator (SI units).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    q = sub.add_parser("params", help="list every parameter with value, unit, range and provenance")
    q.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_params)

    s = sub.add_parser("simulate", help="simulate one design for N drive cycles")
    s.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    s.add_argument("--current", type=_number, help="peak current, A (sets drive.current_max)")
    s.add_argument("--frequency", type=_number, help="drive frequency, Hz (sets drive.frequency)")
    s.add_argument("--cycles", type=_positive_int, default=10)
    s.add_argument("--waveform", choices=["sawtooth", "triangle", "sine"], help="drive waveform (default sawtooth)")
    s.add_argument("--spring-arrangement", choices=["parallel", "series"],
                   help="prestress spring with the rod (default parallel; series is eq. 10 as printed)")
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="set any parameter by dotted name (SI)")
    s.add_argument("--json", action="store_true", help="print the results as JSON")
    s.add_argument("--trajectory", metavar="FILE.csv", help="write the time series as CSV")
    s.add_argument("--plot", metavar="FILE.png", help="plot displacement and current against time")
    s.add_argument("--samples-per-cycle", type=_positive_int, default=200)
    s.add_argument("--solver", default="tsit5", choices=sorted(SOLVERS))
    s.add_argument("--rtol", type=_number, default=1e-8)
    s.add_argument("--atol", type=_number, default=1e-12)
    s.set_defaults(func=cmd_simulate)

    from .sweep import add_sweep_parser  # msidm sweep CONFIG.toml (msidm_jax/sweep.py)

    add_sweep_parser(sub)

    from .optimize import add_parser as add_optimize_parser  # msidm optimize CONFIG.toml (msidm_jax/optimize.py)

    add_optimize_parser(sub)

    return p


def main(argv=None):
    from ._params import ParameterError

    try:
        args = make_parser().parse_args(argv)
        return args.func(args) or 0
    except (UserError, ParameterError) as exc:
        print(f"msidm: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except OSError as exc:
        print(f"msidm: error: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("msidm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
