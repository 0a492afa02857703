"""Design parameters of the MS-IDM, grouped as pytrees, with units, ranges and provenance.

Every numeric field carries metadata: ``unit`` (SI), ``range`` (lo, hi, lo_open, hi_open),
``source`` (paper table, assumption with reason, or calibration) and ``doc``. Construction
validates concrete values; traced values (inside ``jit``/``vmap``) pass through unchecked.
See docs/model.md for the reasoning behind every assumed value.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._validation import did_you_mean, range_error, range_text


class ParameterError(ValueError):
    """A parameter value outside its allowed range, or an unknown parameter name."""


def param(default, unit, lo, hi, source, doc, *, lo_open=False, hi_open=False):
    return eqx.field(
        default=default,
        metadata=dict(unit=unit, range=(lo, hi, lo_open, hi_open), source=source, doc=doc),
    )


def _check_value(name, value, lo, hi, lo_open, hi_open, unit):
    if isinstance(value, jax.core.Tracer):
        return
    msg = range_error(name, value, lo, hi, lo_open, hi_open, unit)
    if msg:
        raise ParameterError(msg)


class _Group(eqx.Module):
    """A group of parameters; validates every numeric field on construction."""

    group_name: ClassVar[str] = ""

    def __check_init__(self):
        for f in dataclasses.fields(self):
            if "range" in f.metadata:
                lo, hi, lo_open, hi_open = f.metadata["range"]
                _check_value(
                    f"{self.group_name}.{f.name}",
                    getattr(self, f.name),
                    lo, hi, lo_open, hi_open, f.metadata["unit"],
                )


_PAPER_T1 = "paper, Table 1"
_PAPER_T2 = "paper, Table 2"


COUPLINGS = ("none", "magnetoelastic")


class Material(_Group):
    """Terfenol-D material constants (eq. 5-8, 11).

    ``coupling``: ``none`` (default), the magnetization depends on the field alone and the rod's
    modulus is constant; ``magnetoelastic``, the rod's axial stress enters the magnetization through
    the effective field H + H_sigma (Villari; Sablik & Jiles 1993) and the modulus depends on the
    magnetization (Delta-E effect), material.saturated_modulus and material.stress_field_factor.
    docs/model.md, "Magnetomechanical coupling".
    """

    group_name: ClassVar[str] = "material"

    youngs_modulus: Any = param(26.5e9, "Pa", 0.0, 1e12, _PAPER_T1, "Young's modulus E", lo_open=True)
    saturation_magnetostriction: Any = param(
        1200e-6, "1", 0.0, 0.01, _PAPER_T1 + " (the rod's maximum strain, at M = Ms; docs/model.md eq. 6)",
        "saturation magnetostriction lambda_s", lo_open=True)
    saturation_magnetization: Any = param(765e3, "A/m", 0.0, 1e7, _PAPER_T1, "saturation magnetization Ms", lo_open=True)
    initial_susceptibility: Any = param(110.0, "1", 0.0, 1e5, _PAPER_T1, "initial susceptibility chi_m", lo_open=True)
    density: Any = param(
        9250.0, "kg/m^3", 0.0, 1e5,
        "Terfenol-D data: 9200-9300 kg/m^3 (ETREMA data sheet, docs/sources.md section 10; not in the paper)",
        "density of the rod (mass budget only)", lo_open=True)
    tensile_strength: Any = param(
        28e6, "Pa", 0.0, 1e10,
        "ETREMA Terfenol-D data sheet: 28-40 MPa (docs/sources.md section 1); the lower end",
        "tensile strength of the rod (a validity limit, _limits.py)", lo_open=True)
    conductivity: Any = param(
        1.0 / 6.0e-7, "S/m", 0.0, 1e9,
        "ETREMA Terfenol-D data sheet: resistivity 58-63e-8 ohm*m, 6.0e-7 taken (docs/sources.md section 1); "
        "used by coil.eddy = 'lumped' and 'diffusion' only (0: an insulating, e.g. polymer-bonded, rod)",
        "electrical conductivity sigma_r of the rod (its eddy currents)")
    compressive_strength: Any = param(
        300e6, "Pa", 0.0, 1e11,
        "ETREMA Terfenol-D data sheet: 300-880 MPa (docs/sources.md section 1); the lower end",
        "compressive strength of the rod (a validity limit, _limits.py)", lo_open=True)
    saturated_modulus: Any = param(
        55e9, "Pa", 0.0, 1e12,
        "Terfenol-D E_H 18-55 GPa (ETREMA, docs/sources.md section 1): the upper end, the modulus once the "
        "domains are rotated (Delta-E effect spent); used by material.coupling = 'magnetoelastic' only",
        "Young's modulus E_s of the magnetically saturated rod (material.youngs_modulus is the demagnetised one)",
        lo_open=True)
    stress_field_factor: Any = param(
        1.5, "1", 0.0, 10.0,
        "Sablik & Jiles 1993 (IEEE Trans. Magn. 29(3) 2113), Dapino, Smith & Flatau 2000 (IEEE Trans. Magn. 36(3)): "
        "H_sigma = (3/2)(sigma/mu0) dlambda/dM (docs/sources.md section 1); 0 removes the stress from the "
        "magnetization; used by material.coupling = 'magnetoelastic' only",
        "factor f of the stress field H_sigma = f (sigma/mu0) dlambda/dM")
    coupling: str = eqx.field(default="none", static=True)

    def __check_init__(self):  # equinox runs _Group's check too (every class's in the MRO)
        if self.coupling not in COUPLINGS:
            raise ParameterError(
                f"material.coupling = {self.coupling!r} is not allowed; use one of {', '.join(COUPLINGS)}")


class Rod(_Group):
    """Terfenol-D rod geometry (eq. 1-4, 10)."""

    group_name: ClassVar[str] = "rod"

    length: Any = param(80e-3, "m", 0.0, 10.0, _PAPER_T2, "rod length l_r (= coil length l_m)", lo_open=True)
    area: Any = param(50.24e-6, "m^2", 0.0, 1.0, _PAPER_T2 + " (Phi 8 mm rod)", "rod cross-section A_r", lo_open=True)


RETURN_PATHS = ("effective", "geometry")
EDDY_MODELS = ("none", "lumped", "diffusion")


class Coil(_Group):
    """Excitation coil and magnetic circuit (eq. 1-4).

    ``return_path``: ``effective`` (default), the outer flux path is coil.return_permeability times
    coil.field_area (the paper's eq. 3 with mu_m); ``geometry``, its reluctance follows from the
    housing: the steel tube, the two end caps and the two air gaps at the rod's ends
    (housing.permeability, housing.gap; docs/model.md, "The return path from its geometry").

    ``eddy``: ``none`` (default), no eddy currents; ``lumped``, the eddy currents of the rod
    (material.conductivity) and of the body's tube wall (housing.conductivity) as one shorted
    secondary of the coil (docs/model.md, "Eddy currents"); ``diffusion``, the rod's as in
    ``lumped`` and the tube wall's flux diffusing through ``_magnetics.WALL_SHELLS`` shells (states
    of the model; an amplifier, not the ideal source).
    """

    group_name: ClassVar[str] = "coil"

    turns: Any = param(880.0, "1", 0.0, 1e6, _PAPER_T2, "turns of coil N", lo_open=True)
    field_area: Any = param(
        157e-6, "m^2", 0.0, 1.0, _PAPER_T2, "area A_m of the coil's flux path outside the rod", lo_open=True)
    return_permeability: Any = param(
        1.0, "1", 1.0, 1e6, "paper eq. 3 (B_m = mu0 H_m in the coil's flux path)",
        "relative permeability mu_m of the flux path outside the rod")
    resistance: Any = param(
        3.9, "ohm", 0.0, 1e4,
        "assumed: 880 turns of 0.5 mm copper on a mean turn of 16 mm (44 m of wire, 20 degC; not in the paper); "
        "the winding model's window gives 36.9 m, 3.24 ohm at 20 degC (3.9 ohm is that wire at 71 degC), docs/model.md",
        "coil resistance R", lo_open=True)
    return_path: str = eqx.field(default="effective", static=True)
    eddy: str = eqx.field(default="none", static=True)

    def __check_init__(self):  # equinox runs _Group's check too (every class's in the MRO)
        if self.return_path not in RETURN_PATHS:
            raise ParameterError(
                f"coil.return_path = {self.return_path!r} is not allowed; use one of {', '.join(RETURN_PATHS)}")
        if self.eddy not in EDDY_MODELS:
            raise ParameterError(f"coil.eddy = {self.eddy!r} is not allowed; use one of {', '.join(EDDY_MODELS)}")


class Mechanics(_Group):
    """Slider / counter-mass mechanics (eq. 9-10)."""

    group_name: ClassVar[str] = "mechanics"

    slider_mass: Any = param(1.33, "kg", 0.0, 1e3, _PAPER_T2, "slider mass M (m_1)", lo_open=True)
    counter_mass: Any = param(0.31, "kg", 0.0, 1e3, _PAPER_T2, "counter mass m (m_2)", lo_open=True)
    prestress_stiffness: Any = param(
        1.0e6, "N/m", 0.0, 1e12,
        "assumed: disc-spring prestress stack, ~6% of the rod stiffness E*A_r/l_r (not in the paper)",
        "prestress spring stiffness K_p")
    rod_damping: Any = param(
        800.0, "N*s/m", 0.0, 1e7,
        "assumed: with C_m, damping ratio 0.2 of the rod/counter-mass mode (Terfenol-D Q_m ~ 3-20; not in the paper)",
        "rod internal damping C_r")
    counter_mass_damping: Any = param(
        40.0, "N*s/m", 0.0, 1e7,
        "assumed: prestress-spring and guide damping of the counter mass, 5% of C_r (not in the paper)",
        "counter-mass damping C_m (acts on the relative velocity)")
    preload: Any = param(
        500.0, "N", 0.0, 1e6,
        "assumed: 10 MPa prestress on the Phi 8 mm rod (Terfenol-D is run at 5-15 MPa; not in the paper)",
        "static prestress force on the rod (its compression at rest); the rod stays in contact while the "
        "dynamic tension is below it")
    spring_arrangement: str = eqx.field(default="parallel", static=True)

    def __check_init__(self):  # equinox runs _Group's check too (every class's in the MRO)
        if self.spring_arrangement not in ("parallel", "series"):
            raise ParameterError(
                f"mechanics.spring_arrangement = {self.spring_arrangement!r} is not allowed; "
                "use 'parallel' or 'series'")


FRICTION_MODELS = ("lugre", "lugre_vd", "elastoplastic")


class Friction(_Group):
    """LuGre friction between slider and pipe, with Stribeck curve (eq. 12).

    ``model``: ``lugre``, eq. 12 (constant sigma_1); ``lugre_vd``, the bristle damping fades
    with speed, sigma_1 exp(-(v/v_d)^2) (v_d = friction.damping_velocity); ``elastoplastic``,
    Dupont et al. 2002's single-state elasto-plastic law (no drift below the breakaway
    displacement z_ba, friction.breakaway_fraction). docs/model.md, "LuGre friction".
    """

    group_name: ClassVar[str] = "friction"

    bristle_stiffness: Any = param(
        1.0e8, "N/m", 0.0, 1e12,
        "assumed: Table 2's 1e-6 N/m is unphysical; 1e8 N/m keeps the presliding range mu_s F_N / sigma_0 "
        "(80 nm) well below a step, docs/model.md eq. 12",
        "average bristle stiffness sigma_0", lo_open=True)
    bristle_damping: Any = param(
        2.3e4, "N*s/m", 0.0, 1e7,
        "assumed: critical damping 2 sqrt(sigma_0 M) of the presliding mode; Table 2's 5 N*s/m leaves it "
        "undamped (preset 'printed' keeps it), docs/model.md eq. 12",
        "bristle damping sigma_1")
    viscous: Any = param(0.4, "N*s/m", 0.0, 1e7, _PAPER_T2, "viscous friction coefficient sigma_2")
    mu_coulomb: Any = param(
        0.3, "1", 0.0, 10.0,
        "paper Table 2 (printed as tau_s = 0.3; labels swapped, docs/model.md eq. 12)",
        "Coulomb (kinetic) friction coefficient, friction at high speed")
    mu_static: Any = param(
        0.5, "1", 0.0, 10.0,
        "paper Table 2 (printed as tau_c = 0.5; labels swapped, docs/model.md eq. 12)",
        "static friction coefficient, friction at rest")
    stribeck_velocity: Any = param(1.2e-4, "m/s", 0.0, 10.0, _PAPER_T2, "Stribeck velocity v_s", lo_open=True)
    gravity: Any = param(9.81, "m/s^2", 0.0, 100.0, "standard gravity; horizontal pipe", "gravitational acceleration g")
    extra_normal_force: Any = param(
        0.0, "N", 0.0, 1e6, "assumed 0: no preload between slider and pipe (not in the paper)",
        "normal force added to the weight (M + m) g")
    smooth_velocity: Any = param(
        0.0, "m/s", 0.0, 1.0, "numerical option: 0 uses the exact |v|",
        "epsilon of the smooth |v| = sqrt(v^2 + eps^2) used in LuGre (for gradients)")
    damping_velocity: Any = param(
        1.2e-4, "m/s", 0.0, 10.0,
        "assumed: of the order of the Stribeck velocity (Canudas de Wit et al. 1995, IEEE TAC 40(3), and "
        "Olsson et al. 1998, Eur. J. Control 4(3): sigma_1(v) = sigma_1 exp(-(v/v_d)^2)); set equal to Table 2's "
        "v_s, docs/model.md eq. 12; used by friction.model = 'lugre_vd' only",
        "velocity v_d of the fading bristle damping sigma_1 exp(-(v/v_d)^2)", lo_open=True)
    breakaway_fraction: Any = param(
        0.5, "1", 0.0, 1.0,
        "assumed: Dupont et al. 2002 (IEEE TAC 47(5)) need 0 < z_ba < z_ss(v) for every v, i.e. a fraction "
        "of the Coulomb deflection mu_c F_N / sigma_0; the midpoint, not identified for this contact "
        "(docs/model.md eq. 12); used by friction.model = 'elastoplastic' only",
        "breakaway displacement z_ba as a fraction of mu_c F_N / sigma_0 (the smallest steady deflection)",
        lo_open=True, hi_open=True)
    model: str = eqx.field(default="lugre", static=True)

    def __check_init__(self):  # equinox runs _Group's check too (every class's in the MRO)
        if self.model not in FRICTION_MODELS:
            raise ParameterError(
                f"friction.model = {self.model!r} is not allowed; use one of {', '.join(FRICTION_MODELS)}")
        mc, ms = self.mu_coulomb, self.mu_static
        if isinstance(mc, jax.core.Tracer) or isinstance(ms, jax.core.Tracer):
            return
        mc, ms = np.asarray(mc, dtype=float), np.asarray(ms, dtype=float)
        one_zero = (mc == 0) != (ms == 0)
        if np.any(one_zero):
            k = np.flatnonzero(np.broadcast_to(one_zero, np.broadcast(mc, ms).shape))[0]
            c, st = np.broadcast_to(mc, one_zero.shape).flat[k], np.broadcast_to(ms, one_zero.shape).flat[k]
            raise ParameterError(
                f"friction.mu_coulomb = {c:g} with friction.mu_static = {st:g}: the LuGre curve g(v) would "
                "vanish at rest or at speed; give both coefficients > 0 (range (0, 10]), or both 0 for a "
                "frictionless pipe")


WAVEFORMS = ("sawtooth", "triangle", "sine", "arbitrary")


class Drive(_Group):
    """Coil current waveform (section 4: 0-4 A saw-tooth, 10-120 Hz)."""

    group_name: ClassVar[str] = "drive"

    current_min: Any = param(0.0, "A", -100.0, 100.0, "paper section 4 (0-1 V -> 0-4 A)", "lowest current of the wave")
    current_max: Any = param(4.0, "A", -100.0, 100.0, "paper section 4/5 (0.4-4 A)", "highest current of the wave")
    frequency: Any = param(10.0, "Hz", 0.0, 1e5, "paper section 5 (10-120 Hz)", "drive frequency f", lo_open=True)
    rise_fraction: Any = param(
        0.999, "1", 0.0, 1.0,
        "assumed: fall over 0.1% of the period (0.1 ms at 10 Hz, under the 0.75 ms rod-mode period), docs/model.md drive",
        "fraction of the period over which the saw-tooth rises; the fall takes the rest",
        lo_open=True, hi_open=True)
    waveform: str = eqx.field(default="sawtooth", static=True)
    samples: Any = None  # one period of an arbitrary wave, shape in [0, 1], uniformly spaced in phase

    def __check_init__(self):  # equinox runs _Group's check too (every class's in the MRO)
        if self.waveform not in WAVEFORMS:
            raise ParameterError(
                f"drive.waveform = {self.waveform!r} is not allowed; use one of {', '.join(WAVEFORMS)}")
        if self.waveform == "arbitrary":
            if self.samples is None or np.ndim(self.samples) < 1 or np.shape(self.samples)[-1] < 2:
                raise ParameterError("drive.samples must be one period of at least 2 values (an array, last axis) for waveform 'arbitrary'")
            if not isinstance(self.samples, jax.core.Tracer):
                _check_value("drive.samples", self.samples, 0.0, 1.0, False, False, "")


class Load(_Group):
    """What the mechanism pulls and the pipe's slope (docs/model.md, "Load, inclination and validity limits")."""

    group_name: ClassVar[str] = "load"

    force: Any = param(
        0.0, "N", -1e6, 1e6, "design input: 0, no load (not in the paper)",
        "axial external load on the slider (tether, payload drag); positive resists forward motion")
    inclination: Any = param(
        0.0, "rad", -math.pi / 2, math.pi / 2, "design input: 0, a horizontal pipe (the paper's test)",
        "pipe inclination theta, positive where forward motion climbs: gravity's component g sin(theta) acts "
        "backward on slider and counter mass, the normal force is (M + m) g cos(theta)")


