"""``msidm simulate``: one design for N drive cycles; summary, trajectory CSV and plot."""

from __future__ import annotations

import csv
import json
import math
import sys

import numpy as np

from .._validation import atomic_write, check_writable, enable_x64
from ._common import EXIT_CARE, EXIT_FAILED, EXIT_OK, UserError, add_posterior_options, build_design, finish, \
    int_at_least, load_posterior, number, positive_float, positive_int

DEFAULT_DRAWS = 200  # --posterior's draws unless --draws says otherwise

TRAJECTORY_COLUMNS = [
    ("time_s", "t"), ("current_A", "current"),
    ("slider_position_m", "slider_position"), ("slider_velocity_m_s", "slider_velocity"),
    ("counter_mass_position_m", "counter_position"), ("counter_mass_velocity_m_s", "counter_velocity"),
    ("rod_force_N", "rod_force"), ("friction_force_N", "friction_force"),
]


def add_parser(sub):
    from .._params import PRESETS, STATIC_OPTIONS as OPT
    from .._simulate import SOLVERS

    s = sub.add_parser("simulate", help="simulate one design for N drive cycles")
    s.add_argument("--preset", default="zhao2018", metavar="NAME|FILE.toml",
                   help=f"base design: {', '.join(sorted(PRESETS))} or a preset file (default zhao2018, "
                        "the paper's device calibrated to its results)")
    s.add_argument("--current", type=number, help="peak current, A (sets drive.current_max)")
    s.add_argument("--frequency", type=positive_float, help="drive frequency, Hz, > 0 (sets drive.frequency)")
    s.add_argument("--cycles", type=int_at_least(2), default=10, metavar="N",
                   help="drive cycles to simulate, at least 2: the first is the start-up transient, the steady "
                        "step is the mean of the others (default 10)")
    s.add_argument("--waveform", choices=["sawtooth", "triangle", "sine"], help="drive waveform (default sawtooth)")
    s.add_argument("--spring-arrangement", choices=OPT["mechanics.spring_arrangement"],
                   help="prestress spring with the rod (default parallel; series is eq. 10 as printed)")
    s.add_argument("--amplifier", choices=OPT["amplifier.mode"],
                   help="coil driver: ideal current source, current- or voltage-controlled amplifier (sets amplifier.mode; "
                        "default: the preset's, zhao2018 current; the ideal source needs --eddy none or lumped)")
    s.add_argument("--winding", choices=OPT["winding.mode"],
                   help="coil turns, resistance and masses as given, or from the wire, window and mass budget "
                        "(sets winding.mode)")
    s.add_argument("--friction-model", choices=OPT["friction.model"],
                   help="friction law: LuGre (eq. 12, default), LuGre with speed-fading bristle damping, or "
                        "Dupont et al. 2002's elasto-plastic law (sets friction.model; docs/model.md)")
    s.add_argument("--coupling", choices=OPT["material.coupling"],
                   help="magnetomechanical coupling of the rod: none (default), or magnetoelastic: the rod's stress "
                        "in the magnetization (Villari) and a modulus that follows the magnetization (Delta-E) "
                        "(sets material.coupling; docs/model.md)")
    s.add_argument("--eddy", choices=OPT["coil.eddy"],
                   help="eddy currents in the rod and the body's tube wall: none, lumped (one shorted "
                        "secondary of the coil) or diffusion (the rod's lumped, the wall's flux diffusing through "
                        "its shells; an amplifier, not the ideal source) (sets coil.eddy; material.conductivity, "
                        "housing.conductivity; docs/model.md) (default: the preset's; zhao2018 diffusion, "
                        "zhao2018_lugre and paper none)")
    s.add_argument("--load", type=number, metavar="N",
                   help="axial load on the slider, N, positive against forward motion (sets load.force)")
    s.add_argument("--inclination", type=number, metavar="DEG",
                   help="pipe inclination, degrees, positive where forward motion climbs (sets load.inclination)")
    s.add_argument("--stall-load", action="store_true",
                   help="also find the stall load: the largest axial load at which the steady step is still forward")
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="set any parameter by dotted name (SI)")
    add_posterior_options(s, "also simulate the design under each draw of a calibration's posterior, as lanes of the "
                             "batch engine, and report each result as median and 5-95 %% interval over the draws, with "
                             "the share of draws that failed or lost stick-slip",
                          f"with --posterior: how many of its draws, 1 to the draws it holds (default {DEFAULT_DRAWS})")
    s.add_argument("--json", action="store_true", help="print the results as JSON")
    s.add_argument("--trajectory", metavar="FILE.csv", help="write the time series as CSV")
    s.add_argument("--plot", metavar="FILE.png", help="plot displacement and current against time")
    s.add_argument("--samples-per-cycle", type=positive_int, default=200, metavar="N",
                   help="saved samples per drive cycle, for --trajectory and --plot (default 200)")
    s.add_argument("--solver", default="tsit5", choices=sorted(SOLVERS),
                   help="diffrax ODE solver (default tsit5)")
    s.add_argument("--rtol", type=positive_float, default=1e-8, help="solver relative tolerance, > 0 (default 1e-8)")
    s.add_argument("--atol", type=positive_float, default=1e-12,
                   help="solver absolute tolerance, > 0, SI units of the state (default 1e-12)")
    s.set_defaults(func=cmd_simulate)
    return s


