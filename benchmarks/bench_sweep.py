"""Benchmark the batch engine in the two regimes of issue 7, against a numba peer and a scipy loop in the same process.

    python benchmarks/bench_sweep.py [--variants 4096] [--cycles 10] [--regimes 1 33.26] [--scipy-variants 4]
                                     [--no-peer]

The variants (per regime): the paper's design at 10 Hz, prestress 1.885e6 N/m, a Latin-hypercube
sample of peak current 2-4 A x slider mass 1-2 kg, return-path permeability 1 (steps ~100 nm)
or 33.26 (steps ~10 um). Printed per regime: the engine's time after compilation (median of
repeats, all CPU devices), its compile time, accepted + rejected steps per cycle, ns per step
(wall, all devices), the lanes' busy fraction, peak memory; the two numba peers of
benchmarks/peer_numba.py (the same equations, coefficients, tolerances and step control as
scalar compiled loops, 64 lanes in flight per thread, all cores; ``pip install .[bench]``): the
"peer" integrates the rod field as the engine does, the "table peer" (the issue's expert peer as described)
reads the drive force from a per-variant table of the current (``TABLE_NODES`` nodes, cubic
Hermite): each one's time after its JIT warm-up (median of the same repeats), steps per cycle and
ns per step, and the engine's time over each; a loop of scipy ``solve_ivp`` LSODA
solves (rtol 1e-8, atol 1e-12, between the wave's kinks, the JAX vector field jitted) on the
first variants, extrapolated to all; and the accuracy bar (steady step within max(1 %, 10 nm) of
rtol 1e-10 adaptive solves, the peers' too). The machine may be shared: compare the ratios, from
one process.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

PEER_LANES = 64  # the numba peers' lanes in flight per thread
TABLE_NODES = 256  # the expert peer's force table: nodes over [I_min, I_max] (peer_numba.prepare(table=...))


def at_least_one(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 1")
    return value


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", type=int, default=4096)
    p.add_argument("--cycles", type=int, default=10)
    p.add_argument("--regimes", type=float, nargs="+", default=[1.0, 33.26], help="coil.return_permeability values")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--scipy-variants", type=at_least_one, default=3, help="variants timed in the scipy loop (>= 1)")
    p.add_argument("--accuracy-designs", type=at_least_one, default=8,
                   help="variants checked against tight adaptive solves (>= 1, >= --scipy-variants)")
    p.add_argument("--devices", type=int, default=os.cpu_count())
    p.add_argument("--no-peer", action="store_true", help="skip the numba peer")
    args = p.parse_args()
    if args.scipy_variants > args.accuracy_designs:
        p.error(f"--scipy-variants {args.scipy_variants} must not exceed --accuracy-designs {args.accuracy_designs} "
                "(the scipy steps are checked against those references)")

    import jax

    jax.config.update("jax_num_cpu_devices", args.devices)  # before JAX's backend starts
    jax.config.update("jax_enable_x64", True)
    import diffrax
    import numpy as np
    import scipy
    from scipy.integrate import solve_ivp

    import msidm_jax as mj
    from msidm_jax.sweep import peak_rss_bytes

    peer_numba = None
    if not args.no_peer:
        try:
            import peer_numba  # benchmarks/peer_numba.py, next to this script
        except ImportError as e:
            print(f"# the numba peer is skipped: {e} (pip install numba, or .[bench])")

    n, n_cyc = args.variants, args.cycles
    devices = jax.local_devices()
    mesh = mj.lane_mesh(devices) if len(devices) > 1 else None
    print(f"# msidm engine benchmark: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"{len(devices)} JAX CPU device(s); python {platform.python_version()}, jax {jax.__version__}, "
          f"diffrax {diffrax.__version__}, scipy {scipy.__version__}, numpy {np.__version__}; float64")
    if peer_numba is not None:
        import numba

        print(f"# numba {numba.__version__}: the peer on {numba.get_num_threads()} thread(s), "
              f"{PEER_LANES} lanes in flight per thread")
    try:
        print(f"# load average before: {os.getloadavg()[0]:.2f} (other jobs share this machine if > 0.5)")
    except OSError:
        pass

    rng = np.random.default_rng(0)
    u = (np.stack([rng.permutation(n), rng.permutation(n)], 1) + rng.random((n, 2))) / n
    one = lambda d, i: jax.tree.map(lambda x: x[i], d)  # noqa: E731
    rows = []
    for mu in args.regimes:
        base = mj.set_params(mj.preset(), **{"coil.return_permeability": mu, "mechanics.prestress_stiffness": 1.885e6})
        designs = mj.set_params(mj.broadcast_design(base, n), **{"drive.current_max": 2.0 + 2.0 * u[:, 0],
                                                                 "mechanics.slider_mass": 1.0 + u[:, 1]})
        fn = jax.jit(lambda d: mj.simulate_batch(d, n_cyc, smooth=False, mesh=mesh, lanes=mj.DEFAULT_LANES))
        t0 = time.perf_counter()
        compiled = fn.lower(designs).compile()
        t_compile = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = jax.block_until_ready(compiled(designs))
            times.append(time.perf_counter() - t0)
        t = statistics.median(times)
        steps = np.asarray(res.num_steps)
        lanes = min(mj.DEFAULT_LANES, -(-n // len(devices)))
        busy = steps.sum() / (np.max(np.asarray(res.loop_iterations)) * lanes * len(devices))
        status = np.bincount(np.asarray(res.status), minlength=5)
        print(f"  mu_m = {mu:g}: engine {t:.2f} s (median of {args.repeats}: {', '.join(f'{x:.2f}' for x in times)}), "
              f"compile {t_compile:.1f} s, {steps.mean() / n_cyc:.0f} steps/cycle, status counts {status.tolist()}",
              flush=True)

        peers = {}  # the field-state peer and the expert's (the force table), both after their JIT
        for name, nodes in (("peer", 0), ("table peer", TABLE_NODES)) if peer_numba is not None else ():
            inputs = peer_numba.prepare(designs, n_cyc, table=nodes)
            head = tuple(a[:4] for a in inputs[:4]) + inputs[4:6] + tuple(a[:4] for a in inputs[6:])
            t0 = time.perf_counter()
            peer_numba.run_kernel(*head, n_cyc, PEER_LANES, peer_numba.default_queues())  # JIT compilation
            peer_compile = time.perf_counter() - t0
            peer_times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                out = peer_numba.run_kernel(*inputs, n_cyc, PEER_LANES, peer_numba.default_queues())
                peer_times.append(time.perf_counter() - t0)
            assert len(peer_numba.run_kernel.signatures) == 1, "the peer was compiled again inside the timing"
            x_rest, peer_steps, peer_ok = out
            q = dict(t=statistics.median(peer_times), compile=peer_compile, steps=peer_steps.mean() / n_cyc,
                     ns=statistics.median(peer_times) / peer_steps.sum() * 1e9, failed=int(np.sum(~peer_ok)),
                     steady=np.diff(x_rest, axis=1)[:, 1:].mean(axis=1))
            peers[name] = q
            print(f"  mu_m = {mu:g}: {name} {q['t']:.2f} s (median of {args.repeats}: "
                  f"{', '.join(f'{x:.2f}' for x in peer_times)}), JIT {peer_compile:.1f} s, "
                  f"{q['steps']:.0f} steps/cycle, {q['failed']} failed; engine / {name} {t / q['t']:.2f}",
                  flush=True)

        # scipy loop: LSODA between the kinks, variant after variant
        ns_ = args.scipy_variants
        t_scipy = 0.0
        scipy_steps = []
        for i in range(ns_):
            d = one(designs, i)
            period = 1.0 / float(d.drive.frequency)
            f, y, stops = mj.ode_system(d, n_cyc)
            f, y, t_start = jax.jit(f), np.asarray(y), stops[0]
            f(t_start, y, t_start)  # compile outside the timing
            xs = [y[0]]
            t0 = time.perf_counter()
            for a, b in zip(stops[:-1], stops[1:]):
                mid = 0.5 * (a + b)
                sol = solve_ivp(lambda tt, yy: np.asarray(f(tt, yy, mid)), (a, b), y, method="LSODA", rtol=1e-8, atol=1e-12)
                y = sol.y[:, -1]
                if abs((b - t_start) / period - round((b - t_start) / period)) < 1e-9:
                    xs.append(y[0])
            t_scipy += time.perf_counter() - t0
            scipy_steps.append(float(np.mean(np.diff(xs)[1:])))
        t_loop = t_scipy / ns_ * n

        # accuracy against rtol 1e-10 adaptive solves
        na = args.accuracy_designs
        ref_fn = jax.jit(lambda d: mj.simulate(d, n_cyc, samples_per_cycle=1, rtol=1e-10, atol=1e-14,
                                               atol_velocity=1e-10).steady_step)
        ref = np.array([float(ref_fn(one(designs, i))) for i in range(na)])
        got = np.asarray(res.steady_step)[:na]
        ratio = np.abs(got - ref) / np.maximum(0.01 * np.abs(ref), 10e-9)
        s_ratio = np.abs(np.array(scipy_steps) - ref[:ns_]) / np.maximum(0.01 * np.abs(ref[:ns_]), 10e-9)
        for q in peers.values():
            q["err"] = (np.abs(q["steady"][:na] - ref) / np.maximum(0.01 * np.abs(ref), 10e-9)).max()
        rows.append(dict(mu=mu, peers=peers, t=t, compile=t_compile, steps=steps.mean() / n_cyc,
                         ns=t / steps.sum() * 1e9,
                         busy=busy, loop=t_loop, err=ratio.max(), scipy_err=s_ratio.max(), rss=peak_rss_bytes(),
                         failed=int(status[1] + status[2]), step=float(np.median(np.asarray(res.steady_step)))))

    print()
    print("| return permeability | median step | engine (s) | peer (s) | table peer (s) | engine / peer | "
          "engine / table peer | compile (s) | steps/cycle (engine, peer, table peer) | "
          "ns per lane-step (engine, peer, table peer) | lanes busy | failed lanes | "
          "scipy LSODA loop (s, extrapolated) | speed-up vs scipy | "
          "worst error / bar (engine, peer, table peer, scipy) | peak RSS (MiB) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    nan = dict(t=float("nan"), steps=float("nan"), ns=float("nan"), err=float("nan"))
    for r in rows:
        q, qt = r["peers"].get("peer", nan), r["peers"].get("table peer", nan)
        print(f"| {r['mu']:g} | {r['step'] * 1e6:.3g} µm | {r['t']:.2f} | {q['t']:.2f} | {qt['t']:.2f} | "
              f"{r['t'] / q['t']:.2f} | {r['t'] / qt['t']:.2f} | {r['compile']:.1f} | "
              f"{r['steps']:.0f}, {q['steps']:.0f}, {qt['steps']:.0f} | {r['ns']:.0f}, {q['ns']:.0f}, {qt['ns']:.0f} | "
              f"{r['busy']:.1%} | {r['failed']} | {r['loop']:.0f} | {r['loop'] / r['t']:.0f}x | "
              f"{r['err']:.3f}, {q['err']:.3f}, {qt['err']:.3f}, {r['scipy_err']:.3f} | {r['rss'] / 2**20:.0f} |")
    print()
    for r in rows:
        verdict = "".join(f"; {r['t'] / q['t']:.2f}x the {name}'s time ({'met' if r['t'] < q['t'] else 'NOT met'} < 1x)"
                          for name, q in r["peers"].items())
        print(f"mu_m = {r['mu']:g}: {n} x {n_cyc} cycles in {r['t']:.2f} s after a {r['compile']:.1f} s compile "
              f"({'met' if r['compile'] <= 10 else 'NOT met'} <= 10 s); {r['loop'] / r['t']:.0f}x the scipy loop "
              f"({'met' if r['loop'] / r['t'] >= 1000 else 'NOT met'} >= 1000x){verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
