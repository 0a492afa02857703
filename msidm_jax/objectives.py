"""Differentiable design objectives built on ``simulate``: step, resolution, range, linearity, speed.

Every metric is a pure function of a ``Design`` (plus static options), so it can be jitted,
vmapped over a batch of designs and differentiated with ``jax.grad``. ``value_and_grad``
differentiates any metric with respect to a subset of design parameters named by their dotted
names (``"mechanics.slider_mass"``, ``"coil.turns"``, ``"rod.diameter"``, ...), by reverse mode
through diffrax's checkpointed adjoint (default) or by forward mode (``mode="forward"``,
``diffrax.ForwardMode``), which docs/optimization.md compares.

Conventions: currents in A, frequencies in Hz, steps in m, speeds in m/s. A metric evaluated at
``current=None`` / ``frequency=None`` uses the design's own ``drive.current_max`` /
``drive.frequency`` (so that they can be design variables too).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from ._params import Design, ParameterError, check_names, get_param, set_params, stack_designs
from ._simulate import simulate


# The design parameters issue 4 names (plus the magnetic return path and the drive), used as the
# default set for gradient checks and the benchmark.
DESIGN_PARAMETERS = (
    "mechanics.slider_mass",
    "mechanics.counter_mass",
    "mechanics.prestress_stiffness",
    "mechanics.rod_damping",
    "mechanics.counter_mass_damping",
    "coil.turns",
    "coil.field_area",
    "coil.return_permeability",
    "rod.length",
    "rod.area",
    "friction.mu_static",
    "friction.mu_coulomb",
    "friction.viscous",
    "friction.stribeck_velocity",
    "friction.bristle_stiffness",
    "friction.bristle_damping",
    "drive.current_max",
)

PAPER_CURRENTS = (0.4, 4.0)  # the paper's linear working range, A


class Fidelity(NamedTuple):
    """Simulation settings of an objective evaluation (all static under jit).

    The default is the optimizer's fidelity: 3 cycles, the first discarded as the start-up
    transient, one saved sample per cycle (the step needs only the cycle boundaries).
    """

    n_cycles: int = 3
    n_transient: int = 1
    samples_per_cycle: int = 1
    rtol: float = 1e-8
    atol: float = 1e-12
    solver: str = "tsit5"
    mode: str = "reverse"  # "reverse" (RecursiveCheckpointAdjoint) or "forward" (diffrax.ForwardMode)
    # Reverse mode: solver steps stored for the backward pass. 8192 holds every step of a 3-cycle
    # solve (~1000-1600 steps per cycle), so nothing is recomputed: 4.2x the forward cost against
    # 6.1x with diffrax's default (benchmarks/bench_gradient.py). None: diffrax's default.
    checkpoints: int | None = 8192


FAST = Fidelity()
TIGHT = Fidelity(n_cycles=6, n_transient=2, rtol=1e-10, atol=1e-15)


def _adjoint(mode, checkpoints=None):
    if mode == "reverse":
        return diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints)
    if mode == "forward":
        return diffrax.ForwardMode()
    raise ValueError(f"mode = {mode!r}: use 'reverse' or 'forward'")


def at_drive(design: Design, current=None, frequency=None) -> Design:
    """The design driven at peak ``current`` (A) and ``frequency`` (Hz); None keeps the design's own."""
    values = {}
    if current is not None:
        values["drive.current_max"] = current
    if frequency is not None:
        values["drive.frequency"] = frequency
    return set_params(design, **values) if values else design


def run(design: Design, fidelity: Fidelity = FAST, *, track_tension: bool = False):
    """``simulate`` at a fidelity (``track_tension``: the rod force's extremes over every solver step,
    for the validity limits)."""
    f = fidelity
    return simulate(design, f.n_cycles, samples_per_cycle=f.samples_per_cycle, n_transient=f.n_transient,
                    solver=f.solver, rtol=f.rtol, atol=f.atol, adjoint=_adjoint(f.mode, f.checkpoints),
                    track_tension=track_tension)


def validity_ratios(design: Design, names=None, *, fidelity: Fidelity = FAST):
    """(n,) value / bound of the validity limits ``names`` (default all, ``_limits.LIMITS``) of the
    design at its own drive: <= 1 within each limit. Differentiable."""
    return limit_ratios(design, run(design, fidelity, track_tension=True), names)


def limit_ratios(design: Design, sim, names=None):
    """(n,) value / bound of the validity limits ``names`` from a ``run(design, ..., track_tension=True)``
    result ``sim`` of the same design (so a caller that needs its step too simulates once)."""
    from ._limits import LIMIT_NAMES, Measured, evaluate_limits

    ev = evaluate_limits(design, Measured(sim.preload_needed, sim.compression_peak))
    return jnp.stack([ev[n]["ratio"] for n in (LIMIT_NAMES if names is None else names)])


