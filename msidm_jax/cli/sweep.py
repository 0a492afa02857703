"""``msidm sweep CONFIG.toml [--out FILE.nc] [--chunk N] [--resume | --fresh]``: a parameter sweep."""

from __future__ import annotations

import dataclasses
import os
import sys

from .._validation import enable_x64
from ._common import EXIT_CARE, EXIT_OK, UserError, add_posterior_options, finish, non_negative_int, positive_int


def add_parser(sub):
    """Register the ``sweep`` subcommand on the ``msidm`` subparsers."""
    w = sub.add_parser("sweep", help="run a parameter sweep from a TOML file into a netCDF file")
    w.add_argument("config", metavar="CONFIG.toml", help="sweep configuration (docs/sweeps.md)")
    w.add_argument("--out", metavar="FILE.nc", help="output file (default: CONFIG with .nc)")
    w.add_argument("--chunk", type=positive_int, metavar="N", help="variants per chunk (default: automatic)")
    w.add_argument("--resume", dest="fresh", action="store_false", default=False,
                   help="reuse finished chunks of an interrupted run of the same configuration (default)")
    w.add_argument("--fresh", dest="fresh", action="store_true", help="discard finished chunks and start over")
    add_posterior_options(w, "also run every variant under draws of a calibration's posterior and write each "
                             "variant's median and 5/25/75/95 %% quantiles over the draws (replaces the configuration's "
                             "[posterior] source; docs/sweeps.md)",
                          "posterior draws per variant, 1 to the posterior's count (default: [posterior] draws, else "
                          "100, sweep.config.DEFAULT_DRAWS); needs --posterior or a [posterior] section", seed=False)
    w.add_argument("--devices", type=positive_int, metavar="N",
                   help="JAX CPU devices to shard chunks over (default: the number of CPU cores)")
    w.add_argument("--coordinator", metavar="HOST:PORT", help="jax.distributed coordinator (multi-process runs)")
    w.add_argument("--num-processes", type=positive_int, default=1, metavar="N",
                   help="processes sharing the sweep, each started with its own --process-id (default 1; "
                        "more than 1 needs --coordinator)")
    w.add_argument("--process-id", type=non_negative_int, default=0, metavar="I",
                   help="this process's index, 0 to --num-processes - 1; process 0 writes the file (default 0)")
    w.set_defaults(func=cmd_sweep)
    return w


def outcome(summary):
    """(exit code, reason) for a finished sweep: 5 if any lane failed (status 1 or 2, no result:
    NaN in the file), else 0. Not-steady and no-stick-slip lanes are results of the sweep (counted
    in its summary line), not failures."""
    failed = summary.get("failed", 0)
    reasons = []
    if failed:
        reasons.append(f"{failed} of {summary['n_variants']} variant(s) failed (status 1 or 2: no result, "
                       f"NaN in {summary['out']})")
    if summary.get("draws_failed", 0):
        reasons.append(f"{summary['draws_failed']} of {summary['draw_lanes']} posterior draw lanes failed (NaN in "
                       "the *_draws variables; the quantiles are over the others)")
    return (EXIT_CARE, "; ".join(reasons)) if reasons else (EXIT_OK, None)


def cmd_sweep(args):
    from ..sweep import load_config, run_sweep

    if args.process_id >= args.num_processes:
        raise UserError(f"--process-id = {args.process_id} must be below --num-processes = {args.num_processes}")
    if args.num_processes > 1 and not args.coordinator:
        raise UserError("--num-processes > 1 needs --coordinator HOST:PORT")
    cfg = load_config(args.config)  # validates everything before JAX starts or anything runs
    if args.posterior is not None or args.draws is not None:
        from ..sweep.config import attach_posterior

        if args.posterior is None and cfg.posterior is None:
            raise UserError("argument --draws: needs --posterior FILE|PRESET or a [posterior] section in the configuration")
        source = args.posterior if args.posterior is not None else cfg.posterior.source
        base_dir = None if args.posterior is not None else os.path.dirname(os.path.abspath(args.config))
        keep = cfg.posterior
        cfg = attach_posterior(dataclasses.replace(cfg, posterior=None), source,
                               args.draws if args.draws is not None else (keep.draws if keep else None),
                               keep.seed if keep else None, where="--posterior/--draws" if args.posterior else "--draws",
                               base_dir=base_dir)
    import jax

    n_dev = args.devices or os.cpu_count() or 1
    try:
        jax.config.update("jax_num_cpu_devices", n_dev)  # must precede the backend's start-up
    except RuntimeError:
        pass
    enable_x64()
    pid, nproc = args.process_id, args.num_processes
    if nproc > 1:
        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=nproc, process_id=pid)
        pid, nproc = jax.process_index(), jax.process_count()
    ds, summary = run_sweep(cfg, args.out, chunk=args.chunk, fresh=args.fresh, progress=args.progress,
                            process_id=pid, num_processes=nproc)
    if summary.get("up_to_date"):
        return finish("sweep", *outcome(summary))
    draws = (f"; under {summary['draws']} posterior draws each: {summary['draw_lanes']} draw lanes, "
             f"{summary['draws_failed']} failed, {summary['draws_no_stick_slip']} without stick-slip"
             if summary.get("draw_lanes") else "")
    counts = (f"{summary['failed']} failed, {summary['not_steady']} not steady, "
              f"{summary['no_stick_slip']} without stick-slip{draws}; wrote {summary['out']}") if pid == 0 else ""
    if args.quiet:
        msg = f"msidm sweep: {summary['n_variants']} variants; {counts}" if pid == 0 else ""
    else:
        lanes = f" ({summary['lanes']} lanes with the posterior's draws)" if summary.get("draws") else ""
        msg = (f"msidm sweep: {summary['n_variants']} variants{lanes} in {summary['n_chunks']} chunk(s) of {summary['chunk']} "
               f"on {summary['devices']} device(s); computed {summary['chunks_computed']}, reused "
               f"{summary['chunks_reused']}; first chunk (with compile) {summary['first_chunk_s']:.2f} s, other chunks "
               f"{summary['other_chunks_s']:.2f} s; peak memory {summary['peak_rss_bytes'] / 2**20:.0f} MiB"
               + (f"; {counts}" if counts else ""))
    if msg:
        print(msg, file=sys.stderr)
    return finish("sweep", *outcome(summary))
