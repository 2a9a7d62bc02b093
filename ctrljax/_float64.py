"""ctrljax computes in float64 (the solver tolerances, rtol 1e-9, are below float32's resolution).

By default loading ctrljax's numerics switches JAX's x64 mode on for the whole process, as it
always has: every ctrljax module that computes imports this one, and ``ctrljax.<name>`` loads
it before the module holding ``<name>`` (bare ``import ctrljax`` loads no JAX at all).

Opt out by setting ``CTRLJAX_GLOBAL_X64=0`` before ctrljax is imported: the global setting is
then left alone, the entry points (:func:`float64` below: ``simulate``, ``run_sweep``, ``tune``,
the CLI) still compute in float64 inside a thread-local ``jax.enable_x64(True)`` scope, and the
pure core (``solve_closed_loop``) refuses to be traced in float32 (:func:`require_float64`).
README, "Float64".
"""

from __future__ import annotations

import functools
import os

import jax
import numpy as np

try:
    _x64_scope = jax.enable_x64
except AttributeError:  # older jax
    from jax.experimental import enable_x64 as _x64_scope

#: environment variable: "0" keeps ctrljax from switching JAX's global x64 setting
OPT_OUT_VARIABLE = "CTRLJAX_GLOBAL_X64"
GLOBAL_SWITCH = os.environ.get(OPT_OUT_VARIABLE, "1").strip() != "0"

if GLOBAL_SWITCH:
    jax.config.update("jax_enable_x64", True)


def float64(fn):
    """Decorator: run ``fn`` with JAX's x64 mode on (a thread-local scope), whatever the global setting."""

    @functools.wraps(fn)
    def in_float64(*args, **kwargs):
        with _x64_scope(True):
            return fn(*args, **kwargs)

    return in_float64


def require_float64(what: str) -> None:
    """Raise unless JAX computes in float64 here (at trace time inside jit)."""
    if jax.dtypes.canonicalize_dtype(np.float64) != np.float64:
        raise RuntimeError(
            f"{what} needs float64 but JAX's x64 mode is off ({OPT_OUT_VARIABLE}=0 or jax_enable_x64=False); "
            "call it inside `with jax.enable_x64(True):` or set jax.config.update('jax_enable_x64', True)"
        )