AMPLIFIER_MODES = ("ideal", "current", "voltage")


class Amplifier(_Group):
    """The coil's driver (section 4: dSPACE 0-1 V command, AE-7224 amplifier, 0-4 A).

    ``mode``: ``ideal``, the coil current follows the command exactly (no electrics);
    ``current``, a current-controlled amplifier (the paper's set-up) with a closed-loop bandwidth
    and an output-voltage limit; ``voltage``, a voltage amplifier whose output is R times the
    commanded current (so the command sets the DC current), within the same limit.
    docs/model.md, "Coil and amplifier".
    """

    group_name: ClassVar[str] = "amplifier"

    bandwidth: Any = param(
        5e3, "Hz", 0.0, 1e7,
        "assumed: small-signal current-loop bandwidth of a linear amplifier tuned to the coil (AE-7224 manual: "
        "compensation set for the load's L and the wanted bandwidth; not in the paper)",
        "closed-loop bandwidth of the current control at the coil's low-field inductance", lo_open=True)
    voltage_limit: Any = param(
        150.0, "V", 0.0, 1e5,
        "assumed: output-voltage limit of the amplifier (not in the paper)", "largest output voltage |v|",
        lo_open=True)
    mode: str = eqx.field(default="ideal", static=True)

    def __check_init__(self):  # equinox runs _Group's check too (every class's in the MRO)
        if self.mode not in AMPLIFIER_MODES:
            raise ParameterError(
                f"amplifier.mode = {self.mode!r} is not allowed; use one of {', '.join(AMPLIFIER_MODES)}")



