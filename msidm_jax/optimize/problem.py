"""An optimization problem: variables, objective and constraint terms, the reparametrization, the loss.

Variables are mapped from unconstrained coordinates u by a *sequential (triangular)
reparametrization*: each variable gets the interval its box bounds and the geometric constraints
leave it, given the variables before it (and the lower bounds of the ones after it), and is a
sigmoid (log-sigmoid for positive bounds) of its u within that interval. Every u is therefore a
feasible design. Metric constraints are quadratic penalties in log space. ``Variable``, ``Term``
and ``Problem`` are frozen and validated on construction (``ConfigError`` without a file; the
config reader adds the file and the key's section).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .. import _winding, objectives as ob
from .._limits import LIMIT_NAMES, LIMITS
from .._validation import ConfigError, choice, number
from .._params import DERIVED, get_param, set_params
from .envelope import CONSTRAINED_ORDER, GEOMETRY_ONLY, Envelope, envelope_usage, interval
from .robust import ROBUST_RANGES, STATISTICS, Robust, Uncertainty, chance_value, draw_values, objective_statistic
from .robust import quantile, with_draw

# The metrics a term can name: those of ``objectives.METRICS`` whose arguments a Term gives (see
# ``metric_value``; the metrics under an axial load need a ``load`` that a Term does not have).
TERM_ARGUMENTS = ("current", "frequency", "measure", "target", "hi", "iters")
METRIC_NAMES = tuple(name for name, m in ob.METRICS.items() if set(m.arguments) <= set(TERM_ARGUMENTS))
GOALS = ("minimize", "maximize", "target")
SCHEDULES = ("warmup_cosine", "constant", "exponential")
# Optimizer settings: (lo, hi, lo_open, integer), checked on construction of a Problem.
OPTIMIZER_RANGES = {
    "steps": (0, 100000, False, True), "learning_rate": (0.0, 100.0, True, False),
    "warmup": (0, 100000, False, True), "starts": (1, 1024, False, True), "seed": (0, 2**31, False, True),
    "spread": (0.0, 100.0, False, False), "clip": (0.0, 1e12, False, False),
}


@dataclasses.dataclass(frozen=True)
class Variable:
    """A design variable, box-bounded; ``log``: log-sigmoid mapping (positive bounds)."""

    name: str
    lo: float
    hi: float
    log: bool
    unit: str

    def __post_init__(self):
        if not self.lo < self.hi:
            raise ConfigError(None, None, f"lower bound {self.lo:g} must be below upper bound {self.hi:g} {self.unit}")


@dataclasses.dataclass(frozen=True)
class Term:
    """One objective term or metric constraint."""

    metric: str                 # one of METRIC_NAMES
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
    # Robust problems only (``[robust]``; ``robust``): an objective's statistic over the draws and its
    # q or k, a constraint's chance level p. None: a point problem's term.
    statistic: str | None = None
    q: float | None = None
    k: float | None = None
    p: float | None = None

    def __post_init__(self):
        choice(None, "metric", self.metric, METRIC_NAMES)
        if self.statistic is not None:
            choice(None, "statistic", self.statistic, STATISTICS)
        for key in ("q", "k", "p"):
            if getattr(self, key) is not None:
                lo, hi, lo_open, hi_open, _ = ROBUST_RANGES[key]
                object.__setattr__(self, key, number(None, key, getattr(self, key), lo, hi, lo_open=lo_open,
                                                     hi_open=hi_open))
        choice(None, "goal", self.goal, GOALS + ("constraint",))
        choice(None, "scale", self.scale, ("log", "linear"))
        choice(None, "measure", self.measure, ("r2", "max_deviation"))
        if self.goal == "target" and self.target is None:
            raise ConfigError(None, "target", "missing (goal = 'target')")
        if self.goal == "constraint" and self.minimum is None and self.maximum is None:
            raise ConfigError(None, None, "a [[constraint]] needs min and/or max")
        if self.metric == "current_for_step" and self.step is None:
            raise ConfigError(None, "step", "missing: the step (m) whose current is the metric")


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
    validity: tuple = LIMIT_NAMES        # validity limits (_limits.LIMITS) enforced as penalties; () for none
    validity_weight: float = 100.0       # as a metric constraint's default weight
    posterior: Uncertainty | None = None  # [posterior]: the report evaluates every design under its draws
    robust: Robust | None = None         # [robust]: the loss is a statistic over a fixed set of draws

    def __post_init__(self):
        object.__setattr__(self, "variables", ordered(self.variables))
        object.__setattr__(self, "objectives", tuple(self.objectives))
        object.__setattr__(self, "constraints", tuple(self.constraints))
        for key, (lo, hi, lo_open, integer) in OPTIMIZER_RANGES.items():
            object.__setattr__(self, key, number(None, f"optimizer.{key}", getattr(self, key), lo, hi,
                                                 lo_open=lo_open, integer=integer))
        choice(None, "optimizer.schedule", self.schedule, SCHEDULES)
        object.__setattr__(self, "validity", tuple(self.validity))
        for name in self.validity:
            choice(None, "limits.validity", name, LIMIT_NAMES)
        object.__setattr__(self, "validity_weight", number(None, "limits.validity_weight", self.validity_weight,
                                                           0.0, 1e6))
        amp = number(None, "limits.amplifier_current", self.amplifier_current, 0.0, 100.0, lo_open=True)
        object.__setattr__(self, "amplifier_current", amp)
        for key, fid in (("fidelity", self.fidelity), ("verify", self.verify)):
            if fid.n_cycles <= fid.n_transient:
                raise ConfigError(None, f"{key}.n_cycles", f"{fid.n_cycles} must exceed n_transient = {fid.n_transient}")
        if not self.variables:
            raise ConfigError(None, "variables", "missing or empty: name at least one design variable with [lo, hi] bounds")
        if not self.objectives:
            raise ConfigError(None, "objective", "missing: give at least one [[objective]]")
        if float(self.baseline.drive.current_max) > amp:
            raise ConfigError(None, "baseline.set.drive.current_max",
                              f"{float(self.baseline.drive.current_max):g} A exceeds limits.amplifier_current = {amp:g} A")
        for v in self.variables:
            if v.name == "drive.current_max" and v.hi > amp:
                raise ConfigError(None, "variables.drive.current_max[1]",
                                  f"{v.hi:g} A exceeds limits.amplifier_current = {amp:g} A")
        for i, t in enumerate(self.objectives + self.constraints):
            if t.metric == "current" and "drive.current_max" not in self.names:
                raise ConfigError(None, "objective" if i < len(self.objectives) else "constraint",
                                  "metric 'current' needs drive.current_max among the [variables]")
        if self.pareto_weights is not None:
            if len(self.pareto_weights) < 2:
                raise ConfigError(None, "pareto.weights", "must be a list of at least 2 weights in [0, 1]")
            weights = tuple(number(None, f"pareto.weights[{i}]", w, 0.0, 1.0) for i, w in enumerate(self.pareto_weights))
            object.__setattr__(self, "pareto_weights", weights)
            if len(self.objectives) != 2:
                raise ConfigError(None, "objective",
                                  f"[pareto] needs exactly 2 [[objective]] tables, got {len(self.objectives)}")
        geometric = self.baseline.winding.mode == "geometry"
        for i, v in enumerate(self.variables):
            if geometric and v.name in DERIVED:
                raise ConfigError(None, f"variables.{v.name}",
                                  "follows from the winding and the mass budget in winding.mode = 'geometry' "
                                  "(vary the wire, the housing, the rod or the counter mass's length instead)")
            if not geometric and v.name in GEOMETRY_ONLY:
                raise ConfigError(None, f"variables.{v.name}",
                                  "is a variable only with the baseline in winding.mode = 'geometry' (turns and "
                                  "masses given directly do not follow it)")
        self._check_robust()
        if geometric and self.envelope.max_total_mass is not None:
            raise ConfigError(None, "envelope.max_total_mass", "not supported in winding.mode = 'geometry' (the "
                                                               "masses follow from the dimensions)")
        # Feasibility of the geometric constraints with every variable at its lower bound.
        at_lo = {n: float(get_param(self.baseline, n)) for n in CONSTRAINED_ORDER}
        at_lo.update({v.name: v.lo for v in self.variables if v.name in at_lo})
        for cname, g in envelope_usage(at_lo, self.envelope, self.baseline.winding).items():
            if g > 0:
                raise ConfigError(None, "envelope", f"infeasible: the {cname.replace('_', ' ')} constraint is violated "
                                                    f"by {g:.3g} (SI) even with every variable at its lower bound")

    def _check_robust(self):
        """A robust problem: a posterior, a statistic on every objective (minimize or maximize) and a
        chance level on every constraint (one bound each); a point problem: none of them."""
        terms = [(f"objective[{i}]", t) for i, t in enumerate(self.objectives)] + \
                [(f"constraint[{i}]", t) for i, t in enumerate(self.constraints)]
        if self.robust is None:
            for key, t in terms:
                for name in ("statistic", "q", "k", "p"):
                    if getattr(t, name) is not None:
                        raise ConfigError(None, f"{key}.{name}", "only used in a robust problem: add a [robust] table")
            return
        if self.posterior is None:
            raise ConfigError(None, "posterior", "missing: [robust] draws from the [posterior] table's posterior "
                                                 "(source = \"zhao2018\" or a posterior file)")
        for key, t in terms:
            if t.goal == "constraint":
                if t.p is None:
                    raise ConfigError(None, f"{key}.p", "missing: the chance level P(within the bound) >= p")
                if t.minimum is not None and t.maximum is not None:
                    raise ConfigError(None, key, "a robust [[constraint]] takes min or max, not both (each bound "
                                                 "is its own chance constraint: write two [[constraint]] tables)")
                for name in ("statistic", "q", "k"):
                    if getattr(t, name) is not None:
                        raise ConfigError(None, f"{key}.{name}", "not used in a [[constraint]]; its chance "
                                                                 "level is p")
                continue
            if t.statistic is None:
                raise ConfigError(None, f"{key}.statistic", f"missing; use one of {', '.join(STATISTICS)}")
            if t.goal == "target":
                raise ConfigError(None, f"{key}.goal", "'target' has no robust form here (its spread is two-"
                                                       "sided): use minimize or maximize, or two chance "
                                                       "[[constraint]] tables around the target")
            need, other = ("q", "k") if t.statistic == "quantile" else ("k", "q")
            if getattr(t, need) is None:
                raise ConfigError(None, f"{key}.{need}", f"missing (statistic = {t.statistic!r})")
            if getattr(t, other) is not None:
                raise ConfigError(None, f"{key}.{other}", f"not used with statistic = {t.statistic!r}")
            if t.p is not None:
                raise ConfigError(None, f"{key}.p", "only used in a [[constraint]] (its chance level)")

    def robust_draws(self):
        """(names, values (draws, m)): the parameter values of the optimizer's fixed draws
        (``robust.draw_values``: the design variables and derived values left out)."""
        return draw_values(self.posterior.post, self.search_baseline, self.names, self.robust.draws,
                           self.robust.seed)

    def evaluation_draws(self):
        """(names, values): the report's draws (``posterior.draws`` of them, its seed)."""
        return draw_values(self.posterior.post, self.search_baseline, self.names, self.posterior.draws,
                           self.posterior.seed)

    @property
    def search_baseline(self):
        """The baseline the optimizer varies: in winding.mode 'geometry' with continuous turns (a
        gradient through the turns that fit); the verified designs get whole turns back (``whole``)."""
        if self.baseline.winding.mode == "geometry" and self.baseline.winding.whole_turns:
            return set_params(self.baseline, **{"winding.whole_turns": False})
        return self.baseline

    def whole(self, design):
        """``design`` with whole turns in winding.mode 'geometry' (others unchanged)."""
        if design.winding.mode == "geometry" and self.baseline.winding.whole_turns:
            return set_params(design, **{"winding.whole_turns": True})
        return design

    def as_built(self, design):
        """The designs a workshop could build from ``design``: whole turns (``whole``) and, where the
        wire diameter is a variable, each of the two IEC 60317 sizes around the optimizer's diameter
        (grade-1 enamel; the turns that fit follow). ``run_problem`` verifies each and keeps the better."""
        design = self.whole(design)
        if design.winding.mode != "geometry" or "winding.wire_diameter" not in self.names:
            return [design]
        d = float(design.winding.wire_diameter)
        sizes = sorted(_winding.IEC60317)
        below = [n for n in sizes if n <= d * (1 + 1e-9)]
        above = [n for n in sizes if n >= d * (1 - 1e-9)]
        nominal = sorted(set(below[-1:] + above[:1]))  # one size if d is one or lies outside the table
        out = []
        for n in nominal:
            bare, build = _winding.iec60317_wire(n, 1)
            out.append(set_params(design, **{"winding.wire_diameter": bare, "winding.insulation_build": build}))
        return out

    @property
    def names(self):
        return tuple(v.name for v in self.variables)

    @property
    def n_starts(self):
        """Starts run together: ``starts``, or ``starts`` per Pareto weight."""
        return self.starts * (1 if self.pareto_weights is None else len(self.pareto_weights))


