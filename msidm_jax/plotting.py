"""Every figure the project makes, in one style: quantities with units on every axis, lengths in
nm / µm / mm chosen from the data, log colour scales where values span decades, a legend
wherever there are several lines.

matplotlib is imported inside the functions, so ``import msidm_jax`` stays light; without a
display (and with no ``MPLBACKEND``) the Agg backend is chosen. ``figure`` applies the style
(to the global rcParams, or only inside ``with style():``), the helpers draw on given axes and
``savefig`` writes the file atomically.

Scales: data whose non-zero magnitudes span more than ``DECADES`` decades get a log scale when
they are all positive, and a *symmetric* log scale (linear within ``±linthresh``, diverging
colour map centred on zero for maps) when some are zero or negative (a backward step), so that
the sign stays visible instead of being masked.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np

from ._validation import atomic_write

DECADES = 1.5   # more than this many decades between the smallest and largest magnitude -> log
DPI = 130
PANEL = (5.4, 4.0)  # inches per panel

STYLE = {
    "figure.figsize": PANEL, "savefig.dpi": DPI, "figure.dpi": 100,
    "font.size": 10.0, "axes.titlesize": 10.5, "axes.labelsize": 10.0, "figure.titlesize": 11.5,
    "xtick.labelsize": 9.0, "ytick.labelsize": 9.0, "legend.fontsize": 8.5, "legend.framealpha": 0.85,
    "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.6,
    "lines.linewidth": 1.4, "lines.markersize": 4.5, "image.cmap": "viridis",
    "axes.formatter.limits": (-4, 5), "axes.formatter.use_mathtext": True,
}
SEQUENTIAL, DIVERGING, MISSING = "viridis", "RdBu_r", "0.8"  # colour maps; colour of NaN cells
_PREFIXES = {-12: "p", -9: "n", -6: "µ", -3: "m", 0: "", 3: "k", 6: "M"}


# ------------------------------------------------------------------------------ matplotlib, style

def pyplot(headless: bool = False):
    """matplotlib.pyplot, with the Agg backend when there is no display (or ``headless``, for
    code that only writes files), unless MPLBACKEND is set or pyplot is already in use."""
    import matplotlib

    has_display = sys.platform in ("darwin", "win32") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    if "matplotlib.pyplot" not in sys.modules and not os.environ.get("MPLBACKEND") and (headless or not has_display):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def style():
    """Context manager: the project's style inside the block only (rcParams restored after)."""
    import matplotlib

    return matplotlib.rc_context(STYLE)


def figure(nrows: int = 1, ncols: int = 1, *, panel=PANEL, headless: bool = False, **subplots):
    """(fig, axes) of ``nrows x ncols`` panels of ``panel`` inches, in the project's style.

    The style goes into the global rcParams (scoped when called inside ``with style():``);
    ``axes`` is one Axes for 1 x 1, else an array; extra keywords go to ``plt.subplots``.
    """
    plt = pyplot(headless)
    plt.rcParams.update(STYLE)
    subplots.setdefault("layout", "constrained")
    subplots.setdefault("figsize", (panel[0] * ncols, panel[1] * nrows))
    return plt.subplots(nrows, ncols, **subplots)


def savefig(fig, path, *, close: bool = True):
    """Write ``fig`` to ``path`` (atomically, DPI dpi, trimmed to its content); closes it unless
    ``close=False`` (a notebook keeps its figures to show them)."""
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    try:
        fmt = Path(path).suffix.lstrip(".").lower() or "png"
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=DPI, bbox_inches="tight", pad_inches=0.08, format=fmt))
    finally:
        if close:
            pyplot().close(fig)
    return path


# ------------------------------------------------------------------------------ units and labels

def scaled(values, unit: str, *, lowest: int = -9, highest: int = 0):
    """(values / 10^k, prefixed unit) with k a multiple of 3 in [lowest, highest] such that the
    largest finite magnitude lies in [1, 1000) where it can: ``scaled([2e-7], "m") -> ([200.], "nm")``,
    ``scaled([3e-6], "m/s") -> ([3.], "µm/s")``. All zero: 10^lowest."""
    v = np.asarray(values, dtype=float)
    mag = np.abs(v[np.isfinite(v)])
    top = float(mag.max()) if mag.size else 0.0
    k = lowest if top == 0 else int(np.clip(3 * math.floor(math.log10(top) / 3 + 1e-9), lowest, highest))
    return v / 10.0 ** k, _PREFIXES[k] + unit


