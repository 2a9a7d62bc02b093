"""Nonlinear gain function of the backstepping design, eqs. (19)-(21).

    C(i)    = i                                               |i| <= m_bar
            = [log_o(1 - ln(o) m_bar + ln(o) |i|) + m_bar] sign(i)   |i| > m_bar      (19)
    C_d(i)  = dC/di = 1  (|i| <= m_bar),  1 / (1 - ln(o) m_bar + ln(o)|i|)  (|i| > m_bar)   (20)
    C_f(i)  = C_d(i) i + C(i)        (Property 2: d/dt[C(i) i] = C_f(i) di/dt)
    C_h+(i) = C_f(i)/i  (i != 0),  2  (i = 0)                                      (21)

The printed (20) states the outer branch for |i| < m_bar and (21) divides C_d by i;
both are errata (E3 in docs/errata). Every branch is written with ``jnp.where`` on
arguments that are finite in both branches, so forward- and reverse-mode derivatives
are finite at i = 0 and at |i| = m_bar.

The linear variant (C(i) = i, so C_f = 2 i, C_h+ = 2) is the LF-PPC / LF-DSC baseline.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["gain_C", "gain_C_d", "gain_C_f", "gain_C_h_plus", "gain_C_f_h", "GAIN_KINDS"]

GAIN_KINDS = ("nonlinear", "linear")


def _outer_excess(i, o, m_bar):
    """ln(o) (|i| - m_bar) with |i| clamped to >= m_bar, so 1 + excess is the argument of (19).

    Written as an excess over 1 so that log1p keeps full precision next to the joint point.
    """
    a = jnp.abs(i)
    a_safe = jnp.where(a > m_bar, a, m_bar)
    return jnp.log(o) * (a_safe - m_bar)


def gain_C(i, o, m_bar, kind: str = "nonlinear"):
    """C(i), eq. (19)."""
    if kind == "linear":
        return i
    outer = jnp.sign(i) * (jnp.log1p(_outer_excess(i, o, m_bar)) / jnp.log(o) + m_bar)
    return jnp.where(jnp.abs(i) <= m_bar, i, outer)


def gain_C_d(i, o, m_bar, kind: str = "nonlinear"):
    """C_d(i) = dC/di, eq. (20) with the branch condition corrected (E3)."""
    if kind == "linear":
        return jnp.ones_like(i)
    return jnp.where(jnp.abs(i) <= m_bar, 1.0, 1.0 / (1.0 + _outer_excess(i, o, m_bar)))


def gain_C_f(i, o, m_bar, kind: str = "nonlinear"):
    """C_f(i) = C_d(i) i + C(i) (Property 2)."""
    return gain_C_d(i, o, m_bar, kind) * i + gain_C(i, o, m_bar, kind)


def gain_C_h_plus(i, o, m_bar, kind: str = "nonlinear"):
    """C_h+(i) = C_f(i)/i for i != 0 and 2 at i = 0, eq. (21) (Property 3).

    Inside |i| <= m_bar, C_f(i) = 2 i exactly, so C_h+ = 2 there; outside, i != 0.
    """
    return gain_C_f_h(i, o, m_bar, kind)[1]


def gain_C_f_h(i, o, m_bar, kind: str = "nonlinear"):
    """(C_f(i), C_h+(i)) sharing one evaluation of C_f, (19)-(21). C_h+ divides by i only outside
    |i| <= m_bar (inside it is 2), so the unused branch of the ``where`` never divides by zero."""
    if kind == "linear":
        return 2.0 * i, 2.0 * jnp.ones_like(i)
    inside = jnp.abs(i) <= m_bar
    Cf = gain_C_f(i, o, m_bar, kind)
    return Cf, jnp.where(inside, 2.0, Cf / jnp.where(inside, 1.0, i))
