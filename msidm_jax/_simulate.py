"""Simulate one IDM design for N drive cycles with diffrax, and its per-cycle metrics.

The dynamics are ``_dynamics.vector_field`` (``rhs`` at the commanded current), the same
function the batch engine steps. A run starts at rest at the drive's rest phase (just before
its fast edge) and lasts ``n_cycles`` periods; every cycle's step is measured between
successive rest phases (``_metrics``).
"""

from __future__ import annotations

import functools
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from . import _metrics
from ._drive import REST_CHECK, command, current, cycle_phases, kink_times, rest_phase
from ._dynamics import (coefficients, make_state, rest_state, rhs, rod_field_of, rod_force, rod_tension_demand,
                        slider_friction, stack_state, state_electrics, unstack_state, vector_field, wall_of)

SOLVERS = {
    "tsit5": diffrax.Tsit5,     # explicit adaptive (default)
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,  # stiff (implicit)
}

STATUS_MESSAGES = _metrics.STATUS_MESSAGES


class Simulation(eqx.Module):
    """Result of ``simulate``. Arrays are SI; a leading batch axis appears under vmap.

    Time t runs from 0 at the start (the rest phase); the saved samples start every cycle at
    its rest instant, so ``slider_position[::samples_per_cycle]`` are the points between which
    the steps are measured.
    """

    t: Any                 # (n_save,) s, from the start of the run
    current: Any           # (n_save,) A, commanded coil current
    field: Any             # (n_save,) A/m, rod field H
    slider_position: Any   # (n_save,) m, absolute
    slider_velocity: Any   # (n_save,) m/s
    counter_position: Any  # (n_save,) m, absolute (from its rest position at zero current)
    counter_velocity: Any  # (n_save,) m/s
    bristle: Any           # (n_save,) m, LuGre z
    rod_force: Any         # (n_save,) N, rod assembly on counter mass
    coil_current: Any      # (n_save,) A
    coil_voltage: Any      # (n_save,) V, amplifier output (ideal source: the voltage an amplifier would need)
    friction_force: Any    # (n_save,) N, pipe on slider, against motion
    steps: Any             # (n_cycles,) m, net slider step of each cycle (rest instant to rest instant)
    backward_slip: Any     # (n_cycles,) m, backward travel of the slider within each cycle
    rest_speed: Any        # (n_cycles,) m/s, |V| at the end of each cycle
    rest_motion: Any       # (n_cycles,) m, the slider's travel over each cycle's last tenth (at rest: ~0)
    staircase: Any         # (n_cycles,) 1, each cycle's departure from the line through the steady motion / its step (NaN: first)
    staircase_departure: Any  # () m, mean departure from that line over the cycles after the transient (saved samples)
    staircase_index: Any   # () 1, departure / |steady step|: 0.5 a clean staircase, 0 a straight line
    staircase_visible: Any  # () bool, departure > _metrics.SENSOR_RESOLUTION (the paper's 120 nm laser sensor)
    steady_step: Any       # () m, mean step over the cycles after the transient
    mean_velocity: Any     # () m/s, mean slider velocity over those cycles
    status: Any            # () int, 0 ok (STATUS_MESSAGES)
    num_steps: Any         # () int, accepted + rejected solver steps
    position_at: Any       # (k,) m, slider position at simulate(position_at=...) times, or None
    preload_needed: Any    # () N, largest tension demand on the rod over the saved samples (contact needs less than mechanics.preload)
    compression_peak: Any  # () N, largest dynamic compression of the rod (minus the smallest tension demand), same points


