"""The batch engine: many IDM designs integrated at once, each lane with its own adaptive step.

Every lane (one design) carries its own time, step size and error history, and all lanes take
one step of an embedded Dormand-Prince 5(4) pair per loop iteration in lock-step vector
operations: the batch is in the state (a ``_dynamics.State`` of (B,) arrays), the vector field
is ``_dynamics.rhs`` (the one the adaptive diffrax simulator integrates), and a finished lane
idles. Per lane: first-same-as-last reuse of the last stage, a PI step-size controller, an
error norm with separate absolute tolerances for positions and velocities, and steps that land
exactly on the drive's kinks and on the rest instants where the per-cycle steps are measured;
with material.coupling = 'magnetoelastic', steps kept inside DP5's stability interval for the
field mode (``FIELD_STABILITY``), without which the forward-mode tangent grows unbounded.
docs/sweeps.md ("The engine") has the measurements behind these choices.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _metrics
from ._drive import REST_CHECK, command, rest_phase, stop_phases
from ._dynamics import (N_ROWS, State, coefficients, field_rate_at, rest_state, rhs, rod_tension_demand, stack_state,
                        unstack_state)
from ._friction import uses_smooth_velocity

__all__ = ["EngineSettings", "BatchResult", "simulate_batch", "lane_mesh", "run_on_devices", "broadcast_design",
           "engine_inputs"]


@dataclasses.dataclass(frozen=True)
class EngineSettings:
    """Error control of the batch engine (SI)."""

    rtol: float = 1e-6
    atol_position: float = 1e-12   # m: X, Y, the bristle z and the backward travel b
    atol_velocity: float = 1e-8    # m/s: V, W
    atol_field: float = 1e-4       # A/m: the rod field H
    atol_flux: float = 1e-12       # Wb: the tube wall's shell fluxes (coil.eddy = 'diffusion')
    max_steps_per_cycle: int = 100_000  # accepted + rejected steps per lane and cycle
    safety: float = 0.9
    alpha: float = 0.17            # PI controller: h *= safety err^-alpha err_prev^beta (Hairer's DOPRI5)
    beta: float = 0.04

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and value > 0) or isinstance(value, bool):
                raise ValueError(f"engine setting {f.name} = {value!r} must be a number > 0")
        if self.rtol >= 1:
            raise ValueError(f"engine setting rtol = {self.rtol!r} must be < 1")

    def as_dict(self):
        return dataclasses.asdict(self)


DEFAULT_SETTINGS = EngineSettings()
DEFAULT_LANES = 128  # variants in flight per device: 64-512 are within a few % (docs/sweeps.md)

# Dormand-Prince 5(4): nodes, stage weights, 5th-order weights (= the 7th stage's row, FSAL)
# and the error weights b5 - b4.
_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)

# With material.coupling = 'magnetoelastic' every step is also kept to h |d(dH_e/dt)/dH_e| <= this.
# DP5's stability interval on the negative real axis ends at 3.3066, where its amplification
# R(h lambda) passes 1 (R(-3.0) = 0.565). Without the cap the PI controller holds the coupled
# field mode (the current loop, forced by the rod's stress rate) at h lambda = -3.33, R = 1.04:
# the solution stays bounded through the controller's feedback, but the tangent at the
# stop_gradient-ed steps grows 1.04-fold per step, ~1e25 per cycle's rise at 4 A (docs/sweeps.md,
# "Derivatives"). 3.0, not 3.3: the diagonal slope sits up to ~4 % off the mode's eigenvalue.
FIELD_STABILITY = 3.0


class BatchResult(eqx.Module):
    """Per-cycle metrics of a batch of B lanes (SI), as ``Simulation``'s."""

    steps: Any          # (B, n_cycles) m; NaN past a lane's own cycle count
    backward_slip: Any  # (B, n_cycles) m
    rest_speed: Any     # (B, n_cycles) m/s, |V| at the end of each cycle
    rest_motion: Any    # (B, n_cycles) m, the slider's travel over each cycle's closing window
    staircase: Any      # (B, n_cycles) 1, each cycle's departure from the line / its step (NaN: first cycle)
    staircase_departure: Any  # (B,) m, the mean departure from the line over the cycles after the transient
    staircase_index: Any      # (B,) 1, departure / |steady step|: 0.5 clean staircase, 0 straight line
    staircase_visible: Any    # (B,) bool, departure > _metrics.SENSOR_RESOLUTION
    steady_step: Any    # (B,) m, mean step over the cycles after the transient
    mean_velocity: Any  # (B,) m/s
    status: Any         # (B,) int, _metrics.STATUS_MESSAGES
    num_steps: Any      # (B,) int, accepted + rejected steps
    loop_iterations: Any  # (B,) int, iterations of the lock-step loop that ran the variant (one per device)
    preload_needed: Any   # (B,) N, the largest tension demand on the rod (at the accepted steps)
    compression_peak: Any  # (B,) N, the largest dynamic compression of the rod (minus the smallest demand)


