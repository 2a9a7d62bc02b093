"""Nonlinear gain function of the backstepping design, eqs. (19)-(21).

    C(i)    = i                                               |i| <= m_bar
            = [log_o(1 - ln(o) m_bar + ln(o) |i|) + m_bar] sign(i)   |i| > m_bar      (19)
    C_d(i)  = dC/di = 1  (|i| <= m_bar),  1 / (1 - ln(o) m_bar + ln(o)|i|)  (|i| > m_bar)   (20)
    C_f(i)  = C_d(i) i + C(i)        (Property 2: d/dt[C(i) i] = C_f(i) di/dt)
    C_h+(i) = C_f(i)/i  (i != 0),  2  (i = 0)                                      (21)

The printed (20) states the outer branch for |i| < m_bar and (21) divides C_d by i;
both are errata (E3 in docs/errata). Every branch is written with ``select`` (``jnp.where``) on
arguments that are finite in both branches, so forward- and reverse-mode derivatives
are finite at i = 0 and at |i| = m_bar.

The linear variant (C(i) = i, so C_f = 2 i, C_h+ = 2) is the LF-PPC / LF-DSC baseline.

C_d of (20) is continuous at |i| = m_bar but its slope jumps there (0 inside, -ln(o) outside), so
C_f, the control law and dv/dt have a kink / a jump on that surface. The solution of the closed
loop then has a sensitivity that an AD derivative of the discretised solve does not see (the rate
form (2) reads dv/dt, whose jump moves with the parameters: ``benchmarks/gradient_validity.py``).
The ``smooth`` kind (option ``gain_joint = "smooth"``, a deviation from (19)-(20), not the default)
replaces the excess x = |i| - m_bar in C_d by a Huber ramp of width w (``joint_width``),

    r(x) = x^2 / (2 w)  (0 <= x <= w),   x - w/2  (x > w);     C_d = 1 / (1 + ln(o) r(x)),

so C_d is C^1, and C(i) = sign(i) (m_bar + int_0^x C_d) in closed form (arctan on the ramp, log
beyond it): C' = C_d exactly and Properties 1-3 hold. As w -> 0 it is (19)-(20), first order in w; at
o = 10, m_bar = w = 0.005 it differs from (19) by less than 0.5% of C(i) (2.3e-4 for |i| <= 10 m_bar,
tending to a constant 2.1e-3 for large |i|; tests/test_gain.py).
"""

from __future__ import annotations

import jax.numpy as jnp

from .padding import select

__all__ = ["gain_C", "gain_C_d", "gain_C_f", "gain_C_h_plus", "gain_C_f_h", "GAIN_KINDS"]

GAIN_KINDS = ("nonlinear", "smooth", "linear")


def _C_and_C_d(i, o, m_bar, kind, width):
    """(C(i), C_d(i), |i| <= m_bar) of (19)-(20), ``kind`` "nonlinear" or "smooth", sharing |i|, ln(o)
    and the excess over the joint between the two: every caller of C_f needs both.

    The outer branch's argument is written as an excess over 1, ln(o) (|i| - m_bar) with |i| clamped
    to >= m_bar, so that log1p keeps full precision next to the joint point; the smooth kind's
    excess x = |i| - m_bar (0 inside) enters through its Huber ramp r(x) (module docstring)."""
    shape = jnp.broadcast_shapes(jnp.shape(i), jnp.shape(m_bar), jnp.shape(o))
    a = jnp.broadcast_to(jnp.abs(i), shape)
    m_bar, ln_o = jnp.broadcast_to(m_bar, shape), jnp.broadcast_to(jnp.log(o), shape)  # once, not at every use
    inside = a <= m_bar
    if kind == "smooth":
        w = width
        x = select(inside, 0.0, a - m_bar)
        on = x <= w
        k = jnp.sqrt(ln_o / (2.0 * w))
        on_ramp = jnp.arctan(select(on, x, w) * k) / k                  # int_0^min(x,w) ds / (1 + a s^2/(2w))
        beyond = jnp.log1p(ln_o * (select(on, w, x) - w) / (1.0 + ln_o * w / 2.0)) / ln_o
        C = select(inside, i, jnp.sign(i) * (m_bar + on_ramp + beyond))   # beyond = 0 on the ramp
        return C, 1.0 / (1.0 + ln_o * select(on, x**2 / (2.0 * w), x - w / 2.0)), inside
    excess = ln_o * (select(inside, m_bar, a) - m_bar)
    C = select(inside, i, jnp.sign(i) * (jnp.log1p(excess) / ln_o + m_bar))
    one = jnp.ones(shape)
    return C, select(inside, one, one / (one + excess)), inside


def gain_C(i, o, m_bar, kind: str = "nonlinear", width=None):
    """C(i), eq. (19); ``kind="smooth"``: the C^1-C_d joint of width ``width`` (module docstring)."""
    if kind == "linear":
        return i
    return _C_and_C_d(i, o, m_bar, kind, width)[0]


def gain_C_d(i, o, m_bar, kind: str = "nonlinear", width=None):
    """C_d(i) = dC/di, eq. (20) with the branch condition corrected (E3)."""
    if kind == "linear":
        return jnp.ones_like(i)
    return _C_and_C_d(i, o, m_bar, kind, width)[1]


def gain_C_f(i, o, m_bar, kind: str = "nonlinear", width=None):
    """C_f(i) = C_d(i) i + C(i) (Property 2)."""
    return gain_C_f_h(i, o, m_bar, kind, width)[0]


def gain_C_h_plus(i, o, m_bar, kind: str = "nonlinear", width=None):
    """C_h+(i) = C_f(i)/i for i != 0 and 2 at i = 0, eq. (21) (Property 3).

    Inside |i| <= m_bar, C_f(i) = 2 i exactly, so C_h+ = 2 there; outside, i != 0.
    """
    return gain_C_f_h(i, o, m_bar, kind, width)[1]


def gain_C_f_h(i, o, m_bar, kind: str = "nonlinear", width=None):
    """(C_f(i), C_h+(i)) from one evaluation of C and C_d, (19)-(21). C_h+ divides by i only outside
    |i| <= m_bar (inside it is 2), so the unused branch of the ``where`` never divides by zero."""
    if kind == "linear":
        return 2.0 * i, 2.0 * jnp.ones_like(i)
    C, C_d, inside = _C_and_C_d(i, o, m_bar, kind, width)
    Cf = C_d * i + C
    return Cf, select(inside, 2.0, Cf / select(inside, C_d, i))  # C_d = 1 inside
