"""Unconstrained vector z <-> bounded trainable parameters (box: sigmoid, half-line: softplus)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Reparam", "bounded", "insert"]


def bounded(z, lower, upper_safe, box):
    """The bounded values of ``z`` (jnp, differentiable): ``lower + (upper - lower) sigmoid(z)``
    where ``box``, else ``lower + softplus(z)`` (``upper_safe`` is any finite number there)."""
    x_box = lower + (upper_safe - lower) * jax.nn.sigmoid(z)
    x_half = lower + jax.nn.softplus(z)
    return jnp.where(box, x_box, x_half)


def _softplus_inv(y):
    y = np.asarray(y, dtype=np.float64)
    return y + np.log(-np.expm1(-y))


class Reparam:
    """Unconstrained vector z <-> bounded trainable parameters.

    box [lower, upper]: x = lower + (upper - lower) sigmoid(z); half-line (upper = inf):
    x = lower + softplus(z). Both are smooth bijections, so bounds hold for every z.
    """

    def __init__(self, trainables):
        self.trainables = list(trainables)
        self.sizes = [len(t.index) for t in self.trainables]
        self.lower = np.concatenate([t.lower for t in self.trainables])
        self.upper = np.concatenate([t.upper for t in self.trainables])
        self.box = np.isfinite(self.upper)

    @property
    def size(self) -> int:
        return int(sum(self.sizes))

    def bounds(self):
        return jnp.asarray(self.lower), jnp.asarray(np.where(self.box, self.upper, self.lower + 1.0))

    def to_z(self, values: np.ndarray) -> np.ndarray:
        x = np.asarray(values, dtype=np.float64)
        frac = (x - self.lower) / np.where(self.box, self.upper - self.lower, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            z_box = np.log(frac) - np.log1p(-frac)
            z_half = _softplus_inv(np.maximum(x - self.lower, 1e-300))
        return np.where(self.box, z_box, z_half)

    def init_z(self) -> np.ndarray:
        return self.to_z(np.concatenate([t.init for t in self.trainables]))

    def values(self, z):
        """Flat bounded values (jnp), differentiable in z."""
        lower, upper_safe = self.bounds()
        return bounded(z, lower, upper_safe, jnp.asarray(self.box))

    def values_np(self, z) -> np.ndarray:
        return np.asarray(self.values(jnp.asarray(z)))

    def value_lists(self, z) -> dict:
        """The bounded values of iterate ``z`` by name, as lists (the form history and JSON files hold)."""
        return {k: v.tolist() for k, v in self.split(self.values_np(z)).items()}

    def split(self, flat) -> dict:
        out, i = {}, 0
        for t, n in zip(self.trainables, self.sizes):
            out[t.name] = flat[i:i + n]
            i += n
        return out

    def layout(self) -> tuple:
        """Hashable description (name, flat indices, shape) used as a static jit argument."""
        return tuple((t.name, t.index, t.shape) for t in self.trainables)

    def as_arrays(self, z, base: dict) -> dict:
        """Full parameter arrays (numpy) of the trainable names for iterate z."""
        return self.with_values(self.values_np(z), base)

    def with_values(self, flat, base: dict) -> dict:
        """Full parameter arrays (numpy) of the trainable names holding the flat values ``flat``."""
        out = {}
        for name, vals in self.split(flat).items():
            t = next(t for t in self.trainables if t.name == name)
            arr = np.array(base[name], dtype=np.float64).reshape(-1)
            arr[list(t.index)] = vals
            out[name] = arr.reshape(t.shape)
        return out


def insert(params: dict, flat, layout) -> dict:
    """``params`` (jnp) with the flat trainable values written into their entries (``Reparam.layout``)."""
    params = dict(params)
    i = 0
    for name, index, shape in layout:
        n = len(index)
        arr = params[name].reshape(-1).at[np.asarray(index, dtype=np.int32)].set(flat[i:i + n])
        params[name] = arr.reshape(shape)
        i += n
    return params
