"""Where the batch engine's steps go, and what other methods take (issue 18, "cut the steps per cycle").

    python benchmarks/steps_by_method.py [--cycles 4] [--current 3] [--slider 1.5] [--regimes 1 33.26]

The benchmark's design (benchmarks/bench_sweep.py: the paper's preset at 10 Hz, prestress
1.885e6 N/m; here one point, the centre of its sample) in both regimes, integrated piece by piece
between the drive's kinks at the engine's error control (rtol 1e-6; atol 1e-12 m for positions,
1e-8 m/s for velocities, 1e-4 A/m for the field) by three methods:

- ``RK45``: SciPy's Dormand-Prince 5(4), the engine's method (accepted steps only; the engine's
  counts also hold its rejected steps);
- ``Radau``: SciPy's Radau IIA of order 5, implicit and L-stable, with the exact Jacobian (jax);
- ``ETD3``: exponential time differencing, a prototype written here: y' = A y + N(t, y), A the
  Jacobian of the stuck mechanism (slider, counter mass and bristles at rest: constant per
  design), applied through its eigen-decomposition (phi functions of h lambda, elementwise);
  N the rest (drive force, the LuGre nonlinearity, the backward travel, the field).
  Cox & Matthews' ETD3RK (nodes 0, 1/2, 1; classical order 3), error estimated against the
  trapezoidal ETD2 on the same stages: h (4 phi3 - 2 phi2)(h A) (N1 - 2 N2 + N3); I-controller
  (safety 0.9, exponent 1/3). The stuck phase's linear modes are integrated exactly.

Printed: the stuck mechanism's eigenvalues, then per method the steps of the last cycle by phase
band (0 = the rest instant at the end of the fast edge), and the steady step against an rtol 1e-10
``simulate`` solve over the max(1 %, 10 nm) bar. Counts, no timings (the Python loop of the
prototype is slow).
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import msidm_jax as mj  # noqa: E402

BANDS = [(-0.001, 0.0), (0.0, 0.001), (0.001, 0.01), (0.01, 0.05), (0.05, 0.2), (0.2, 0.5), (0.5, 0.999)]


def phis(z):
    """(e^z, phi1, phi2, phi3) of complex z, elementwise; Taylor series where |z| < 1e-2."""
    e = np.exp(z)
    small = np.abs(z) < 1e-2
    zs = np.where(small, 1.0, z)
    p1 = np.where(small, 1 + z / 2 + z * z / 6 + z ** 3 / 24, (e - 1) / zs)
    p2 = np.where(small, 1 / 2 + z / 6 + z * z / 24 + z ** 3 / 120, (e - 1 - z) / zs ** 2)
    p3 = np.where(small, 1 / 6 + z / 24 + z * z / 120 + z ** 3 / 720, (e - 1 - z - z * z / 2) / zs ** 3)
    return e, p1, p2, p3


def stuck_matrix(f, stops):
    """The Jacobian of the mechanical rows (x, v, y, w, z) at rest, zero elsewhere (7 x 7)."""
    jac = np.asarray(jax.jacfwd(f, argnums=1)(stops[0], np.zeros(7), stops[0]))
    a = np.zeros((7, 7))
    a[:5, :5] = jac[:5, :5]
    return a


def etd3_piece(F, a_mat, lam, V, Vi, t, t_end, y, h, atol, rtol, times):
    """ETD3RK(2) from t to t_end (one piece of the drive); returns (y, h, rejected steps)."""
    rejected = 0
    n1_phys = F(t, y) - a_mat @ y
    while t < t_end - 1e-15:
        hh = min(h, t_end - t)
        land = hh >= t_end - t - 1e-15
        u, n1 = Vi @ y, Vi @ n1_phys
        e_half, p1_half, _, _ = phis(hh * lam / 2)
        e1, p1, p2, p3 = phis(hh * lam)
        u2 = np.real(V @ (e_half * u + hh / 2 * p1_half * n1))
        n2 = Vi @ (F(t + hh / 2, u2) - a_mat @ u2)
        u3 = np.real(V @ (e1 * u + hh * p1 * (2 * n2 - n1)))
        n3 = Vi @ (F(t + hh, u3) - a_mat @ u3)
        y_new = np.real(V @ (e1 * u + hh * ((p1 - 3 * p2 + 4 * p3) * n1 + (4 * p2 - 8 * p3) * n2
                                             + (4 * p3 - p2) * n3)))
        err = np.real(V @ (hh * (4 * p3 - 2 * p2) * (n1 - 2 * n2 + n3)))
        en = np.sqrt(np.mean((err / (atol + rtol * np.maximum(np.abs(y), np.abs(y_new)))) ** 2))
        en = en if np.isfinite(en) else 1e10
        factor = 0.9 * max(en, 1e-10) ** (-1 / 3)
        if en <= 1.0:
            times.append(t)
            t = t_end if land else t + hh
            y = y_new
            n1_phys = F(t, y) - a_mat @ y
            h = max(h, hh * min(max(factor, 0.2), 5.0)) if land else hh * min(max(factor, 0.2), 5.0)
        else:
            rejected += 1
            h = hh * min(max(factor, 0.2), 0.9)
    return y, h, rejected


def integrate(design, n_cycles, method, atol, rtol):
    """(slider position at the rest instants, accepted step start times, rejected steps)."""
    f, y, stops = mj.ode_system(design, n_cycles)
    fj, jac = jax.jit(f), jax.jit(jax.jacfwd(f, argnums=1))
    period = 1.0 / float(design.drive.frequency)
    if method == "ETD3":
        a_mat = stuck_matrix(f, stops)
        lam5, v5 = np.linalg.eig(a_mat[:5, :5])
        lam = np.concatenate([lam5, [0.0, 0.0]]).astype(complex)
        V = np.eye(7, dtype=complex)
        V[:5, :5] = v5
        Vi = np.linalg.inv(V)
    x_rest, times, rejected, h = [y[0]], [], 0, 1e-6 * period
    for a, b in zip(stops[:-1], stops[1:]):
        mid = 0.5 * (a + b)

        def F(tt, yy):
            return np.asarray(fj(tt, yy, mid))

        if method == "ETD3":
            y, h, rej = etd3_piece(F, a_mat, lam, V, Vi, a, b, y, h, atol, rtol, times)
            rejected += rej
        else:
            options = dict(jac=lambda tt, yy: np.asarray(jac(tt, yy, mid))) if method == "Radau" else {}
            sol = solve_ivp(F, (a, b), y, method=method, rtol=rtol, atol=atol, **options)
            times.extend(sol.t[:-1])
            y = sol.y[:, -1]
        if abs((b - stops[0]) / period - round((b - stops[0]) / period)) < 1e-9:
            x_rest.append(y[0])
    return np.array(x_rest), np.array(times), rejected, stops, period


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=4)
    ap.add_argument("--current", type=float, default=3.0, help="peak current, A")
    ap.add_argument("--slider", type=float, default=1.5, help="slider mass, kg")
    ap.add_argument("--regimes", type=float, nargs="+", default=[1.0, 33.26], help="coil.return_permeability values")
    ap.add_argument("--methods", nargs="+", default=["RK45", "Radau", "ETD3"])
    args = ap.parse_args()
    if args.cycles < 3:
        ap.error(f"--cycles {args.cycles}: must be >= 3 (a transient cycle, then the steady ones)")
    s = mj.EngineSettings()
    atol = np.array([s.atol_position, s.atol_velocity, s.atol_position, s.atol_velocity, s.atol_position,
                     s.atol_position, s.atol_field])
    for mu in args.regimes:
        d = mj.set_params(mj.preset(), **{"coil.return_permeability": mu, "mechanics.prestress_stiffness": 1.885e6,
                                          "drive.current_max": args.current, "mechanics.slider_mass": args.slider})
        f, _, stops = mj.ode_system(d, args.cycles)
        lam = np.linalg.eigvals(stuck_matrix(f, stops)[:5, :5])
        print(f"return permeability {mu:g}: stuck mechanism's eigenvalues (1/s) "
              + ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in sorted(lam, key=lambda z: -abs(z))))
        ref = float(jax.jit(lambda d: mj.simulate(d, args.cycles, samples_per_cycle=1, rtol=1e-10, atol=1e-14,
                                                  atol_velocity=1e-10).steady_step)(d))
        bar = max(0.01 * abs(ref), 10e-9)
        for method in args.methods:
            x_rest, times, rejected, stops, period = integrate(d, args.cycles, method, atol, s.rtol)
            step = float(np.mean(np.diff(x_rest)[1:]))
            t_last = stops[0] + (args.cycles - 1) * period  # the last cycle: the fast edge, then the rise
            sel = (times >= t_last) & (times < t_last + period)
            t, h = times[sel], np.diff(times[sel], append=t_last + period)
            phase = (t - (stops[1] + (args.cycles - 1) * period)) / period  # 0: the end of the fast edge
            bands = []
            for lo, hi in BANDS:
                m = (phase >= lo) & (phase < hi)
                bands.append(f"{lo:g}-{hi:g}: {m.sum()} (h {np.median(h[m]) if m.any() else 0:.2g} s)")
            rej = (f"{rejected / args.cycles:.0f} rejected per cycle" if method == "ETD3"
                   else "SciPy's rejections not counted")
            print(f"  {method:5s}: {sel.sum()} accepted steps in the last cycle ({rej}); steady step {step:.5e} m, "
                  f"rtol 1e-10 reference {ref:.5e} m, error / bar {abs(step - ref) / bar:.3f}", flush=True)
            print("         by phase band: " + "; ".join(bands), flush=True)
            if method == "RK45":
                quiet = (phase >= 0.05) & (phase < 0.999)
                print(f"         in the quasi-static bands (0.05-0.999): median h |lambda|max = "
                      f"{np.median(h[quiet]) * np.max(np.abs(lam)):.2f} (DP5's real-axis limit 3.31)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