def length_axis(values_m):
    """(scaled values, "nm" | "µm" | "mm" | "m") for lengths given in metres."""
    return scaled(values_m, "m")


def to_unit(values, unit: str, base: str):
    """SI values (in ``base``) expressed in the prefixed ``unit``: ``to_unit(2e-7, "nm", "m") -> 200``."""
    prefix = unit[:len(unit) - len(base)] if unit.endswith(base) else None
    powers = {p: k for k, p in _PREFIXES.items()}
    if prefix not in powers:
        raise ValueError(f"{unit!r} is not a prefixed {base!r}")
    return np.asarray(values, dtype=float) / 10.0 ** powers[prefix]


def label(quantity: str, unit: str) -> str:
    """Axis label ``"quantity (unit)"``; a dimensionless unit ("1" or "") reads "(–)"."""
    unit = {"1": "–", "": "–"}.get(unit, unit).replace("*", "·")
    return f"{quantity} ({unit})"


# ------------------------------------------------------------------------------ scales

def scale_kind(values, log=None) -> str:
    """``"linear"``, ``"log"`` or ``"symlog"`` for ``values`` (NaNs ignored).

    ``log=None``: log when the non-zero magnitudes span more than DECADES decades (symlog if any
    value is zero or negative); ``True``: log/symlog regardless; ``False``: linear.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    nz = np.abs(v[v != 0])
    if log is False or nz.size == 0:
        return "linear"
    if log is None and nz.max() <= nz.min() * 10 ** DECADES:
        return "linear"
    return "log" if np.all(v > 0) else "symlog"


def linthresh(values) -> float:
    """Linear range ±linthresh of a symmetric log scale: a power of ten at about the 5 % quantile
    of the non-zero magnitudes, and at most 4 decades below the largest."""
    v = np.asarray(values, dtype=float)
    nz = np.abs(v[np.isfinite(v) & (v != 0)])
    if nz.size == 0:
        return 1.0
    return 10.0 ** math.floor(math.log10(max(np.percentile(nz, 5), nz.max() * 1e-4)))


def plain_log_ticks(axis, values, decades: float = 2.0):
    """On a log axis spanning at most ``decades`` decades: ticks at 1, 2, 5 x 10^k written as plain
    numbers (the default labels every minor tick in scientific notation, and they overlap)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size and v.max() <= 10.0 ** decades * v.min():
        axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        axis.set_minor_formatter(NullFormatter())


def autoscale(ax, values, which: str = "y", log=None, thresh: float | None = None) -> str:
    """Set the ``which`` ("x" or "y") scale of ``ax`` by ``scale_kind(values, log)``; a symmetric
    log scale is linear within ±``thresh`` (default ``linthresh(values)``). Returns the kind."""
    kind = scale_kind(values, log)
    setter = ax.set_xscale if which == "x" else ax.set_yscale
    if kind == "symlog":
        setter(kind, linthresh=linthresh(values) if thresh is None else thresh)
    else:
        setter(kind)
    if kind == "log":
        plain_log_ticks(ax.xaxis if which == "x" else ax.yaxis, values)
    return kind


def _edges(c, log):
    """Cell edges of grid centres ``c`` (geometric midpoints on a log axis)."""
    c = np.asarray(c, dtype=float)
    if log and np.all(c > 0):
        return np.exp(_edges(np.log(c), False))
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5]) if c[0] == 0 else c[0] * np.array([0.9, 1.1])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[2 * c[0] - mid[0]], mid, [2 * c[-1] - mid[-1]]])


# ------------------------------------------------------------------------------ helpers on axes

