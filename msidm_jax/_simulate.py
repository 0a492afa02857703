"""Simulate one IDM design for N drive cycles with diffrax, and its per-cycle metrics."""

from __future__ import annotations

from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ._drive import current, kink_times
from ._friction import friction_force
from ._mechanics import internal_force, rest_state, vector_field

SOLVERS = {
    "tsit5": diffrax.Tsit5,     # explicit adaptive (default)
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,  # stiff (implicit)
}

STATUS_MESSAGES = {0: "ok", 1: "failed: solver did not finish (max_steps, dt_min or internal error)",
                   2: "failed: non-finite state"}


class Simulation(eqx.Module):
    """Result of ``simulate``. Arrays are SI; a leading batch axis appears under vmap."""

    t: Any                 # (n_save,) s
    current: Any           # (n_save,) A
    slider_position: Any   # (n_save,) m, absolute
    slider_velocity: Any   # (n_save,) m/s
    counter_position: Any  # (n_save,) m, absolute (from its rest position at zero current)
    counter_velocity: Any  # (n_save,) m/s
    bristle: Any           # (n_save,) m, LuGre z
    rod_force: Any         # (n_save,) N, rod assembly on counter mass
    friction_force: Any    # (n_save,) N, pipe on slider, against motion
    steps: Any             # (n_cycles,) m, net slider step of each cycle
    backward_slip: Any     # (n_cycles,) m, backward travel of the slider within each cycle
    steady_step: Any       # () m, mean step over the cycles after the transient
    mean_velocity: Any     # () m/s, mean slider velocity over those cycles
    status: Any            # () int, 0 ok (STATUS_MESSAGES)
    num_steps: Any         # () int, accepted + rejected solver steps


def phase_grid(drive, samples_per_cycle: int):
    """Save phases within one cycle, starting at 0. A saw-tooth gets 1/4 of them in its fall."""
    n = samples_per_cycle
    if n == 1:
        return jnp.zeros((1,))
    if drive.waveform != "sawtooth":
        return jnp.arange(n) / n
    n_fall = max(n // 4, 1)
    n_rise = n - n_fall
    r = drive.rise_fraction
    return jnp.concatenate([jnp.arange(n_rise) / n_rise * r, r + jnp.arange(n_fall) / n_fall * (1.0 - r)])


def save_times(drive, n_cycles: int, samples_per_cycle: int):
    """Save times: samples_per_cycle per cycle (the first at the cycle start) and the final time."""
    phases = phase_grid(drive, samples_per_cycle)
    cycles = jnp.arange(n_cycles)[:, None]
    ts = ((cycles + phases[None, :]) / drive.frequency).ravel()
    return jnp.append(ts, n_cycles / drive.frequency)


def simulate(
    design,
    n_cycles: int = 10,
    *,
    samples_per_cycle: int = 200,
    n_transient: int = 1,
    solver: str = "tsit5",
    rtol: float = 1e-8,
    atol: float = 1e-12,
    max_steps: int = 2**20,
    friction: bool = True,
    adjoint: diffrax.AbstractAdjoint | None = None,
) -> Simulation:
    """Integrate one design over ``n_cycles`` drive periods from rest.

    jit-, vmap- and grad-compatible in ``design`` (the keyword options are static). Failed
    solves are reported in ``status`` (never raised), so a batch keeps its good lanes. The
    atol is in SI units of every state (m, m/s); the default 1 pm suits micrometre steps.
    """
    if n_cycles <= n_transient:
        raise ValueError(f"n_cycles = {n_cycles} must exceed n_transient = {n_transient}")
    if solver not in SOLVERS:
        raise ValueError(f"solver = {solver!r} is not one of {', '.join(SOLVERS)}")
    drive = design.drive
    t_end = n_cycles / drive.frequency
    ts = save_times(drive, n_cycles, samples_per_cycle)
    jumps = kink_times(drive, n_cycles)  # empty for a sine, which diffrax's jump_ts does not accept
    controller = diffrax.ClipStepSizeController(
        diffrax.PIDController(rtol=rtol, atol=atol), jump_ts=jumps if jumps.shape[0] else None)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        SOLVERS[solver](),
        t0=0.0,
        t1=t_end,
        dt0=None,
        y0=rest_state(design),
        args=(design, friction),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller,
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        throw=False,
    )
    ys = sol.ys  # (n_save, 6)
    x = ys[:, 0]
    finite = jnp.all(jnp.isfinite(ys))
    status = jnp.where(sol.result == diffrax.RESULTS.successful, jnp.where(finite, 0, 2), 1)

    boundary = jnp.arange(n_cycles + 1) * samples_per_cycle
    steps = jnp.diff(x[boundary])
    backward = jnp.diff(ys[boundary, 5])
    steady = jnp.mean(steps[n_transient:])
    f_int = jax.vmap(internal_force, in_axes=(0, 0, None))(ts, ys, design)
    f_mu = friction_force(ys[:, 1], ys[:, 4], design) if friction else jnp.zeros_like(x)
    return Simulation(
        t=ts, current=current(ts, drive),
        slider_position=x, slider_velocity=ys[:, 1],
        counter_position=ys[:, 2], counter_velocity=ys[:, 3], bristle=ys[:, 4],
        rod_force=f_int, friction_force=f_mu,
        steps=steps, backward_slip=backward,
        steady_step=steady, mean_velocity=steady * drive.frequency,
        status=status, num_steps=sol.stats["num_steps"],
    )
