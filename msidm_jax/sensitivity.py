"""Global sensitivity: Sobol' first- and total-order indices of the step, the speed and the stall load.

Which inputs make an output vary over a space of inputs, counting their interactions: the
first-order index S1_i = Var(E[Y | X_i]) / Var(Y) is the share of the output's variance that X_i
explains alone, the total-order index ST_i = E[Var(Y | X_~i)] / Var(Y) the share that involves X_i
at all (ST_i - S1_i: its interactions). They need independent inputs (docs/sensitivity.md).

Two input spaces:

- **A design-space box** (``Factor``: a dotted parameter name, bounds, linear or log scale; the
  inputs independent and uniform in the value or its log): which design variables matter most.
  ``load_box`` reads one from a TOML file (sweeps/sensitivity_box.toml), ``box_sensitivity`` runs it.
- **The calibration's posterior** (``calibrate.posterior.Posterior``): its fitted values are
  correlated (a normal in their logs with a full covariance), so the indices are taken over its
  *whitened* coordinates: log(values) = mean_log + sum_j sqrt(lambda_j) z_j v_j with (lambda_j, v_j)
  the eigenpairs of cov_log and z_j independent standard normals. This is exact for the normal of
  mean_log and cov_log (a Laplace posterior's, or an importance-corrected one's weighted moments),
  not truncated to the ranges (truncation would make the z_j dependent). Each direction's
  loadings say which parameters it moves; ``posterior_sensitivity`` also reports, per parameter,
  the correlation ratio Var(E[Y | theta_i]) / Var(Y) of the posterior sample (a first-order effect
  that keeps the correlations) and the directions' ST shared out by their squared loadings.

The sampling and the estimators are SALib's (Saltelli's scheme on a scrambled Sobol' sequence,
``SALib.sample.sobol``, without second-order terms: N (k + 2) samples for k inputs, the blocks A,
AB_1..AB_k, B of each base point; ``SALib.analyze.sobol``: Saltelli et al. 2010's S1 and Jansen's
ST with bootstrap confidence intervals). All N (k + 2) samples (times the drive points of a
posterior study) run as lanes of one batch-engine run (``simulate_batch``): the step, the speed
and the staircase index come out of it; the stall load is a bracketed search, batched over all
samples (``stall_load_batch``: ``rounds`` more engine runs of ``points`` loads per sample,
started from the unloaded step). A base point whose block holds a failed or non-finite output is
left out of that output's indices (counted in ``n_dropped``). ``sobol_indices`` and
``function_sensitivity`` are the same estimators on any numpy function (no engine).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from ._config import check_parameter_name, check_parameter_value, parameter_unit
from ._validation import ConfigError, parse_toml, read_text, unknown_key

__all__ = ["Factor", "Box", "Sensitivity", "OUTPUTS", "DRIVE_POINTS", "STALL_POINTS", "unit_sample", "sobol_indices",
           "function_sensitivity", "whitened", "correlation_ratio", "load_box", "parse_box", "box_sensitivity",
           "posterior_sensitivity", "engine_outputs", "to_markdown", "to_dict", "save", "plot"]

# output name -> (description, SI unit)
OUTPUTS = {
    "step": ("steady step", "m"),
    "speed": ("mean speed", "m/s"),
    "staircase_index": ("staircase index", "1"),
    "stall_load": ("stall load", "N"),
    # the step and speed span decades over a box: their logs weigh every design alike, where the
    # raw values' variance is that of the largest steps (a step <= 0 has no log: NaN, its block dropped)
    "log_step": ("ln of the steady step", "1"),
    "log_speed": ("ln of the mean speed", "1"),
    # the staircase index is departure / |step|: heavy-tailed where the step nearly vanishes (at
    # 120 Hz its sd over the posterior is 10x its mean), so its Sobol' indices are taken in logs
    "log_staircase_index": ("ln of the staircase index", "1"),
}
ENGINE_OUTPUTS = ("step", "speed", "staircase_index")  # what one engine run gives
# The zhao2018 design's drive points (current A, frequency Hz): the paper's two fitted 10 Hz steps
# and its 120 Hz test (where the paper saw a straight line, issue 16); the stall load at the first two.
DRIVE_POINTS = ((0.4, 10.0), (4.0, 10.0), (4.0, 120.0))
STALL_POINTS = ((0.4, 10.0), (4.0, 10.0))
SCALES = ("linear", "log")


# ------------------------------------------------------------------------------ inputs

@dataclasses.dataclass(frozen=True)
class Factor:
    """One input of a design-space box: a dotted parameter name (or alias, ``rod.diameter``), its
    bounds (SI) and scale (uniform in the value, or in its log)."""

    name: str
    low: float
    high: float
    scale: str = "linear"

    def __post_init__(self):
        if self.scale not in SCALES:
            raise ValueError(f"factor {self.name}: scale = {self.scale!r} must be 'linear' or 'log'")
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"factor {self.name}: needs finite low < high, got [{self.low!r}, {self.high!r}]")
        if self.scale == "log" and self.low <= 0:
            raise ValueError(f"factor {self.name}: scale = 'log' needs low > 0, got {self.low!r}")

    def values(self, u):
        """The factor's values at unit-interval coordinates ``u``."""
        u = np.asarray(u, dtype=float)
        if self.scale == "log":
            return np.exp(np.log(self.low) + u * (np.log(self.high) - np.log(self.low)))
        return self.low + u * (self.high - self.low)

    def as_dict(self):
        return dataclasses.asdict(self)


