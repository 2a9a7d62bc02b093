"""Backlash-like hysteresis (2) against its closed-form solution (3) on monotone input segments."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctrljax import backlash_closed_form, backlash_from_memory, backlash_rate, backlash_reversal_slope

RHO, C, D = 1.0, 5.0, 0.5
RTOL, ATOL = 1e-10, 1e-12


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_ode_matches_closed_form(direction):
    # v(t) = v0 + direction * (t + 0.5 t^2) is monotone; integrate du/dt = (2) and compare to (3)
    v0, u0 = 0.3, -0.2
    v = lambda t: v0 + direction * (t + 0.5 * t**2)
    v_dot = lambda t: direction * (1 + t)
    term = diffrax.ODETerm(lambda t, u, _: backlash_rate(v(t), v_dot(t), u, RHO, C, D))
    ts = jnp.linspace(0, 3, 31)
    sol = diffrax.diffeqsolve(
        term, diffrax.Dopri8(), 0.0, 3.0, 1e-3, jnp.asarray(u0), saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=RTOL, atol=ATOL),
    )
    exact = backlash_closed_form(v(ts), v0, u0, RHO, C, D, direction)
    # global error of an adaptive solver is a modest multiple of the local tolerance
    np.testing.assert_allclose(sol.ys, exact, rtol=1e3 * RTOL, atol=1e3 * ATOL * float(jnp.max(jnp.abs(exact))))


def test_closed_form_bound():
    # (3): u = c v + h(v) with h bounded; on a long monotone segment h -> (D - c)/rho (sign s)
    v = jnp.linspace(0, 50, 11)
    u = backlash_closed_form(v, 0.0, 0.0, RHO, C, D, 1.0)
    np.testing.assert_allclose(u[-1] - C * v[-1], (D - C) / RHO, rtol=1e-12)


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_memory_form_equals_closed_form_on_a_monotone_segment(direction):
    # backlash_from_memory infers the direction from sign(v - v_mem); on a monotone segment it is (3)
    v0, u0 = 0.3, -0.2
    v = v0 + direction * jnp.linspace(0.0, 4.0, 41)
    np.testing.assert_allclose(
        backlash_from_memory(v, v0, u0, RHO, C, D), backlash_closed_form(v, v0, u0, RHO, C, D, direction), rtol=1e-13, atol=1e-13
    )
    # at the memory point it returns the memory value (to the rounding of c v0 + (u0 - c v0)),
    # and it is continuous on either side
    assert abs(float(backlash_from_memory(jnp.asarray(v0), v0, u0, RHO, C, D)) - u0) <= 4 * np.finfo(float).eps * (abs(u0) + C * v0)
    eps = 1e-9
    for s in (1.0, -1.0):
        assert abs(float(backlash_from_memory(jnp.asarray(v0 + s * eps), v0, u0, RHO, C, D)) - u0) < 10 * eps


def test_memory_refreshed_along_a_reversing_path_converges_to_the_rate_form():
    # v(t) = sin(3t) + 0.3 sin(11t) turns back several times on [0, 3]. Refreshing the memory point
    # (v_mem, u_mem) every h along the path (what MemoryRefresh does after each solver step) is exact
    # between turning points, so its error is set by the steps that contain a turning point: it must
    # fall at least linearly with h, towards the rate form (2) integrated at tight tolerance.
    v = lambda t: jnp.sin(3 * t) + 0.3 * jnp.sin(11 * t)
    v_dot = lambda t: 3 * jnp.cos(3 * t) + 3.3 * jnp.cos(11 * t)
    t_end = 3.0
    term = diffrax.ODETerm(lambda t, u, _: backlash_rate(v(t), v_dot(t), u, RHO, C, D))
    # the rate form has kinks where v_dot = 0: a tight tolerance resolves them
    ref = diffrax.diffeqsolve(term, diffrax.Dopri8(), 0.0, t_end, 1e-4, jnp.asarray(0.0),
                              stepsize_controller=diffrax.PIDController(rtol=1e-12, atol=1e-14), max_steps=200_000).ys[-1]
    def refresh(memory, t):   # move the memory point to (v(t), H(v(t); memory))
        u_mem, v_mem = memory
        vt = v(t)
        return (backlash_from_memory(vt, v_mem, u_mem, RHO, C, D), vt), None

    along = jax.jit(lambda ts: jax.lax.scan(refresh, (jnp.asarray(0.0), v(ts[0])), ts[1:])[0][0])
    errors = [abs(float(along(jnp.linspace(0.0, t_end, n + 1))) - float(ref)) for n in (300, 3000, 30000)]
    assert errors[1] < errors[0] / 5 and errors[2] < errors[1] / 5, errors
    assert errors[2] < 1e-4, errors


@pytest.mark.parametrize("direction", [1.0, -1.0])
@pytest.mark.parametrize("h0", [-4.5, -1.0, 0.0, 0.3, 4.5])
def test_slope_after_a_reversal_is_the_derivative_of_both_forms(direction, h0):
    # from (v0, u0 = c v0 + h0) into `direction`: the closed form (3) leaves with slope d u/d v at v0,
    # the rate form (2) with (du/dt)/(dv/dt); both must equal D - rho s h0 (exact algebra: rounding only)
    v0 = 0.37
    u0 = C * v0 + h0
    slope = backlash_reversal_slope(v0, u0, direction, RHO, C, D)
    _, d_closed = jax.jvp(lambda v: backlash_closed_form(v, v0, u0, RHO, C, D, direction), (v0,), (1.0,))
    v_dot = direction * 2.5
    np.testing.assert_allclose(float(d_closed), float(slope), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(float(backlash_rate(v0, v_dot, u0, RHO, C, D) / v_dot), float(slope), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(float(slope), D - RHO * direction * h0, rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize("D_", [0.5, 2.0, 2.5, 3.0])
def test_slope_after_a_reversal_is_negative_somewhere_in_the_band_iff_D_below_c_half(D_):
    # on the band |h| <= (c - D)/rho that (3) keeps, the slope after a turn spans [2D - c, c]; its
    # minimum is at the band's edge turned back against the branch it came along
    h = np.linspace(-(C - D_) / RHO, (C - D_) / RHO, 2001)
    slopes = np.concatenate([np.asarray(backlash_reversal_slope(0.0, h, s, RHO, C, D_)) for s in (1.0, -1.0)])
    np.testing.assert_allclose([slopes.min(), slopes.max()], [2 * D_ - C, C], rtol=1e-12)
    assert (slopes.min() < 0) == (D_ < C / 2)
