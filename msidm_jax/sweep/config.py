"""Sweep configurations: the TOML schema, read into a frozen, validated ``SweepConfig``.

A configuration names a base design (a preset and ``[base]`` overrides) and the variants: a
Cartesian ``[grid]``, an explicit ``[[variants]]`` list, or a ``[sample]`` of random /
Latin-hypercube points (``plan``). Everything is checked here, before anything is computed;
errors name the file, the key, the value and the allowed range.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from .._config import check_parameter_name, check_parameter_value, parameter_doc, parameter_unit
from .._params import STATIC_OPTIONS, Design, ParameterError, get_param, preset, set_params
from .._validation import ConfigError, parse_toml, read_text, unknown_key
from . import engine, plan

__all__ = ["SweepConfig", "SweepConfigError", "CYCLES_KEY", "FORMAT_VERSION", "parse_config", "load_config",
           "PosteriorSpec", "attach_posterior", "DEFAULT_DRAWS"]

FORMAT_VERSION = 2
CYCLES_KEY = "cycles"  # a pseudo-parameter: the number of drive cycles of a variant
KINDS = ("grid", "variants", "sample")
STATIC_CHOICES = tuple(STATIC_OPTIONS)  # string-valued base options (mode switches), listed once in _params

_SECTION_KEYS = {
    "sweep": {"name", "preset", "cycles", "transient", "chunk", "description"},
    "solver": set(engine.SOLVER_KEYS),
    "sample": {"method", "n", "seed", "ranges"},
    "posterior": {"source", "draws", "seed"},
}
_TOP_KEYS = {"sweep", "base", "grid", "variants", "sample", "solver", "posterior"}
DEFAULT_DRAWS = 100  # [posterior] draws per variant when not given
_RANGE_KEYS = {"start", "stop", "num", "scale"}
_SAMPLE_KEYS = {"low", "high", "scale"}


class SweepConfigError(ConfigError, ParameterError):
    """An invalid sweep configuration: the message names the file, the key and the allowed range."""


def unit(name):
    return "1" if name == CYCLES_KEY else parameter_unit(name)


def doc(name):
    return "number of drive cycles simulated" if name == CYCLES_KEY else parameter_doc(name)


def _frozen(a, dtype=float):
    a = np.array(a, dtype=dtype)
    a.flags.writeable = False
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class SweepConfig:
    """A parsed, validated sweep: the variant table and everything needed to run it (immutable)."""

    path: str
    source: str                      # the TOML text (stored in the result's attrs)
    name: str
    preset: str
    base: dict[str, Any]             # fixed overrides of the preset
    kind: str                        # "grid", "variants" or "sample"
    names: tuple[str, ...]           # varied parameters (dotted, aliases included), in order
    values: dict[str, np.ndarray]    # name -> (n,) values per variant
    grid_axes: dict[str, np.ndarray]  # for kind "grid": name -> axis values
    cycles: np.ndarray               # (n,) int cycles per variant
    transient: int
    chunk: int | None
    settings: Any                    # the engine's SolverSettings
    design: Design                   # batched base design with the variants applied, numpy leaves (n,)
    posterior: Any = None            # a PosteriorSpec: every variant also under its draws ([posterior])

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen: set once, here)
        set_("names", tuple(self.names))
        set_("values", {k: _frozen(v) for k, v in self.values.items()})
        set_("grid_axes", {k: _frozen(v) for k, v in self.grid_axes.items()})
        set_("cycles", _frozen(self.cycles, np.int64))
        set_("base", dict(self.base))
        if self.kind not in KINDS:
            raise SweepConfigError(self.path, "sections", f"kind {self.kind!r} must be one of {', '.join(KINDS)}")
        if self.transient < 0:
            raise SweepConfigError(self.path, "[sweep] key 'transient'", f"{self.transient!r} must be an integer >= 0")
        if self.chunk is not None and self.chunk < 1:
            raise SweepConfigError(self.path, "[sweep] key 'chunk'", f"{self.chunk!r} must be an integer >= 1")
        if self.cycles.ndim != 1 or self.cycles.size == 0 or np.any(self.cycles <= self.transient):
            raise SweepConfigError(self.path, CYCLES_KEY, f"cycles must be integers > transient = {self.transient}")
        n = self.cycles.shape[0]
        if any(v.shape != (n,) for v in self.values.values()):
            raise SweepConfigError(self.path, f"[{self.kind}]", f"every parameter needs {n} values, one per variant")

    @property
    def n_variants(self):
        return int(self.cycles.shape[0])

    @property
    def max_cycles(self):
        return int(np.max(self.cycles))

    def normalized(self):
        """A JSON-able description of exactly what is computed (hashed for the chunk store)."""
        out = dict(
            format=FORMAT_VERSION, preset=self.preset, base={k: _jsonable(v) for k, v in self.base.items()},
            kind=self.kind, names=list(self.names), values={k: v.tolist() for k, v in self.values.items()},
            grid_axes={k: v.tolist() for k, v in self.grid_axes.items()}, cycles=self.cycles.tolist(),
            transient=self.transient, settings=self.settings.as_dict())
        if self.posterior is not None:  # absent without one: the hash of a plain sweep is unchanged
            out["posterior"] = self.posterior.normalized()
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class PosteriorSpec:
    """A sweep's ``[posterior]``: every variant also runs under ``draws`` draws of a calibration's
    posterior (``calibrate.posterior``; lane b * draws + s: variant b, draw s)."""

    source: str      # as given: a preset with a shipped posterior, or a posterior file
    draws: int       # draws per variant
    seed: int        # which draws, when fewer than the posterior holds
    posterior: Any   # the Posterior, reduced to those draws

    def normalized(self):
        """What the results depend on (hashed): the draws themselves, not where the file lies."""
        import hashlib

        post = self.posterior
        digest = hashlib.sha256(np.ascontiguousarray(post.draws, dtype=float).tobytes()).hexdigest()
        return dict(draws=self.draws, seed=self.seed, names=list(post.names), method=post.method,
                    draws_sha256=digest)

    @property
    def sets(self):
        """The dotted parameters every draw sets (the damping ratio sets friction.bristle_damping)."""
        from ..calibrate.problem import BRISTLE_DAMPING_RATIO

        names = set(self.posterior.names)
        return names | ({"friction.bristle_damping"} if BRISTLE_DAMPING_RATIO in names else set())


def attach_posterior(cfg: SweepConfig, source, draws=None, seed=None, *, where="[posterior]",
                     base_dir=None) -> SweepConfig:
    """``cfg`` with every variant also under ``draws`` (default ``DEFAULT_DRAWS``, at most the
    posterior's count) draws of the posterior ``source`` (``uncertainty.resolve_posterior``: a file,
    relative to ``base_dir``, or a preset name), chosen with ``seed``. Refused (``SweepConfigError``
    naming ``where``) if the source cannot be read, ``draws`` is out of range, or the sweep varies or
    fixes a value the draws set."""
    from ..uncertainty import resolve_posterior

    path = cfg.path
    if not isinstance(source, str) or not source:
        _fail(path, f"{where} key 'source'", f"{source!r} must be a preset name or a posterior file (a string)")
    try:
        post = resolve_posterior(source, base_dir=base_dir)
    except (OSError, ValueError) as exc:
        _fail(path, f"{where} key 'source'", str(exc))
    draws = min(DEFAULT_DRAWS, post.n_draws) if draws is None else draws
    if not isinstance(draws, int) or isinstance(draws, bool) or not 1 <= draws <= post.n_draws:
        _fail(path, f"{where} key 'draws'", f"{draws!r} is outside the allowed range [1, {post.n_draws}] "
                                           f"(the posterior holds {post.n_draws} draws)")
    seed = 0 if seed is None else seed
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        _fail(path, f"{where} key 'seed'", f"{seed!r} must be an integer >= 0")
    spec = PosteriorSpec(source=source, draws=draws, seed=seed, posterior=post.predictive(draws, seed))
    clash = sorted(spec.sets & (set(cfg.names) | set(cfg.base)))
    if clash:
        section = "[base]" if clash[0] in cfg.base else f"[{cfg.kind}]"
        _fail(path, f"{section} key {clash[0]!r}", f"is set by every draw of the posterior {source!r} "
                                                   f"({', '.join(sorted(spec.sets))}): a sweep under a posterior "
                                                   "cannot also vary or fix it")
    return dataclasses.replace(cfg, posterior=spec)


def _jsonable(v):
    return v if isinstance(v, str) else float(v)


def _fail(path, where, msg):
    raise SweepConfigError(path, where, msg)


def _keys(path, section, table, allowed):
    for key in table:
        if key not in allowed:
            raise unknown_key(path, f"{section} key {key!r}", key, allowed)


def _flatten(table, prefix=""):
    """Flatten TOML dotted-key nesting ({"mechanics": {"slider_mass": ...}}) into dotted names."""
    out = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and not (set(value) & (_RANGE_KEYS | _SAMPLE_KEYS)):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _check_name(path, section, name, *, allow_cycles=True):
    if not (allow_cycles and name == CYCLES_KEY):
        check_parameter_name(path, f"[{section}] key {name!r}", name)


def _check_range(path, where, name, values):
    if name != CYCLES_KEY:
        check_parameter_value(path, where, name, values)


def _integer(path, where, value, lo, what):
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        _fail(path, where, f"{value!r} must be {what}")
    return value


def _number_list(path, where, value):
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        _fail(path, where, f"expected a number or a list of numbers, got {value!r}")
    items = value if isinstance(value, list) else [value]
    if not items:
        _fail(path, where, "the list of values is empty")
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            _fail(path, where, f"expected numbers, got {v!r}")
    return np.asarray(items, dtype=float)


def _scale(path, where, spec, lo_key, hi_key):
    scale = spec.get("scale", "linear")
    if scale not in ("linear", "log"):
        _fail(path, where, f"scale = {scale!r} must be 'linear' or 'log'")
    if scale == "log" and (spec[lo_key] <= 0 or spec[hi_key] <= 0):
        _fail(path, where, f"scale = 'log' needs {lo_key} and {hi_key} > 0")
    return scale


def _axis(path, where, value):
    """Grid axis: a list of numbers, or {start, stop, num[, scale = 'linear' | 'log']}."""
    if not isinstance(value, dict):
        return _number_list(path, where, value)
    if set(value) - _RANGE_KEYS or not {"start", "stop", "num"} <= set(value):
        _fail(path, where, "a range needs exactly start, stop, num and optionally scale = 'linear' or 'log'")
    start, stop = (_number_list(path, where, value[k])[0] for k in ("start", "stop"))
    num = value["num"]
    if not isinstance(num, int) or isinstance(num, bool) or num < 1:
        _fail(path, where, f"num = {num!r} must be a positive integer")
    return plan.axis(start, stop, num, _scale(path, where, dict(value, start=start, stop=stop), "start", "stop"))


def _check_cycles(path, where, values, transient):
    for v in np.asarray(values, dtype=float):
        if v != int(v) or v <= transient:
            _fail(path, where, f"cycles = {v:g} must be an integer > transient = {transient}")


def _base(path, doc, base_design):
    base = {}
    for key, value in _flatten(doc.get("base", {})).items():
        where = f"[base] key {key!r}"
        if key in STATIC_CHOICES:
            if not isinstance(value, str):
                _fail(path, where, f"expected a string, got {value!r}")
            base[key] = value
            continue
        _check_name(path, "base", key, allow_cycles=False)
        arr = _number_list(path, where, value)
        if arr.size != 1:
            _fail(path, where, "a base value must be one number")
        _check_range(path, where, key, arr)
        base[key] = float(arr[0])
    try:
        return base, set_params(base_design, **base)
    except ParameterError as exc:
        _fail(path, "[base]", str(exc))


def _grid(path, doc, transient):
    grid = _flatten(doc["grid"])
    if not grid:
        _fail(path, "[grid]", "names no parameter")
    axes = {}
    for key, value in grid.items():
        _check_name(path, "grid", key)
        where = f"[grid] key {key!r}"
        axes[key] = _axis(path, where, value)
        if key == CYCLES_KEY:
            _check_cycles(path, where, axes[key], transient)
        _check_range(path, where, key, axes[key])
    return plan.grid_values(axes), axes


def _variants(path, doc, transient, default_cycles, base_design):
    rows = doc["variants"]
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        _fail(path, "[[variants]]", "must be an array of tables, one per variant")
    rows = [_flatten(r) for r in rows]
    names = list(dict.fromkeys(k for r in rows for k in r))
    for key in names:
        _check_name(path, "variants", key)
    values = {}
    for key in names:
        col = []
        for i, r in enumerate(rows):
            where = f"[[variants]] #{i + 1} key {key!r}"
            if key in r:
                v = _number_list(path, where, r[key])
                if v.size != 1:
                    _fail(path, where, "a variant's value must be one number")
                col.append(v[0])
            else:
                col.append(default_cycles if key == CYCLES_KEY else float(get_param(base_design, key)))
            if key == CYCLES_KEY:
                _check_cycles(path, where, [col[-1]], transient)
            _check_range(path, where, key, [col[-1]])
        values[key] = np.asarray(col, dtype=float)
    return values


def _sample(path, doc):
    sample = doc["sample"]
    _keys(path, "[sample]", sample, _SECTION_KEYS["sample"])
    method = sample.get("method", "lhs")
    if method not in plan.SAMPLE_METHODS:
        _fail(path, "[sample] key 'method'", f"{method!r} must be 'lhs' or 'random'")
    n = _integer(path, "[sample] key 'n'", sample.get("n"), 1, "a positive integer")
    seed = sample.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        _fail(path, "[sample] key 'seed'", f"{seed!r} must be an integer")
    ranges = _flatten(sample.get("ranges", {}))
    if not ranges:
        _fail(path, "[sample.ranges]", "names no parameter")
    specs = {}
    for key, spec in ranges.items():
        _check_name(path, "sample.ranges", key, allow_cycles=False)
        where = f"[sample.ranges] key {key!r}"
        if isinstance(spec, list):
            spec = dict(low=spec[0], high=spec[1]) if len(spec) == 2 else None
        if not isinstance(spec, dict) or set(spec) - _SAMPLE_KEYS or not {"low", "high"} <= set(spec):
            _fail(path, where, "expected [low, high] or {low, high[, scale = 'linear' | 'log']}")
        lo, hi = (_number_list(path, where, spec[k])[0] for k in ("low", "high"))
        _check_range(path, where, key, [lo, hi])
        specs[key] = (lo, hi, _scale(path, where, dict(spec, low=lo, high=hi), "low", "high"))
    return plan.sample_values(method, n, seed, specs)


def _sweep_error(exc: ConfigError) -> SweepConfigError:
    if isinstance(exc, SweepConfigError):
        return exc
    return SweepConfigError(exc.file, exc.key, exc.message, value=exc.value, allowed=exc.allowed)


def parse_config(source: str, path: str = "<string>") -> SweepConfig:
    """Parse and validate a sweep configuration (TOML text). Nothing is executed or computed."""
    try:
        return _parse(source, str(path))
    except ConfigError as exc:
        raise _sweep_error(exc) from None


def load_config(path) -> SweepConfig:
    """Read and validate a sweep configuration file (data only: parsed with tomllib)."""
    try:
        source = read_text(path)
    except ConfigError as exc:
        raise _sweep_error(exc) from None
    return parse_config(source, str(path))


def _parse(source, path):
    doc = parse_toml(source, path)
    for key in doc:
        if key not in _TOP_KEYS:
            raise unknown_key(path, f"top-level key {key!r}", key, _TOP_KEYS, what="section")
    sweep = doc.get("sweep", {})
    if not isinstance(sweep, dict):
        _fail(path, "[sweep]", "must be a table")
    _keys(path, "[sweep]", sweep, _SECTION_KEYS["sweep"])
    for key in ("name", "description"):
        if not isinstance(sweep.get(key, ""), str):
            _fail(path, f"[sweep] key {key!r}", f"{sweep[key]!r} is not a string")
    name = sweep.get("name", Path(path).stem)
    preset_name = sweep.get("preset", "paper")
    try:
        base_design = preset(preset_name)
    except ParameterError as exc:
        _fail(path, "[sweep] key 'preset'", str(exc))
    transient = _integer(path, "[sweep] key 'transient'", sweep.get("transient", 1), 0, "an integer >= 0")
    default_cycles = sweep.get("cycles", 10)
    if not isinstance(default_cycles, int) or isinstance(default_cycles, bool) or default_cycles <= transient:
        _fail(path, "[sweep] key 'cycles'", f"{default_cycles!r} must be an integer > transient = {transient}")
    chunk = _integer(path, "[sweep] key 'chunk'", sweep.get("chunk", 0), 0, "an integer >= 0 (0 = automatic)")

    solver = doc.get("solver", {})
    _keys(path, "[solver]", solver, _SECTION_KEYS["solver"])
    for key, value in solver.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            _fail(path, f"[solver] key {key!r}", f"{value!r} must be a number > 0")
    settings = engine.SolverSettings(**{k: float(v) for k, v in solver.items()})

    base, base_design = _base(path, doc, base_design)
    kinds = [k for k in KINDS if k in doc]
    if len(kinds) != 1:
        _fail(path, "sections", "give exactly one of [grid], [[variants]] or [sample] "
                                f"(found {', '.join(kinds) or 'none'})")
    kind = kinds[0]
    grid_axes = {}
    if kind == "grid":
        values, grid_axes = _grid(path, doc, transient)
    elif kind == "variants":
        values = _variants(path, doc, transient, default_cycles, base_design)
    else:
        values = _sample(path, doc)
    names = list(values)
    n_variants = len(next(iter(values.values())))
    cycles = values.pop(CYCLES_KEY, None)
    cycles = np.full(n_variants, default_cycles, dtype=np.int64) if cycles is None else cycles.astype(np.int64)
    if kind != "grid":
        names = [k for k in names if k != CYCLES_KEY] + ([CYCLES_KEY] if CYCLES_KEY in names else [])
    try:
        design = plan.batched_design(base_design, values, n_variants)
    except ParameterError as exc:
        raise SweepConfigError(path, f"[{kind}]", str(exc)) from None
    cfg = SweepConfig(path=path, source=source, name=name, preset=preset_name, base=base, kind=kind,
                      names=names, values=values, grid_axes=grid_axes, cycles=cycles, transient=transient,
                      chunk=chunk or None, settings=settings, design=design)
    if "posterior" in doc:
        table = doc["posterior"]
        if not isinstance(table, dict):
            _fail(path, "[posterior]", "must be a table")
        _keys(path, "[posterior]", table, _SECTION_KEYS["posterior"])
        if "source" not in table:
            _fail(path, "[posterior]", "needs source = a preset with a shipped posterior (zhao2018) or a posterior file")
        cfg = attach_posterior(cfg, table["source"], table.get("draws"), table.get("seed"),
                               base_dir=Path(path).parent)
    return cfg