_ROW = State(*range(N_ROWS))  # the row of each state field in a (7, B) stacked state (the wall's rows follow)


def _atol(settings: EngineSettings, n_rows: int = N_ROWS):
    """(n_rows, 1) absolute tolerances, in the order of ``State``'s fields (then the wall's rows)."""
    per = State(x=settings.atol_position, v=settings.atol_velocity, y=settings.atol_position,
                w=settings.atol_velocity, z=settings.atol_position, b=settings.atol_position,
                field=settings.atol_field)
    return jnp.asarray(list(per)[:N_ROWS] + [settings.atol_flux] * (n_rows - N_ROWS))[:, None]


def _tension(y, k, p):
    """The rod's tension demand from a (rows, B) state and its derivative: F_int is read off the
    counter mass's acceleration, F_int = m (dW/dt + g sin theta) (no Langevin evaluation)."""
    return rod_tension_demand(unstack_state(y), p, f_int=(k[_ROW.w] - p.accel_counter) / p.inv_m_counter)


def _lanes_view(tree, idx):
    """Rows ``idx`` of every leaf (variants on the leading axis)."""
    return jax.tree.map(lambda a: a[idx], tree)


def _where_lanes(mask, new, old):
    """Per lane: ``new`` where ``mask`` else ``old`` (lanes on the leading axis of every leaf)."""
    def sel(a, b):
        m = mask.reshape(mask.shape + (1,) * (jnp.ndim(a) - 1))
        return jnp.where(m, a, b)
    return jax.tree.map(sel, new, old)


LANE_MULTIPLE = 8  # lanes in flight are a multiple of this (``simulate_batch``)


class Variant(NamedTuple):
    """What a variant brings to its lane, fixed over its run (variants or lanes on the leading axis)."""

    p: Any          # _dynamics.Coefficients
    psi: Any        # (n_stop,) stop phases within a cycle (_drive.stop_phases)
    period: Any     # 1 / f, s
    t0: Any         # start time (the rest phase), s
    y0: Any         # (7,) rest state (State's fields)
    k0: Any         # (7,) its derivative
    total: Any      # stops to land on: lane_cycles x n_stop
    max_steps: Any  # accepted + rejected steps allowed


class Record(NamedTuple):
    """The rows of the (5, B, n + 1) record: the slider at the rest instants (column c: the end of
    cycle c - 1, column 0 the start), at the start of each cycle's closing window (column c for the
    cycle that ends at column c) and the spread of its departure from the line over that cycle.
    One stacked array, not five: the lock-step loop runs measurably faster so (its conditional
    update and the refill's scatter are one operation each)."""

    x: Any        # X at the rest instants
    v: Any        # V at the rest instants
    b: Any        # b at the rest instants
    x_check: Any  # X at the closing window's start
    spread: Any   # max - min of _metrics.line_departure over the cycle's accepted steps, at its rest instant


_REC = Record(*range(len(Record._fields)))  # the row of each record
_RECORDED = np.array(Record(x=_ROW.x, v=_ROW.v, b=_ROW.b, x_check=_ROW.x, spread=0)[:-1])  # the State row of each but spread
_AT_REST = np.array(Record(x=True, v=True, b=True, x_check=False, spread=True))  # the records taken at the rest instants
_REST_ROWS = np.flatnonzero(_AT_REST)  # their rows