def _check_base_samples(n):
    if not (isinstance(n, (int, np.integer)) and n >= 2 and (n & (n - 1)) == 0):
        raise ValueError(f"samples N = {n!r} must be a power of 2 >= 2 (the Sobol' sequence's balance)")


def unit_sample(k: int, n: int, seed: int = 0):
    """(n (k + 2), k) points in the unit cube by Saltelli's scheme on a scrambled Sobol' sequence
    (SALib.sample.sobol, no second-order terms): for each of the n base points, its rows A,
    AB_1, ..., AB_k, B. ``n`` a power of 2."""
    from SALib.sample import sobol as sobol_sample

    _check_base_samples(n)
    problem = {"num_vars": int(k), "names": [f"x{j}" for j in range(k)], "bounds": [[0.0, 1.0]] * int(k)}
    u = sobol_sample.sample(problem, int(n), calc_second_order=False, scramble=True, seed=int(seed))
    return np.clip(u, 1e-12, 1 - 1e-12)  # strictly inside: the normal's inverse CDF stays finite


def sobol_indices(y, k: int, *, n_resamples: int = 200, conf_level: float = 0.95, seed: int = 0) -> dict:
    """First- and total-order indices of the outputs ``y`` ((n (k + 2),), ``unit_sample``'s row order)
    with SALib's bootstrap confidence intervals (half-widths at ``conf_level``).

    A base point whose k + 2 outputs are not all finite is left out (``n_dropped``); with fewer
    than 2 base points left, or a constant output, the indices are NaN. Returns dict(S1, S1_conf,
    ST, ST_conf ((k,) each), n_used, n_dropped, mean, std).
    """
    import warnings

    from SALib.analyze import sobol as sobol_analyze

    y = np.asarray(y, dtype=float).reshape(-1, k + 2)
    keep = np.all(np.isfinite(y), axis=1)
    n_used, n_dropped = int(keep.sum()), int((~keep).sum())
    yk = y[keep].ravel()
    out = dict(n_used=n_used, n_dropped=n_dropped, mean=float(np.mean(yk)) if yk.size else math.nan,
               std=float(np.std(yk)) if yk.size else math.nan)
    nan = np.full(k, np.nan)
    if n_used < 2 or not np.ptp(yk) > 0:
        return dict(out, S1=nan, S1_conf=nan, ST=nan, ST_conf=nan)
    problem = {"num_vars": int(k), "names": [f"x{j}" for j in range(k)], "bounds": [[0.0, 1.0]] * int(k)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # SALib seeds its bootstrap only for a seed that is true: 0 -> 1, so every seed is reproducible
        res = sobol_analyze.analyze(problem, yk, calc_second_order=False, num_resamples=int(n_resamples),
                                    conf_level=float(conf_level), print_to_console=False, seed=int(seed) + 1)
    return dict(out, **{key: np.asarray(res[key], dtype=float) for key in ("S1", "S1_conf", "ST", "ST_conf")})


def function_sensitivity(func, factors, n: int, *, seed: int = 0, n_resamples: int = 200,
                         conf_level: float = 0.95) -> dict:
    """Sobol' indices of a numpy function over a box of ``Factor``s, without the engine:
    ``func(values)`` takes the (n (k + 2), k) values and returns one output array (or a dict of
    them). Returns {output: ``sobol_indices`` dict}."""
    factors = tuple(factors)
    u = unit_sample(len(factors), n, seed)
    x = np.column_stack([f.values(u[:, j]) for j, f in enumerate(factors)])
    y = func(x)
    ys = y if isinstance(y, dict) else {"y": y}
    return {name: sobol_indices(v, len(factors), n_resamples=n_resamples, conf_level=conf_level, seed=seed)
            for name, v in ys.items()}


def whitened(post):
    """The posterior's whitened coordinates: (W (n, n), eigenvalues (n,), V (n, n)) with
    cov_log = V diag(eigenvalues) V^T, the eigenvalues in decreasing order, and each column of V
    signed so that its largest component is positive; log(values) = mean_log + W z, W = V sqrt(eig),
    for z a vector of independent standard normals (column j: the log-values that one unit of z_j
    moves, its loadings)."""
    cov = np.asarray(post.cov_log, dtype=float)
    eig, vec = np.linalg.eigh((cov + cov.T) / 2)
    order = np.argsort(eig)[::-1]
    eig, vec = np.clip(eig[order], 0.0, None), vec[:, order]
    sign = np.sign(vec[np.argmax(np.abs(vec), axis=0), np.arange(vec.shape[1])])
    vec = vec * np.where(sign == 0, 1.0, sign)
    return vec * np.sqrt(eig), eig, vec


def _normal_quantile(u):
    from statistics import NormalDist

    return np.vectorize(NormalDist().inv_cdf, otypes=[float])(np.asarray(u, dtype=float))


def correlation_ratio(x, y, *, bins: int | None = None):
    """Var(E[y | x]) / Var(y) from a sample (given data): y's mean in ``bins`` equal-count bins of x
    (default about sqrt(n) / 2), the between-bins share of y's variance, corrected for the bins'
    own sampling noise (adjusted eta^2; can be slightly negative for an x that does not matter)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    n = y.size
    m = max(2, int(round(math.sqrt(n) / 2))) if bins is None else int(bins)
    if n <= m or not np.ptp(y) > 0:
        return math.nan
    groups = np.array_split(np.argsort(x, kind="stable"), m)
    total = np.sum((y - y.mean()) ** 2)
    between = sum(g.size * (y[g].mean() - y.mean()) ** 2 for g in groups)
    eta2 = between / total
    return float(1 - (1 - eta2) * (n - 1) / (n - m))


# ------------------------------------------------------------------------------ the box file

_BOX_TOP = {"sensitivity", "base", "box", "stall"}
_BOX_KEYS = {"name", "description", "preset", "samples", "seed", "cycles", "transient", "outputs"}
_STALL_KEYS = {"points", "rounds"}
_RANGE_KEYS = {"low", "high", "scale"}


@dataclasses.dataclass(frozen=True)
class Box:
    """A design-space study read from a TOML file (``load_box``): the base design and the factors."""

    name: str
    preset: str
    base: dict                  # fixed overrides of the preset (dotted name -> value)
    factors: tuple              # Factor, ...
    samples: int = 256          # N: N (k + 2) lanes
    seed: int = 0
    cycles: int = 3
    transient: int = 1
    outputs: tuple = ("step", "speed", "stall_load")
    stall_points: int = 4
    stall_rounds: int = 3
    source: str = ""

    def design(self):
        from ._params import preset, set_params

        return set_params(preset(self.preset), **self.base) if self.base else preset(self.preset)


def _flatten(table, prefix=""):
    out = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and not set(value) & _RANGE_KEYS:
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _int(path, key, value, lo):
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        raise ConfigError(path, key, f"{value!r} must be an integer >= {lo}", value=value)
    return value


def _num(path, key, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(path, key, f"{value!r} is not a finite number", value=value)
    return float(value)


def parse_box(source: str, path: str = "<string>") -> Box:
    """A ``Box`` from TOML text (data only, never executed); errors name the file, the key and what is
    allowed (``ConfigError``). Format: docs/sensitivity.md."""
    from ._params import STATIC_OPTIONS, ParameterError, preset, set_params

    doc = parse_toml(source, path)
    for key in doc:
        if key not in _BOX_TOP:
            raise unknown_key(path, f"top-level key {key!r}", key, _BOX_TOP, what="section")
    head = doc.get("sensitivity", {})
    for key in head:
        if key not in _BOX_KEYS:
            raise unknown_key(path, f"[sensitivity] key {key!r}", key, _BOX_KEYS)
    name = head.get("name", Path(path).stem)
    preset_name = head.get("preset", "zhao2018")
    try:
        base_design = preset(preset_name)
    except ParameterError as exc:
        raise ConfigError(path, "[sensitivity] key 'preset'", str(exc)) from None
    samples = _int(path, "[sensitivity] key 'samples'", head.get("samples", 256), 2)
    try:
        _check_base_samples(samples)
    except ValueError as exc:
        raise ConfigError(path, "[sensitivity] key 'samples'", str(exc), value=samples) from None
    seed = _int(path, "[sensitivity] key 'seed'", head.get("seed", 0), 0)
    transient = _int(path, "[sensitivity] key 'transient'", head.get("transient", 1), 0)
    cycles = _int(path, "[sensitivity] key 'cycles'", head.get("cycles", 3), transient + 1)
    outputs = head.get("outputs", ["step", "speed", "stall_load"])
    if not isinstance(outputs, list) or not outputs:
        raise ConfigError(path, "[sensitivity] key 'outputs'", f"{outputs!r} must be a non-empty list",
                          allowed=tuple(OUTPUTS))
    for o in outputs:
        if o not in OUTPUTS:
            raise unknown_key(path, "[sensitivity] key 'outputs'", o, OUTPUTS, what="output")
    base = {}
    for key, value in _flatten(doc.get("base", {})).items():
        where = f"[base] key {key!r}"
        if key in STATIC_OPTIONS:
            if not isinstance(value, str):
                raise ConfigError(path, where, f"expected a string, got {value!r}", value=value)
            base[key] = value
            continue
        check_parameter_name(path, where, key)
        base[key] = _num(path, where, value)
        check_parameter_value(path, where, key, [base[key]])
    try:
        base_design = set_params(base_design, **base) if base else base_design
    except ParameterError as exc:
        raise ConfigError(path, "[base]", str(exc)) from None
    ranges = _flatten(doc.get("box", {}))
    if not ranges:
        raise ConfigError(path, "[box]", "names no parameter: give each factor as name = [low, high] or "
                                         "{low, high, scale = 'linear' | 'log'}")
    factors = []
    for key, spec in ranges.items():
        where = f"[box] key {key!r}"
        check_parameter_name(path, where, key)
        if isinstance(spec, list):
            spec = dict(low=spec[0], high=spec[1]) if len(spec) == 2 else None
        if not isinstance(spec, dict) or set(spec) - _RANGE_KEYS or not {"low", "high"} <= set(spec):
            raise ConfigError(path, where, "expected [low, high] or {low, high[, scale = 'linear' | 'log']}",
                              value=spec)
        lo, hi = _num(path, where, spec["low"]), _num(path, where, spec["high"])
        check_parameter_value(path, where, key, [lo, hi])
        try:
            factors.append(Factor(key, lo, hi, spec.get("scale", "linear")))
        except ValueError as exc:
            raise ConfigError(path, where, str(exc).split(": ", 1)[1], value=spec) from None
    stall = doc.get("stall", {})
    for key in stall:
        if key not in _STALL_KEYS:
            raise unknown_key(path, f"[stall] key {key!r}", key, _STALL_KEYS)
    points = _int(path, "[stall] key 'points'", stall.get("points", 4), 2)
    rounds = _int(path, "[stall] key 'rounds'", stall.get("rounds", 3), 1)
    # every corner of the box must be a valid design (a rod wider than the coil's flux path is not)
    import itertools

    ends = [(f.low, f.high) for f in factors]
    combos = np.array(list(itertools.product(*ends)) if len(ends) <= 14 else [[lo for lo, _ in ends],
                                                                               [hi for _, hi in ends]])
    try:
        from ._engine import broadcast_design

        set_params(broadcast_design(base_design, len(combos)), **{f.name: combos[:, j] for j, f in enumerate(factors)})
    except ParameterError as exc:
        raise ConfigError(path, "[box]", f"the box's ends are not all valid designs: {exc}") from None
    return Box(name=str(name), preset=str(preset_name), base=base, factors=tuple(factors), samples=samples, seed=seed,
               cycles=cycles, transient=transient, outputs=tuple(outputs), stall_points=points, stall_rounds=rounds,
               source=source)


def load_box(path) -> Box:
    """Read and validate a box file (``parse_box``)."""
    return parse_box(read_text(path), str(path))


# ------------------------------------------------------------------------------ the engine

def _engine_program(n_cycles, n_transient, settings, smooth, lanes):
    """``simulate_batch``, jitted once per option set (the same program serves batches of one size)."""
    key = (n_cycles, n_transient, settings, smooth, lanes)
    if key not in _PROGRAMS:
        import jax

        from ._engine import simulate_batch

        def run(design):
            r = simulate_batch(design, n_cycles, n_transient=n_transient, settings=settings, smooth=smooth,
                               lanes=lanes)
            return dict(step=r.steady_step, speed=r.mean_velocity, staircase_index=r.staircase_index,
                        status=r.status, num_steps=r.num_steps)

        _PROGRAMS[key] = jax.jit(run)
    return _PROGRAMS[key]


_PROGRAMS: dict = {}


def engine_outputs(designs, stall_mask=None, *, n_cycles: int = 3, n_transient: int = 1, settings=None,
                   stall_points: int = 4, stall_rounds: int = 3, lanes: int | None = None, devices=None,
                   log=None) -> dict:
    """Every output of a batch of B designs (leaves (B,)): the step, speed, staircase index and status
    from one ``simulate_batch`` run of B lanes, and the stall load of the lanes in ``stall_mask``
    ((B,) bool; None: none) by ``stall_load_batch`` (``stall_rounds`` runs of ``stall_points`` loads
    per lane, started from this run's steps at the designs' own loads, so at the same cycles and
    settings: ``_load.STALL_SETTINGS`` by default). Failed lanes (status 1 or 2) give NaN.
    ``devices``: the lanes dealt to these devices (``run_on_devices``; None: the default device).

    Returns dict(step, speed, staircase_index, log_step, log_speed, log_staircase_index (NaN where
    the value is not positive), stall_load (B,) (NaN where not asked), status,
    stall_status (-1 where not asked), lanes (dict main, stall), seconds (dict main, stall),
    solver_steps (total accepted + rejected steps of the main run)).
    """
    import jax
    import jax.numpy as jnp

    from ._engine import DEFAULT_LANES, run_on_devices
    from ._friction import uses_smooth_velocity
    from ._load import STALL_SETTINGS, stall_load_batch
    from ._metrics import FAILED
    from ._params import get_param

    settings = STALL_SETTINGS if settings is None else settings
    lanes = DEFAULT_LANES if lanes is None else lanes
    d = jax.tree.map(lambda x: jnp.asarray(x, dtype=float), designs)
    n = int(jnp.shape(d.drive.frequency)[0])
    smooth = bool(uses_smooth_velocity(d))
    say = log or (lambda msg: None)
    say(f"engine: {n} lanes x {n_cycles} cycles")
    t0 = time.perf_counter()
    n_dev = max(1, len(devices or ()))
    r = run_on_devices(_engine_program(n_cycles, n_transient, settings, smooth, max(1, min(lanes, -(-n // n_dev)))),
                       d, devices)
    t_main = time.perf_counter() - t0
    failed = np.isin(r["status"], np.asarray(FAILED))
    out = {k: np.where(failed, np.nan, r[k]) for k in ENGINE_OUTPUTS}
    with np.errstate(invalid="ignore", divide="ignore"):
        out.update(log_step=np.where(out["step"] > 0, np.log(np.abs(out["step"])), np.nan),
                   log_speed=np.where(out["speed"] > 0, np.log(np.abs(out["speed"])), np.nan),
                   log_staircase_index=np.where(out["staircase_index"] > 0, np.log(np.abs(out["staircase_index"])),
                                                np.nan))
    out.update(status=r["status"], stall_load=np.full(n, np.nan), stall_status=np.full(n, -1),
               solver_steps=int(r["num_steps"].sum()))
    mask = np.zeros(n, bool) if stall_mask is None else np.asarray(stall_mask, bool)
    t_stall, n_stall = 0.0, 0
    if mask.any():
        idx = np.flatnonzero(mask)
        sub = jax.tree.map(lambda x: x[idx], d)
        say(f"stall load: {idx.size} designs x {stall_points} loads x {stall_rounds} rounds")
        t0 = time.perf_counter()
        res = stall_load_batch(sub, start=(get_param(sub, "load.force"), jnp.asarray(r["step"][idx])),
                               n_cycles=n_cycles, n_transient=n_transient, settings=settings, points=stall_points,
                               rounds=stall_rounds, lanes=lanes, devices=devices, smooth=smooth, log=log)
        out["stall_load"][idx] = np.asarray(res.force)
        out["stall_status"][idx] = np.asarray(res.status)
        t_stall = time.perf_counter() - t0
        n_stall = idx.size * stall_points * stall_rounds
    out.update(lanes=dict(main=n, stall=n_stall), seconds=dict(main=t_main, stall=t_stall))
    return out


# ------------------------------------------------------------------------------ results

@dataclasses.dataclass
class Sensitivity:
    """Sobol' indices of each output at each case (a box study has one case; a posterior study one per
    drive point). Index arrays are (n_outputs, n_cases, k), NaN where an output is not computed at a
    case; counts and moments (n_outputs, n_cases)."""

    kind: str                   # "box" or "posterior"
    name: str
    factors: tuple              # factor labels (box: dotted names; posterior: "z1", ...)
    cases: tuple                # case labels
    outputs: tuple              # output names (OUTPUTS)
    S1: np.ndarray
    S1_conf: np.ndarray
    ST: np.ndarray
    ST_conf: np.ndarray
    n_used: np.ndarray
    n_dropped: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n_base: int                 # N
    inputs: np.ndarray          # (N (k + 2), k) the factors' values (box) or z (posterior)
    values: dict                # {(output, case): (N (k + 2),) outputs}
    info: dict                  # the factors (box) or the directions and the parameter view (posterior)
    lanes: dict                 # engine lanes: main, stall
    seconds: dict               # main, stall, analysis, total
    settings: dict

    def index(self, output, case=None):
        """dict(S1, S1_conf, ST, ST_conf) of one output at one case (default the first)."""
        o, c = self.outputs.index(output), 0 if case is None else self.cases.index(case)
        return {k: getattr(self, k)[o, c] for k in ("S1", "S1_conf", "ST", "ST_conf")}

    def ranking(self, output, case=None):
        """The factors by decreasing total-order index of ``output`` (NaN last)."""
        st = self.index(output, case)["ST"]
        return [self.factors[j] for j in np.argsort(-np.nan_to_num(st, nan=-np.inf), kind="stable")]


def _assemble(kind, name, factors, cases, outputs, values, inputs, n, info, lanes, seconds, settings,
              n_resamples, conf_level, seed):
    k = len(factors)
    shape = (len(outputs), len(cases))
    arrays = {key: np.full(shape + (k,), np.nan) for key in ("S1", "S1_conf", "ST", "ST_conf")}
    counts = {key: np.zeros(shape, int) for key in ("n_used", "n_dropped")}
    moments = {key: np.full(shape, np.nan) for key in ("mean", "std")}
    t0 = time.perf_counter()
    for (o, c), y in values.items():
        i, j = outputs.index(o), cases.index(c)
        res = sobol_indices(y, k, n_resamples=n_resamples, conf_level=conf_level, seed=seed)
        for key in arrays:
            arrays[key][i, j] = res[key]
        for key in counts:
            counts[key][i, j] = res[key]
        for key in moments:
            moments[key][i, j] = res[key]
    seconds = dict(seconds, analysis=time.perf_counter() - t0)
    return Sensitivity(kind=kind, name=name, factors=tuple(factors), cases=tuple(cases), outputs=tuple(outputs),
                       **arrays, **counts, **moments, n_base=n, inputs=inputs, values=values, info=info, lanes=lanes,
                       seconds=seconds, settings=settings)


def box_sensitivity(box: Box, *, samples: int | None = None, seed: int | None = None, lanes: int | None = None,
                    devices=None, n_resamples: int = 200, conf_level: float = 0.95, log=None) -> Sensitivity:
    """Sobol' indices of the box's outputs over its factors (independent, uniform in the value or its
    log): N (k + 2) designs as lanes of one engine run, the stall load by the batched search.
    ``samples``/``seed`` override the box's."""
    import jax.numpy as jnp

    from ._engine import broadcast_design
    from ._params import set_params

    t_start = time.perf_counter()
    n = box.samples if samples is None else samples
    seed = box.seed if seed is None else seed
    factors = box.factors
    k = len(factors)
    u = unit_sample(k, n, seed)
    x = np.column_stack([f.values(u[:, j]) for j, f in enumerate(factors)])
    designs = set_params(broadcast_design(box.design(), x.shape[0]),
                         **{f.name: jnp.asarray(x[:, j]) for j, f in enumerate(factors)})
    want_stall = "stall_load" in box.outputs
    res = engine_outputs(designs, np.full(x.shape[0], want_stall), n_cycles=box.cycles, n_transient=box.transient,
                         stall_points=box.stall_points, stall_rounds=box.stall_rounds, lanes=lanes, devices=devices,
                         log=log)
    case = "box"
    values = {(o, case): res[o] for o in box.outputs}
    info = dict(factors=[dict(f.as_dict(), unit=parameter_unit(f.name)) for f in factors], preset=box.preset,
                base=box.base, status_counts=_counts(res["status"]), stall_status_counts=_counts(res["stall_status"]),
                solver_steps=res["solver_steps"])
    settings = dict(cycles=box.cycles, transient=box.transient, stall_points=box.stall_points,
                    stall_rounds=box.stall_rounds, seed=seed, n_resamples=n_resamples, conf_level=conf_level)
    out = _assemble("box", box.name, [f.name for f in factors], [case], box.outputs, values, x, n, info,
                    res["lanes"], res["seconds"], settings, n_resamples, conf_level, seed)
    out.seconds["total"] = time.perf_counter() - t_start
    return out


