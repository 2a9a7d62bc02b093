"""What sets the default's step? Which states' error estimates, how the error grows with the step,
what a per-state error scale buys, and what an implicit solver does (issue 10, item 4).

Four measurements per example (closed form (3), the default solver and tolerances):

1. **Error shares.** Along the default run, from ``--window`` (t0, t1) = (3, 4) s: every accepted
   step is taken again from its start state with the same solver and step length, and its error
   estimate is divided by the controller's scale, atol_i + rtol max(|y0_i|, |y1_i|) (``ClosedLoop.atol``).
   Per State leaf: its share of the summed squared scaled error (diffrax's RMS norm decides the
   step), and the number of steps in which it holds the largest entry. At a few of those states
   the norm is also taken for step lengths from 5e-5 to 5e-3 s, with its log-log slope where it
   crosses 1 (the order of the error in h that the step size controller sees).
2. **Horizon runs.** 20 s of the default and of ``tol_scale=law`` (the chatter detector's filters
   against the scales at which the c_hat law reads them, ``ClosedLoop.atol``): steps, and the
   errors against ``ref-closed-form`` of ``benchmarks/convergence.py`` (Dopri8, rtol 1e-10,
   1 ms grid; its ``errors``), plus that reference rerun with ``tol_scale=law``. And the first
   second alone (the initial transient, before ex1-feasible's burst) against Dopri8 at rtol 1e-11:
   the default, ``tol_scale=law`` and rtol 1e-10.
3. **Tolerance floor.** The default loop over the horizon with Dopri8 at rtol 1e-4 ... 1e-9, with a
   step cap (``dt_max``) at rtol 1e-6, and with Tsit5 at three rtol: accepted and rejected steps
   and the median step once settled (``tolerance_floor``): what a looser tolerance buys.
4. **Implicit probes.** From the default run's state at t = 3 s, 0.5 s with the default's solver
   (Dopri8) and with diffrax's Kvaerno5 under its default root finder (``VeryChord``: one Jacobian
   per step) and under ``optimistix.Newton`` (a Jacobian per iteration), at rtol 1e-6 and at the
   default's rtol, through ``MemoryRefresh`` as the default runs, at most ``--probe-steps`` steps;
   for the default (c_hat adaptive) and for the oracle (``c_hat_law=fixed c_hat0=5``); wall time of a
   second, compiled call.

    python -m benchmarks.step_limits [--examples ex1-feasible ex2] [--horizon 20] [--quick]

Writes ``benchmarks/results/step-limits.json``; ``scripts/readme_tables.py`` renders it in
benchmarks/README.md ("What sets the step"). ``--quick`` (2 s horizon, 300 probe steps, no
Newton probe; write it elsewhere with ``--out``) checks the script in about two minutes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import ctrljax
from ctrljax.io import atomic_write_text
from ctrljax.simulate import StallCheck, closed_form_solver, make_solver

from . import convergence
from .common import code_provenance, machine_info, make_workload

RESULTS = Path(__file__).resolve().parent / "results"
ORACLE = ("c_hat_law=fixed", "c_hat0=5")
STEP_LENGTHS = np.geomspace(5e-5, 5e-3, 11)


def _solver(name: str, newton_tol: float | None = None):
    """diffrax's solver ``name``; for an implicit one with ``newton_tol``, ``optimistix.Newton`` (a
    Jacobian per iteration) as its root finder instead of diffrax's ``VeryChord``."""
    s = make_solver(name)
    if newton_tol is not None:
        s = eqx.tree_at(lambda s: s.root_finder, s, optx.Newton(rtol=newton_tol, atol=newton_tol * 1e-2))
    return s


def _loop_parts(example: str, sets=()):
    w = make_workload(example, 1.0, sets=sets, hysteresis="closed-form")
    return w.loop, w.args