class Lane(NamedTuple):
    """The state of the lanes in flight (B of them): the integrator's and the measured values."""

    t: Any             # (B,) time, s
    h: Any             # (B,) proposed step, s
    y: Any             # (7, B) state, rows State's fields (_ROW)
    k: Any             # (7, B) its derivative (FSAL: the next step's first stage)
    log_err_prev: Any  # (B,) log of the last accepted step's error norm (PI control)
    q: Any             # (B,) the next stop to land on (cycle q // n_stop, stop q % n_stop)
    steps: Any         # (B,) accepted + rejected steps
    ok: Any            # (B,) bool, no failure yet
    rec: Any           # (5, B, n + 1) rows Record's fields (_REC)
    tension: Any       # (B,) largest tension demand on the rod, N
    tension_min: Any   # (B,) smallest
    # the straight line through this cycle's start with the previous cycle's step
    # (_metrics.line_departure) and the extremes of the slider's departure from it so far
    x_start: Any       # (B,) X at the cycle's start (its rest instant), m
    t_start: Any       # (B,) the cycle's start, s
    slope: Any         # (B,) the previous cycle's step / period (0 in the first cycle), m/s
    d_max: Any         # (B,) the largest departure over the cycle's accepted steps so far, m
    d_min: Any         # (B,) the smallest


class Out(NamedTuple):
    """The finished variants' results, (N + 1, ...): row N collects the writes of lanes not done."""

    rec: Any  # (4, N + 1, n + 1)
    ok: Any
    finite: Any
    steps: Any
    tension: Any
    tension_min: Any


class Carry(NamedTuple):
    """The lock-step loop's state."""

    idx: Any    # (B,) the variant each lane runs (N: none)
    v: Variant  # those variants' data
    lane: Lane
    nxt: Any    # the next variant of the queue
    it: Any     # loop iterations so far
    out: Out


def _variants(design, lane_cycles, settings, with_friction, smooth) -> Variant:
    """Every variant's data (variants leading)."""
    drive = design.drive
    p = coefficients(design, with_friction=with_friction, smooth=smooth)
    period = 1.0 / drive.frequency
    t0 = rest_phase(drive) * period
    y0 = stack_state(rest_state(design, p, t0))        # (rows, N): 7, plus the wall's
    psi = stop_phases(drive)
    return Variant(p=p, psi=psi, period=period, t0=t0, y0=y0.T,
                   k0=stack_state(rhs(unstack_state(y0), command(t0, drive), p)).T,
                   total=lane_cycles * psi.shape[-1], max_steps=lane_cycles * settings.max_steps_per_cycle)


def _fresh(v: Variant, n_cycles: int) -> Lane:
    """Lane state at the start of the variants ``v`` (lanes leading): at rest, first record taken."""
    y0, k0 = v.y0.T, v.k0.T
    rec = jnp.zeros((len(_REC), y0.shape[1], n_cycles + 1)).at[:-1, :, 0].set(y0[_RECORDED])
    one = jnp.ones_like(v.period)
    tension = _tension(y0, k0, v.p)
    return Lane(t=v.t0, h=1e-6 * v.period, y=y0, k=k0, log_err_prev=0.0 * one, q=jnp.ones_like(v.total),
                steps=jnp.zeros_like(v.total), ok=jnp.ones(one.shape, bool), rec=rec, tension=tension,
                tension_min=tension, x_start=y0[_ROW.x], t_start=v.t0, slope=0.0 * one, d_max=0.0 * one,
                d_min=0.0 * one)


def _active(lane: Lane, v: Variant, idx, n_var):
    return (idx < n_var) & lane.ok & (lane.q <= v.total)


def _dopri(y, k1, h, t, field):
    """One Dormand-Prince 5(4) step from (t, y) with first stage k1: (y5, the stages, error estimate)."""
    ks = [k1]
    for i in range(1, 7):
        yi = y + h * sum(a * ks[j] for j, a in enumerate(_A[i]) if a != 0.0)
        ks.append(field(yi, t + _C[i] * h))
    y5 = y + h * sum(b * ks[j] for j, b in enumerate(_A[6]) if b != 0.0)  # 5th order; ks[6] = f(y5)
    err = h * sum(e * ks[j] for j, e in enumerate(_E) if e != 0.0)
    return y5, ks, err


