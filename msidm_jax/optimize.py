"""Gradient-based design optimization with optax: bounded, envelope-constrained, multi-start.

A problem (usually a TOML config, ``load_config``) names design variables with bounds, an
envelope and amplifier limit, weighted objectives and metric constraints. Variables are mapped
from unconstrained coordinates u by a *sequential (triangular) reparametrization*: each variable
gets the interval its box bounds and the geometric constraints leave it, given the variables
before it (and the lower bounds of the ones after it), and is a sigmoid (log-sigmoid for positive
bounds) of its u within that interval. Every u is therefore a feasible design: positive masses
and stiffnesses, the rod inside the coil, rod + coil + return path inside the envelope's
cross-section, rod + counter mass inside its length, the current within the amplifier limit and
an optional total-mass limit. Metric constraints (e.g. a step of at least 12.7 um at 4 A) are
quadratic penalties in log space and are re-checked on the verified design.

Adam with a warm-up/cosine schedule runs on a batch of starts together (``jax.vmap``); the final
designs are re-simulated at tight tolerance (``objectives.TIGHT``) and those numbers are reported.
docs/optimization.md documents the model of the envelope and the choices.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import tomllib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import objectives as ob
from ._params import ALIASES, PARAMETER_NAMES, ParameterError, parameter_specs, preset


class ConfigError(ValueError):
    """A bad optimization config: says which file, which key and what is allowed."""


# ------------------------------------------------------------------------------------ envelope

@dataclasses.dataclass(frozen=True)
class Envelope:
    """Geometric model of the mechanism's envelope (SI). See docs/optimization.md.

    Cross-section (a disc of ``diameter``): rod area A_r + coil winding area N a_w / fill +
    return-path area A_m <= pi D^2 / 4, and the rod sits inside the coil: A_r (1 + margin) <= A_m.
    Length: rod length l_r (= coil length) + counter-mass length + ``fixed_length`` <= ``length``;
    the counter mass is a cylinder of ``counter_mass_density`` and ``counter_mass_diameter``, so its
    length is m / (rho pi d_c^2 / 4). Optional: slider + counter mass <= ``max_total_mass``.
    """

    diameter: float = 0.040
    length: float = 0.180
    fixed_length: float = 0.030
    counter_mass_density: float = 8960.0      # copper (the paper's counter mass)
    counter_mass_diameter: float = 0.036
    wire_area: float = 0.196e-6               # 0.5 mm copper wire
    fill_factor: float = 0.6
    rod_coil_margin: float = 0.01
    max_total_mass: float | None = None

    @property
    def area(self):
        return math.pi * self.diameter**2 / 4.0

    @property
    def counter_mass_section(self):
        return math.pi * self.counter_mass_diameter**2 / 4.0


ENVELOPE_KEYS = {f.name: f for f in dataclasses.fields(Envelope)}

# Order of the sequential reparametrization (variables outside it come after, box-bounded only).
CONSTRAINED_ORDER = ("mechanics.counter_mass", "mechanics.slider_mass", "coil.turns", "coil.field_area",
                     "rod.area", "rod.length")


def envelope_usage(values: dict, env: Envelope) -> dict:
    """Constraint values (<= 0 is feasible) of a design's geometry, from a dict of parameter values."""
    ar, am, n = values["rod.area"], values["coil.field_area"], values["coil.turns"]
    lr, m, big_m = values["rod.length"], values["mechanics.counter_mass"], values["mechanics.slider_mass"]
    out = {
        "cross_section": ar + am + n * env.wire_area / env.fill_factor - env.area,
        "rod_inside_coil": ar * (1.0 + env.rod_coil_margin) - am,
        "length": lr + m / (env.counter_mass_density * env.counter_mass_section) + env.fixed_length - env.length,
    }
    if env.max_total_mass is not None:
        out["total_mass"] = m + big_m - env.max_total_mass
    return out


def _interval(name, known: dict, env: Envelope):
    """(lo, hi) that the geometric constraints leave for ``name`` given ``known`` values (others at
    their lower bound or fixed value, as the caller put them in ``known``)."""
    g = known
    inf = math.inf
    rho_a = env.counter_mass_density * env.counter_mass_section
    coil_area = lambda n: n * env.wire_area / env.fill_factor  # noqa: E731
    if name == "mechanics.counter_mass":
        hi = rho_a * (env.length - env.fixed_length - g["rod.length"])
        if env.max_total_mass is not None:
            hi = jnp.minimum(hi, env.max_total_mass - g["mechanics.slider_mass"])
        return -inf, hi
    if name == "mechanics.slider_mass":
        if env.max_total_mass is None:
            return -inf, inf
        return -inf, env.max_total_mass - g["mechanics.counter_mass"]
    if name == "coil.turns":
        return -inf, (env.area - g["rod.area"] - g["coil.field_area"]) * env.fill_factor / env.wire_area
    if name == "coil.field_area":
        return g["rod.area"] * (1.0 + env.rod_coil_margin), env.area - g["rod.area"] - coil_area(g["coil.turns"])
    if name == "rod.area":
        return -inf, jnp.minimum(g["coil.field_area"] / (1.0 + env.rod_coil_margin),
                                 env.area - g["coil.field_area"] - coil_area(g["coil.turns"]))
    if name == "rod.length":
        return -inf, env.length - env.fixed_length - g["mechanics.counter_mass"] / rho_a
    return -inf, inf


# ------------------------------------------------------------------------------------ problem

@dataclasses.dataclass(frozen=True)
class Variable:
    name: str
    lo: float
    hi: float
    log: bool
    unit: str