def map2d(ax, x, y, z, xlabel: str, ylabel: str, zlabel: str, log=None, *, xscale="linear", yscale="linear",
          contours: bool = True, title: str | None = None):
    """Colour map of ``z`` (shape (len(y), len(x)), NaN: no result, drawn grey) with a labelled
    colour bar; returns the QuadMesh (its ``.colorbar`` is the bar).

    The colour scale follows ``scale_kind(z, log)``: LogNorm (viridis) for positive data spanning
    decades, SymLogNorm (diverging, symmetric about zero, linear within ±linthresh(z)) for data
    with zeros or negative values spanning decades, else linear (diverging, centred on zero, when
    the data have both signs). Labelled contours (decades on a
    log scale), except on a symmetric scale, whose colours show the sign.
    """
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogLocator, MaxNLocator

    z = np.ma.masked_invalid(np.asarray(z, dtype=float))
    kind = scale_kind(z.filled(np.nan), log)
    finite = z.compressed()
    if kind == "log":
        norm, cmap = mcolors.LogNorm(finite.min(), finite.max()), SEQUENTIAL
    elif kind == "symlog":
        top = float(np.abs(finite).max())
        norm, cmap = mcolors.SymLogNorm(linthresh(finite), vmin=-top, vmax=top, base=10), DIVERGING
    elif finite.size and finite.min() < 0 < finite.max():  # both signs on a linear scale: centred on 0
        norm, cmap = mcolors.TwoSlopeNorm(0.0, float(finite.min()), float(finite.max())), DIVERGING
    else:
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        norm, cmap = mcolors.Normalize(lo, hi if hi > lo else lo + 1.0), SEQUENTIAL
    cmap = plt.get_cmap(cmap).with_extremes(bad=MISSING)
    xe, ye = _edges(x, xscale == "log"), _edges(y, yscale == "log")
    mesh = ax.pcolormesh(xe, ye, z, norm=norm, cmap=cmap, shading="flat")
    bar = ax.get_figure().colorbar(mesh, ax=ax, label=zlabel)
    if kind == "log":
        plain_log_ticks(bar.ax.yaxis, [norm.vmin, norm.vmax], decades=3.0)
    if isinstance(norm, mcolors.TwoSlopeNorm):  # ticks on both halves, the negative end included
        ticks = [t for t in MaxNLocator(5).tick_values(0.0, norm.vmax) if t <= norm.vmax]
        neg = [t for t in MaxNLocator(5).tick_values(norm.vmin, 0.0) if norm.vmin <= t < 0]
        bar.set_ticks(neg + ticks if neg else [float(f"{norm.vmin:.2g}")] + ticks)
    if contours and kind != "symlog" and finite.size and min(np.shape(z)) > 1:  # sign: the colours show it
        if kind == "log":
            subs = (1.0,) if norm.vmax / norm.vmin > 1e3 else (1.0, 2.0, 5.0)
            levels = LogLocator(subs=subs).tick_values(norm.vmin, norm.vmax)
        else:
            levels = MaxNLocator(6).tick_values(norm.vmin, norm.vmax)
        levels = [lv for lv in levels if finite.min() < lv < finite.max()]
        if levels:
            ax.clabel(ax.contour(x, y, z, levels=levels, colors="w", linewidths=0.7), fontsize=7, fmt="%.3g")
    ax.set_xscale(xscale)
    ax.set_yscale(yscale)
    for axis, scale, c in ((ax.xaxis, xscale, x), (ax.yaxis, yscale, y)):
        if scale == "log":
            plain_log_ticks(axis, c)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(False)
    if title:
        ax.set_title(title, loc="left")
    return mesh


# Boundary styles of the validity limits on maps: (colour, line style, hatch of the broken side).
BOUNDARY_STYLES = (("k", "-", "/"), ("C3", "--", "\\"), ("magenta", "-.", "|"), ("C1", ":", "-"),
                   ("w", "-", "x"), ("C0", "--", "."), ("0.5", "-.", "+"))