def _counts(codes):
    vals, cnt = np.unique(np.asarray(codes), return_counts=True)
    return {str(int(v)): int(c) for v, c in zip(vals, cnt) if v >= 0}


def _case_label(current, frequency):
    return f"{current:g} A, {frequency:g} Hz"


def posterior_sensitivity(design, post, n: int, *, drive_points=DRIVE_POINTS, stall_points=STALL_POINTS,
                          outputs=("step", "log_staircase_index", "stall_load"), seed: int = 0,
                          n_cycles: int = 3, n_transient: int = 1, search_points: int = 4, search_rounds: int = 3,
                          lanes: int | None = None, devices=None, n_resamples: int = 200, conf_level: float = 0.95,
                          name: str | None = None, log=None) -> Sensitivity:
    """Sobol' indices of the outputs over the posterior's whitened coordinates (``whitened``: k =
    the number of fitted values, independent standard normals), at each drive point (current A,
    frequency Hz); the stall load at ``stall_points`` only. At a fixed drive point the speed is the
    step times the frequency, so its indices are the step's (``outputs`` may name it all the same).
    All N (k + 2) samples at all drive
    points run as lanes of one engine run (drive point major). ``design``: the design whose fitted
    values the posterior replaces (its drive is set per drive point).

    ``info`` holds the directions (eigenvalue, share of the total log-variance, loadings: the sd
    of each log-value along it) and, per output and case, a parameter view: ``eta2`` the
    correlation ratio of each fitted value in the sample (its first-order effect with the
    posterior's correlations; the A and B rows, 2N points) and ``shared_ST`` the directions' ST
    shared out by their squared loadings (a summary, not a Sobol' index).
    """
    import jax
    import jax.numpy as jnp

    from ._params import set_params
    from .calibrate.posterior import posterior_designs

    t_start = time.perf_counter()
    drive_points = tuple((float(i), float(f)) for i, f in drive_points)
    stall_points = tuple((float(i), float(f)) for i, f in stall_points)
    missing = [p for p in stall_points if p not in drive_points]
    if missing:
        raise ValueError(f"stall points {missing} are not among the drive points {drive_points}")
    names = tuple(post.names)
    k = len(names)
    w, eig, vec = whitened(post)
    u = unit_sample(k, n, seed)
    z = _normal_quantile(u)
    theta = np.asarray(post.mean_log, dtype=float) + z @ w.T
    draws = np.exp(theta)
    m = draws.shape[0]
    base = posterior_designs(design, dataclasses.replace(post, draws=draws, log_weights=None))  # (m,) lanes
    n_dp = len(drive_points)
    tiled = jax.tree.map(lambda a: jnp.tile(jnp.asarray(a, dtype=float), n_dp), base)  # drive point major
    tiled = set_params(tiled, **{"drive.current_max": jnp.repeat(jnp.array([i for i, _ in drive_points]), m),
                                 "drive.frequency": jnp.repeat(jnp.array([f for _, f in drive_points]), m)})
    want_stall = "stall_load" in outputs
    mask = np.repeat([want_stall and p in stall_points for p in drive_points], m)
    res = engine_outputs(tiled, mask, n_cycles=n_cycles, n_transient=n_transient, stall_points=search_points,
                         stall_rounds=search_rounds, lanes=lanes, devices=devices, log=log)
    cases = [_case_label(*p) for p in drive_points]
    values = {}
    for c, p in enumerate(drive_points):
        for o in outputs:
            if o == "stall_load" and p not in stall_points:
                continue
            values[(o, cases[c])] = res[o][c * m:(c + 1) * m]
    directions = [dict(label=f"z{j + 1}", eigenvalue=float(eig[j]), variance_share=float(eig[j] / eig.sum()),
                       loadings={nm: float(w[i, j]) for i, nm in enumerate(names)},
                       top=_top_loadings(names, vec[:, j])) for j in range(k)]
    settings = dict(cycles=n_cycles, transient=n_transient, stall_points=search_points, stall_rounds=search_rounds,
                    seed=seed, n_resamples=n_resamples, conf_level=conf_level,
                    drive_points=[list(p) for p in drive_points], stall_drive_points=[list(p) for p in stall_points])
    info = dict(parameters=list(names), mean_log=[float(v) for v in post.mean_log],
                sd_log=[float(v) for v in np.sqrt(np.diag(post.cov_log))], directions=directions,
                source=post.source,
                method=f"whitened coordinates of the posterior's normal (its mean_log and cov_log; posterior "
                       f"method {post.method}), untruncated",
                status_counts=_counts(res["status"]), stall_status_counts=_counts(res["stall_status"]),
                solver_steps=res["solver_steps"],
                outside_ranges=float(np.mean(np.any((draws < post.lo) | (draws > post.hi), axis=1))))
    out = _assemble("posterior", name or post.source or "posterior", [d["label"] for d in directions], cases, tuple(outputs), values, z, n, info,
                    res["lanes"], res["seconds"], settings, n_resamples, conf_level, seed)
    ab = np.zeros((n, k + 2), bool)
    ab[:, 0] = ab[:, -1] = True
    ab = ab.ravel()  # the A and B rows: 2N points of the posterior itself
    view = {}
    for (o, c), y in values.items():
        i, j = out.outputs.index(o), out.cases.index(c)
        st = np.nan_to_num(out.ST[i, j])
        view[f"{o} @ {c}"] = dict(
            eta2={nm: correlation_ratio(theta[ab, p], y[ab]) for p, nm in enumerate(names)},
            shared_ST={nm: float(np.sum(st * vec[p] ** 2)) for p, nm in enumerate(names)})
    out.info["parameter_view"] = view
    out.seconds["total"] = time.perf_counter() - t_start
    return out