WINDING_MODES = ("given", "geometry")


class Winding(_Group):
    """The coil's wire and winding window (docs/model.md, "Coil winding and mass budget"; not in the paper).

    ``mode``: ``given``, coil.turns, coil.resistance, mechanics.slider_mass and
    mechanics.counter_mass are as given (today's designs; the winding and the mass budget are
    computed for the report only); ``geometry``, they follow from the wire, the window and the
    mass budget (``_winding.resolve_winding``, applied by ``set_params``): whole turns when
    ``whole_turns`` (the verified design), continuous turns otherwise (the optimizer's gradient).
    """

    group_name: ClassVar[str] = "winding"

    wire_diameter: Any = param(
        0.5e-3, "m", 0.0, 0.01,
        "assumed: 0.5 mm copper (IEC 60317 nominal size; the paper gives no wire), as behind coil.resistance",
        "bare copper diameter d of the wire", lo_open=True)
    insulation_build: Any = param(
        0.044e-3, "m", 0.0, 1e-3,
        "IEC 60317-0-1 grade 1: 0.544 mm largest overall diameter of 0.5 mm wire (docs/sources.md section 4)",
        "overall (enamelled) minus bare diameter, d_o - d")
    packing: Any = param(
        0.80, "1", 0.0, 0.9069,
        "assumed: orthocyclic winding (hexagonal limit pi/sqrt(12) = 0.907; copper fill 0.80 (d/d_o)^2 = 0.68 "
        "for 0.5 mm grade 1, in the cited 0.65-0.75; random winding ~0.60), docs/sources.md section 4",
        "fraction of the winding window's lengthwise section filled by the insulated wire, N pi d_o^2/4 / A_w",
        lo_open=True)
    bobbin_wall: Any = param(
        1.0e-3, "m", 0.0, 0.1,
        "assumed: coil frame tube on the rod, clearance included (the paper's 'coil frame', no dimensions)",
        "radial distance from the rod's surface to the first layer")
    bobbin_flange: Any = param(
        2.0e-3, "m", 0.0, 0.1,
        "assumed: coil frame flanges; the winding is l_r - 2 t_f long (coil length = rod length, paper eq. 2)",
        "axial thickness t_f of each of the coil frame's two flanges")
    clearance: Any = param(
        0.1e-3, "m", 0.0, 0.1, "assumed: assembly clearance between winding and housing bore",
        "radial gap between the winding's outside and the housing's bore")
    temperature: Any = param(
        293.15, "K", 0.0, 1000.0, "stated: 20 degC, the reference temperature of IEC 60228 resistances",
        "coil temperature at which winding.mode = 'geometry' computes coil.resistance from the wire", lo_open=True)
    ambient_temperature: Any = param(
        293.15, "K", 0.0, 1000.0, "assumed: 20 degC surroundings", "temperature of the surroundings",
        lo_open=True)
    max_temperature: Any = param(
        428.15, "K", 0.0, 1000.0,
        "assumed: 155 degC, thermal class 155 (F) of common enamelled winding wires (IEC 60317 grades; "
        "polyesterimide 180, polyurethane 130-155)",
        "hottest steady coil temperature allowed (a validity limit, _limits.py)", lo_open=True)
    max_current_density: Any = param(
        6e6, "A/m^2", 0.0, 1e9,
        "assumed: design rule for continuous duty of coils cooled by natural convection, 3-6 A/mm^2 rms "
        "(higher only for short duty)",
        "largest rms current density allowed in the wire (a validity limit, _limits.py)", lo_open=True)
    heat_transfer: Any = param(
        12.0, "W/(m^2*K)", 0.0, 1e5,
        "assumed: natural convection (Cengel: 2-25 W/m^2K in gases; ~6-9 for D = 40 mm) + linearised radiation "
        "(~6 W/m^2K), docs/sources.md section 5",
        "heat-transfer coefficient h from the housing's outer surface to the surroundings", lo_open=True)
    gap_conductivity: Any = param(
        0.026, "W/(m*K)", 0.0, 1e4, "still air near 300 K (standard table value, docs/sources.md section 5)",
        "thermal conductivity of the gap between winding and housing (air; ~0.2 if potted in epoxy)",
        lo_open=True)
    mode: str = eqx.field(default="given", static=True)
    whole_turns: bool = eqx.field(default=True, static=True)

    def __check_init__(self):  # equinox runs _Group's check too (every class's in the MRO)
        if self.mode not in WINDING_MODES:
            raise ParameterError(f"winding.mode = {self.mode!r} is not allowed; use one of {', '.join(WINDING_MODES)}")


