"""Nonlinear gain function (19)-(21): Properties 1-3, smoothness, autodiff safety."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctrljax import gain_C, gain_C_d, gain_C_f, gain_C_h_plus

O, MBAR = 10.0, 0.005
GRID = np.unique(np.concatenate([np.linspace(-2, 2, 4001), [0.0, MBAR, -MBAR]]))


def test_continuous_and_C1_at_joint():
    h = 1e-9
    for side in (MBAR, -MBAR):
        lo, hi = side - h, side + h
        left, right = gain_C(lo, O, MBAR), gain_C(hi, O, MBAR)
        # C is Lipschitz with constant 1 (C_d <= 1): a jump larger than |hi - lo| is a discontinuity
        assert abs(float(right - left)) <= abs(hi - lo) * (1 + 1e-9)
        dl, dr = gain_C_d(side - h, O, MBAR), gain_C_d(side + h, O, MBAR)
        # C_d has slope at most ln(o) just outside, so it changes by <= ln(o) h across the joint
        assert abs(float(dr - dl)) <= np.log(O) * h * 1.01


def test_C_d_is_the_derivative_of_C():
    auto = jax.vmap(jax.grad(lambda i: gain_C(i, O, MBAR)))(jnp.asarray(GRID))
    np.testing.assert_allclose(auto, gain_C_d(jnp.asarray(GRID), O, MBAR), rtol=1e-12, atol=1e-12)


def test_property1_monotone_C_and_property2_monotone_C_f():
    i = jnp.asarray(np.sort(GRID))
    assert np.all(np.diff(np.asarray(gain_C(i, O, MBAR))) > 0)
    assert np.all(np.diff(np.asarray(gain_C_f(i, O, MBAR))) > 0)
    # Property 2: C_f(i) i >= C(i) i >= 0
    Cf_i = np.asarray(gain_C_f(i, O, MBAR) * i)
    C_i = np.asarray(gain_C(i, O, MBAR) * i)
    assert np.all(Cf_i >= C_i - 1e-15) and np.all(C_i >= 0)


def test_property3_C_h_plus():
    i = jnp.asarray(GRID[GRID != 0])
    ch = gain_C_h_plus(i, O, MBAR)
    assert np.all(np.asarray(ch) > 0)
    np.testing.assert_allclose(gain_C_f(i, O, MBAR) / ch, i, rtol=1e-13, atol=1e-16)
    assert float(gain_C_h_plus(0.0, O, MBAR)) == 2.0


@pytest.mark.parametrize("fn", [gain_C, gain_C_d, gain_C_f, gain_C_h_plus])
def test_finite_gradients_at_zero_and_joint(fn):
    for point in (0.0, MBAR, -MBAR, 1.0):
        g = jax.grad(lambda i: fn(i, O, MBAR))(point)
        assert np.isfinite(float(g)), (fn.__name__, point)
        for arg in (1, 2):  # gradients w.r.t. o and m_bar too (they are tunable)
            args = [point, O, MBAR]
            ga = jax.grad(lambda a: fn(*(args[:arg] + [a] + args[arg + 1 :])))(args[arg])
            assert np.isfinite(float(ga))


def test_linear_variant():
    i = jnp.asarray(GRID)
    np.testing.assert_array_equal(gain_C(i, O, MBAR, "linear"), i)
    np.testing.assert_array_equal(gain_C_f(i, O, MBAR, "linear"), 2 * i)
    np.testing.assert_array_equal(gain_C_h_plus(i, O, MBAR, "linear"), 2.0)


def test_outer_branch_formula():
    i = 0.7
    expected = np.log(1 - np.log(O) * MBAR + np.log(O) * i) / np.log(O) + MBAR
    np.testing.assert_allclose(float(gain_C(i, O, MBAR)), expected, rtol=1e-14)
    np.testing.assert_allclose(float(gain_C(-i, O, MBAR)), -expected, rtol=1e-14)


# ----------------------------------------------------------------- the smooth joint (gain_joint = "smooth")
W = MBAR  # the default joint_width


def test_smooth_joint_C_d_is_the_derivative_of_C_and_C1():
    auto = jax.vmap(jax.grad(lambda i: gain_C(i, O, MBAR, "smooth", W)))(jnp.asarray(GRID))
    np.testing.assert_allclose(auto, gain_C_d(jnp.asarray(GRID), O, MBAR, "smooth", W), rtol=1e-12, atol=1e-12)
    # C_d is C^1: its slope is continuous at both ends of the ramp [m_bar, m_bar + w] (the printed
    # C_d's slope jumps from 0 to -ln(o) at m_bar)
    slope = jax.grad(lambda i: gain_C_d(i, O, MBAR, "smooth", W))
    h = 1e-9
    for point in (MBAR, MBAR + W, -MBAR, -MBAR - W):
        assert abs(float(slope(point + h) - slope(point - h))) <= 1e-6
    printed = jax.grad(lambda i: gain_C_d(i, O, MBAR))
    assert abs(float(printed(MBAR + h) - printed(MBAR - h))) == pytest.approx(np.log(O), rel=1e-6)


def test_smooth_joint_keeps_properties_and_tends_to_19():
    i = jnp.asarray(GRID)
    C, Cf = gain_C(i, O, MBAR, "smooth", W), gain_C_f(i, O, MBAR, "smooth", W)
    assert np.all(np.diff(np.asarray(C)) > 0) and np.all(np.diff(np.asarray(Cf)) > 0)   # Properties 1, 2
    np.testing.assert_allclose(gain_C_h_plus(i, O, MBAR, "smooth", W)[np.abs(GRID) <= MBAR], 2.0)
    printed = gain_C(i, O, MBAR)
    errs = [float(jnp.max(jnp.abs(gain_C(i, O, MBAR, "smooth", w) - printed))) for w in (W, W / 10, W / 100)]
    rel = jnp.abs(C - printed) / jnp.maximum(jnp.abs(printed), 1e-300)
    assert float(jnp.max(rel)) < 5e-3                   # the bound the docstring states for w = m_bar
    # first order in w: the ramp replaces |i| - m_bar by x - w/2 beyond it, an O(w) shift
    assert errs[1] < errs[0] / 5 and errs[2] < errs[1] / 5
