"""Prescribed performance (15)-(18): bounds for both signs of e(0) and the transformation."""

import jax
import jax.numpy as jnp
import numpy as np

from ctrljax import error_transform, funnel_bounds, performance_mu

MU0, MUI, A = 0.5, 0.015, 2.0


def test_mu_and_its_derivative():
    t = jnp.linspace(0, 10, 101)
    mu, mu_dot = performance_mu(t, MU0, MUI, A)
    np.testing.assert_allclose(mu[0], MU0, rtol=1e-15)
    np.testing.assert_allclose(mu[-1], MUI + (MU0 - MUI) * np.exp(-20), rtol=1e-14)
    auto = jax.vmap(jax.grad(lambda tt: performance_mu(tt, MU0, MUI, A)[0]))(t)
    np.testing.assert_allclose(mu_dot, auto, rtol=1e-13)


def test_bounds_both_signs():
    t = jnp.linspace(0, 5, 51)
    k = 0.6
    mu, _ = performance_mu(t, MU0, MUI, A)
    up, lo, _, _ = funnel_bounds(t, 1.0, MU0, MUI, A, k)   # e(0) >= 0: -k mu < e < mu  (16)
    np.testing.assert_allclose(up, mu)
    np.testing.assert_allclose(lo, -k * mu)
    up, lo, _, _ = funnel_bounds(t, -1.0, MU0, MUI, A, k)  # e(0) < 0: -mu < e < k mu  (17)
    np.testing.assert_allclose(up, k * mu)
    np.testing.assert_allclose(lo, -mu)


def test_transformation_and_its_derivative():
    # along e(t) inside the funnel, ds_1/dt must equal (de/dt - F dphi/dt)/g, the identity (22) uses
    k = 0.8
    e_of_t = lambda t: 0.7 * k * performance_mu(t, MU0, MUI, A)[0] * jnp.cos(3 * t)  # inside the funnel
    for t in np.linspace(0.0, 2.0, 21):
        t = jnp.asarray(t)
        tr = error_transform(e_of_t(t), t, 1.0, MU0, MUI, A, k)
        assert 0 <= float(tr.F) < 1
        np.testing.assert_allclose(tr.s1, tr.F / (1 - tr.F), rtol=1e-14)
        s1_dot = jax.grad(lambda tt: error_transform(e_of_t(tt), tt, 1.0, MU0, MUI, A, k).s1)(t)
        e_dot = jax.grad(e_of_t)(t)
        np.testing.assert_allclose(s1_dot, (e_dot - tr.F * tr.phi_dot) / tr.g, rtol=1e-10, atol=1e-12)


def test_phi_carries_sign_of_e():
    for e in (0.1, -0.1):
        tr = error_transform(jnp.asarray(e), 0.0, 1.0, MU0, MUI, A, 0.5)
        assert np.sign(float(tr.phi)) == np.sign(e)
        assert np.sign(float(tr.g)) == np.sign(e)
