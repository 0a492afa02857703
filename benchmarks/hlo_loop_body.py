"""The batch engine's lock-step loop as XLA compiles it (issue 18, point 1): the optimized HLO of
the while loop's body, its kernels and the bytes its instructions write per iteration.

    python benchmarks/hlo_loop_body.py [--variants 4096] [--cycles 10] [--mu 1] [--devices 1] [--out FILE.txt]

Compiles the benchmark's program (benchmarks/bench_sweep.py: the paper's design at 10 Hz,
prestress 1.885e6 N/m, a Latin hypercube of peak current 2-4 A x slider mass 1-2 kg) with
``jax.jit(...).lower(...).compile()`` and reads ``as_text()``: the module after XLA's passes.
The lane loop is the while loop with the largest body (counting the loops nested in it). Printed
for that body (the top-level instructions run once per iteration), for each computation it calls
through a conditional (run on some iterations only) and for each loop nested in it (the steps
between two refills): the fusions (one CPU
kernel each), the other instructions that run as kernels of their own, by opcode, and the bytes
of their results (the temporaries one pass of the body writes; aliases such as parameters,
get-tuple-element, tuple, bitcast and constants excluded; a fusion that scatters into a carried
buffer in place counts its whole result, an upper bound). Counts, no timings.
"""

from __future__ import annotations

import argparse
import collections
import re
import sys

ALIASES = {"parameter", "get-tuple-element", "tuple", "bitcast", "constant", "after-all", "opt-barrier"}
DTYPE_BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2, "s32": 4, "u32": 4, "f32": 4,
               "s64": 8, "u64": 8, "f64": 8, "c64": 8, "c128": 16}
SHAPE = re.compile(r"\b(pred|bf16|c64|c128|[suf]\d+)\[([\d,]*)\]")
HEADER = re.compile(r"^(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*?)\s+([\w\-]+)\((.*)$")


def shape_bytes(text):
    """Bytes of every array shape in a result type (a tuple counts each element)."""
    total = 0
    for dtype, dims in SHAPE.findall(text):
        n = 1
        for d in filter(None, dims.split(",")):
            n *= int(d)
        total += n * DTYPE_BYTES[dtype]
    return total


def computations(hlo):
    """{name: [(instruction, result type, opcode, rest of the line)]} of an HLO module's text."""
    out, current = {}, None
    for line in hlo.splitlines():
        if current is None:
            m = HEADER.match(line)
            if m and "=" not in line.split("(")[0]:
                current = m[1]
                out[current] = []
        elif line.strip() == "}":
            current = None
        else:
            m = INSTR.match(line)
            if m:
                out[current].append((m[1], m[2], m[3], m[4]))
    return out


def summary(instrs):
    """(fusions, other kernels by opcode, bytes written) of one computation's instructions (a
    conditional's or a while's result is its branches' or its body's: not counted here)."""
    ops = collections.Counter(op for _, _, op, _ in instrs if op not in ALIASES)
    written = sum(shape_bytes(ty) for _, ty, op, _ in instrs if op not in ALIASES | {"conditional", "while"})
    fusions = ops.pop("fusion", 0)
    return fusions, ops, written


def describe(name, instrs, label):
    fusions, ops, written = summary(instrs)
    kernels = fusions + sum(ops.values())
    other = ", ".join(f"{op} {n}" for op, n in ops.most_common())
    print(f"{label} {name}: {len(instrs)} instructions, {kernels} kernels ({fusions} fusions; {other or 'no others'}), "
          f"{written} bytes of results ({written / 2**10:.1f} KiB)")
    copies = [f"{ty.split('{')[0]} ({shape_bytes(ty)} B)" for _, ty, op, _ in instrs if op == "copy"]
    if copies:
        print(f"    copies: {', '.join(copies)}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", type=int, default=4096)
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--mu", type=float, default=1.0, help="coil.return_permeability")
    ap.add_argument("--devices", type=int, default=1, help="JAX CPU devices (the loop is per device)")
    ap.add_argument("--out", help="write the optimized HLO module here")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_num_cpu_devices", args.devices)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import msidm_jax as mj

    n = args.variants
    rng = np.random.default_rng(0)
    u = (np.stack([rng.permutation(n), rng.permutation(n)], 1) + rng.random((n, 2))) / n
    base = mj.set_params(mj.preset(), **{"coil.return_permeability": args.mu,
                                         "mechanics.prestress_stiffness": 1.885e6})
    designs = mj.set_params(mj.broadcast_design(base, n), **{"drive.current_max": jnp.asarray(2.0 + 2.0 * u[:, 0]),
                                                             "mechanics.slider_mass": jnp.asarray(1.0 + u[:, 1])})
    mesh = mj.lane_mesh() if args.devices > 1 else None
    fn = jax.jit(lambda d: mj.simulate_batch(d, args.cycles, smooth=False, mesh=mesh, lanes=mj.DEFAULT_LANES))
    hlo = fn.lower(designs).compile().as_text()
    if args.out:
        with open(args.out, "w") as f:
            f.write(hlo)
    comps = computations(hlo)
    whiles = []
    for name, instrs in comps.items():
        for _, _, op, rest in instrs:
            if op == "while":
                body = re.search(r"body=%?([\w.\-]+)", rest)[1]
                whiles.append((len(comps[body]), body, name))
    if not whiles:
        print("no while loop found in the optimized module")
        return 1
    print(f"# {n} variants x {args.cycles} cycles, return permeability {args.mu:g}, {args.devices} device(s), "
          f"{mj.DEFAULT_LANES} lanes per device; jax {jax.__version__}; {len(comps)} computations, "
          f"{len(whiles)} while loop(s) (body sizes {sorted(w[0] for w in whiles)})")
    # the lane loop: the while loop whose body (with the loops nested in it) is the largest
    nested = lambda b: len(comps[b]) + sum(nested(re.search(r"body=%?([\w.\-]+)", r)[1])  # noqa: E731
                                           for _, _, op, r in comps[b] if op == "while")
    _, body, _ = max((nested(b), b, n) for _, b, n in whiles)
    show(comps, body, "lane loop body", "")
    return 0


def show(comps, body, label, indent):
    """``describe`` a loop body, the branches of its conditionals and the loops nested in it."""
    describe(body, comps[body], indent + label)
    for _, _, op, rest in comps[body]:
        if op == "conditional":
            branches = re.search(r"branch_computations=\{([^}]*)\}", rest)
            names = (re.findall(r"%?([\w.\-]+)", branches[1]) if branches else
                     re.findall(r"(?:true|false)_computation=%?([\w.\-]+)", rest))
            for b in names:
                describe(b, comps[b], indent + "  conditional branch")
        elif op == "while":
            show(comps, re.search(r"body=%?([\w.\-]+)", rest)[1], "nested loop body (the steps between refills)",
                 indent + "  ")


if __name__ == "__main__":
    sys.exit(main())