def _field_rate_and_step_limit(s: State, cmd, p):
    """(d(field)/dt at ``s``, the largest next step that keeps the field mode inside DP5's
    stability interval: ``FIELD_STABILITY`` / |d(dH_e/dt)/dH_e|, no derivative; inf where the slope
    is not a finite negative number). One forward-mode evaluation gives the rate and its slope."""
    rate, slope = jax.jvp(lambda f: field_rate_at(s._replace(field=f), cmd, p), (s.field,),
                          (jnp.ones_like(s.field),))
    stiff = jnp.isfinite(slope) & (slope < 0.0)
    limit = jnp.where(stiff, FIELD_STABILITY / jnp.where(stiff, -slope, 1.0), jnp.inf)
    return rate, jax.lax.stop_gradient(limit)


def _record(rec, line, y5, t_stop, period, c_, at_rest_stop, at_check_stop):
    """X, V, b and the departure's spread at the rest stop (column c_), X at the closing window's
    start (column c_ + 1): scatters of one element per lane into the record, in place (a lane
    that takes no record writes to a column past the end, which the scatter drops); at the rest
    stop the next cycle's line (x_start, t_start, slope, d_max, d_min) starts."""
    x_start, t_start, slope, d_max, d_min = line
    n_cols = rec.shape[-1]
    lanes = jnp.arange(y5.shape[1])[None, :]
    col = jnp.where(at_rest_stop, c_, n_cols)[None, :]
    values = jnp.concatenate([y5[_RECORDED[_AT_REST[:-1]]], (d_max - d_min)[None]])
    rec = rec.at[_REST_ROWS[:, None], lanes, col].set(values, mode="drop")
    col_check = jnp.where(at_check_stop, c_ + 1, n_cols)
    rec = rec.at[_REC.x_check, lanes[0], col_check].set(y5[_ROW.x], mode="drop")
    x = y5[_ROW.x]
    zero = jnp.zeros_like(x)
    new = (x, t_stop, (x - x_start) / period, zero, zero)
    return rec, tuple(jnp.where(at_rest_stop, a, b) for a, b in zip(new, line))


def _step(lane: Lane, v: Variant, idx, n_var, atol, settings: EngineSettings) -> Lane:
    """One step of every active lane: landing on the next stop, error control, records, tension."""
    p, psi, period = v.p, v.psi, v.period
    drive = p.drive
    act = _active(lane, v, idx, n_var)
    t, y, k1 = lane.t, lane.y, lane.k
    n_stop = psi.shape[-1]
    c_, j_ = lane.q // n_stop, lane.q % n_stop
    psi_j = jnp.take_along_axis(psi, j_[:, None], axis=1)[:, 0]
    t_stop = v.t0 + (c_ + psi_j) * period
    left = t_stop - t
    # The controller's step sizes carry no derivative (as in diffrax): derivatives of the
    # solution are those of the method at fixed steps, plus the exact dependence of the
    # landing steps on the stop times.
    h_prop = jax.lax.stop_gradient(lane.h)
    land = 1.01 * h_prop >= left  # stretch a step by up to 1 % rather than leave a sliver before a stop
    h = jnp.where(act, jnp.where(land, left, h_prop), 0.0)
    t_mid = t + 0.5 * h  # a step lies within one piece of the wave: its stages see that piece
    y5, ks, err = _dopri(y, k1, h, t, lambda yy, tt: stack_state(rhs(unstack_state(yy), command(tt, drive, t_mid), p)))
    scale = atol + settings.rtol * jnp.maximum(jnp.abs(y), jnp.abs(y5))
    en = jnp.sqrt(jnp.mean((err / scale) ** 2, axis=0))
    en = jnp.where(jnp.isfinite(en), en, jnp.inf)
    accept = act & (en <= 1.0)
    # FSAL: the last stage is the next step's first, except after landing on a kink, where
    # the rate of the current jumps; only dH/dt = (N / l_r) dI/dt / g'(H) depends on it.
    after = command(t + h, drive, t + h + 1e-9 * period)
    if p.coupling is None:
        dfield_after, h_limit = field_rate_at(unstack_state(y5), after, p), None
    else:  # the coupled field mode's stability limit for the next step (FIELD_STABILITY)
        dfield_after, h_limit = _field_rate_and_step_limit(unstack_state(y5), after, p)
    k7 = ks[6].at[_ROW.field].set(jnp.where(land, dfield_after, ks[6][_ROW.field]))
    # PI control: h *= safety err^-alpha err_prev^beta after an accepted step, safety err^-1/5
    # after a rejected one (one log and one exp per step; log(err_prev) is carried)
    log_en = jnp.log(jnp.clip(en, 1e-10, 1e10))
    exponent = jnp.where(accept, -settings.alpha * log_en + settings.beta * lane.log_err_prev, -0.2 * log_en)
    factor = jnp.where(accept, jnp.clip(settings.safety * jnp.exp(exponent), 0.2, 10.0),
                       jnp.clip(settings.safety * jnp.exp(exponent), 0.2, 0.9))
    # after landing on a stop, the controller's own proposal is kept if larger than the clipped step's
    h_next = jax.lax.stop_gradient(
        jnp.where(act, jnp.where(accept & land, jnp.maximum(h * factor, h_prop), h * factor), h_prop))
    if h_limit is not None:  # the next step starts at y5 only if this one is accepted
        h_next = jnp.where(act & accept, jnp.minimum(h_next, h_limit), h_next)
    landed = accept & land
    n_steps = lane.steps + act.astype(lane.steps.dtype)
    ok = lane.ok & ~(act & ((h_next < 1e-14 * period) | (n_steps > v.max_steps)))
    at_rest_stop = landed & (j_ == 0)  # the end of cycle c_ - 1 (column c_)
    at_check_stop = landed & (psi_j == REST_CHECK)
    t_next = jnp.where(accept, jnp.where(land, t_stop, t + h), t)
    y_next = jnp.where(accept[None], y5, y)
    # the departure from the cycle's line where the lane now stands (a rejected step repeats the
    # last accepted point): five elementwise operations per step, no selection
    d = _metrics.line_departure(y_next[_ROW.x], t_next, lane.x_start, lane.t_start, lane.slope, 1.0)
    line = (lane.x_start, lane.t_start, lane.slope, jnp.maximum(lane.d_max, d), jnp.minimum(lane.d_min, d))
    rec, line = _record(lane.rec, line, y5, t_stop, period, c_, at_rest_stop, at_check_stop)
    demand = _tension(y5, k7, p)
    return Lane(t=t_next, h=h_next, y=y_next, k=jnp.where(accept[None], k7, k1),
                log_err_prev=jnp.where(accept, jnp.maximum(log_en, jnp.log(1e-4)), lane.log_err_prev),
                q=lane.q + landed.astype(lane.q.dtype), steps=n_steps, ok=ok, rec=rec,
                tension=jnp.where(accept, jnp.maximum(lane.tension, demand), lane.tension),
                tension_min=jnp.where(accept, jnp.minimum(lane.tension_min, demand), lane.tension_min),
                x_start=line[0], t_start=line[1], slope=line[2], d_max=line[3], d_min=line[4])


