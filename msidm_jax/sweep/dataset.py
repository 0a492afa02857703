"""A sweep's results as a labelled ``xarray.Dataset``, written to netCDF (atomically).

One dimension per grid parameter (or ``variant`` for lists and samples), plus ``cycle``; SI
``units`` on every variable and coordinate; the configuration, its hash, the precision and the
package versions in the attributes.
"""

from __future__ import annotations

import json
import os

import numpy as np

from .._limits import LIMITS, Measured, evaluate_limits, flag_attributes
from .._metrics import FAILED, NO_STICK_SLIP, NOT_STEADY, SENSOR_RESOLUTION, STATUS_FLAGS
from .._validation import atomic_write
from .._version import __version__
from . import engine
from .config import CYCLES_KEY, SweepConfig, doc, unit



def versions():
    import diffrax
    import jax

    return {"msidm_jax_version": __version__, "jax_version": jax.__version__, "diffrax_version": diffrax.__version__,
            "numpy_version": np.__version__}


# Per-variant coil and mass quantities (closed form, ``_winding``): dataset name -> (field, units, long name).
COIL_VARIABLES = {
    "coil_turns": ("coil", "turns", "1", "coil turns (given, or the whole turns that fit in winding.mode 'geometry')"),
    "coil_outer_diameter": ("coil", "outer_diameter", "m", "outer diameter of the winding"),
    "coil_window_used": ("coil", "window_used", "1", "turns / turns that fit the winding window (> 1: does not fit)"),
    "coil_copper_mass": ("coil", "copper_mass", "kg", "copper mass of the coil"),
    "coil_resistance": ("coil", "resistance", "ohm", "coil resistance simulated (coil.resistance)"),
    "coil_resistance_temperature": ("coil", "resistance_temperature", "K", "temperature at which the wire has coil.resistance"),
    "coil_wire_resistance": ("coil", "wire_resistance", "ohm", "resistance of the wire at winding.temperature"),
    "coil_inductance": ("coil", "inductance", "H", "low-field inductance L0 of the coil"),
    "coil_current_density": ("coil", "current_density", "A/m^2", "rms current density in the copper"),
    "coil_power": ("coil", "power", "W", "Joule power I_rms^2 R of the wire at the ambient temperature"),
    "coil_temperature_rise": ("coil", "temperature_rise", "K", "steady temperature rise of the coil (inf: runaway)"),
    "slider_mass_budget": ("mass", "slider", "kg", "slider mass budget: housing + copper + rod + payload"),
    "counter_mass_budget": ("mass", "counter", "kg", "counter mass from its cylinder"),
}


def coil_variables(design, n: int) -> dict:
    """{name: (n,) array} of COIL_VARIABLES for a batch of n designs."""
    from .. import _winding

    parts = {"coil": _winding.coil_report(design)._asdict(), "mass": _winding.mass_budget(design)._asdict()}
    return {k: np.broadcast_to(np.asarray(parts[src][field], dtype=float), (n,))
            for k, (src, field, _, _) in COIL_VARIABLES.items()}


# Per-variant metrics summarised over a posterior's draws ([posterior]): name -> units, long name.
POSTERIOR_METRICS = {
    "steady_step": ("m", "mean step over the cycles after the transient"),
    "mean_velocity": ("m/s", "mean slider velocity"),
    "staircase_index": ("1", "staircase index (0.5 clean steps, 0 a straight line)"),
    "staircase_departure": ("m", "mean largest departure from the straight line through the steady motion"),
    "preload_needed": ("N", "largest tension demand on the rod"),
}
QUANTILE_NAMES = {"median": "median", "q05": "5 % quantile", "q25": "25 % quantile", "q75": "75 % quantile",
                  "q95": "95 % quantile"}


