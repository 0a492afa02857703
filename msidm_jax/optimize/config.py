"""Optimization configs: a TOML file read into a frozen, validated ``Problem``.

The reader checks what only the file can say (unknown keys, types, which keys go with which
metric or goal); the value checks of ``Envelope``, ``Variable``, ``Term`` and ``Problem`` run on
their construction, and the reader adds the file and the section to their errors. configs/optimize/
has the shipped problems; docs/optimization.md documents the format.
"""

from __future__ import annotations

import os

from .. import objectives as ob
from .._config import NAMES, parameter_range
from .._limits import LIMIT_NAMES
from .._params import ALIASES, STATIC_OPTIONS, ParameterError, preset, set_params
from .._validation import ConfigError, choice, number, parse_toml, read_text, unknown_key
from .envelope import ENVELOPE_KEYS, Envelope
from .problem import METRIC_NAMES, OPTIMIZER_RANGES, Problem, Term, Variable
from .robust import POSTERIOR_RANGES, ROBUST_RANGES, Robust, Uncertainty, load_posterior

TOP_KEYS = {"problem", "baseline", "variables", "envelope", "limits", "objective", "constraint", "fidelity",
            "verify", "optimizer", "pareto", "posterior", "robust"}
TERM_KEYS = {"metric", "current", "frequency", "goal", "target", "scale", "weight", "measure", "min", "max",
             "label", "step", "statistic", "q", "k", "p"}
POSTERIOR_KEYS = {"source"} | set(POSTERIOR_RANGES)
ROBUST_KEYS = {"statistic"} | set(ROBUST_RANGES)
OPTIMIZER_KEYS = set(OPTIMIZER_RANGES) | {"schedule"}


def _table(path, key, value, allowed):
    if not isinstance(value, dict):
        raise ConfigError(path, key, f"must be a table, got {type(value).__name__}")
    extra = sorted(set(value) - set(allowed))
    if extra:
        raise unknown_key(path, f"{key}.{extra[0]}", extra[0], allowed)
    return value


def _text(path, key, value):
    if not isinstance(value, str):
        raise ConfigError(path, key, f"{value!r} is not a string", value=value)
    return value


def _build(path, prefix, cls, **kw):
    """``cls(**kw)``, its construction errors located in ``path`` under ``prefix``."""
    try:
        return cls(**kw)
    except ConfigError as exc:
        raise exc.located(path, prefix) from None


def _fidelity(path, key, table, default: ob.Fidelity):
    _table(path, key, table, set(ob.Fidelity._fields))
    kw = {}
    for k, v in table.items():
        if k in ("n_cycles", "n_transient", "samples_per_cycle", "checkpoints"):
            kw[k] = number(path, f"{key}.{k}", v, 1, 10000, integer=True)
        elif k in ("rtol", "atol"):
            kw[k] = number(path, f"{key}.{k}", v, 0.0, 1.0, lo_open=True)
        elif k == "solver":
            from .._simulate import SOLVERS

            kw[k] = choice(path, f"{key}.{k}", v, tuple(SOLVERS))
        elif k == "mode":
            kw[k] = choice(path, f"{key}.{k}", v, ("reverse", "forward"))
    return default._replace(**kw)


