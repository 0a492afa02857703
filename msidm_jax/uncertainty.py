"""Posterior predictive uncertainty: a design simulated under every draw of a calibration's
posterior, as lanes of the batch engine, and the draws' quantiles.

A posterior (``calibrate.posterior.Posterior``: draws of the fitted values, e.g. the shipped
``preset_posterior("zhao2018")`` or the ``posterior.json`` that ``msidm calibrate`` writes)
turns every predicted number into a distribution: the design with its fitted values set to draw
s, everything else the design's. ``predict(design, post, conditions=...)`` runs lane
c * S + s = draw s under condition c (a dict of dotted names -> (C,) values, such as
``drive.current_max`` and ``drive.frequency``) in one compiled ``simulate_batch`` and returns a
``Prediction``: the per-draw metrics, (S, C) each, and ``band``: the 5, 25, 50, 75 and 95 %
quantiles over the draws that have a result (status not failed), i.e. the median, the 50 % band
[25 %, 75 %] and the 90 % band [5 %, 95 %]; ``fractions``: the share of the draws in each result
status (failed, not steady, no stick-slip). ``draw_lanes`` builds such lanes for any batch of
designs (the sweep's variants). docs/calibration.md, "What the bands mean".
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np

from ._metrics import FAILED, NO_STICK_SLIP, NOT_STEADY

__all__ = ["QUANTILES", "METRICS", "Prediction", "band", "summary", "draw_lanes", "predict", "resolve_posterior",
           "format_band"]

# The quantiles of a band: the median, the 50 % band [q25, q75] and the 90 % band [q05, q95].
QUANTILES = {"q05": 0.05, "q25": 0.25, "median": 0.5, "q75": 0.75, "q95": 0.95}
# Per-draw metrics of a prediction (the engine's ``BatchResult`` fields, and the stick margin of
# calibrate.problem.stick_margin: below 0 the slider rests at the end of every cycle).
METRICS = ("steady_step", "mean_velocity", "staircase_index", "staircase_departure", "staircase_visible",
           "preload_needed", "compression_peak", "margin", "status", "num_steps")
_UNITS = dict(steady_step="m", mean_velocity="m/s", staircase_index="1", staircase_departure="m",
              staircase_visible="1", preload_needed="N", compression_peak="N", margin="1", status="", num_steps="1")


def band(values, axis=0) -> dict:
    """The quantiles ``QUANTILES`` of ``values`` over ``axis`` (the draws), NaN left out (a failed
    draw has no result), and ``n``: how many finite values each band rests on. All-NaN: NaN."""
    v = np.asarray(values, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN slice: NaN, counted in n
        q = np.nanquantile(v, list(QUANTILES.values()), axis=axis)
    out = {k: q[i] for i, k in enumerate(QUANTILES)}
    out["n"] = np.sum(np.isfinite(v), axis=axis)
    return out


def summary(values) -> dict:
    """``band`` of a 1-D array of draws as plain floats (JSON-able): median, q05, q25, q75, q95, n."""
    b = band(np.ravel(np.asarray(values, dtype=float)))
    return {k: (int(v) if k == "n" else float(v)) for k, v in b.items()}


def format_band(s: dict, fmt) -> str:
    """'median [q05, q95]' of a ``summary`` dict, each number through ``fmt`` (a callable)."""
    if not s or s.get("n", 0) == 0:
        return "no draw has a result"
    return f"{fmt(s['median'])} [{fmt(s['q05'])}, {fmt(s['q95'])}]"


def resolve_posterior(spec, base_dir=None):
    """A ``Posterior`` from a spec: a ``Posterior`` itself, a path to a posterior file
    (``calibrate.posterior.load``; relative to ``base_dir`` if given) or the name of a preset with
    a shipped posterior (``zhao2018``). Errors name the spec and what is accepted."""
    from pathlib import Path

    from .calibrate import posterior

    if isinstance(spec, posterior.Posterior):
        return spec
    text = str(spec)
    path = Path(text)
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    if path.is_file():
        return posterior.load(path)
    shipped = sorted(p.name.split(".")[0] for p in
                     (Path(posterior.__file__).resolve().parent.parent / "presets").glob("*.posterior.json"))
    if text in shipped:
        return posterior.preset_posterior(text)
    if text.endswith(".json") or "/" in text:
        raise FileNotFoundError(f"posterior file {path} not found (msidm calibrate writes posterior.json)")
    raise ValueError(f"posterior {text!r} is neither a file nor a preset with a shipped posterior "
                     f"({', '.join(shipped) or 'none'}); give a posterior.json written by msidm calibrate")


def draw_lanes(design, post):
    """A batch of B designs (every leaf (B,), e.g. ``broadcast_design`` or a sweep's variants) under
    each of ``post``'s S draws: B * S lanes, lane b * S + s the b-th design with its fitted values
    (``post.names``) set to draw s; everything else stays the design's. NumPy leaves."""
    import jax

    from .calibrate.problem import with_fitted

    n_batch = int(np.shape(design.drive.frequency)[0])
    s = post.n_draws
    tiled = jax.tree.map(lambda x: np.repeat(np.asarray(x, dtype=float), s, axis=0), design)
    values = [np.tile(np.asarray(post.draws[:, j], dtype=float), n_batch) for j in range(len(post.names))]
    return jax.tree.map(np.asarray, with_fitted(tiled, post.names, values))


@dataclasses.dataclass(frozen=True)
class Prediction:
    """A design under S draws of a posterior at C conditions: ``per_draw[metric]`` (S, C)."""

    names: tuple            # the posterior's parameter names (what each draw sets)
    draws: np.ndarray       # (S, n) the draws' values
    conditions: dict        # dotted name -> (C,) values of each condition (empty: the design's own drive)
    per_draw: dict          # metric (METRICS) -> (S, C); status as int, the rest float (NaN where a draw failed)
    n_cycles: int
    n_transient: int
    compile_seconds: float  # tracing and compiling the engine program (a persistent-cache hit is fast)
    seconds: float          # running it, after compilation
    source: str = ""        # the posterior's description
    nominal: dict = dataclasses.field(default_factory=dict)   # metric -> (C0,): the design itself (no draw)
    nominal_conditions: dict = dataclasses.field(default_factory=dict)  # dotted name -> (C0,) of those lanes
    resampled: dict = dataclasses.field(default_factory=dict)  # importance resampling (weights_ess, distinct, of), or {}

    @property
    def n_draws(self) -> int:
        return int(self.draws.shape[0])

    @property
    def n_conditions(self) -> int:
        return int(self.per_draw["status"].shape[1])

    @property
    def lanes(self) -> int:
        """Lanes of the compiled run: draws x conditions, plus the nominal design's."""
        return self.n_draws * self.n_conditions + int(np.size(self.nominal.get("status", ())))

    def band(self, metric) -> dict:
        """``band`` over the draws of one metric: (C,) arrays."""
        return band(self.per_draw[metric], axis=0)

    def fractions(self) -> dict:
        """Per condition (C,), the share of draws that failed (status 1 or 2: no result), are not
        steady (3) or lost stick-slip (4)."""
        st = self.per_draw["status"]
        return dict(failed=np.mean(np.isin(st, FAILED), axis=0), not_steady=np.mean(st == NOT_STEADY, axis=0),
                    no_stick_slip=np.mean(st == NO_STICK_SLIP, axis=0))

    def summary(self, condition: int = 0) -> dict:
        """A JSON-able summary at one condition: every metric's ``summary`` (with its unit) and the
        status fractions, the draws, lanes and seconds."""
        metrics = {m: dict(summary(self.per_draw[m][:, condition]), unit=_UNITS[m])
                   for m in METRICS if m not in ("status", "num_steps")}
        frac = {k: float(v[condition]) for k, v in self.fractions().items()}
        return dict(draws=self.n_draws, lanes=self.lanes, conditions=self.n_conditions,
                    condition={k: float(v[condition]) for k, v in self.conditions.items()},
                    posterior=self.source, parameters=list(self.names), n_cycles=self.n_cycles,
                    n_transient=self.n_transient, compile_seconds=self.compile_seconds, seconds=self.seconds,
                    fractions=frac, metrics=metrics, resampled=dict(self.resampled))


_PROGRAMS: dict = {}  # compiled engine programs of this process, by static options and lane shapes


def run_lanes(design, n_cycles, n_transient, *, settings=None, mesh=None):
    """``simulate_batch`` on a batch of lanes as one compiled program, its compilation timed apart:
    (BatchResult as NumPy, stick margin (B,), compile seconds, run seconds). A program compiled
    before in this process for the same options and lane shapes is reused (compile seconds 0)."""
    import jax

    from ._engine import DEFAULT_SETTINGS, simulate_batch
    from ._friction import uses_smooth_velocity
    from .calibrate.problem import stick_margin

    settings = DEFAULT_SETTINGS if settings is None else settings
    smooth = uses_smooth_velocity(design)

    def run(d):
        r = simulate_batch(d, n_cycles, n_transient=n_transient, settings=settings, smooth=smooth, mesh=mesh)
        return r, stick_margin(r.steps, r.rest_motion, n_transient)

    leaves, treedef = jax.tree.flatten(design)
    key = (n_cycles, n_transient, settings, smooth, mesh, treedef,
           tuple((np.shape(x), np.asarray(x).dtype.str) for x in leaves))
    t0 = time.perf_counter()
    compiled = _PROGRAMS.get(key)
    if compiled is None:
        compiled = jax.jit(run).lower(design).compile()
        if len(_PROGRAMS) >= 8:
            _PROGRAMS.pop(next(iter(_PROGRAMS)))
        _PROGRAMS[key] = compiled
    t1 = time.perf_counter()
    res, margin = jax.block_until_ready(compiled(design))
    t2 = time.perf_counter()
    return jax.tree.map(np.asarray, res), np.asarray(margin), t1 - t0, t2 - t1


def _conditions(conditions):
    out = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in (conditions or {}).items()}
    sizes = {k: v.size for k, v in out.items()}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"conditions of different lengths: {sizes}")
    return out, (next(iter(sizes.values())) if sizes else 1)