def limit_boundaries(ax, x, y, ratios: dict, *, styles=BOUNDARY_STYLES):
    """Draw each validity limit's boundary, value / bound = 1, on a map over (x, y), the broken side
    (ratio > 1) hatched; ``ratios``: {name: (len(y), len(x)) array}. Returns (handles for a legend,
    names of the limits broken at every point, which have no boundary to draw)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles, everywhere = [], []
    k = 0
    for name, r in ratios.items():
        r = np.asarray(r, dtype=float)
        ok = np.isfinite(r)
        if ok.any() and np.all(r[ok] > 1.0):
            everywhere.append(name)
            continue
        if not (ok.any() and np.any(r[ok] > 1.0)) or min(r.shape) < 2:
            continue
        colour, ls, hatch = styles[k % len(styles)]
        k += 1
        filled = ax.contourf(x, y, np.where(ok, r, np.nan), levels=[1.0, np.inf], colors="none", hatches=[hatch])
        filled.set_edgecolor(colour)
        filled.set_linewidth(0.0)
        ax.contour(x, y, r, levels=[1.0], colors=[colour], linestyles=[ls], linewidths=1.6)
        handles.append((Line2D([], [], color=colour, ls=ls, lw=1.6), Patch(facecolor="none", edgecolor=colour,
                                                                             hatch=hatch, lw=0.0)))
        handles[-1] = (handles[-1], f"{name.replace('_', ' ')} limit (hatched: broken)")
    return handles, everywhere


def sweep_limit_ratios(ds, x: str, y: str) -> dict:
    """{limit name: (y, x) value / bound} of a sweep dataset's validity limits that apply to its
    variants (those the ``limits_broken`` bitmask flags somewhere; a limit that does not apply, as
    the amplifier voltage of a modelled amplifier, is never flagged)."""
    names = ds["limits_broken"].attrs["flag_meanings"].split()
    masks = np.asarray(ds["limits_broken"].attrs["flag_masks"])
    bits = ds["limits_broken"].transpose(y, x).values.astype(int)
    return {n: ds[f"limit_{n}"].transpose(y, x).values for n, m in zip(names, masks) if np.any(bits & int(m))}


def sweep_axis(ds, name: str):
    """(values, axis label) of a sweep coordinate: its long name (to the first parenthesis) and unit,
    lengths in nm / µm / mm."""
    unit = ds[name].attrs.get("units", "1")
    values = np.asarray(ds[name].values, dtype=float)
    if unit == "m":
        values, unit = length_axis(values)
    quantity = ds[name].attrs.get("long_name", name).split(" (")[0]
    return values, label(quantity, unit)


def sweep_maps(ds, x: str, y: str, *, xscale="linear", yscale="linear", axes=None, limits: bool = True,
               frequency: str | None = None, contours: bool = True, mark: dict | None = None, log=None):
    """Steady-step and mean-speed maps of a 2-D sweep dataset over its grid coordinates ``x``, ``y``:
    variants whose status is not ok are grey (and crossed), the validity limits that apply are drawn
    as boundaries (``limit_boundaries``; the ones broken at every point are named in the legend).
    ``axes``: two axes (default a new 1 x 2 figure); ``frequency``: text for the speed panel's title
    (say "10 Hz" for a map at one frequency, where speed = step x f); ``contours``: labelled value
    contours (``map2d``); ``mark``: {"label": ..., x: value, y: value} (SI) marks one design, a star;
    ``log``: the colour scale (``map2d``: None chooses from the data).
    Returns (fig, axes)."""
    from matplotlib.patches import Patch

    if axes is None:
        fig, axes = figure(1, 2, panel=(5.6, 4.4))
    fig = axes[0].get_figure()
    from ._metrics import OK

    ok = ds.status == OK
    bad = (~ok).transpose(y, x).values
    xv, xl = sweep_axis(ds, x)
    yv, yl = sweep_axis(ds, y)
    step, step_unit = length_axis(ds["steady_step"].where(ok).transpose(y, x).values)
    speed, speed_unit = scaled(ds["mean_velocity"].where(ok).transpose(y, x).values, "m/s")
    ratios = sweep_limit_ratios(ds, x, y) if limits else {}
    speed_title = "mean speed" + (f" at {frequency}" if frequency else "")
    handles, everywhere = [], []
    for ax, data, title, unit in ((axes[0], step, "steady step", step_unit), (axes[1], speed, speed_title, speed_unit)):
        map2d(ax, xv, yv, data, xl, yl, label(title.split(" at ")[0], unit), title=title, xscale=xscale,
              yscale=yscale, contours=contours, log=log)
        if mark is not None:  # in the axes' units: the coordinate's scaling
            sx, sy = (float(ds[c].values[-1]) / float(v[-1]) for c, v in ((x, xv), (y, yv)))
            ax.plot([mark[x] / sx], [mark[y] / sy], "*", color="w", mec="k", ms=13, label=mark.get("label", "design"))
        if bad.any():
            xx, yy = np.meshgrid(xv, yv)
            ax.plot(xx[bad], yy[bad], "kx", ms=5, label="status not ok (no stick-slip or failed): grey")
        handles, everywhere = limit_boundaries(ax, xv, yv, ratios)
    entries = [h for h in handles] + [(ln, ln.get_label()) for ln in axes[0].get_lines()]
    if everywhere:
        entries.append((Patch(facecolor="none", edgecolor="none"),
                        "broken at every point: " + ", ".join(n.replace("_", " ") for n in everywhere)))
    if entries:
        fig.legend([h for h, _ in entries], [t for _, t in entries], loc="outside lower center",
                   ncols=min(len(entries), 3), frameon=False, fontsize=8)
    return fig, axes


def figure_legend(fig, *axes, **kwargs):
    """One legend below the figure for panels that plot the same lines: the labelled lines of
    ``axes`` (a panel and its twin, say), each label once; keywords go to ``Figure.legend``."""
    seen = {}
    for a in axes:
        for h, lb in zip(*a.get_legend_handles_labels()):
            seen.setdefault(lb, h)
    if seen:
        kwargs.setdefault("loc", "outside lower center")
        kwargs.setdefault("ncols", min(len(seen), 4))
        kwargs.setdefault("frameon", False)
        fig.legend(list(seen.values()), list(seen), **kwargs)


def legend(*axes, **kwargs):
    """One legend (on the last, top-most axes) holding the labelled lines of all ``axes`` (a plot and
    its twin axes, say); keywords go to ``Axes.legend``."""
    handles, labels = [], []
    for a in axes:
        h, lb = a.get_legend_handles_labels()
        handles += h
        labels += lb
    if handles:
        kwargs.setdefault("loc", "best")
        axes[-1].legend(handles, labels, **kwargs)


def trajectory(ax, t, x, current=None, *, name: str = "slider", unit: str | None = None, rest_every=None,
               twin=None, own_legend: bool = True):
    """Slider displacement ``x - x[0]`` (m) against time ``t`` (s) on ``ax``, in nm / µm / mm.

    ``current``: an array (A), or ``{label: array}``, drawn on a twin axis (``twin``, or a new
    one); ``rest_every=n`` marks the samples ``t[::n]``: the cycle boundaries (rest instants)
    between which the steps are measured. ``name``: the displacement's legend entry; ``unit``
    fixes the length unit (several calls on one axes). One legend, below the axes, holds every
    line (``own_legend=False``: none, for panels that share one ``figure_legend``). Returns the twin
    axes (None without current).
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    d = x - x[0]
    ds, unit = length_axis(d) if unit is None else (to_unit(d, unit, "m"), unit)
    ts, tu = scaled(t, "s", lowest=-6)
    ax.plot(ts, ds, label=name)
    if rest_every:
        n = int(rest_every)
        ax.plot(ts[::n], ds[::n], "o", color="k", ms=3.5, mfc="w", zorder=3,
                label="rest instants (steps measured between)")
    ax.set_xlabel(label("time", tu))
    ax.set_ylabel(label("slider displacement", unit))
    if current is not None:
        twin = ax.twinx() if twin is None else twin
        currents = current if isinstance(current, dict) else {"coil current": current}
        for k, (name, i) in enumerate(currents.items()):
            twin.plot(ts, np.asarray(i, dtype=float), lw=0.9, alpha=0.75, color="C1" if k == 0 else "0.4",
                      ls="-" if k == 0 else "--", label=name)
        twin.set_ylabel(label("current", "A"))
        twin.set_xlabel(ax.get_xlabel())  # hidden (twin x axis): every axes stays labelled
        twin.grid(False)
    # Below the axes: a legend inside would hide part of a saw-tooth whatever its place.
    if not own_legend:
        return twin
    n = len(ax.get_lines()) + (len(twin.get_lines()) if twin is not None else 0)
    legend(ax, *([twin] if twin is not None else []), loc="upper center", bbox_to_anchor=(0.5, -0.13),
            ncols=min(n, 4), frameon=False)
    return twin