class Housing(_Group):
    """The slider's body: a tube around the coil closed by two end caps (the mass budget; with
    coil.return_path = 'geometry' also the coil's magnetic return path), and its payload."""

    group_name: ClassVar[str] = "housing"

    outer_diameter: Any = param(
        40e-3, "m", 0.0, 10.0, "paper section 2 (overall size Phi 40 mm)", "outer diameter D_h of the slider's body",
        lo_open=True)
    inner_diameter: Any = param(
        17e-3, "m", 0.0, 10.0,
        "assumed: bore around the coil; 880 turns of 0.5 mm grade-1 wire fill 99 % of the window (not in the paper)",
        "bore D_b of the body around the coil (outer limit of the winding window)", lo_open=True, hi_open=True)
    length: Any = param(
        0.100, "m", 0.0, 10.0,
        "assumed: coil (80 mm) + prestress spring and nut; with the end caps sets Table 2's slider mass (not in the paper)",
        "length of the body's tube", lo_open=True)
    end_cap_thickness: Any = param(
        20e-3, "m", 0.0, 10.0,
        "assumed: chosen with the tube so that the mass budget gives Table 2's 1.33 kg within 2 % (not in the paper)",
        "thickness of each of the two solid end caps (discs of the outer diameter)")
    density: Any = param(
        7850.0, "kg/m^3", 0.0, 1e5, "carbon steel (docs/sources.md section 10); the paper's body material is not given",
        "density of the body (tube and end caps)", lo_open=True)
    payload: Any = param(0.0, "kg", 0.0, 1e3, "assumed: nothing carried (the paper's robot carries no load)",
                         "mass the slider carries (sensors, tether clamp, tools)")
    permeability: Any = param(
        400.0, "1", 1.0, 1e7,
        "assumed: low-carbon steel at low flux density (the wall carries < 0.1 T at 4 A): initial mu_r ~100-500, "
        "maximum ~1000-3000 near 1 T (docs/sources.md section 9); used by coil.return_path = 'geometry' and by the "
        "wall's diffusion, coil.eddy = 'diffusion' (zhao2018)",
        "relative permeability mu_s of the body's steel (tube and end caps; saturation ignored)")
    gap: Any = param(
        0.1e-3, "m", 0.0, 0.01,
        "assumed: 0.1 mm per rod end (machined faces, a shim or glue film, the coil frame's flange; not in the "
        "paper); used by coil.return_path = 'geometry' only",
        "air gap g between each rod end (or its steel pole piece) and its end cap, over the rod's end face")
    conductivity: Any = param(
        1.0 / 1.6e-7, "S/m", 0.0, 1e9,
        "low-carbon steel: resistivity 1.43e-7 ohm*m (AISI 1010) to 1.59e-7 ohm*m (AISI 1018), carbon steels "
        "1.4-2e-7 (docs/sources.md section 9); 1.6e-7 taken; used by coil.eddy = 'lumped' and 'diffusion' only",
        "electrical conductivity sigma_s of the body's steel (the tube wall's eddy currents)")


