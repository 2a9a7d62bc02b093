"""Gaussian radial basis functions of the RBF neural networks (Section 2.2).

    S_q(Z) = exp(-||Z - mu_q||^2 / sigma^2),   q = 1..p

Centres are given either as a (p,) array of scalars c_q, meaning mu_q = c_q (1, ..., 1) in
whatever input dimension Z has (the paper's choice), or as a (p, dim) array of full centres.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["rbf_basis"]


def rbf_basis(Z, centres, width):
    """Vector S(Z) in R^p for an input Z of any dimension (Section 2.2)."""
    Z = jnp.atleast_1d(Z)
    if centres.ndim == 1:
        diff = Z[None, :] - centres[:, None]
    else:
        if centres.shape[1] != Z.shape[0]:
            raise ValueError(
                f"rbf centres have dimension {centres.shape[1]} but the input has {Z.shape[0]}; "
                "give scalar centres (shape (p,)) or centres matching the input dimension"
            )
        diff = Z[None, :] - centres
    return jnp.exp(-jnp.sum(diff**2, axis=-1) / width**2)