def _at(design, conditions, n):
    from ._engine import broadcast_design
    from ._params import set_params

    d = broadcast_design(design, n)
    return set_params(d, **conditions) if conditions else d


def predict(design, post, *, conditions=None, nominal=None, n_draws=None, seed=0, n_cycles=8, n_transient=3,
            settings=None, mesh=None, weighted=True) -> Prediction:
    """``design`` under the draws of ``post`` (a ``Posterior``, a posterior file or a preset name:
    ``resolve_posterior``), at each condition (``conditions``: dotted name -> (C,) values; None:
    the design's own drive), as lanes of one compiled batch-engine run (``simulate_batch``, C x S
    lanes; ``mesh``: shard them over devices, ``lane_mesh``). ``n_draws``: that many of the draws
    (``Posterior.subset``, seeded), default all; ``weighted`` (default): a posterior with
    importance weights (the engine check of Laplace draws) gives that many draws resampled in
    proportion to them instead (``Posterior.predictive``), so the bands are the corrected
    posterior's, resting on about ``weights_ess`` distinct draws (``Prediction.resampled``); False:
    the draws as they are, unweighted. ``nominal``: also run the design itself (its own
    fitted values, no draw) in the same compiled run, at ``conditions`` (True) or at conditions of
    its own (a dict like ``conditions``): ``Prediction.nominal``."""
    post = resolve_posterior(post)
    if n_draws is not None and int(n_draws) < 1:
        raise ValueError(f"n_draws = {n_draws}: at least 1 draw")
    if weighted:
        post = post.predictive(None if n_draws is None else int(n_draws), seed)
    elif n_draws is not None:
        post = post.subset(int(n_draws), seed)
    if n_cycles <= n_transient:
        raise ValueError(f"n_cycles = {n_cycles} must exceed n_transient = {n_transient}")
    import jax

    conditions, n_cond = _conditions(conditions)
    lanes = draw_lanes(_at(design, conditions, n_cond), post)
    nominal_conditions, n_nom = {}, 0
    if nominal is not None and nominal is not False:
        nominal_conditions, n_nom = (conditions, n_cond) if nominal is True else _conditions(nominal)
        first = jax.tree.map(np.asarray, _at(design, nominal_conditions, n_nom))
        lanes = jax.tree.map(lambda a, b: np.concatenate([a, b]), first, lanes)
    res, margin, t_compile, t_run = run_lanes(lanes, n_cycles, n_transient, settings=settings, mesh=mesh)
    s = post.n_draws
    per, nom = {}, {}
    status = np.asarray(res.status)
    failed = np.isin(status, FAILED)
    for m in METRICS:
        a = margin if m == "margin" else np.asarray(getattr(res, m))
        if m == "status":
            a = a.astype(int)
        elif m == "num_steps":
            a = a.astype(np.int64)
        else:
            a = np.where(failed, np.nan, a.astype(float))  # a failed lane has no result
        nom[m] = a[:n_nom]
        per[m] = a[n_nom:].reshape(n_cond, s).T
    return Prediction(names=tuple(post.names), draws=np.asarray(post.draws), conditions=conditions, per_draw=per,
                      n_cycles=int(n_cycles), n_transient=int(n_transient), compile_seconds=t_compile, seconds=t_run,
                      source=post.source, nominal=nom if n_nom else {}, nominal_conditions=nominal_conditions,
                      resampled=dict(post.diagnostics.get("resampled", {})) if weighted else {})