@dataclasses.dataclass(frozen=True)
class Term:
    """One objective term or metric constraint."""

    metric: str                 # step | speed | resolution | range | linearity | current
    current: float | None = None
    frequency: float | None = None
    goal: str = "minimize"      # minimize | maximize | target (objectives); min/max for constraints
    target: float | None = None
    scale: str = "log"          # log | linear
    weight: float = 1.0
    measure: str = "r2"         # linearity only
    step: float | None = None   # current_for_step only: the step (m) to reach
    minimum: float | None = None
    maximum: float | None = None
    label: str = ""


@dataclasses.dataclass(frozen=True)
class Problem:
    name: str
    description: str
    baseline: Any                       # Design
    variables: tuple
    objectives: tuple
    constraints: tuple = ()
    envelope: Envelope = Envelope()
    amplifier_current: float = 4.0
    fidelity: ob.Fidelity = ob.FAST
    verify: ob.Fidelity = ob.TIGHT
    steps: int = 60
    learning_rate: float = 0.1
    schedule: str = "warmup_cosine"
    warmup: int = 5
    starts: int = 4
    seed: int = 0
    spread: float = 1.0
    clip: float = 5.0                    # per-start gradient-norm clip before Adam (0: off)
    pareto_weights: tuple | None = None  # weight of objective 0; objective 1 gets 1 - w

    @property
    def names(self):
        return tuple(v.name for v in self.variables)


def _ordered(variables):
    rank = {n: i for i, n in enumerate(CONSTRAINED_ORDER)}
    return tuple(sorted(variables, key=lambda v: rank.get(v.name, len(rank))))


def _geometry_values(design):
    return {n: ob.get_value(design, n) for n in CONSTRAINED_ORDER}


def _feasible_interval(problem: Problem, k: int, values: dict):
    """Envelope interval of variable k given the values already chosen for variables 0..k-1.

    Later variables sit at their lower bounds, fixed parameters at the baseline's values.
    """
    ctx = dict(_geometry_values(problem.baseline))
    for later in problem.variables[k + 1:]:
        if later.name in ctx:
            ctx[later.name] = later.lo
    ctx.update(values)
    return _interval(problem.variables[k].name, ctx, problem.envelope)


def to_design(problem: Problem, u):
    """Physical design of unconstrained coordinates u (n_vars,), feasible by construction."""
    values = {}
    for k, var in enumerate(problem.variables):
        clo, chi = _feasible_interval(problem, k, values)
        lo = jnp.maximum(var.lo, clo)
        hi = jnp.minimum(var.hi, chi)
        hi = jnp.maximum(hi, lo * (1.0 + 1e-12) if var.log else lo)
        s = jax.nn.sigmoid(u[k])
        x = lo * (hi / lo) ** s if var.log else lo + (hi - lo) * s
        values[var.name] = x
    return ob.with_params(problem.baseline, values), values


def from_design(problem: Problem, design):
    """Unconstrained coordinates of a design (clipped into its feasible intervals)."""
    values, us = {}, []
    for k, var in enumerate(problem.variables):
        clo, chi = _feasible_interval(problem, k, values)
        lo = max(var.lo, float(clo))
        hi = max(min(var.hi, float(chi)), lo)
        x = float(ob.get_value(design, var.name))
        if var.log:
            frac = (math.log(x) - math.log(lo)) / max(math.log(hi) - math.log(lo), 1e-300) if x > 0 else 0.0
        else:
            frac = (x - lo) / max(hi - lo, 1e-300)
        frac = min(max(frac, 1e-3), 1 - 1e-3)
        us.append(math.log(frac / (1 - frac)))
        x_in = lo * (hi / lo) ** frac if var.log else lo + (hi - lo) * frac
        values[var.name] = x_in
    return np.asarray(us)


# ------------------------------------------------------------------------------------ loss

def _metric_value(term: Term, design, fidelity, amplifier=4.0):
    if term.metric == "current":
        return design.drive.current_max
    if term.metric == "step":
        return ob.steady_step(design, term.current, term.frequency, fidelity=fidelity)
    if term.metric == "resolution":
        return ob.step_resolution(design, 0.4 if term.current is None else term.current, term.frequency,
                                  fidelity=fidelity)
    if term.metric == "speed":
        return ob.mean_speed(design, term.frequency, term.current, fidelity=fidelity)
    if term.metric == "range":
        return ob.step_range(design, ob.PAPER_CURRENTS, term.frequency, fidelity=fidelity)
    if term.metric == "linearity":
        return ob.linearity(design, None, term.frequency, measure=term.measure, fidelity=fidelity)
    if term.metric == "current_for_step":
        return ob.current_for_step(design, term.step, term.frequency, hi=amplifier, fidelity=fidelity,
                                   iters=12 if fidelity.rtol >= 1e-9 else 30)
    raise ValueError(term.metric)


def soft_log(x, x0):
    """log(x) for x > x0, continued linearly (same slope) below: finite value and a gradient that
    points back to positive x for zero or negative steps (a backward-moving design)."""
    return jnp.where(x > x0, jnp.log(jnp.maximum(x, x0)), math.log(x0) + (x - x0) / x0)


def _objective_term(term: Term, value):
    if term.scale == "linear":
        if term.goal == "minimize":
            return value
        if term.goal == "maximize":
            return -value
        r = (value - term.target) / abs(term.target)
        return r * r
    if term.goal == "minimize":  # the magnitude: a backward step is no finer than a forward one
        return ob.safe_log(jnp.abs(value))
    if term.goal == "maximize":
        return -soft_log(value, 1e-15)
    r = soft_log(value, 1e-3 * term.target) - math.log(term.target)
    return r * r


