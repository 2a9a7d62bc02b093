"""Prescribed performance: performance function and error transformation, eqs. (15)-(18).

    mu(t) = (mu0 - mu_inf) exp(-a t) + mu_inf                                     (15)
    e(0) >= 0:  -k mu < e < mu ;   e(0) < 0:  -mu < e < k mu ,   0 < k <= 1        (16),(17)
    phi = upper bound if e >= 0, lower bound if e < 0 (phi carries the sign of e)
    F = e / phi in [0, 1),  s_1 = F / (1 - F),  g = (1 - F)^2 phi                  (18),(22)

so that d s_1/dt = (de/dt - F dphi/dt) / g.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .padding import select

__all__ = ["performance_mu", "funnel_bounds", "error_transform", "ErrorTransform"]


def performance_mu(t, mu0, mu_inf, a):
    """mu(t) and d mu/dt of eq. (15)."""
    minus_a, span = -a, mu0 - mu_inf
    decay = jnp.exp(minus_a * t)
    mu = span * decay + mu_inf
    mu_dot = minus_a * span * decay
    return mu, mu_dot


def funnel_bounds(t, e0_sign, mu0, mu_inf, a, k):
    """(upper, lower, d upper/dt, d lower/dt) of (16)/(17).

    ``e0_sign`` is +1 when e(0) >= 0 and -1 when e(0) < 0.
    """
    mu, mu_dot = performance_mu(t, mu0, mu_inf, a)
    up, lo = _bound_factors(e0_sign, k)
    return up * mu, lo * mu, up * mu_dot, lo * mu_dot


def _bound_factors(e0_sign, k):
    """(upper, lower) bound of (16)/(17) as multiples of mu: (1, -k) when e(0) >= 0, (k, -1) when e(0) < 0."""
    positive = e0_sign >= 0
    return select(positive, 1.0, k), select(positive, -k, -1.0)


class ErrorTransform(NamedTuple):
    F: jnp.ndarray        # e / phi, in [0, 1) inside the funnel
    s1: jnp.ndarray       # F / (1 - F), eq. (22)
    phi: jnp.ndarray      # active bound (sign of e)
    phi_dot: jnp.ndarray  # its time derivative
    g: jnp.ndarray        # (1 - F)^2 phi
    mu: jnp.ndarray       # mu(t) of (15)


def error_transform(e, t, e0_sign, mu0, mu_inf, a, k) -> ErrorTransform:
    """Transformation of e to s_1, eqs. (18),(22)."""
    mu, mu_dot = performance_mu(t, mu0, mu_inf, a)
    up, lo = _bound_factors(e0_sign, k)
    side = select(e >= 0, up, lo)  # phi / mu
    phi, phi_dot = side * mu, side * mu_dot
    F = e / phi
    one_minus_F = 1.0 - F
    s1 = F / one_minus_F
    g = one_minus_F**2 * phi
    return ErrorTransform(F=F, s1=s1, phi=phi, phi_dot=phi_dot, g=g, mu=mu)
