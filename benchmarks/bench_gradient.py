"""Cost of one batched gradient (all design parameters) relative to one batched forward simulation.

    python benchmarks/bench_gradient.py [--batch 4] [--repeats 7] [--cycles 3]

Both sides compute the same objective, the steady step of a batch of designs (vmap) at the
optimizer's fidelity (3 cycles, 1 sample per cycle, rtol 1e-8), jitted and compiled before timing.
The gradient is with respect to all of objectives.DESIGN_PARAMETERS (17 parameters), by reverse
mode (diffrax.RecursiveCheckpointAdjoint, default and explicit checkpoint counts) and by forward
mode (diffrax.ForwardMode + jax.jacfwd). Beside them, the batch engine's path (simulate_batch, the
calibration's and NUTS's): its forward run and its forward-mode gradient (jax.jacfwd over 17
tangents, each moving one parameter in every design at once), at the same rtol; its ratios are
printed against both forward runs. Timings are interleaved (each function in turn, in every
repeat) and the medians reported, so a noisy shared machine affects all sides alike.

``--processes K`` runs the whole measurement in K fresh processes one after another and prints each
one's ratios and their median: on the shared 2-core machine the gradients' times are bimodal from
one process to the next (the same code, 0.42 s or 0.70-0.88 s for diffrax's reverse mode, the
forward run unchanged; docs/sweeps.md), so one process's ratio is one draw of that spread; it also
prints the ratios of each program's fastest per-process median.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import msidm_jax as mj  # noqa: E402
from msidm_jax import objectives as ob  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--cycles", type=int, default=3)
    ap.add_argument("--checkpoints", type=int, nargs="*", default=[4096, 8192])
    ap.add_argument("--processes", type=int, default=1,
                    help="run the measurement in this many fresh processes, one after another (default 1)")
    args = ap.parse_args(argv)
    if args.processes < 1:
        ap.error(f"--processes {args.processes}: must be >= 1")
    if args.processes > 1:
        return _over_processes(args, argv if argv is not None else sys.argv[1:])

    base = mj.preset("paper")
    designs = ob.stack_designs([
        mj.set_params(base, **{"mechanics.slider_mass": 1.33 * (1 + 0.05 * k), "coil.turns": 880.0 * (1 + 0.03 * k)})
        for k in range(args.batch)])
    fid = ob.Fidelity(n_cycles=args.cycles)
    names = ob.DESIGN_PARAMETERS

    fns = {"forward simulation": jax.jit(jax.vmap(lambda d: ob.steady_step(d, fidelity=fid)))}
    variants = [("reverse, checkpoints=default", fid._replace(mode="reverse", checkpoints=None))]
    variants += [(f"reverse, checkpoints={c}", fid._replace(mode="reverse", checkpoints=c)) for c in args.checkpoints]
    variants += [("forward mode (jacfwd)", fid._replace(mode="forward"))]
    for label, f in variants:
        fns[f"gradient: {label}"] = jax.jit(lambda d, f=f: ob.batched_value_and_grad(ob.steady_step, d, names, fidelity=f))

    # the engine: the same steady step as a function of 17 relative changes shared by the batch
    base_values = {n: mj.get_param(designs, n) for n in names}

    def engine_step(u):
        d = mj.set_params(designs, **{n: base_values[n] * (1.0 + u[i]) for i, n in enumerate(names)})
        return mj.simulate_batch(d, args.cycles, n_transient=fid.n_transient,
                                 settings=mj.EngineSettings(rtol=fid.rtol)).steady_step

    u0 = np.zeros(len(names))
    fns["engine forward"] = jax.jit(engine_step)
    fns["engine gradient: forward mode (jacfwd)"] = jax.jit(jax.jacfwd(engine_step))
    inputs = {k: (u0 if k.startswith("engine") else designs) for k in fns}

    compile_s, times = {}, {k: [] for k in fns}
    for k, f in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(inputs[k]))
        compile_s[k] = time.perf_counter() - t0
    for _ in range(args.repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(inputs[k]))
            times[k].append(time.perf_counter() - t0)

    t_fwd = float(np.median(times["forward simulation"]))
    t_eng = float(np.median(times["engine forward"]))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} "
          f"({jax.default_backend()}); batch {args.batch} designs, {args.cycles} cycles, {len(names)} parameters, "
          f"median of {args.repeats}")
    print(f"{'':40s} {'median s':>10s} {'ratio':>7s} {'compile s':>10s}")
    best = None
    for k in fns:
        t = float(np.median(times[k]))
        r = t / t_fwd
        print(f"{k:40s} {t:10.4f} {r:7.2f} {compile_s[k]:10.1f}")
        if k.startswith("gradient") and (best is None or r < best[1]):
            best = (k, r)
    ref = fns["forward simulation"](designs)
    for k, f in fns.items():
        if k.startswith("gradient"):
            v, g = f(designs)
            np.testing.assert_allclose(np.asarray(v), np.asarray(ref), rtol=1e-5)  # same solve; jvp/vjp round differently
            assert all(np.all(np.isfinite(np.asarray(x))) for x in g.values())
    # the engine's step is the same quantity by another integrator (its accuracy bar: max(1 %, 10 nm))
    np.testing.assert_allclose(np.asarray(fns["engine forward"](u0)), np.asarray(ref), rtol=1e-2, atol=1e-8)
    assert np.all(np.isfinite(np.asarray(fns["engine gradient: forward mode (jacfwd)"](u0))))

    t_eng_grad = float(np.median(times["engine gradient: forward mode (jacfwd)"]))
    print(f"RATIO gradient/forward = {best[1]:.2f}x ({best[0].removeprefix('gradient: ')}); target <= 5x")
    print(f"engine: gradient / its own forward run = {t_eng_grad / t_eng:.2f}x; gradient / the diffrax forward run "
          f"= {t_eng_grad / t_fwd:.2f}x")
    return 0


def _over_processes(args, argv):
    """The measurement in ``args.processes`` fresh processes: each one's table and ratio lines, then
    the medians of the ratios and the ratios of each program's fastest per-process median (the
    least contended estimate of every cost: the slow mode hits one program in one process and not
    the next, so a same-process ratio can fall as well as rise)."""
    rest = [a for i, a in enumerate(argv) if not (a.startswith("--processes") or (i and argv[i - 1] == "--processes"))]
    best, own, diffrax, fastest = [], [], [], {}
    row = re.compile(r"^(forward simulation|gradient: .*?|engine forward|engine gradient: .*?)"
                     r"\s+([\d.]+)\s+[\d.]+\s+[\d.]+$")  # a table row: label, median s, ratio, compile s
    for k in range(args.processes):
        proc = subprocess.run([sys.executable, __file__, *rest], capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"process {k + 1} failed (exit {proc.returncode}):\n{proc.stderr[-4000:]}")
        out = proc.stdout
        print(f"--- process {k + 1} of {args.processes}\n{out.rstrip()}", flush=True)
        ratio = re.search(r"RATIO gradient/forward = ([\d.]+)x", out)
        engine = re.search(r"its own forward run = ([\d.]+)x; gradient / the diffrax forward run = ([\d.]+)x", out)
        best.append(float(ratio[1]))
        own.append(float(engine[1]))
        diffrax.append(float(engine[2]))
        for line in out.splitlines():
            m = row.match(line.strip())
            if m:
                fastest[m[1]] = min(fastest.get(m[1], np.inf), float(m[2]))
    print(f"=== over {args.processes} processes")
    print(f"median of the same-process ratios: diffrax best gradient {np.median(best):.2f}x "
          f"(range {min(best):.2f}-{max(best):.2f}); engine gradient {np.median(own):.2f}x its own forward run "
          f"(range {min(own):.2f}-{max(own):.2f}), {np.median(diffrax):.2f}x the diffrax forward run")
    fwd, eng = fastest["forward simulation"], fastest["engine forward"]
    print(f"{'fastest per-process median':40s} {'s':>10s} {'x diffrax fwd':>14s} {'x engine fwd':>13s}")
    for label, t in fastest.items():
        print(f"{label:40s} {t:10.4f} {t / fwd:14.2f} {t / eng:13.2f}")
    grads = {k: v / fwd for k, v in fastest.items() if k.startswith("gradient")}
    k_best = min(grads, key=grads.get)
    print(f"RATIO of the fastest medians: diffrax gradient/forward = {grads[k_best]:.2f}x "
          f"({k_best.removeprefix('gradient: ')}); engine gradient / its own forward run = "
          f"{fastest['engine gradient: forward mode (jacfwd)'] / eng:.2f}x; target <= 5x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
