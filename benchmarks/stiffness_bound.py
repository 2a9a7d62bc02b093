"""How few steps can an explicit solver take? The Jacobian eigenvalues along the default run (issue 10).

Along each example's default 20 s run, every 0.1 s: the eigenvalues lambda_i of the Jacobian of
the vector field (jax.jacfwd), and the largest step h_max(t) with |R(h lambda_i)| <= 1 for every
i with Re lambda_i < 0, R the stability function of the solver's Butcher tableau, R(z) = 1 + z b^T (I - z A)^{-1} 1.
No explicit Runge-Kutta step longer than h_max(t) is stable there, so
N_min = int_0^T dt / h_max(t) bounds the number of accepted steps from below, whatever the
tolerance. Also int_0^T max_i |lambda_i| dt, the number of time constants of the fastest mode in
the horizon: where the solution has content on that time scale (the loop acts at its own
bandwidth), an accurate solver needs about one step per time constant, stable or not. Printed next to the steps the run took. Implicit solvers are not bounded this way;
they are measured from the same run's state at t = 3 s by ``benchmarks/step_limits.py`` (through
``MemoryRefresh``, as the default runs; the results files before stop 41 also hold an older probe,
``implicit_probe``, of Kvaerno5 on the field with the memory point held).

    python -m benchmarks.stiffness_bound [--examples ex1-feasible ex2] [--dt 0.1] [--set D=2.5 --out FILE.json]

Writes ``benchmarks/results/stiffness-bound.json`` and ``stiffness-bound.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import ctrljax
from ctrljax.io import atomic_write_text
from ctrljax.plots import new_figure, save_figure
from ctrljax.simulate import make_solver

from .common import code_provenance

RESULTS = Path(__file__).resolve().parent / "results"


def stability_function(tableau):
    """R(z) of an explicit Runge-Kutta tableau (vectorised over complex z)."""
    s = len(tableau.c) + 1
    A = np.zeros((s, s))
    for i, row in enumerate(tableau.a_lower):
        A[i + 1, : len(row)] = row
    b = np.asarray(tableau.b_sol)
    one = np.ones(s)

    def R(z):
        z = np.atleast_1d(z)
        return np.array([1.0 + zz * b @ np.linalg.solve(np.eye(s) - zz * A, one) for zz in z])

    return R


def max_stable_step(R, eigenvalues, h_hi=1.0):
    """Largest h (to 1 %) with |R(h lambda)| <= 1 for every decaying mode (Re lambda < 0),
    scanning h upwards. Growing modes (Re lambda >= 0, where the exact solution grows as well)
    do not bound the step this way and are left out."""
    lam = eigenvalues[(np.abs(eigenvalues) > 1e-9) & (eigenvalues.real < 0)]
    if lam.size == 0:
        return h_hi
    h = 1e-9
    while h < h_hi:
        if np.any(np.abs(R(h * 1.01 * lam)) > 1.0 + 1e-12):
            return h
        h *= 1.01
    return h_hi


def field_jacobian(loop, params, y_template):
    """jac(t, z): the Jacobian of the closed loop's vector field on the raveled State (all leaves,
    ``ravel_pytree`` of a State like ``y_template``), jitted."""
    _, unravel = ravel_pytree(y_template)
    return jax.jit(lambda t, z: jax.jacfwd(lambda zz: ravel_pytree(loop.vector_field(t, unravel(zz), params))[0])(z))


def run(example: str, dt: float, solver_names=("dopri8", "tsit5"), sets=()) -> dict:
    res = ctrljax.simulate(example, overrides=list(sets))  # the default run (with ``sets``): its own step count
    cfg = ctrljax.load_config(example, overrides=list(sets)).with_overrides([], n_save=int(round(res.options.t1 / dt)) + 1)
    loop = ctrljax.make_loop(cfg)
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    ts = jnp.linspace(0.0, cfg.options.t1, cfg.options.n_save)
    raw = ctrljax.solve_closed_loop(loop, params, ts)
    y_at = lambda i: jax.tree_util.tree_map(lambda a: a[i], raw.ys)
    jac = field_jacobian(loop, params, y_at(0))
    stab = {name: stability_function(type(make_solver(name)).tableau) for name in solver_names}
    rows = []
    for i in range(len(ts)):
        z, _ = ravel_pytree(y_at(i))
        ev = np.linalg.eigvals(np.asarray(jac(ts[i], z)))
        row = {"t": float(ts[i]), "max_abs_eig": float(np.max(np.abs(ev))),
               "max_real": float(np.max(ev.real)),
               "fastest": [complex(x).__repr__() for x in ev[np.argsort(-np.abs(ev))[:4]]]}
        for name, R in stab.items():
            row[f"h_max_{name}"] = max_stable_step(R, ev)
        rows.append(row)
    t = np.array([r["t"] for r in rows])
    out = {"example": example, "sets": list(sets), "default_steps": res.metrics["num_steps"], "solver": res.options.solver,
           "rtol": res.options.rtol, "rows": rows}
    for name in solver_names:
        h = np.array([r[f"h_max_{name}"] for r in rows])
        out[f"N_min_{name}"] = float(np.trapezoid(1.0 / h, t))
    # how many time constants of the fastest mode the horizon holds: an accurate solve of a
    # solution that has content on that time scale needs about one step per time constant
    out["fast_time_constants"] = float(np.trapezoid([r["max_abs_eig"] for r in rows], t))
    return out


def figure(docs):
    fig, axes = new_figure(2, 1, figsize=(8, 6.5), sharex=True)
    for d in docs:
        t = [r["t"] for r in d["rows"]]
        axes[0].semilogy(t, [r["max_abs_eig"] for r in d["rows"]], label=d["example"])
        for name in ("dopri8", "tsit5"):
            axes[1].semilogy(t, [r[f"h_max_{name}"] for r in d["rows"]],
                             label=f"{d['example']} {name}: N_min = {d[f'N_min_{name}']:,.0f}")
    axes[0].set_ylabel("max |eigenvalue| of the Jacobian [1/s]")
    axes[1].set_ylabel("largest stable explicit step [s]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    return fig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", nargs="+", default=["ex1-feasible", "ex2"])
    ap.add_argument("--dt", type=float, default=0.1)
    ap.add_argument("--set", nargs="+", default=[], metavar="NAME=VALUE", dest="sets",
                    help="overrides for every run (e.g. D=2.5: README 'Where each burst starts'); write them with --out")
    ap.add_argument("--out", type=Path, default=RESULTS / "stiffness-bound.json")
    args = ap.parse_args(argv)
    docs = []
    for ex in args.examples:
        d = run(ex, args.dt, sets=args.sets)
        docs.append(d)
        print(f"{ex}: default {d['default_steps']:,} steps; stability bound N_min dopri8 {d['N_min_dopri8']:,.0f}, "
              f"tsit5 {d['N_min_tsit5']:,.0f}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps({"doc": __doc__, "code": code_provenance(), "sets": args.sets, "examples": docs}, indent=1) + "\n")
    save_figure(figure(docs), args.out.with_suffix(".png"))
    print(f"wrote {args.out} and .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
