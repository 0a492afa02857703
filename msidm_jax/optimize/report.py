"""The outputs of an optimization run: parameters.csv, metrics.md, summary.json, history.csv and
history.png, and for a Pareto problem pareto.csv and pareto.png. Every file is written atomically.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .. import objectives as ob
from .._config import parameter_unit
from .._params import get_param
from .._validation import atomic_write, check_writable
from .problem import term_label


def design_row(problem, design):
    """{name: value} of the variables (and the rod diameter when the rod area is one)."""
    out = {}
    for v in problem.variables:
        out[v.name] = float(get_param(design, v.name))
    if "rod.area" in out:
        out["rod.diameter"] = float(get_param(design, "rod.diameter"))
    return out


# The buildable coil and masses of a design (``_winding``, the wire's own resistance): (key, unit).
COIL_ROWS = (("wire_diameter", "m"), ("rod_diameter", "m"), ("rod_length", "m"), ("housing_inner_diameter", "m"),
             ("housing_length", "m"), ("end_cap_thickness", "m"), ("counter_length", "m"), ("turns", "1"), ("turns_fit", "1"), ("window_used", "1"), ("outer_diameter", "m"),
             ("slider_outer_diameter", "m"), ("wire_length", "m"), ("copper_mass", "kg"), ("wire_resistance", "ohm"),
             ("inductance", "H"), ("current_rms", "A"), ("current_density", "A/m^2"), ("power", "W"),
             ("temperature_rise", "K"), ("slider_mass_budget", "kg"), ("copper_and_rod_mass", "kg"),
             ("slider_mass", "kg"), ("counter_mass", "kg"))


def coil_row(problem, design):
    """{key: value} of COIL_ROWS: the coil as wound (turns, outer diameter, copper, the wire's resistance,
    rms current density, Joule power and steady temperature rise at the design's drive) and the masses.
    The slider's outer diameter is the winding's plus its clearance and the envelope's housing wall
    (winding.mode 'given', where the window, heat path and mass budget are those of a housing of the
    envelope's diameter and wall) or the housing's (mode 'geometry')."""
    from .. import _winding
    from .._params import set_params

    if design.winding.mode != "geometry":
        # Turns and masses given: the coil sits in the envelope's housing (outer diameter D, wall
        # t_wall), the one the envelope's outer-diameter constraint assumes.
        env = problem.envelope
        design = set_params(design, **{"housing.outer_diameter": env.diameter,
                                       "housing.inner_diameter": env.diameter - 2.0 * env.housing_wall})
    c = _winding.coil_report(design)
    m = _winding.mass_budget(design)
    out = {k: float(getattr(c, k)) for k, _ in COIL_ROWS if k in c._fields}
    if design.winding.mode == "geometry":
        out["slider_outer_diameter"] = float(design.housing.outer_diameter)
    else:
        out["slider_outer_diameter"] = out["outer_diameter"] + 2.0 * (float(design.winding.clearance)
                                                                      + problem.envelope.housing_wall)
    geometric = design.winding.mode == "geometry"  # housing and counter dimensions are the design's
    nan = float("nan")
    out.update(wire_diameter=float(design.winding.wire_diameter),
               rod_diameter=float(get_param(design, "rod.diameter")), rod_length=float(design.rod.length),
               housing_inner_diameter=float(design.housing.inner_diameter) if geometric else nan,
               housing_length=float(design.housing.length) if geometric else nan,
               end_cap_thickness=float(design.housing.end_cap_thickness) if geometric else nan,
               counter_length=float(design.counter.length) if geometric else nan,
               slider_mass_budget=float(m.slider), copper_and_rod_mass=float(m.copper + m.rod),
               slider_mass=float(design.mechanics.slider_mass), counter_mass=float(design.mechanics.counter_mass))
    return {k: out[k] for k, _ in COIL_ROWS}


def _write_text(path, text):
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


OUTPUTS = ("summary.json", "parameters.csv", "metrics.md", "history.csv", "history.png")
PARETO_OUTPUTS = ("pareto.csv", "pareto.png")


def check_outputs(problem, out_dir):
    """Create ``out_dir`` and raise OSError (naming the path) unless every output can be written there."""
    check_writable(out_dir, folder=True)
    for name in OUTPUTS + (PARETO_OUTPUTS if problem.pareto_weights is not None else ()):
        check_writable(Path(out_dir) / name)


def write_all(problem, res, summary, base, designs, out_dir, log=None):
    """Write every output of a run into ``out_dir`` (which exists); ``designs``: the verified designs."""
    out = Path(out_dir)
    _write_text(out / "summary.json", json.dumps(summary, indent=2, default=float))
    weights = [o["weights"][0] for o in summary["optimized"]]
    write_parameters(problem, base, designs, out / "parameters.csv", weights)
    write_metrics(problem, summary, out / "metrics.md")
    write_history(problem, res, out / "history.csv")
    plot_history(problem, res, out / "history.png")
    if problem.pareto_weights is not None:
        write_pareto(problem, summary, out)
    if log:
        log((out / "metrics.md").read_text())


def write_parameters(problem, base, designs, path, weights=()):
    """One row per variable: baseline, each optimized design (one column, ``optimized_w=W`` per
    Pareto weight when there are several), unit and bounds."""
    rows = [design_row(problem, d) for d in designs]
    b = design_row(problem, base)
    heads = ["optimized"] if len(designs) == 1 else [f"optimized_w={w:g}" for w in weights]
    bounds = {v.name: (v.lo, v.hi) for v in problem.variables}
    lines = [",".join(["name", "baseline", *heads, "unit", "lower_bound", "upper_bound"])]
    for n in b:
        lo, hi = bounds.get(n, (float("nan"), float("nan")))
        if n == "rod.diameter":
            lo, hi = (2 * math.sqrt(x / math.pi) for x in bounds["rod.area"])
        values = ",".join(f"{r[n]:.10g}" for r in rows)
        lines.append(f"{n},{b[n]:.10g},{values},{parameter_unit(n)},{lo:.6g},{hi:.6g}")
    _write_text(path, "\n".join(lines) + "\n")


def _fmt(v):
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, (int, float)):
        return f"{v:.5g}"
    return str(v)


def _sheet(entry, amplifier):
    """{row: text} of one design's build sheet (a summary.json entry; SI converted to mm, kg, ...)."""
    par, c, m = entry["parameters"], entry["coil"], entry["metrics"]
    lim = {r["name"]: r for r in entry["limits"]["rows"]}

    def mm(x):
        return f"{x * 1e3:.2f}"

    rows = {
        "wire, copper diameter (mm; IEC 60317 grade 1)": mm(c["wire_diameter"]),
        "turns (whole) / turns that fit": f"{c['turns']:.0f} / {c['turns_fit']:.0f}",
        "Terfenol-D rod diameter x length (mm)": f"{mm(c['rod_diameter'])} x {mm(c['rod_length'])}",
        "housing bore / length / end caps (mm)": f"{mm(c['housing_inner_diameter'])} / {mm(c['housing_length'])} / "
                                                 f"{mm(c['end_cap_thickness'])}",
        "counter mass length (mm)": mm(c["counter_length"]),
        "return-path permeability / flux-path area (mm^2)":
            f"{par['coil.return_permeability']:.3g} / {par['coil.field_area'] * 1e6:.0f}"
            if "coil.return_permeability" in par and "coil.field_area" in par else "",
        "air gap per rod end (um; coil.return_path = geometry)": f"{par['housing.gap'] * 1e6:.0f}"
        if "housing.gap" in par else "",
        "prestress stiffness (N/m)": f"{par['mechanics.prestress_stiffness']:.3g}"
        if "mechanics.prestress_stiffness" in par else "",
        "winding outer diameter / slider outer diameter (mm)": f"{mm(c['outer_diameter'])} / {mm(c['slider_outer_diameter'])}",
        "wire length (m) / copper (kg)": f"{c['wire_length']:.1f} / {c['copper_mass']:.3f}",
        "slider mass (kg) / counter mass (kg)": f"{c['slider_mass']:.3f} / {c['counter_mass']:.3f}",
        "wire resistance at winding.temperature (ohm) / L0 (mH)": f"{c['wire_resistance']:.2f} / {c['inductance'] * 1e3:.1f}",
        "rms current (A) / current density (A/mm^2)": f"{c['current_rms']:.2f} / {c['current_density'] * 1e-6:.2f}",
        "Joule power cold (W) / steady temperature rise (K)": f"{c['power']:.1f} / {c['temperature_rise']:.0f}",
        f"voltage an ideal source needs (V; amplifier: {amplifier})":
            f"{lim['amplifier_voltage']['value']:.0f}" if "amplifier_voltage" in lim else "",
        "rod tension demand / preload (N)": f"{lim['rod_contact']['value']:.0f} / {lim['rod_contact']['bound']:.0f}"
        if "rod_contact" in lim else "",
        f"step at 0.4 A / 4 A, {m['frequency_Hz']:g} Hz (um)": f"{m['step_at_0.4A_m'] * 1e6:.4g} / "
                                                              f"{m['step_at_4A_m'] * 1e6:.4g}",
        "validity limits active (>= 0.95)": ", ".join(entry["limits"]["active"]) or "none",
        "validity limits broken": ", ".join(entry["limits"]["broken"]) or "none",
    }
    return rows


def build_sheet(problem, summary):
    """Markdown lines: each design as a workshop would build it (wire, turns, dimensions, masses,
    electrics, limits), baseline first."""
    base = problem.baseline
    amp = (f"{base.amplifier.mode}, {float(base.amplifier.voltage_limit):.3g} V limit"
           if base.amplifier.mode != "ideal" else "ideal current source")
    entries = [summary["baseline"]] + summary["optimized"]
    sheets = [_sheet(e, amp) for e in entries]
    heads = ["baseline"] + ([f"w={o['weights'][0]:g}" for o in summary["optimized"]]
                            if len(summary["optimized"]) > 1 else ["optimized (as built)"])
    lines = ["## Build sheet", "", "| | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for row in sheets[0]:
        if any(sh[row] for sh in sheets):  # a row no design of this problem has (the other return path's) is left out
            lines.append(f"| {row} | " + " | ".join(sh[row] for sh in sheets) + " |")
    return lines + ["", "## All quantities", ""]


def write_metrics(problem, summary, path):
    opts = summary["optimized"]
    lines = [f"# {problem.name}", "", problem.description, "",
             f"Verified at {problem.verify.n_cycles} cycles ({problem.verify.n_transient} transient), rtol "
             f"{problem.verify.rtol:g}, atol {problem.verify.atol:g}; optimized at {problem.fidelity.n_cycles} "
             f"cycles, rtol {problem.fidelity.rtol:g}. Run time {summary['seconds']:.0f} s "
             f"(first step incl. compile {summary['compile_seconds']:.0f} s).", ""]
    lines += build_sheet(problem, summary)
    heads = ["baseline"] + ([f"w={o['weights'][0]:g}" for o in opts] if len(opts) > 1 else ["optimized"])
    lines.append("| quantity | " + " | ".join(heads) + " |")
    lines.append("|---|" + "---|" * len(heads))
    b = summary["baseline"]
    robust = summary.get("robust")
    what = (f"robust over the optimizer's {robust['draws']} draws, verified" if robust
            else "objective/constraint, verified")
    for k in b["terms"]:
        lines.append(f"| {k} ({what}) | {_fmt(b['terms'][k])} | "
                     + " | ".join(_fmt(o["terms"][k]) for o in opts) + " |")
    if robust:
        for k in b["nominal_terms"]:
            lines.append(f"| {k} (nominal: the calibrated values, verified) | {_fmt(b['nominal_terms'][k])} | "
                         + " | ".join(_fmt(o["nominal_terms"][k]) for o in opts) + " |")
    if len(opts) == 1:
        for k, v in opts[0]["optimizer_terms"].items():
            lines.append(f"| {k} (optimizer's own value, fast fidelity) | | {_fmt(v)} |")
    for k in b["metrics"]:
        lines.append(f"| {k} | {_fmt(b['metrics'][k])} | " + " | ".join(_fmt(o["metrics"][k]) for o in opts) + " |")
    for k in b["parameters"]:
        lines.append(f"| {k} ({parameter_unit(k)}) | {_fmt(b['parameters'][k])} | "
                     + " | ".join(_fmt(o["parameters"][k]) for o in opts) + " |")
    units = dict(COIL_ROWS)
    for k in b.get("coil", {}):
        lines.append(f"| coil/mass {k.replace('_', ' ')} ({units[k]}) | {_fmt(b['coil'][k])} | "
                     + " | ".join(_fmt(o["coil"][k]) for o in opts) + " |")
    for k in b["envelope"]:
        lines.append(f"| envelope {k} (<= 0 feasible) | {_fmt(b['envelope'][k])} | "
                     + " | ".join(_fmt(o["envelope"][k]) for o in opts) + " |")
    for j, row in enumerate(b["limits"]["rows"]):
        tag = "enforced" if row["enforced"] else ("not enforced" if row["applies"] else "modelled, not a limit here")
        lines.append(f"| limit {row['name']} (value / bound, <= 1 within; {tag}) | {row['ratio']:.4g} | "
                     + " | ".join(f"{o['limits']['rows'][j]['ratio']:.4g}" for o in opts) + " |")
    lines.append("| validity limits active (>= 0.95 of the bound) | " + (", ".join(b["limits"]["active"]) or "none")
                 + " | " + " | ".join(", ".join(o["limits"]["active"]) or "none" for o in opts) + " |")
    lines.append("| validity limits broken | " + (", ".join(b["limits"]["broken"]) or "none") + " | "
                 + " | ".join(", ".join(o["limits"]["broken"]) or "none" for o in opts) + " |")
    if problem.constraints:
        lines.append("| constraints met (verified) | | " + " | ".join(_fmt(all(o["constraints_met"])) for o in opts)
                     + " |")
    if "posterior" in summary:
        lines += posterior_lines(summary, heads)
    _write_text(path, "\n".join(lines) + "\n")


def _interval(row, scale=1.0):
    return (f"{row['median'] * scale:.4g} [{row['lo'] * scale:.4g}, {row['hi'] * scale:.4g}]"
            + (f" ({row['n'] - row['finite']} draws failed)" if row["finite"] < row["n"] else ""))


def posterior_lines(summary, heads):
    """Markdown lines: every design's terms and enforced limits under the posterior's evaluation draws,
    the median and central interval beside the nominal value, and each constraint's fraction met."""
    post = summary["posterior"]
    entries = [summary["baseline"]] + summary["optimized"]
    ev = [e["posterior"] for e in entries]
    pct = (1 - post["level"]) / 2 * 100
    lines = ["", f"## Under the posterior ({ev[0]['draws']} draws of {post['source']}, {post['method']})", "",
             f"Each design simulated at the verification fidelity under each draw (lanes of one batch); the "
             f"values varied: {', '.join(ev[0]['varied']) or 'none'} (the design variables, and the values the "
             f"design derives, are the design's). Median [{pct:g} %, {100 - pct:g} %] over the draws; the "
             "nominal value is the design's own calibrated one. The interval is the calibration's parameter "
             "uncertainty only, not the model's form error (docs/optimization.md, \"Optimization under the "
             "posterior\").", "",
             "| quantity | " + " | ".join(f"{h}: nominal | {h}: median [{pct:g} %, {100 - pct:g} %]" for h in heads)
             + " |", "|---|" + "---|---|" * len(heads)]
    for lab in ev[0]["terms"]:
        cells = []
        for e, x in zip(entries, ev):
            nominal = e.get("nominal_terms", e["terms"])[lab]
            cells += [_fmt(nominal), _interval(x["terms"][lab])]
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
        if "fraction_met" in ev[0]["terms"][lab]:
            need = f" (chance level {ev[0]['terms'][lab]['p']:g})" if "p" in ev[0]["terms"][lab] else ""
            lines.append(f"| {lab}: fraction of draws meeting it{need} | "
                         + " | ".join(f" | {x['terms'][lab]['fraction_met']:.3f}" for x in ev) + " |")
    for name in ev[0]["limits"]:
        lines.append(f"| limit {name} (value / bound) | " + " | ".join(
            f"{e['limits']['rows'][[r['name'] for r in e['limits']['rows']].index(name)]['ratio']:.4g} | "
            f"{_interval(x['limits'][name])}, within in {x['limits'][name]['fraction_within']:.3f}"
            for e, x in zip(entries, ev)) + " |")
    short = [lab for lab, row in ev[-1]["terms"].items() if "p" in row and row["fraction_met"] < row["p"]]
    if short and summary.get("robust"):
        lines += ["", "Out of sample: the chance constraint(s) " + "; ".join(short) + " are met by a fraction "
                  f"below their p of these draws (the optimizer held them on its own {summary['robust']['draws']} "
                  "draws only; see the verified robust values above)."]
    return lines


def write_history(problem, res, path):
    h = res.history
    labels = [term_label(t) for t in problem.objectives + problem.constraints]
    cols = ["iteration", "start", "loss", "grad_norm"] + [f'"{x}"' for x in labels] + list(problem.names)
    lines = [",".join(cols)]
    for it in range(h["loss"].shape[0]):
        for s in range(h["loss"].shape[1]):
            vals = [h["loss"][it, s], h["grad_norm"][it, s]] + list(h["objectives"][it, s]) \
                + list(h["constraints"][it, s]) + list(h["values"][it, s])
            lines.append(f"{it},{s}," + ",".join(f"{float(v):.8g}" for v in vals))
    _write_text(path, "\n".join(lines) + "\n")


def term_unit(term) -> str:
    """SI unit of an objective or constraint term's value (``objectives.METRICS``)."""
    return ob.METRICS[term.metric].unit


def axis_quantity(term) -> str:
    """A term's name for an axis: ``term_label`` without the SI numbers the axis shows in its own
    unit (a target is drawn as a line instead)."""
    if term.label:
        return term.label
    at = ([f"{term.current:g} A"] if term.current is not None else []) \
        + ([f"{term.frequency:g} Hz"] if term.frequency is not None else [])
    what = ob.METRICS[term.metric].label
    if term.metric == "linearity":
        what = f"linearity ({'R²' if term.measure == 'r2' else 'max deviation / span'})"
    elif term.metric == "current_for_step":
        step, unit = _display(term.step, "m")
        what = f"current for a {float(step):.3g} {unit} step"
    what += f" at {', '.join(at)}" if at else ""
    return what if term.goal in ("target", "constraint") else f"{term.goal} {what}"


def _display(values, unit):
    """(values, unit) for an axis: lengths in nm/µm/mm, speeds and currents with an SI prefix."""
    from .. import plotting

    if unit == "m":
        return plotting.length_axis(values)
    if unit in ("m/s", "A", "N"):
        return plotting.scaled(values, unit)
    return np.asarray(values, dtype=float), unit


def plot_history(problem, res, path):
    """history.png: the loss and each objective of every start against the Adam iteration, on log
    or symmetric-log axes (a penalty spike of one start does not flatten the others)."""
    from .. import plotting

    h = res.history
    n_obj = len(problem.objectives)
    n_it, n_starts = h["loss"].shape
    starts = [f"start {s}" + (f" (w={res.weights[s][0]:g})" if problem.pareto_weights is not None else "")
              for s in range(n_starts)]
    with plotting.style():
        fig, axes = plotting.figure(1, 1 + n_obj, panel=(5.4, 4.2), headless=True)
        axes = np.atleast_1d(axes)
        plotting.history(axes[0], np.arange(n_it), h["loss"], "loss: weighted log-objectives + penalties", "1",
                         labels=starts, thresh=1.0, legend=False)
        axes[0].set_title("loss")
        for k, t in enumerate(problem.objectives):
            raw = h["objectives"][:, :, k]
            extra = [t.target] if t.goal == "target" else []  # in the same unit as the values
            vals, unit = _display(np.concatenate([raw.ravel(), extra]), term_unit(t))
            plotting.history(axes[1 + k], np.arange(n_it), vals[:raw.size].reshape(raw.shape), axis_quantity(t),
                             unit, labels=starts, target=vals[-1] if extra else None,
                             log=True if t.scale == "log" else None, legend=False)  # optimized in log space
            if extra:
                axes[1 + k].legend(handles=axes[1 + k].get_lines()[-1:], fontsize=7)  # the target line
            axes[1 + k].set_title(f"objective {k + 1}")
        if n_starts <= 24:  # one legend for the starts, outside the panels
            fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=8)
        fig.suptitle(f"{problem.name}: optimizer history ({problem.fidelity.n_cycles} cycles, "
                     f"rtol {problem.fidelity.rtol:g}; not the verified values)")
        plotting.savefig(fig, path)


def write_pareto(problem, summary, out_dir):
    l0, l1 = (term_label(t) for t in problem.objectives)
    xs = [o["terms"][l0] for o in summary["optimized"]]
    ys = [o["terms"][l1] for o in summary["optimized"]]
    ws = [o["weights"][0] for o in summary["optimized"]]
    lines = [f'weight,"{l0}","{l1}"'] + [f"{w:g},{x:.8g},{y:.8g}" for w, x, y in zip(ws, xs, ys)]
    _write_text(Path(out_dir) / "pareto.csv", "\n".join(lines) + "\n")
    from .. import plotting

    units = [term_unit(t) for t in problem.objectives]
    b = summary["baseline"]["terms"]
    xv, xu = _display([*xs, b[l0]], units[0])
    yv, yu = _display([*ys, b[l1]], units[1])
    with plotting.style():
        fig, ax = plotting.figure(panel=(7.6, 4.8), headless=True)
        order = np.argsort(xv[:-1])
        ax.plot(xv[:-1][order], yv[:-1][order], "-", color="0.55", lw=1.0, zorder=1)
        # One colour (by rank) and legend entry per weight: annotations of nearby optima overlap.
        cmap = plotting.pyplot().get_cmap("viridis")
        for k, (w, x, y) in enumerate(zip(ws, xv, yv)):
            ax.plot([x], [y], "o", ms=7, mec="k", mew=0.5, color=cmap(k / max(len(ws) - 1, 1)), zorder=3,
                    label=f"w = {w:g}")
        ax.plot([xv[-1]], [yv[-1]], "k*", ms=10, label="baseline")
        plotting.autoscale(ax, xv, "x")
        plotting.autoscale(ax, yv, "y")
        ax.set_xlabel(plotting.label(axis_quantity(problem.objectives[0]), xu))
        ax.set_ylabel(plotting.label(axis_quantity(problem.objectives[1]), yu))
        ax.set_title(f"{problem.name}: verified trade-off (rtol {problem.verify.rtol:g})")
        ax.legend(title="weight w of objective 1\n(objective 2: 1 − w)", loc="upper left", bbox_to_anchor=(1.02, 1.0),
                  fontsize=8)
        plotting.savefig(fig, Path(out_dir) / "pareto.png")