def solve_from(loop, args, z0, t0: float, t1: float, solver, rtol: float, atol, max_steps: int, warm: bool = False,
               dtmax: float | None = None):
    """One solve of the flat closed loop from (t0, z0), saving every step: (step times, states,
    stats, result, wall seconds: of the first call, compile included, or with ``warm`` of a second call).
    ``dtmax`` caps the step (the option ``dt_max``)."""
    solve = eqx.filter_jit(lambda z: diffrax.diffeqsolve(
        diffrax.ODETerm(loop.flat_vector_field), closed_form_solver(solver, loop), t0, t1, 1e-4, z, args=args,
        saveat=diffrax.SaveAt(t0=True, steps=True), stepsize_controller=StallCheck(rtol=rtol, atol=atol, dtmax=dtmax),
        max_steps=max_steps, throw=False))
    for _ in range(2 if warm else 1):
        start = time.perf_counter()
        sol = jax.block_until_ready(solve(z0))
        wall = time.perf_counter() - start
    keep = np.isfinite(np.asarray(sol.ts))
    return (np.asarray(sol.ts)[keep], np.asarray(sol.ys)[keep], {k: int(v) for k, v in sol.stats.items()},
            sol.result == diffrax.RESULTS.successful, wall)


def state_at(loop, args, t: float):
    """The default run's flat state at time t (the default solver and tolerances; without
    solve_closed_loop's events, whose program rounds differently, so the state after ex1's burst
    would be another one)."""
    o = loop.options
    ts, zs, _, ok, _ = solve_from(loop, args, args.fallback, 0.0, t, _solver(o.solver), o.rtol,
                                  loop.atol(args.params, args.layout), o.max_steps)
    if not bool(ok):
        raise RuntimeError(f"{loop.options} did not reach t = {t}")
    return zs[-1]


def error_shares(example: str, window=(3.0, 4.0), n_lengths: int = 3, sets=()) -> dict:
    loop, args = _loop_parts(example, sets)
    o, layout = loop.options, args.layout
    solver = _solver(o.solver)
    term = diffrax.ODETerm(loop.flat_vector_field)
    atol = loop.atol(args.params, layout)
    z = state_at(loop, args, window[0])
    ts, zs, stats, _, _ = solve_from(loop, args, z, window[0], window[1], solver, o.rtol, atol, 200_000)
    wrapped = closed_form_solver(solver, loop)

    def scaled(t0, t1, z0):
        state = wrapped.init(term, t0, t1, z0, args)
        z1, err, _, _, _ = wrapped.step(term, t0, t1, z0, args, state, False)
        return err / (atol + o.rtol * jnp.maximum(jnp.abs(z0), jnp.abs(z1)))

    E = np.asarray(jax.jit(jax.vmap(scaled))(jnp.asarray(ts[:-1]), jnp.asarray(ts[1:]), jnp.asarray(zs[:-1])))
    total = float(np.sum(E**2))
    leaves = {}
    dominant = np.argmax(np.abs(E), axis=1)
    for name in layout.names:
        sl = layout.span(name)
        idx = np.arange(E.shape[1])[sl]
        leaves[name] = {"share": float(np.sum(E[:, sl] ** 2) / total),
                        "steps_largest": int(np.sum((dominant >= idx[0]) & (dominant <= idx[-1])))}
    norm_at = jax.jit(lambda t0, h, z0: jnp.sqrt(jnp.mean(scaled(t0, t0 + h, z0) ** 2)))
    lengths = []
    for k in np.linspace(0, len(ts) - 2, n_lengths).astype(int):
        norms = [float(norm_at(jnp.asarray(ts[k]), jnp.asarray(h), jnp.asarray(zs[k]))) for h in STEP_LENGTHS]
        lg = np.log(np.maximum(norms, 1e-300))
        i = int(np.clip(np.searchsorted(lg, 0.0), 1, len(lg) - 1))   # the first length whose norm exceeds 1
        slope = float((lg[i] - lg[i - 1]) / np.log(STEP_LENGTHS[i] / STEP_LENGTHS[i - 1]))
        lengths.append({"t": float(ts[k]), "step_taken": float(ts[k + 1] - ts[k]), "norms": norms, "slope_at_1": slope})
    h = np.diff(ts)
    # each retaken step is one the controller accepted, so its RMS scaled error is at most 1 (a check
    # that the retaking reproduces the solver's own error estimate)
    replayed = float(np.max(np.sqrt(np.mean(E**2, axis=1))))
    return {"window": list(window), "steps": int(len(h)), "rejected": stats["num_rejected_steps"], "replayed_norm_max": replayed,
            "median_step": float(np.median(h)), "leaves": leaves, "step_lengths": STEP_LENGTHS.tolist(),
            "norm_vs_length": lengths}


