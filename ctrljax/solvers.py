"""Explicit Runge-Kutta steps with the stages unrolled (issue 12): ``UnrolledERK``.

diffrax's Runge-Kutta step runs its stages in a loop that keeps them in a (stages, n) buffer and
forms each stage's input as ``y0 + a_i . K``, one dot product against the whole buffer. On XLA:CPU,
with a vector field of this size (~50 states, a few thousand flops), that loop costs more than the
evaluations it contains (``benchmarks/step_overhead.py``). ``UnrolledERK`` takes the Butcher tableau
of a diffrax explicit solver and writes the step as straight-line code: each stage input is the sum
of its nonzero ``a_ij k_j`` terms with the coefficients as constants, the stages stay in registers,
and the step returns the same ``(y1, y_error, dense_info)`` as the wrapped solver, so diffrax's
step-size controller, dense output (``interpolation_cls`` of the wrapped solver), events and adjoints
work unchanged. It agrees with the wrapped solver to rounding: the sums are taken in another order.

It is the wrapped solver's method, not another method; only explicit (ERK) tableaus are accepted.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

__all__ = ["UnrolledERK"]


def _combine(y0, coeffs, ks):
    """y0 + sum_j coeffs[j] k_j over the nonzero coefficients, leaf by leaf (y0 may be None: the sum alone)."""
    terms = [(float(a), k) for a, k in zip(coeffs, ks) if a != 0.0]

    def leaf(y, *kl):
        total = None
        for (a, _), k in zip(terms, kl):
            total = a * k if total is None else total + a * k
        if y is None:
            return jnp.zeros_like(kl[0]) if total is None else total
        return y if total is None else y + total

    if y0 is None:
        return jtu.tree_map(lambda *kl: leaf(None, *kl), *[k for _, k in terms]) if terms else jtu.tree_map(jnp.zeros_like, ks[0])
    return jtu.tree_map(leaf, y0, *[k for _, k in terms])


class UnrolledERK(diffrax.AbstractAdaptiveSolver):
    """The explicit Runge-Kutta method of ``solver`` (e.g. ``diffrax.Dopri8()``, ``diffrax.Tsit5()``)
    with its stages unrolled into straight-line code (module docstring)."""

    solver: diffrax.AbstractERK

    def __check_init__(self):
        tab = getattr(self.solver, "tableau", None)
        if not isinstance(self.solver, diffrax.AbstractERK) or not isinstance(tab, diffrax.ButcherTableau) or tab.implicit:
            raise ValueError(f"UnrolledERK(solver={self.solver!r}): needs an explicit Runge-Kutta solver of diffrax "
                             "(AbstractERK with one Butcher tableau), e.g. diffrax.Dopri8() or diffrax.Tsit5()")

    @property
    def tableau(self) -> diffrax.ButcherTableau:
        return self.solver.tableau

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def interpolation_cls(self):
        return self.solver.interpolation_cls

    @property
    def term_compatible_contr_kwargs(self):
        return self.solver.term_compatible_contr_kwargs

    def order(self, terms):
        return self.solver.order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def init(self, terms, t0, t1, y0, args):
        """FSAL tableaus carry f(t1, y1) to the next step, as diffrax's do: (first step, f0)."""
        if self.tableau.fsal:
            return jnp.array(True), jtu.tree_map(jnp.zeros_like, y0)
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tab = self.tableau
        control = terms.contr(t0, t1)
        dt = t1 - t0
        if tab.fsal:
            first_step, f_prev = solver_state
            f0 = jax.lax.cond(first_step | made_jump, lambda: terms.vf(t0, y0, args), lambda: f_prev)
        else:
            f0 = terms.vf(t0, y0, args)
        ks = [terms.prod(f0, control)]
        f_last, y_last = f0, y0
        for a_i, c_i in zip(tab.a_lower, tab.c):
            y_last = _combine(y0, a_i, ks)
            f_last = terms.vf(t0 + float(c_i) * dt, y_last, args)
            ks.append(terms.prod(f_last, control))
        # an SSAL tableau's last stage is evaluated at y1 (and FSAL carries its f to the next step)
        y1 = y_last if tab.ssal else _combine(y0, tab.b_sol, ks)
        y_error = _combine(None, tab.b_error, ks)
        k = jtu.tree_map(lambda *leaves: jnp.stack(leaves), *ks)
        dense_info = dict(y0=y0, y1=y1, k=k)
        new_state = (jnp.array(False), f_last) if tab.fsal else None
        return y1, y_error, dense_info, new_state, diffrax.RESULTS.successful


def stage_counts(solver) -> dict:
    """The terms the unrolled step sums, against the full (stages x stages) products of the loop."""
    tab = solver.tableau
    nonzero = sum(int(np.count_nonzero(a)) for a in tab.a_lower) + int(np.count_nonzero(tab.b_sol)) + int(np.count_nonzero(tab.b_error))
    return {"stages": tab.num_stages, "nonzero_coefficients": nonzero}
