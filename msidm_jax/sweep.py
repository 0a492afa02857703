"""Parameter sweeps: TOML configurations, chunked resumable runs, xarray/netCDF results.

A configuration names a base design and the variants (a Cartesian ``[grid]``, an explicit
``[[variants]]`` list, or a ``[sample]`` of random / Latin-hypercube points). ``run_sweep``
validates everything before computing, splits the variants into equal chunks that all run
through one compiled program (``_batch.batch_simulate``, sharded over the local devices),
writes every finished chunk atomically next to the output, and assembles an ``xarray.Dataset``
written to netCDF. Killed and restarted, it computes only the missing chunks; chunks written
under another configuration (its hash differs) are discarded, never reused. docs/sweeps.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import resource
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ._batch import SolverSettings
from ._params import ALIASES, PARAMETER_NAMES, Design, ParameterError, get_param, parameter_specs, preset, set_params

__all__ = ["SweepConfig", "SweepConfigError", "load_config", "parse_config", "run_sweep", "SweepEngine"]

FORMAT_VERSION = 2
_CHUNK_DELAY = float(os.environ.get("MSIDM_SWEEP_CHUNK_DELAY", "0") or 0)


class SweepConfigError(ParameterError):
    """An invalid sweep configuration: the message names the file, the key and the allowed range."""


CYCLES_KEY = "cycles"  # a pseudo-parameter: the number of drive cycles of a variant

_SPECS = dict(parameter_specs())
_SECTION_KEYS = {
    "sweep": {"name", "preset", "cycles", "transient", "chunk", "description"},
    "solver": {f.name for f in dataclasses.fields(SolverSettings)},
    "sample": {"method", "n", "seed", "ranges"},
}
_RANGE_KEYS = {"start", "stop", "num", "scale"}
_SAMPLE_KEYS = {"low", "high", "scale"}


def _unit(name):
    if name in ALIASES:
        return ALIASES[name].unit
    if name == CYCLES_KEY:
        return "1"
    return _SPECS[name].metadata["unit"]


def _doc(name):
    if name in ALIASES:
        return ALIASES[name].doc
    if name == CYCLES_KEY:
        return "number of drive cycles simulated"
    return _SPECS[name].metadata["doc"]


@dataclasses.dataclass
class SweepConfig:
    """A parsed, validated sweep: the variant table and everything needed to run it."""

    path: str
    source: str                      # the TOML text (stored in the result's attrs)
    name: str
    preset: str
    base: dict[str, Any]             # fixed overrides of the preset
    kind: str                        # "grid", "variants" or "sample"
    names: list[str]                 # varied parameters (dotted, aliases included), in order
    values: dict[str, np.ndarray]    # name -> (n,) values per variant
    grid_axes: dict[str, np.ndarray]  # for kind "grid": name -> axis values
    cycles: np.ndarray               # (n,) int cycles per variant
    transient: int
    chunk: int | None
    settings: Any                    # _batch.SolverSettings
    design: Design = None            # batched base design with the variants applied, numpy leaves (n,)

    @property
    def n_variants(self):
        return int(self.cycles.shape[0])

    @property
    def max_cycles(self):
        return int(np.max(self.cycles))

    def normalized(self):
        """A JSON-able description of exactly what is computed (hashed for the chunk store)."""
        return dict(
            format=FORMAT_VERSION, preset=self.preset, base={k: _jsonable(v) for k, v in self.base.items()},
            kind=self.kind, names=self.names, values={k: v.tolist() for k, v in self.values.items()},
            grid_axes={k: v.tolist() for k, v in self.grid_axes.items()}, cycles=self.cycles.tolist(),
            transient=self.transient, settings=self.settings.as_dict())


def _jsonable(v):
    return v if isinstance(v, str) else float(v)


def _fail(path, where, msg):
    raise SweepConfigError(f"{path}: {where}: {msg}")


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
    if name in ALIASES or name in _SPECS or (allow_cycles and name == CYCLES_KEY):
        return
    group, _, field = name.partition(".")
    close = [n for n in (*PARAMETER_NAMES, *ALIASES) if n.endswith("." + field) or n.startswith(group + ".")]
    hint = f"; did you mean {', '.join(close[:4])}?" if close else "; `msidm params` lists the names"
    _fail(path, f"[{section}] key {name!r}", f"unknown parameter{hint}")


def _range_text(name):
    if name in ALIASES:
        return f"(0, {ALIASES[name].hi:g}] {ALIASES[name].unit}"
    if name == CYCLES_KEY:
        return "integers > transient"
    lo, hi, lo_open, hi_open = _SPECS[name].metadata["range"]
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'} {_unit(name)}".rstrip()


def _check_range(path, where, name, values):
    arr = np.asarray(values, dtype=float)
    if name == CYCLES_KEY:
        return
    if name in ALIASES:
        lo, hi, lo_open, hi_open = ALIASES[name].lo, ALIASES[name].hi, True, False
    else:
        lo, hi, lo_open, hi_open = _SPECS[name].metadata["range"]
    bad = ~np.isfinite(arr)
    bad |= (arr <= lo) if lo_open else (arr < lo)
    bad |= (arr >= hi) if hi_open else (arr > hi)
    if np.any(bad):
        _fail(path, where, f"{name} = {arr[bad].flat[0]:g} {_unit(name)} is outside the allowed range "
                           f"{_range_text(name)}")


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


def _axis(path, where, value):
    """Grid axis: a list of numbers, or {start, stop, num[, scale = 'linear' | 'log']}."""
    if isinstance(value, dict):
        extra = set(value) - _RANGE_KEYS
        if extra or not {"start", "stop", "num"} <= set(value):
            _fail(path, where, "a range needs exactly start, stop, num and optionally scale = 'linear' or 'log'")
        start, stop = (_number_list(path, where, value[k])[0] for k in ("start", "stop"))
        num = value["num"]
        if not isinstance(num, int) or isinstance(num, bool) or num < 1:
            _fail(path, where, f"num = {num!r} must be a positive integer")
        scale = value.get("scale", "linear")
        if scale == "linear":
            return np.linspace(start, stop, num)
        if scale == "log":
            if start <= 0 or stop <= 0:
                _fail(path, where, "scale = 'log' needs start and stop > 0")
            return np.geomspace(start, stop, num)
        _fail(path, where, f"scale = {scale!r} must be 'linear' or 'log'")
    return _number_list(path, where, value)


def parse_config(source: str, path: str = "<string>") -> SweepConfig:
    """Parse and validate a sweep configuration (TOML text). Nothing is executed or computed."""
    try:
        doc = tomllib.loads(source)
    except tomllib.TOMLDecodeError as exc:
        raise SweepConfigError(f"{path}: malformed TOML: {exc}") from None
    known = {"sweep", "base", "grid", "variants", "sample", "solver"}
    for key in doc:
        if key not in known:
            _fail(path, f"top-level key {key!r}", f"unknown section; allowed: {', '.join(sorted(known))}")
    sweep = doc.get("sweep", {})
    if not isinstance(sweep, dict):
        _fail(path, "[sweep]", "must be a table")
    for key in sweep:
        if key not in _SECTION_KEYS["sweep"]:
            _fail(path, f"[sweep] key {key!r}", f"unknown key; allowed: {', '.join(sorted(_SECTION_KEYS['sweep']))}")
    name = str(sweep.get("name", Path(path).stem))
    preset_name = sweep.get("preset", "paper")
    try:
        base_design = preset(preset_name)
    except ParameterError as exc:
        _fail(path, "[sweep] key 'preset'", str(exc))
    transient = sweep.get("transient", 1)
    if not isinstance(transient, int) or isinstance(transient, bool) or transient < 0:
        _fail(path, "[sweep] key 'transient'", f"{transient!r} must be an integer >= 0")
    default_cycles = sweep.get("cycles", 10)
    if not isinstance(default_cycles, int) or isinstance(default_cycles, bool) or default_cycles <= transient:
        _fail(path, "[sweep] key 'cycles'", f"{default_cycles!r} must be an integer > transient = {transient}")
    chunk = sweep.get("chunk")
    if chunk is not None and (not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 0):
        _fail(path, "[sweep] key 'chunk'", f"{chunk!r} must be an integer >= 0 (0 = automatic)")
    chunk = chunk or None

    solver = doc.get("solver", {})
    for key, value in solver.items():
        if key not in _SECTION_KEYS["solver"]:
            _fail(path, f"[solver] key {key!r}", f"unknown key; allowed: {', '.join(sorted(_SECTION_KEYS['solver']))}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            _fail(path, f"[solver] key {key!r}", f"{value!r} must be a number > 0")
    settings = SolverSettings(**{k: float(v) for k, v in solver.items()})

    # Base overrides: numbers for numeric parameters, strings for the two static choices.
    base = {}
    for key, value in _flatten(doc.get("base", {})).items():
        where = f"[base] key {key!r}"
        if key in ("mechanics.spring_arrangement", "drive.waveform"):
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
        base_design = set_params(base_design, **_to_stored(base))
    except ParameterError as exc:
        _fail(path, "[base]", str(exc))

    kinds = [k for k in ("grid", "variants", "sample") if k in doc]
    if len(kinds) != 1:
        _fail(path, "sections", "give exactly one of [grid], [[variants]] or [sample] "
                                f"(found {', '.join(kinds) or 'none'})")
    kind = kinds[0]
    values: dict[str, np.ndarray] = {}
    grid_axes: dict[str, np.ndarray] = {}
    if kind == "grid":
        grid = _flatten(doc["grid"])
        if not grid:
            _fail(path, "[grid]", "names no parameter")
        for key, value in grid.items():
            _check_name(path, "grid", key)
            where = f"[grid] key {key!r}"
            axis = _axis(path, where, value)
            if key == CYCLES_KEY:
                _check_cycles(path, where, axis, transient)
            _check_range(path, where, key, axis)
            grid_axes[key] = axis
        mesh = np.meshgrid(*grid_axes.values(), indexing="ij")
        values = {k: m.ravel() for k, m in zip(grid_axes, mesh)}
    elif kind == "variants":
        rows = doc["variants"]
        if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
            _fail(path, "[[variants]]", "must be an array of tables, one per variant")
        rows = [_flatten(r) for r in rows]
        names = list(dict.fromkeys(k for r in rows for k in r))
        for key in names:
            _check_name(path, "variants", key)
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
                    col.append(default_cycles if key == CYCLES_KEY else _stored_value(base_design, key))
                if key == CYCLES_KEY:
                    _check_cycles(path, where, [col[-1]], transient)
                _check_range(path, where, key, [col[-1]])
            values[key] = np.asarray(col, dtype=float)
    else:
        sample = doc["sample"]
        for key in sample:
            if key not in _SECTION_KEYS["sample"]:
                _fail(path, f"[sample] key {key!r}", f"unknown key; allowed: {', '.join(sorted(_SECTION_KEYS['sample']))}")
        method = sample.get("method", "lhs")
        if method not in ("lhs", "random"):
            _fail(path, "[sample] key 'method'", f"{method!r} must be 'lhs' or 'random'")
        n = sample.get("n")
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            _fail(path, "[sample] key 'n'", f"{n!r} must be a positive integer")
        seed = sample.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool):
            _fail(path, "[sample] key 'seed'", f"{seed!r} must be an integer")
        ranges = _flatten(sample.get("ranges", {}))
        if not ranges:
            _fail(path, "[sample.ranges]", "names no parameter")
        rng = np.random.default_rng(seed)
        d = len(ranges)
        if method == "lhs":
            u = (rng.permuted(np.tile(np.arange(n), (d, 1)), axis=1).T + rng.random((n, d))) / n
        else:
            u = rng.random((n, d))
        for j, (key, spec) in enumerate(ranges.items()):
            _check_name(path, "sample.ranges", key, allow_cycles=False)
            where = f"[sample.ranges] key {key!r}"
            if isinstance(spec, list):
                spec = dict(low=spec[0], high=spec[1]) if len(spec) == 2 else None
            if not isinstance(spec, dict) or set(spec) - _SAMPLE_KEYS or not {"low", "high"} <= set(spec):
                _fail(path, where, "expected [low, high] or {low, high[, scale = 'linear' | 'log']}")
            lo, hi = (_number_list(path, where, spec[k])[0] for k in ("low", "high"))
            _check_range(path, where, key, [lo, hi])
            scale = spec.get("scale", "linear")
            if scale == "log":
                if lo <= 0 or hi <= 0:
                    _fail(path, where, "scale = 'log' needs low and high > 0")
                values[key] = np.exp(np.log(lo) + u[:, j] * (np.log(hi) - np.log(lo)))
            elif scale == "linear":
                values[key] = lo + u[:, j] * (hi - lo)
            else:
                _fail(path, where, f"scale = {scale!r} must be 'linear' or 'log'")
    names = list(values)
    n_variants = len(next(iter(values.values())))
    cycles = values.pop(CYCLES_KEY, None)
    cycles = np.full(n_variants, default_cycles, dtype=np.int64) if cycles is None else cycles.astype(np.int64)
    if kind != "grid":
        names = [k for k in names if k != CYCLES_KEY] + ([CYCLES_KEY] if CYCLES_KEY in names else [])
    cfg = SweepConfig(path=str(path), source=source, name=name, preset=preset_name, base=base, kind=kind,
                      names=names, values=values, grid_axes=grid_axes, cycles=cycles, transient=transient,
                      chunk=chunk, settings=settings)
    cfg.design = _batched_design(cfg, base_design)
    return cfg


def _check_cycles(path, where, values, transient):
    for v in np.asarray(values, dtype=float):
        if v != int(v) or v <= transient:
            _fail(path, where, f"cycles = {v:g} must be an integer > transient = {transient}")


def _stored_value(design, name):
    return float(get_param(design, name))


def _to_stored(values):
    """The parameter values of a variant without the cycles pseudo-parameter (set_params maps aliases)."""
    return {k: v for k, v in values.items() if k != CYCLES_KEY}


def _batched_design(cfg, base_design):
    import jax

    n = cfg.n_variants
    design = jax.tree.map(lambda x: np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy(), base_design)
    stored = _to_stored(cfg.values)
    try:
        return set_params(design, **stored)
    except ParameterError as exc:
        raise SweepConfigError(f"{cfg.path}: [{cfg.kind}]: {exc}") from None


def load_config(path) -> SweepConfig:
    """Read and validate a sweep configuration file (data only: parsed with tomllib)."""
    path = Path(path)
    try:
        source = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SweepConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise SweepConfigError(f"{path}: not UTF-8 text: {exc}") from None
    return parse_config(source, str(path))


# ---------------------------------------------------------------------------------------------
# Engine: one compiled program for every chunk
# ---------------------------------------------------------------------------------------------

_RESULT_FIELDS = ("steps", "backward_slip", "steady_step", "mean_velocity", "status", "num_steps")


class SweepEngine:
    """Compiles ``batch_simulate`` once for a chunk size and runs chunks through it.

    ``trace_count`` counts how often the program was traced (a test asserts it stays 1).
    """

    def __init__(self, schedule, n_cycles, n_transient, settings, chunk, mesh=None):
        import jax

        from ._batch import batch_simulate

        self.schedule, self.n_cycles, self.chunk, self.mesh = schedule, n_cycles, chunk, mesh
        self.trace_count = 0

        def run(design, lane_cycles, counts):
            self.trace_count += 1
            return batch_simulate(design, schedule, n_cycles, lane_cycles=lane_cycles, n_transient=n_transient,
                                  settings=settings, mesh=mesh, counts=counts)

        self._fn = jax.jit(run)

    def __call__(self, design, lane_cycles, counts):
        import jax

        res = self._fn(design, lane_cycles, np.asarray(counts, dtype=np.int64))
        return {k: np.asarray(v) for k, v in zip(_RESULT_FIELDS, jax.device_get(tuple(
            getattr(res, f) for f in _RESULT_FIELDS)))}


def _slice_design(design, idx, size):
    """Lanes ``idx`` of a batched design, padded to ``size`` by repeating the last lane."""
    import jax

    def take(x):
        part = x[idx]
        if part.shape[0] < size:
            part = np.concatenate([part, np.repeat(part[-1:], size - part.shape[0], axis=0)])
        return part

    return jax.tree.map(take, design)


def auto_chunk(n_variants, schedule, n_devices, max_bytes=256 * 2**20, max_chunk=4096, n_processes=1):
    """Chunk size: each process's share if it fits, else the most lanes whose step tables fit in max_bytes."""
    per_lane = 8 * (3 * schedule.n_steps + 64)
    cap = max(n_devices, min(max_chunk, max_bytes // per_lane) // n_devices * n_devices)
    size = min(cap, int(math.ceil(n_variants / n_processes)))
    return int(math.ceil(size / n_devices) * n_devices)


# ---------------------------------------------------------------------------------------------
# Chunk store
# ---------------------------------------------------------------------------------------------

def _atomic_write(path: Path, write):
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


class ChunkStore:
    """Finished chunks of one sweep in ``<out>.parts/``, keyed by the configuration hash."""

    def __init__(self, out: Path, config_hash: str, n_chunks: int, log=print):
        self.dir = out.with_name(out.name + ".parts")
        self.hash, self.n_chunks, self.log = config_hash, n_chunks, log

    def _file(self, i):
        return self.dir / f"chunk_{i:06d}.npz"

    def open(self, fresh: bool):
        manifest = self.dir / "manifest.json"
        if self.dir.exists():
            old = None
            try:
                old = json.loads(manifest.read_text()).get("config_hash")
            except (OSError, ValueError):
                pass
            stale = list(self.dir.glob("chunk_*.npz"))
            if fresh or old != self.hash:
                if stale:
                    why = "--fresh" if fresh else f"the configuration changed (hash {str(old)[:12]} -> {self.hash[:12]})"
                    self.log(f"msidm sweep: discarding {len(stale)} chunk(s) in {self.dir}: {why}")
                for f in self.dir.iterdir():
                    f.unlink()
        self.dir.mkdir(parents=True, exist_ok=True)
        if not manifest.exists():
            _atomic_write(manifest, lambda fh: fh.write(json.dumps(
                {"config_hash": self.hash, "n_chunks": self.n_chunks}).encode()))

    def done(self):
        return {i for i in range(self.n_chunks) if self.load(i) is not None}

    def load(self, i):
        try:
            with np.load(self._file(i)) as z:
                if str(z["config_hash"]) != self.hash or int(z["index"]) != i:
                    return None
                return {k: z[k] for k in _RESULT_FIELDS}
        except (OSError, KeyError, ValueError, EOFError):
            return None  # missing or unreadable (never half-written: writes are atomic)

    def save(self, i, result):
        _atomic_write(self._file(i), lambda fh: np.savez(fh, config_hash=self.hash, index=i, **result))

    def remove(self):
        if self.dir.exists():
            for f in self.dir.iterdir():
                f.unlink()
            self.dir.rmdir()


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------

STATUS_FLAGS = {0: "ok", 2: "failed_non_finite_state"}


def versions():
    import diffrax
    import jax

    from . import __version__

    return {"msidm_jax_version": __version__, "jax_version": jax.__version__, "diffrax_version": diffrax.__version__,
            "numpy_version": np.__version__}


def config_hash(cfg: SweepConfig, schedule, chunk: int, precision: str) -> str:
    blob = json.dumps(dict(config=cfg.normalized(), schedule=dataclasses.asdict(schedule), chunk=chunk,
                           precision=precision, **versions()), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def build_dataset(cfg: SweepConfig, result: dict, schedule, chunk_hash: str, precision: str):
    """The sweep's xarray Dataset: one dim per grid parameter (or ``variant``), plus ``cycle``."""
    import xarray as xr

    n_cyc = result["steps"].shape[1]
    if cfg.kind == "grid":
        dims = list(cfg.grid_axes)
        shape = tuple(len(a) for a in cfg.grid_axes.values())
        coords = {k: (k, a, {"units": _unit(k), "long_name": _doc(k)}) for k, a in cfg.grid_axes.items()}
    else:
        dims = ["variant"]
        shape = (cfg.n_variants,)
        coords = {"variant": ("variant", np.arange(cfg.n_variants))}
        for k in cfg.names:
            vals = cfg.cycles if k == CYCLES_KEY else cfg.values[k]
            coords[k] = ("variant", vals, {"units": _unit(k), "long_name": _doc(k)})
    coords["cycle"] = ("cycle", np.arange(n_cyc), {"long_name": "drive cycle index (0 = first, transient)"})

    def var(key, per_cycle, attrs, dtype=None):
        a = result[key]
        a = a.reshape(shape + ((n_cyc,) if per_cycle else ()))
        return (dims + (["cycle"] if per_cycle else []), a if dtype is None else a.astype(dtype), attrs)

    flag_values = np.array(sorted(STATUS_FLAGS), dtype=np.int8)
    data = {
        "steps": var("steps", True, {"units": "m", "long_name": "net slider step of each cycle (NaN past the variant's cycles)"}),
        "backward_slip": var("backward_slip", True, {"units": "m", "long_name": "backward travel of the slider within each cycle"}),
        "steady_step": var("steady_step", False, {"units": "m", "long_name": "mean step over the cycles after the transient"}),
        "mean_velocity": var("mean_velocity", False, {"units": "m/s", "long_name": "mean slider velocity (steady step x frequency)"}),
        "status": var("status", False, {"long_name": "solver status", "flag_values": flag_values,
                                        "flag_meanings": " ".join(STATUS_FLAGS[int(v)] for v in flag_values)}, np.int8),
        "solver_steps": var("num_steps", False, {"units": "1", "long_name": "fixed RK4 steps taken (4 stages each)"}, np.int64),
    }
    attrs = {
        "title": f"msidm sweep {cfg.name}",
        "config_file": os.path.basename(cfg.path),
        "config_toml": cfg.source,
        # the variants' values are the coordinates; the hash covers them
        "config_normalized": json.dumps({k: v for k, v in cfg.normalized().items() if k not in ("values", "cycles")},
                                        sort_keys=True),
        "config_hash": chunk_hash,
        "preset": cfg.preset,
        "sweep_kind": cfg.kind,
        "n_variants": cfg.n_variants,
        "n_transient": cfg.transient,
        "precision": precision,
        "solver": "classical RK4, fixed phase-dependent steps per lane (msidm_jax._batch)",
        "solver_settings": json.dumps(cfg.settings.as_dict(), sort_keys=True),
        "schedule_steps_per_cycle": json.dumps(dataclasses.asdict(schedule), sort_keys=True),
        "Conventions": "CF-1.8",
        **versions(),
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def netcdf_engine():
    """netCDF4 (libnetcdf) when installed, else h5netcdf (needs h5py)."""
    try:
        import netCDF4  # noqa: F401

        return "netcdf4"
    except ImportError:
        return "h5netcdf"


def _default_progress():
    return not os.environ.get("CI") and sys.stderr.isatty()


def peak_rss_bytes():
    """Peak resident memory of this process (bytes; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def run_sweep(config, out=None, *, chunk=None, fresh=False, progress=None, process_id=0, num_processes=1,
              devices=None, log=None, keep_parts=False, wait_timeout=3600.0):
    """Run (or resume) a sweep and write its netCDF file; returns (dataset, summary dict).

    ``config``: a path or a ``SweepConfig``. ``process_id``/``num_processes`` split the chunks
    between processes (chunk i goes to process i mod num_processes); every process writes its
    chunks to the shared store, and process 0 waits for all of them, then writes the file.
    """
    import jax

    from ._batch import lane_mesh, lane_step_counts, make_schedule

    log = log or (lambda msg: print(msg, file=sys.stderr))
    cfg = config if isinstance(config, SweepConfig) else load_config(config)
    out = Path(out) if out is not None else Path(cfg.path).with_suffix(".nc")
    precision = "float64" if jax.config.jax_enable_x64 else "float32"
    devs = jax.local_devices() if devices is None else devices
    mesh = lane_mesh(devs) if len(devs) > 1 else None
    # Lock-step cost: a chunk runs as many steps as its neediest lane (the others idle exactly),
    # so variants are sorted by need and chunked in that order; one program serves all chunks.
    counts = lane_step_counts(cfg.design, cfg.settings)
    order = np.argsort(counts.sum(axis=0), kind="stable")
    schedule = make_schedule(cfg.design, cfg.settings, counts)
    size = chunk or cfg.chunk or auto_chunk(cfg.n_variants, schedule, len(devs), n_processes=num_processes)
    size = int(math.ceil(size / len(devs)) * len(devs))
    n_chunks = int(math.ceil(cfg.n_variants / size))
    h = config_hash(cfg, schedule, size, precision)

    if not fresh and out.exists():
        try:
            import xarray as xr

            with xr.open_dataset(out, engine=netcdf_engine()) as old:
                if old.attrs.get("config_hash") == h:
                    log(f"msidm sweep: {out} is up to date (config hash {h[:12]})")
                    return old.load(), {"up_to_date": True, "out": str(out)}
        except (OSError, ValueError):
            pass
    store = ChunkStore(out, h, n_chunks, log=log)
    if process_id == 0:
        store.open(fresh)
    else:
        _wait_for(lambda: (store.dir / "manifest.json").exists() and
                  json.loads((store.dir / "manifest.json").read_text()).get("config_hash") == h, wait_timeout)
    mine = [i for i in range(n_chunks) if i % num_processes == process_id]
    done = store.done()
    todo = [i for i in mine if i not in done]
    engine = SweepEngine(schedule, cfg.max_cycles, cfg.transient, cfg.settings, size, mesh)
    show = _default_progress() if progress is None else progress
    from tqdm import tqdm

    bar = tqdm(total=sum(min(size, cfg.n_variants - i * size) for i in mine), unit="variant",
               initial=sum(min(size, cfg.n_variants - i * size) for i in mine if i in done),
               disable=not show, desc=cfg.name, dynamic_ncols=True)
    t_compile = t_run = 0.0
    computed = 0
    try:
        for i in todo:
            i0, i1 = i * size, min((i + 1) * size, cfg.n_variants)
            idx = order[i0:i1]
            design = _slice_design(cfg.design, idx, size)
            lane_cycles = _slice_design(cfg.cycles, idx, size)
            t0 = time.perf_counter()
            res = engine(design, lane_cycles, _slice_design(counts.T, idx, size).T)
            dt = time.perf_counter() - t0
            if computed == 0:
                t_compile = dt  # the first chunk includes compilation
            else:
                t_run += dt
            computed += 1
            store.save(i, {k: v[: i1 - i0] for k, v in res.items()})
            bar.update(i1 - i0)
            if _CHUNK_DELAY:  # testing aid: widen the window in which a test kills the run
                time.sleep(_CHUNK_DELAY)
    finally:
        bar.close()
    summary = dict(out=str(out), n_variants=cfg.n_variants, chunk=size, n_chunks=n_chunks, chunks_computed=computed,
                   chunks_reused=len([i for i in mine if i in done]), devices=len(devs), schedule=dataclasses.asdict(schedule),
                   first_chunk_s=t_compile, other_chunks_s=t_run, peak_rss_bytes=peak_rss_bytes(),
                   trace_count=engine.trace_count, config_hash=h, process_id=process_id)
    if process_id != 0:
        return None, summary
    # Chunk files appear atomically, so existence means complete; then they are loaded and checked.
    _wait_for(lambda: all(store._file(i).exists() for i in range(n_chunks)), wait_timeout if num_processes > 1 else 0.0)
    parts = [store.load(i) for i in range(n_chunks)]
    if any(p is None for p in parts):
        raise RuntimeError(f"{store.dir}: chunks missing after the run")
    result = {}
    for k in _RESULT_FIELDS:
        sorted_values = np.concatenate([p[k] for p in parts])[: cfg.n_variants]
        result[k] = np.empty_like(sorted_values)
        result[k][order] = sorted_values  # back to the configuration's variant order
    ds = build_dataset(cfg, result, schedule, h, precision)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    try:
        ds.to_netcdf(tmp, engine=netcdf_engine())
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    if not keep_parts:
        store.remove()
    summary["failed"] = int(np.sum(result["status"] != 0))
    return ds, summary


def _wait_for(cond, timeout, poll=0.2):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError("timed out waiting for the other processes' chunks")
        time.sleep(poll)


# ---------------------------------------------------------------------------------------------
# Command line: msidm sweep CONFIG.toml [--out FILE.nc] [--chunk N] [--resume/--fresh]
# ---------------------------------------------------------------------------------------------

def add_sweep_parser(sub):
    """Register the ``sweep`` subcommand on the ``msidm`` subparsers."""
    import argparse

    w = sub.add_parser("sweep", help="run a parameter sweep from a TOML file into a netCDF file")
    w.add_argument("config", metavar="CONFIG.toml")
    w.add_argument("--out", metavar="FILE.nc", help="output file (default: CONFIG with .nc)")
    w.add_argument("--chunk", type=int, metavar="N", help="variants per chunk (default: automatic)")
    w.add_argument("--resume", dest="fresh", action="store_false", default=False,
                   help="reuse finished chunks of an interrupted run of the same configuration (default)")
    w.add_argument("--fresh", dest="fresh", action="store_true", help="discard finished chunks and start over")
    w.add_argument("--devices", type=int, metavar="N",
                   help="JAX CPU devices to shard chunks over (default: the number of CPU cores)")
    w.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar (default: on a terminal, off in CI)")
    w.add_argument("--coordinator", metavar="HOST:PORT", help="jax.distributed coordinator (multi-process runs)")
    w.add_argument("--num-processes", type=int, default=1)
    w.add_argument("--process-id", type=int, default=0)
    w.set_defaults(func=cmd_sweep)
    return w


def cmd_sweep(args):
    from .cli import UserError

    if args.chunk is not None and args.chunk < 1:
        raise UserError(f"--chunk = {args.chunk} must be at least 1")
    cfg = load_config(args.config)  # validates everything before JAX starts or anything runs
    import jax

    n_dev = args.devices or os.cpu_count() or 1
    try:
        jax.config.update("jax_num_cpu_devices", n_dev)  # must precede the backend's start-up
    except RuntimeError:
        pass
    jax.config.update("jax_enable_x64", True)
    pid, nproc = args.process_id, args.num_processes
    if nproc > 1:
        if not args.coordinator:
            raise UserError("--num-processes > 1 needs --coordinator HOST:PORT")
        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=nproc, process_id=pid)
        pid, nproc = jax.process_index(), jax.process_count()
    ds, summary = run_sweep(cfg, args.out, chunk=args.chunk, fresh=args.fresh, progress=args.progress,
                            process_id=pid, num_processes=nproc)
    if summary.get("up_to_date"):
        return 0
    msg = (f"msidm sweep: {summary['n_variants']} variants in {summary['n_chunks']} chunk(s) of {summary['chunk']} "
           f"on {summary['devices']} device(s); computed {summary['chunks_computed']}, reused {summary['chunks_reused']}; "
           f"first chunk (with compile) {summary['first_chunk_s']:.2f} s, other chunks {summary['other_chunks_s']:.2f} s; "
           f"peak memory {summary['peak_rss_bytes'] / 2**20:.0f} MiB")
    if pid == 0:
        msg += f"; {summary['failed']} failed; wrote {summary['out']}"
    print(msg, file=sys.stderr)
    return 0