def _penalty(term: Term, value):
    log = term.scale == "log"
    p = 0.0
    if term.minimum is not None:
        v = soft_log(value, 1e-2 * term.minimum) if log else value
        lo = math.log(term.minimum) if log else term.minimum
        p = p + jax.nn.relu(lo - v) ** 2
    if term.maximum is not None:
        v = ob.safe_log(jnp.abs(value)) if log else value
        hi = math.log(term.maximum) if log else term.maximum
        p = p + jax.nn.relu(v - hi) ** 2
    return term.weight * p


def loss_terms(problem: Problem, u, weights):
    """(loss, aux) of one start: weights (n_objectives,) multiply the objective terms."""
    design, values = to_design(problem, u)
    fid = problem.fidelity
    obj_vals, con_vals = [], []
    loss = 0.0
    for k, term in enumerate(problem.objectives):
        m = _metric_value(term, design, fid, problem.amplifier_current)
        obj_vals.append(m)
        loss = loss + weights[k] * term.weight * _objective_term(term, m)
    for term in problem.constraints:
        m = _metric_value(term, design, fid, problem.amplifier_current)
        con_vals.append(m)
        loss = loss + _penalty(term, m)
    aux = dict(objectives=jnp.stack(obj_vals), constraints=jnp.stack(con_vals) if con_vals else jnp.zeros((0,)),
               values=jnp.stack([values[n] for n in problem.names]))
    return loss, aux


def _schedule(problem: Problem):
    lr, n = problem.learning_rate, problem.steps
    if problem.schedule == "constant":
        return optax.constant_schedule(lr)
    if problem.schedule == "exponential":
        return optax.exponential_decay(lr, transition_steps=max(n, 1), decay_rate=0.1)
    return optax.warmup_cosine_decay_schedule(0.1 * lr, lr, min(problem.warmup, max(n - 1, 0)), max(n, 1),
                                              end_value=0.02 * lr)


def start_points(problem: Problem):
    """(u0 (B, n), weights (B, n_obj)): the baseline first, then random starts around it."""
    u_base = from_design(problem, problem.baseline)
    rng = np.random.default_rng(problem.seed)
    n_obj = len(problem.objectives)
    if problem.pareto_weights is not None:
        ws = [(w, 1.0 - w) for w in problem.pareto_weights]
        per = problem.starts
        u0, wts = [], []
        for w in ws:
            for s in range(per):
                u0.append(u_base if s == 0 else u_base + problem.spread * rng.standard_normal(u_base.shape))
                wts.append(w)
        return jnp.asarray(np.array(u0)), jnp.asarray(np.array(wts))
    u0 = [u_base] + [u_base + problem.spread * rng.standard_normal(u_base.shape) for _ in range(problem.starts - 1)]
    return jnp.asarray(np.array(u0)), jnp.ones((len(u0), n_obj))


@dataclasses.dataclass
class Result:
    problem: Problem
    u: Any              # (B, n) final coordinates
    best_u: Any         # (B, n) best iterate of each start
    best_loss: Any      # (B,)
    weights: Any        # (B, n_obj)
    history: dict       # loss (steps, B), objectives (steps, B, n_obj), constraints, values (steps, B, n)
    seconds: float
    compile_seconds: float


