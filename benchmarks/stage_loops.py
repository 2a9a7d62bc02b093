"""Which loop the Runge-Kutta stages run in (issue 12, stop 37): ``python -m benchmarks.stage_loops``.

diffrax runs each step's stages in an ``eqxi.while_loop`` whose kind the solver's ``scan_kind``
sets: diffrax leaves it None ("checkpointed") under ``RecursiveCheckpointAdjoint``, sets "lax" under
``ForwardMode`` and "bounded" (nested scans) under ``DirectAdjoint``. The closed form (3) wraps the
solver in ``MemoryRefresh``, so ``solve_closed_loop`` sets the kind on the wrapped solver itself;
until stop 37 it set "bounded" under ``RecursiveCheckpointAdjoint``, which diffrax does not. Measured
here, on the closed loop of each example (default options; ``--hysteresis rate`` for the rate form,
where diffrax sets the kind itself):

- ``reverse adjoint, checkpointed stages``: ``solve_closed_loop``'s default since stop 37;
- ``reverse adjoint, bounded stages``: the same before stop 37;
- ``forward adjoint (ForwardMode), lax stages``;
- ``reverse adjoint, stages unrolled``: the same Runge-Kutta method with its stages written as
  straight-line code (``UnrolledERK`` below, a contender only).

For each: one run over ``--t1`` s at a time (compile = trace + compile + first run; warm wall time,
best of ``--repeats``, variants interleaved round by round; steps; µs per step; whether the saved
solution equals the first variant's to the bit), the same for a vmapped batch (``--batch`` runs,
gains scaled by +-5 %, ``--batch-t1`` s; 0: none), and (closed form) the reverse-mode gradient of
sum(y_end.cost) in the scale factors of gamma, delta and m over ``--grad-t1`` s with either
stage loop, against forward-mode AD (``jax.jacfwd`` through ForwardMode) of the same solve.
Writes ``--out`` (default ``benchmarks/results/stage-loops.json``; the rate form's run:
``--hysteresis rate --no-unrolled --batch 0 --no-gradient --out benchmarks/results/stage-loops-rate.json``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

import ctrljax

sim = importlib.import_module("ctrljax.simulate")   # the module (``ctrljax.simulate`` is the function)

from .common import code_provenance, machine_info

OUT = Path(__file__).resolve().parent / "results" / "stage-loops.json"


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


def _with_solver(fn, make):
    """``fn`` traced with ``ctrljax.simulate.make_solver`` replaced by ``make`` (None: as it is)."""
    if make is None:
        return fn
    original = sim.make_solver

    def traced(*args):
        sim.make_solver = lambda name: make(original(name))
        try:
            return fn(*args)
        finally:
            sim.make_solver = original
    return traced


def _bounded(solver):
    return eqx.tree_at(lambda s: s.scan_kind, solver, "bounded", is_leaf=lambda x: x is None)


def _compiled(loop, ts, adjoint, make=None, vmapped=False):
    """solve_closed_loop jitted for ``adjoint`` (the undecorated function, so that each variant is
    traced afresh rather than taken from ``eqx.filter_jit``'s cache)."""
    solve = sim.solve_closed_loop.__wrapped__
    f = lambda p: solve(loop, p, ts, adjoint=adjoint)
    return _with_solver(jax.jit(jax.vmap(f) if vmapped else f), make)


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


def _gradients(loop, p0, t1: float) -> dict:
    """Reverse-mode gradient with either stage loop, and forward-mode AD, of sum(y_end.cost) in the
    scale factors of gamma, delta and m: compile, warm wall time (best of 3), the values."""
    ts = jnp.linspace(0.0, t1, 51)
    solve = sim.solve_closed_loop.__wrapped__

    def loss(theta, adjoint):
        p = dict(p0, gamma=p0["gamma"] * theta[0], delta=p0["delta"] * theta[1], m=p0["m"] * theta[2])
        return jnp.sum(solve(loop, p, ts, adjoint=adjoint).y_end.cost)

    reverse = diffrax.RecursiveCheckpointAdjoint()
    fns = {
        "forward-mode AD (jax.jacfwd, ForwardMode)": jax.jit(jax.jacfwd(lambda th: loss(th, diffrax.ForwardMode()))),
        "reverse mode, checkpointed stages": jax.jit(jax.grad(lambda th: loss(th, reverse))),
        "reverse mode, bounded stages": _with_solver(jax.jit(jax.grad(lambda th: loss(th, reverse))), _bounded),
    }
    theta, out = jnp.ones(3), {"t1": t1, "wrt": ["scale of gamma", "scale of delta", "scale of m"]}
    for name, fn in fns.items():
        t0 = time.perf_counter()
        g = np.asarray(jax.block_until_ready(fn(theta)))
        c = time.perf_counter() - t0
        best = min((lambda t0: (jax.block_until_ready(fn(theta)), time.perf_counter() - t0)[1])(time.perf_counter()) for _ in range(3))
        out[name] = {"compile_and_first_s": c, "warm_s": best, "gradient": g.tolist()}
    ref = np.asarray(out["forward-mode AD (jax.jacfwd, ForwardMode)"]["gradient"])
    for name in list(fns)[1:]:
        g = np.asarray(out[name]["gradient"])
        out[name]["rel_diff_vs_forward_mode"] = float(np.max(np.abs(g - ref)) / np.max(np.abs(ref)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.stage_loops", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--t1", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--batch-t1", type=float, default=0.5)
    ap.add_argument("--grad-t1", type=float, default=0.5)
    ap.add_argument("--examples", nargs="+", default=["ex1-feasible", "ex2"])
    ap.add_argument("--hysteresis", default="closed-form", choices=["closed-form", "rate"],
                    help="the formulation of (2)-(3) (default: the default, closed-form)")
    ap.add_argument("--no-unrolled", action="store_true", help="leave out the unrolled-stage variant")
    ap.add_argument("--no-gradient", action="store_true", help="leave out the gradients")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    if a.batch < 0:
        ap.error(f"--batch {a.batch}: must be >= 0 (0 leaves the batch out)")
    from ctrljax.io import atomic_write_text

    doc = {"doc": __doc__, "machine": machine_info(), "code": code_provenance(), "hysteresis": a.hysteresis, "t1": a.t1, "batch": a.batch,
           "batch_t1": a.batch_t1, "single": {}, "batch_runs": {}, "gradients": {}}
    reverse, forward = diffrax.RecursiveCheckpointAdjoint(), diffrax.ForwardMode()
    for ex in a.examples:
        cfg = ctrljax.load_config(ex).with_overrides([], hysteresis=a.hysteresis)
        loop = sim.make_loop(cfg)
        p0 = {k: jnp.asarray(v) for k, v in cfg.params.items()}
        ts = jnp.linspace(0.0, a.t1, 2001)
        variants = {
            "reverse adjoint, checkpointed stages": _compiled(loop, ts, reverse),
            "reverse adjoint, bounded stages": _compiled(loop, ts, reverse, _bounded),
            "forward adjoint (ForwardMode), lax stages": _compiled(loop, ts, forward),
        }
        if not a.no_unrolled:
            variants["reverse adjoint, stages unrolled"] = _compiled(loop, ts, reverse, UnrolledERK)
        doc["single"][ex] = {"solver": f"{cfg.options.solver}, rtol {cfg.options.rtol:g}", **_race(variants, p0, a.repeats)}
        print(ex, json.dumps(doc["single"][ex], indent=1), flush=True)
        if a.batch:
            B = a.batch
            scale = 1.0 + 0.05 * jnp.linspace(-1.0, 1.0, B)
            batch = {k: jnp.broadcast_to(v, (B,) + v.shape) for k, v in p0.items()}
            batch["gamma"] = p0["gamma"][None] * scale[:, None, None]
            tsb = jnp.linspace(0.0, a.batch_t1, 51)
            vm = {name: _compiled(loop, tsb, adj, make, vmapped=True) for name, adj, make in (
                ("reverse adjoint, checkpointed stages", reverse, None), ("reverse adjoint, bounded stages", reverse, _bounded),
                ("forward adjoint (ForwardMode), lax stages", forward, None))}
            doc["batch_runs"][ex] = _race(vm, batch, a.repeats)
            print(ex, "batch", json.dumps(doc["batch_runs"][ex], indent=1), flush=True)
        if not a.no_gradient:
            doc["gradients"][ex] = _gradients(loop, p0, a.grad_t1)
            print(ex, "gradients", json.dumps(doc["gradients"][ex], indent=1), flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out, json.dumps(doc, indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