def step_under_load(design: Design, load, current=None, frequency=None, *, fidelity: Fidelity = FAST):
    """Steady step (m) with the axial load ``load`` (N, positive against forward motion) on the slider."""
    return steady_step(set_params(design, **{"load.force": load}), current, frequency, fidelity=fidelity)


def speed_under_load(design: Design, load, current=None, frequency=None, *, fidelity: Fidelity = FAST):
    """Mean slider speed (m/s) with the axial load ``load`` (N) on the slider."""
    return mean_speed(set_params(design, **{"load.force": load}), current, frequency, fidelity=fidelity)


def stall_load(design: Design, current=None, frequency=None, *, fidelity: Fidelity = FAST):
    """The stall load (N): the largest axial load at which the steady step is still forward
    (``_load.stall_load``: bracketed on the batch engine, gradient by the implicit-function theorem
    through ``simulate`` at the fidelity's cycles, tolerances and mode). NaN where no root is bracketed."""
    from ._load import stall_load as _stall

    return _stall(design, current, frequency, n_cycles=fidelity.n_cycles, n_transient=fidelity.n_transient,
                  rtol=fidelity.rtol, atol=fidelity.atol, mode=fidelity.mode).force


# --------------------------------------------------------------------------------------- metrics

def steady_step(design: Design, current=None, frequency=None, *, fidelity: Fidelity = FAST):
    """Steady step (m) at peak current (A) and frequency (Hz)."""
    return run(at_drive(design, current, frequency), fidelity).steady_step


def mean_speed(design: Design, current=None, frequency=None, *, fidelity: Fidelity = FAST):
    """Mean slider speed (m/s) = steady step x frequency."""
    d = at_drive(design, current, frequency)
    return run(d, fidelity).steady_step * d.drive.frequency


def step_resolution(design: Design, current: float = PAPER_CURRENTS[0], frequency=None, *,
                    fidelity: Fidelity = FAST):
    """Step resolution (m): the step at the minimum usable peak current (default the paper's 0.4 A)."""
    return steady_step(design, current, frequency, fidelity=fidelity)


def step_curve(design: Design, currents, frequency=None, *, fidelity: Fidelity = FAST):
    """Steps (m) at each peak current of ``currents`` (vmapped over the currents)."""
    currents = jnp.asarray(currents, dtype=float)
    return jax.vmap(lambda i: steady_step(design, i, frequency, fidelity=fidelity))(currents)


def drive_current(design: Design, *, fidelity: Fidelity = FAST):
    """The design's own peak drive current drive.current_max (A): a metric without a simulation."""
    return design.drive.current_max


def step_range(design: Design, currents=PAPER_CURRENTS, frequency=None, *, fidelity: Fidelity = FAST):
    """Step range: step at the highest current over step at the lowest (steps grow with current)."""
    lo, hi = min(currents), max(currents)
    s = step_curve(design, (lo, hi), frequency, fidelity=fidelity)
    return s[1] / s[0]


def linear_fit(currents, steps):
    """Least-squares line s = a + b I: (a, b, R^2, max |deviation| / (max s - min s))."""
    i = jnp.asarray(currents, dtype=float)
    ic = i - jnp.mean(i)
    sc = steps - jnp.mean(steps)
    b = jnp.sum(ic * sc) / jnp.sum(ic * ic)
    a = jnp.mean(steps) - b * jnp.mean(i)
    resid = steps - (a + b * i)
    ss_tot = jnp.sum(sc * sc)
    safe = jnp.where(ss_tot > 0, ss_tot, 1.0)
    r2 = jnp.where(ss_tot > 0, 1.0 - jnp.sum(resid * resid) / safe, 1.0)
    span = jnp.max(steps) - jnp.min(steps)
    dev = jnp.where(span > 0, jnp.max(jnp.abs(resid)) / jnp.where(span > 0, span, 1.0), 0.0)
    return a, b, r2, dev


def linearity_currents(n: int = 5, lo: float = PAPER_CURRENTS[0], hi: float = PAPER_CURRENTS[1]):
    return tuple(float(x) for x in np.linspace(lo, hi, n))


def linearity(design: Design, currents=None, frequency=None, *, measure: str = "r2",
              fidelity: Fidelity = FAST):
    """Linearity of step versus current over 0.4-4 A (5 currents by default).

    measure ``"r2"``: coefficient of determination of the least-squares line (1 = linear);
    ``"max_deviation"``: the largest deviation from that line over the step span (0 = linear).
    """
    currents = linearity_currents() if currents is None else tuple(currents)
    _, _, r2, dev = linear_fit(currents, step_curve(design, currents, frequency, fidelity=fidelity))
    if measure == "r2":
        return r2
    if measure == "max_deviation":
        return dev
    raise ValueError(f"measure = {measure!r}: use 'r2' or 'max_deviation'")