def _top_loadings(names, v, share=0.8):
    """The parameters that carry ``share`` of a unit direction's squared length, largest first."""
    sq = np.asarray(v, dtype=float) ** 2
    order = np.argsort(-sq)
    out, acc = [], 0.0
    for p in order:
        out.append(dict(name=names[p], share=float(sq[p]), sign=int(np.sign(v[p]))))
        acc += sq[p]
        if acc >= share:
            break
    return out


# ------------------------------------------------------------------------------ reports

def _cell(s1, c1, st, ct):
    if not np.isfinite(st):
        return "—"
    return f"{s1:.2f} ± {c1:.2f} / {st:.2f} ± {ct:.2f}"


def _short(name):
    return name.split(".", 1)[-1].replace("_", " ")


def _direction_text(d):
    return ", ".join(f"{'+' if t['sign'] > 0 else '−'}{_short(t['name'])} {t['share']:.0%}" for t in d["top"])


def to_markdown(res: Sensitivity) -> str:
    """The indices as markdown tables: per case, one row per factor (sorted by the largest ST), one
    column per output, cells "S1 ± CI / ST ± CI"; for a posterior study the directions' loadings
    and the parameter view too."""
    lines = [f"# Sobol' indices: {res.name} ({res.kind})", ""]
    lines.append(f"N = {res.n_base} base points, {len(res.factors)} factors: {res.n_base * (len(res.factors) + 2)} "
                 f"samples per case; engine lanes {res.lanes['main']} (one run) + {res.lanes['stall']} (stall-load "
                 f"search, {res.settings['stall_rounds']} runs); {res.seconds['main']:.0f} s + {res.seconds['stall']:.0f} s "
                 f"({res.seconds.get('total', math.nan):.0f} s in all). Cells: first order S1 ± CI / total order ST ± CI "
                 f"({res.settings['conf_level']:.0%} bootstrap, {res.settings['n_resamples']} resamples).")
    lines.append("")
    if res.kind == "posterior":
        labels = {d["label"]: f"{d['label']} ({_direction_text(d)})" for d in res.info["directions"]}
    else:
        labels = {f["name"]: f"{f['name']} [{f['low']:g}, {f['high']:g}] {f['unit']}{' log' if f['scale'] == 'log' else ''}"
                  for f in res.info["factors"]}
    for c, case in enumerate(res.cases):
        outs = [o for i, o in enumerate(res.outputs) if np.isfinite(res.ST[i, c]).any()]
        if not outs:
            continue
        cols = [res.outputs.index(o) for o in outs]
        order = np.argsort(-np.nanmax(np.nan_to_num(res.ST[cols, c], nan=-1.0), axis=0), kind="stable")
        lines += [f"## {case}", ""]
        lines.append("| factor | " + " | ".join(OUTPUTS[o][0] for o in outs) + " |")
        lines.append("|---|" + "---:|" * len(outs))
        for j in order:
            lines.append(f"| {labels[res.factors[j]]} | " + " | ".join(
                _cell(res.S1[i, c, j], res.S1_conf[i, c, j], res.ST[i, c, j], res.ST_conf[i, c, j]) for i in cols) + " |")
        lines.append("| sum | " + " | ".join(f"{np.nansum(res.S1[i, c]):.2f} / {np.nansum(res.ST[i, c]):.2f}"
                                             for i in cols) + " |")
        stats = []
        for o, i in zip(outs, cols):
            unit = OUTPUTS[o][1]
            stats.append(f"{OUTPUTS[o][0]}: mean {res.mean[i, c]:.4g} {unit}, sd {res.std[i, c]:.3g} {unit}, "
                         f"{res.n_used[i, c]} of {res.n_base} base points used")
        lines += ["", "; ".join(stats) + ".", ""]
    if res.kind == "posterior":
        names = res.info["parameters"]
        lines += ["## Directions (whitened coordinates): sd of each log-value per unit z", ""]
        lines.append("| direction | eigenvalue | share | " + " | ".join(_short(p) for p in names) + " |")
        lines.append("|---|---:|---:|" + "---:|" * len(names))
        for d in res.info["directions"]:
            lines.append(f"| {d['label']} | {d['eigenvalue']:.3g} | {d['variance_share']:.1%} | "
                         + " | ".join(f"{d['loadings'][p]:+.2f}" for p in names) + " |")
        lines += ["", "## Parameter view: correlation ratio eta² (first-order effect with the posterior's "
                      "correlations) / directions' ST shared by squared loadings", ""]
        lines.append("| prediction | " + " | ".join(_short(p) for p in names) + " |")
        lines.append("|---|" + "---:|" * len(names))
        for key, v in res.info["parameter_view"].items():
            lines.append(f"| {key} | " + " | ".join(f"{v['eta2'][p]:.2f} / {v['shared_ST'][p]:.2f}" for p in names)
                         + " |")
        lines.append("")
    return "\n".join(lines)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def to_dict(res: Sensitivity) -> dict:
    """The study as JSON-ready data (NaN as null): indices, counts, moments, factors, settings, times."""
    idx = {}
    for i, o in enumerate(res.outputs):
        for c, case in enumerate(res.cases):
            if not np.isfinite(res.ST[i, c]).any() and res.n_used[i, c] == 0:
                continue
            idx.setdefault(o, {})[case] = dict(
                {key: dict(zip(res.factors, getattr(res, key)[i, c])) for key in ("S1", "S1_conf", "ST", "ST_conf")},
                n_used=res.n_used[i, c], n_dropped=res.n_dropped[i, c], mean=res.mean[i, c], std=res.std[i, c],
                unit=OUTPUTS[o][1])
    from ._version import __version__

    return _jsonable(dict(format="msidm-sensitivity/1", kind=res.kind, name=res.name, factors=list(res.factors),
                          cases=list(res.cases), outputs=list(res.outputs), n_base=res.n_base,
                          samples_per_case=res.n_base * (len(res.factors) + 2), indices=idx, info=res.info,
                          lanes=res.lanes, seconds=res.seconds, settings=res.settings, version=__version__))