def _term(path, key, table, amp, *, constraint, robust=None):
    _table(path, key, table, TERM_KEYS)
    if "metric" not in table:
        raise ConfigError(path, f"{key}.metric", f"missing; use one of {', '.join(METRIC_NAMES)}")
    metric = table["metric"]  # Term checks it, and every other value
    kw: dict = {"metric": metric, "label": _text(path, f"{key}.label", table.get("label", "")),
                "scale": table.get("scale", "linear" if metric == "linearity" else "log")}
    if "current" in table:
        if metric == "current_for_step":
            raise ConfigError(path, f"{key}.current", "not used with metric 'current_for_step' (the current is the metric)")
        kw["current"] = number(path, f"{key}.current", table["current"], 0.0, amp)
    if "frequency" in table:
        kw["frequency"] = number(path, f"{key}.frequency", table["frequency"], 0.0, 1e5, lo_open=True)
    kw["weight"] = number(path, f"{key}.weight", table.get("weight", 100.0 if constraint else 1.0), 0.0, 1e12)
    if "step" in table:
        if metric != "current_for_step":
            raise ConfigError(path, f"{key}.step", "only used with metric = 'current_for_step'")
        kw["step"] = number(path, f"{key}.step", table["step"], 0.0, 1.0, lo_open=True)
    if "measure" in table:
        kw["measure"] = table["measure"]
    # Robust statistics: the term's own, else the [robust] table's defaults (Term checks the values,
    # Problem which go with which term).
    for k in ("statistic", "q", "k", "p"):
        if k in table:
            kw[k] = table[k]
    if robust is not None:
        if constraint:
            kw.setdefault("p", robust.p)
        else:
            kw.setdefault("statistic", robust.statistic)
            if kw["statistic"] == "quantile":
                kw.setdefault("q", robust.q)
            elif kw["statistic"] == "mean_std":
                kw.setdefault("k", robust.k)
    if constraint:
        for k in ("goal", "target"):
            if k in table:
                raise ConfigError(path, f"{key}.{k}", "not used in a [[constraint]]; give min and/or max")
        pos = kw["scale"] == "log"
        if "min" in table:
            kw["minimum"] = number(path, f"{key}.min", table["min"], 0.0, 1e12, lo_open=pos)
        if "max" in table:
            kw["maximum"] = number(path, f"{key}.max", table["max"], 0.0, 1e12, lo_open=pos)
        kw["goal"] = "constraint"
    else:
        for k in ("min", "max"):
            if k in table:
                raise ConfigError(path, f"{key}.{k}", "not used in an [[objective]]; put bounds in a [[constraint]]")
        kw["goal"] = table.get("goal", "minimize")
        if "target" in table:
            if kw["goal"] != "target":
                raise ConfigError(path, f"{key}.target", "only used with goal = 'target'")
            kw["target"] = number(path, f"{key}.target", table["target"], 0.0, 1e12, lo_open=True)
    return _build(path, key, Term, **kw)


def _variables(path, var_t):
    if not var_t:
        raise ConfigError(path, "variables",
                          "missing or empty: name at least one design variable with [lo, hi] bounds")
    _table(path, "variables", var_t, set(ob.DESIGN_PARAMETERS) | set(NAMES))
    variables = []
    for vname, bounds in var_t.items():
        key = f"variables.{vname}"
        if not (isinstance(bounds, list) and len(bounds) == 2):
            raise ConfigError(path, key, f"must be [lo, hi], got {bounds!r}")
        plo, phi, plo_open, _, unit = parameter_range(vname)
        lo = number(path, key + "[0]", bounds[0], plo, phi, lo_open=plo_open)
        hi = number(path, key + "[1]", bounds[1], plo, phi, lo_open=plo_open)
        if vname in ALIASES:
            alias = ALIASES[vname]
            if alias.target in var_t:
                raise ConfigError(path, key, f"give {vname} or {alias.target}, not both")
            vname, lo, hi, unit = alias.target, alias.to_target(lo), alias.to_target(hi), parameter_range(alias.target)[4]
        variables.append(_build(path, key, Variable, name=vname, lo=lo, hi=hi, log=lo > 0, unit=unit))
    return tuple(variables)


