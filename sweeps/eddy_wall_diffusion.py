"""The body's wall share s from the wall's diffusion: which share of the lumped wall's eddy loss the
real (diffusing) steel tube dissipates, self-consistently, at the paper's three drive points.

    python sweeps/eddy_wall_diffusion.py [--out docs/heldout/eddy_wall] [--permeabilities 100 400 1000]

`coil.eddy = lumped` puts the whole 11.5 mm wall into one mode with the flux spread uniformly (the
low-frequency limit, an upper bound at the 0.35 ms current fall); sweeps/heldout_eddy_wall.py scanned
its share s of the steel's conductivity by hand. Here s is computed: the wall's exact radial
diffusion (``wall_eddy_impedance``) driven by the rod flux of a simulation, its eddy loss per period
over the lumped wall's (``wall_share``), iterated with the lumped model at that share until the flux
it makes gives the same share back. Design: the held-out fit of ``eddy_rod`` (docs/heldout/heldout.json,
the rod's eddy currents, fitted to the two 10 Hz steps). Writes wall_share.json, wall_share.md and
wall_share.png in --out.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import msidm_jax as mj  # noqa: E402
from msidm_jax.calibrate import heldout  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
POINTS = ((0.4, 10.0), (4.0, 10.0), (4.0, 120.0))  # (A, Hz): the paper's two steps and its 120 Hz line
SAMPLES = 8192      # per period: 12 us at 10 Hz, 36 samples over the 0.35 ms fall
N_CYCLES = 4        # the last one is used (the field is periodic after the first)
MU0 = 4e-7 * math.pi  # H/m


def eddy_rod_design():
    """The held-out fit of option set eddy_rod (rod eddy currents, wall insulating), from docs/heldout."""
    entry = json.loads((REPO / "docs/heldout/heldout.json").read_text())["option_sets"]["eddy_rod"]
    return heldout.fitted_design(entry)


def last_period_flux(design):
    sim = mj.simulate(design, N_CYCLES, samples_per_cycle=SAMPLES, track_tension=False)
    h = np.asarray(sim.field)[(N_CYCLES - 1) * SAMPLES:N_CYCLES * SAMPLES]
    flux = MU0 * float(design.rod.area) * (h + np.asarray(mj.magnetization(h, design.material)))
    return flux, float(sim.steady_step)


def rms_share(wall, flux, period):
    """The share that matches the wall's eddy MMF in rms instead of in loss: ||MMF_e|| / (G_wall ||dPhi/dt||),
    which counts the skin's reactive part too (an upper reading; the lumped mode cannot match its shape)."""
    w, spec, z = mj.wall_eddy_spectrum(wall, flux, period)
    g = float(mj.eddy_conductances(wall).wall)
    return float(np.sqrt(np.sum(np.abs(z * spec) ** 2) / np.sum(np.abs(1j * w * g * spec) ** 2)))


def self_consistent_share(design, sigma, tol=1e-3, max_iter=12):
    """Iterate s -> wall_share(flux of the lumped model at s): the share the wall's own diffusion gives back."""
    s, history = 0.0, []
    wall = mj.set_params(design, **{"housing.conductivity": sigma})
    for _ in range(max_iter):
        flux, step = last_period_flux(mj.set_params(design, **{"housing.conductivity": s * sigma}))
        period = 1.0 / float(design.drive.frequency)
        s_new = mj.wall_share(wall, flux, period)
        history.append(dict(share_in=s, share_out=s_new, step=step, rms_share=rms_share(wall, flux, period)))
        if abs(s_new - s) < tol:
            return s_new, history
        s = s_new
    raise RuntimeError(f"the wall share did not settle in {max_iter} iterations: {history}")


