"""zhao2018's own targets (the two 10 Hz steps and the stick-slip conditions up to 120 Hz) fitted on the
physics option coil.eddy = 'diffusion', from its held-out fit (docs/heldout/heldout.json), and its
predictions. This fit is the shipped preset zhao2018 (issue 16, point 5): it reaches a lower objective
than msidm calibrate's three starts on the same problem (docs/calibration.md, "Results"). With
``--write FILE.toml`` it writes the fit as a preset file (as msidm calibrate does).

    python sweeps/zhao2018_on_eddy_diffusion.py [--max-steps 30] [--write msidm_jax/presets/zhao2018.toml]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from msidm_jax.calibrate import heldout, run  # noqa: E402
from msidm_jax.calibrate.fit import fit  # noqa: E402
from msidm_jax.calibrate.problem import design_of  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-steps", type=int, default=30, help="Levenberg-Marquardt steps at most (default 30)")
    ap.add_argument("--write", metavar="FILE.toml", help="write the fit as a preset file named zhao2018 (default: nothing)")
    args = ap.parse_args(argv)
    if args.max_steps < 1:
        ap.error(f"--max-steps {args.max_steps}: must be >= 1")
    t0 = time.perf_counter()
    entry = json.loads((REPO / "docs/heldout/heldout.json").read_text())["option_sets"]["eddy_diffusion"]
    base = heldout.fitted_design(entry)  # a Problem's base is static (hashed): plain floats
    problem = dataclasses.replace(run.paper_problem(base), start_from_base=True)
    res = fit(problem, starts=1, max_steps=args.max_steps, log=lambda *a: print(*a, flush=True))
    for p, v in zip(problem.parameters, res.values):
        print(f"  {p.name:32s} {float(v):.6g} {p.unit}")
    print(f"residuals (sigma): {', '.join(f'{r:+.4f}' for r in np.asarray(res.residuals))}; cost {res.cost:.4g}")
    pred = heldout.predict(design_of(problem, jax.numpy.asarray(res.values)), heldout.FULL)
    print(f"predicted: 120 Hz index {pred['staircase_120Hz']['index']:.3f}, 20 Hz index "
          f"{pred['staircase_20Hz']['index']:.3f}, staircase frequency {pred['staircase_frequency_Hz']:.0f} Hz; "
          f"fitted: stick-slip lost at {pred['max_working_frequency_Hz']:.1f} Hz")
    if args.write:
        from msidm_jax.calibrate.report import write_preset

        write_preset(args.write, res, name="zhao2018", description="paper preset calibrated to Zhao (2018)'s reported "
                     "results", source="paper calibration (msidm calibrate's targets and prior), started from the "
                     "held-out fit: sweeps/zhao2018_on_eddy_diffusion.py", static=run.static_options(base))
        print(f"wrote {args.write}")
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
