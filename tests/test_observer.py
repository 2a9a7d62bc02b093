"""Observer (7): Hurwitz check, Lyapunov P, and error decay on a plant with a known answer."""

import diffrax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from ctrljax import is_hurwitz, lyapunov_P, observer_matrix
from ctrljax.observer import observer_rhs


def test_hurwitz_and_lyapunov():
    l = jnp.asarray([6.0, 11.0, 6.0])  # s^3 + 6 s^2 + 11 s + 6 = (s+1)(s+2)(s+3)
    ok, eig = is_hurwitz(l)
    assert ok
    np.testing.assert_allclose(np.sort(eig.real), [-3, -2, -1], rtol=1e-10)
    assert not is_hurwitz(jnp.asarray([-1.0, 2.0]))[0]
    A = np.asarray(observer_matrix(l))
    P = np.asarray(lyapunov_P(l, 2.0))
    np.testing.assert_allclose(A.T @ P + P @ A, -2.0 * np.eye(3), atol=1e-10)
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_observer_error_decays_as_expm():
    # known plant x' = [x2, x3, c v(t)], W = 0, c_hat = c: the error obeys x_tilde' = A x_tilde exactly
    l = jnp.asarray([6.0, 11.0, 6.0])
    c = 2.0
    v = lambda t: jnp.sin(3 * t)

    def f(t, y, _):
        x, xh = y[:3], y[3:]
        dx = jnp.asarray([x[1], x[2], c * v(t)])
        dxh = observer_rhs(xh, x[0], c * v(t), jnp.zeros(3), l)
        return jnp.concatenate([dx, dxh])

    y0 = jnp.asarray([0.5, -0.2, 0.1, 0.0, 0.0, 0.0])
    T = 4.0
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(f), diffrax.Dopri8(), 0.0, T, 1e-3, y0,
        stepsize_controller=diffrax.PIDController(rtol=1e-11, atol=1e-13),
    )
    x_tilde = np.asarray(sol.ys[0, :3] - sol.ys[0, 3:])
    expected = scipy.linalg.expm(np.asarray(observer_matrix(l)) * T) @ np.asarray(y0[:3])
    np.testing.assert_allclose(x_tilde, expected, atol=1e-8)
    assert np.linalg.norm(x_tilde) < 0.1 * np.linalg.norm(np.asarray(y0[:3]))
