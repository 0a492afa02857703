"""msidm_jax: a differentiable JAX/diffrax simulator of magnetostrictive impact drive mechanisms.

Physics follows Zhao (2018), corrected where printed wrong; docs/model.md maps every equation
to the code. float64 is not switched on here: entry points (CLI, scripts, tests) do that with
``jax.config.update("jax_enable_x64", True)``. Importing the package loads the physics only; the
sweep and optimizer layers load on first use of their names (``run_sweep``, ``optimize``, ...).

The public API is what this module exports (the modules whose names start with an underscore
are private: import from here). Every function takes and returns SI values; metric arguments are
``(design, current, frequency)``, None meaning the design's own drive.

Designs and parameters
    ``Design`` and its groups (``Material``, ``Rod``, ``Coil``, ``Mechanics``, ``Friction``, ``Drive``,
    ``Load``, ``Amplifier``, ``Winding``, ``Housing``, ``CounterMass``); ``preset(name)``: a named
    or calibrated design (``PRESETS``); ``get_param`` / ``set_params``: read and replace parameters by
    dotted name (``PARAMETER_NAMES``, ``ALIASES`` such as rod.diameter, ``check_names``);
    ``resolve_winding``: derive coil.turns, coil.resistance and the masses (``DERIVED``) from the
    winding in ``winding.mode = 'geometry'`` (``set_params`` does it unless ``derive=False``);
    ``parameter_table``; ``stack_designs``: a batch of designs; ``ParameterError``, ``ConfigError``.
Simulation
    ``simulate`` -> ``Simulation``: one design, adaptive diffrax solve, differentiable;
    ``simulate_batch(design, n_cycles, settings=...)`` -> ``BatchResult``: the batch engine (a batch
    of designs, ``broadcast_design`` copies one) for sweeps and scans, its tolerances and step
    budget in ``EngineSettings``, ``DEFAULT_LANES`` variants in flight per device, ``lane_mesh``
    for several devices; ``ode_system``: the model as a plain ODE for another solver (SciPy);
    ``engine_inputs``: the engine's per-variant constants and start states as flat arrays (the
    numba peer of benchmarks/peer_numba.py).
Status codes
    ``Simulation.status`` / ``BatchResult.status``: ``OK``, ``FAILED_SOLVER``,
    ``FAILED_NON_FINITE_STATE``, ``NOT_STEADY``, ``NO_STICK_SLIP`` (``FAILED``: the two failures);
    ``STATUS_MESSAGES`` (code -> text), ``STATUS_FLAGS`` (code -> short name).
    The staircase index (``Simulation.staircase_index`` / ``BatchResult.staircase_index``: clear
    steps 0.5, a straight line 0) and its constants ``STAIRCASE_CLEAR``, ``SENSOR_RESOLUTION``;
    ``sensor_trace`` (a trajectory as a finite-bandwidth displacement sensor records it) and
    ``trace_staircase`` (the staircase index of a sampled trace).
Metrics and gradients
    ``steady_step``, ``mean_speed``, ``step_resolution``, ``step_range``, ``linearity``,
    ``current_for_step`` (``objectives`` has the rest and ``objectives.METRICS``, the one registry
    of named metrics); ``Fidelity``; ``value_and_grad`` / ``batched_value_and_grad``: gradients by
    dotted parameter name.
Load capacity and validity limits
    ``stall_load`` -> ``StallLoad`` (force, slope, bracket, status: ``STALL_STATUS``), the largest
    axial load with a forward step; ``stall_load_batch``: the same search for a batch of designs at
    once (values only, every round one engine run); ``load_bracket``, ``gravity_load``. ``LIMITS`` / ``LIMIT_NAMES``,
    ``Measured`` (what a run measured: ``Simulation.preload_needed``, ``Simulation.compression_peak``),
    ``evaluate_limits`` (value, bound, ratio per limit; differentiable), ``describe_limits`` (rows).
Coil, winding and masses
    ``coil_report`` -> ``CoilReport`` (resistance, copper, current density, power, temperature
    rise); ``mass_budget`` -> ``MassBudget`` (housing, copper, rod, payload, slider, counter);
    wire helpers ``iec60317_wire`` (``IEC60317`` table), ``awg_diameter``, ``PACKING``;
    ``turns_that_fit``, ``wire_resistance``, ``copper_mass``.
Closed forms and constitutive laws
    ``eq13_printed``, ``eq13_printed_step``, ``eq13_rederived``, ``kinematic_step``; ``current``,
    ``kink_times`` (the drive); ``rod_field``, ``magnetization``, ``langevin``,
    ``relative_permeability``, ``free_strain``, ``blocked_force``; ``return_reluctances``,
    ``return_reluctance``, ``equivalent_return_permeability``, ``low_field_inductance`` (the
    coil's magnetic circuit); ``eddy_conductances``, ``eddy_time_constant`` (its eddy currents,
    coil.eddy), ``wall_eddy_impedance``, ``wall_eddy_spectrum``, ``wall_share`` (the tube wall's
    exact diffusion, numpy, and the lumped wall's equivalent share); ``friction_force``,
    ``normal_force``, ``steady_friction``, ``stribeck_force``; ``vector_field``.
Uncertainty (loaded on first use)
    ``predict(design, posterior, conditions=...)`` -> ``Prediction``: a design under every draw of a
    calibration's posterior (a posterior.json of msidm calibrate, or the one shipped with zhao2018), the
    draws as lanes of one compiled batch-engine run; per-draw metrics and their bands
    (``uncertainty.band``: the median, the 50 % and the 90 % band over the draws with a result),
    the share of draws per status; ``uncertainty.draw_lanes`` for any batch of designs.
Layers (loaded on first use)
    ``sweep`` (``run_sweep``, ``SweepConfigError``), ``optimize`` (``Envelope``, ``run_problem``,
    ``optimize.load_config``), ``calibrate``, ``reproduce``, ``plotting``, ``objectives``, ``uncertainty``,
    ``sensitivity`` (Sobol' indices of the step, speed and stall load over a design box,
    ``sensitivity.box_sensitivity``, or the calibration's posterior, ``sensitivity.posterior_sensitivity``).
"""

