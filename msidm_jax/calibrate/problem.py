"""What a calibration fits, to what, and its residuals (computed with the batch engine).

A calibration has *parameters* (the design values it may change, each inside a physical range
with its source, docs/sources.md) and *targets*: measured steps at a peak current and drive
frequency, conditions on stick-slip (clear stick-slip at some frequencies, its loss at another),
or a displacement trajectory. ``residuals`` maps the fitted parameters, in unconstrained
coordinates u (each parameter is lo (hi / lo)^sigmoid(u) inside its range), to a residual vector
whose sum of squares the least-squares fit minimizes (docs/calibration.md).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._engine import broadcast_design, simulate_batch
from .._friction import critical_damping
from .._params import get_param, set_params

__all__ = ["FitParameter", "StepTarget", "StickSlip", "TrajectoryTarget", "Targets", "Problem", "PARAMETERS", "PAPER_TARGETS",
           "BRISTLE_DAMPING_RATIO", "to_values", "from_values", "design_of", "with_fitted", "stick_margin",
           "condition_residuals"]

# A pseudo-parameter: the bristle damping sigma1 as a fraction of critical damping 2 sqrt(sigma0 M).
BRISTLE_DAMPING_RATIO = "friction.bristle_damping_ratio"


@dataclasses.dataclass(frozen=True)
class FitParameter:
    """A fitted design value, inside [lo, hi] (log scale), with the source of that range."""

    name: str
    lo: float
    hi: float
    unit: str
    source: str

    def __post_init__(self):
        if not (0 < self.lo < self.hi) or not all(map(math.isfinite, (self.lo, self.hi))):
            raise ValueError(f"fit parameter {self.name}: range [{self.lo:g}, {self.hi:g}] must satisfy 0 < lo < hi")


# The values the paper does not give (docs/model.md, "Calibration"), each inside a physical range.
PARAMETERS = {p.name: p for p in (
    FitParameter("coil.return_permeability", 1.0, 1000.0, "1",
                 "effective relative permeability of the pipe return path with its air gaps: at most the steel's "
                 "(mild steel mu_r ~100-2000, docs/sources.md section 9), at least air's"),
    FitParameter("mechanics.prestress_stiffness", 1e5, 1e8, "N/m",
                 "disc-spring stacks, single discs ~1e6-1e8 N/m, softer in series (docs/sources.md section 8)"),
    FitParameter("mechanics.rod_damping", 40.0, 2000.0, "N*s/m",
                 "Terfenol-D Q_m ~3-20 (damping ratio 0.025-0.17) widened to 0.01-0.5 of the rod mode "
                 "(docs/sources.md section 1)"),
    FitParameter("friction.bristle_stiffness", 1e5, 1e8, "N/m",
                 "LuGre bristle stiffness for metal contacts ~1e5-1e8 N/m (Canudas de Wit 1995; "
                 "docs/sources.md section 6; paper reading notes, point 8)"),
    FitParameter(BRISTLE_DAMPING_RATIO, 0.05, 2.0, "1",
                 "sigma1 / (2 sqrt(sigma0 M)): 0.5 in Canudas de Wit 1995 Table 1, 1 the usual critical choice "
                 "(docs/sources.md section 6)"),
    FitParameter("amplifier.bandwidth", 200.0, 2e4, "Hz",
                 "current-loop bandwidth set by the AE-7224's compensation for the coil (manual: "
                 "Rc = 20000 pi L BW; docs/sources.md section 3)"),
    FitParameter("amplifier.voltage_limit", 20.0, 300.0, "V",
                 "output voltage of a ~1 kW linear amplifier, of order +-150 V (docs/sources.md section 3, "
                 "low confidence: the data sheet was not found)"),
    FitParameter("coil.resistance", 1.0, 20.0, "ohm",
                 "880 turns of 0.3-1 mm copper on a 10-25 mm mean turn (docs/sources.md section 4)"),
)}


@dataclasses.dataclass(frozen=True)
class StepTarget:
    """A measured steady step (m) at a peak current (A) and frequency (Hz), with its 1-sigma."""

    current: float
    frequency: float
    step: float
    sigma: float
    label: str = ""


@dataclasses.dataclass(frozen=True)
class StickSlip:
    """A condition on stick-slip at a peak current and frequency.

    ``lost=False``: clear stick-slip (every steady cycle ends at rest, margin below -0.5);
    ``lost=True``: the threshold of its loss (margin 0, within ``tolerance``). The margin is
    ``stick_margin``: log10 of the slider's largest travel over a cycle's closing window in units
    of the at-rest allowance (0.01 of the step), 0 where stick-slip is lost (``_metrics``).
    """

    current: float
    frequency: float
    lost: bool
    tolerance: float = 0.25
    label: str = ""


@dataclasses.dataclass(frozen=True)
class TrajectoryTarget:
    """A measured slider displacement (m) at times (s) from a cycle's rest instant, one drive."""

    current: float
    frequency: float
    time: tuple
    displacement: tuple
    sigma: float
    n_cycles: int


