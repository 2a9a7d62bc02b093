"""The padded step layout: per-step arrays of all N subsystems as (N, n_max) arrays, step j of
subsystem m in column j-1, zero on the padding (j > n_m); and ``select``, the ``where`` of the
vector field.

The masks are numpy arrays, known when the vector field is traced; where a mask is all True or all
False (every subsystem has order n_max, as in both examples), the selection is made when the
program is traced instead of being a select that keeps every entry.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax

__all__ = ["step_masks", "select"]


def step_masks(orders, n_max):
    """(exists, last) boolean (N, n_max) numpy masks: step j of subsystem m exists / is its last step n_m."""
    exists = np.array([[j < n for j in range(n_max)] for n in orders])
    last = np.array([[j == n - 1 for j in range(n_max)] for n in orders])
    return exists, last


def select(cond, a, b):
    """``jnp.where(cond, a, b)`` for the vector field's hot path, the same values and dtype.

    - A numpy (or Python bool) ``cond`` that is all True or all False picks ``a`` or ``b`` when the
      program is traced (broadcast to the result's shape), with no select in it.
    - Otherwise one ``lax.select`` on operands broadcast to the result's shape. ``jnp.where`` is
      itself a jitted function, so each use adds a nested call, and a convert for each Python
      number; numbers and numpy arrays become one constant of the result's shape here.

    Used only where the operands' dtypes agree (float64 values, or numbers)."""
    operands = (a, b)
    dtype = jnp.result_type(*operands)
    shape = np.broadcast_shapes(np.shape(cond), *(np.shape(x) for x in operands))

    def full(x):
        if isinstance(x, (int, float, np.ndarray, np.generic)):
            return jnp.asarray(np.broadcast_to(np.asarray(x, dtype=dtype), shape))
        return x if x.shape == shape else jnp.broadcast_to(x, shape)

    if isinstance(cond, (bool, np.bool_, np.ndarray)):
        c = np.asarray(cond, dtype=bool)
        if c.all():
            return full(a)
        if not c.any():
            return full(b)
        cond = np.broadcast_to(c, shape)
    elif cond.shape != shape:
        cond = jnp.broadcast_to(cond, shape)
    return lax.select(cond, full(a), full(b))