from ._closed_form import eq13_printed as eq13_printed
from ._closed_form import eq13_printed_step as eq13_printed_step
from ._closed_form import eq13_rederived as eq13_rederived
from ._closed_form import kinematic_step as kinematic_step
from ._drive import current as current
from ._drive import kink_times as kink_times
from ._dynamics import vector_field as vector_field
from ._engine import DEFAULT_LANES as DEFAULT_LANES
from ._engine import BatchResult as BatchResult
from ._engine import EngineSettings as EngineSettings
from ._engine import broadcast_design as broadcast_design
from ._engine import engine_inputs as engine_inputs
from ._engine import lane_mesh as lane_mesh
from ._engine import simulate_batch as simulate_batch
from ._friction import friction_force as friction_force
from ._friction import normal_force as normal_force
from ._friction import steady_friction as steady_friction
from ._friction import stribeck_force as stribeck_force
from ._limits import LIMIT_NAMES as LIMIT_NAMES
from ._limits import LIMITS as LIMITS
from ._limits import Measured as Measured
from ._limits import describe_limits as describe_limits
from ._limits import evaluate_limits as evaluate_limits
from ._load import STALL_STATUS as STALL_STATUS
from ._load import StallLoad as StallLoad
from ._load import gravity_load as gravity_load
from ._load import load_bracket as load_bracket
from ._load import stall_load as stall_load
from ._load import stall_load_batch as stall_load_batch
from ._magnetics import blocked_force as blocked_force
from ._magnetics import free_strain as free_strain
from ._magnetics import langevin as langevin
from ._magnetics import magnetization as magnetization
from ._magnetics import relative_permeability as relative_permeability
from ._magnetics import eddy_conductances as eddy_conductances
from ._magnetics import eddy_time_constant as eddy_time_constant
from ._magnetics import wall_eddy_impedance as wall_eddy_impedance
from ._magnetics import wall_eddy_spectrum as wall_eddy_spectrum
from ._magnetics import wall_share as wall_share
from ._magnetics import equivalent_return_permeability as equivalent_return_permeability
from ._magnetics import low_field_inductance as low_field_inductance
from ._magnetics import return_reluctance as return_reluctance
from ._magnetics import return_reluctances as return_reluctances
from ._magnetics import rod_field as rod_field
from ._metrics import FAILED as FAILED
from ._metrics import FAILED_NON_FINITE_STATE as FAILED_NON_FINITE_STATE
from ._metrics import FAILED_SOLVER as FAILED_SOLVER
from ._metrics import NO_STICK_SLIP as NO_STICK_SLIP
from ._metrics import NOT_STEADY as NOT_STEADY
from ._metrics import OK as OK
from ._metrics import SENSOR_RESOLUTION as SENSOR_RESOLUTION
from ._metrics import STAIRCASE_CLEAR as STAIRCASE_CLEAR
from ._metrics import STATUS_FLAGS as STATUS_FLAGS
from ._metrics import STATUS_MESSAGES as STATUS_MESSAGES
from ._metrics import sensor_trace as sensor_trace
from ._metrics import trace_staircase as trace_staircase
from ._params import ALIASES as ALIASES
from ._params import DERIVED as DERIVED
from ._params import PARAMETER_NAMES as PARAMETER_NAMES
from ._params import PRESETS as PRESETS
from ._params import Amplifier as Amplifier
from ._params import Coil as Coil
from ._params import CounterMass as CounterMass
from ._params import Design as Design
from ._params import Drive as Drive
from ._params import Friction as Friction
from ._params import Housing as Housing
from ._params import Load as Load
from ._params import Material as Material
from ._params import Mechanics as Mechanics
from ._params import ParameterError as ParameterError
from ._params import Rod as Rod
from ._params import Winding as Winding
from ._params import check_names as check_names
from ._params import get_param as get_param
from ._params import parameter_table as parameter_table
from ._params import preset as preset
from ._params import set_params as set_params
from ._params import stack_designs as stack_designs
from ._simulate import Simulation as Simulation
from ._simulate import ode_system as ode_system
from ._simulate import simulate as simulate
from ._validation import ConfigError as ConfigError
from ._version import __version__ as __version__
from ._winding import IEC60317 as IEC60317
from ._winding import PACKING as PACKING
from ._winding import CoilReport as CoilReport
from ._winding import MassBudget as MassBudget
from ._winding import awg_diameter as awg_diameter
from ._winding import coil_report as coil_report
from ._winding import copper_mass as copper_mass
from ._winding import iec60317_wire as iec60317_wire
from ._winding import mass_budget as mass_budget
from ._winding import resolve_winding as resolve_winding
from ._winding import turns_that_fit as turns_that_fit
from ._winding import wire_resistance as wire_resistance
from . import objectives as objectives
from .objectives import Fidelity as Fidelity
from .objectives import batched_value_and_grad as batched_value_and_grad
from .objectives import current_for_step as current_for_step
from .objectives import linearity as linearity
from .objectives import mean_speed as mean_speed
from .objectives import steady_step as steady_step
from .objectives import step_range as step_range
from .objectives import step_resolution as step_resolution
from .objectives import value_and_grad as value_and_grad