def parse_set(items):
    """NAME=VALUE pairs: numbers, or for a static option (``STATIC_OPTIONS``: coil.return_path, ...) one of its words."""
    from .._params import STATIC_OPTIONS

    values = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise UserError(f"--set expects NAME=VALUE, got {item!r}")
        if name.strip() in STATIC_OPTIONS:
            choices = STATIC_OPTIONS[name.strip()]
            if text.strip() not in choices:
                raise UserError(f"--set {name.strip()}: {text!r} is not one of {', '.join(choices)}")
            values[name.strip()] = text.strip()
            continue
        try:
            values[name.strip()] = float(text)
        except ValueError:
            raise UserError(f"--set {name.strip()}: {text!r} is not a number") from None
    return values


def summary(sim, design, n_transient):
    from .._limits import Measured, describe_limits
    from .._simulate import STATUS_MESSAGES

    status = int(sim.status)
    limits = describe_limits(design, Measured(sim.preload_needed, sim.compression_peak))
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
        "rest_speed_m_s": [float(s) for s in np.asarray(sim.rest_speed)],
        "staircase_index": float(sim.staircase_index),
        "staircase_departure_m": float(sim.staircase_departure),
        "staircase_visible": bool(sim.staircase_visible),
        "solver_steps": int(sim.num_steps),
        "load_N": float(design.load.force),
        "inclination_deg": float(np.degrees(float(design.load.inclination))),
        "coil_voltage_peak_V": float(np.max(np.abs(np.asarray(sim.coil_voltage)))),
        "friction_model": design.friction.model,
        "coupling": design.material.coupling,
        **friction_work_summary(sim, design),
        "limits": limits,
        "limits_broken": [r["name"] for r in limits if r["status"] == "BROKEN"],
    }


def friction_work_summary(sim, design):
    """Friction work per cycle by term (sigma0 z, sigma1 dz/dt, sigma2 v), from the saved samples."""
    from .._friction import cycle_work, friction_coefficients

    spc = (np.size(sim.t) - 1) // max(np.size(sim.steps), 1)
    w = np.asarray(cycle_work(sim.t, sim.slider_velocity, sim.bristle, friction_coefficients(design), spc))
    total = w.sum(axis=1)
    return {"friction_work_J": [float(x) for x in total],
            "friction_work_parts_J": {k: [float(x) for x in w[:, i]]
                                     for i, k in enumerate(("sigma0_z", "sigma1_dz", "sigma2_v"))}}


def return_path_summary(design):
    """The coil's outer magnetic circuit: its mode, reluctance, the equivalent mu_m and a (``_magnetics``)."""
    from .._magnetics import area_ratio, equivalent_return_permeability, return_reluctance, return_reluctances

    out = {"return_path": design.coil.return_path, "return_reluctance_A_Wb": float(return_reluctance(design)),
           "return_permeability_equivalent": float(equivalent_return_permeability(design)),
           "area_ratio": float(area_ratio(design))}
    if design.coil.return_path == "geometry":
        out["return_reluctances_A_Wb"] = {k: float(v) for k, v in return_reluctances(design)._asdict().items()}
    return {**out, **eddy_summary(design)}


def eddy_summary(design):
    """coil.eddy, and with 'lumped' or 'diffusion' the eddy conductances (S; with 'diffusion' the wall's
    is its first moment, carried by its shells) and the rod's own lag at H = 0 (``_magnetics``)."""
    from .._magnetics import WALL_SHELLS, eddy_conductances, eddy_time_constant

    out = {"eddy": design.coil.eddy}
    if design.coil.eddy in ("lumped", "diffusion"):
        g = eddy_conductances(design)
        out["eddy_conductance_S"] = {"rod": float(g.rod), "wall": float(g.wall)}
        out["eddy_rod_time_constant_s"] = float(eddy_time_constant(0.0, design))
    if design.coil.eddy == "diffusion":
        out["eddy_wall_shells"] = WALL_SHELLS
    return out