def horizon_runs(example: str, horizon: float) -> dict:
    ref = convergence.run(example, convergence.REFERENCES["ref-closed-form"], horizon)
    out = {"reference": convergence.summary(ref), "runs": {}}
    for name, sets in (("default", []), ("tol_scale=law", ["tol_scale=law"]),
                       ("ref-closed-form, tol_scale=law", convergence.REFERENCES["ref-closed-form"] + ["tol_scale=law"])):
        r = convergence.run(example, sets, horizon)
        row = convergence.summary(r)
        if r.status == "ok":
            row["vs_ref_closed_form"] = convergence.errors(r, ref)
        out["runs"][name] = row
        print(f"  {example} {name}: {r.status}, {row['num_steps']:,} steps", flush=True)
    return out


FLOOR_RUNS = tuple(("dopri8", r, None) for r in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)) + (
    ("dopri8", 1e-6, 1e-3), ("dopri8", 1e-6, 5e-4)) + tuple(("tsit5", r, None) for r in (1e-4, 1e-6, 1e-8))


def tolerance_floor(example: str, horizon: float, runs=FLOOR_RUNS, settled: float = 5.0) -> dict:
    """Steps against the tolerance: the default loop from t = 0 over ``horizon`` s with each (solver,
    rtol, step cap) of ``runs`` (atol = rtol / 100, the default's ratio; a cap is the option ``dt_max``).
    Accepted and rejected steps, the median accepted step after ``settled`` s, wall time of the first
    (compiling) call. Where the error estimate sets the step, a looser rtol lengthens it; where the
    fast modes' stability does, it stops doing so."""
    loop, args = _loop_parts(example)
    rows = []
    for name, rtol, cap in runs:
        ts, _, stats, ok, wall = solve_from(loop, args, args.fallback, 0.0, horizon, _solver(name), rtol, rtol * 1e-2,
                                            400_000, dtmax=cap)
        h = np.diff(ts)
        late = h[ts[:-1] >= min(settled, 0.5 * horizon)]
        rows.append({"solver": name, "rtol": rtol, "atol": rtol * 1e-2, "dt_max": cap, "finished": bool(ok),
                     "reached": float(ts[-1]), "accepted": stats["num_accepted_steps"], "rejected": stats["num_rejected_steps"],
                     "median_step_settled": float(np.median(late)) if late.size else None, "wall_s": wall})
        print(f"  {example} {name} rtol {rtol:g} cap {cap}: {stats['num_accepted_steps']:,} accepted, "
              f"{stats['num_rejected_steps']:,} rejected", flush=True)
    return {"horizon_s": horizon, "settled_from_s": min(settled, 0.5 * horizon), "rows": rows}


def first_second(example: str, horizon: float = 1.0) -> dict:
    """The initial transient: the default, ``tol_scale=law`` and rtol 1e-10 against Dopri8 at rtol 1e-11
    over the first ``horizon`` s (ex1-feasible's one burst starts at 1.05 s), max-norm errors of
    x, x_hat, u and c_hat relative to the reference's max, on a 10 ms grid."""
    tight = ["rtol=1e-11", "atol=1e-13", "stall_ratio=0"]
    ts = jnp.linspace(0.0, horizon, int(round(horizon * 100)) + 1)
    sols = {}
    for name, sets in (("reference (rtol 1e-11)", tight), ("default", []), ("tol_scale=law", ["tol_scale=law"]),
                       ("rtol 1e-10", ["rtol=1e-10", "atol=1e-12"])):
        cfg = ctrljax.load_config(example, None, sets)
        sols[name] = ctrljax.solve_closed_loop(ctrljax.make_loop(cfg), {k: jnp.asarray(v) for k, v in cfg.params.items()}, ts)
    ref = sols.pop("reference (rtol 1e-11)")
    out = {"horizon_s": horizon, "reference_steps": int(ref.num_steps), "runs": {}}
    for name, sol in sols.items():
        row = {"status": ctrljax.STATUS_NAMES[int(sol.status)], "num_steps": int(sol.num_steps)}
        for leaf in ("x", "x_hat", "u", "c_hat"):
            r = np.asarray(getattr(ref.ys, leaf))
            row[f"{leaf}_max"] = float(np.max(np.abs(np.asarray(getattr(sol.ys, leaf)) - r)) / np.max(np.abs(r)))
        out["runs"][name] = row
    return out


