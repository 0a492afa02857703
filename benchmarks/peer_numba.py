"""A numba peer of the batch engine for the benchmark's case (issue 18): the same equations, the
same integrator, written as scalar compiled loops.

The case: saw-tooth drive, the ideal current source (amplifier.mode = 'ideal'), LuGre friction
with the exact |v| (friction.smooth_velocity = 0), no magnetoelastic coupling and no eddy
currents (material.coupling = coil.eddy = 'none'), any spring arrangement. Everything the
trajectory depends on comes from the package on the Python side (``msidm_jax.engine_inputs``:
the per-design coefficients of ``_dynamics.coefficients``, the start time, the rest state and
its derivative, the stop phases, the tolerances), flattened to arrays, so the peer's constants cannot drift from the
model's. The kernel then does what ``_engine._step`` does, lane by lane:

- state (x, v, y, w, z, b, H), ``_dynamics.rhs`` with the exact Langevin pair (``_magnetics.
  langevin_pair``: the series below |k H| = 0.1, one exponential above);
- Dormand-Prince 5(4) with first-same-as-last, error norm sqrt(mean((err / (atol + rtol
  max(|y|, |y5|)))^2)) with the split atol of ``EngineSettings``, the PI controller
  (safety err^-alpha err_prev^beta, clips 0.2-10 accepted, 0.2-0.9 rejected);
- every step lands on the next stop (the wave's kinks, the closing window's start, the rest
  instants), stretching by up to 1 %; a step's stages see the wave's piece of its midpoint; after
  a kink the FSAL stage's dH/dt is re-evaluated on the new piece; after landing, the controller's
  own proposal is kept if larger;
- the slider's position at the rest instants, from which the steady step is the mean over the
  cycles after the transient (``_metrics.cycle_metrics``).

It leaves out what does not change the trajectory or the step count: the rod's tension demand,
the staircase's line departure and the closing-window records.

``table=n`` (the expert peer as issue 18 describes it): the ideal source makes the rod field an algebraic function
of the current (eq. 1-4 corrected: g(H) = N I / l_r), so the drive force K_a lambda(I) l_r =
F_sat L(k H(I))^2 is tabulated per variant at n currents over [I_min, I_max] (the exact field
solve, ``msidm_jax.rod_field``, and its derivative) and read by cubic Hermite interpolation at
each stage's current; the field is no state (six rows, the error norm over those six) and no
Langevin function runs in the loop. First-same-as-last holds across kinks then (no rate depends
on dI/dt).

Lanes: the variants are dealt round-robin to ``threads`` queues (one per prange iteration, run on
numba's threads); each queue keeps ``lanes`` variants in flight and gives a finished lane the
next variant of its queue. float64, no fastmath.

    python benchmarks/peer_numba.py [--variants 64] [--cycles 10] [--mu 1]   # peer vs engine, steps
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# columns of the per-variant coefficient table: msidm_jax.engine_inputs's names
COLUMNS = ("k", "c", "inv_m_slider", "inv_m_counter", "accel_slider", "accel_counter",
           "friction.s0", "friction.s1", "friction.s2", "friction.g_c", "friction.g_d", "friction.inv_vs",
           "friction.on", "magnetic.k", "magnetic.a", "magnetic.chi3", "magnetic.turns_per_length",
           "magnetic.force_saturated", "drive.current_min", "drive.current_max", "drive.frequency",
           "drive.rise_fraction", "period", "t0", "total", "max_steps")
(K, C, INV_M, INV_MC, ACC_S, ACC_C, S0, S1, S2, GC, GD, INV_VS, ON, MK, MA, CHI3, TPL, FSAT,
 IMIN, IMAX, FREQ, RISE, PERIOD, T0, TOTAL, MAXSTEPS) = range(len(COLUMNS))


def prepare(design, n_cycles, settings=None, table=0):
    """The kernel's inputs for a batch design (every leaf (N,)), from ``msidm_jax.engine_inputs``:
    the coefficient table (N, len(COLUMNS)), the stop phases (N, J), the rest state and its
    derivative (N, 7), atol (7,), the controller's constants (rtol, safety, alpha, beta) and the
    force table (N, table) of F and (N, table) of dF/dI times the node spacing ((0, 2) arrays for
    table=0: the exact field state). Refuses a design outside the case the peer implements."""
    import msidm_jax as mj

    settings = mj.EngineSettings() if settings is None else settings
    if design.drive.waveform != "sawtooth" or design.amplifier.mode != "ideal" or design.friction.model != "lugre":
        raise ValueError("the peer implements the saw-tooth drive, the ideal source and the lugre law only")
    if design.material.coupling != "none" or design.coil.eddy != "none":
        raise ValueError("the peer implements neither material.coupling nor coil.eddy (both 'none' only)")
    if np.any(np.asarray(design.friction.smooth_velocity) != 0):
        raise ValueError("the peer implements the exact |v| only (friction.smooth_velocity = 0)")
    inp = mj.engine_inputs(design, n_cycles, settings=settings)
    coef = np.ascontiguousarray(np.stack([inp[c] for c in COLUMNS], axis=1))
    ctrl = np.array([settings.rtol, settings.safety, settings.alpha, settings.beta])
    tf, td = force_table(design, inp, table) if table else (np.zeros((0, 2)), np.zeros((0, 2)))
    return coef, inp["stop_phases"], inp["y0"], inp["k0"], inp["atol"], ctrl, tf, td


def force_table(design, inp, n):
    """(F, dF/dI * dI) at n currents evenly over [I_min, I_max] of every variant (N, n): the drive
    force F_sat L(k H(I))^2 with the exact field solve, the force that the field state reproduces."""
    if n < 2:
        raise ValueError(f"table = {n}: the force table needs at least 2 nodes")
    import jax
    import jax.numpy as jnp

    import msidm_jax as mj

    i_min, i_max = np.asarray(inp["drive.current_min"]), np.asarray(inp["drive.current_max"])
    step = (i_max - i_min) / (n - 1)
    nodes = jnp.asarray(i_min[None, :] + np.arange(n)[:, None] * step[None, :])  # (n, N)
    f_sat, k = jnp.asarray(inp["magnetic.force_saturated"]), jnp.asarray(inp["magnetic.k"])

    def force(current):
        return f_sat * mj.langevin(k * mj.rod_field(current, design)) ** 2

    f, df = jax.jvp(force, (nodes,), (jnp.ones_like(nodes),))
    return np.ascontiguousarray(np.asarray(f).T), np.ascontiguousarray((np.asarray(df) * step[None, :]).T)


@njit(inline="always", error_model="numpy")
def _langevin_pair(x):
    """(L(x), L'(x)) as _magnetics.langevin_pair."""
    if abs(x) < 0.1:
        x2 = x * x
        ser = x * (1 / 3 + x2 * (-1 / 45 + x2 * (2 / 945 + x2 * (-1 / 4725 + x2 * (2 / 93555)))))
        dser = 1 / 3 + x2 * (-1 / 15 + x2 * (2 / 189 + x2 * (-1 / 675 + x2 * (2 / 10395))))
        return ser, dser
    e = math.exp(-2.0 * abs(x))
    inv = 1.0 / x
    r = 1.0 / (1.0 - e)
    sgn = 1.0 if x > 0 else -1.0
    coth = sgn * (1.0 + e) * r
    return coth - inv, inv * inv - 4.0 * e * r * r


@njit(inline="always", error_model="numpy")
def _current_rate(t_ref, P, i):
    """dI/dt of the saw-tooth on the piece that holds t_ref (_drive.command: constant on a piece;
    the ideal source needs only the rate)."""
    f, r = P[i, FREQ], P[i, RISE]
    cycle = math.floor(t_ref * f)
    phi_ref = t_ref * f - cycle
    slope = 1.0 / r if phi_ref < r else -1.0 / (1.0 - r)
    return (P[i, IMAX] - P[i, IMIN]) * f * slope


@njit(inline="always", error_model="numpy")
def _current(t, t_ref, P, i):
    """I(t) of the saw-tooth on the piece that holds t_ref (_drive.command)."""
    f, r = P[i, FREQ], P[i, RISE]
    cycle = math.floor(t_ref * f)
    phi, phi_ref = t * f - cycle, t_ref * f - cycle
    shape = phi / r if phi_ref < r else (1.0 - phi) / (1.0 - r)
    return P[i, IMIN] + (P[i, IMAX] - P[i, IMIN]) * shape


@njit(inline="always", error_model="numpy")
def _table_force(current, TF, TD, P, i):
    """The drive force at a current, by cubic Hermite interpolation of the variant's table."""
    n = TF.shape[1]
    u = (current - P[i, IMIN]) / (P[i, IMAX] - P[i, IMIN]) * (n - 1)
    j = min(max(int(math.floor(u)), 0), n - 2)
    s = u - j
    s1 = 1.0 - s
    return (s1 * s1 * ((1.0 + 2.0 * s) * TF[i, j] + s * TD[i, j])
            + s * s * ((3.0 - 2.0 * s) * TF[i, j + 1] - s1 * TD[i, j + 1]))


@njit(inline="always", error_model="numpy")
def _field_rate(field, di, P, i):
    """dH/dt of the ideal source (_electrics.field_rate) and the drive force, from one Langevin pair."""
    lv, dlv = _langevin_pair(P[i, MK] * field)
    return P[i, FSAT] * lv * lv, P[i, TPL] * di / (1.0 + P[i, MA] * (1.0 + P[i, CHI3] * dlv))


@njit(inline="always", error_model="numpy")
def _rhs(s, row, di, current, TF, TD, nr, P, i, out):
    """_dynamics.rhs for the state s[row] (7,) at current rate di, into out[row]; with the force
    table (nr = 6 rows: ``prepare(table=n)``) the force at ``current`` and no field rate."""
    x, v, y, w, z, field = s[row, 0], s[row, 1], s[row, 2], s[row, 3], s[row, 4], s[row, 6]
    if nr == 6:
        f_drive, dfield = _table_force(current, TF, TD, P, i), 0.0
    else:
        f_drive, dfield = _field_rate(field, di, P, i)
    f_int = f_drive - P[i, K] * (y - x) - P[i, C] * (w - v)
    # LuGre with Stribeck, exact |v| (_friction.law)
    av = abs(v)
    if P[i, ON] != 0.0:
        g = P[i, GC] + P[i, GD] * math.exp(-av * P[i, INV_VS])
        dz = v - (P[i, S0] * av * z) / g
    else:
        dz = 0.0
    f_mu = P[i, S0] * z + P[i, S1] * dz + P[i, S2] * v
    out[row, 0] = v
    out[row, 1] = (-f_int - f_mu) * P[i, INV_M] + P[i, ACC_S]
    out[row, 2] = w
    out[row, 3] = f_int * P[i, INV_MC] + P[i, ACC_C]
    out[row, 4] = dz
    out[row, 5] = max(-v, 0.0)
    out[row, 6] = dfield


# the tableau's nonzero entries as literals, summed in the engine's order (_engine._dopri)
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9  # the stages' nodes (the last two are at 1)
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E1, E3, E4, E5, E6, E7 = 71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40


@njit(inline="always", error_model="numpy")
def _step(l, i, T, H, Y, KF, LE, Q, NS, OK, P, PSI, XR, atol, ctrl, k, yi, TF, TD, nr):
    """One step of lane l (variant i), _engine._step without the tension and staircase records
    (nr = 6: the force table, the field row unused)."""
    rtol, safety, alpha, beta = ctrl[0], ctrl[1], ctrl[2], ctrl[3]
    period = P[i, PERIOD]
    n_stop = PSI.shape[1]
    q = Q[l]
    c_, j_ = q // n_stop, q % n_stop
    t = T[l]
    t_stop = P[i, T0] + (c_ + PSI[i, j_]) * period
    left = t_stop - t
    h_prop = H[l]
    land = 1.01 * h_prop >= left
    h = left if land else h_prop
    # every stage sees the wave's piece of the step's midpoint, on which dI/dt is constant
    di = _current_rate(t + 0.5 * h, P, i)
    i0 = _current(t, t + 0.5 * h, P, i) if nr == 6 else 0.0  # the stage currents: i0 + di c h on this piece
    for r in range(7):
        k[0, r] = KF[l, r]
        yi[0, r] = Y[l, r]
    for r in range(nr):
        yi[1, r] = yi[0, r] + h * (A21 * k[0, r])
    _rhs(yi, 1, di, i0 + di * C2 * h, TF, TD, nr, P, i, k)
    for r in range(nr):
        yi[2, r] = yi[0, r] + h * (A31 * k[0, r] + A32 * k[1, r])
    _rhs(yi, 2, di, i0 + di * C3 * h, TF, TD, nr, P, i, k)
    for r in range(nr):
        yi[3, r] = yi[0, r] + h * (A41 * k[0, r] + A42 * k[1, r] + A43 * k[2, r])
    _rhs(yi, 3, di, i0 + di * C4 * h, TF, TD, nr, P, i, k)
    for r in range(nr):
        yi[4, r] = yi[0, r] + h * (A51 * k[0, r] + A52 * k[1, r] + A53 * k[2, r] + A54 * k[3, r])
    _rhs(yi, 4, di, i0 + di * C5 * h, TF, TD, nr, P, i, k)
    for r in range(nr):
        yi[5, r] = yi[0, r] + h * (A61 * k[0, r] + A62 * k[1, r] + A63 * k[2, r] + A64 * k[3, r] + A65 * k[4, r])
    _rhs(yi, 5, di, i0 + di * h, TF, TD, nr, P, i, k)
    for r in range(nr):  # y5 (5th order; FSAL: its rate is the next step's first stage)
        yi[6, r] = yi[0, r] + h * (B1 * k[0, r] + B3 * k[2, r] + B4 * k[3, r] + B5 * k[4, r] + B6 * k[5, r])
    _rhs(yi, 6, di, i0 + di * h, TF, TD, nr, P, i, k)
    total = 0.0  # the error norm
    for r in range(nr):
        err = h * (E1 * k[0, r] + E3 * k[2, r] + E4 * k[3, r] + E5 * k[4, r] + E6 * k[5, r] + E7 * k[6, r])
        sc = atol[r] + rtol * max(abs(yi[0, r]), abs(yi[6, r]))
        u = err / sc
        total += u * u
    en = math.sqrt(total / nr)
    if not math.isfinite(en):
        en = math.inf
    accept = en <= 1.0
    log_en = math.log(min(max(en, 1e-10), 1e10))
    if accept:
        factor = min(max(safety * math.exp(-alpha * log_en + beta * LE[l]), 0.2), 10.0)
    else:
        factor = min(max(safety * math.exp(-0.2 * log_en), 0.2), 0.9)
    h_next = max(h * factor, h_prop) if (accept and land) else h * factor
    NS[l] += 1
    if h_next < 1e-14 * period or NS[l] > P[i, MAXSTEPS]:
        OK[l] = False
    H[l] = h_next
    if accept:
        for r in range(nr):
            Y[l, r] = yi[6, r]
            KF[l, r] = k[6, r]
        if land:
            if nr == 7:  # FSAL across a kink: dH/dt on the new piece (no other rate depends on dI/dt)
                KF[l, 6] = _field_rate(yi[6, 6], _current_rate(t + h + 1e-9 * period, P, i), P, i)[1]
            T[l] = t_stop
            if j_ == 0:
                XR[i, c_] = yi[6, 0]
            Q[l] = q + 1
        else:
            T[l] = t + h
        LE[l] = max(log_en, math.log(1e-4))


@njit
def _start(l, i, T, H, Y, KF, LE, Q, NS, OK, P, Y0, K0, XR):
    T[l] = P[i, T0]
    H[l] = 1e-6 * P[i, PERIOD]
    for r in range(7):
        Y[l, r] = Y0[i, r]
        KF[l, r] = K0[i, r]
    LE[l] = 0.0
    Q[l] = 1
    NS[l] = 0
    OK[l] = True
    XR[i, 0] = Y0[i, 0]


@njit(parallel=True)
def run_kernel(P, PSI, Y0, K0, atol, ctrl, TF, TD, n_cycles, lanes, queues):
    """Every variant to its last rest instant: (x at the rest instants (N, n + 1), steps (N,), ok (N,)).
    TF, TD: ``force_table``'s (N, n) arrays, or (0, 2) arrays for the field state."""
    nr = 6 if TF.shape[0] > 0 else 7
    n = P.shape[0]
    XR = np.full((n, n_cycles + 1), np.nan)
    steps_out = np.zeros(n, np.int64)
    ok_out = np.zeros(n, np.bool_)
    for qi in prange(queues):
        # this queue's variants: qi, qi + queues, ...
        n_q = (n - qi + queues - 1) // queues
        L = min(lanes, n_q)
        T, H, LE = np.zeros(L), np.zeros(L), np.zeros(L)
        Y, KF = np.zeros((L, 7)), np.zeros((L, 7))
        Q, NS = np.zeros(L, np.int64), np.zeros(L, np.int64)
        OK = np.zeros(L, np.bool_)
        var = np.full(L, -1, np.int64)
        k, yi = np.zeros((7, 7)), np.zeros((7, 7))
        nxt = 0
        for l in range(L):
            var[l] = qi + nxt * queues
            nxt += 1
            _start(l, var[l], T, H, Y, KF, LE, Q, NS, OK, P, Y0, K0, XR)
        busy = L
        while busy > 0:
            for l in range(L):
                i = var[l]
                if i < 0:
                    continue
                _step(l, i, T, H, Y, KF, LE, Q, NS, OK, P, PSI, XR, atol, ctrl, k, yi, TF, TD, nr)
                if Q[l] > P[i, TOTAL] or not OK[l]:
                    steps_out[i] = NS[l]
                    ok_out[i] = OK[l] and np.all(np.isfinite(Y[l]))
                    if nxt < n_q:
                        var[l] = qi + nxt * queues
                        nxt += 1
                        _start(l, var[l], T, H, Y, KF, LE, Q, NS, OK, P, Y0, K0, XR)
                    else:
                        var[l] = -1
                        busy -= 1
    return XR, steps_out, ok_out


def default_queues():
    import numba

    return numba.get_num_threads()


def simulate(design, n_cycles, *, n_transient=1, settings=None, lanes=64, queues=None, inputs=None, table=0):
    """The peer on a batch design: dict of x_rest (N, n + 1), steps (N, n), steady_step (N,),
    num_steps (N,), ok (N,). ``inputs``: ``prepare``'s result, if already computed; ``table``: see
    ``prepare``."""
    inputs = prepare(design, n_cycles, settings, table) if inputs is None else inputs
    xr, num_steps, ok = run_kernel(*inputs, n_cycles, lanes, default_queues() if queues is None else queues)
    steps = np.diff(xr, axis=1)
    return dict(x_rest=xr, steps=steps, steady_step=steps[:, n_transient:].mean(axis=1), num_steps=num_steps, ok=ok)


def benchmark_designs(n, mu, seed=0):
    """The benchmark's variants (benchmarks/bench_sweep.py): the paper's preset at 10 Hz, prestress
    1.885e6 N/m, return permeability ``mu``, a Latin hypercube of peak current 2-4 A x slider mass 1-2 kg."""
    import msidm_jax as mj

    rng = np.random.default_rng(seed)
    u = (np.stack([rng.permutation(n), rng.permutation(n)], 1) + rng.random((n, 2))) / n
    base = mj.set_params(mj.preset(), **{"coil.return_permeability": mu, "mechanics.prestress_stiffness": 1.885e6})
    import jax.numpy as jnp

    return mj.set_params(mj.broadcast_design(base, n), **{"drive.current_max": jnp.asarray(2.0 + 2.0 * u[:, 0]),
                                                         "mechanics.slider_mass": jnp.asarray(1.0 + u[:, 1])})


def main():
    import argparse

    ap = argparse.ArgumentParser(description="the numba peer against simulate_batch: steps per cycle and steady steps")
    ap.add_argument("--variants", type=int, default=64)
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--mu", type=float, nargs="+", default=[1.0, 33.26])
    ap.add_argument("--table", type=int, default=0, help="force-table nodes (0: the field state)")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import msidm_jax as mj

    for mu in args.mu:
        d = benchmark_designs(args.variants, mu)
        peer = simulate(d, args.cycles, table=args.table)
        res = mj.simulate_batch(d, args.cycles, smooth=False)
        eng = np.asarray(res.steady_step)
        bar = np.maximum(0.01 * np.abs(eng), 10e-9)
        worst = np.max(np.abs(peer["steady_step"] - eng) / bar)
        ns_e, ns_p = np.asarray(res.num_steps), peer["num_steps"]
        print(f"mu_m = {mu:g}: steps/cycle engine {ns_e.mean() / args.cycles:.1f}, peer {ns_p.mean() / args.cycles:.1f}; "
              f"lanes with equal step counts {np.mean(ns_e == ns_p):.0%}; worst |peer - engine| / bar {worst:.2e}; "
              f"peer ok {peer['ok'].sum()}/{args.variants}, engine status counts "
              f"{np.bincount(np.asarray(res.status), minlength=5).tolist()}")


if __name__ == "__main__":
    main()
