"""Outputs of a calibration: the preset file, the Markdown/JSON report and the identifiability figure."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .._params import get_param
from .._validation import atomic_write
from .problem import BRISTLE_DAMPING_RATIO

__all__ = ["write_preset", "write_report", "plot_identifiability", "preset_values"]


def preset_values(result) -> dict:
    """Dotted name -> value of the calibrated design's fitted parameters (stored names: the
    damping ratio becomes friction.bristle_damping)."""
    d = result.design
    out = {}
    for p, v in zip(result.problem.parameters, result.values):
        if p.name == BRISTLE_DAMPING_RATIO:
            out["friction.bristle_damping"] = float(get_param(d, "friction.bristle_damping"))
        else:
            out[p.name] = float(v)
    return out


def write_preset(path, result, *, name: str, description: str, source: str, base: str = "paper",
                 static: dict | None = None):
    """A preset file that ``preset(path)`` and every ``--preset FILE.toml`` read back."""
    values = preset_values(result)
    ratio = dict(zip(result.problem.names, result.values)).get(BRISTLE_DAMPING_RATIO)
    lines = ["# msidm preset, written by msidm calibrate", "[preset]", f"name = {json.dumps(name)}",
             f"base = {json.dumps(base)}", f"description = {json.dumps(description)}", "", "[values]"]
    for k, v in (static or {}).items():
        lines.append(f"{json.dumps(k)} = {json.dumps(v)}")
    for k, v in values.items():
        lines.append(f"{json.dumps(k)} = {v:.10g}")
    lines += ["", "[provenance]"]
    for k, v in (static or {}).items():
        lines.append(f"{json.dumps(k)} = {json.dumps(f'calibration model choice ({source})')}")
    for p, v in zip(result.problem.parameters, result.values):
        key = "friction.bristle_damping" if p.name == BRISTLE_DAMPING_RATIO else p.name
        extra = f"; damping ratio {ratio:.3g} of critical fitted" if p.name == BRISTLE_DAMPING_RATIO else ""
        text = f"calibrated ({source}): {v:.4g} {p.unit}{extra}, inside [{p.lo:g}, {p.hi:g}] {p.unit}: {p.source}"
        lines.append(f"{json.dumps(key)} = {json.dumps(text)}")
    atomic_write(Path(path), lambda tmp: tmp.write_bytes(("\n".join(lines) + "\n").encode()))


def plot_identifiability(path, result, ident, *, close: bool = True):
    """identifiability.png: the singular values of the residuals' Jacobian (in log parameters) with
    their directions, and the objective's profile along each parameter; returns the figure (left
    open with ``close=False``, as a notebook shows it)."""
    from .. import plotting

    plt = plotting.pyplot()
    plt.rcParams.update(plotting.STYLE)
    from matplotlib.ticker import NullFormatter

    names = [p.name.split(".")[-1] for p in result.problem.parameters]
    n = len(names)
    cols = 4
    rows = 1 + math.ceil(n / cols)
    fig = plt.figure(figsize=(3.4 * cols, 2.7 * rows + 0.6))
    ax = fig.add_subplot(rows, 1, 1)
    sv = ident["singular_values"]
    ax.bar(range(len(sv)), np.maximum(sv, 1e-12), color="C0")
    ax.set_yscale("log")
    ax.set_xticks(range(len(sv)))
    ax.set_xticklabels([f"s{k + 1}\n" + _direction_text(ident["directions"][k], names, top=2) for k in range(len(sv))],
                       fontsize=7)
    ax.set_ylabel(plotting.label("singular value", "1"))
    ax.set_xlabel(plotting.label("direction in log-parameter space (its two largest weights)", "1"))
    ax.set_title("Jacobian of the data residuals in log parameters: small values = combinations the data do not pin")
    for j in range(n):
        a = fig.add_subplot(rows, cols, cols + 1 + j)
        grid, cost = ident["profile_values"][j], np.maximum(ident["profile_cost"][j], 1e-9)
        a.semilogx(grid, cost, "o-", ms=3, label="profile")
        a.axvline(result.values[j], color="k", lw=0.8, ls="--", label="fitted")
        k = int(np.argmin(np.abs(np.log(grid / result.values[j]))))  # the optimum is one of the profile's points
        a.plot([grid[k]], [cost[k]], "*", color="C3", ms=8, label="optimum")
        a.xaxis.set_minor_formatter(NullFormatter())  # minor labels collide on short log ranges
        a.set_yscale("log")
        p = result.problem.parameters[j]
        a.set_xlabel(plotting.label(names[j], p.unit), fontsize=8)
        a.set_ylabel(plotting.label("objective", "1"), fontsize=8)
        a.tick_params(labelsize=7)
        if j == 0:
            a.legend(fontsize=7)
    fig.suptitle("Identifiability at the calibrated optimum: objective 0.5 |residuals|^2 along each parameter "
                 "(others fixed)", fontsize=9)
    plotting.savefig(fig, path, close=close)
    return fig


def _direction_text(v, names, top=3):
    order = np.argsort(-np.abs(v))[:top]
    return "\n".join(f"{v[k]:+.2f} {names[k]}" for k in order)


def identifiability_table(result, ident, *, pinned=0.1):
    """Markdown rows: each singular value with its direction and whether the data pin it."""
    names = [p.name for p in result.problem.parameters]
    sv = ident["singular_values"]
    lines = ["| singular value | pinned by the data | direction (log-parameter weights, largest first) |",
             "|---:|---|---|"]
    for k, s in enumerate(sv):
        v = ident["directions"][k]
        order = np.argsort(-np.abs(v))[:4]
        lines.append(f"| {s:.3g} | {'yes' if s >= pinned * sv[0] and s > 1e-3 else 'no'} | "
                     + ", ".join(f"{v[j]:+.2f} {names[j]}" for j in order) + " |")
    return lines


def posterior_lines(post, level: float = 0.9):
    """Markdown lines: the posterior's method, each value's ``level`` interval (weighted beside
    unweighted where the draws carry importance weights) and its diagnostics."""
    d = post.diagnostics
    lo, hi = post.interval(level)
    weighted = post.log_weights is not None
    lines = [f"Method: {post.method}, {post.n_draws} draws in posterior.json (docs/calibration.md, \"Posterior\"). "
             f"Central {100 * level:.0f} % intervals; they cover the parameters' uncertainty given the data, "
             "their sigmas and the priors, not the model's own form error.", ""]
    head = "| parameter | fitted | interval |" + (" importance-weighted interval |" if weighted else "")
    lines += [head, "|---|---:|---|" + ("---|" if weighted else "")]
    if weighted:
        wlo, whi = post.weighted_interval(level)
    for j, name in enumerate(post.names):
        row = f"| {name} | {post.optimum[j]:.4g} | {lo[j]:.4g} – {hi[j]:.4g} |"
        lines.append(row + (f" {wlo[j]:.4g} – {whi[j]:.4g} |" if weighted else ""))
    if post.method == "nuts":
        lines += ["", f"NUTS: {d['chains']} chains × {d['draws_per_chain']} draws after {d['warmup']} warm-up steps; "
                  f"largest R-hat {d['max_rhat']:.3f}, smallest bulk ESS {d['min_ess_bulk']:.0f}, {d['divergences']} "
                  f"divergences ({d['warmup_divergences']} in warm-up), {d['gradient_evaluations']} gradients, "
                  f"{d['seconds']:.0f} s ({d['seconds_per_gradient']:.2f} s per gradient)."]
    chk = d.get("check")
    if chk:
        by = ", ".join(f"{k}: {100 * v:.1f} %" for k, v in chk["violating_by_condition"].items())
        lines += ["", f"Check of the Laplace draws through the engine ({chk['mode']}): {100 * chk['violating_fraction']:.1f} % "
                  f"violate a one-sided stick-slip condition ({by or 'none in the targets'}), "
                  f"{100 * chk['failed_fraction']:.1f} % fail; effective sample size of the importance weights "
                  f"{chk['weights_ess']:.1f} of {chk['draws']} ({100 * chk['weights_ess_fraction']:.1f} %)"
                  + (f"; {chk['kept']} draws kept." if "kept" in chk else ".")]
        from .posterior import POOR_ESS_FRACTION

        if chk["weights_ess_fraction"] < POOR_ESS_FRACTION:
            lines += ["", "The Laplace normal is far from the exact posterior here: its intervals are not to be "
                      "trusted, and the weighted ones rest on few draws. `--sampler nuts` samples the exact posterior."]
    return lines


def posterior_summary(post, level: float = 0.9) -> dict:
    """The posterior's intervals and diagnostics for calibration.json."""
    lo, hi = post.interval(level)
    out = dict(method=post.method, draws=post.n_draws, level=level, lower=dict(zip(post.names, map(float, lo))),
               upper=dict(zip(post.names, map(float, hi))),
               diagnostics={k: v for k, v in post.diagnostics.items() if k != "laplace_mean_log"})
    if post.log_weights is not None:
        wlo, whi = post.weighted_interval(level)
        out.update(weighted_lower=dict(zip(post.names, map(float, wlo))), weighted_upper=dict(zip(post.names, map(float, whi))))
    return out