def bands(ax, x, b, *, scale: float = 1.0, color="C0", label: str = "posterior", median: bool = False):
    """A posterior's 90 % and 50 % bands (``uncertainty.band``: a dict with q05, q25, q75, q95 and
    median, arrays over ``x``) as two shaded areas on ``ax``, values divided by ``scale``; with
    ``median``, the median as a thin dashed line."""
    x = np.asarray(x, dtype=float)
    q = {k: np.asarray(b[k], dtype=float) / scale for k in ("q05", "q25", "median", "q75", "q95")}
    ax.fill_between(x, q["q05"], q["q95"], color=color, alpha=0.15, lw=0, label=f"{label}: 90 % band")
    ax.fill_between(x, q["q25"], q["q75"], color=color, alpha=0.32, lw=0, label=f"{label}: 50 % band")
    if median:
        ax.plot(x, q["median"], color=color, lw=1.0, ls="--", label=f"{label}: median")


def history(ax, iterations, values, quantity: str, unit: str, *, labels=None, log=None, max_legend: int = 12,
            thresh: float | None = None, target: float | None = None, legend: bool = True):
    """Optimizer history: ``values`` (iterations,) or (iterations, starts) against ``iterations``.

    The y axis follows ``scale_kind``: log for positive values spanning decades, symmetric log
    (sign kept, linear within ±``thresh``, default ``linthresh(values)``) when they change sign,
    so that one start's penalty spike does not flatten the others. ``labels``: one per column
    (legend when there are several lines, up to ``max_legend``, unless ``legend=False``: panels
    sharing one figure legend); ``target``: a dotted line. Returns the y scale's kind.
    """
    v = np.asarray(values, dtype=float)
    v = v[:, None] if v.ndim == 1 else v
    it = np.asarray(iterations)
    for s in range(v.shape[1]):
        ax.plot(it, v[:, s], lw=1.1, label=None if labels is None else labels[s])
    if target is not None:
        ax.axhline(target, color="k", ls=":", lw=1.0, label="target")
        v = np.concatenate([v.ravel(), [target]])
    kind = autoscale(ax, v, "y", log, thresh)
    if kind == "symlog":
        lt = ax.yaxis.get_transform().linthresh
        ax.axhspan(-lt, lt, color="0.9", zorder=0, lw=0)
        ax.text(0.99, 0.01, f"symmetric log axis, linear within ±{lt:g}", transform=ax.transAxes,
                ha="right", va="bottom", fontsize=7, color="0.35")
    ax.set_xlabel(label("Adam iteration", "1"))
    ax.set_ylabel(label(quantity, unit))
    n = len(ax.get_lines())
    if legend and labels is not None and 1 < n <= max_legend + 1:
        ax.legend(fontsize=7, ncols=2 if n > 6 else 1)
    return kind