def _lanes_first(lane: Lane) -> Lane:
    """``lane`` with lanes on the leading axis of every leaf (for per-lane selection)."""
    return lane._replace(y=lane.y.T, k=lane.k.T, rec=jnp.moveaxis(lane.rec, 1, 0))


def _lanes_back(lane: Lane) -> Lane:
    """The inverse of ``_lanes_first``."""
    return lane._replace(y=lane.y.T, k=lane.k.T, rec=jnp.moveaxis(lane.rec, 0, 1))


def _refill(c: Carry, variants: Variant, n_var, n_cycles) -> Carry:
    """Write out the lanes that are done and give them the next variants of the queue."""
    lane = c.lane
    done = (c.idx < n_var) & ~_active(lane, c.v, c.idx, n_var)
    where_out = jnp.where(done, c.idx, n_var)  # row n_var collects the lanes that are not done
    finite = jnp.all(jnp.isfinite(lane.y), axis=0)
    put = lambda o, r: o.at[where_out].set(r)  # noqa: E731
    out = Out(rec=c.out.rec.at[:, where_out].set(lane.rec), ok=put(c.out.ok, lane.ok), finite=put(c.out.finite, finite),
              steps=put(c.out.steps, lane.steps), tension=put(c.out.tension, lane.tension),
              tension_min=put(c.out.tension_min, lane.tension_min))
    new = c.nxt + jnp.cumsum(done) - 1
    start = done & (new < n_var)
    idx = jnp.where(done, jnp.where(start, new, n_var), c.idx)
    v_new = _lanes_view(variants, jnp.clip(new, 0, n_var - 1))
    v = _where_lanes(start, v_new, c.v)
    lane = _lanes_back(_where_lanes(start, _lanes_first(_fresh(v_new, n_cycles)), _lanes_first(lane)))
    nxt = jnp.minimum(c.nxt + jnp.sum(done), n_var)
    return c._replace(idx=idx, v=v, lane=lane, nxt=nxt, out=out)