class CounterMass(_Group):
    """The counter mass as a solid cylinder (the paper's is copper, section 2)."""

    group_name: ClassVar[str] = "counter"

    diameter: Any = param(
        36e-3, "m", 0.0, 10.0, "assumed: inside the Phi 40 mm envelope with a 2 mm wall (as the optimizer's envelope)",
        "diameter of the counter-mass cylinder", lo_open=True)
    length: Any = param(
        34e-3, "m", 0.0, 10.0, "assumed: gives Table 2's 0.31 kg of copper at Phi 36 mm (0.3101 kg)",
        "length of the counter-mass cylinder", lo_open=True)
    density: Any = param(8960.0, "kg/m^3", 0.0, 1e5, "copper (paper section 2; docs/sources.md section 10)",
                         "density of the counter mass", lo_open=True)


class Design(eqx.Module):
    """One complete IDM design: all parameter groups."""

    material: Material = eqx.field(default_factory=Material)
    rod: Rod = eqx.field(default_factory=Rod)
    coil: Coil = eqx.field(default_factory=Coil)
    mechanics: Mechanics = eqx.field(default_factory=Mechanics)
    friction: Friction = eqx.field(default_factory=Friction)
    drive: Drive = eqx.field(default_factory=Drive)
    amplifier: Amplifier = eqx.field(default_factory=Amplifier)
    winding: Winding = eqx.field(default_factory=Winding)
    housing: Housing = eqx.field(default_factory=Housing)
    counter: CounterMass = eqx.field(default_factory=CounterMass)
    load: Load = eqx.field(default_factory=Load)

    def __check_init__(self):
        ar, am = self.rod.area, self.coil.field_area
        # the effective return path spreads the rod's flux over coil.field_area; the geometry one
        # does not use it (its tube, caps and gaps: docs/model.md), so no bound there
        traced = isinstance(ar, jax.core.Tracer) or isinstance(am, jax.core.Tracer)
        if self.coil.return_path == "effective" and not traced:
            if np.any(np.asarray(ar) >= np.asarray(am)):
                raise ParameterError(
                    f"rod.area = {np.max(ar):g} m^2 must be smaller than coil.field_area = {np.min(am):g} m^2 "
                    "(the rod sits inside the coil's flux path)")
        kp = self.mechanics.prestress_stiffness
        if self.mechanics.spring_arrangement == "series" and not isinstance(kp, jax.core.Tracer):
            if np.any(np.asarray(kp) <= 0):
                raise ParameterError(
                    f"mechanics.prestress_stiffness = {np.min(kp):g} N/m must be in (0, 1e12] N/m "
                    "when mechanics.spring_arrangement = 'series'")
        di, do = self.housing.inner_diameter, self.housing.outer_diameter
        if not (isinstance(di, jax.core.Tracer) or isinstance(do, jax.core.Tracer)):
            if np.any(np.asarray(di) >= np.asarray(do)):
                raise ParameterError(
                    f"housing.inner_diameter = {np.max(di):g} m must be smaller than housing.outer_diameter = "
                    f"{np.min(do):g} m")
        if self.coil.return_path == "geometry" and not (isinstance(ar, jax.core.Tracer) or isinstance(di, jax.core.Tracer)):
            if np.any(np.asarray(ar) >= math.pi / 4 * np.asarray(di) ** 2):
                raise ParameterError(
                    f"rod.area = {np.max(ar):g} m^2 must be smaller than the bore's pi D_b^2 / 4 = "
                    f"{math.pi / 4 * np.min(di) ** 2:g} m^2 (housing.inner_diameter) when coil.return_path = 'geometry' "
                    "(the end caps carry the flux from the rod's radius out to the bore)")
        if self.material.coupling != "none" and self.coil.eddy != "none":
            raise ParameterError(
                f"material.coupling = {self.material.coupling!r} with coil.eddy = {self.coil.eddy!r} is not "
                "allowed: the coupled field rate carries no eddy branch; use coil.eddy = 'none' or "
                "material.coupling = 'none' (preset zhao2018_lugre: zhao2018 without eddy currents; docs/model.md, "
                "Known limitations)")
        if self.coil.eddy == "diffusion" and self.amplifier.mode == "ideal":
            raise ParameterError(
                "coil.eddy = 'diffusion' with amplifier.mode = 'ideal' is not allowed: the ideal source's eddy "
                "relaxation (its rate cap) is written for the lumped conductance only; use amplifier.mode = "
                "'current' or 'voltage', or coil.eddy = 'lumped' or 'none' (preset zhao2018_lugre: zhao2018 "
                "without eddy currents)")
        sig = self.housing.conductivity
        if self.coil.eddy == "diffusion" and not isinstance(sig, jax.core.Tracer) and np.any(np.asarray(sig) <= 0):
            raise ParameterError(
                f"housing.conductivity = {np.min(sig):g} S/m with coil.eddy = 'diffusion': the wall's shells need a "
                "conducting wall (> 0); use coil.eddy = 'lumped' for an insulating body")
        if self.winding.mode == "geometry":
            from ._winding import window_error

            msg = window_error(self)
            if msg:
                raise ParameterError(msg)