def ordered(variables):
    """Variables in the order of the sequential reparametrization (CONSTRAINED_ORDER first)."""
    rank = {n: i for i, n in enumerate(CONSTRAINED_ORDER)}
    return tuple(sorted(variables, key=lambda v: rank.get(v.name, len(rank))))


def _geometry_values(design):
    return {n: get_param(design, n) for n in CONSTRAINED_ORDER}


def _feasible_interval(problem: Problem, k: int, values: dict):
    """Envelope interval of variable k given the values already chosen for variables 0..k-1.

    Later variables sit at their lower bounds, fixed parameters at the baseline's values.
    """
    ctx = dict(_geometry_values(problem.baseline))
    for later in problem.variables[k + 1:]:
        if later.name in ctx:
            ctx[later.name] = later.lo
    ctx.update(values)
    return interval(problem.variables[k].name, ctx, problem.envelope, problem.baseline.winding)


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
    return set_params(problem.search_baseline, **values), values


def from_design(problem: Problem, design):
    """Unconstrained coordinates of a design (clipped into its feasible intervals)."""
    values, us = {}, []
    for k, var in enumerate(problem.variables):
        clo, chi = _feasible_interval(problem, k, values)
        lo = max(var.lo, float(clo))
        hi = max(min(var.hi, float(chi)), lo)
        x = float(get_param(design, var.name))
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