def phase_grid(drive, samples_per_cycle: int):
    """Save phases within one cycle, counted from the rest phase (0). A slow-rise saw-tooth gets
    1/4 of them in its fall, which comes first."""
    n = samples_per_cycle
    if n == 1:
        return jnp.zeros((1,))
    if drive.waveform != "sawtooth":
        return jnp.arange(n) / n
    n_fall = max(n // 4, 1)
    n_rise = n - n_fall
    r = drive.rise_fraction
    fast = jnp.where(r >= 0.5, 1.0 - r, r)
    return jnp.concatenate([jnp.arange(n_fall) / n_fall * fast, fast + jnp.arange(n_rise) / n_rise * (1.0 - fast)])


def save_times(drive, n_cycles: int, samples_per_cycle: int):
    """Save times from the start: samples_per_cycle per cycle (the first at the rest instant) and the end."""
    phases = phase_grid(drive, samples_per_cycle)
    cycles = jnp.arange(n_cycles)[:, None]
    ts = ((cycles + phases[None, :]) / drive.frequency).ravel()
    return jnp.append(ts, n_cycles / drive.frequency)


def _tolerance_scales(atol, atol_velocity, atol_field, atol_flux=None):
    """Per-field factors s: the solver integrates y / s with one absolute tolerance ``atol``,
    which is then ``atol_velocity`` on velocities, ``atol_field`` on the rod field and (with the
    wall's shells, ``atol_flux`` not None) ``atol_flux`` on their fluxes."""
    v = 1.0 if atol_velocity is None else atol_velocity / atol
    return make_state(x=1.0, v=v, y=1.0, w=v, z=1.0, b=1.0, field=atol_field / atol,
                      wall=None if atol_flux is None else atol_flux / atol)


def _field(t, y, args):
    """``rhs`` on the piece of the wave that contains t.

    diffrax ends a step prevbefore a kink and starts the next one nextafter it
    (``jump_ts``), and the last step ends exactly on t1, itself a kink; locating t among the
    kink times (not rounding the phase f t), with a point on a kink counted to the piece before
    it, puts every stage on the right side of a kink, where the rate of the current jumps.
    """
    p, kinks, scales = args
    j = jnp.clip(jnp.searchsorted(kinks, t, side="left"), 1, kinks.shape[0] - 1)
    y = jax.tree.map(jnp.multiply, y, scales)
    return jax.tree.map(jnp.divide, rhs(y, command(t, p.drive, 0.5 * (kinks[j - 1] + kinks[j])), p), scales)


def _position_fn(t, y, args):
    return y.x * args[2].x


def _tension_fn(t, y, args):
    """At every solver step: the rod's tension demand and the slider position (the staircase)."""
    p, _, scales = args
    return rod_tension_demand(jax.tree.map(jnp.multiply, y, scales), p), y.x * scales.x


def _smooth_field(t, y, args):
    p, _, scales = args
    y = jax.tree.map(jnp.multiply, y, scales)
    return jax.tree.map(jnp.divide, vector_field(t, y, p), scales)


def simulate(
    design,
    n_cycles: int = 10,
    *,
    samples_per_cycle: int = 200,
    n_transient: int = 1,
    solver: str = "tsit5",
    rtol: float = 1e-8,
    atol: float = 1e-12,
    atol_velocity: float | None = None,
    atol_field: float = 1e-6,
    atol_flux: float = 1e-14,
    max_steps: int = 2**20,
    friction: bool = True,
    adjoint: diffrax.AbstractAdjoint | None = None,
    track_tension: bool = True,
    position_at=None,
) -> Simulation:
    """Integrate one design over ``n_cycles`` drive periods from rest at the rest phase.

    jit-, vmap- and grad-compatible in ``design`` (the keyword options are static). Failed
    solves are reported in ``status`` (never raised), so a batch keeps its good lanes.
    Absolute tolerances: ``atol`` (m) on positions, the bristle deflection and the backward
    travel (the default 1 pm suits micrometre steps), ``atol_velocity`` (m/s; default: the same
    number as ``atol``) on velocities, ``atol_field`` (A/m) on the rod field, ``atol_flux`` (Wb) on
    the tube wall's shell fluxes (coil.eddy = 'diffusion').
    ``track_tension``: take ``preload_needed`` and the staircase's departure over every solver
    step (a buffer of ``max_steps`` values), not only over the saved samples. ``position_at``: times from the start (s, sorted,
    within the run) at which the slider position is also returned (``Simulation.position_at``),
    as for a measured trajectory.
    """
    if n_cycles <= n_transient:
        raise ValueError(f"n_cycles = {n_cycles} must exceed n_transient = {n_transient}")
    if solver not in SOLVERS:
        raise ValueError(f"solver = {solver!r} is not one of {', '.join(SOLVERS)}")
    options = dict(n_cycles=n_cycles, samples_per_cycle=samples_per_cycle, n_transient=n_transient, solver=solver,
                   rtol=rtol, atol=atol, atol_velocity=atol_velocity, atol_field=atol_field, atol_flux=atol_flux,
                   max_steps=max_steps, friction=friction, adjoint=adjoint, track_tension=track_tension)
    try:
        hash(tuple(options.values()))
    except TypeError:  # an option jit cannot key on (an adjoint holding a dict): run as it is, not compiled whole
        return _simulate_traced(design, position_at, **options)
    return _simulate(design, position_at, **options)


def _simulate_traced(design, position_at, *, n_cycles, samples_per_cycle, n_transient, solver, rtol, atol,
                     atol_velocity, atol_field, atol_flux, max_steps, friction, adjoint, track_tension) -> Simulation:
    drive = design.drive
    p = coefficients(design, with_friction=friction)
    t0 = rest_phase(drive) / drive.frequency
    ts = t0 + save_times(drive, n_cycles, samples_per_cycle)
    t1 = ts[-1]
    t_check = t0 + (jnp.arange(n_cycles) + REST_CHECK) / drive.frequency  # each cycle's closing window
    kinks = kink_times(drive, n_cycles, from_rest=True)  # from t0 to one cycle past t1
    # the solver's jump times: the kinks strictly inside (t0, t1); one at either end trips
    # diffrax's clipping, which then takes a zero-length last step
    n_kinks = kinks.shape[0] // (n_cycles + 1)
    jumps = kinks[1:n_cycles * n_kinks]
    controller = diffrax.ClipStepSizeController(
        diffrax.PIDController(rtol=rtol, atol=atol), jump_ts=None if drive.waveform == "sine" else jumps)
    scales = _tolerance_scales(atol, atol_velocity, atol_field, atol_flux if p.electric.wall is not None else None)
    y0 = jax.tree.map(jnp.divide, rest_state(design, p, t0), scales)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_field if drive.waveform != "sine" else _smooth_field),
        SOLVERS[solver](),
        t0=t0,
        t1=t1,
        dt0=None,
        y0=y0,
        args=(p, kinks, scales),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(ts=t_check, fn=_position_fn)]
                              + [diffrax.SubSaveAt(ts=t0 + (jnp.zeros((1,)) if position_at is None
                                                            else jnp.asarray(position_at)), fn=_position_fn)]
                              + ([diffrax.SubSaveAt(steps=True, fn=_tension_fn)] if track_tension else [])),
        stepsize_controller=controller,
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        throw=False,
    )
    ys = jax.tree.map(jnp.multiply, sol.ys[0], scales)
    if wall_of(ys) is not None:  # saved (time, shell): the shell axis first, as the state's
        ys = ys._replace(wall=jnp.moveaxis(ys.wall, -1, 0))
    demand = rod_tension_demand(ys, p)
    demand_low = demand
    t_points, x_points = ts, ys.x
    if track_tension:  # unused buffer entries are not finite
        step_demand, step_x = sol.ys[3]
        demand = jnp.concatenate([demand, jnp.where(jnp.isfinite(step_demand), step_demand, -jnp.inf)])
        demand_low = jnp.concatenate([demand_low, jnp.where(jnp.isfinite(step_demand), step_demand, jnp.inf)])
        t_points, x_points = jnp.concatenate([ts, sol.ts[3]]), jnp.concatenate([ys.x, step_x])
    x_check = jnp.concatenate([jnp.zeros((1,)), sol.ys[1]])
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(ys)]))
    boundary = jnp.arange(n_cycles + 1) * samples_per_cycle
    # the staircase over the saved samples and (with track_tension) every solver step, as the engine's
    spread = _metrics.departure_range(t_points, x_points, ts[boundary], ys.x[boundary], 1.0 / drive.frequency)
    m = _metrics.cycle_metrics(ys.x[boundary], ys.v[boundary], ys.b[boundary], x_check, drive.frequency, n_transient,
                               spread=spread)
    status = _metrics.status_code(sol.result == diffrax.RESULTS.successful, finite, m["settled"], m["at_rest"])
    commands = current(ts, drive)
    j = jnp.clip(jnp.searchsorted(kinks, ts, side="left"), 1, kinks.shape[0] - 1)
    i_coil, v_coil = state_electrics(ys, command(ts, drive, 0.5 * (kinks[j - 1] + kinks[j])), p)
    return Simulation(
        t=ts - t0, current=commands, field=rod_field_of(ys, p),
        slider_position=ys.x, slider_velocity=ys.v, counter_position=ys.y, counter_velocity=ys.w, bristle=ys.z,
        rod_force=rod_force(ys, p), coil_current=i_coil, coil_voltage=v_coil, friction_force=slider_friction(ys, p),
        steps=m["steps"], backward_slip=m["backward_slip"], rest_speed=m["rest_speed"], rest_motion=m["rest_motion"],
        staircase=m["staircase"], staircase_departure=m["staircase_departure"],
        staircase_index=m["staircase_index"], staircase_visible=m["staircase_visible"],
        steady_step=m["steady_step"], mean_velocity=m["mean_velocity"],
        status=status, num_steps=sol.stats["num_steps"],
        preload_needed=jnp.maximum(jnp.max(demand), 0.0), compression_peak=jnp.maximum(-jnp.min(demand_low), 0.0),
        position_at=sol.ys[2] if position_at is not None else None,
    )