GROUPS = {cls.group_name: cls for cls in (Material, Rod, Coil, Mechanics, Friction, Drive, Amplifier, Load, Winding,
                                          Housing, CounterMass)}


def parameter_specs():
    """Yield (dotted name, field) for every numeric parameter, in a stable order."""
    for group, cls in GROUPS.items():
        for f in dataclasses.fields(cls):
            if "range" in f.metadata:
                yield f"{group}.{f.name}", f


PARAMETER_NAMES = tuple(name for name, _ in parameter_specs())


class Alias(NamedTuple):
    """A derived parameter: read from, and set through, a stored one."""

    target: str
    unit: str
    lo: float
    hi: float
    doc: str
    get: Callable       # design -> value
    to_target: Callable  # value -> stored value (works on floats, arrays and tracers)
    lo_open: bool = True  # whether lo itself is excluded


# rod.diameter's upper bound is the diameter of rod.area's upper bound (1 m^2).
ALIASES = {
    "rod.diameter": Alias(
        "rod.area", "m", 0.0, 2.0 / math.sqrt(math.pi), "rod diameter d (sets rod.area = pi d^2 / 4)",
        lambda design: 2.0 * (design.rod.area / math.pi) ** 0.5, lambda d: math.pi * d * d / 4.0),
    "load.inclination_deg": Alias(
        "load.inclination", "deg", -90.0, 90.0, "pipe inclination in degrees (sets load.inclination in rad)",
        lambda design: design.load.inclination * (180.0 / math.pi), lambda deg: deg * (math.pi / 180.0), False),
}