def _run(design, n_cycles: int, lane_cycles, n_transient: int, settings: EngineSettings, with_friction: bool,
         smooth: bool, lanes: int, refill_every: int):
    """The lock-step loop over N variants with ``lanes`` lanes in flight.

    Every lane integrates one variant; when it finishes (its last rest instant, or a failure),
    its results are written out and it takes the next variant of the queue at once, so that no
    lane idles while work remains: the steps run in an inner loop that ends when a lane is done
    (or after ``refill_every`` steps), and the refill follows it. The state of the lanes is one (7, B)
    array (rows: ``State``'s fields): a stage's combination, the error norm and the
    accept/reject selection are a few fused array operations, and ``rhs`` sees the rows as a
    ``State``.
    """
    n_var = jnp.shape(design.drive.frequency)[0]
    variants = _variants(design, lane_cycles, settings, with_friction, smooth)
    atol = _atol(settings, variants.y0.shape[-1])
    # lanes past the variants (the lane count is a multiple of LANE_MULTIPLE) start idle
    idx0 = jnp.minimum(jnp.arange(lanes), n_var)
    v0 = _lanes_view(variants, jnp.minimum(idx0, n_var - 1))
    zeros = jnp.zeros(n_var + 1)
    out0 = Out(rec=jnp.zeros((len(_REC), n_var + 1, n_cycles + 1)), ok=jnp.zeros(n_var + 1, bool),
               finite=jnp.zeros(n_var + 1, bool), steps=jnp.zeros(n_var + 1, lane_cycles.dtype), tension=zeros,
               tension_min=zeros)
    carry0 = Carry(idx=idx0, v=v0, lane=_fresh(v0, n_cycles), nxt=jnp.minimum(lanes, n_var), it=jnp.asarray(0), out=out0)

    def body(c: Carry) -> Carry:
        # steps until a lane is done (or refill_every of them), then the refill, unconditionally:
        # without a conditional around it XLA updates the carried records in place instead of
        # copying them on every step, and with no lane done it writes to the spare row only
        def more(s):
            return (s[0] < refill_every) & ~jnp.any((c.idx < n_var) & ~_active(s[1], c.v, c.idx, n_var))

        k, lane = jax.lax.while_loop(more, lambda s: (s[0] + 1, _step(s[1], c.v, c.idx, n_var, atol, settings)),
                                     (jnp.asarray(0), c.lane))
        return _refill(c._replace(lane=lane, it=c.it + k), variants, n_var, n_cycles)

    c = jax.lax.while_loop(lambda c: jnp.any(c.idx < n_var), body, carry0)
    rec = Record(*c.out.rec[:, :n_var])
    out = jax.tree.map(lambda a: a[:n_var], c.out._replace(rec=None))
    m = _metrics.cycle_metrics(rec.x, rec.v, rec.b, rec.x_check, design.drive.frequency, n_transient, lane_cycles,
                               spread=rec.spread)
    status = _metrics.status_code(out.ok, out.finite, m["settled"], m["at_rest"])
    return BatchResult(steps=m["steps"], backward_slip=m["backward_slip"], rest_speed=m["rest_speed"],
                       rest_motion=m["rest_motion"], staircase=m["staircase"],
                       staircase_departure=m["staircase_departure"], staircase_index=m["staircase_index"],
                       staircase_visible=m["staircase_visible"],
                       steady_step=m["steady_step"], mean_velocity=m["mean_velocity"], status=status,
                       num_steps=out.steps, loop_iterations=jnp.full((n_var,), c.it),
                       preload_needed=jnp.maximum(out.tension, 0.0),
                       compression_peak=jnp.maximum(-out.tension_min, 0.0))


def cost_estimate(design, lane_cycles):
    """A rough relative cost of each variant (explicit steps it needs), to order the queue.

    Explicit steps are bounded by stability against the fastest linear rate, the larger of the
    rod mode sqrt(K (1/M + 1/m)) and the presliding mode sqrt(sigma0 / M): about
    period x rate / 3 per cycle, plus the slips'.
    """
    p = coefficients(design)
    rate = jnp.sqrt(jnp.maximum(p.k * (p.inv_m_slider + p.inv_m_counter), p.friction.s0 * p.inv_m_slider))
    return lane_cycles * (rate / design.drive.frequency / 3.0 + 100.0)


