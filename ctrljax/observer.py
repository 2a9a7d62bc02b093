"""NN state observer, eq. (7), with its Hurwitz and Lyapunov data.

    dx_hat_j/dt = x_hat_{j+1} + l_j (y - x_hat_1) + W_j^T S(X_hat)          j < n
    dx_hat_n/dt = l_n (y - x_hat_1) + c_hat v + W_n^T S(X_hat)                     (7)

A = companion matrix with first column -l and ones on the superdiagonal must be Hurwitz;
P solves A^T P + P A = -Q (used by the printed c_hat law (59) through ||P||^2).
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from .padding import select

__all__ = ["observer_matrix", "is_hurwitz", "lyapunov_P", "observer_rhs"]


def observer_matrix(l):
    """A_m of eq. (7): first column -l, ones on the superdiagonal."""
    l = jnp.asarray(l)
    n = l.shape[0]
    return jnp.eye(n, k=1).at[:, 0].add(-l)


def is_hurwitz(l) -> tuple[bool, np.ndarray]:
    """(Hurwitz?, eigenvalues) of the observer matrix for gains l (numpy, for validation)."""
    l = np.asarray(l, dtype=float)
    A = np.eye(l.shape[0], k=1)
    A[:, 0] -= l  # the observer matrix of (7), in numpy (validation runs eagerly, per call)
    eig = np.linalg.eigvals(A)
    return bool(np.all(eig.real < 0)), eig


def lyapunov_P(l, Q_scale=1.0):
    """P solving A^T P + P A = -Q_scale I (Kronecker form, differentiable in l)."""
    A = observer_matrix(l)
    n = A.shape[0]
    eye = jnp.eye(n)
    K = jnp.kron(eye, A.T) + jnp.kron(A.T, eye)
    vecP = jnp.linalg.solve(K, -(Q_scale * eye).reshape(-1))
    P = vecP.reshape(n, n)
    return 0.5 * (P + P.T)


def observer_rhs(x_hat, y, c_hat_v, nn_terms, l, exists=None, last=None):
    """Right-hand side of (7); nn_terms[j] = W_j^T S(X_hat).

    One subsystem (``x_hat`` of shape (n,)), or all at once on padded (N, n_max) arrays with the
    boolean masks ``exists`` (step j of subsystem m exists) and ``last`` (j = n_m - 1); padded
    entries of ``x_hat`` must be zero and stay zero."""
    x_hat = jnp.asarray(x_hat)
    if last is None:
        last = jnp.arange(x_hat.shape[-1]) == x_hat.shape[-1] - 1
    x_tilde_1 = jnp.asarray(y) - x_hat[..., 0]
    shifted = jnp.concatenate([x_hat[..., 1:], jnp.zeros_like(x_hat[..., :1])], axis=-1)
    rhs = shifted + l * x_tilde_1[..., None] + nn_terms + select(last, jnp.asarray(c_hat_v)[..., None], 0.0)
    return rhs if exists is None else select(exists, rhs, 0.0)
