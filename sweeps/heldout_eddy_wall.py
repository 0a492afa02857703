"""Held-out validation with the body's eddy currents scaled between the rod alone and the lumped wall.

    python sweeps/heldout_eddy_wall.py [--out docs/heldout/eddy_wall] [--fractions 0.03 0.1 0.3 0.5 0.7 0.85]

`msidm validate` brackets the eddy currents: ``eddy_rod`` (the rod's alone, the body insulating) and
``eddy_lumped`` (the rod plus the whole tube wall as one mode, an upper bound of the body's lag at
the impact's time scale: docs/model.md, "Eddy currents"). During the 0.35 ms current fall the
return flux crowds into a skin of ~0.3 mm of the 11.5 mm wall, so the wall's effective share lies
between. This script fits the two 10 Hz steps (as ``msidm validate``) with the wall's conductivity
scaled by each fraction and writes each one's predictions (heldout.md / heldout.json in --out):
does any share that still meets the two steps make the paper's straight line at 120 Hz?
"""

from __future__ import annotations

import argparse
import dataclasses

import jax

jax.config.update("jax_enable_x64", True)

import msidm_jax as mj  # noqa: E402
from msidm_jax.calibrate import heldout  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/heldout/eddy_wall", help="output folder (default docs/heldout/eddy_wall)")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.03, 0.1, 0.3, 0.5, 0.7, 0.85],
                    help="shares of the steel's conductivity given to the lumped wall (default 0.03 0.1 0.3 0.5 0.7 0.85)")
    args = ap.parse_args(argv)
    if not all(0.0 < f <= 1.0 for f in args.fractions):
        ap.error(f"--fractions {args.fractions}: each must be in (0, 1]")
    sigma = float(mj.Design().housing.conductivity)
    sets = {f"eddy_wall_{f:g}": {"coil.eddy": "lumped", "housing.conductivity": f * sigma} for f in args.fractions}
    settings = dataclasses.replace(heldout.FULL, sensor=False, regime_models=())
    report = heldout.run_heldout(args.out, option_sets=sets, settings=settings)
    for name in sets:
        r = report["option_sets"][name]
        p = r["predictions"]
        print(f"{name}: residuals {', '.join(f'{x:+.2f}' for x in r['residuals_sigma'])} sigma, "
              f"120 Hz index {p['staircase_120Hz']['index']:.2f}, 20 Hz index {p['staircase_20Hz']['index']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