def metric_value(term: Term, design, fidelity, amplifier=4.0):
    """The term's metric (``objectives.METRICS``) of a design, given the arguments it takes: the
    term's current, frequency, measure and step (current_for_step's target, searched up to the
    amplifier's current, with more bisections at a verification fidelity)."""
    given = dict(current=term.current, frequency=term.frequency, measure=term.measure, target=term.step,
                 hi=amplifier, iters=12 if fidelity.rtol >= 1e-9 else 30)
    m = ob.METRICS[term.metric]
    return ob.evaluate_metric(term.metric, design, fidelity=fidelity, **{a: given[a] for a in m.arguments})


def _term_key(term: Term):
    """Terms with the same key have the same value (a constraint on the objective's own metric)."""
    if term.metric == "resolution":  # the step at the minimum usable current
        return ("step", 0.4 if term.current is None else term.current, term.frequency, None, term.measure)
    return (term.metric, term.current, term.frequency, term.step, term.measure)


def at_own_drive(problem: Problem, term: Term) -> bool:
    """Static: the term's current and frequency are the design's own drive (the baseline's, and not
    variables), so its step is that of the validity limits' simulation."""
    names, drive = problem.names, problem.baseline.drive
    own_i = term.current is None or ("drive.current_max" not in names and term.current == float(drive.current_max))
    own_f = term.frequency is None or ("drive.frequency" not in names and term.frequency == float(drive.frequency))
    return own_i and own_f


