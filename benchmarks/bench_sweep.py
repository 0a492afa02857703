"""Benchmark the sweep engine against the ways a user would run many designs today.

    python benchmarks/bench_sweep.py [--sizes 1 64 1024 4096] [--cycles 10] [--scipy-variants 4] [--devices N]

Prints, from one run: throughput in variant-cycles/s and ns per trajectory-step of the batch
engine (msidm_jax._batch, fixed phase-dependent RK4 steps, batch in the state, sharded over the
CPU devices) for each batch size; its compile time; the process's peak resident memory
(gradient-free, the sizes run in increasing order so each row's peak is that size's); a
``vmap`` of the adaptive diffrax ``simulate`` (Tsit5 + PID, rtol 1e-8) and a loop of
``scipy.integrate.solve_ivp`` (LSODA, rtol 1e-8, atol 1e-12, integrated between the waveform's
kinks, with the jitted JAX vector field) over variants, extrapolated linearly from the variants
timed; the sweep runner's sorted chunks (each lane its own step counts, one program); and the accuracy bar: steady-step error of the engine against rtol-1e-10 reference solves.
The variants: the paper's design at 10 Hz with peak current in 2-4 A and slider mass in 1-2 kg
(a Latin-hypercube sample). Medians of repeats; the machine may be shared, so compare the
ratios, which come from the same process.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--cycles", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--scipy-variants", type=int, default=4)
    p.add_argument("--vmap-variants", type=int, default=8)
    p.add_argument("--accuracy-designs", type=int, default=6)
    p.add_argument("--devices", type=int, default=os.cpu_count())
    p.add_argument("--chunk", type=int, default=1024, help="chunk size of the sorted-chunks run")
    args = p.parse_args()

    import jax

    jax.config.update("jax_num_cpu_devices", args.devices)  # before JAX's backend starts
    jax.config.update("jax_enable_x64", True)
    import diffrax
    import numpy as np
    import scipy
    from scipy.integrate import solve_ivp

    import msidm_jax as mj
    from msidm_jax import _batch as bt
    from msidm_jax._mechanics import rest_state, vector_field
    from msidm_jax.sweep import peak_rss_bytes

    n_cyc = args.cycles
    base = mj.preset("paper")
    rng = np.random.default_rng(0)

    def variants(n):
        u = (np.stack([rng.permutation(n), rng.permutation(n)], 1) + rng.random((n, 2))) / n
        d = bt.broadcast_design(base, n)
        return mj.set_params(d, **{"drive.current_max": 2.0 + 2.0 * u[:, 0],
                                   "mechanics.slider_mass": 1.0 + u[:, 1]})

    def one(design, i):
        return jax.tree.map(lambda x: x[i], design)

    devices = jax.local_devices()
    mesh = bt.lane_mesh(devices) if len(devices) > 1 else None
    print(f"# msidm sweep benchmark: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"{len(devices)} JAX CPU device(s); python {platform.python_version()}, jax {jax.__version__}, "
          f"diffrax {diffrax.__version__}, scipy {scipy.__version__}, numpy {np.__version__}; float64")
    try:
        print(f"# load average before: {os.getloadavg()[0]:.2f} (other jobs share this machine if > 0.5)")
    except OSError:
        pass

    rows = []
    designs_all = variants(max(args.sizes))
    for n in sorted(args.sizes):
        design = jax.tree.map(lambda x: x[:n], designs_all)
        sched = bt.make_schedule(design)
        use_mesh = mesh if (mesh is not None and n % mesh.size == 0) else None
        fn = jax.jit(lambda d, s=sched, m=use_mesh: bt.batch_simulate(d, s, n_cyc, mesh=m))
        t0 = time.perf_counter()
        compiled = fn.lower(design).compile()
        t_compile = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = jax.block_until_ready(compiled(design))
            times.append(time.perf_counter() - t0)
        t = statistics.median(times)
        assert np.all(np.asarray(res.status) == 0)
        traj_steps = n * n_cyc * sched.n_steps
        rows.append(dict(n=n, t=t, compile=t_compile, vcs=n * n_cyc / t, ns=t / traj_steps * 1e9,
                         steps=sched.n_steps, rss=peak_rss_bytes(), devices=use_mesh.size if use_mesh else 1))
        print(f"  engine {n:5d} variants: {t:.3f} s (median of {args.repeats}), compile {t_compile:.2f} s, "
              f"{sched.n_steps} steps/cycle", flush=True)

    # Sharding gain, same process: the largest size on one device (no mesh) against all devices.
    shard_note = ""
    if mesh is not None:
        n = max(args.sizes)
        design = jax.tree.map(lambda x: x[:n], designs_all)
        sched = bt.make_schedule(design)
        single = jax.jit(lambda d, s=sched: bt.batch_simulate(d, s, n_cyc)).lower(design).compile()
        t1 = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(single(design))
            t1.append(time.perf_counter() - t0)
        t1 = statistics.median(t1)
        tn = [r for r in rows if r["n"] == n][0]["t"]
        shard_note = (f"sharding, same process, {n} variants: 1 device {t1:.3f} s "
                      f"({t1 / (n * n_cyc * sched.n_steps) * 1e9:.0f} ns per trajectory-step), {mesh.size} devices "
                      f"{tn:.3f} s: {t1 / tn:.2f}x")
        print("  " + shard_note, flush=True)

    # The sweep runner's way: variants sorted by their own step needs, chunks of --chunk lanes,
    # each lane running its own step counts inside one compiled program (lanes idle exactly).
    nmax = max(args.sizes)
    counts = bt.lane_step_counts(designs_all)
    order = np.argsort(counts.sum(0), kind="stable")
    cap = bt.make_schedule(designs_all, counts=counts)
    size = min(args.chunk, nmax)
    use_mesh = mesh if (mesh is not None and size % mesh.size == 0) else None
    cfn = jax.jit(lambda d, c: bt.batch_simulate(d, cap, n_cyc, mesh=use_mesh, counts=c))
    chunks = [order[i:i + size] for i in range(0, nmax, size)]
    take = lambda idx: jax.tree.map(lambda x: x[idx], designs_all)  # noqa: E731
    t0 = time.perf_counter()
    ccompiled = cfn.lower(take(chunks[0]), counts[:, chunks[0]]).compile()
    t_ccompile = time.perf_counter() - t0
    ctimes = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for idx in chunks:
            jax.block_until_ready(ccompiled(take(idx), counts[:, idx]))
        ctimes.append(time.perf_counter() - t0)
    t_chunked = statistics.median(ctimes)
    run_steps = sum(counts[:, idx].sum(0).max() * len(idx) for idx in chunks)
    busy = counts.sum() / run_steps
    print(f"  sorted chunks of {size}: {t_chunked:.3f} s for {nmax} variants, compile {t_ccompile:.2f} s", flush=True)

    # vmap of the adaptive diffrax solve (the package's simulate), the other way to vectorize.
    nv = args.vmap_variants
    dv = jax.tree.map(lambda x: x[:nv], designs_all)
    vfn = jax.jit(jax.vmap(lambda d: mj.simulate(d, n_cyc, samples_per_cycle=1)))
    vfn.lower(dv).compile()
    t0 = time.perf_counter()
    vres = jax.block_until_ready(vfn(dv))
    t_vmap = time.perf_counter() - t0
    lane_steps = np.asarray(vres.num_steps)
    # Under vmap every lane runs until the slowest finishes: lanes x max steps are executed.
    vmap_ns = t_vmap / (nv * lane_steps.max()) * 1e9
    lockstep = nv * lane_steps.max() / lane_steps.sum()

    # scipy loop: solve_ivp LSODA over variants, one design after the other, between kinks.
    ns_ = args.scipy_variants
    f = jax.jit(lambda t, y, d: vector_field(t, y, (d, True)))
    t_scipy = 0.0
    scipy_steps = []
    for i in range(ns_):
        d = one(designs_all, i)
        fun = lambda t, y, d=d: np.asarray(f(t, y, d))  # noqa: E731
        fun(0.0, np.zeros(6))  # compile outside the timing
        period, r = 1.0 / float(d.drive.frequency), float(d.drive.rise_fraction)
        y = np.asarray(rest_state(d))
        xs = [y[0]]
        t0 = time.perf_counter()
        for c in range(n_cyc):
            for a, b in (((c) * period, (c + r) * period), ((c + r) * period, (c + 1) * period)):
                sol = solve_ivp(fun, (a, b), y, method="LSODA", rtol=1e-8, atol=1e-12)
                y = sol.y[:, -1]
            xs.append(y[0])
        t_scipy += time.perf_counter() - t0
        scipy_steps.append(float(np.mean(np.diff(xs)[1:])))
    scipy_per_vc = t_scipy / (ns_ * n_cyc)

    # Accuracy bar: the engine (default settings) against rtol-1e-10 reference solves.
    na = args.accuracy_designs
    da = jax.tree.map(lambda x: x[:na], designs_all)
    ref_fn = jax.jit(lambda d: mj.simulate(d, n_cyc, samples_per_cycle=1, rtol=1e-10, atol=1e-14).steady_step)
    ref = np.array([float(ref_fn(one(da, i))) for i in range(na)])
    sched_a = bt.make_schedule(da)
    got = np.asarray(jax.jit(lambda d: bt.batch_simulate(d, sched_a, n_cyc))(da).steady_step)
    bar = np.maximum(0.01 * np.abs(ref), 10e-9)
    err = np.abs(got - ref)
    scipy_err = np.abs(np.array(scipy_steps) - ref[:ns_]) if ns_ <= na else np.array([np.nan])

    print()
    print(f"| variants | cycles | engine time (s) | variant-cycles/s | ns per trajectory-step | steps/cycle | "
          f"devices | compile (s) | peak RSS (MiB) | scipy LSODA loop (s, extrapolated) | speed-up vs scipy |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        t_loop = scipy_per_vc * r["n"] * n_cyc
        print(f"| {r['n']} | {n_cyc} | {r['t']:.3f} | {r['vcs']:.0f} | {r['ns']:.0f} | {r['steps']} | {r['devices']} | "
              f"{r['compile']:.2f} | {r['rss'] / 2**20:.0f} | {t_loop:.1f} | {t_loop / r['t']:.0f}x |")
    print()
    print(f"sweep runner's way, {nmax} variants sorted by step need in chunks of {size}, one program: "
          f"{t_chunked:.3f} s = {nmax * n_cyc / t_chunked:.0f} variant-cycles/s "
          f"({t_chunked / (counts.sum() * n_cyc) * 1e9:.0f} ns per lane-step needed; lanes busy {busy:.1%} of the "
          f"steps run, {counts.sum(0).mean():.0f} steps/cycle needed on average vs {cap.n_steps} for the neediest), "
          f"compile {t_ccompile:.2f} s; {scipy_per_vc * nmax * n_cyc / t_chunked:.0f}x the scipy loop")
    if shard_note:
        print(shard_note)
    print(f"scipy solve_ivp LSODA loop: {ns_} variants x {n_cyc} cycles in {t_scipy:.2f} s = "
          f"{1 / scipy_per_vc:.2f} variant-cycles/s (extrapolated linearly: the loop is sequential)")
    print(f"vmap of adaptive diffeqsolve (Tsit5, rtol 1e-8), {nv} variants: {t_vmap:.2f} s = "
          f"{nv * n_cyc / t_vmap:.1f} variant-cycles/s, {vmap_ns:.0f} ns per trajectory-step "
          f"(lanes x max steps; lock-step factor {lockstep:.3f}: max/mean of the lanes' {lane_steps.mean():.0f} steps)")
    print(f"accuracy bar (steady step within max(1 %, 10 nm) of rtol 1e-10): engine max error "
          f"{err.max() * 1e9:.3f} nm = {np.max(err / bar):.4f} of the bar over {na} designs; "
          f"scipy loop max error {np.nanmax(scipy_err) * 1e9:.3f} nm")
    big = [r for r in rows if r["n"] == 4096]
    if big:
        r = big[0]
        print(f"target 4096 x {n_cyc} cycles <= 10 s after compile: {r['t']:.2f} s "
              f"({'met' if r['t'] <= 10 else 'NOT met'}); compile {r['compile']:.2f} s "
              f"({'met' if r['compile'] <= 10 else 'NOT met'}); speed-up {scipy_per_vc * 4096 * n_cyc / r['t']:.0f}x "
              f"({'met' if scipy_per_vc * 4096 * n_cyc / r['t'] >= 1000 else 'NOT met'} >= 1000x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