# The sweep and optimizer layers (xarray, netCDF, optax, tqdm, matplotlib, tomllib) load on first
# use, so that ``import msidm_jax`` stays light: name -> (module, attribute or None for the module).
# Each is the subpackage's own name for the object (no second names).
_LAZY = {
    "sweep": ("msidm_jax.sweep", None),
    "SweepConfigError": ("msidm_jax.sweep", "SweepConfigError"),
    "run_sweep": ("msidm_jax.sweep", "run_sweep"),
    "optimize": ("msidm_jax.optimize", None),
    "Envelope": ("msidm_jax.optimize", "Envelope"),
    "run_problem": ("msidm_jax.optimize", "run_problem"),
    "calibrate": ("msidm_jax.calibrate", None),
    "reproduce": ("msidm_jax.reproduce", None),
    "plotting": ("msidm_jax.plotting", None),
    "uncertainty": ("msidm_jax.uncertainty", None),
    "predict": ("msidm_jax.uncertainty", "predict"),
    "Prediction": ("msidm_jax.uncertainty", "Prediction"),
    "sensitivity": ("msidm_jax.sensitivity", None),
}


def __getattr__(name):
    if name not in _LAZY:
        raise AttributeError(f"module 'msidm_jax' has no attribute {name!r}")
    import importlib

    module, attr = _LAZY[name]
    value = importlib.import_module(module)
    return value if attr is None else getattr(value, attr)


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
