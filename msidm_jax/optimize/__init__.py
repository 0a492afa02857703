"""Gradient-based design optimization with optax: bounded, envelope-constrained, multi-start.

A problem (usually a TOML config, ``load_config``) names design variables with bounds, an
envelope and amplifier limit, weighted objectives and metric constraints; every unconstrained
point maps to a feasible design (``problem``), Adam runs all starts together and the final designs
are verified at tight tolerance (``run``). Under the calibration's posterior (``robust``: the
``[posterior]`` and ``[robust]`` tables), the loss is a statistic over fixed draws run as one batch,
constraints take a chance form, and the report gives every design's metrics over the draws. Layers,
each importing only those before it: ``envelope`` -> ``robust`` -> ``problem`` -> ``config`` and
``report`` -> ``run``. The ``msidm optimize``
command is in ``msidm_jax.cli.optimize``; docs/optimization.md documents the model and choices.
"""

from .._validation import ConfigError as ConfigError
from .config import TERM_KEYS as TERM_KEYS
from .config import TOP_KEYS as TOP_KEYS
from .config import load_config as load_config
from .config import parse_config as parse_config
from .envelope import CONSTRAINED_ORDER as CONSTRAINED_ORDER
from .envelope import ENVELOPE_KEYS as ENVELOPE_KEYS
from .envelope import Envelope as Envelope
from .envelope import envelope_usage as envelope_usage
from .problem import METRIC_NAMES as METRIC_NAMES
from .problem import Problem as Problem
from .problem import Term as Term
from .problem import Variable as Variable
from .problem import from_design as from_design
from .problem import loss_terms as loss_terms
from .problem import metric_value as metric_value
from .problem import soft_log as soft_log
from .problem import term_label as term_label
from .problem import to_design as to_design
from .robust import Robust as Robust
from .robust import Uncertainty as Uncertainty
from .run import Result as Result
from .run import run_adam as run_adam
from .run import run_problem as run_problem
from .run import start_points as start_points
from .run import evaluate_posterior as evaluate_posterior
from .run import verify_terms as verify_terms