def write_report(out_dir, result, ident, extra: dict | None = None, post=None):
    """calibration.md and calibration.json in ``out_dir`` (with ``post``, a ``Posterior``: its section)."""
    out = Path(out_dir)
    prob = result.problem
    lines = ["# Calibration", "", f"Targets: {prob.targets.name or 'user data'}; {len(prob.parameters)} fitted "
             f"parameters; best of {len(result.starts)} Levenberg-Marquardt starts, {result.seconds:.0f} s. "
             f"Objective 0.5 |residuals|^2: {result.data_cost:.4g} (data) + "
             f"{result.cost - result.data_cost:.3g} (weak prior).", "", "## Targets", "",
             "| target | measured | model | residual (sigma) |", "|---|---:|---:|---:|"]
    k = 0
    for t in prob.targets.steps:
        model = t.step + result.residuals[k] * t.sigma
        lines.append(f"| {t.label or 'step'} at {t.current:g} A, {t.frequency:g} Hz | {t.step * 1e6:.4g} µm | "
                     f"{model * 1e6:.4g} µm | {result.residuals[k]:+.3f} |")
        k += 1
    for t in prob.targets.stick_slip:
        want = "stick-slip lost (margin 0)" if t.lost else "stick-slip (margin < -0.5)"
        lines.append(f"| {t.label or 'stick-slip'} at {t.current:g} A, {t.frequency:g} Hz | {want} | "
                     f"residual {result.residuals[k]:+.3f} | {result.residuals[k]:+.3f} |")
        k += 1
    lines += ["", "## Fitted parameters", "", "| parameter | value | range | source of the range | start values |",
              "|---|---:|---|---|---|"]
    for j, p in enumerate(prob.parameters):
        starts = ", ".join(f"{s['values0'][j]:.3g}" for s in result.starts)
        lines.append(f"| {p.name} | {result.values[j]:.4g} {p.unit} | [{p.lo:g}, {p.hi:g}] | {p.source} | {starts} |")
    lines += ["", "Starts (cost after Levenberg-Marquardt): " + ", ".join(f"{s['cost']:.4g}" for s in result.starts),
              "", "## Identifiability", "",
              "Singular values of the Jacobian of the data residuals with respect to the logarithm of each "
              "parameter, at the optimum. A direction whose singular value is small changes the fit little: "
              "the data do not pin that combination (it is held by the weak prior).", ""]
    lines += identifiability_table(result, ident)
    lines += ["", "Profiles (objective along each parameter over its range, the others at the optimum): "
              "identifiability.png."]
    if post is not None:
        lines += ["", "## Posterior", ""] + posterior_lines(post)
    if extra:
        lines += ["", "## Notes", ""] + [f"- {k}: {v}" for k, v in extra.items()]
    atomic_write(out / "calibration.md", lambda tmp: tmp.write_bytes(("\n".join(lines) + "\n").encode()))
    summary = dict(targets=prob.targets.name, parameters=prob.names, values=[float(v) for v in result.values],
                   cost=result.cost, data_cost=result.data_cost, residuals=[float(r) for r in result.residuals],
                   starts=[dict(values0=[float(x) for x in s["values0"]], values=[float(x) for x in s["values"]],
                                cost=s["cost"], steps=s["steps"]) for s in result.starts],
                   singular_values=[float(s) for s in ident["singular_values"]],
                   directions=np.asarray(ident["directions"]).tolist(), seconds=result.seconds, **(extra or {}))
    if post is not None:
        summary["posterior"] = posterior_summary(post)
    atomic_write(out / "calibration.json", lambda tmp: tmp.write_bytes(json.dumps(summary, indent=2, default=float).encode()))