def optimize(problem: Problem, *, log=print) -> Result:
    """Run Adam on all starts together; returns the history and the best iterate of each start."""
    u, weights = start_points(problem)
    opt = optax.adam(_schedule(problem))
    state = opt.init(u)
    vg = jax.vmap(jax.value_and_grad(lambda uu, w: loss_terms(problem, uu, w), has_aux=True))

    @jax.jit
    def step(u, state, weights):
        (loss, aux), g = vg(u, weights)
        ok = jnp.isfinite(loss)
        g = jnp.where(ok[:, None] & jnp.isfinite(g), g, 0.0)
        g_raw = g
        if problem.clip > 0:
            # Per start: a penalty's huge early gradient would otherwise sit in Adam's momentum for
            # tens of steps and carry the start far past the optimum (seen in problem a).
            norm = jnp.linalg.norm(g, axis=1, keepdims=True)
            g = g * jnp.minimum(1.0, problem.clip / jnp.maximum(norm, 1e-300))
        updates, state = opt.update(g, state, u)
        u_new = jnp.where(ok[:, None], u + updates, u)
        return u_new, state, loss, aux, g_raw

    hist = {"loss": [], "objectives": [], "constraints": [], "values": [], "grad_norm": []}
    best_u, best_loss = np.array(u), np.full(u.shape[0], np.inf)
    feas_u, feas_loss = np.array(u), np.full(u.shape[0], np.inf)  # best iterate meeting the constraints
    t0 = time.perf_counter()
    compile_s = 0.0
    for it in range(problem.steps + 1):
        u_prev = np.array(u)
        u, state, loss, aux, g = step(u, state, weights)
        loss = np.asarray(loss)
        if it == 0:
            compile_s = time.perf_counter() - t0
        better = np.isfinite(loss) & (loss < best_loss)
        best_loss = np.where(better, loss, best_loss)
        best_u[better] = u_prev[better]
        cons = np.asarray(aux["constraints"])
        feas = np.isfinite(loss)
        for j, t in enumerate(problem.constraints):
            if t.minimum is not None:
                feas &= cons[:, j] >= t.minimum
            if t.maximum is not None:
                feas &= cons[:, j] <= t.maximum
        fbetter = feas & (loss < feas_loss)
        feas_loss = np.where(fbetter, loss, feas_loss)
        feas_u[fbetter] = u_prev[fbetter]
        hist["loss"].append(loss)
        hist["objectives"].append(np.asarray(aux["objectives"]))
        hist["constraints"].append(np.asarray(aux["constraints"]))
        hist["values"].append(np.asarray(aux["values"]))
        hist["grad_norm"].append(np.linalg.norm(np.asarray(g), axis=1))
        if log and (it % max(problem.steps // 10, 1) == 0 or it == problem.steps):
            log(f"  iter {it:4d}  loss " + " ".join(f"{x: .4g}" for x in loss)
                + f"   ({time.perf_counter() - t0:.1f} s)")
    hist = {k: np.stack(v) for k, v in hist.items()}
    # Prefer each start's best iterate that meets the metric constraints (at the fast fidelity).
    found = np.isfinite(feas_loss)
    best_u[found] = feas_u[found]
    best_loss = np.where(found, feas_loss, best_loss)
    return Result(problem, np.asarray(u), best_u, best_loss, np.asarray(weights), hist,
                  time.perf_counter() - t0, compile_s)


# ------------------------------------------------------------------------------------ verify

_VERIFY_CACHE: dict = {}


def verify_terms(problem: Problem, design):
    """Objective and constraint metrics of a design at the verification fidelity (floats)."""
    key = (problem.objectives, problem.constraints, problem.verify)
    if key not in _VERIFY_CACHE:
        terms = problem.objectives + problem.constraints
        _VERIFY_CACHE[key] = jax.jit(lambda d: jnp.stack(
            [jnp.asarray(_metric_value(t, d, problem.verify, problem.amplifier_current), dtype=float)
             for t in terms]))
    return [float(x) for x in _VERIFY_CACHE[key](ob.as_arrays(design))]


# ------------------------------------------------------------------------------------ config

TOP_KEYS = {"problem", "baseline", "variables", "envelope", "limits", "objective", "constraint", "fidelity",
            "verify", "optimizer", "pareto"}
TERM_KEYS = {"metric", "current", "frequency", "goal", "target", "scale", "weight", "measure", "min", "max",
             "label", "step"}
METRIC_NAMES = ("step", "speed", "resolution", "range", "linearity", "current", "current_for_step")


def _err(path, key, msg):
    return ConfigError(f"{path}: {key}: {msg}")


def _num(path, key, value, lo=-math.inf, hi=math.inf, *, lo_open=False, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(path, key, f"{value!r} is not a number")
    if integer and not isinstance(value, int):
        raise _err(path, key, f"{value!r} is not an integer")
    v = float(value)
    bad = not math.isfinite(v) or (v <= lo if lo_open else v < lo) or v > hi
    if bad:
        raise _err(path, key, f"{value!r} is outside the allowed range {'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return int(value) if integer else v


def _table(path, key, value, allowed):
    if not isinstance(value, dict):
        raise _err(path, key, f"must be a table, got {type(value).__name__}")
    extra = set(value) - set(allowed)
    if extra:
        raise _err(path, f"{key}.{sorted(extra)[0]}", f"unknown key; allowed: {', '.join(sorted(allowed))}")
    return value


def _choice(path, key, value, choices):
    if value not in choices:
        raise _err(path, key, f"{value!r} is not allowed; use one of {', '.join(choices)}")
    return value


def _param_range(name):
    if name in ALIASES:
        alias = ALIASES[name]
        return alias.lo, alias.hi, True, alias.unit
    for n, f in parameter_specs():
        if n == name:
            lo, hi, lo_open, _ = f.metadata["range"]
            return lo, hi, lo_open, f.metadata["unit"]
    raise KeyError(name)


def _fidelity(path, key, table, default: ob.Fidelity):
    _table(path, key, table, set(ob.Fidelity._fields))
    kw = {}
    for k, v in table.items():
        if k in ("n_cycles", "n_transient", "samples_per_cycle", "checkpoints"):
            kw[k] = _num(path, f"{key}.{k}", v, 1, 10000, integer=True)
        elif k in ("rtol", "atol"):
            kw[k] = _num(path, f"{key}.{k}", v, 0.0, 1.0, lo_open=True)
        elif k == "solver":
            from ._simulate import SOLVERS

            kw[k] = _choice(path, f"{key}.{k}", v, tuple(SOLVERS))
        elif k == "mode":
            kw[k] = _choice(path, f"{key}.{k}", v, ("reverse", "forward"))
    fid = default._replace(**kw)
    if fid.n_cycles <= fid.n_transient:
        raise _err(path, f"{key}.n_cycles", f"{fid.n_cycles} must exceed n_transient = {fid.n_transient}")
    return fid


def _term(path, key, table, amp, *, constraint):
    _table(path, key, table, TERM_KEYS)
    if "metric" not in table:
        raise _err(path, f"{key}.metric", f"missing; use one of {', '.join(METRIC_NAMES)}")
    metric = _choice(path, f"{key}.metric", table["metric"], METRIC_NAMES)
    kw: dict = {"metric": metric, "label": str(table.get("label", ""))}
    if "current" in table:
        kw["current"] = _num(path, f"{key}.current", table["current"], 0.0, amp)
    if "frequency" in table:
        kw["frequency"] = _num(path, f"{key}.frequency", table["frequency"], 0.0, 1e5, lo_open=True)
    kw["scale"] = _choice(path, f"{key}.scale", table.get("scale", "linear" if metric == "linearity" else "log"),
                          ("log", "linear"))
    kw["weight"] = _num(path, f"{key}.weight", table.get("weight", 100.0 if constraint else 1.0), 0.0, 1e12)
    if metric == "current_for_step":
        if "step" not in table:
            raise _err(path, f"{key}.step", "missing: the step (m) whose current is the metric")
        kw["step"] = _num(path, f"{key}.step", table["step"], 0.0, 1.0, lo_open=True)
        if "current" in table:
            raise _err(path, f"{key}.current", "not used with metric 'current_for_step' (the current is the metric)")
    elif "step" in table:
        raise _err(path, f"{key}.step", "only used with metric = 'current_for_step'")
    if "measure" in table:
        kw["measure"] = _choice(path, f"{key}.measure", table["measure"], ("r2", "max_deviation"))
    if constraint:
        for k in ("goal", "target"):
            if k in table:
                raise _err(path, f"{key}.{k}", "not used in a [[constraint]]; give min and/or max")
        if "min" not in table and "max" not in table:
            raise _err(path, key, "a [[constraint]] needs min and/or max")
        pos = kw["scale"] == "log"
        if "min" in table:
            kw["minimum"] = _num(path, f"{key}.min", table["min"], 0.0, 1e12, lo_open=pos)
        if "max" in table:
            kw["maximum"] = _num(path, f"{key}.max", table["max"], 0.0, 1e12, lo_open=pos)
        kw["goal"] = "constraint"
    else:
        for k in ("min", "max"):
            if k in table:
                raise _err(path, f"{key}.{k}", "not used in an [[objective]]; put bounds in a [[constraint]]")
        kw["goal"] = _choice(path, f"{key}.goal", table.get("goal", "minimize"), ("minimize", "maximize", "target"))
        if kw["goal"] == "target":
            if "target" not in table:
                raise _err(path, f"{key}.target", "missing (goal = 'target')")
            kw["target"] = _num(path, f"{key}.target", table["target"], 0.0, 1e12, lo_open=True)
        elif "target" in table:
            raise _err(path, f"{key}.target", "only used with goal = 'target'")
    return Term(**kw)


def parse_config(data: dict, path: str = "<config>") -> Problem:
    """Validate a config (a dict, as tomllib reads it) into a Problem; raise ConfigError."""
    _table(path, "(top level)", data, TOP_KEYS)
    prob = _table(path, "problem", data.get("problem", {}), {"name", "description"})
    name = str(prob.get("name", os.path.splitext(os.path.basename(path))[0]))
    description = str(prob.get("description", ""))

    limits = _table(path, "limits", data.get("limits", {}), {"amplifier_current"})
    amp = _num(path, "limits.amplifier_current", limits.get("amplifier_current", 4.0), 0.0, 100.0, lo_open=True)

    env_t = _table(path, "envelope", data.get("envelope", {}), set(ENVELOPE_KEYS))
    env_kw = {}
    for k, v in env_t.items():
        if k == "rod_coil_margin":
            env_kw[k] = _num(path, f"envelope.{k}", v, 0.0, 10.0)
        elif k == "fill_factor":
            env_kw[k] = _num(path, f"envelope.{k}", v, 0.0, 1.0, lo_open=True)
        else:
            env_kw[k] = _num(path, f"envelope.{k}", v, 0.0, 1e6, lo_open=(k != "fixed_length"))
    env = Envelope(**env_kw)
    if env.counter_mass_diameter > env.diameter:
        raise _err(path, "envelope.counter_mass_diameter",
                   f"{env.counter_mass_diameter:g} m must not exceed envelope.diameter = {env.diameter:g} m")

    base_t = _table(path, "baseline", data.get("baseline", {}), {"preset", "set"})
    try:
        design = preset(str(base_t.get("preset", "paper")))
    except ParameterError as exc:
        raise _err(path, "baseline.preset", str(exc)) from None
    sets = _table(path, "baseline.set", base_t.get("set", {}), set(PARAMETER_NAMES) | set(ALIASES))
    vals = {}
    for k, v in sets.items():
        vals[k] = _num(path, f"baseline.set.{k}", v)
    try:
        design = ob.with_params(design, {k: v for k, v in vals.items()})
    except ParameterError as exc:
        raise _err(path, "baseline.set", str(exc)) from None
    if float(design.drive.current_max) > amp:
        raise _err(path, "baseline.set.drive.current_max",
                   f"{float(design.drive.current_max):g} A exceeds limits.amplifier_current = {amp:g} A")

    var_t = data.get("variables")
    if not var_t:
        raise _err(path, "variables", "missing or empty: name at least one design variable with [lo, hi] bounds")
    allowed_vars = set(ob.DESIGN_PARAMETERS) | set(ALIASES) | {"drive.frequency", "drive.rise_fraction",
                                                "drive.current_min"} | set(PARAMETER_NAMES)
    _table(path, "variables", var_t, allowed_vars)
    variables = []
    for vname, bounds in var_t.items():
        key = f"variables.{vname}"
        if not (isinstance(bounds, list) and len(bounds) == 2):
            raise _err(path, key, f"must be [lo, hi], got {bounds!r}")
        plo, phi, plo_open, unit = _param_range(vname)
        lo = _num(path, key + "[0]", bounds[0], plo, phi, lo_open=plo_open)
        hi = _num(path, key + "[1]", bounds[1], plo, phi, lo_open=plo_open)
        if not lo < hi:
            raise _err(path, key, f"lower bound {lo:g} must be below upper bound {hi:g} {unit}")
        if vname == "drive.current_max" and hi > amp:
            raise _err(path, key + "[1]", f"{hi:g} A exceeds limits.amplifier_current = {amp:g} A")
        if vname in ALIASES:
            alias = ALIASES[vname]
            if alias.target in var_t:
                raise _err(path, key, f"give {vname} or {alias.target}, not both")
            vname, lo, hi, unit = alias.target, alias.to_target(lo), alias.to_target(hi), _param_range(alias.target)[3]
        variables.append(Variable(vname, lo, hi, lo > 0, unit))
    variables = _ordered(variables)

    # Feasibility of the geometric constraints with every variable at its lower bound.
    at_lo = {n: float(ob.get_value(design, n)) for n in CONSTRAINED_ORDER}
    at_lo.update({v.name: v.lo for v in variables if v.name in at_lo})
    for cname, g in envelope_usage(at_lo, env).items():
        if g > 0:
            raise _err(path, "envelope", f"infeasible: the {cname.replace('_', ' ')} constraint is violated by "
                                         f"{g:.3g} (SI) even with every variable at its lower bound")

    objs = data.get("objective")
    if not objs:
        raise _err(path, "objective", "missing: give at least one [[objective]]")
    if not isinstance(objs, list):
        raise _err(path, "objective", "must be an array of tables: write [[objective]]")
    objectives = tuple(_term(path, f"objective[{i}]", t, amp, constraint=False) for i, t in enumerate(objs))
    cons = data.get("constraint", [])
    if not isinstance(cons, list):
        raise _err(path, "constraint", "must be an array of tables: write [[constraint]]")
    constraints = tuple(_term(path, f"constraint[{i}]", t, amp, constraint=True) for i, t in enumerate(cons))
    for i, t in enumerate(objectives + constraints):
        if t.metric == "current" and "drive.current_max" not in [v.name for v in variables]:
            raise _err(path, "objective" if i < len(objectives) else "constraint",
                       "metric 'current' needs drive.current_max among the [variables]")

    fidelity = _fidelity(path, "fidelity", data.get("fidelity", {}), ob.FAST)
    verify = _fidelity(path, "verify", data.get("verify", {}), ob.TIGHT)

    opt_t = _table(path, "optimizer", data.get("optimizer", {}),
                   {"steps", "learning_rate", "schedule", "warmup", "starts", "seed", "spread", "clip"})
    kw = dict(
        steps=_num(path, "optimizer.steps", opt_t.get("steps", 60), 0, 100000, integer=True),
        learning_rate=_num(path, "optimizer.learning_rate", opt_t.get("learning_rate", 0.1), 0.0, 100.0,
                           lo_open=True),
        schedule=_choice(path, "optimizer.schedule", opt_t.get("schedule", "warmup_cosine"),
                         ("warmup_cosine", "constant", "exponential")),
        warmup=_num(path, "optimizer.warmup", opt_t.get("warmup", 5), 0, 100000, integer=True),
        starts=_num(path, "optimizer.starts", opt_t.get("starts", 4), 1, 1024, integer=True),
        seed=_num(path, "optimizer.seed", opt_t.get("seed", 0), 0, 2**31, integer=True),
        spread=_num(path, "optimizer.spread", opt_t.get("spread", 1.0), 0.0, 100.0),
        clip=_num(path, "optimizer.clip", opt_t.get("clip", 5.0), 0.0, 1e12),
    )
    pareto = None
    if "pareto" in data:
        par = _table(path, "pareto", data["pareto"], {"weights"})
        w = par.get("weights")
        if not isinstance(w, list) or len(w) < 2:
            raise _err(path, "pareto.weights", "must be a list of at least 2 weights in [0, 1]")
        pareto = tuple(_num(path, f"pareto.weights[{i}]", x, 0.0, 1.0) for i, x in enumerate(w))
        if len(objectives) != 2:
            raise _err(path, "objective", f"[pareto] needs exactly 2 [[objective]] tables, got {len(objectives)}")
    return Problem(name=name, description=description, baseline=design, variables=variables,
                   objectives=objectives, constraints=constraints, envelope=env, amplifier_current=amp,
                   fidelity=fidelity, verify=verify, pareto_weights=pareto, **kw)


def load_config(path: str) -> Problem:
    """Read and validate a TOML config (data only, never executed)."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return parse_config(data, path)


# ------------------------------------------------------------------------------------ run + outputs

def term_label(t: Term):
    if t.label:
        return t.label
    at = []
    if t.current is not None:
        at.append(f"{t.current:g} A")
    if t.frequency is not None:
        at.append(f"{t.frequency:g} Hz")
    s = t.metric + (f" at {', '.join(at)}" if at else "")
    if t.metric == "current_for_step":
        s = f"current (A) for a {t.step:g} m step" + (f" at {', '.join(at)}" if at else "")
    if t.goal == "constraint":
        if t.minimum is not None:
            s += f" >= {t.minimum:g}"
        if t.maximum is not None:
            s += f" <= {t.maximum:g}"
    elif t.goal == "target":
        s += f" -> {t.target:g}"
    else:
        s = f"{t.goal} {s}"
    return s


def _design_row(problem, design):
    out = {}
    for v in problem.variables:
        out[v.name] = float(ob.get_value(design, v.name))
    if "rod.area" in out:
        out["rod.diameter"] = float(ob.get_value(design, "rod.diameter"))
    return out


def _unit(problem, name):
    return _param_range(name)[3]


def run_problem(problem: Problem, out_dir: str, *, log=print) -> dict:
    """Optimize, verify at tight tolerance, write parameters, history, plots and metric tables."""
    quiet = log is None
    log = log or (lambda *a: None)
    os.makedirs(out_dir, exist_ok=True)
    log(f"{problem.name}: {len(problem.variables)} variables, "
        f"{problem.starts if problem.pareto_weights is None else problem.starts * len(problem.pareto_weights)}"
        f" starts, {problem.steps} Adam steps at fidelity {problem.fidelity.n_cycles} cycles / rtol "
        f"{problem.fidelity.rtol:g}")
    res = optimize(problem, log=None if quiet else log)
    base = problem.baseline
    freq = next((t.frequency for t in problem.objectives + problem.constraints if t.frequency is not None), None)

    # Pick the verified design(s): each Pareto weight's best start, or the overall best start.
    B = res.u.shape[0]
    if problem.pareto_weights is None:
        groups = [list(range(B))]
    else:
        per = problem.starts
        groups = [list(range(k * per, (k + 1) * per)) for k in range(len(problem.pareto_weights))]
    picks = []
    for g in groups:
        finite = [i for i in g if np.isfinite(res.best_loss[i])]
        picks.append(min(finite, key=lambda i: res.best_loss[i]) if finite else g[0])
    designs = [to_design(problem, jnp.asarray(res.best_u[i]))[0] for i in picks]

    log("verifying at tight tolerance "
        f"({problem.verify.n_cycles} cycles, rtol {problem.verify.rtol:g}, atol {problem.verify.atol:g}) ...")
    base_report = ob.report(base, freq, fidelity=problem.verify)
    base_terms = verify_terms(problem, base)
    reports, terms_v = [], []
    for d in designs:
        reports.append(ob.report(d, freq, fidelity=problem.verify))
        terms_v.append(verify_terms(problem, d))

    extra = {}
    labels = [term_label(t) for t in problem.objectives + problem.constraints]
    best = 0
    summary = {
        "problem": problem.name, "description": problem.description,
        "fidelity": problem.fidelity._asdict(), "verify": problem.verify._asdict(),
        "envelope": dataclasses.asdict(problem.envelope), "amplifier_current_A": problem.amplifier_current,
        "optimizer": dict(steps=problem.steps, learning_rate=problem.learning_rate, schedule=problem.schedule,
                          starts=int(B), seed=problem.seed, clip=problem.clip),
        "seconds": res.seconds, "compile_seconds": res.compile_seconds,
        "baseline": {"parameters": _design_row(problem, base), "metrics": base_report,
                     "terms": dict(zip(labels, base_terms)),
                     "envelope": {k: float(v) for k, v in envelope_usage(
                         {n: float(ob.get_value(base, n)) for n in CONSTRAINED_ORDER}, problem.envelope).items()}},
        "optimized": [],
        **extra,
    }
    for k, (i, d) in enumerate(zip(picks, designs)):
        cons_ok = []
        for t, v in zip(problem.constraints, terms_v[k][len(problem.objectives):]):
            ok = (t.minimum is None or v >= t.minimum * (1 - 1e-9)) and (t.maximum is None or v <= t.maximum * (1 + 1e-9))
            cons_ok.append(bool(ok))
        summary["optimized"].append({
            "start": int(i), "weights": [float(x) for x in res.weights[i]],
            "optimizer_loss": float(res.best_loss[i]),
            "optimizer_terms": dict(zip(labels, [float(x) for x in np.concatenate(
                [res.history["objectives"][_iteration(res, i), i],
                 res.history["constraints"][_iteration(res, i), i]])])),
            "parameters": _design_row(problem, d), "metrics": reports[k],
            "terms": dict(zip(labels, terms_v[k])), "constraints_met": cons_ok,
            "envelope": {kk: float(v) for kk, v in envelope_usage(
                {n: float(ob.get_value(d, n)) for n in CONSTRAINED_ORDER}, problem.envelope).items()},
        })
    with open(os.path.join(out_dir, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2, default=float)
    _write_parameters(problem, base, designs[best], os.path.join(out_dir, "parameters.csv"))
    _write_metrics(problem, summary, os.path.join(out_dir, "metrics.md"))
    _write_history(problem, res, os.path.join(out_dir, "history.csv"))
    _plot_history(problem, res, os.path.join(out_dir, "history.png"))
    if problem.pareto_weights is not None:
        _write_pareto(problem, summary, out_dir)
    log(open(os.path.join(out_dir, "metrics.md")).read())
    return summary


def _iteration(res, i):
    """The history row of start i's chosen iterate (its loss equals best_loss)."""
    return int(np.argmin(np.abs(res.history["loss"][:, i] - res.best_loss[i])))


def _write_parameters(problem, base, design, path):
    rows = _design_row(problem, design)
    b = _design_row(problem, base)
    bounds = {v.name: (v.lo, v.hi) for v in problem.variables}
    with open(path, "w") as fh:
        fh.write("name,baseline,optimized,unit,lower_bound,upper_bound\n")
        for n, v in rows.items():
            lo, hi = bounds.get(n, (float("nan"), float("nan")))
            if n == "rod.diameter":
                lo, hi = (2 * math.sqrt(x / math.pi) for x in bounds["rod.area"])
            fh.write(f"{n},{b[n]:.10g},{v:.10g},{_unit(problem, n)},{lo:.6g},{hi:.6g}\n")


def _fmt(v):
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, (int, float)):
        return f"{v:.5g}"
    return str(v)


def _write_metrics(problem, summary, path):
    opts = summary["optimized"]
    lines = [f"# {problem.name}", "", problem.description, "",
             f"Verified at {problem.verify.n_cycles} cycles ({problem.verify.n_transient} transient), rtol "
             f"{problem.verify.rtol:g}, atol {problem.verify.atol:g}; optimized at {problem.fidelity.n_cycles} "
             f"cycles, rtol {problem.fidelity.rtol:g}. Run time {summary['seconds']:.0f} s "
             f"(first step incl. compile {summary['compile_seconds']:.0f} s).", ""]
    heads = ["baseline"] + ([f"w={o['weights'][0]:g}" for o in opts] if len(opts) > 1 else ["optimized"])
    lines.append("| quantity | " + " | ".join(heads) + " |")
    lines.append("|---|" + "---|" * len(heads))
    b = summary["baseline"]
    for k in b["terms"]:
        lines.append(f"| {k} (objective/constraint, verified) | {_fmt(b['terms'][k])} | "
                     + " | ".join(_fmt(o["terms"][k]) for o in opts) + " |")
    if len(opts) == 1:
        for k, v in opts[0]["optimizer_terms"].items():
            lines.append(f"| {k} (optimizer's own value, fast fidelity) | | {_fmt(v)} |")
    for k in b["metrics"]:
        lines.append(f"| {k} | {_fmt(b['metrics'][k])} | " + " | ".join(_fmt(o["metrics"][k]) for o in opts) + " |")
    for k in b["parameters"]:
        lines.append(f"| {k} ({_unit(problem, k)}) | {_fmt(b['parameters'][k])} | "
                     + " | ".join(_fmt(o["parameters"][k]) for o in opts) + " |")
    for k in b["envelope"]:
        lines.append(f"| envelope {k} (<= 0 feasible) | {_fmt(b['envelope'][k])} | "
                     + " | ".join(_fmt(o["envelope"][k]) for o in opts) + " |")
    if problem.constraints:
        lines.append("| constraints met (verified) | | " + " | ".join(_fmt(all(o["constraints_met"])) for o in opts)
                     + " |")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def _write_history(problem, res, path):
    h = res.history
    labels = [term_label(t) for t in problem.objectives + problem.constraints]
    with open(path, "w") as fh:
        cols = ["iteration", "start", "loss", "grad_norm"] + [f'"{x}"' for x in labels] + list(problem.names)
        fh.write(",".join(cols) + "\n")
        for it in range(h["loss"].shape[0]):
            for s in range(h["loss"].shape[1]):
                vals = [h["loss"][it, s], h["grad_norm"][it, s]] + list(h["objectives"][it, s]) \
                    + list(h["constraints"][it, s]) + list(h["values"][it, s])
                fh.write(f"{it},{s}," + ",".join(f"{float(v):.8g}" for v in vals) + "\n")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_history(problem, res, path):
    plt = _plt()
    h = res.history
    n_obj = len(problem.objectives)
    fig, axes = plt.subplots(1, 1 + n_obj, figsize=(5 * (1 + n_obj), 4))
    axes = np.atleast_1d(axes)
    for s in range(h["loss"].shape[1]):
        axes[0].plot(h["loss"][:, s], lw=1, label=f"start {s}")
        for k in range(n_obj):
            axes[1 + k].semilogy(np.abs(h["objectives"][:, s, k]), lw=1)
    axes[0].set_xlabel("Adam iteration")
    axes[0].set_ylabel("loss (objective + penalties)")
    if h["loss"].shape[1] <= 12:
        axes[0].legend(fontsize=7)
    for k, t in enumerate(problem.objectives):
        axes[1 + k].set_xlabel("Adam iteration")
        axes[1 + k].set_ylabel(term_label(t) + " (SI)")
    fig.suptitle(f"{problem.name}: optimizer history (fast fidelity)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _write_pareto(problem, summary, out_dir):
    plt = _plt()
    l0, l1 = (term_label(t) for t in problem.objectives)
    xs = [o["terms"][l0] for o in summary["optimized"]]
    ys = [o["terms"][l1] for o in summary["optimized"]]
    ws = [o["weights"][0] for o in summary["optimized"]]
    with open(os.path.join(out_dir, "pareto.csv"), "w") as fh:
        fh.write(f'weight,"{l0}","{l1}"\n')
        for w, x, y in zip(ws, xs, ys):
            fh.write(f"{w:g},{x:.8g},{y:.8g}\n")
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.loglog(xs, ys, "o-")
    for w, x, y in zip(ws, xs, ys):
        ax.annotate(f"w={w:g}", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    b = summary["baseline"]["terms"]
    ax.loglog([b[l0]], [b[l1]], "k*", ms=10, label="baseline")
    ax.set_xlabel(l0 + " (m)")
    ax.set_ylabel(l1 + " (m/s)")
    ax.set_title(f"{problem.name}: verified trade-off (rtol {problem.verify.rtol:g})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "pareto.png"), dpi=110)
    plt.close(fig)


def cmd_optimize(args):
    """``msidm optimize CONFIG.toml --out DIR``: the CLI entry point (see cli.make_parser)."""
    from .cli import UserError, _enable_x64

    try:
        problem = load_config(args.config)
        over = {}
        if args.steps is not None:
            over["steps"] = args.steps
        if args.starts is not None:
            if args.starts < 1:
                raise ConfigError(f"--starts = {args.starts} must be at least 1")
            over["starts"] = args.starts
        if over:
            problem = dataclasses.replace(problem, **over)
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    _enable_x64()
    summary = run_problem(problem, args.out, log=None if args.quiet else print)
    print(f"wrote {', '.join(sorted(os.listdir(args.out)))} to {args.out}")
    met = all(all(o["constraints_met"]) for o in summary["optimized"])
    return 0 if met else 3


def add_parser(sub):
    """Add the ``optimize`` subcommand to the CLI's subparsers."""
    o = sub.add_parser("optimize", help="optimize a design from a TOML config (configs/optimize/*.toml)")
    o.add_argument("config", metavar="CONFIG.toml")
    o.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    o.add_argument("--steps", type=int, help="override optimizer.steps")
    o.add_argument("--starts", type=int, help="override optimizer.starts (per Pareto weight for [pareto])")
    o.add_argument("--quiet", action="store_true", help="no progress log")
    o.set_defaults(func=cmd_optimize)
    return o
