"""Load capacity: the steady step as a function of the axial load, and the stall load.

The stall load F* is the largest axial load (``load.force``, N, positive against forward motion)
at which the net steady step is still forward: the root of s(F) = 0, where s is the steady step
of the design with ``load.force = F`` (docs/model.md, "Load, inclination and validity limits").

Root search (values only, the design's gradient stopped): on the batch engine, every load of a
round is one lane. The bracket is centred on the load that balances gravity's component along
the pipe, F_c = -(M + m) g sin(theta), with half-width 1.25 x the static friction g(0) = mu_s F_N:
beyond it static friction cannot hold the mechanism against the net load, so it slides with the
load (s > 0 below, s < 0 above). Every round evaluates ``points`` loads spanning the current
bracket (one engine run, a lane per load) and keeps the interval of the first sign change of s
(s falls with F), so the bracket shrinks by points - 1 per round; a last run at the two ends
gives the secant root and the slope ds/dF.

Many designs at once (``stall_load_batch``, values only): the same bracket and the same search,
every design's loads of a round lanes of one engine run (B designs x ``points`` loads), so the
whole batch takes ``rounds`` engine runs. Each round after the first evaluates only the bracket's
``points`` interior points (its ends are known), and a known step at one load (``start``: the
unloaded step of a sweep that has already run) halves the first bracket: the root lies on the side
of that load where the step changes sign.

Gradient (implicit-function theorem): s(p, F*(p)) = 0 gives dF*/dp = -(ds/dp) / (ds/dF). The
returned value is F* - (s_p - stop_gradient(s_p)) / stop_gradient(ds/dF), whose value is F* and
whose derivative is the IFT's, where s_p is the steady step at F* from ``simulate`` (so reverse
and forward mode both work, as for the other metrics in ``objectives``).

A pipe without friction (F_N = 0: a vertical pipe without ``friction.extra_normal_force``, or
zero friction coefficients) has no stick-slip and no rectified motion: the mechanism moves with
the net external force, so the stall load is exactly the load that balances gravity,
F* = -(M + m) g sin(theta) (in a vertical pipe: minus the weight, a tether must hold it). That is
returned in closed form (status FRICTIONLESS, with its exact gradient), not searched.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from . import _friction, _metrics
from ._engine import DEFAULT_LANES, EngineSettings, broadcast_design, run_on_devices, simulate_batch
from ._params import set_params
from ._simulate import simulate

__all__ = ["STALL_SETTINGS", "StallLoad", "STALL_STATUS", "gravity_load", "load_bracket", "steps_under_load",
           "stall_load", "stall_load_batch"]

# Tighter than the sweep's default (rtol 1e-6): the root is read off a difference of steps.
STALL_SETTINGS = EngineSettings(rtol=1e-8, atol_position=1e-13, atol_velocity=1e-9)
BRACKET_FACTOR = 1.25

STALL_OK, NOT_BRACKETED_LOW, NOT_BRACKETED_HIGH, FRICTIONLESS = range(4)  # stall_load's result codes
STALL_STATUS = {
    STALL_OK: "ok",
    NOT_BRACKETED_LOW: "not bracketed: the step is not forward at the lowest load of the bracket (the mechanism does not "
       "move forward even when pulled past its static friction)",
    NOT_BRACKETED_HIGH: "not bracketed: the step is still forward at the highest load of the bracket",
    FRICTIONLESS: "frictionless pipe (normal force 0): closed form -(M + m) g sin(theta), no stick-slip",
}


class StallLoad(NamedTuple):
    """Result of ``stall_load`` (SI)."""

    force: Any        # N, the stall load F* (differentiable); NaN where not bracketed
    step_slope: Any   # m/N, ds/dF at F* (the secant over the final bracket); 0 for the closed form
    bracket: Any      # (2,) N, the final bracket [lo, hi]
    status: Any       # int, STALL_STATUS


def gravity_load(design):
    """-(M + m) g sin(theta) (N): the axial load that balances gravity along the pipe."""
    mech = design.mechanics
    return -(mech.slider_mass + mech.counter_mass) * design.friction.gravity * jnp.sin(design.load.inclination)


def load_bracket(design):
    """(lo, hi) N: gravity_load -/+ BRACKET_FACTOR x the static friction mu_s F_N."""
    c = gravity_load(design)
    h = BRACKET_FACTOR * _friction.stribeck_force(0.0, design)
    return c - h, c + h


def _with_loads(design, loads):
    """A batch of len(loads) copies of the design, lane k at load.force = loads[k]."""
    batch = broadcast_design(design, loads.shape[0])
    return set_params(batch, **{"load.force": loads})


def _smooth(design):
    """Whether the smooth |v| is in use; a traced design (under jit) is taken to use the exact |v|."""
    try:
        return _friction.uses_smooth_velocity(design)
    except jax.errors.TracerArrayConversionError:
        return False


def steps_under_load(design, loads, *, n_cycles: int = 3, n_transient: int = 1,
                     settings: EngineSettings = STALL_SETTINGS, smooth: bool | None = None):
    """The engine's ``BatchResult`` of the design at each load of ``loads`` (N, shape (K,))."""
    smooth = _smooth(design) if smooth is None else smooth
    return simulate_batch(_with_loads(design, jnp.asarray(loads, dtype=float)), n_cycles, n_transient=n_transient,
                          settings=settings, smooth=smooth, lanes=max(1, int(np.shape(loads)[0])))