def build_dataset(cfg: SweepConfig, result: dict, schedule, chunk_hash: str, precision: str):
    """The sweep's xarray Dataset: one dim per grid parameter (or ``variant``), plus ``cycle``; with
    a posterior (``cfg.posterior``; ``result`` then holds the variants' lanes followed by their draw
    lanes, ``plan.lanes_config``) also ``draw`` and the variables of ``posterior_variables``."""
    import xarray as xr

    drawn = None
    if cfg.posterior is not None:
        n, s = cfg.n_variants, cfg.posterior.draws
        drawn = {k: v[n:].reshape((n, s) + v.shape[1:]) for k, v in result.items()}
        result = {k: v[:n] for k, v in result.items()}

    n_cyc = result["steps"].shape[1]
    if cfg.kind == "grid":
        dims = list(cfg.grid_axes)
        shape = tuple(len(a) for a in cfg.grid_axes.values())
        coords = {k: (k, a, {"units": unit(k), "long_name": doc(k)}) for k, a in cfg.grid_axes.items()}
    else:
        dims = ["variant"]
        shape = (cfg.n_variants,)
        coords = {"variant": ("variant", np.arange(cfg.n_variants))}
        for k in cfg.names:
            vals = cfg.cycles if k == CYCLES_KEY else cfg.values[k]
            coords[k] = ("variant", vals, {"units": unit(k), "long_name": doc(k)})
    coords["cycle"] = ("cycle", np.arange(n_cyc), {"long_name": "drive cycle index (0 = first, transient)"})

    def var(key, per_cycle, attrs, dtype=None):
        a = result[key]
        a = a.reshape(shape + ((n_cyc,) if per_cycle else ()))
        return (dims + (["cycle"] if per_cycle else []), a if dtype is None else a.astype(dtype), attrs)

    flag_values = np.array(sorted(STATUS_FLAGS), dtype=np.int8)
    data = {
        "steps": var("steps", True, {"units": "m", "long_name": "net slider step of each cycle (NaN past the variant's cycles)"}),
        "backward_slip": var("backward_slip", True, {"units": "m", "long_name": "backward travel of the slider within each cycle"}),
        "rest_speed": var("rest_speed", True, {"units": "m/s", "long_name": "slider speed at the end of each cycle (at rest below 1e-5 m/s)"}),
        "steady_step": var("steady_step", False, {"units": "m", "long_name": "mean step over the cycles after the transient"}),
        "mean_velocity": var("mean_velocity", False, {"units": "m/s", "long_name": "mean slider velocity (steady step x frequency)"}),
        "staircase": var("staircase", True, {"units": "1", "long_name": "each cycle's largest departure from the straight "
                                                 "line through the previous cycle's motion, over its step (NaN: cycle 0)"}),
        "staircase_index": var("staircase_index", False, {
            "units": "1", "long_name": "staircase index: mean departure from the straight line through the steady "
                                       "motion / steady step (0.5 clean steps, 0 a straight line; docs/model.md)"}),
        "staircase_departure": var("staircase_departure", False, {
            "units": "m", "long_name": "mean largest departure of the slider from the straight line through its "
                                       "steady motion (half the spread over a cycle)"}),
        "staircase_visible": var("staircase_visible", False, {
            "units": "1", "long_name": f"1 if the departure exceeds the {SENSOR_RESOLUTION * 1e9:.0f} nm resolution "
                                       "of the paper's laser sensor (section 4), else 0",
            "sensor_resolution_m": SENSOR_RESOLUTION}, np.int8),
        "status": var("status", False, {"long_name": "result code (failed_*: no result; not_steady, no_stick_slip: a "
                                                     "result to read with care)", "flag_values": flag_values,
                                        "flag_meanings": " ".join(STATUS_FLAGS[int(v)] for v in flag_values)}, np.int8),
        "solver_steps": var("num_steps", False, {"units": "1", "long_name": engine.STEPS_DOC}, np.int64),
        "preload_needed": var("preload_needed", False, {"units": "N", "long_name": "largest tension demand on the rod "
                                                                              "(contact needs it below mechanics.preload)"}),
        "compression_peak": var("compression_peak", False, {"units": "N", "long_name": "largest dynamic compression "
                                                                                  "of the rod above its preload"}),
    }
    for k, values in coil_variables(cfg.design, cfg.n_variants).items():
        _, _, units, long_name = COIL_VARIABLES[k]
        data[k] = (dims, values.reshape(shape), {"units": units, "long_name": long_name})
    data.update(limit_variables(cfg.design, result, lambda a: a.reshape(shape), dims))
    if drawn is not None:
        extra_coords, extra = posterior_variables(cfg, drawn, shape, dims)
        coords.update(extra_coords)
        data.update(extra)
    attrs = {
        "title": f"msidm sweep {cfg.name}",
        "config_file": os.path.basename(cfg.path),
        "config_toml": cfg.source,
        # the variants' values are the coordinates; the hash covers them
        "config_normalized": json.dumps({k: v for k, v in cfg.normalized().items() if k not in ("values", "cycles")},
                                        sort_keys=True),
        "config_hash": chunk_hash,
        "preset": cfg.preset,
        "sweep_kind": cfg.kind,
        "n_variants": cfg.n_variants,
        "n_transient": cfg.transient,
        "precision": precision,
        "solver": engine.DESCRIPTION,
        "solver_settings": json.dumps(cfg.settings.as_dict(), sort_keys=True),
        "engine_program": json.dumps(schedule, sort_keys=True),
        "Conventions": "CF-1.8",
        **versions(),
    }
    if cfg.posterior is not None:
        post = cfg.posterior.posterior
        attrs.update(posterior_source=cfg.posterior.source, posterior_description=post.source,
                     posterior_method=post.method, posterior_draws=cfg.posterior.draws,
                     posterior_seed=cfg.posterior.seed)
    return xr.Dataset(data, coords=coords, attrs=attrs)