def coil_and_masses(design):
    """The coil (resistance, power, current density, temperature rise) and the mass budget, for the
    summary (closed form, ``_winding``)."""
    from .._winding import coil_report, mass_budget

    c, m = coil_report(design), mass_budget(design)
    # JSON has no infinity: a thermal runaway's temperature rise is null.
    coil = {k: (float(v) if math.isfinite(float(v)) else None) for k, v in c._asdict().items()}
    coil["winding_mode"] = design.winding.mode
    coil.update(return_path_summary(design))
    masses = {k: float(v) for k, v in m._asdict().items()}
    masses["slider_simulated"] = float(design.mechanics.slider_mass)
    masses["counter_simulated"] = float(design.mechanics.counter_mass)
    return {"coil": coil, "mass_budget_kg": masses}


def print_coil_and_masses(extra):
    c, m = extra["coil"], extra["mass_budget_kg"]
    fits = "fits" if c["window_used"] <= 1.0 else "does NOT fit"
    print(f"coil              {c['turns']:g} turns ({c['winding_mode']}; {c['turns_fit']:g} fit the window, {fits}), "
          f"{c['outer_diameter'] * 1e3:.2f} mm outer diameter, {c['wire_length']:.1f} m of wire, "
          f"{c['copper_mass'] * 1e3:.1f} g copper")
    print(f"coil electrics    R {c['resistance']:.3f} ohm simulated (the wire has it at {c['resistance_temperature'] - 273.15:.0f} degC; "
          f"{c['cold_resistance']:.3f} ohm at ambient), "
          f"L0 {c['inductance'] * 1e3:.3g} mH, I_rms {c['current_rms']:.3g} A, J_rms {c['current_density'] * 1e-6:.3g} A/mm^2")
    parts = c.get("return_reluctances_A_Wb")
    parts = (" = tube {tube:.3g} + caps {caps:.3g} + gaps {gaps:.3g}".format(**parts)) if parts else ""
    print(f"return path       {c['return_path']}: {c['return_reluctance_A_Wb']:.3g} A/Wb{parts}, "
          f"equivalent mu_m {c['return_permeability_equivalent']:.3g}, a = {c['area_ratio']:.3g}")
    if c["eddy"] == "lumped":
        g, n2 = c["eddy_conductance_S"], c["turns"] ** 2
        print(f"eddy currents     lumped: G rod {g['rod']:.3g} + wall {g['wall']:.3g} S (across the coil "
              f"{n2 / max(g['rod'] + g['wall'], 1e-300):.3g} ohm), rod's own lag at H = 0 "
              f"{c['eddy_rod_time_constant_s'] * 1e3:.3g} ms")
    elif c["eddy"] == "diffusion":
        g = c["eddy_conductance_S"]
        print(f"eddy currents     diffusion: G rod {g['rod']:.3g} S (lumped), the wall's flux diffusing through "
              f"{c['eddy_wall_shells']} shells (its first moment {g['wall']:.3g} S), rod's own lag at H = 0 "
              f"{c['eddy_rod_time_constant_s'] * 1e3:.3g} ms")
    rise = "runaway (no steady state)" if c["temperature_rise"] is None else \
        f"+{c['temperature_rise']:.0f} K steady ({c['hot_power']:.3g} W hot, time constant {c['thermal_time_constant'] / 60:.0f} min)"
    print(f"coil heat         {c['power']:.3g} W cold (the wire at ambient), {rise} in still air")
    print(f"mass budget       slider {m['slider']:.3f} kg = housing {m['housing']:.3f} + copper {m['copper']:.3f} + rod "
          f"{m['rod']:.3f} + payload {m['payload']:.3f} (simulated {m['slider_simulated']:.3f}); counter mass "
          f"{m['counter']:.3f} kg (simulated {m['counter_simulated']:.3f})")


def print_limits(limits):
    print("validity limits   value / bound (ratio <= 1: within)")
    for r in limits:
        print(f"  {r['name']:<24} {r['value']:.4g} / {r['bound']:.4g} {r['unit']:<3} {r['ratio']:7.3f}  {r['status']}")


def stall_summary(design):
    from .._load import STALL_STATUS, stall_load

    res = stall_load(design, gradient=False)
    code = int(res.status)
    force = float(res.force)
    return {"stall_load_N": force if np.isfinite(force) else None, "stall_load_status": STALL_STATUS[code],
            "stall_load_status_code": code, "stall_load_bracket_N": [float(x) for x in np.asarray(res.bracket)]}