@dataclasses.dataclass(frozen=True)
class Targets:
    steps: tuple = ()
    stick_slip: tuple = ()
    trajectory: TrajectoryTarget | None = None
    name: str = ""

    def conditions(self):
        """(current, frequency) of every simulation the residuals need, in order."""
        return [(t.current, t.frequency) for t in self.steps] + [(t.current, t.frequency) for t in self.stick_slip]


# The paper's reported results (section 5): 0.78 um at 0.4 A and 12.7 um at 4 A at 10 Hz, whose
# model error the paper gives as 52 nm; clear steps at 20 Hz; stick-slip lost at 120 Hz, the
# maximum working frequency (4 A assumed for the frequency tests: the text gives no current).
# "Clear steps" below 120 Hz: stick-slip holds at 20, 50 and 80 Hz.
PAPER_TARGETS = Targets(
    steps=(StepTarget(0.4, 10.0, 0.78e-6, 52e-9, "paper Fig. 6a: minimum step"),
           StepTarget(4.0, 10.0, 12.7e-6, 52e-9, "paper Fig. 6b: maximum step")),
    stick_slip=(StickSlip(4.0, 20.0, False, label="paper Fig. 7a: clear steps at 20 Hz"),
                StickSlip(4.0, 50.0, False, label="working range 10-120 Hz"),
                StickSlip(4.0, 80.0, False, label="working range 10-120 Hz"),
                StickSlip(4.0, 120.0, True, label="paper Fig. 7b: 120 Hz, the maximum working frequency")),
    name="zhao2018")


@dataclasses.dataclass(frozen=True)
class Problem:
    """A calibration: the base design, the fitted parameters, the targets and the fit options."""

    base: Any                      # Design
    parameters: tuple              # of FitParameter
    targets: Targets
    n_cycles: int = 8
    n_transient: int = 3
    prior_weight: float = 0.05     # weak pull of u to the middle of each range (log scale)
    start_from_base: bool = False  # first start at the base design's values (else the middle of each range)

    def __post_init__(self):
        names = [p.name for p in self.parameters]
        if len(set(names)) != len(names):
            raise ValueError(f"a parameter is fitted twice: {names}")
        if not self.targets.steps and not self.targets.stick_slip and self.targets.trajectory is None:
            raise ValueError("a calibration needs at least one target")
        if self.n_cycles <= self.n_transient:
            raise ValueError(f"n_cycles = {self.n_cycles} must exceed n_transient = {self.n_transient}")

    @property
    def names(self):
        return tuple(p.name for p in self.parameters)


def _bounds(problem):
    lo = np.array([p.lo for p in problem.parameters])
    hi = np.array([p.hi for p in problem.parameters])
    return np.log(lo), np.log(hi)


def to_values(problem: Problem, u):
    """Parameter values of unconstrained coordinates u (n,): lo (hi / lo)^sigmoid(u)."""
    a, b = _bounds(problem)
    return jnp.exp(a + jax.nn.sigmoid(u) * (b - a))


def from_values(problem: Problem, values):
    """Unconstrained coordinates of parameter values (clipped just inside their ranges)."""
    a, b = _bounds(problem)
    s = np.clip((np.log(np.asarray(values, dtype=float)) - a) / (b - a), 1e-6, 1 - 1e-6)
    return np.log(s / (1 - s))


def current_values(problem: Problem, design=None):
    """The fitted parameters' values in a design (default the problem's base)."""
    d = problem.base if design is None else design
    out = []
    for p in problem.parameters:
        if p.name == BRISTLE_DAMPING_RATIO:
            out.append(float(get_param(d, "friction.bristle_damping")) / float(critical_damping(d)))
        else:
            out.append(float(get_param(d, p.name)))
    return np.array(out)


