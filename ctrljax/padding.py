"""The padded step layout: per-step arrays of all N subsystems as (N, n_max) arrays, step j of
subsystem m in column j-1, zero on the padding (j > n_m).

The masks are numpy arrays, known when the vector field is traced; where a mask is all True
(every subsystem has order n_max, as in both examples), the masking is dropped from the traced
program instead of being a select that keeps every entry.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["step_masks", "where_mask"]


def step_masks(orders, n_max):
    """(exists, last) boolean (N, n_max) numpy masks: step j of subsystem m exists / is its last step n_m."""
    exists = np.array([[j < n for j in range(n_max)] for n in orders])
    last = np.array([[j == n - 1 for j in range(n_max)] for n in orders])
    return exists, last


def where_mask(mask: np.ndarray, a, fill=0.0):
    """``jnp.where(mask, a, fill)`` for a numpy ``mask``; ``a`` (broadcast to the result's shape)
    when the mask is all True, with no select in the traced program."""
    if np.all(mask):
        a = jnp.asarray(a)
        shape = np.broadcast_shapes(np.shape(mask), a.shape, np.shape(fill))
        return a if a.shape == shape else jnp.broadcast_to(a, shape)
    return jnp.where(mask, a, fill)