def save(res: Sensitivity, out_dir) -> dict:
    """Write ``sensitivity.md``, ``sensitivity.json``, ``samples.nc`` (each sample's inputs and outputs)
    and ``sensitivity.png`` (``plot``) into ``out_dir``; returns {what: path}."""
    import xarray as xr

    from . import plotting
    from ._validation import atomic_write

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = dict(markdown=out / "sensitivity.md", json=out / "sensitivity.json", samples=out / "samples.nc",
                 figure=out / "sensitivity.png")
    atomic_write(paths["markdown"], lambda tmp: tmp.write_text(to_markdown(res)))
    atomic_write(paths["json"], lambda tmp: tmp.write_text(json.dumps(to_dict(res), indent=1)))
    data = {"inputs": (("sample", "factor"), res.inputs)}
    for (o, c), y in res.values.items():
        data[f"{o} @ {c}"] = (("sample",), np.asarray(y, dtype=float), dict(units=OUTPUTS[o][1]))
    ds = xr.Dataset(data, coords=dict(factor=list(res.factors)),
                    attrs=dict(kind=res.kind, name=res.name, n_base=res.n_base,
                               row_order="base point major: A, AB_1..AB_k, B (SALib, no second order)",
                               inputs=("factor values (SI)" if res.kind == "box"
                                       else "whitened coordinates z (standard normal)")))
    atomic_write(paths["samples"], lambda tmp: ds.to_netcdf(tmp))
    fig = plot(res)
    plotting.savefig(fig, paths["figure"])
    return paths