def _search(design, n_cycles, n_transient, settings, points, rounds, smooth):
    """(F*, ds/dF, lo, hi, status) by the bracketed search (gradient stopped)."""
    d = jax.lax.stop_gradient(design)
    lo, hi = load_bracket(d)
    centre = gravity_load(d)

    def steps(loads):
        """Steady steps; a lane that failed (its step budget runs out in a fast continuous slide past
        static friction, at the bracket's ends) counts as sliding with the net load."""
        res = steps_under_load(d, loads, n_cycles=n_cycles, n_transient=n_transient, settings=settings,
                               smooth=smooth)
        failed = jnp.isin(res.status, jnp.asarray(_metrics.FAILED)) | ~jnp.isfinite(res.steady_step)
        return jnp.where(failed, jnp.where(loads < centre, jnp.inf, -jnp.inf), res.steady_step)

    def shrink(i, b):
        a, c, _, _, ends = b
        grid = a + (c - a) * jnp.linspace(0.0, 1.0, points)
        s = steps(grid)
        forward = s > 0
        # s falls with F: the first point that is not forward ends the bracket
        k = jnp.clip(jnp.argmin(forward), 1, points - 1)
        # the first round decides whether the bracket holds a root at all
        ends = jnp.where(i == 0, jnp.stack([forward[0], forward[-1]]), ends)
        return grid[k - 1], grid[k], s[k - 1], s[k], ends

    one = jnp.ones_like(lo)
    a, c, sa, sc, ends = jax.lax.fori_loop(0, rounds, shrink, (lo, hi, one, -one, jnp.array([True, False])))
    status = jnp.where(~ends[0], NOT_BRACKETED_LOW, jnp.where(ends[1], NOT_BRACKETED_HIGH, STALL_OK))
    finite = jnp.isfinite(sa) & jnp.isfinite(sc) & (sa > sc)
    f_star = jnp.where(finite, a + sa * (c - a) / jnp.where(finite, sa - sc, 1.0), 0.5 * (a + c))  # secant
    slope = jnp.where(finite, (sc - sa) / jnp.where(c > a, c - a, 1.0), -jnp.inf)
    return f_star, slope, a, c, status


def stall_load(design, current=None, frequency=None, *, n_cycles: int = 3, n_transient: int = 1,
               settings: EngineSettings = STALL_SETTINGS, points: int = 8, rounds: int = 4,
               rtol: float = 1e-8, atol: float = 1e-12, gradient: bool = True, mode: str = "reverse") -> StallLoad:
    """The stall load of a design at peak ``current`` (A) and ``frequency`` (Hz) (None: the design's own).

    ``n_cycles``/``n_transient``: the steady step's cycles (as ``objectives.FAST``). ``points`` loads
    per round, ``rounds`` rounds: the bracket shrinks by (points - 1)^rounds (2401 by default)
    before the secant. ``gradient``: add the IFT derivative through a ``simulate`` run at F*
    (tolerances ``rtol``, ``atol``; ``mode`` "reverse" for ``jax.grad``, "forward" for ``jax.jvp``);
    False skips that run (values only).
    Traceable under ``jit`` and differentiable (``jax.grad``, ``jax.jvp``) in ``design``.
    """
    values = {}
    if current is not None:
        values["drive.current_max"] = current
    if frequency is not None:
        values["drive.frequency"] = frequency
    design = set_params(design, **values) if values else design
    smooth = _smooth(design)
    d_c = jax.lax.stop_gradient(design)
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(d_c))
    frictionless = _friction.stribeck_force(0.0, d_c) <= 0
    if not traced and bool(np.all(np.asarray(frictionless))):  # nothing to search
        return StallLoad(force=gravity_load(design), step_slope=jnp.zeros(()), bracket=jnp.stack(load_bracket(d_c)),
                         status=jnp.asarray(FRICTIONLESS))
    if traced:  # under jit: one program
        f_star, slope, lo, hi, status = _search(d_c, n_cycles, n_transient, settings, points, rounds, smooth)
    else:  # concrete values (also the primal of jax.jvp / jax.grad outside jit): the search compiles once
        f_star, slope, lo, hi, status = _search_jitted(n_cycles, n_transient, settings, points, rounds, smooth)(
            jax.tree.map(lambda x: jnp.asarray(x, dtype=float), d_c))
    f_star = jnp.where(status == STALL_OK, f_star, jnp.nan)
    if gradient:
        f_c = jax.lax.stop_gradient(jnp.where(jnp.isfinite(f_star), f_star, 0.0))
        loaded = set_params(design, **{"load.force": f_c})
        s_p = _steady_step_jitted(n_cycles, n_transient, rtol, atol, mode)(
            jax.tree.map(lambda x: jnp.asarray(x, dtype=float), loaded))
        safe = jax.lax.stop_gradient(jnp.where(slope < 0, slope, -jnp.inf))
        f_star = f_star - (s_p - jax.lax.stop_gradient(s_p)) / safe
    closed = gravity_load(design)
    return StallLoad(force=jnp.where(frictionless, closed, f_star), step_slope=jnp.where(frictionless, 0.0, slope),
                     bracket=jnp.stack([lo, hi]), status=jnp.where(frictionless, FRICTIONLESS, status))