def soft_log(x, x0):
    """log(x) for x > x0, continued linearly (same slope) below: finite value and a gradient that
    points back to positive x for zero or negative steps (a backward-moving design)."""
    return jnp.where(x > x0, jnp.log(jnp.maximum(x, x0)), math.log(x0) + (x - x0) / x0)


def soft_log_inverse(y, x0):
    """The inverse of ``soft_log``: x with soft_log(x, x0) = y."""
    return jnp.where(y > math.log(x0), jnp.exp(jnp.maximum(y, math.log(x0))), x0 * (1.0 + y - math.log(x0)))


def robust_value(term: Term, stat):
    """An objective's statistic over the draws (of its loss contributions) back in the metric's unit:
    the inverse of the term's monotone map, so that ``objective_term(term, robust_value(term, s)) == s``
    (a magnitude for a minimized log term)."""
    if term.scale == "linear":
        return stat if term.goal == "minimize" else -stat
    if term.goal == "minimize":
        return jnp.exp(stat)
    return soft_log_inverse(-stat, 1e-15)


def objective_term(term: Term, value):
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


def penalty(term: Term, value):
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


# metrics that are one simulation's steady step at a drive point: the design's terms of these kinds
# share one traced simulation (``design_values``)
RUN_METRICS = ("step", "speed", "resolution")


def _run_drive(term: Term):
    """(current, frequency) of a RUN_METRICS term's simulation (None: the design's own)."""
    if term.metric == "resolution" and term.current is None:
        return ob.PAPER_CURRENTS[0], term.frequency   # step_resolution's default current
    return term.current, term.frequency