# One compiled program per call signature (the keyword options are static): called outside jit,
# the solve and everything around it (metrics, electrics, status) run as one program instead of the
# solve and ~170 programs of single operations, one per array shape (inside an outer jit, the same
# trace as before).
_simulate = functools.partial(jax.jit, static_argnames=(
    "n_cycles", "samples_per_cycle", "n_transient", "solver", "rtol", "atol", "atol_velocity", "atol_field",
    "atol_flux", "max_steps", "friction", "adjoint", "track_tension"))(_simulate_traced)


def ode_system(design, n_cycles: int):
    """The model as a plain ODE for another solver (benchmarks/bench_sweep.py runs SciPy's LSODA on it).

    Returns (f, y0, stops): ``f(t, y, t_piece)`` -> dy/dt (arrays; ``t_piece``, any time inside the
    current piece of the drive, picks the piece, so f is smooth from one stop to the next), the
    rest state y0 at ``stops[0]`` (the first rest instant) and ``stops`` (s): the drive's kinks over
    ``n_cycles`` cycles, ending at the last rest instant. Integrate piece by piece between stops;
    the slider position is y[0], and a cycle ends at every stop a whole period after stops[0].
    """
    import numpy as np

    p = coefficients(design)
    period = 1.0 / float(design.drive.frequency)
    t_start = float(rest_phase(design.drive)) * period
    stops = t_start + (np.arange(n_cycles)[:, None] + np.asarray(cycle_phases(design.drive))[None, :]).ravel() * period
    stops = np.append(stops, t_start + n_cycles * period)

    def f(t, y, t_piece):
        return stack_state(rhs(unstack_state(y), command(t, design.drive, t_piece), p))

    return f, stack_state(rest_state(design, p, t_start)), stops
