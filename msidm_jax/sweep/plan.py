"""The variants of a sweep and their chunks: grids, samples, the batched design, order and chunking.

Lock-step cost: a chunk runs as many steps as its neediest lane (the others idle exactly), so
variants are sorted by their own need and chunked in that order; one compiled program (sized by
the neediest lane of the whole sweep) serves all chunks.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._params import set_params
from . import engine

SAMPLE_METHODS = ("lhs", "random")


def axis(start, stop, num, scale="linear"):
    """A grid axis of ``num`` points, evenly spaced or (``scale = 'log'``) geometrically."""
    return np.geomspace(start, stop, num) if scale == "log" else np.linspace(start, stop, num)


def grid_values(axes: dict) -> dict:
    """The Cartesian product of the axes, as one (n,) column per name (row-major, first axis slowest)."""
    mesh = np.meshgrid(*axes.values(), indexing="ij")
    return {k: m.ravel() for k, m in zip(axes, mesh)}


def sample_values(method, n, seed, ranges: dict) -> dict:
    """n points in the box ``ranges`` (name -> (low, high, scale)): Latin hypercube (one point in each
    of n strata per parameter) or independent uniform, reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    d = len(ranges)
    if method == "lhs":
        u = (rng.permuted(np.tile(np.arange(n), (d, 1)), axis=1).T + rng.random((n, d))) / n
    else:
        u = rng.random((n, d))
    out = {}
    for j, (key, (lo, hi, scale)) in enumerate(ranges.items()):
        if scale == "log":
            out[key] = np.exp(np.log(lo) + u[:, j] * (np.log(hi) - np.log(lo)))
        else:
            out[key] = lo + u[:, j] * (hi - lo)
    return out


def batched_design(base_design, values: dict, n: int):
    """The base design with every numeric leaf of shape (n,) and the variants' values set
    (``set_params`` validates them and maps aliases)."""
    import jax

    design = jax.tree.map(lambda x: np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy(), base_design)
    return set_params(design, **values)


def lanes_config(cfg):
    """The lanes a sweep runs, as a configuration of its own: the variants, and with a posterior
    (``cfg.posterior``) after them every variant under each draw (variant b, draw s at lane
    n + b * S + s; ``uncertainty.draw_lanes``). Without one, ``cfg`` itself."""
    if cfg.posterior is None:
        return cfg
    import jax

    from ..uncertainty import draw_lanes

    s = cfg.posterior.draws
    drawn = draw_lanes(cfg.design, cfg.posterior.posterior)
    design = jax.tree.map(lambda a, b: np.concatenate([np.asarray(a, dtype=float), b]), cfg.design, drawn)

    def rep(v):
        return np.concatenate([v, np.repeat(v, s)])

    return dataclasses.replace(cfg, values={k: rep(v) for k, v in cfg.values.items()}, cycles=rep(cfg.cycles),
                               design=design, posterior=None)


def slice_lanes(tree, idx, size):
    """Lanes ``idx`` (leading axis) of a pytree of arrays, padded to ``size`` by repeating the last lane."""
    import jax

    def take(x):
        part = x[idx]
        if part.shape[0] < size:
            part = np.concatenate([part, np.repeat(part[-1:], size - part.shape[0], axis=0)])
        return part

    return jax.tree.map(take, tree)


def auto_chunk(n_variants, n_devices, max_bytes=256 * 2**20, max_chunk=4096, n_processes=1):
    """Chunk size: each process's share if it fits, else the most lanes that fit in max_bytes (at most max_chunk)."""
    cap = max(n_devices, min(max_chunk, max_bytes // engine.LANE_BYTES) // n_devices * n_devices)
    size = min(cap, int(math.ceil(n_variants / n_processes)))
    return int(math.ceil(size / n_devices) * n_devices)


@dataclasses.dataclass(frozen=True, eq=False)
class ChunkPlan:
    """Which variants run in which chunk, and through which compiled program."""

    order: np.ndarray    # (n,) variant indices sorted by need; chunk i runs order[i*size:(i+1)*size]
    schedule: dict       # the engine's static program description (engine.program)
    size: int            # lanes per chunk (a multiple of the device count)
    n_chunks: int
    n_variants: int

    def lanes(self, i):
        """(first, end) positions in ``order`` of chunk i."""
        return i * self.size, min((i + 1) * self.size, self.n_variants)

    def n_lanes(self, i):
        i0, i1 = self.lanes(i)
        return i1 - i0

    def chunk_inputs(self, cfg, i):
        """(design, lane_cycles) of chunk i, padded to the chunk size."""
        i0, i1 = self.lanes(i)
        idx = self.order[i0:i1]
        return slice_lanes(cfg.design, idx, self.size), slice_lanes(cfg.cycles, idx, self.size)

    def unsort(self, sorted_values):
        """Per-variant results back in the configuration's order, from chunk order."""
        out = np.empty_like(sorted_values)
        out[self.order] = sorted_values
        return out


def make_plan(cfg, n_devices, chunk=None, n_processes=1) -> ChunkPlan:
    order = np.argsort(engine.costs(cfg.design), kind="stable")
    schedule = engine.program(cfg.design)
    size = chunk or cfg.chunk or auto_chunk(cfg.n_variants, n_devices, n_processes=n_processes)
    size = int(math.ceil(size / n_devices) * n_devices)
    return ChunkPlan(order, schedule, size, int(math.ceil(cfg.n_variants / size)), cfg.n_variants)