def get_param(design: Design, name: str):
    """The value of a parameter by dotted name (a stored parameter or an alias such as rod.diameter)."""
    if name in ALIASES:
        return ALIASES[name].get(design)
    group, field = split_name(name)
    return getattr(getattr(design, group), field)


# Parameters that follow from the winding and the mass budget when winding.mode = 'geometry'.
DERIVED = ("coil.turns", "coil.resistance", "mechanics.slider_mass", "mechanics.counter_mass")


def set_params(design: Design, *, derive: bool = True, **values) -> Design:
    """Return a new, validated design with parameters replaced by dotted name.

    Keyword names use ``__`` for the dot when given as keywords; a dict of dotted names can be
    passed with ``set_params(design, **{"mechanics.slider_mass": 1.0})``. Aliases
    (``rod.diameter``) set their stored parameter. Works on traced values (jit/vmap/grad).

    Derived parameters: with ``winding.mode = 'geometry'`` the parameters in ``DERIVED`` (coil.turns,
    coil.resistance, mechanics.slider_mass, mechanics.counter_mass) follow from the winding, the
    housing and the counter mass, and giving one of them is an error. ``derive=True`` (the
    default) recomputes them after the change (``resolve_winding``), so the returned design is
    consistent; ``derive=False`` only sets the values given, and the derived ones keep their old
    values until ``resolve_winding(design)``. With ``winding.mode = 'given'`` nothing is derived.
    """
    updates: dict[str, dict[str, Any]] = {}
    for name, value in values.items():
        name = name.replace("__", ".")
        if name in ALIASES:
            alias = ALIASES[name]
            _check_value(name, value, alias.lo, alias.hi, alias.lo_open, False, alias.unit)
            if alias.target in values:
                raise ParameterError(f"give {name} or {alias.target}, not both")
            name, value = alias.target, alias.to_target(value)
        group, field = split_name(name)
        updates.setdefault(group, {})[field] = value
    groups = {}
    for group, fields in updates.items():
        old = getattr(design, group)
        groups[group] = dataclasses.replace(old, **fields)
    new = dataclasses.replace(design, **groups)
    if new.winding.mode == "geometry":
        given = [f"{g}.{f}" for g, fs in updates.items() for f in fs if f"{g}.{f}" in DERIVED]
        if given:
            raise ParameterError(
                f"{given[0]} follows from the winding and the mass budget when winding.mode = 'geometry'; "
                "set winding.mode = 'given' to give it directly")
        if derive:
            from ._winding import resolve_winding

            new = resolve_winding(new)
    return new


