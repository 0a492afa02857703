"""Shared plotting for the sweep scripts: step-size and speed maps over two grid parameters.

The maps come from ``msidm_jax.plotting.sweep_maps``: log colour scales where the values span
decades (symmetric log, centred on zero, where some steps are backward), lengths in nm / µm / mm,
variants without a result grey and crossed, and the validity limits that apply drawn where they
cross value / bound = 1, hatched on the broken side.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import xarray as xr

from msidm_jax import plotting

HERE = Path(__file__).resolve().parent


def axis(ds, name):
    """(values, axis label) of a coordinate: lengths in nm / µm / mm, other units as stored."""
    return plotting.sweep_axis(ds, name)


def ok_values(ds, var):
    """A result variable where the status is 0 (ok), NaN elsewhere."""
    return ds[var].where(ds.status == 0)


def plot_maps(name, x, y, log=(False, False), extra=None):
    """Parse [FILE.nc] [--out PNG], draw steady step and mean velocity over (x, y), save, return ds.

    ``log``: log scales of the x and y axes; ``extra(ds, ax)`` draws a third panel.
    """
    p = argparse.ArgumentParser(description=f"plot the {name} sweep")
    p.add_argument("file", nargs="?", default=str(HERE / f"{name}.nc"))
    p.add_argument("--out", default=None, help="PNG file (default: next to the .nc)")
    args = p.parse_args()
    ds = xr.open_dataset(args.file)
    out = Path(args.out) if args.out else Path(args.file).with_suffix(".png")
    fig, axes = plotting.figure(1, 3 if extra else 2, panel=(5.6, 4.4))
    plotting.sweep_maps(ds, x, y, axes=axes[:2], xscale="log" if log[0] else "linear",
                        yscale="log" if log[1] else "linear")
    if extra:
        extra(ds, axes[2])
    bad = int((ds.status != 0).sum())
    fig.suptitle(f"{ds.attrs.get('title', name)}: {int(ds.sizes[x] * ds.sizes[y])} variants, "
                 f"{int(ds.sizes['cycle'])} cycles ({bad} with status ≠ ok)")
    plotting.savefig(fig, out)
    print(f"wrote {out}")
    return ds
