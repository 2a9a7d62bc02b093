"""Plants of the form (1), behind one interface the controller never looks inside.

    dx_{m,j}/dt = x_{m,j+1} + f_{m,j}(X) + d_{m,j}(t)          j = 1..n_m - 1
    dx_{m,n}/dt = b_m(X) u_m + f_{m,n}(X) + d_{m,n}(t)                          (1)
    y_m = x_{m,1}

The paper has b_m = 1; ``b`` lets a plant (Example 2) state an input gain the controller
does not know. Plants may carry internal states z (e.g. LuGre friction bristles).

A user adds a plant by building :class:`NonstrictFeedbackPlant` from plain JAX functions
(see ``ctrljax/examples.py``) -- the controller and closed loop need no change.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

import equinox as eqx
import jax.numpy as jnp

__all__ = ["NonstrictFeedbackPlant"]


class NonstrictFeedbackPlant(eqx.Module):
    """A plant of the form (1).

    Arguments (all callables are pure JAX functions):
      orders: n_m for each subsystem (each >= 2).
      f(t, xs, z, params) -> sequence of N arrays, f_m of shape (n_m,), or one (N, n_max) array in
                      the padded layout                                  [unknown to the controller]
      d(t, params) -> sequence of N arrays of shape (n_m,), or one (N, n_max) array whose row m
                      starts with d_m (the padded layout)                [disturbances]
      b(t, xs, z, params) -> (N,) input gains (default 1)
      internal(t, xs, z, params) -> dz/dt of the plant-internal states, or None
      num_internal: size of z.
      reference(t, params) -> (N,) y_d(t).
      constants(params) -> dict of derived constants of the plant's parameters (e.g. an inertia from
        the geometry), added to ``params`` once per run by ``ClosedLoop.prepare`` instead of being
        recomputed in every evaluation; f, b and internal read them from ``params`` (and should
        compute them where they are absent: callers with raw parameters, e.g. a feasibility check).
      shared(t, xs, z, params) -> dict of what f, b and internal share at one state (e.g. a friction
        torque), computed once per evaluation by ``dynamics`` and added to the ``params`` they get
        (the same rule: they compute it where it is absent).
    ``xs`` is a tuple of the subsystem state vectors x_m (unpadded).
    """

    orders: tuple = eqx.field(static=True)
    f: Callable = eqx.field(static=True)
    reference: Callable = eqx.field(static=True)
    d: Optional[Callable] = eqx.field(static=True, default=None)
    b: Optional[Callable] = eqx.field(static=True, default=None)
    internal: Optional[Callable] = eqx.field(static=True, default=None)
    num_internal: int = eqx.field(static=True, default=0)
    name: str = eqx.field(static=True, default="plant")
    constants: Optional[Callable] = eqx.field(static=True, default=None)
    shared: Optional[Callable] = eqx.field(static=True, default=None)

    def __check_init__(self):
        if len(self.orders) == 0 or any(int(n) < 2 for n in self.orders):
            raise ValueError(
                f"plant orders={self.orders!r}: every subsystem needs order n_m >= 2 (the paper's design)"
            )

    @property
    def num_subsystems(self) -> int:
        return len(self.orders)

    @property
    def max_order(self) -> int:
        return max(self.orders)

    def dynamics(self, t, x, u, z, params):
        """(dx/dt, dz/dt) of eq. (1) on the padded state: ``x`` and dx/dt are (N, n_max), step j of
        subsystem m in column j-1, zero beyond n_m; the plant's callables see the unpadded x_m."""
        xs = tuple(x[m, :n] for m, n in enumerate(self.orders))
        if self.shared is not None:
            params = dict(params, **self.shared(t, xs, z, params))
        f = self.f(t, xs, z, params)
        f_rows = isinstance(f, (list, tuple))
        d = self.d(t, params) if self.d is not None else jnp.zeros_like(x)  # rows d_m, or (N, n_max)
        d_rows = isinstance(d, (list, tuple))
        b = self.b(t, xs, z, params) if self.b is not None else jnp.ones((len(xs),))
        dz = jnp.zeros((self.num_internal,))
        if self.internal is not None:
            dz = self.internal(t, xs, z, params)
        if all(n == self.max_order for n in self.orders):  # no padding: one array operation
            chain = jnp.concatenate([x[:, 1:], (b * u)[:, None]], axis=1)   # x_{m,j+1}, and b_m u_m at j = n_m
            return chain + (jnp.stack(f) if f_rows else f) + (jnp.stack(d) if d_rows else d), dz
        rows = []
        for m, x_m in enumerate(xs):
            chain = jnp.concatenate([x_m[1:], (b[m] * u[m])[None]])
            f_m, d_m = (f[m] if f_rows else f[m, :x_m.shape[0]]), (d[m] if d_rows else d[m, :x_m.shape[0]])
            rows.append(jnp.pad(chain + f_m + d_m, (0, self.max_order - x_m.shape[0])))
        return jnp.stack(rows), dz