@functools.cache
def _steady_step_jitted(n_cycles, n_transient, rtol, atol, mode):
    """The differentiable steady step (``simulate``), compiled once per option set and transform."""
    if mode not in ("reverse", "forward"):
        raise ValueError(f"mode = {mode!r}: use 'reverse' or 'forward'")
    adjoint = diffrax.ForwardMode() if mode == "forward" else diffrax.RecursiveCheckpointAdjoint()
    return jax.jit(lambda d: simulate(d, n_cycles, samples_per_cycle=1, n_transient=n_transient, rtol=rtol, atol=atol,
                                      track_tension=False, adjoint=adjoint).steady_step)


@functools.cache
def _search_jitted(n_cycles, n_transient, settings, points, rounds, smooth):
    """``_search`` compiled once per option set (for concrete designs)."""
    return jax.jit(lambda d: _search(d, n_cycles, n_transient, settings, points, rounds, smooth))


@functools.cache
def _engine_jitted(n_cycles, n_transient, settings, smooth, lanes):
    """``simulate_batch``'s steady steps and status, compiled once per option set (and batch size)."""
    def run(design):
        res = simulate_batch(design, n_cycles, n_transient=n_transient, settings=settings, smooth=smooth,
                             lanes=lanes)
        return res.steady_step, res.status

    return jax.jit(run)


def _first_not_forward(grid, s):
    """(a, c, s_a, s_c): per row of (B, K) loads ``grid`` (increasing) and steps ``s``, the interval of
    the first sign change (s falls with F): the first point that is not forward ends it."""
    forward = s > 0
    k = jnp.clip(jnp.argmin(forward, axis=1), 1, grid.shape[1] - 1)[:, None]
    pick = lambda a, i: jnp.take_along_axis(a, i, axis=1)[:, 0]  # noqa: E731
    return pick(grid, k - 1), pick(grid, k), pick(s, k - 1), pick(s, k)