def plot(res: Sensitivity, *, headless: bool = True, ncols: int = 3):
    """Bar charts of S1 and ST with their confidence intervals: a panel per output and case (case by
    case, ``ncols`` panels a row; factors sorted by that output's ST). Returns the figure."""
    from . import plotting

    pairs = [(c, i) for c in range(len(res.cases)) for i in range(len(res.outputs)) if np.isfinite(res.ST[i, c]).any()]
    pairs = pairs or [(0, 0)]
    ncols = max(1, min(ncols, len(pairs)))
    nrows = -(-len(pairs) // ncols)
    width = 6.2 if res.kind == "posterior" else 4.6  # the directions' labels name their parameters
    fig, axes = plotting.figure(nrows, ncols, panel=(width, 0.42 * len(res.factors) + 1.6), headless=headless,
                                squeeze=False)
    if res.kind == "posterior":
        labels = {d["label"]: f"{d['label']}: {_direction_text(d)}" for d in res.info["directions"]}
    else:
        labels = {f: _short(f) for f in res.factors}
    for k, (c, i) in enumerate(pairs):
        ax = axes[k // ncols, k % ncols]
        order = np.argsort(-np.nan_to_num(res.ST[i, c], nan=-1.0), kind="stable")
        plotting.sobol_bars(ax, [labels[res.factors[j]] for j in order], res.S1[i, c, order], res.S1_conf[i, c, order],
                            res.ST[i, c, order], res.ST_conf[i, c, order],
                            title=OUTPUTS[res.outputs[i]][0] + ("" if res.kind == "box" else f", {res.cases[c]}"),
                            legend=k == 0)
    for k in range(len(pairs), nrows * ncols):
        fig.delaxes(axes[k // ncols, k % ncols])
    fig.suptitle(f"Sobol' indices over the {'design box' if res.kind == 'box' else 'posterior'} {res.name} "
                 f"(N = {res.n_base})")
    return fig