def with_fitted(design, names, values):
    """``design`` with the fitted parameters ``names`` set to ``values`` (leaves may be batched);
    the damping-ratio pseudo-parameter sets friction.bristle_damping after the others."""
    updates = {}
    ratio = None
    for name, v in zip(names, values):
        if name == BRISTLE_DAMPING_RATIO:
            ratio = v
        else:
            updates[name] = v
    d = set_params(design, **updates)
    if ratio is not None:
        d = set_params(d, **{"friction.bristle_damping": ratio * critical_damping(d)})
    return d


def design_of(problem: Problem, values):
    """The base design with the fitted parameters set (values as from ``to_values``; leaves may be batched)."""
    return with_fitted(problem.base, problem.names, values)


def condition_designs(problem: Problem, values):
    """One design per target condition (leaves of shape (n_conditions,))."""
    conds = problem.targets.conditions()
    d = broadcast_design(design_of(problem, values), len(conds))
    return set_params(d, **{"drive.current_max": jnp.array([c for c, _ in conds]),
                            "drive.frequency": jnp.array([f for _, f in conds])})


def stick_margin(steps, rest_motion, n_transient):
    """log10 of the largest closing-window travel over the at-rest allowance, per lane (0: the
    threshold of stick-slip's loss; ``_metrics.cycle_metrics``)."""
    from .._metrics import REST_FLOOR, REST_FRACTION

    s, m = steps[..., n_transient:], rest_motion[..., n_transient:]
    ratio = m / jnp.maximum(REST_FRACTION * jnp.abs(s), REST_FLOOR)
    return jnp.log10(jnp.max(ratio, axis=-1) + 1e-6)


def simulate_conditions(problem: Problem, values):
    """The engine's results at every target condition."""
    return simulate_batch(condition_designs(problem, values), problem.n_cycles, n_transient=problem.n_transient,
                          smooth=False, lanes=len(problem.targets.conditions()))


def trajectory_residuals(problem: Problem, values):
    """(x_model(t) - x_model(0) - x_measured(t)) / sigma at the trajectory's times (adaptive solver)."""
    import diffrax

    from .._simulate import simulate

    t = problem.targets.trajectory
    d = set_params(design_of(problem, values), **{"drive.current_max": t.current, "drive.frequency": t.frequency})
    sim = simulate(d, t.n_cycles, samples_per_cycle=1, n_transient=1, position_at=jnp.asarray(t.time),
                   adjoint=diffrax.ForwardMode(), track_tension=False)
    x = sim.position_at - sim.position_at[0]
    return (x - jnp.asarray(t.displacement)) / t.sigma


def data_residuals(problem: Problem, values):
    """(residuals of the targets, the engine's results): steps (s - s_meas) / sigma, stick-slip
    conditions on ``stick_margin`` (a hinge below -0.5 where it must hold, margin / tolerance at
    its loss), a trajectory's displacements."""
    if problem.targets.trajectory is not None and not problem.targets.conditions():
        return trajectory_residuals(problem, values), None
    r = simulate_conditions(problem, values)
    parts = []
    if problem.targets.trajectory is not None:
        parts.append(trajectory_residuals(problem, values))
    return jnp.concatenate(parts + [condition_residuals(problem, r)]), r


def condition_residuals(problem: Problem, r):
    """The step and stick-slip residuals of the engine's results ``r`` at the target conditions
    (lanes in ``Targets.conditions`` order; leading batch axes allowed: ``r.steady_step`` (..., C))."""
    n_steps = len(problem.targets.steps)
    parts = []
    if n_steps:
        meas = jnp.array([t.step for t in problem.targets.steps])
        sigma = jnp.array([t.sigma for t in problem.targets.steps])
        parts.append((r.steady_step[..., :n_steps] - meas) / sigma)
    if problem.targets.stick_slip:
        m = stick_margin(r.steps[..., n_steps:, :], r.rest_motion[..., n_steps:, :], problem.n_transient)
        tol = jnp.array([t.tolerance for t in problem.targets.stick_slip])
        lost = jnp.array([t.lost for t in problem.targets.stick_slip])
        parts.append(jnp.where(lost, m / tol, jax.nn.relu(m + 0.5) / tol))
    return jnp.concatenate(parts, axis=-1)


def residuals(u, problem: Problem):
    """The least-squares residuals: the targets' and the weak prior's."""
    res, _ = data_residuals(problem, to_values(problem, u))
    return jnp.concatenate([res, problem.prior_weight * u])