def stall_load_batch(designs, *, start=None, n_cycles: int = 3, n_transient: int = 1,
                     settings: EngineSettings = STALL_SETTINGS, points: int = 4, rounds: int = 3,
                     lanes: int = DEFAULT_LANES, devices=None, smooth: bool | None = None, log=None) -> StallLoad:
    """The stall loads of a batch of B designs (every leaf of shape (B,)), values only: ``StallLoad``
    with (B,) force, slope and status and a (B, 2) bracket.

    The bracket and the rule of ``stall_load`` (first sign change of the steady step, then the
    secant), every design's ``points`` loads of a round as lanes of one ``simulate_batch`` run (B x
    ``points`` lanes, ``lanes`` in flight per device, dealt to ``devices`` by ``run_on_devices``),
    ``rounds`` runs in all. Round 0 spans the bracket ([lo, hi], its ends included); the later rounds evaluate the
    ``points`` interior points of the current bracket, so it shrinks by ``points + 1`` per round.
    ``start = (loads, steps)`` ((B,) each): a step already known at a load inside the bracket
    (a sweep's unloaded step, at the same ``n_cycles``, ``n_transient`` and ``settings``); round 0
    then spans only the side of it where the step changes sign, that load one end. ``log``: a
    callable given one line per round (None: silent).
    """
    if points < 2 or rounds < 1:
        raise ValueError(f"points = {points}, rounds = {rounds}: need points >= 2 and rounds >= 1")
    d = jax.tree.map(lambda x: jnp.asarray(x, dtype=float), jax.lax.stop_gradient(designs))
    n = int(jnp.shape(d.drive.frequency)[0])
    smooth = _smooth(d) if smooth is None else smooth
    lo, hi = load_bracket(d)
    lo, hi = jnp.broadcast_to(lo, (n,)), jnp.broadcast_to(hi, (n,))
    centre = jnp.broadcast_to(gravity_load(d), (n,))
    n_dev = max(1, len(devices or ()))
    program = _engine_jitted(n_cycles, n_transient, settings, smooth, max(1, min(lanes, -(-n * points // n_dev))))
    engine = functools.partial(run_on_devices, program, devices=devices)
    lanes_design = jax.tree.map(lambda x: jnp.repeat(x, points, axis=0), d)
    failed_codes = jnp.asarray(_metrics.FAILED)

    def steps(grid):
        """(B, points) steady steps at the loads ``grid``; a failed lane slides with the net load."""
        s, status = engine(set_params(lanes_design, **{"load.force": grid.reshape(-1)}))
        s, status = s.reshape(n, points), status.reshape(n, points)
        failed = jnp.isin(status, failed_codes) | ~jnp.isfinite(s)
        return jnp.where(failed, jnp.where(grid < centre[:, None], jnp.inf, -jnp.inf), s)

    # round 0: [a0, c0] with (where a start is known) one end at the start load, its step known
    j = jnp.arange(points, dtype=float)
    if start is None:
        use = jnp.zeros((n,), bool)
        f0 = s0 = jnp.zeros((n,))
    else:
        f0, s0 = (jnp.broadcast_to(jnp.asarray(x, dtype=float), (n,)) for x in start)
        use = jnp.isfinite(f0) & jnp.isfinite(s0) & (f0 > lo) & (f0 < hi)
    right = use & (s0 > 0)   # root above the start load: [f0, hi], f0 known
    left = use & ~(s0 > 0)   # root below it: [lo, f0], f0 known
    a0 = jnp.where(right, f0, lo)
    c0 = jnp.where(left, f0, hi)
    u = jnp.where(right[:, None], (j + 1) / points, jnp.where(left[:, None], j / points, j / (points - 1)))
    grid = a0[:, None] + (c0 - a0)[:, None] * u
    s = steps(grid)
    sa = jnp.where(right, s0, s[:, 0])
    sc = jnp.where(left, s0, s[:, -1])
    status = jnp.where(~(sa > 0), NOT_BRACKETED_LOW, jnp.where(sc > 0, NOT_BRACKETED_HIGH, STALL_OK))
    a, c, sa, sc = _first_not_forward(jnp.concatenate([a0[:, None], grid, c0[:, None]], axis=1),
                                      jnp.concatenate([sa[:, None], s, sc[:, None]], axis=1))
    if log is not None:
        log(f"stall load: round 1 of {rounds}, {n} designs x {points} loads")
    for r in range(1, rounds):
        grid = a[:, None] + (c - a)[:, None] * ((j + 1) / (points + 1))
        s = steps(grid)
        a, c, sa, sc = _first_not_forward(jnp.concatenate([a[:, None], grid, c[:, None]], axis=1),
                                          jnp.concatenate([sa[:, None], s, sc[:, None]], axis=1))
        if log is not None:
            log(f"stall load: round {r + 1} of {rounds}, bracket width median {float(jnp.median(c - a)):.3g} N")
    finite = jnp.isfinite(sa) & jnp.isfinite(sc) & (sa > sc)
    f_star = jnp.where(finite, a + sa * (c - a) / jnp.where(finite, sa - sc, 1.0), 0.5 * (a + c))  # secant
    slope = jnp.where(finite, (sc - sa) / jnp.where(c > a, c - a, 1.0), -jnp.inf)
    f_star = jnp.where(status == STALL_OK, f_star, jnp.nan)
    frictionless = jnp.broadcast_to(_friction.stribeck_force(0.0, d) <= 0, (n,))
    return StallLoad(force=jnp.where(frictionless, centre, f_star), step_slope=jnp.where(frictionless, 0.0, slope),
                     bracket=jnp.stack([jnp.where(frictionless, centre, a), jnp.where(frictionless, centre, c)], axis=1),
                     status=jnp.where(frictionless, FRICTIONLESS, status))
