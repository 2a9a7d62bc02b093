"""Which loops a forward solve should run (issue 12): ``python -m benchmarks.adjoint_loops``.

diffrax builds the step loop and each step's Runge-Kutta stage loop from the adjoint. Under the
default ``RecursiveCheckpointAdjoint`` the stage loop is a "bounded" while loop (nested scans, so
that reverse mode can differentiate it); under ``diffrax.ForwardMode`` both are plain while loops.
A solve that is never reverse-differentiated (``simulate``, a sweep) gains nothing from the
bounded loop. Measured here, on the default closed loop of each example over ``--t1`` seconds
(one run at a time, jitted, parameters as arguments):

- ``reverse (RecursiveCheckpointAdjoint)``: the default of ``solve_closed_loop``;
- ``forward (ForwardMode)``: ``ctrljax.FORWARD_SOLVE``, what ``simulate`` uses;
- ``forward, stages unrolled`` and ``reverse, stages unrolled``: the same Runge-Kutta method with its
  stages written as straight-line code (``UnrolledERK`` below, a contender only: the stage loop as
  the cause of the single run's cost was the hypothesis of ``benchmarks/step_overhead.py``).

For each: compile (trace + compile + first run), the warm wall time (best of ``--repeats``,
variants interleaved round by round), steps, µs per step, and whether the saved solution equals the
default's to the bit. Then the same for a vmapped batch (``--batch`` runs, gains scaled by +-5 %,
``--batch-t1`` s), reverse vs forward. Writes ``benchmarks/results/adjoint-loops.json``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

import ctrljax

sim = importlib.import_module("ctrljax.simulate")   # the module (``ctrljax.simulate`` is the function)

from .common import machine_info

OUT = Path(__file__).resolve().parent / "results" / "adjoint-loops.json"


class UnrolledERK(diffrax.AbstractAdaptiveSolver):
    """The explicit Runge-Kutta method of ``solver`` with its stages unrolled: each stage input is
    y0 plus its nonzero a_ij k_j (constant coefficients), and the step returns the wrapped solver's
    (y1, y_error, dense_info), so diffrax's step-size control, dense output and events apply as they
    are. The same method; the sums are taken in another order (tests/test_benchmarks.py)."""

    solver: diffrax.AbstractERK

    def __check_init__(self):
        tab = getattr(self.solver, "tableau", None)
        if not isinstance(tab, diffrax.ButcherTableau) or tab.implicit:
            raise ValueError(f"UnrolledERK(solver={self.solver!r}): needs an explicit Runge-Kutta solver (e.g. diffrax.Dopri8())")

    term_structure = property(lambda self: self.solver.term_structure)
    interpolation_cls = property(lambda self: self.solver.interpolation_cls)
    term_compatible_contr_kwargs = property(lambda self: self.solver.term_compatible_contr_kwargs)

    def order(self, terms):
        return self.solver.order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def init(self, terms, t0, t1, y0, args):
        # first-same-as-last tableaus carry f(t1, y1) to the next step: (first step?, f0)
        return (jnp.array(True), jtu.tree_map(jnp.zeros_like, y0)) if self.solver.tableau.fsal else None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tab = self.solver.tableau
        control, dt = terms.contr(t0, t1), t1 - t0

        def combine(base, coeffs, ks):
            parts = [(float(a), k) for a, k in zip(coeffs, ks) if a != 0.0]
            total = parts[0][0] * parts[0][1]
            for a, k in parts[1:]:
                total = total + a * k
            return total if base is None else base + total

        if tab.fsal:
            first, f_prev = solver_state
            f0 = jax.lax.cond(first | made_jump, lambda: terms.vf(t0, y0, args), lambda: f_prev)
        else:
            f0 = terms.vf(t0, y0, args)
        ks, f_last, y_last = [terms.prod(f0, control)], f0, y0
        for a_i, c_i in zip(tab.a_lower, tab.c):
            y_last = combine(y0, a_i, ks)
            f_last = terms.vf(t0 + float(c_i) * dt, y_last, args)
            ks.append(terms.prod(f_last, control))
        y1 = y_last if tab.ssal else combine(y0, tab.b_sol, ks)   # SSAL: the last stage is evaluated at y1
        dense = dict(y0=y0, y1=y1, k=jnp.stack(ks))
        state = (jnp.array(False), f_last) if tab.fsal else None
        return y1, combine(None, tab.b_error, ks), dense, state, diffrax.RESULTS.successful


def _compiled(loop, ts, adjoint, unrolled: bool):
    """solve_closed_loop jitted for ``adjoint``, with the solver's stages unrolled if asked (by
    replacing ``ctrljax.simulate.make_solver`` while the solve is traced; the undecorated function,
    so that each variant is traced afresh rather than taken from ``eqx.filter_jit``'s cache)."""
    solve = sim.solve_closed_loop.__wrapped__
    fn = jax.jit(lambda p: solve(loop, p, ts, adjoint=adjoint))
    if not unrolled:
        return fn
    original = sim.make_solver

    def traced(p):
        sim.make_solver = lambda name: UnrolledERK(original(name))
        try:
            return fn(p)
        finally:
            sim.make_solver = original
    return traced


