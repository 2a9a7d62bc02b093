"""The swapping and least-squares c_hat laws on their own error equation (docs/c_hat.md).

The observer error of one second-order subsystem obeys x_tilde' = A x_tilde + e_n (u - c_hat v) with
u = c v + d (d: a constant offset, the slow part of h(v) and of the approximation errors). Started at
its steady state for d, the swapping identity is exact, z = l_n (x_tilde_1 + zeta_1) = c phi + d, so
each law has a closed-form solution to check against:
- normalised gradient (swapping, d = 0): c~' = -gamma phi^2/(1 + phi^2) c~, so
  c~(T) = c~(0) exp(-gamma int phi^2/(1 + phi^2) dt);
- least squares in theta = (c, d): P^-1(T) = P0^-1 + int reg reg^T/m^2 dt and theta~(T) = P(T) P0^-1 theta~(0).
The hf-energy law identifies nothing; its invariants (docs/c_hat.md) are checked on the law itself.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctrljax.closed_loop import State
from ctrljax.controller import ControlTerms, c_hat_rate
from ctrljax.params import Options

L = jnp.array([[25.0, 25.0]])
A = jnp.array([[-25.0, 1.0], [-25.0, 0.0]])
E_N = jnp.array([0.0, 1.0])
C_TRUE, C0 = 5.0, 2.0
RTOL, ATOL = 1e-11, 1e-13


def _v(t):
    return jnp.sin(t) + 0.5 * jnp.sin(3.1 * t)


def _params(gamma_c, gamma_d):
    one = jnp.ones((1,))
    return dict(l=L, c_hat_min=0.01 * one, c_hat_max=20.0 * one, c_hat0=C0 * one, sigma_c=0.0 * one,
                gamma_c=gamma_c * one, gamma_d=gamma_d * one)


def _run(law, d, gamma_c, gamma_d, t1=20.0):
    params, options = _params(gamma_c, gamma_d), Options(c_hat_law=law)
    x_tilde_ss = -jnp.linalg.solve(A, E_N * d)  # steady state of the offset's response
    P0 = jnp.diag(jnp.array([gamma_c, gamma_d]))[None]
    zeros = jnp.zeros((1, 2))

    def state(x_tilde, xi, zeta, c_hat, d_hat, P):
        return State(x=x_tilde[None], z=jnp.zeros((0,)), x_hat=zeros, W=jnp.zeros((1, 2, 1)), c_filter=zeros,
                     c_hat=c_hat, xi=xi[None], zeta=zeta[None], d_hat=d_hat, c_hat_P=P, v_lp=jnp.zeros((1,)),
                     hf_energy=jnp.zeros((1,)), c_hat_floor=jnp.zeros((1,)), u=jnp.zeros((1,)), v_mem=jnp.zeros((1,)),
                     cost=jnp.zeros((1, 4)))

    def field(t, y, _):
        x_tilde, xi, zeta, c_hat, d_hat, P, integral = y
        v = _v(t)
        s = state(x_tilde, xi, zeta, c_hat, d_hat, P)
        terms = ControlTerms(v=v[None], e=None, F=None, s=None, alpha=None, c_filter_dot=None, W_dot=None, bracket=None)
        dc, dd, dP = c_hat_rate(s, params, terms, (2,), options)
        phi = L[0, 1] * xi[0]
        u = C_TRUE * v + d
        return (A @ x_tilde + E_N * (u - c_hat[0] * v), A @ xi + E_N * v, A @ zeta + E_N * c_hat[0] * v,
                dc, dd, dP, phi**2 / (1 + phi**2))

    y0 = (x_tilde_ss, jnp.zeros(2), jnp.zeros(2), jnp.array([C0]), jnp.zeros((1,)), P0, jnp.asarray(0.0))
    ts = jnp.linspace(0.0, t1, 401)
    sol = diffrax.diffeqsolve(diffrax.ODETerm(field), diffrax.Dopri8(), 0.0, t1, 1e-3, y0,
                              saveat=diffrax.SaveAt(ts=ts), stepsize_controller=diffrax.PIDController(rtol=RTOL, atol=ATOL),
                              max_steps=100000)
    return sol.ys




def test_swapping_law_matches_its_closed_form():
    gamma = 5.0
    ys = _run("swapping", 0.0, gamma, 1.0)
    c_hat, integral = np.asarray(ys[3][:, 0]), np.asarray(ys[6])
    expected = C_TRUE - (C_TRUE - C0) * np.exp(-gamma * integral)
    assert abs(c_hat[-1] - C_TRUE) < 1e-2 * (C_TRUE - C0)  # it has converged, so the check below is not vacuous
    np.testing.assert_allclose(c_hat, expected, rtol=0, atol=1e3 * RTOL * C_TRUE)


@pytest.mark.parametrize("d", [0.0, 0.3])
def test_least_squares_law_matches_its_closed_form(d):
    gamma_c, gamma_d = 100.0, 100.0
    ys = _run("least-squares", d, gamma_c, gamma_d)
    xi, c_hat, d_hat, P = (np.asarray(a) for a in (ys[1], ys[3][:, 0], ys[4][:, 0], ys[5][:, 0]))
    assert np.all((c_hat > 0.01) & (c_hat < 20.0))  # projection inactive: the closed form applies
    P0_inv = np.diag([1 / gamma_c, 1 / gamma_d])
    theta0 = np.array([C_TRUE - C0, d])
    # P from the information integral on the save grid (an independent route to P(t))
    phi = 25.0 * xi[:, 0]
    reg = np.stack([phi, np.ones_like(phi)], -1)
    w = np.einsum("ti,tj->tij", reg, reg) / (1 + np.sum(reg**2, -1))[:, None, None]
    t = np.linspace(0.0, 20.0, 401)
    info = P0_inv + np.concatenate([np.zeros((1, 2, 2)), np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None, None], 0)])
    np.testing.assert_allclose(P[-1], np.linalg.inv(info[-1]), rtol=1e-3)  # trapezoid on a 50 ms grid
    for k in (100, 200, 400):
        theta_tilde = P[k] @ P0_inv @ theta0
        np.testing.assert_allclose([C_TRUE - c_hat[k], d - d_hat[k]], theta_tilde, atol=1e3 * RTOL * C_TRUE)
    assert abs(c_hat[-1] - C_TRUE) < 0.05 * (C_TRUE - C0) and abs(d_hat[-1] - d) < 0.05 + 0.05 * d


def test_hf_energy_law_invariants():
    """c_hat never decreases, is still inside the dead zone E <= kappa_c, grows at most at the relative
    rate gamma_c (1 - kappa_c) (E < 1), and stops at c_hat_max: the three facts docs/c_hat.md's
    convergence argument uses."""
    rng = np.random.default_rng(1)
    n = 4000
    gamma, kappa, hi = 30.0, 0.3, 20.0
    params = dict(gamma_c=gamma * jnp.ones(n), kappa_c=kappa * jnp.ones(n), c_hat_min=0.01 * jnp.ones(n),
                  c_hat_max=hi * jnp.ones(n))
    E = jnp.asarray(rng.uniform(0.0, 1.0, n))
    c_hat = jnp.asarray(np.where(rng.random(n) < 0.1, hi, rng.uniform(0.01, hi, n)))
    zeros = jnp.zeros(n)
    y = State(x=jnp.zeros((n, 1)), z=jnp.zeros((0,)), x_hat=jnp.zeros((n, 1)), W=jnp.zeros((n, 1, 1)),
              c_filter=jnp.zeros((n, 1)), c_hat=c_hat, xi=jnp.zeros((n, 1)), zeta=jnp.zeros((n, 1)), d_hat=zeros,
              c_hat_P=jnp.zeros((n, 2, 2)), v_lp=zeros, hf_energy=E, c_hat_floor=zeros, u=zeros, v_mem=zeros,
              cost=jnp.zeros((n, 4)))
    terms = ControlTerms(v=jnp.asarray(rng.normal(0, 10, n)), e=None, F=None, s=None, alpha=None, c_filter_dot=None,
                         W_dot=None, bracket=None)
    rate = np.asarray(c_hat_rate(y, params, terms, (1,) * n, Options(c_hat_law="hf-energy"))[0])
    E, c_hat = np.asarray(E), np.asarray(c_hat)
    assert np.all(rate >= 0)
    assert np.all(rate[E <= kappa] == 0) and np.all(rate[(E > kappa) & (c_hat < hi)] > 0)
    assert np.all(rate <= gamma * (1 - kappa) * c_hat * (1 + 1e-15))
    assert np.all(rate[c_hat >= hi] == 0)


def test_funnel_balance_law_invariants():
    """The funnel-balance law (docs/c_hat.md section 3): while v chatters (E >= kappa_c) only the
    hf-energy term acts, so c_hat does not fall; while v is smooth (E = 0) c_hat rises exactly when the
    funnel use |F| = |e|/mu is below eps_e and falls when it is above, at relative rates within
    [-gamma_e, gamma_e]; the projection keeps c_hat in [c_hat_min, c_hat_max]."""
    rng = np.random.default_rng(2)
    n = 4000
    gamma_c, kappa, gamma_e, eps, lo, hi = 100.0, 0.3, 1.0, 0.005, 0.01, 20.0
    params = dict(gamma_c=gamma_c * jnp.ones(n), kappa_c=kappa * jnp.ones(n), gamma_e=gamma_e * jnp.ones(n),
                  eps_e=eps * jnp.ones(n), c_hat_min=lo * jnp.ones(n), c_hat_max=hi * jnp.ones(n))
    E = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(0.0, 1.0, n))
    F = eps * 10.0 ** rng.uniform(-2, 2, n) * rng.choice([-1.0, 1.0], n)
    F[:10] = eps                                             # on the target: no drift
    c_hat = np.where(rng.random(n) < 0.1, rng.choice([lo, hi], n), rng.uniform(lo, hi, n))
    zeros = jnp.zeros(n)
    y = State(x=jnp.zeros((n, 1)), z=jnp.zeros((0,)), x_hat=jnp.zeros((n, 1)), W=jnp.zeros((n, 1, 1)),
              c_filter=jnp.zeros((n, 1)), c_hat=jnp.asarray(c_hat), xi=jnp.zeros((n, 1)), zeta=jnp.zeros((n, 1)),
              d_hat=zeros, c_hat_P=jnp.zeros((n, 2, 2)), v_lp=zeros, hf_energy=jnp.asarray(E), c_hat_floor=zeros,
              u=zeros, v_mem=zeros, cost=jnp.zeros((n, 4)))
    terms = ControlTerms(v=zeros, e=None, F=None, s=None, alpha=None, c_filter_dot=None, W_dot=None, bracket=None)
    rate = np.asarray(c_hat_rate(y, params, terms, (1,) * n, Options(c_hat_law="funnel-balance"),
                                 funnel_use=jnp.asarray(F))[0])
    inside = (c_hat > lo) & (c_hat < hi)
    smooth = (E == 0) & inside
    chatter = E >= kappa
    assert np.all(rate[chatter] >= 0) and np.all(rate[chatter & (c_hat < hi)] > 0)
    np.testing.assert_array_equal(rate[:10][smooth[:10]], 0.0)
    assert np.all(rate[smooth & (np.abs(F) < eps)] > 0) and np.all(rate[smooth & (np.abs(F) > eps)] < 0)
    np.testing.assert_allclose(rate[smooth] / c_hat[smooth],
                               gamma_e * (eps**2 - F[smooth] ** 2) / (eps**2 + F[smooth] ** 2), rtol=1e-14, atol=1e-14)
    rel = rate / c_hat
    assert np.all(rel >= -gamma_e * (1 + 1e-15)) and np.all(rel <= (gamma_c * (1 - kappa) + gamma_e) * (1 + 1e-15))
    assert np.all(rate[c_hat >= hi] <= 0) and np.all(rate[c_hat <= lo] >= 0)


def test_funnel_floor_law_invariants():
    """The funnel-floor law: the floor c_f rises only while v chatters (E > kappa_c) and only towards
    c_hat, at gamma_f (E - kappa_c) (c_hat - c_f); c_hat's rate is the funnel-balance rate except that
    it does not fall at or below max(c_hat_min, c_f); with c_f = 0 the two laws are the same."""
    from ctrljax.controller import c_hat_floor_rate

    rng = np.random.default_rng(3)
    n = 4000
    gamma_c, gamma_f, kappa, gamma_e, eps, lo, hi = 300.0, 3000.0, 0.3, 1.0, 0.005, 0.01, 20.0
    params = dict(gamma_c=gamma_c * jnp.ones(n), gamma_f=gamma_f * jnp.ones(n), kappa_c=kappa * jnp.ones(n),
                  gamma_e=gamma_e * jnp.ones(n), eps_e=eps * jnp.ones(n), c_hat_min=lo * jnp.ones(n),
                  c_hat_max=hi * jnp.ones(n))
    E = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(0.0, 1.0, n))
    F = eps * 10.0 ** rng.uniform(-2, 2, n) * rng.choice([-1.0, 1.0], n)
    c_hat = rng.uniform(lo, hi, n)
    floor = np.where(rng.random(n) < 0.3, 0.0, c_hat * rng.uniform(0.5, 1.5, n))
    zeros = jnp.zeros(n)
    state = lambda f: State(x=jnp.zeros((n, 1)), z=jnp.zeros((0,)), x_hat=jnp.zeros((n, 1)), W=jnp.zeros((n, 1, 1)),
                            c_filter=jnp.zeros((n, 1)), c_hat=jnp.asarray(c_hat), xi=jnp.zeros((n, 1)),
                            zeta=jnp.zeros((n, 1)), d_hat=zeros, c_hat_P=jnp.zeros((n, 2, 2)), v_lp=zeros,
                            hf_energy=jnp.asarray(E), c_hat_floor=jnp.asarray(f), u=zeros, v_mem=zeros,
                            cost=jnp.zeros((n, 4)))
    terms = ControlTerms(v=zeros, e=None, F=None, s=None, alpha=None, c_filter_dot=None, W_dot=None, bracket=None)
    law = lambda name, f: np.asarray(c_hat_rate(state(f), params, terms, (1,) * n, Options(c_hat_law=name),
                                                funnel_use=jnp.asarray(F))[0])
    floor_rate = np.asarray(c_hat_floor_rate(state(floor), params, Options(c_hat_law="funnel-floor")))
    np.testing.assert_allclose(floor_rate, gamma_f * np.maximum(E - kappa, 0) * np.maximum(c_hat - floor, 0), rtol=1e-14)
    assert np.all(floor_rate[E <= kappa] == 0) and np.all(floor_rate[c_hat <= floor] == 0)
    assert np.all(floor_rate[(E > kappa) & (c_hat > floor)] > 0)
    np.testing.assert_array_equal(c_hat_floor_rate(state(floor), params, Options(c_hat_law="funnel-balance")), 0.0)
    with_floor, balance = law("funnel-floor", floor), law("funnel-balance", floor)
    np.testing.assert_array_equal(law("funnel-floor", np.zeros(n)), law("funnel-balance", np.zeros(n)))
    below = c_hat <= np.maximum(lo, floor)
    assert np.all(with_floor[below] >= 0)
    np.testing.assert_array_equal(with_floor[~below], balance[~below])
    np.testing.assert_array_equal(with_floor[below], np.maximum(balance[below], 0.0))