def implicit_probes(example: str, t0: float = 3.0, length: float = 0.5, max_steps: int = 3000, newton: bool = True) -> dict:
    out = {}
    for case, sets in (("default", ()), ("oracle", ORACLE)):
        loop, args = _loop_parts(example, sets)
        o = loop.options
        z = state_at(loop, args, t0)
        rows = []
        for rtol in sorted({1e-6, o.rtol}, reverse=True):
            atol = loop.atol(args.params, args.layout) * (rtol / o.rtol)   # atol/rtol as the default's
            cands = [("dopri8", _solver("dopri8")), ("kvaerno5, VeryChord", _solver("kvaerno5"))]
            if newton:
                cands.append(("kvaerno5, Newton", _solver("kvaerno5", newton_tol=rtol * 1e-2)))
            for name, solver in cands:
                ts, _, stats, ok, wall = solve_from(loop, args, z, t0, t0 + length, solver, rtol, atol, max_steps, warm=True)
                h = np.diff(ts)
                rows.append({"solver": name, "rtol": rtol, "steps": stats["num_steps"], "rejected": stats["num_rejected_steps"],
                             "reached": float(ts[-1]), "finished": bool(ok), "median_step": float(np.median(h)) if len(h) else None,
                             "wall_s": wall})
                print(f"  {example} {case} {name} rtol {rtol:g}: {stats['num_steps']} steps to t = {ts[-1]:.4f}", flush=True)
        out[case] = {"sets": list(sets), "t0": t0, "t1": t0 + length, "max_steps": max_steps, "rows": rows}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", nargs="+", default=["ex1-feasible", "ex2"])
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--window", type=float, nargs=2, default=(3.0, 4.0))
    ap.add_argument("--probe-steps", type=int, default=3000)
    ap.add_argument("--quick", action="store_true", help="2 s horizon, a 0.2 s window, 300 probe steps, no Newton probe")
    ap.add_argument("--out", type=Path, default=RESULTS / "step-limits.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.horizon, args.window, args.probe_steps = 2.0, (1.0, 1.2), 300
    doc = {"doc": __doc__, "code": code_provenance(), "machine": machine_info(), "horizon_s": args.horizon,
           "examples": {}}
    for ex in args.examples:
        d = {"error_shares": error_shares(ex, tuple(args.window), n_lengths=1 if args.quick else 3)}
        top = sorted(d["error_shares"]["leaves"].items(), key=lambda kv: -kv[1]["share"])[:3]
        print(f"{ex}: error shares " + ", ".join(f"{k} {v['share']:.3f}" for k, v in top), flush=True)
        d["horizon_runs"] = horizon_runs(ex, args.horizon)
        d["first_second"] = first_second(ex, 1.0 if not args.quick else 0.2)
        d["tolerance_floor"] = tolerance_floor(ex, args.horizon, FLOOR_RUNS if not args.quick else FLOOR_RUNS[2:3] + FLOOR_RUNS[6:7])
        d["implicit_probes"] = implicit_probes(ex, t0=min(3.0, args.window[0]), length=0.5 if not args.quick else 0.05,
                                               max_steps=args.probe_steps, newton=not args.quick)
        doc["examples"][ex] = d
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