def split_name(name: str):
    """(group, field) of a stored parameter's dotted name; ParameterError (with a suggestion) if unknown."""
    group, _, field = name.partition(".")
    cls = GROUPS.get(group)
    names = [f.name for f in dataclasses.fields(cls)] if cls else []
    if cls is None or field not in names:
        hint = did_you_mean(name, (*PARAMETER_NAMES, *ALIASES)) or "; `msidm params` lists them"
        raise ParameterError(f"unknown parameter {name!r}{hint}")
    return group, field


def check_names(names):
    """Raise ParameterError for an unknown parameter name (aliases such as rod.diameter count)."""
    for name in names:
        if name not in ALIASES:
            split_name(name)


def parameter_table(design: Design):
    """Rows of (name, value, unit, allowed range, source, description) for every parameter."""
    rows = []
    for name, f in parameter_specs():
        lo, hi, lo_open, hi_open = f.metadata["range"]
        value = get_param(design, name)
        rows.append(dict(
            name=name, value=float(np.asarray(value)), unit=f.metadata["unit"],
            range=range_text(lo, hi, lo_open, hi_open), lo=lo, hi=hi,
            source=f.metadata["source"], description=f.metadata["doc"]))
    for name, alias in ALIASES.items():
        rows.append(dict(
            name=name, value=float(np.asarray(alias.get(design))), unit=alias.unit,
            range=range_text(alias.lo, alias.hi, alias.lo_open, False), lo=alias.lo, hi=alias.hi,
            source=f"derived: sets {alias.target}", description=alias.doc))
    return rows


def _paper() -> Design:
    return Design()


def _printed() -> Design:
    """Table 2's friction as printed where it can run: sigma_1 = 5 N*s/m; sigma_0 read as 1e6 N/m."""
    return set_params(Design(), **{"friction.bristle_stiffness": 1e6, "friction.bristle_damping": 5.0})


PRESET_DIR = Path(__file__).resolve().parent / "presets"
STATIC_OPTIONS = {"mechanics.spring_arrangement": ("parallel", "series"), "drive.waveform": WAVEFORMS,
                  "amplifier.mode": AMPLIFIER_MODES, "winding.mode": WINDING_MODES,
                  "friction.model": FRICTION_MODELS, "coil.return_path": RETURN_PATHS,
                  "material.coupling": COUPLINGS,
                  "coil.eddy": EDDY_MODELS}


def read_preset_file(path):
    """(design, provenance dict, description) of a preset file (TOML).

    Format: ``[preset]`` with ``base`` (a built-in preset or another file's name) and an optional
    ``description``; ``[values]`` dotted parameter names = numbers (or the static options'
    strings); ``[provenance]`` dotted names = text (where each value comes from).
    """
    import tomllib

    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read the preset file: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: malformed TOML: {exc}") from None
    head = doc.get("preset", {})
    base = preset(head.get("base", "paper"))
    values = dict(doc.get("values", {}))
    for name, value in values.items():
        if name in STATIC_OPTIONS:
            if value not in STATIC_OPTIONS[name]:
                raise ParameterError(f"{path}: [values] {name} = {value!r}: use one of {', '.join(STATIC_OPTIONS[name])}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{path}: [values] {name} = {value!r} must be a number")
    try:
        design = set_params(base, **{k: (v if isinstance(v, str) else float(v)) for k, v in values.items()})
    except ParameterError as exc:
        raise ParameterError(f"{path}: [values] {exc}") from None
    provenance = {str(k): str(v) for k, v in doc.get("provenance", {}).items()}
    return design, provenance, str(head.get("description", ""))


PRESETS = {
    "paper": _paper,
    "printed": _printed,
    # calibrated presets ship as files (msidm calibrate writes them)
    **{f.stem: (lambda f=f: read_preset_file(f)[0]) for f in sorted(PRESET_DIR.glob("*.toml"))},
}


def preset(name: str = "paper") -> Design:
    """A named design, or a preset file (``*.toml``, as written by ``msidm calibrate``).

    ``paper``: the paper's Tables 1-2 plus the documented assumptions; ``printed``: Table 2's
    friction as printed; ``zhao2018``: ``paper`` with the current amplifier and the wall's eddy
    currents (``coil.eddy = 'diffusion'``) calibrated to the paper's reported results
    (docs/calibration.md); ``zhao2018_lugre``: the zhao2018 of 2026-12-13 to 12-23, no eddy currents.
    """
    if name in PRESETS:
        return PRESETS[name]()
    if str(name).endswith(".toml"):
        return read_preset_file(name)[0]
    raise ParameterError(f"unknown preset {name!r}; available: {', '.join(PRESETS)}, or a preset file NAME.toml")


def preset_provenance(name: str) -> dict:
    """Where a preset's values come from, by dotted name (empty for the built-in presets)."""
    if name in PRESETS and not (PRESET_DIR / f"{name}.toml").exists():
        return {}
    path = PRESET_DIR / f"{name}.toml" if name in PRESETS else Path(name)
    return read_preset_file(path)[1]


def stack_designs(designs) -> Design:
    """A batch of designs sharing their static options: every leaf stacked along a new leading axis."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, dtype=float) for x in xs]), *designs)


def rod_stiffness(design: Design):
    """K_r = E A_r / l_r (eq. 10)."""
    return design.material.youngs_modulus * design.rod.area / design.rod.length


def rod_diameter(design: Design):
    return ALIASES["rod.diameter"].get(design)
