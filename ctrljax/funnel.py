"""Prescribed performance: performance function and error transformation, eqs. (15)-(18).

    mu(t) = (mu0 - mu_inf) exp(-a t) + mu_inf                                     (15)
    e(0) >= 0:  -k mu < e < mu ;   e(0) < 0:  -mu < e < k mu ,   0 < k <= 1        (16),(17)
    phi = upper bound if e >= 0, lower bound if e < 0 (phi carries the sign of e)
    F = e / phi in [0, 1),  s_1 = F / (1 - F),  g = (1 - F)^2 phi                  (18),(22)

so that d s_1/dt = (de/dt - F dphi/dt) / g.
"""

from __future__ import annotations

import jax.numpy as jnp
from typing import NamedTuple

__all__ = ["performance_mu", "funnel_bounds", "error_transform", "ErrorTransform"]


def performance_mu(t, mu0, mu_inf, a):
    """mu(t) and d mu/dt of eq. (15)."""
    decay = jnp.exp(-a * t)
    mu = (mu0 - mu_inf) * decay + mu_inf
    mu_dot = -a * (mu0 - mu_inf) * decay
    return mu, mu_dot


def funnel_bounds(t, e0_sign, mu0, mu_inf, a, k):
    """(upper, lower, d upper/dt, d lower/dt) of (16)/(17).

    ``e0_sign`` is +1 when e(0) >= 0 and -1 when e(0) < 0.
    """
    return _bounds(*performance_mu(t, mu0, mu_inf, a), e0_sign, k)


def _bounds(mu, mu_dot, e0_sign, k):
    """``funnel_bounds`` from mu(t) and d mu/dt."""
    positive = e0_sign >= 0
    upper = jnp.where(positive, mu, k * mu)
    lower = jnp.where(positive, -k * mu, -mu)
    upper_dot = jnp.where(positive, mu_dot, k * mu_dot)
    lower_dot = jnp.where(positive, -k * mu_dot, -mu_dot)
    return upper, lower, upper_dot, lower_dot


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
    upper, lower, upper_dot, lower_dot = _bounds(mu, mu_dot, e0_sign, k)
    nonneg = e >= 0
    phi = jnp.where(nonneg, upper, lower)
    phi_dot = jnp.where(nonneg, upper_dot, lower_dot)
    F = e / phi
    s1 = F / (1.0 - F)
    g = (1.0 - F) ** 2 * phi
    return ErrorTransform(F=F, s1=s1, phi=phi, phi_dot=phi_dot, g=g, mu=mu)