def _same(a, b) -> bool:
    la, lb = jtu.tree_leaves(a), jtu.tree_leaves(b)
    return all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in zip(la, lb))


def _race(variants: dict, arg, repeats: int) -> dict:
    """Compile each variant, then time them interleaved round by round (best of ``repeats``)."""
    out, results = {}, {}
    for name, fn in variants.items():
        t0 = time.perf_counter()
        results[name] = jax.block_until_ready(fn(arg))
        out[name] = {"compile_and_first_s": time.perf_counter() - t0, "warm_s": float("inf")}
    for _ in range(repeats):
        for name, fn in variants.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(arg))
            out[name]["warm_s"] = min(out[name]["warm_s"], time.perf_counter() - t0)
    first = next(iter(results.values()))
    for name, r in results.items():
        steps = np.asarray(r.num_steps)
        out[name].update(steps=int(np.sum(steps)), status=[str(ctrljax.STATUS_NAMES[int(s)]) for s in np.atleast_1d(np.asarray(r.status))][:4],
                         us_per_step=out[name]["warm_s"] / max(int(np.max(steps)), 1) * 1e6,
                         bitwise_equal_to_default=_same(r, first))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.adjoint_loops", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--t1", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--batch-t1", type=float, default=0.5)
    ap.add_argument("--examples", nargs="+", default=["ex1-feasible", "ex2"])
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    from ctrljax.io import atomic_write_text

    doc = {"doc": __doc__, "machine": machine_info(), "t1": a.t1, "batch": a.batch, "batch_t1": a.batch_t1, "single": {}, "batch_runs": {}}
    reverse, forward = diffrax.RecursiveCheckpointAdjoint(), ctrljax.FORWARD_SOLVE
    for ex in a.examples:
        cfg = ctrljax.load_config(ex)
        loop = sim.make_loop(cfg)
        p0 = {k: jnp.asarray(v) for k, v in cfg.params.items()}
        ts = jnp.linspace(0.0, a.t1, 2001)
        variants = {
            "reverse (RecursiveCheckpointAdjoint)": _compiled(loop, ts, reverse, False),
            "forward (ForwardMode)": _compiled(loop, ts, forward, False),
            "forward, stages unrolled": _compiled(loop, ts, forward, True),
            "reverse, stages unrolled": _compiled(loop, ts, reverse, True),
        }
        doc["single"][ex] = {"solver": f"{cfg.options.solver}, rtol {cfg.options.rtol:g}", **_race(variants, p0, a.repeats)}
        print(ex, json.dumps(doc["single"][ex], indent=1), flush=True)
        B = a.batch
        scale = 1.0 + 0.05 * jnp.linspace(-1.0, 1.0, B)
        batch = {k: jnp.broadcast_to(v, (B,) + v.shape) for k, v in p0.items()}
        batch["gamma"] = p0["gamma"][None] * scale[:, None, None]
        tsb = jnp.linspace(0.0, a.batch_t1, 51)
        vm = {name: jax.jit(jax.vmap(lambda p, adj=adj: ctrljax.solve_closed_loop(loop, p, tsb, adjoint=adj)))
              for name, adj in (("reverse (RecursiveCheckpointAdjoint)", reverse), ("forward (ForwardMode)", forward))}
        doc["batch_runs"][ex] = _race(vm, batch, a.repeats)
        print(ex, "batch", json.dumps(doc["batch_runs"][ex], indent=1), flush=True)
        a.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(a.out, json.dumps(doc, indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