def posterior_variables(cfg: SweepConfig, drawn: dict, shape, dims):
    """With ``[posterior]``: each variant's results under every draw (``<metric>_draws``, dims + draw;
    ``status_draws``), their quantiles over the draws with a result (``<metric>_median``, ``_q05``,
    ``_q25``, ``_q75``, ``_q95``: the median and the 50 % and 90 % bands, ``uncertainty.band``), the
    share of draws that failed, are not steady or lost stick-slip, and the draws' values
    (``draw_values``). Returns (coords, data variables)."""
    from ..uncertainty import band

    spec = cfg.posterior
    post = spec.posterior
    s = spec.draws
    status = np.asarray(drawn["status"]).reshape(shape + (s,))
    failed = np.isin(status, FAILED)
    coords = {"draw": ("draw", np.arange(s), {"long_name": "posterior draw (lane b * draws + draw of variant b)"}),
              "posterior_parameter": ("posterior_parameter", np.array(post.names, dtype=str),
                                      {"long_name": "the fitted values each draw sets"})}
    flag_values = np.array(sorted(STATUS_FLAGS), dtype=np.int8)
    data = {
        "draw_values": (["draw", "posterior_parameter"], np.asarray(post.draws, dtype=float),
                        {"long_name": "each draw's values of the posterior's parameters (SI, "
                                      "friction.bristle_damping_ratio: sigma1 / 2 sqrt(sigma0 M))"}),
        "status_draws": (dims + ["draw"], status.astype(np.int8), {
            "long_name": "result code of each variant under each draw", "flag_values": flag_values,
            "flag_meanings": " ".join(STATUS_FLAGS[int(v)] for v in flag_values)}),
        "draws_failed_fraction": (dims, np.mean(failed, axis=-1), {
            "units": "1", "long_name": "share of the draws that failed (status 1 or 2: no result)"}),
        "draws_not_steady_fraction": (dims, np.mean(status == NOT_STEADY, axis=-1), {
            "units": "1", "long_name": "share of the draws whose steps have not settled (status 3)"}),
        "draws_no_stick_slip_fraction": (dims, np.mean(status == NO_STICK_SLIP, axis=-1), {
            "units": "1", "long_name": "share of the draws without stick-slip (status 4)"}),
    }
    for name, (units, long_name) in POSTERIOR_METRICS.items():
        v = np.where(failed, np.nan, np.asarray(drawn[name], dtype=float).reshape(shape + (s,)))
        data[f"{name}_draws"] = (dims + ["draw"], v, {"units": units, "long_name": f"{long_name}, under each draw"})
        b = band(v, axis=-1)
        for q, what in QUANTILE_NAMES.items():
            data[f"{name}_{q}"] = (dims, b[q], {"units": units, "long_name": f"{long_name}: {what} over the "
                                                f"posterior's draws with a result"})
    return coords, data


def limit_variables(design, result, shaped, dims) -> dict:
    """Per variant: every validity limit's ratio value / bound (``limit_<name>``, <= 1 within) and the
    bitmask of the broken ones (``limits_broken``, CF flag_masks; _limits.LIMITS)."""
    measured = Measured(np.asarray(result["preload_needed"]), np.asarray(result["compression_peak"]))
    ev = evaluate_limits(design, measured)
    out, mask = {}, np.zeros(np.shape(measured.preload_needed), dtype=np.int32)
    for k, lim in enumerate(LIMITS):
        e = ev[lim.name]
        ratio = np.broadcast_to(np.asarray(e["ratio"], dtype=float), mask.shape)
        out[f"limit_{lim.name}"] = (dims, shaped(ratio), {
            "units": "1", "long_name": f"{lim.doc}: value / bound (<= 1 within the limit)"
            + ("" if e["applies"] else " [not a validity limit for this amplifier mode: modelled]"),
            "limit_unit": lim.unit, "source": lim.source})
        mask |= np.where(np.asarray(e["broken"]), 2 ** k, 0).astype(np.int32)
    out["limits_broken"] = (dims, shaped(mask), {"long_name": "validity limits the variant breaks (bitmask; 0: none)",
                                                 **flag_attributes()})
    return out


def netcdf_engine():
    """netCDF4 (libnetcdf) when installed, else h5netcdf (needs h5py)."""
    try:
        import netCDF4  # noqa: F401

        return "netcdf4"
    except ImportError:
        return "h5netcdf"


def write_netcdf(ds, out):
    """Write the dataset to ``out`` atomically (its folder is created)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda tmp: ds.to_netcdf(tmp, engine=netcdf_engine()))


def open_if_current(out, config_hash):
    """The dataset in ``out`` if it was written under ``config_hash`` (loaded into memory), else None."""
    if not out.exists():
        return None
    try:
        import xarray as xr

        with xr.open_dataset(out, engine=netcdf_engine()) as old:
            if old.attrs.get("config_hash") == config_hash:
                return old.load()
    except (OSError, ValueError):
        pass
    return None
