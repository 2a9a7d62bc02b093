"""ctrljax: a JAX differentiable simulator of adaptive NN prescribed-performance control
(observer-based DSC for nonstrict-feedback MIMO systems with backlash-like hysteresis).

Re-exports only, loaded on first use (PEP 562): ``import ctrljax`` imports neither JAX nor
matplotlib, so ``ctrljax --help`` and ``--version`` answer at once. Reaching a numerical name
switches JAX to float64 first (``ctrljax/_float64.py``; README, "Float64").
"""

import importlib
import sys
import types
from importlib.metadata import PackageNotFoundError, version as _dist_version

try:
    __version__ = _dist_version("ctrljax")  # the one place: pyproject.toml's [project] version
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

#: public name -> module that defines it
_EXPORTS = {
    "rbf_basis": "basis",
    "ClosedLoop": "closed_loop", "MemoryRefresh": "closed_loop", "State": "closed_loop", "StateLayout": "closed_loop",
    "Config": "config", "load_config": "config", "param_table": "config",
    "ControlTerms": "controller", "control_law": "controller",
    "EXAMPLES": "examples", "Example": "examples", "get_example": "examples", "register_example": "examples",
    "FeasibilityReport": "feasibility", "reference_feasibility": "feasibility",
    "error_transform": "funnel", "funnel_bounds": "funnel", "performance_mu": "funnel",
    "gain_C": "gain", "gain_C_d": "gain", "gain_C_f": "gain", "gain_C_h_plus": "gain", "gain_C_f_h": "gain",
    "backlash_closed_form": "hysteresis", "backlash_from_memory": "hysteresis", "backlash_rate": "hysteresis",
    "backlash_reversal_slope": "hysteresis", "reversals": "metrics",
    "is_hurwitz": "observer", "lyapunov_P": "observer", "observer_matrix": "observer",
    "Options": "params", "ParameterError": "params",
    "NonstrictFeedbackPlant": "plant",
    "RunStatus": "status", "STATUS_NAMES": "status", "STATUS_MESSAGES": "status",
    "RawSolution": "simulate", "SimulationResult": "simulate", "make_loop": "simulate",
    "Sensitivity": "sensitivity", "solve_sensitivity": "sensitivity",
    "simulate": "simulate", "solve_closed_loop": "simulate",
    "METRIC_NAMES": "metrics", "run_metrics": "metrics", "variation_rate": "metrics",
    "load_results": "sweep", "load_sweep": "sweep", "run_sweep": "sweep",
    "tune": "tuning",
    "Explorer": "notebook", "LiveObjective": "notebook", "smoke_mode": "notebook",
}
#: submodules reachable as attributes (``ctrljax.plots``, ``ctrljax.sweep``)
_MODULES = (
    "analysis", "basis", "cli", "closed_loop", "config", "controller", "examples", "feasibility", "funnel", "gain",
    "hysteresis", "io", "metrics", "notebook", "observer", "params", "plant", "plots", "sampling", "sensitivity", "status", "sweep",
    "tuning",
)
#: a function that is also a module's name: the attribute is the function (the tuner's module is
#: ``ctrljax.tuning``, so ``ctrljax.tune`` has no such clash)
_FUNCTIONS_NAMED_LIKE_MODULES = ("simulate",)

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name):
    if name in _EXPORTS:
        from . import _float64  # noqa: F401  before any numerics load

        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _MODULES:
        from . import _float64  # noqa: F401

        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | set(_MODULES))


class _Package(types.ModuleType):
    """Keeps ``ctrljax.simulate`` the function: importing the module of the same name sets the
    package attribute to the module, which is ignored here."""

    def __setattr__(self, name, value):
        if name in _FUNCTIONS_NAMED_LIKE_MODULES and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
