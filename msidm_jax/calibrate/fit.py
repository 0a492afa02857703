"""Least-squares calibration (optimistix Levenberg-Marquardt, multi-start) and identifiability.

``fit`` runs Levenberg-Marquardt from several starts (the base design's values and random
points of the box) on ``problem.residuals``, whose Jacobian comes from forward-mode
differentiation through the batch engine, and keeps the best. ``identifiability`` reports, at
the optimum, the singular values of the data residuals' Jacobian with respect to the log of each
parameter (directions with small singular values fit equally well: the data do not pin them),
and the profile of the objective along each parameter over its range, the others held at the
optimum (docs/calibration.md).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .problem import Problem, current_values, data_residuals, from_values, residuals, stick_margin, to_values

__all__ = ["FitResult", "NoiseFloorLevenbergMarquardt", "MAX_REJECTIONS", "fit", "result_at", "identifiability", "engine_run", "frequency_scan", "current_scan",
           "max_working_frequency", "staircase_frequency", "SPEED_COLLAPSE"]


# Consecutive rejected Levenberg-Marquardt steps that mean the noise floor (docs/calibration.md, "Stopping").
MAX_REJECTIONS = 6


class NoiseFloorLevenbergMarquardt(optx.LevenbergMarquardt):
    """optimistix's Levenberg-Marquardt that also stops at the residuals' noise floor.

    The engine's steps are piecewise smooth in the parameters: a stick or slip event that moves
    by one integrator step moves a residual by a few nanometres (0.05 sigma of a 1 % step), so
    near the optimum the cost jitters by ~0.005 for parameter changes of 1e-6. There the Cauchy
    test (every residual's change below atol + rtol |r|) can only pass once the trust region has
    shrunk to nothing: on a 2-parameter step table the cost reached its floor in 5 steps and the
    solver ran 34 more, rejected one after another. This solver stops, successfully, after
    ``max_rejections`` proposed steps in a row failed to lower the cost: the trust region has then
    shrunk 4^6 = 4096-fold, which a smooth cost does not need away from its optimum.
    """

    max_rejections: int = eqx.field(static=True)

    def __init__(self, rtol: float, atol: float, max_rejections: int = MAX_REJECTIONS):
        super().__init__(rtol=rtol, atol=atol)
        self.max_rejections = int(max_rejections)

    def terminate(self, fn, y, args, options, state, tags):
        done, result = super().terminate(fn, y, args, options, state, tags)
        return done | (state.num_steps_since_acceptance >= self.max_rejections), result


@dataclasses.dataclass(frozen=True)
class FitResult:
    problem: Problem
    values: np.ndarray          # (n,) fitted parameter values
    cost: float                 # 0.5 |residuals|^2 at the optimum (data + prior)
    data_cost: float            # 0.5 |data residuals|^2
    residuals: np.ndarray       # data residuals at the optimum
    starts: list                # per start: dict(values0, values, u, cost, steps, converged)
    seconds: float

    @property
    def design(self):
        from .problem import design_of

        return design_of(self.problem, jnp.asarray(self.values))


def fit(problem: Problem, *, starts: int = 4, seed: int = 0, max_steps: int = 60, rtol: float = 1e-5,
        atol: float = 1e-5, log=None, on_start=None) -> FitResult:
    """Multi-start Levenberg-Marquardt: the first start is the middle of every range (log scale),
    or the base design's values where ``problem.start_from_base``; the others random points of
    the box (seeded). ``on_start(k, starts_so_far)`` is called after each start."""
    log = log or (lambda *a: None)
    solver = NoiseFloorLevenbergMarquardt(rtol=rtol, atol=atol)

    def solve(u0):
        sol = optx.least_squares(residuals, solver, u0, args=problem, max_steps=max_steps, throw=False)
        return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]

    solve = jax.jit(solve)
    res_fn = jax.jit(lambda u: residuals(u, problem))
    rng = np.random.default_rng(seed)
    n = len(problem.parameters)
    first = from_values(problem, current_values(problem)) if problem.start_from_base else np.zeros(n)
    u0s = [first] + [rng.uniform(-2.5, 2.5, n) for _ in range(starts - 1)]
    out = []
    t0 = time.perf_counter()
    for k, u0 in enumerate(u0s):
        t1 = time.perf_counter()
        u, converged, steps = solve(jnp.asarray(u0))
        r = np.asarray(res_fn(u))
        cost = 0.5 * float(np.sum(r ** 2))
        out.append(dict(values0=np.asarray(to_values(problem, jnp.asarray(u0))), values=np.asarray(to_values(problem, u)),
                        u=np.asarray(u), cost=cost if np.isfinite(cost) else np.inf, steps=int(steps), converged=bool(converged)))
        log(f"  start {k + 1}/{len(u0s)}: cost {cost:.4g} after {int(steps)} Levenberg-Marquardt steps "
            f"({time.perf_counter() - t1:.0f} s)")
        if on_start is not None:  # e.g. save each finished start: a long fit that is stopped keeps them
            on_start(k, out)
    best = min(out, key=lambda s: s["cost"])
    data = np.asarray(res_fn(jnp.asarray(best["u"])))[:-n]  # the residuals end with the prior's n
    return FitResult(problem=problem, values=best["values"], cost=best["cost"], data_cost=0.5 * float(np.sum(data ** 2)),
                     residuals=data, starts=out, seconds=time.perf_counter() - t0)


def result_at(problem: Problem, values=None) -> FitResult:
    """The ``FitResult`` of a problem at given parameter values (default its current values) without
    fitting: for ``identifiability`` and its plot at a design that is already calibrated. ``cost``
    and ``data_cost`` are both 0.5 |data residuals|^2 (the prior is not evaluated); no starts."""
    values = current_values(problem) if values is None else np.asarray(values, dtype=float)
    res, _ = jax.jit(lambda v: data_residuals(problem, v))(jnp.asarray(values))
    res = np.asarray(res)
    cost = 0.5 * float(np.sum(res ** 2))
    return FitResult(problem=problem, values=values, cost=cost, data_cost=cost, residuals=res, starts=[], seconds=0.0)


def identifiability(result: FitResult, *, n_profile: int = 9) -> dict:
    """Singular values of d(data residuals)/d(log parameters) at the optimum, and profiles.

    Returns dict(singular_values (n,), directions (n, n): the right singular vectors (rows, unit
    length, in log-parameter space; zero singular values past the number of residuals), jacobian (m, n), profile_values (n, n_profile),
    profile_cost (n, n_profile): 0.5 |data residuals|^2 with parameter j at each value of its
    range and the others at the optimum).
    """
    problem = result.problem
    logv = jnp.log(jnp.asarray(result.values))

    def data_of_log(lv):
        return data_residuals(problem, jnp.exp(lv))[0]

    jac = np.asarray(jax.jit(jax.jacfwd(data_of_log))(logv))
    # every direction of parameter space: with fewer residuals than parameters, the directions
    # past the m-th have singular value 0 (the data do not see them at all)
    _, sv, vt = np.linalg.svd(jac, full_matrices=True)
    n = len(problem.parameters)
    sv = np.r_[sv, np.zeros(n - sv.size)]
    # each parameter's range, log spaced, with the optimum itself among the points
    grid = np.stack([np.sort(np.r_[np.geomspace(p.lo, p.hi, n_profile), v])
                     for p, v in zip(problem.parameters, np.asarray(result.values))])  # (n, n_profile + 1)
    n_profile = grid.shape[1]
    # every profile point is one variant set: batch them all through the engine at once
    values = np.repeat(np.asarray(result.values)[None, None, :], n, 0).repeat(n_profile, 1)
    for j in range(n):
        values[j, :, j] = grid[j]
    flat = jnp.asarray(values.reshape(-1, n))
    # one variant after another (lax.map), not vmapped: a vmapped engine runs every variant until the
    # slowest profile point finishes (reproduce --quick: 41.8 s vmapped, 10.8 s mapped), and each
    # point is then the very run the fit evaluates (the vmapped engine differs from it by ~0.1 nm)
    costs = jax.jit(lambda vs: jax.lax.map(lambda v: 0.5 * jnp.sum(data_residuals(problem, v)[0] ** 2), vs))(flat)
    return dict(singular_values=sv, directions=vt, jacobian=jac, profile_values=grid,
                profile_cost=np.asarray(costs).reshape(n, n_profile))


@functools.partial(jax.jit, static_argnums=(1, 2))
def engine_run(design, n_cycles, n_transient):
    """The batch engine (``simulate_batch``, sharp friction) on a batch of designs, compiled once per
    design structure and shape (scans of the same size share it)."""
    from .._engine import simulate_batch

    return simulate_batch(design, n_cycles, n_transient=n_transient, smooth=False)


def frequency_scan(design, frequencies, *, current=None, n_cycles: int = 8, n_transient: int = 3):
    """Steps, speeds, result codes and stick-slip margins of a design over drive frequencies (engine)."""
    from .._engine import broadcast_design
    from .._params import set_params

    f = np.asarray(frequencies, dtype=float)
    d = broadcast_design(design, len(f))
    upd = {"drive.frequency": f}
    if current is not None:
        upd["drive.current_max"] = np.full(len(f), float(current))
    d = set_params(d, **upd)
    r = engine_run(d, n_cycles, n_transient)
    return dict(frequency=f, step=np.asarray(r.steady_step), speed=np.asarray(r.mean_velocity),
                status=np.asarray(r.status), margin=np.asarray(stick_margin(r.steps, r.rest_motion, n_transient)),
                preload_needed=np.asarray(r.preload_needed), staircase_index=np.asarray(r.staircase_index),
                staircase_departure=np.asarray(r.staircase_departure),
                staircase_visible=np.asarray(r.staircase_visible))


def current_scan(design, currents, *, frequency=None, n_cycles: int = 8, n_transient: int = 3):
    """Steps, speeds and result codes of a design over peak currents (engine), at ``frequency`` (Hz;
    None: the design's own)."""
    from .._engine import broadcast_design
    from .._params import set_params

    i = np.asarray(currents, dtype=float)
    upd = {"drive.current_max": i}
    if frequency is not None:
        upd["drive.frequency"] = np.full(len(i), float(frequency))
    r = engine_run(set_params(broadcast_design(design, len(i)), **upd), n_cycles, n_transient)
    return dict(current=i, step=np.asarray(r.steady_step), speed=np.asarray(r.mean_velocity),
                status=np.asarray(r.status))


def _first_lost(lost):
    """Index of the first scanned frequency where the criterion is lost, None if none is (both
    frequency criteria then return the last frequency, a lower bound; NaN when it is the first)."""
    lost = np.asarray(lost, bool)
    return int(np.argmax(lost)) if np.any(lost) else None


def max_working_frequency(scan) -> float:
    """The frequency where stick-slip is lost (Hz): where the stick margin crosses 0, interpolated
    in log f between the last scanned frequency with stick-slip (every lower one has it too) and
    the first without; that first frequency's neighbour where no margin is finite; the last
    scanned frequency if none loses it (then it is a lower bound); NaN if the first already does."""
    from .._metrics import FAILED, NO_STICK_SLIP

    f = np.asarray(scan["frequency"], dtype=float)
    lost = (scan["status"] == NO_STICK_SLIP) | np.isin(scan["status"], FAILED)
    first = _first_lost(lost)
    if first is None or first == 0:
        return float(f[-1]) if first is None else float("nan")
    fa, fb = f[first - 1], f[first]
    margin = scan.get("margin")
    if margin is not None:
        ma, mb = float(margin[first - 1]), float(margin[first])
        if np.isfinite(ma) and np.isfinite(mb) and ma <= 0.0 < mb:
            return float(fa * (fb / fa) ** (-ma / (mb - ma)))
    return float(fa)


# The speed has collapsed where it falls below this fraction of the fastest speed at any lower
# scanned frequency (docs/model.md, "The staircase index").
SPEED_COLLAPSE = 0.1


def staircase_frequency(scan, threshold=None) -> float:
    """The maximum working frequency by the paper's criterion (Fig. 7b: "the motion trajectory
    became a straight line"), Hz: the first scanned frequency where the staircase disappears (its
    index below ``threshold``, default ``_metrics.STAIRCASE_CLEAR``, or its departure from the line
    below the sensor resolution, ``staircase_visible`` false), the speed collapses (below
    SPEED_COLLAPSE x the fastest at a lower frequency) or the run fails; interpolated in log f on the
    index's crossing of the threshold when that is what ends it, else that frequency's lower
    neighbour; the last scanned frequency if none does (a lower bound); NaN if the first already does.
    The old criterion (``max_working_frequency``, the ring-down at the rest instant) is kept beside it."""
    from .._metrics import FAILED, STAIRCASE_CLEAR

    x = STAIRCASE_CLEAR if threshold is None else float(threshold)
    f = np.asarray(scan["frequency"], dtype=float)
    index = np.asarray(scan["staircase_index"], dtype=float)
    speed = np.abs(np.asarray(scan["speed"], dtype=float))
    fastest = np.maximum.accumulate(np.where(np.isfinite(speed), speed, 0.0))
    collapsed = np.r_[False, speed[1:] < SPEED_COLLAPSE * fastest[:-1]]
    flat = ~(index >= x)  # NaN (no step) counts as no staircase
    gone = flat | ~np.asarray(scan["staircase_visible"], bool) | collapsed | np.isin(scan["status"], FAILED)
    first = _first_lost(gone)
    if first is None or first == 0:
        return float(f[-1]) if first is None else float("nan")
    fa, fb = f[first - 1], f[first]
    ia, ib = index[first - 1], index[first]
    if flat[first] and np.isfinite(ib) and ia > ib:
        return float(fa * (fb / fa) ** ((ia - x) / (ia - ib)))
    return float(fa)
