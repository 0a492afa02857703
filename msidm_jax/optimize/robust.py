"""Optimization under the calibration's posterior: the draws, the robust statistics, the chance form.

A config's ``[posterior]`` names a posterior of the calibrated values (``calibrate.posterior``: a
preset's shipped one, ``"zhao2018"``, or a file ``msidm calibrate`` wrote) and how many of its draws
the report evaluates every design under; ``[robust]`` makes the optimizer itself robust: every
loss evaluation runs the design under a fixed set of ``draws`` of the posterior, as lanes of one
vmapped batch (the design variables shared by every lane), and each term enters the loss through a
statistic over the draws:

- an objective: the ``q``-quantile (``statistic = "quantile"``) or mean + ``k`` standard deviations
  (``"mean_std"``) of its per-draw loss contribution (``problem.objective_term``: log|x| for a
  minimized log term, -log x for a maximized one, the value itself for a linear one). Every
  contribution is lower-is-better, so q > 0.5 and k > 0 are always the adverse side: for a
  maximized speed, q = 0.9 is the speed 90 % of the draws reach or beat;
- a constraint: the chance form P(metric within its bound) >= ``p``, as the metric's quantile at
  1 - p (a ``min`` bound) or p (a ``max`` bound) meeting the bound (one bound per robust constraint);
- the validity limits: each limit's ratio at its ``limits_p`` quantile over the draws.

The quantile is numpy's default ("linear": between the two nearest order statistics), written
with a sort so that its gradient is the interpolation's weights on those two draws (defined
wherever no two draws tie; a subgradient otherwise). A draw whose metric is not finite counts as
the worst one (+inf for a contribution, the far side of a constraint's bound).

Which values vary: the posterior's names, except those the design sets (a design variable, or in
``winding.mode = "geometry"`` the coil resistance, which follows from the wire): a calibrated
value that the design chooses is not uncertain any more. The rest keep their posterior marginal
(the draws' columns of those names; the calibration's correlations with the values the design now
sets are dropped, because they were correlations of the paper's device, not of the new one). The
bristle damping ratio (a pseudo-parameter of the calibration) becomes an absolute bristle damping
at the calibrated device's slider mass: sigma1_k = sigma1_base (r_k / r_opt) sqrt(sigma0_k /
sigma0_opt), so the centre of the posterior reproduces the baseline's value whatever mass a design
has, as the point problem holds sigma1 fixed.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .._validation import ConfigError, choice, number

STATISTICS = ("quantile", "mean_std")
# Each setting's (lo, hi, lo_open, hi_open, integer): checked on construction (``ConfigError``).
ROBUST_RANGES = {
    "draws": (1, 4096, False, False, True), "seed": (0, 2**31, False, False, True),
    "q": (0.0, 1.0, False, False, False), "k": (0.0, 10.0, False, False, False),
    "p": (0.0, 1.0, True, False, False), "limits_p": (0.0, 1.0, True, False, False),
}
POSTERIOR_RANGES = {
    "draws": (1, 100000, False, False, True), "seed": (0, 2**31, False, False, True),
    "level": (0.0, 1.0, True, True, False), "chunk": (1, 4096, False, False, True),
}


@dataclasses.dataclass(frozen=True, eq=False)
class Uncertainty:
    """The ``[posterior]`` table: which posterior, and the draws every design is evaluated under."""

    source: str                  # a preset with a shipped posterior ("zhao2018") or a posterior file
    post: object = None          # the loaded ``calibrate.posterior.Posterior`` (loaded from ``source`` if None)
    draws: int = 200             # the report's evaluation draws (all the posterior's if more)
    seed: int = 0
    level: float = 0.9           # the reported central interval (0.9: 5 % to 95 %)
    chunk: int = 50              # draws per vmapped batch of the evaluation

    def __post_init__(self):
        for key, (lo, hi, lo_open, hi_open, integer) in POSTERIOR_RANGES.items():
            object.__setattr__(self, key, number(None, f"posterior.{key}", getattr(self, key), lo, hi,
                                                 lo_open=lo_open, hi_open=hi_open, integer=integer))
        if self.post is None:
            object.__setattr__(self, "post", load_posterior(self.source))


@dataclasses.dataclass(frozen=True)
class Robust:
    """The ``[robust]`` table: the optimizer's fixed draws and each statistic's default."""

    draws: int = 16              # draws per loss evaluation (lanes of one batch)
    seed: int = 0                # which of the posterior's draws
    statistic: str = "quantile"  # objectives' default
    q: float = 0.9
    k: float = 2.0
    p: float = 0.9               # constraints' chance level
    limits_p: float = 0.9        # the validity limits' chance level

    def __post_init__(self):
        for key, (lo, hi, lo_open, hi_open, integer) in ROBUST_RANGES.items():
            object.__setattr__(self, key, number(None, f"robust.{key}", getattr(self, key), lo, hi,
                                                 lo_open=lo_open, hi_open=hi_open, integer=integer))
        choice(None, "robust.statistic", self.statistic, STATISTICS)


def load_posterior(source: str, base_dir=None):
    """A posterior by preset name (its shipped file) or a path (relative to ``base_dir``, the config's
    folder, when given); ConfigError naming ``posterior.source`` if neither."""
    from ..calibrate.posterior import load, preset_posterior

    if not isinstance(source, str) or not source:
        raise ConfigError(None, "posterior.source", f"{source!r} is not a preset name or a file path", value=source)
    path = Path(source)
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    looks_like_file = path.suffix == ".json" or "/" in source or path.exists()
    try:
        return load(path) if looks_like_file else preset_posterior(source)
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(None, "posterior.source", str(exc), value=source) from None


# ------------------------------------------------------------------------------------ draws

def drawn_names(post, design, variables=()):
    """The posterior's names that the draws vary for a design: all but the design variables and, in
    winding.mode 'geometry', the derived coil resistance (the bristle damping ratio is left out when
    the bristle damping itself is a variable)."""
    from .._params import DERIVED
    from ..calibrate.problem import BRISTLE_DAMPING_RATIO

    fixed = set(variables)
    if design.winding.mode == "geometry":
        fixed |= set(DERIVED)
    if "friction.bristle_damping" in fixed:
        fixed.add(BRISTLE_DAMPING_RATIO)
    return tuple(n for n in post.names if n not in fixed)


def draw_values(post, design, variables=(), n=None, seed=0):
    """(names, values (S, m)): the parameter values each draw sets (``drawn_names``; the damping
    ratio converted to friction.bristle_damping at the calibrated slider mass, see the module's
    docstring), for ``n`` of the posterior's draws (seeded; all of them if n is None or >= S; with importance
    weights, ``n`` or S draws resampled in proportion to them: ``Posterior.predictive``)."""
    from .._params import get_param
    from ..calibrate.problem import BRISTLE_DAMPING_RATIO

    sub = post.predictive(None if n is None else int(n), int(seed))  # importance weights: resampled
    names = drawn_names(post, design, variables)
    col = {name: j for j, name in enumerate(post.names)}
    out_names, cols = [], []
    for name in names:
        x = np.asarray(sub.draws[:, col[name]], float)
        if name == BRISTLE_DAMPING_RATIO:
            factor = x / float(post.optimum[col[name]])
            stiff = "friction.bristle_stiffness"
            if stiff in names:
                factor = factor * np.sqrt(sub.draws[:, col[stiff]] / float(post.optimum[col[stiff]]))
            name, x = "friction.bristle_damping", float(get_param(design, "friction.bristle_damping")) * factor
        out_names.append(name)
        cols.append(x)
    values = np.stack(cols, axis=1) if cols else np.zeros((sub.n_draws, 0))
    return tuple(out_names), values


def with_draw(design, names, values):
    """``design`` with the drawn ``names`` set to ``values`` (one draw; traced values allowed)."""
    from .._params import set_params

    if not names:
        return design
    return set_params(design, **{n: values[j] for j, n in enumerate(names)})


# ------------------------------------------------------------------------------------ statistics

def quantile(x, q: float):
    """numpy's default (linear) quantile of a 1-d array along its only axis, differentiable: sorted,
    then interpolated between the two order statistics around q (n - 1); position and weight are
    static (q and the length are Python numbers), so an infinite order statistic with weight zero
    does not turn the result into NaN."""
    x = jnp.asarray(x)
    n = x.shape[0]
    pos = float(q) * (n - 1)
    i = min(int(math.floor(pos)), n - 1)
    t = pos - i
    xs = jnp.sort(x)
    if t <= 0.0 or i + 1 >= n:
        return xs[i]
    return xs[i] + t * (xs[i + 1] - xs[i])


def mean_std(x, k: float):
    """mean + k x (population) standard deviation; the gradient of the deviation is zero where every
    draw is equal (not NaN)."""
    x = jnp.asarray(x)
    m = jnp.mean(x)
    var = jnp.mean((x - m) ** 2)
    pos = var > 0
    sd = jnp.where(pos, jnp.sqrt(jnp.where(pos, var, 1.0)), 0.0)
    return m + k * sd


def adverse(x, sign: float):
    """``x`` with every non-finite entry replaced by ``sign`` x inf (the worst side)."""
    return jnp.where(jnp.isfinite(x), x, sign * jnp.inf)


def objective_statistic(term, contributions):
    """The robust loss contribution of an objective term: its statistic over the per-draw
    contributions (lower is better; a failed draw is the worst)."""
    c = adverse(contributions, 1.0)
    if term.statistic == "mean_std":
        return mean_std(c, term.k)
    return quantile(c, term.q)


def chance_value(term, values):
    """A robust constraint's value: the metric's quantile at 1 - p (``min`` bound) or p (``max``): the
    bound is met by that value exactly when at least a fraction p of the draws meet it (up to the
    interpolation between two draws)."""
    if term.minimum is not None:
        return quantile(adverse(values, -1.0), 1.0 - term.p)
    return quantile(adverse(values, 1.0), term.p)


def summarize(values, level: float = 0.9):
    """{median, lo, hi, finite} of a metric's per-draw values (numpy, non-finite left out; lo and hi
    the central ``level`` interval)."""
    v = np.asarray(values, float)
    ok = v[np.isfinite(v)]
    a = (1 - level) / 2
    if ok.size == 0:
        return {"median": math.nan, "lo": math.nan, "hi": math.nan, "finite": 0, "n": int(v.size)}
    lo, med, hi = np.quantile(ok, [a, 0.5, 1 - a])
    return {"median": float(med), "lo": float(lo), "hi": float(hi), "finite": int(ok.size), "n": int(v.size)}