def parse_config(data: dict, path: str = "<config>") -> Problem:
    """Validate a config (a dict, as tomllib reads it) into a Problem; raise ConfigError."""
    _table(path, "(top level)", data, TOP_KEYS)
    prob = _table(path, "problem", data.get("problem", {}), {"name", "description"})
    name = _text(path, "problem.name", prob.get("name", os.path.splitext(os.path.basename(path))[0]))
    description = _text(path, "problem.description", prob.get("description", ""))

    limits = _table(path, "limits", data.get("limits", {}), {"amplifier_current", "validity", "validity_weight"})
    amp = number(path, "limits.amplifier_current", limits.get("amplifier_current", 4.0), 0.0, 100.0, lo_open=True)
    validity = limits.get("validity", True)
    if isinstance(validity, bool):
        validity = LIMIT_NAMES if validity else ()
    elif not (isinstance(validity, list) and all(isinstance(v, str) for v in validity)):
        raise ConfigError(path, "limits.validity", "must be true, false or a list of limit names",
                          allowed=", ".join(LIMIT_NAMES))
    for v in validity:
        choice(path, "limits.validity", v, LIMIT_NAMES)
    validity_weight = number(path, "limits.validity_weight", limits.get("validity_weight", 100.0), 0.0, 1e6)
    env = _build(path, "envelope", Envelope, **_table(path, "envelope", data.get("envelope", {}), set(ENVELOPE_KEYS)))
    try:
        env.check_fit()
    except ConfigError as exc:
        raise exc.located(path, "envelope") from None

    base_t = _table(path, "baseline", data.get("baseline", {}), {"preset", "set"})
    try:
        design = preset(str(base_t.get("preset", "paper")))
    except ParameterError as exc:
        raise ConfigError(path, "baseline.preset", str(exc)) from None
    sets = _table(path, "baseline.set", base_t.get("set", {}), set(NAMES) | set(STATIC_OPTIONS))
    vals = {k: (choice(path, f"baseline.set.{k}", v, STATIC_OPTIONS[k]) if k in STATIC_OPTIONS
                else number(path, f"baseline.set.{k}", v)) for k, v in sets.items()}
    try:
        design = set_params(design, **vals)
    except ParameterError as exc:
        raise ConfigError(path, "baseline.set", str(exc)) from None

    posterior = robust = None
    if "posterior" in data:
        post_t = dict(_table(path, "posterior", data["posterior"], POSTERIOR_KEYS))
        if "source" not in post_t:
            raise ConfigError(path, "posterior.source", "missing: a preset with a shipped posterior (\"zhao2018\") "
                                                        "or a posterior file (msidm calibrate's posterior.json)")
        try:
            post = load_posterior(post_t["source"], os.path.dirname(os.path.abspath(path)) if path != "<config>"
                                  else None)
        except ConfigError as exc:
            raise exc.located(path) from None
        posterior = _build(path, None, Uncertainty, post=post, **post_t)
    if "robust" in data:
        robust = _build(path, None, Robust, **_table(path, "robust", data["robust"], ROBUST_KEYS))

    variables = _variables(path, data.get("variables"))
    objs = data.get("objective")
    if objs is not None and not isinstance(objs, list):
        raise ConfigError(path, "objective", "must be an array of tables: write [[objective]]")
    objectives = tuple(_term(path, f"objective[{i}]", t, amp, constraint=False, robust=robust)
                       for i, t in enumerate(objs or []))
    cons = data.get("constraint", [])
    if not isinstance(cons, list):
        raise ConfigError(path, "constraint", "must be an array of tables: write [[constraint]]")
    constraints = tuple(_term(path, f"constraint[{i}]", t, amp, constraint=True, robust=robust)
                        for i, t in enumerate(cons))

    fidelity = _fidelity(path, "fidelity", data.get("fidelity", {}), ob.FAST)
    verify = _fidelity(path, "verify", data.get("verify", {}), ob.TIGHT)
    kw = dict(_table(path, "optimizer", data.get("optimizer", {}), OPTIMIZER_KEYS))
    if "pareto" in data:
        w = _table(path, "pareto", data["pareto"], {"weights"}).get("weights")
        if not isinstance(w, list):
            raise ConfigError(path, "pareto.weights", "must be a list of at least 2 weights in [0, 1]")
        kw["pareto_weights"] = tuple(w)
    return _build(path, None, Problem, name=name, description=description, baseline=design, variables=variables,
                  objectives=objectives, constraints=constraints, envelope=env, amplifier_current=amp,
                  fidelity=fidelity, verify=verify, validity=tuple(validity), validity_weight=validity_weight,
                  posterior=posterior, robust=robust, **kw)


def load_config(path: str) -> Problem:
    """Read and validate a TOML config (data only, never executed)."""
    return parse_config(parse_toml(read_text(path), path), path)