def design_values(problem: Problem, design, fidelity):
    """(objective values, constraint values, limit ratios) of one design at a fidelity. The validity
    limits' run (the design's own drive, the rod force tracked) gives the step there too; the other
    distinct drive points of the step, speed and resolution terms are runs of one simulation mapped
    over them (``lax.map``: traced and compiled once, each run the one it would be alone; with one
    point, that simulation itself). A constraint on an objective's metric reuses its value; the
    other metrics run as ``metric_value``."""
    ratios, own_step = jnp.zeros((0,)), None
    if problem.validity:
        sim = ob.run(design, fidelity, track_tension=True)
        ratios, own_step = ob.limit_ratios(design, sim, problem.validity), sim.steady_step

    def own(term):
        return own_step is not None and term.metric != "resolution" and at_own_drive(problem, term)

    terms = list(problem.objectives) + list(problem.constraints)
    drives = list(dict.fromkeys(_run_drive(t) for t in terms if t.metric in RUN_METRICS and not own(t)))
    steps = None
    if len(drives) == 1:
        steps = jnp.reshape(ob.run(ob.at_drive(design, *drives[0]), fidelity).steady_step, (1,))
    elif drives:
        steps = jax.lax.map(lambda d: ob.run(d, fidelity).steady_step,
                            ob.stack_designs([ob.at_drive(design, c, f) for c, f in drives]))
    cache = {}

    def value(term):
        if term.metric in RUN_METRICS:
            if own(term):
                step, frequency = own_step, design.drive.frequency
            else:
                drive = _run_drive(term)
                step = steps[drives.index(drive)]
                frequency = design.drive.frequency if drive[1] is None else drive[1]
            return jnp.asarray(step * frequency if term.metric == "speed" else step, dtype=float)
        key = _term_key(term)
        if key not in cache:
            cache[key] = metric_value(term, design, fidelity, problem.amplifier_current)
        return jnp.asarray(cache[key], dtype=float)

    obj = [value(t) for t in problem.objectives]
    con = [value(t) for t in problem.constraints]
    return (jnp.stack(obj), jnp.stack(con) if con else jnp.zeros((0,)), ratios)


def drawn_values(problem: Problem, design, fidelity, names, draws):
    """``design_values`` of the design under each draw (rows of ``draws``, the parameters ``names``):
    one vmapped batch, lane k the k-th draw, the design shared. Leaves gain a leading draw axis."""
    return jax.vmap(lambda v: design_values(problem, with_draw(design, names, v), fidelity))(jnp.asarray(draws))


def robust_terms(problem: Problem, obj, con, ratios):
    """(objective values, constraint values, limit ratios) of a robust problem from per-draw ones
    (leading axis the draws): each objective's robust value in its unit (``robust_value``: its
    statistic over the draws, so that ``objective_term`` of it is that statistic), each constraint's
    chance value, each limit ratio's ``limits_p`` quantile."""
    o = jnp.stack([robust_value(t, objective_statistic(t, objective_term(t, obj[:, j])))
                   for j, t in enumerate(problem.objectives)])
    c = jnp.stack([chance_value(t, con[:, j]) for j, t in enumerate(problem.constraints)]) \
        if problem.constraints else jnp.zeros((0,))
    r = jnp.stack([quantile(jnp.where(jnp.isfinite(ratios[:, j]), ratios[:, j], jnp.inf), problem.robust.limits_p)
                   for j in range(ratios.shape[1])]) if ratios.shape[1] else jnp.zeros((0,))
    return o, c, r


def loss_terms(problem: Problem, u, weights):
    """(loss, aux) of one start: weights (n_objectives,) multiply the objective terms. A robust
    problem evaluates the design under its fixed draws (one batch) and uses ``robust_terms``."""
    design, values = to_design(problem, u)
    if problem.robust is None:
        obj, con, ratios = design_values(problem, design, problem.fidelity)
    else:
        names, draws = problem.robust_draws()
        obj, con, ratios = robust_terms(problem, *drawn_values(problem, design, problem.fidelity, names, draws))
    loss = 0.0
    for k, term in enumerate(problem.objectives):
        loss = loss + weights[k] * term.weight * objective_term(term, obj[k])
    for j, term in enumerate(problem.constraints):
        loss = loss + penalty(term, con[j])
    loss = loss + validity_penalty(problem, design, ratios)
    aux = dict(objectives=obj, constraints=con, values=jnp.stack([values[n] for n in problem.names]), limits=ratios)
    return loss, aux


def enforced(problem: Problem, design):
    """The validity limits the problem enforces that apply to the design (static: the amplifier mode)."""
    by_name = {lim.name: lim for lim in LIMITS}
    return tuple(n for n in problem.validity if by_name[n].applies(design))


def validity_penalty(problem: Problem, design, ratios):
    """validity_weight x sum of relu(log(value / bound))^2 over the enforced limits: zero inside every
    limit, quadratic in log space past one (as the metric constraints' penalties)."""
    active = set(enforced(problem, design))
    p = 0.0
    for name, r in zip(problem.validity, ratios):
        if name in active:
            p = p + jax.nn.relu(ob.safe_log(r)) ** 2
    return problem.validity_weight * p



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
    if t.metric == "stall_load":
        s = "stall load (N)" + (f" at {', '.join(at)}" if at else "")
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
