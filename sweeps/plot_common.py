"""Shared plotting for the sweep scripts: step-size and speed maps over two grid parameters."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

HERE = Path(__file__).resolve().parent

SCALE = {"m": (1e3, "mm"), "kg": (1.0, "kg"), "N/m": (1.0, "N/m"), "N*s/m": (1.0, "N s/m"), "A": (1.0, "A"),
         "Hz": (1.0, "Hz"), "1": (1.0, "")}


def _axis(ds, name):
    unit = ds[name].attrs.get("units", "")
    factor, label = SCALE.get(unit, (1.0, unit))
    return ds[name].values * factor, f"{name} ({label})" if label else name


def plot_maps(name, x, y, log=(False, False), extra=None):
    """Parse [FILE.nc] [--out PNG], draw steady step and mean velocity over (x, y), save, return ds."""
    p = argparse.ArgumentParser(description=f"plot the {name} sweep")
    p.add_argument("file", nargs="?", default=str(HERE / f"{name}.nc"))
    p.add_argument("--out", default=None, help="PNG file (default: next to the .nc)")
    args = p.parse_args()
    ds = xr.open_dataset(args.file)
    out = Path(args.out) if args.out else Path(args.file).with_suffix(".png")
    ok = ds.status == 0
    step = ds.steady_step.where(ok).transpose(y, x) * 1e9
    speed = ds.mean_velocity.where(ok).transpose(y, x) * 1e6
    xv, xl = _axis(ds, x)
    yv, yl = _axis(ds, y)
    n_plots = 3 if extra else 2
    fig, axes = plt.subplots(1, n_plots, figsize=(5.2 * n_plots, 4.3))
    for ax, data, title, unit in ((axes[0], step, "steady step", "nm"), (axes[1], speed, "mean velocity", "µm/s")):
        m = ax.pcolormesh(xv, yv, data.values, shading="nearest", cmap="viridis")
        cs = ax.contour(xv, yv, data.values, colors="w", linewidths=0.6)
        ax.clabel(cs, fontsize=7, fmt="%.3g")
        fig.colorbar(m, ax=ax, label=f"{title} ({unit})")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_xscale("log" if log[0] else "linear")
        ax.set_yscale("log" if log[1] else "linear")
        ax.set_title(title)
        bad = (~ok).transpose(y, x).values
        if bad.any():
            xx, yy = np.meshgrid(xv, yv)
            ax.plot(xx[bad], yy[bad], "rx", ms=4, label="failed")
            ax.legend(loc="upper right", fontsize=7)
    if extra:
        extra(ds, axes[2])
    fig.suptitle(f"{ds.attrs.get('title', name)}: {int(ds.sizes[x] * ds.sizes[y])} variants, "
                 f"{int(ds.sizes['cycle'])} cycles ({int((~ok).sum())} failed)")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")
    return ds