def simulate_batch(design, n_cycles: int, *, lane_cycles=None, n_transient: int = 1,
                   settings: EngineSettings = DEFAULT_SETTINGS, with_friction: bool = True, smooth=None,
                   mesh=None, lanes: int = DEFAULT_LANES, refill_every: int = 64) -> BatchResult:
    """Simulate a batch of N variants (every design leaf of shape (N,)) for up to ``n_cycles`` cycles.

    ``lane_cycles`` (N,) int: cycles per variant (default all ``n_cycles``); later cycles are
    NaN. ``lanes``: variants in flight per device (at most N per device, rounded up to a multiple of
    ``LANE_MULTIPLE``, the extra lanes idle); the rest wait in a
    queue, ordered by ``cost_estimate`` (longest first), and start as lanes finish. Traceable
    under ``jit`` in ``design`` and ``lane_cycles`` (the options are static) and
    forward-differentiable (``jax.jvp``); reverse-mode gradients come from ``simulate``.
    ``smooth``: whether any lane uses friction.smooth_velocity > 0 (None: read it from the
    design, which must then be concrete). With ``mesh`` (a 1-D ``jax.sharding.Mesh`` named
    'lanes'), the queue is dealt out over its devices with ``shard_map``, each device running
    its own loop.
    """
    if n_cycles <= n_transient:
        raise ValueError(f"n_cycles = {n_cycles} must exceed n_transient = {n_transient}")
    if smooth is None:
        smooth = uses_smooth_velocity(design)
    return _simulate_batch(design, lane_cycles, n_cycles=n_cycles, n_transient=n_transient, settings=settings,
                           with_friction=with_friction, smooth=bool(smooth), mesh=mesh, lanes=lanes,
                           refill_every=refill_every)


# One compiled program per call signature (the options are static): outside jit, the queue's order,
# the loop and the metrics run as one program, not as the loop and many small programs of single
# operations (inside an outer jit, the same trace as before).
@functools.partial(jax.jit, static_argnames=("n_cycles", "n_transient", "settings", "with_friction", "smooth", "mesh",
                                             "lanes", "refill_every"))
