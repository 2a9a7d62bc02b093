"""Exploratory: does smoothing |dv/dt| in the hysteresis rate (2) change the explicit solvers' behaviour
past the stiff onset? ctrljax has no smoothing option, so this builds the variant here:
du/dt = rho sqrt(v_dot^2 + eps^2) (c v - u) + D v_dot (eps = 0 is the model). Tsit5, rtol 1e-6,
ex1-feasible, 2 s; steps, and the state / output error against the same variant solved by Kvaerno5
at rtol 1e-4 (the solver the solver study found accurate). ``python -m benchmarks.smoothing_probe``."""

from __future__ import annotations

import json
import sys
import time

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ctrljax.io import atomic_write_text

from .common import make_workload
from .run import RESULTS, _stem
from .common import machine_info


def main(argv=None) -> int:
    eps_list = [0.0, 1e-2, 1.0] if not argv else [float(a) for a in argv]
    w = make_workload("ex1-feasible", 2.0)
    loop, ts, params = w.loop, w.ts, w.params

    def vf(t, y, p, eps):
        terms, v_dot, dy = loop.control_rate(t, y, p)  # exact dv/dt, as in the vector field
        du = p["rho"] * jnp.sqrt(v_dot**2 + eps**2) * (p["c"] * terms.v - y.u) + p["D"] * v_dot
        return eqx.tree_at(lambda s: s.u, dy, du)

    def make(solver, rtol):
        @jax.jit
        def solve(eps):
            sol = diffrax.diffeqsolve(
                diffrax.ODETerm(lambda t, y, a: vf(t, y, a, eps)), solver, 0.0, ts[-1], 1e-4, loop.initial_state(params),
                args=params, saveat=diffrax.SaveAt(ts=ts), stepsize_controller=diffrax.PIDController(rtol=rtol, atol=rtol * 1e-2),
                max_steps=100_000, throw=False)
            return sol.ys, sol.stats["num_steps"], sol.result == diffrax.RESULTS.successful
        return solve

    fast, ref = make(diffrax.Tsit5(), 1e-6), make(diffrax.Kvaerno5(), 1e-4)
    rows = []
    for eps in eps_list:
        t0 = time.perf_counter()
        ys, n, ok = jax.block_until_ready(fast(eps))
        t_fast = time.perf_counter() - t0
        t0 = time.perf_counter()
        ys_r, n_r, ok_r = jax.block_until_ready(ref(eps))
        t_ref = time.perf_counter() - t0
        a, b = w.ravel(ys), w.ravel(ys_r)
        row = {"eps": eps, "tsit5_steps": int(n), "tsit5_ok": bool(ok), "kvaerno5_steps": int(n_r), "kvaerno5_ok": bool(ok_r),
               "tsit5_s_incl_first_compile": t_fast, "kvaerno5_s_incl_first_compile": t_ref,
               "state_error": float(np.max(np.abs(a - b) / (np.max(np.abs(b), axis=0) + 1e-8))),
               "u_error": float(np.max(np.abs(np.asarray(ys.u) - np.asarray(ys_r.u))) / np.max(np.abs(np.asarray(ys_r.u)))),
               "output_error": float(np.max(np.abs(np.asarray(ys.x)[:, :, 0] - np.asarray(ys_r.x)[:, :, 0])
                                            / np.max(np.abs(np.asarray(ys_r.x)[:, :, 0]), axis=0)))}
        rows.append(row)
        print(json.dumps(row), flush=True)
    path = RESULTS / f"{_stem(machine_info())}-smoothing-probe.json"
    atomic_write_text(path, json.dumps({"rows": rows, "doc": __doc__}, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