def write_trajectory(path, sim):
    cols = [np.asarray(getattr(sim, attr)) for _, attr in TRAJECTORY_COLUMNS]

    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([name for name, _ in TRAJECTORY_COLUMNS])
            for row in zip(*cols):
                w.writerow([f"{v:.12g}" for v in row])

    atomic_write(path, write)


def plot_trajectory(path, sim, summary, samples_per_cycle):
    """Slider displacement and coil current against time, the rest instants (between which the
    printed steps are measured) marked; writes ``path`` and returns it."""
    from .. import plotting

    with plotting.style():
        fig, ax = plotting.figure(panel=(8.0, 4.5), headless=True)
        currents = {"coil current": sim.coil_current}
        if not np.allclose(np.asarray(sim.coil_current), np.asarray(sim.current), rtol=1e-6, atol=1e-9):
            currents["commanded current"] = sim.current
        plotting.trajectory(ax, sim.t, sim.slider_position, currents, rest_every=samples_per_cycle)
        step, unit = plotting.length_axis(summary["steady_step_m"])
        ax.set_title(f"{summary['current_max_A']:g} A, {summary['frequency_Hz']:g} Hz, {summary['cycles']} cycles: "
                     f"steady step {float(step):.4g} {unit} ({summary['status']})")
        return plotting.savefig(fig, path)


def cmd_simulate(args):
    sets = parse_set(args.set)
    if args.load is not None:
        sets["load.force"] = args.load
    if args.inclination is not None:
        sets["load.inclination_deg"] = args.inclination
    design = build_design(args.preset, sets, args.current, args.frequency,
                          args.waveform, args.spring_arrangement, args.amplifier, args.winding,
                          friction_model=args.friction_model, coupling=args.coupling, eddy=args.eddy)
    for target in (args.trajectory, args.plot):
        if target:
            check_writable(target)  # before anything is computed
    post = None
    if args.posterior is None and (args.draws is not None or args.seed is not None):
        raise UserError(f"argument {'--draws' if args.draws is not None else '--seed'}: needs --posterior FILE|PRESET")
    if args.posterior is not None:
        post = load_posterior(args.posterior, args.draws)
        args.draws = min(DEFAULT_DRAWS, post.n_draws) if args.draws is None else args.draws
        args.seed = args.seed or 0
        overridden = sorted(set(sets) & set(post.names))
        if overridden:
            print(f"msidm simulate: warning: --set {', '.join(overridden)}: replaced in every draw by the "
                  f"posterior's values", file=sys.stderr)
    enable_x64()
    from .._simulate import simulate

    sim = simulate(design, args.cycles, samples_per_cycle=args.samples_per_cycle, n_transient=1,
                   solver=args.solver, rtol=args.rtol, atol=args.atol)
    result = summary(sim, design, 1)
    result.update(coil_and_masses(design))
    if args.stall_load:
        result.update(stall_summary(design))
    if post is not None:
        result["posterior"] = posterior_summary(design, post, args.draws, args.seed, args.cycles)
    if args.trajectory:
        write_trajectory(args.trajectory, sim)
    if args.plot:
        plot_trajectory(args.plot, sim, result, args.samples_per_cycle)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_summary(result, args.stall_load, args.quiet)
        if post is not None:
            print_posterior(result["posterior"], args.quiet)
    code, reason = outcome(result["status_code"], result["limits_broken"])
    failed = result.get("posterior", {}).get("fractions", {}).get("failed", 0.0)
    if failed > 0 and code != EXIT_FAILED:
        n = result["posterior"]["draws"]
        why = (f"{round(failed * n)} of {n} posterior draws failed (status 1 or 2, no result; the intervals are over "
               "the others)")
        code, reason = EXIT_CARE, why if reason is None else f"{reason}; {why}"
    return finish("simulate", code, reason)


def posterior_summary(design, post, draws, seed, cycles):
    """The design under ``draws`` draws of ``post`` (``uncertainty.predict``, batch-engine lanes,
    ``cycles`` cycles with the first left out as in the single run): a JSON-able dict."""
    from ..uncertainty import predict

    pred = predict(design, post, n_draws=draws, seed=seed, n_cycles=cycles, n_transient=1)
    out = pred.summary(0)
    out["method"] = post.method
    return out


