"""ctrljax: a JAX differentiable simulator of adaptive NN prescribed-performance control
(observer-based DSC for nonstrict-feedback MIMO systems with backlash-like hysteresis)."""

import jax

jax.config.update("jax_enable_x64", True)

from .basis import rbf_basis
from .closed_loop import ClosedLoop, MemoryRefresh, State
from .config import Config, load_config, param_table
from .controller import ControlTerms, control_law
from .examples import EXAMPLES, Example, get_example, register_example
from .funnel import error_transform, funnel_bounds, performance_mu
from .gain import gain_C, gain_C_d, gain_C_f, gain_C_h_plus
from .hysteresis import backlash_closed_form, backlash_from_memory, backlash_rate
from .observer import is_hurwitz, lyapunov_P, observer_matrix
from .params import Options, ParameterError
from .plant import NonstrictFeedbackPlant
from .simulate import STATUS_NAMES, RawSolution, SimulationResult, make_loop, simulate, solve_closed_loop, variation_rate

__version__ = "0.1.0"

# tools on top of the closed loop (import xarray / optax lazily inside where heavy)
from .feasibility import FeasibilityReport, reference_feasibility
from .sweep import load_results, load_sweep, run_sweep
from .tune import tune

# matplotlib-backed parts load on first use (PEP 562), so `import ctrljax` (CLI, sweeps) stays
# free of matplotlib's ~0.5 s import: ctrljax.plots, ctrljax.analysis, ctrljax.notebook and
# the notebook helpers re-exported below
_LAZY_MODULES = ("analysis", "notebook", "plots")
_LAZY_NAMES = {"Explorer": "notebook", "LiveObjective": "notebook", "smoke_mode": "notebook"}


def __getattr__(name):
    import importlib

    if name in _LAZY_MODULES:
        return importlib.import_module(f".{name}", __name__)
    if name in _LAZY_NAMES:
        return getattr(importlib.import_module(f".{_LAZY_NAMES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
