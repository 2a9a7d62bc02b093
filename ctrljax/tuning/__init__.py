"""Gradient-based gain tuning through diffrax (optax), with a CMA-ES baseline.

``ctrljax tune CONFIG.toml --out DIR [--resume]`` or ``ctrljax.tune(config, out_dir)`` from Python
(this package is ``ctrljax.tuning``, so that ``ctrljax.tune`` is unambiguously the function).

The tuning config (TOML, see ``docs/tuning.md`` and ``sweeps/tune_*.toml``) names the base
example, the trainable parameters with their bounds, the objective weights, the training and
validation scenarios and the optimiser. The trainable parameters live in an unconstrained
vector ``z``; each entry maps to its parameter by ``lower + (upper - lower) sigmoid(z)`` (finite
box) or ``lower + softplus(z)`` (no upper bound), so positivity and bounds hold by construction
and the gradient never dies on a clipped bound. The objective is the weighted sum of
per-term values, each divided by its value at the initial parameters on the training batch
(``normalise = true``), averaged over a ``vmap``-ed batch of scenarios. Runs that end early
(funnel violated, blow-up, max_steps) score a large penalty instead of NaN.

The pieces: ``spec`` (the config schema and its checks, trainables, scenario batches),
``reparam`` (z <-> bounded values, once), ``objective`` (scenario batch -> scalar, its gradient,
the :class:`Problem`), ``step`` (the optimiser and one jitted step), ``baseline`` (CMA-ES, each
generation one vmapped batch), ``start`` (where the gradient phase starts: the initial parameters,
a Sobol multi-start or a short CMA-ES exploration), ``report`` (history, tuned.toml, validation report, figures) and
``run`` (:func:`tune`: the loop, checkpoints, resume).
"""

from .baseline import CMA_CHECKPOINT as CMA_CHECKPOINT
from .baseline import cma_baseline as cma_baseline
from .objective import AUTO_FORWARD_MAX as AUTO_FORWARD_MAX
from .objective import Problem as Problem
from .objective import central_differences as central_differences
from .objective import finite_difference_check as finite_difference_check
from .objective import resolve_adjoint as resolve_adjoint
from .objective import with_start_points as with_start_points
from .reparam import Reparam as Reparam
from .report import write_tuned_toml as write_tuned_toml
from .run import TuneResult as TuneResult
from .run import tune as tune
from .spec import OPTIMIZERS as OPTIMIZERS
from .spec import START_METHODS as START_METHODS
from .spec import TERMS as TERMS
from .spec import TRAINABLE as TRAINABLE
from .spec import Trainable as Trainable
from .spec import TuneSettings as TuneSettings
from .spec import TuneSetup as TuneSetup
from .spec import build_setup as build_setup
from .spec import parse_tune_config as parse_tune_config
from .start import explore as explore
from .start import sobol_points as sobol_points
from .step import lbfgs_step as lbfgs_step
from .step import make_optimizer as make_optimizer
from .step import train_step as train_step
