"""Running a sweep: plan the chunks, compute the missing ones, assemble and write the dataset.

``run_sweep`` splits the variants into equal chunks that all run through one compiled program
(``engine``, sharded over the local devices), saves every finished chunk atomically in the chunk
store, and writes the netCDF file. Killed and restarted, it computes only the missing chunks.
With several processes (``jax.distributed``), chunk i goes to process i mod N; process 0 waits
for all chunks, then writes the file.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

from .._metrics import FAILED, NO_STICK_SLIP, NOT_STEADY
from .._validation import check_writable
from . import engine
from .config import SweepConfig, load_config
from .dataset import build_dataset, open_if_current, versions, write_netcdf
from .plan import lanes_config, make_plan
from .store import ChunkStore

def config_hash(cfg: SweepConfig, schedule, chunk: int, precision: str) -> str:
    # the result fields are hashed too: a store or dataset written before a field was added is not current
    blob = json.dumps(dict(config=cfg.normalized(), schedule=schedule, chunk=chunk,
                           precision=precision, fields=list(engine.RESULT_FIELDS), **versions()), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _default_progress():
    return not os.environ.get("CI") and sys.stderr.isatty()


def peak_rss_bytes():
    """Peak resident memory of this process (bytes; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def default_out(cfg: SweepConfig) -> Path:
    return Path(cfg.path).with_suffix(".nc")


def run_sweep(config, out=None, *, chunk=None, fresh=False, progress=None, process_id=0, num_processes=1,
              devices=None, log=None, keep_parts=False, wait_timeout=3600.0):
    """Run (or resume) a sweep and write its netCDF file; returns (dataset, summary dict).

    ``config``: a path or a ``SweepConfig``. ``process_id``/``num_processes`` split the chunks
    between processes (chunk i goes to process i mod num_processes); every process writes its
    chunks to the shared store, and process 0 waits for all of them, then writes the file.
    The output is checked for writability (raising OSError) before anything is computed.
    """
    import jax

    log = log or (lambda msg: print(msg, file=sys.stderr))
    cfg = config if isinstance(config, SweepConfig) else load_config(config)
    out = Path(out) if out is not None else default_out(cfg)
    check_writable(out, make_parents=True)  # before anything is computed
    precision = "float64" if jax.config.jax_enable_x64 else "float32"
    devs = jax.local_devices() if devices is None else devices
    lanes = lanes_config(cfg)  # the variants, and with a posterior each variant under every draw
    plan = make_plan(lanes, len(devs), chunk, num_processes)
    h = config_hash(cfg, plan.schedule, plan.size, precision)

    if not fresh:
        old = open_if_current(out, h)
        if old is not None:
            log(f"msidm sweep: {out} is up to date (config hash {h[:12]})")
            draws = old["status_draws"].values if "status_draws" in old else None
            return old, {"up_to_date": True, "out": str(out), "n_variants": cfg.n_variants,
                         **status_counts(old["status"].values, draws)}
    store = ChunkStore(out, h, plan.n_chunks, engine.RESULT_FIELDS, log=log)
    if process_id == 0:
        store.open(fresh)
    else:
        _wait_for(store.is_open, wait_timeout)
    mine = [i for i in range(plan.n_chunks) if i % num_processes == process_id]
    done = store.done()
    todo = [i for i in mine if i not in done]
    runner = engine.SweepEngine(plan.schedule, lanes.max_cycles, lanes.transient, lanes.settings, plan.size,
                                engine.mesh(devs))
    show = _default_progress() if progress is None else progress
    from tqdm import tqdm

    bar = tqdm(total=sum(plan.n_lanes(i) for i in mine), unit="variant",
               initial=sum(plan.n_lanes(i) for i in mine if i in done),
               disable=not show, desc=cfg.name, dynamic_ncols=True)
    t_compile = t_run = 0.0
    computed = 0
    try:
        for i in todo:
            t0 = time.perf_counter()
            res = runner(*plan.chunk_inputs(lanes, i))
            dt = time.perf_counter() - t0
            if computed == 0:
                t_compile = dt  # the first chunk includes compilation
            else:
                t_run += dt
            computed += 1
            store.save(i, {k: v[: plan.n_lanes(i)] for k, v in res.items()})
            bar.update(plan.n_lanes(i))
    finally:
        bar.close()
    summary = dict(out=str(out), n_variants=cfg.n_variants, lanes=lanes.n_variants, chunk=plan.size,
                   n_chunks=plan.n_chunks, draws=0 if cfg.posterior is None else cfg.posterior.draws,
                   chunks_computed=computed, chunks_reused=len([i for i in mine if i in done]), devices=len(devs),
                   schedule=plan.schedule, first_chunk_s=t_compile, other_chunks_s=t_run,
                   peak_rss_bytes=peak_rss_bytes(), trace_count=runner.trace_count, config_hash=h,
                   process_id=process_id)
    if process_id != 0:
        return None, summary
    # Chunk files appear atomically, so existence means complete; then they are loaded and checked.
    _wait_for(store.all_written, wait_timeout if num_processes > 1 else 0.0)
    parts = [store.load(i) for i in range(plan.n_chunks)]
    if any(p is None for p in parts):
        raise RuntimeError(f"{store.dir}: chunks missing after the run")
    result = {k: plan.unsort(np.concatenate([p[k] for p in parts])[: lanes.n_variants]) for k in engine.RESULT_FIELDS}
    ds = build_dataset(cfg, result, plan.schedule, h, precision)
    write_netcdf(ds, out)
    if not keep_parts:
        store.remove()
    n = cfg.n_variants
    summary.update(status_counts(result["status"][:n], result["status"][n:] if cfg.posterior is not None else None))
    return ds, summary


def status_counts(status, draw_status=None) -> dict:
    """Variants that failed (no result), are not steady or lost stick-slip; with a posterior
    (``draw_status``: every variant's draw lanes) the draw lanes that failed or lost stick-slip too."""
    status = np.asarray(status)
    out = dict(failed=int(np.sum(np.isin(status, FAILED))), not_steady=int(np.sum(status == NOT_STEADY)),
               no_stick_slip=int(np.sum(status == NO_STICK_SLIP)))
    if draw_status is not None:
        d = np.asarray(draw_status)
        out.update(draw_lanes=int(d.size), draws_failed=int(np.sum(np.isin(d, FAILED))),
                   draws_no_stick_slip=int(np.sum(d == NO_STICK_SLIP)))
    return out


def _wait_for(cond, timeout, poll=0.2):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError("timed out waiting for the other processes' chunks")
        time.sleep(poll)