def plot(path, design, sigma, mu_s, share):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from msidm_jax import plotting

    wall = mj.set_params(design, **{"housing.conductivity": sigma, "housing.permeability": mu_s})
    w = np.geomspace(1.0, 1e6, 400)
    z = mj.wall_eddy_impedance(wall, w) - mj.wall_eddy_impedance(wall, 0.0)  # the eddy part, Z(jw) - Z(0)
    g = float(mj.eddy_conductances(wall).wall)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.semilogx(w / (2 * math.pi), z.imag / (w * g), label="loss part Im(Z - Z0) / (w G_wall)")
    a.semilogx(w / (2 * math.pi), z.real / (w * g), "--", label="reactive part Re(Z - Z0) / (w G_wall)")
    a.axvline(1.0 / (2 * math.pi * 0.35e-3), color="0.5", lw=0.8)
    a.text(1.0 / (2 * math.pi * 0.35e-3), 0.5, " 1/(2 pi 0.35 ms)", color="0.4", fontsize=8)
    a.set_xlabel(plotting.label("frequency", "Hz"))
    a.set_ylabel(plotting.label("diffusing wall / lumped wall", "1"))
    a.set_title(f"tube wall, mu_s = {mu_s:g}")
    a.legend(fontsize=8)
    d4 = mj.set_params(design, **{"drive.current_max": 4.0, "drive.frequency": 10.0,
                                 "housing.conductivity": share * sigma, "housing.permeability": mu_s})
    flux, _ = last_period_flux(d4)
    period = 0.1
    t = np.arange(SAMPLES) * period / SAMPLES
    wn, spec, zn = mj.wall_eddy_spectrum(wall, flux, period)
    mmf = np.fft.irfft(zn * spec, n=SAMPLES)
    rate = np.fft.irfft(1j * wn * spec, n=SAMPLES)
    k = int(np.argmin(rate))
    sl = slice(max(k - 150, 0), min(k + 400, SAMPLES))
    b.plot(1e3 * (t[sl] - t[k]), mmf[sl], label="diffusing wall (exact)")
    b.plot(1e3 * (t[sl] - t[k]), g * rate[sl], "--", label="lumped wall, s = 1")
    b.plot(1e3 * (t[sl] - t[k]), share * g * rate[sl], ":", label=f"lumped wall, s = {share:.3f}")
    b.set_xlabel(plotting.label("time from the fastest flux fall, 10 Hz 4 A", "ms"))
    b.set_ylabel(plotting.label("wall eddy MMF", "A"))
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/heldout/eddy_wall", help="output folder (default docs/heldout/eddy_wall)")
    ap.add_argument("--permeabilities", type=float, nargs="+", default=[100.0, 400.0, 1000.0],
                    help="relative permeabilities of the steel to try (default 100 400 1000; the model's 400)")
    args = ap.parse_args(argv)
    if not all(m >= 1.0 for m in args.permeabilities):
        ap.error(f"--permeabilities {args.permeabilities}: each must be >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = eddy_rod_design()
    sigma = float(mj.Design().housing.conductivity)
    rows = []
    for mu_s in args.permeabilities:
        for current, freq in POINTS:
            d = mj.set_params(base, **{"drive.current_max": current, "drive.frequency": freq,
                                       "housing.permeability": mu_s})
            share, history = self_consistent_share(d, sigma)
            rows.append(dict(permeability=mu_s, current=current, frequency=freq, share=share,
                             rms_share=history[-1]["rms_share"],
                             step_rod_only=history[0]["step"], step_at_share=history[-1]["step"],
                             iterations=len(history)))
            print(f"mu_s {mu_s:g}, {current:g} A, {freq:g} Hz: s = {share:.4f} (rms {history[-1]['rms_share']:.4f}) "
                  f"(step {history[0]['step'] * 1e6:.3f} um rod only, {history[-1]['step'] * 1e6:.3f} um at s; "
                  f"{len(history)} iterations)", flush=True)
    (out / "wall_share.json").write_text(json.dumps(dict(rows=rows, samples_per_period=SAMPLES,
                                                         n_cycles=N_CYCLES, conductivity=sigma), indent=2))
    lines = ["# The wall share from the wall's diffusion (sweeps/eddy_wall_diffusion.py)", "",
             "Design: the held-out fit of `eddy_rod` (not re-fitted at s). s: the diffusing wall's eddy loss "
             "per period over the lumped wall's, self-consistent (the lumped model at s makes the flux that "
             "gives s back).", "",
             "s_rms: the share that matches the eddy MMF's rms instead (it counts the skin's reactive part), "
             "on the flux at s.", "",
             "| steel mu_s | drive | s | s_rms | step, rod only | step at s | iterations |",
             "|---:|---|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['permeability']:g} | {r['current']:g} A, {r['frequency']:g} Hz | {r['share']:.4f} | {r['rms_share']:.4f} | "
              f"{r['step_rod_only'] * 1e6:.3f} µm | {r['step_at_share'] * 1e6:.3f} µm | {r['iterations']} |" for r in rows]
    (out / "wall_share.md").write_text("\n".join(lines) + "\n")
    mid = next(r for r in rows if r["permeability"] == 400.0 and r["current"] == 4.0 and r["frequency"] == 10.0) \
        if 400.0 in args.permeabilities else rows[1]
    plot(out / "wall_share.png", base, sigma, mid["permeability"], mid["share"])
    print(f"wrote wall_share.json, wall_share.md, wall_share.png to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