def current_for_step(design: Design, target, frequency=None, *, lo: float = 0.01, hi: float = 4.0,
                     iters: int = 12, fidelity: Fidelity = FAST):
    """Peak current (A) at which the steady step reaches ``target`` (m): differentiable.

    Bisection in log-current over [lo, hi] on the design with its gradient stopped (``iters``
    forward simulations), then one Newton step I = I* - (s(I*) - target) / (ds/dI) whose
    derivative is the implicit-function theorem's dI*/dp = -(ds/dp) / (ds/dI). If even ``hi`` gives
    less than the target, the Newton step extrapolates above ``hi`` (and its gradient still points
    to more gain). Assumes the step grows with current over [lo, hi].
    """
    d_c = jax.lax.stop_gradient(design)
    log_t = math.log(target)

    def short(log_i):
        return safe_log(steady_step(d_c, jnp.exp(log_i), frequency, fidelity=fidelity)) < log_t

    def bisect(_, bounds):
        a, b = bounds
        m = 0.5 * (a + b)
        below = short(m)
        return jnp.where(below, m, a), jnp.where(below, b, m)

    a, b = jax.lax.fori_loop(0, iters, bisect, (jnp.asarray(math.log(lo)), jnp.asarray(math.log(hi))))
    i_star = jax.lax.stop_gradient(jnp.exp(b))
    fwd = fidelity._replace(mode="forward")
    s, ds_di = jax.jvp(lambda i: steady_step(d_c, i, frequency, fidelity=fwd), (i_star,), (jnp.ones_like(i_star),))
    ds_di = jax.lax.stop_gradient(jnp.where(ds_di > 0, ds_di, jnp.inf))
    s_p = steady_step(design, i_star, frequency, fidelity=fidelity)  # carries ds/dp
    return i_star - (s_p - jax.lax.stop_gradient(s_p - s) - target) / ds_di


class Metric(NamedTuple):
    """A named metric: ``function(design, **{a: value for a in arguments}, fidelity=...)`` -> scalar.

    ``arguments``: the keyword arguments a caller (an optimizer term) may give; any left out takes
    the function's default (the design's own current and frequency, the paper's 0.4-4 A range).
    """

    function: Callable
    arguments: tuple
    unit: str    # SI
    label: str   # for axes and tables


# The one registry of named metrics (the optimizer's ``metric = "..."`` names).
METRICS: dict[str, Metric] = {
    "step": Metric(steady_step, ("current", "frequency"), "m", "step"),
    "speed": Metric(mean_speed, ("current", "frequency"), "m/s", "mean speed"),
    "resolution": Metric(step_resolution, ("current", "frequency"), "m", "step resolution"),
    "range": Metric(step_range, ("frequency",), "1", "step range s(4 A) / s(0.4 A)"),
    "linearity": Metric(linearity, ("frequency", "measure"), "1", "linearity"),
    "current": Metric(drive_current, (), "A", "peak current"),
    "current_for_step": Metric(current_for_step, ("target", "frequency", "hi", "iters"), "A", "current for a step"),
    "stall_load": Metric(stall_load, ("current", "frequency"), "N", "stall load"),
    "step_under_load": Metric(step_under_load, ("load", "current", "frequency"), "m", "step under load"),
    "speed_under_load": Metric(speed_under_load, ("load", "current", "frequency"), "m/s", "mean speed under load"),
}


def evaluate_metric(name: str, design: Design, *, fidelity: Fidelity = FAST, **arguments):
    """The registered metric ``name`` of a design; ``arguments`` (those of ``METRICS[name].arguments``;
    None or left out: the function's default)."""
    m = METRICS[name]
    unknown = set(arguments) - set(m.arguments)
    if unknown:
        raise TypeError(f"metric {name!r} takes {', '.join(m.arguments) or 'no arguments'}, not {', '.join(sorted(unknown))}")
    return m.function(design, **{k: v for k, v in arguments.items() if v is not None}, fidelity=fidelity)


_REPORT_CACHE: dict = {}