def _simulate_batch(design, lane_cycles, *, n_cycles, n_transient, settings, with_friction, smooth, mesh, lanes,
                    refill_every) -> BatchResult:
    # numpy leaves (set_params keeps the arrays it is given) as JAX arrays: the loop indexes every
    # leaf by the traced lane numbers, which a numpy array refuses outside jit
    design = jax.tree.map(jnp.asarray, design)
    n_var = int(jnp.shape(design.drive.frequency)[0])
    if lane_cycles is None:
        lane_cycles = jnp.full((n_var,), n_cycles)
    lane_cycles = jnp.minimum(jnp.asarray(lane_cycles), n_cycles)
    n_dev = 1 if mesh is None else mesh.size
    per_dev = -(-n_var // n_dev)
    padded = per_dev * n_dev
    # Longest first, dealt round-robin to the devices: device d gets every n_dev-th variant.
    order = jnp.argsort(-cost_estimate(design, lane_cycles))
    order = jnp.concatenate([order, jnp.full((padded - n_var,), order[-1])])
    order = order.reshape(per_dev, n_dev).T.ravel()
    design_q, cycles_q = _lanes_view((design, lane_cycles), order)
    # a whole number of SIMD widths: XLA runs the last lanes of a ragged count in scalar code,
    # whose exp and log round differently, so that a variant's result would depend on its lane
    n_lanes = -(-max(1, min(lanes, per_dev)) // LANE_MULTIPLE) * LANE_MULTIPLE

    def run(design, lane_cycles):
        return _run(design, n_cycles, lane_cycles, n_transient, settings, with_friction, smooth, n_lanes,
                    refill_every)

    if n_dev == 1:
        res = run(design_q, cycles_q)
    else:
        from jax.sharding import PartitionSpec as P

        spec = P("lanes")
        out_specs = jax.tree.map(lambda _: spec, BatchResult(*([0] * len(BatchResult.__dataclass_fields__))))
        res = jax.shard_map(run, mesh=mesh, in_specs=(jax.tree.map(lambda _: spec, design_q), spec),
                            out_specs=out_specs, check_vma=False)(design_q, cycles_q)
    position = jnp.full((n_var,), padded).at[order].min(jnp.arange(padded))  # each variant's place in the queue
    return jax.tree.map(lambda a: a[position], res)


def engine_inputs(design, n_cycles: int, *, settings: EngineSettings = DEFAULT_SETTINGS, with_friction: bool = True,
                  smooth: bool = False):
    """What each lane of ``simulate_batch`` starts from, as flat NumPy arrays for another integrator
    (benchmarks/peer_numba.py), so that it cannot drift from the engine's values.

    A dict: the per-variant coefficients of ``_dynamics.coefficients`` by dotted name ('k',
    'friction.s0', 'magnetic.k', 'drive.frequency', ...; (N,) each, booleans as 0/1), 'stop_phases'
    (N, J) (``_drive.stop_phases``), 'period' and 't0' (N,) (the first rest instant), 'y0' and 'k0'
    (N, 7) the rest state and its derivative (rows ``State``'s fields), 'total' (N,) the stops to
    land on over ``n_cycles`` cycles, 'max_steps' (N,), and 'atol' (7,) per state field.
    The static choices (waveform, amplifier mode, friction law) stay on ``design``.
    """
    if design.coil.eddy == "diffusion":
        raise ValueError("engine_inputs: coil.eddy = 'diffusion' is not supported (the peer has no wall states)")
    n = int(jnp.shape(design.drive.frequency)[0])
    v = _variants(design, jnp.full((n,), n_cycles), settings, with_friction, smooth)
    flat = lambda a, shape: np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), shape))  # noqa: E731
    out = {jax.tree_util.keystr(path, simple=True, separator="."): flat(leaf, (n,))
           for path, leaf in jax.tree_util.tree_flatten_with_path(v.p)[0]}
    out.update(stop_phases=flat(v.psi, (n, jnp.shape(v.psi)[-1])), period=flat(v.period, (n,)), t0=flat(v.t0, (n,)),
               y0=flat(v.y0, (n, N_ROWS)), k0=flat(v.k0, (n, N_ROWS)),
               total=flat(v.total, (n,)), max_steps=flat(v.max_steps, (n,)), atol=flat(_atol(settings)[:, 0], (N_ROWS,)))
    return out


def run_on_devices(fn, design, devices=None):
    """``fn(design)`` (a jitted function of a batch of designs, leaves (N,), returning arrays with the
    lane axis first) with the lanes dealt round-robin to ``devices`` (None or one device: a plain
    call): each device runs its share (padded to equal sizes by repeating its last lane, so one
    program shape) as an independent computation, all dispatched before any is read; the results
    come back as NumPy arrays in the lanes' order.

    No collectives, unlike ``simulate_batch(mesh=...)``, whose shard_map ends in a gather at which
    each device waits for the others: XLA's CPU client aborts the process when one waits there
    over 40 s, which a minutes-long run with unevenly costly lanes (a sensitivity study's thousands
    of lanes in one run, on a loaded machine) can exceed.
    """
    devices = list(devices or [])
    if len(devices) <= 1:
        return jax.tree.map(np.asarray, fn(design))
    n = int(jnp.shape(jax.tree.leaves(design)[0])[0])
    k = len(devices)
    size = -(-n // k)
    shares = [np.arange(j, n, k) for j in range(k)]
    pending = []
    for dev, idx in zip(devices, shares):
        if idx.size == 0:
            continue
        padded = np.concatenate([idx, np.full(size - idx.size, idx[-1])])
        pending.append((idx.size, fn(jax.tree.map(lambda a: jax.device_put(jnp.asarray(a)[padded], dev), design))))
    order = np.argsort(np.concatenate([idx for idx in shares if idx.size]), kind="stable")
    return jax.tree.map(lambda *parts: np.concatenate([np.asarray(p)[:m] for (m, _), p in zip(pending, parts)])[order],
                        *[out for _, out in pending])


def lane_mesh(devices=None):
    """A 1-D mesh named 'lanes' over the given (default: all local) devices."""
    devices = jax.local_devices() if devices is None else devices
    return jax.sharding.Mesh(np.array(devices), ("lanes",))


def broadcast_design(design, n):
    """A design whose every numeric leaf has shape (n,)."""
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), (n,)), design)