def sobol_bars(ax, factors, s1, s1_conf, st, st_conf, *, title: str | None = None, legend: bool = True):
    """Horizontal bars of Sobol' first-order (S1) and total-order (ST) indices of one output, one
    pair per factor (listed top to bottom in the given order), with their confidence intervals as
    segments (± the half-widths ``s1_conf``, ``st_conf``); NaN entries are drawn as 0. Returns the
    two bar containers."""
    y = np.arange(len(factors))
    s1, st = np.asarray(s1, dtype=float), np.asarray(st, dtype=float)
    c1, ct = (np.nan_to_num(np.asarray(c, dtype=float)) for c in (s1_conf, st_conf))
    bars_st = ax.barh(y - 0.2, np.nan_to_num(st), height=0.38, color="C1", label="total order ST")
    bars_s1 = ax.barh(y + 0.2, np.nan_to_num(s1), height=0.38, color="C0", label="first order S1")
    # the confidence intervals as plain segments (a line collection, not an error-bar container)
    for yy, v, c in ((y - 0.2, np.nan_to_num(st), ct), (y + 0.2, np.nan_to_num(s1), c1)):
        ax.hlines(yy, v - c, v + c, color="0.2", lw=0.9, label=None)
    ax.set_yticks(y, list(factors), fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0.0, color="k", lw=0.8)
    top = np.nanmax(np.r_[st + ct, s1, 1e-3])
    # from just below the smallest index to just past 1 (an error bar of a noisy estimate may run off)
    ax.set_xlim(max(-0.5, min(0.0, float(np.nanmin(np.r_[s1, st, 0.0]))) - 0.05), min(1.5, max(1.0, float(top)) + 0.02))
    ax.set_xlabel(label("Sobol' index (share of the output's variance)", "1"))
    ax.set_ylabel(label("factor", "1"))
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    if legend:
        ax.legend(loc="lower right")
    return bars_s1, bars_st