def as_arrays(design: Design) -> Design:
    """The design with every leaf a float64 array (one jit trace serves Python-float and array designs)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=float), design)


def _report_arrays(design, frequency, grid, fidelity):
    sims = jax.vmap(lambda i: run(at_drive(design, i, frequency), fidelity))(jnp.asarray(grid))
    own = run(at_drive(design, None, frequency), fidelity)
    return sims.steady_step, own.steady_step, jnp.maximum(jnp.max(sims.status), own.status)


def report(design: Design, frequency=None, *, currents=PAPER_CURRENTS, n_linearity: int = 5,
           fidelity: Fidelity = TIGHT) -> dict:
    """Every metric of one design (floats, SI); used for the baseline-vs-optimized tables.

    Jitted once per (frequency, currents, fidelity) and reused for every design of that structure.
    """
    lin = linearity_currents(n_linearity, min(currents), max(currents))
    grid = tuple(sorted(set(lin) | set(currents)))
    key = (frequency, grid, fidelity)
    if key not in _REPORT_CACHE:
        _REPORT_CACHE[key] = jax.jit(lambda d: _report_arrays(d, frequency, grid, fidelity))
    steps_arr, own, status = _REPORT_CACHE[key](as_arrays(design))
    steps = dict(zip(grid, [float(s) for s in steps_arr]))
    _, slope, r2, dev = linear_fit(lin, jnp.asarray([steps[i] for i in lin]))
    f = float(design.drive.frequency if frequency is None else frequency)
    i_lo, i_hi, i_own = min(currents), max(currents), float(design.drive.current_max)
    return {
        "frequency_Hz": f,
        f"step_at_{i_lo:g}A_m": steps[i_lo],
        f"step_at_{i_hi:g}A_m": steps[i_hi],
        "drive_current_A": i_own,
        "step_at_drive_current_m": float(own),
        "step_range": steps[i_hi] / steps[i_lo] if steps[i_lo] != 0 else float("inf"),
        "linearity_r2": float(r2),
        "linearity_max_deviation": float(dev),
        "step_slope_m_per_A": float(slope),
        f"speed_at_{i_hi:g}A_m_s": steps[i_hi] * f,
        "status": int(status),
    }


# ------------------------------------------------------------------------------------ gradients

def forward_value_and_grad(f: Callable, *, has_aux: bool = False):
    """``jax.value_and_grad(f, has_aux=has_aux)`` with the gradient by forward mode (``jax.jacfwd``,
    one tangent per input): for functions that are only forward-differentiable, such as a
    simulation with ``diffrax.ForwardMode``. Returns ``(value, grad)`` or ``((value, aux), grad)``."""
    def with_value(*args):
        out = f(*args)
        value = out[0] if has_aux else out
        return value, out

    def value_and_grad(*args):
        grad, out = jax.jacfwd(with_value, has_aux=True)(*args)
        return out, grad

    return value_and_grad


def value_and_grad(metric: Callable, design: Design, names: Sequence[str] = DESIGN_PARAMETERS, *,
                   mode: str | None = None, **metric_kwargs):
    """(metric(design), {name: d metric / d name}) for the named design variables.

    ``metric`` is any function ``metric(design, **metric_kwargs)`` returning a scalar (the functions
    of ``METRICS`` or your own). ``mode`` overrides the fidelity's mode: ``"reverse"`` (checkpointed
    adjoint, one backward pass for all parameters) or ``"forward"`` (``diffrax.ForwardMode``,
    one tangent per parameter). Vmap it over a batch of designs with ``batched_value_and_grad``.
    """
    names = tuple(names)
    check_names(names)
    fid = metric_kwargs.pop("fidelity", FAST)
    if mode is not None:
        fid = fid._replace(mode=mode)
    values = {n: jnp.asarray(get_param(design, n), dtype=float) for n in names}

    def f(v):
        return metric(set_params(design, **v), fidelity=fid, **metric_kwargs)

    return (forward_value_and_grad(f) if fid.mode == "forward" else jax.value_and_grad(f))(values)


def unstack_design(batch: Design, i: int) -> Design:
    return jax.tree.map(lambda x: x[i], batch)


def batched_value_and_grad(metric: Callable, designs: Design, names: Sequence[str] = DESIGN_PARAMETERS, *,
                           mode: str | None = None, **metric_kwargs):
    """``value_and_grad`` vmapped over a batch of designs (see ``stack_designs``)."""
    return jax.vmap(lambda d: value_and_grad(metric, d, names, mode=mode, **metric_kwargs))(designs)


def safe_log(x, floor: float = 1e-30):
    """log(max(x, floor)): finite value and gradient for a step that is zero or negative."""
    return jnp.log(jnp.maximum(x, floor))


__all__ = [
    "DESIGN_PARAMETERS", "FAST", "TIGHT", "Fidelity", "METRICS", "Metric", "ParameterError",
    "at_drive", "batched_value_and_grad", "forward_value_and_grad", "check_names", "current_for_step",
    "drive_current", "linear_fit", "linearity", "mean_speed", "evaluate_metric", "report", "run", "safe_log",
    "stack_designs", "step_curve", "step_range",
    "step_resolution", "steady_step", "unstack_design", "value_and_grad",
    "step_under_load", "speed_under_load", "stall_load", "validity_ratios", "limit_ratios",
]
