"""Backlash-like hysteresis (Duhem form, Su et al. 2000), eqs. (2)-(3).

    du/dt = rho |dv/dt| (c v - u) + D dv/dt,     rho > 0, c > D                 (2)

On a segment where v is monotone (sign of dv/dt constant, s = +-1) eq. (2) has the
closed-form solution (3):

    u(v) = c v + d(v),
    d(v) = (u0 - c v0) exp(-rho s (v - v0)) + (D - c)/(rho s) (1 - exp(-rho s (v - v0)))

The controller never reads u, so dv/dt is the exact derivative of the control law along
the closed-loop vector field (computed by forward-mode AD in ``closed_loop``).

Slope after a reversal. Dividing (2) by dv/dt, du/dv = D - rho s h with h = u - c v and
s = sign(dv/dt): where v turns back at (v, u), u first moves with slope D - rho s h. Along a
monotone segment h tends to -s (c - D)/rho, so |h| <= (c - D)/rho (from any start inside that
band), and the slope just after a reversal lies in [2D - c, c]. For D < c/2 it is negative once
|h| > D/rho: u then first moves against v, and a high-gain loop sees its input gain change sign
(README, "Where each burst starts": the bursts of chattering start at such reversals). Example 1 prints
rho = 1, c = 5, D = 0.5: slopes down to -4.
"""

from __future__ import annotations

import jax.numpy as jnp

from .padding import select

__all__ = ["backlash_rate", "backlash_closed_form", "backlash_from_memory", "backlash_reversal_slope"]


def backlash_rate(v, v_dot, u, rho, c, D):
    """du/dt of eq. (2)."""
    return rho * jnp.abs(v_dot) * (c * v - u) + D * v_dot


def backlash_closed_form(v, v0, u0, rho, c, D, direction):
    """u(v) of eq. (3) on a monotone segment starting at (v0, u0); direction = sign(dv/dt)."""
    return _closed_form(v, v0, u0, rho, c, D, jnp.sign(direction))


def _closed_form(v, v0, u0, rho, c, D, s):
    """(3) for s = sign(dv/dt), exactly +1 or -1."""
    rho_s = rho * s
    x = -rho_s * (v - v0)
    return c * v + (u0 - c * v0) * jnp.exp(x) - (D - c) / rho_s * jnp.expm1(x)


def backlash_from_memory(v, v_mem, u_mem, rho, c, D):
    """u at input v, from the memory point (v_mem, u_mem), by the closed form (3).

    Exact for any input path that is monotone between v_mem and v (the direction of travel is
    sign(v - v_mem)); continuous in v with a kink at v = v_mem, where it returns u_mem.
    The closed loop refreshes (v_mem, u_mem) after every accepted solver step, so a path that
    turns back is followed segment by segment; this replaces the rate |dv/dt| of (2) by
    differences of v, which the control law gives directly.
    """
    return _closed_form(v, v_mem, u_mem, rho, c, D, select(v >= v_mem, 1.0, -1.0))


def backlash_reversal_slope(v, u, direction, rho, c, D):
    """du/dv just after v turns back at (v, u) into ``direction`` (sign of dv/dt after the turn), from (2):
    D - rho s (u - c v). Negative (u moves against v) when rho s (u - c v) > D (module docstring)."""
    return D - rho * jnp.sign(direction) * (u - c * v)