def print_posterior(p, quiet=False):
    """The posterior block of the text summary: each metric as median [5 %, 95 %] and the 50 % band."""
    from ..uncertainty import format_band

    fr = p["fractions"]
    if not quiet:
        print(f"posterior         {p['draws']} draws of {p['posterior'] or 'a posterior'} ({p['method']}; "
              f"{len(p['parameters'])} values), {p['lanes']} lanes of the batch engine ({p['n_cycles']} cycles): "
              f"compile {p['compile_seconds']:.1f} s, run {p['seconds']:.1f} s; median [5 %, 95 %] (50 %: [25 %, 75 %])")
        r = p.get("resampled") or {}
        if r:
            print(f"                  resampled by importance weight from {r['of']} draws: {r['distinct']} distinct, "
                  f"weights' effective sample size {r['weights_ess']:.1f}")
    rows = [("steady step", "steady_step", 1e9, "nm", ".3f"), ("mean velocity", "mean_velocity", 1e6, "µm/s", ".4f")]
    if not quiet:
        rows += [("staircase index", "staircase_index", 1.0, "", ".3f"), ("preload needed", "preload_needed", 1.0, "N", ".0f")]
    for label, key, scale, unit, spec in rows:
        m = p["metrics"][key]
        text = format_band(m, lambda v: format(v * scale, spec))
        half = f" (50 %: [{format(m['q25'] * scale, spec)}, {format(m['q75'] * scale, spec)}])" if m["n"] else ""
        print(f"  {label:<15} {text}{(' ' + unit) if unit and m['n'] else ''}{half}")
    print(f"  draws           {100 * fr['failed']:.1f} % failed, {100 * fr['not_steady']:.1f} % not steady, "
          f"{100 * fr['no_stick_slip']:.1f} % without stick-slip")


def print_summary(result, stall_load=False, quiet=False):
    """The text summary; ``quiet``: only status, steady step, mean velocity (and the stall load)."""
    print(f"status            {result['status']}")
    if not quiet:
        print(f"drive             {result['current_min_A']:g}-{result['current_max_A']:g} A, "
              f"{result['frequency_Hz']:g} Hz, {result['cycles']} cycles")
        if result.get("coupling", "none") != "none":
            print(f"coupling          {result['coupling']} (stress in the magnetization, Delta-E modulus)")
    print(f"steady step       {result['steady_step_m'] * 1e9:.3f} nm")
    print(f"mean velocity     {result['mean_velocity_m_s'] * 1e6:.4f} µm/s")
    if not quiet:
        print("steps (nm)        " + " ".join(f"{s * 1e9:.2f}" for s in result["steps_m"]))
        print("backward slip (nm) " + " ".join(f"{s * 1e9:.2f}" for s in result["backward_slip_m"]))
        print(f"staircase index   {result['staircase_index']:.3f} (0.5: clean steps, 0: a straight line); departure "
              f"{result['staircase_departure_m'] * 1e9:.1f} nm, "
              + ("visible" if result["staircase_visible"] else "below") + " the paper's 120 nm sensor resolution")
        parts = result["friction_work_parts_J"]
        print(f"friction work (µJ per cycle, {result['friction_model']}; sigma0 z / sigma1 dz/dt / sigma2 v)")
        for k, total in enumerate(result["friction_work_J"]):
            print(f"  cycle {k + 1:<3} {total * 1e6:10.4g} = {parts['sigma0_z'][k] * 1e6:.4g} + "
                  f"{parts['sigma1_dz'][k] * 1e6:.4g} + {parts['sigma2_v'][k] * 1e6:.4g}")
        print_coil_and_masses(result)
        if result["load_N"] or result["inclination_deg"]:
            print(f"load              {result['load_N']:g} N, pipe inclined {result['inclination_deg']:g} deg")
    if stall_load:
        if result["stall_load_N"] is None:
            print(f"stall load        none found: {result['stall_load_status']}")
        else:
            print(f"stall load        {result['stall_load_N']:.4g} N ({result['stall_load_status']}; "
                  "steps forward below it)")
    if not quiet:
        print_limits(result["limits"])


def outcome(status, limits_broken=()):
    """(exit code, reason) for a simulation status (``_metrics.STATUS_MESSAGES``) and the validity
    limits it breaks: 1 for a failure (no result); 5 for not steady, no stick-slip or a broken
    limit (past it the design does not work as simulated: a result to read with care); else 0."""
    from .._metrics import FAILED, OK, STATUS_MESSAGES

    if status in FAILED:
        return EXIT_FAILED, f"status {status}, {STATUS_MESSAGES.get(status, 'unknown')}"
    reasons = [] if status == OK else [f"status {status}, {STATUS_MESSAGES.get(status, 'unknown')}"]
    if limits_broken:
        reasons.append("validity limits broken: " + ", ".join(limits_broken))
    return (EXIT_CARE, "; ".join(reasons)) if reasons else (EXIT_OK, None)
