"""Backlash-like hysteresis (2) against its closed-form solution (3) on monotone input segments."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

from ctrljax import backlash_closed_form, backlash_rate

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
