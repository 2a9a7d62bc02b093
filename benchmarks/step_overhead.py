"""Where a single run's time goes (issue 12): ``python -m benchmarks.step_overhead``.

On the benchmark workload (ex1-feasible, rate form, the flat vector field), 2,000 Dopri8 steps of
13 evaluations each, measured in one process:

- ``bare_loop``: the 13 evaluations of a step as a plain ``fori_loop`` (each feeds the next);
- ``stage_buffer_loop``: the same evaluations in a hand-written Runge-Kutta step that keeps the
  stages in a (13, n) buffer and forms each stage's input as ``z + h a_j . K`` (the structure of
  diffrax's stage loop);
- ``diffrax_fixed_step``: ``diffeqsolve`` with Dopri8 at a constant step (no step control, no
  events, one save point), the real vector field;
- ``diffrax_trivial_field``: the same solve of ``dz/dt = -z + sin t`` on a state of the same size:
  diffrax's own work per step.

Writes ``benchmarks/results/step-overhead.json`` (microseconds per step, the best of 3).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "step-overhead.json"
STEPS, STAGES, H = 2000, 13, 1e-5


def _best(fn, *args, repeats=3):
    import jax

    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    import diffrax
    import jax
    import jax.numpy as jnp

    from ctrljax.io import atomic_write_text

    from .common import machine_info, make_workload

    w = make_workload("ex1-feasible", 0.5)
    loop, args = w.loop, w.args
    z0 = jnp.asarray(w.z0)
    f = loop.flat_vector_field
    A = jnp.asarray(np.tril(np.random.default_rng(0).uniform(0.0, 0.1, (STAGES, STAGES)), -1))

    def bare(z0):
        return jax.lax.fori_loop(0, STEPS * STAGES, lambda i, z: z + 1e-9 * f(i * 1e-9, z, args), z0)

    def stage_buffer(z0):
        def step(i, z):
            def stage(j, ks):
                return ks.at[j].set(f(i * H, z + H * A[j] @ ks, args))
            ks = jax.lax.fori_loop(0, STAGES, stage, jnp.zeros((STAGES,) + z.shape))
            return z + H * jnp.sum(ks, 0) / STAGES
        return jax.lax.fori_loop(0, STEPS, step, z0)

    def solve(z0, field, a):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(field), diffrax.Dopri8(), 0.0, STEPS * H, H, z0, args=a,
                                  saveat=diffrax.SaveAt(t1=True), stepsize_controller=diffrax.ConstantStepSize(),
                                  max_steps=STEPS + 10, throw=False)
        return sol.ys

    cases = {
        "bare_loop": jax.jit(bare),
        "stage_buffer_loop": jax.jit(stage_buffer),
        "diffrax_fixed_step": jax.jit(lambda z: solve(z, f, args)),
        "diffrax_trivial_field": jax.jit(lambda z: solve(z, lambda t, y, a: -y + jnp.sin(t), None)),
    }
    res = {"doc": __doc__, "machine": machine_info(), "steps": STEPS, "stages": STAGES, "state_size": int(z0.shape[0]),
           "us_per_step": {}}
    for name, fn in cases.items():
        res["us_per_step"][name] = _best(fn, z0) / STEPS * 1e6
        print(f"{name}: {res['us_per_step'][name]:.1f} us per step", flush=True)
    u = res["us_per_step"]
    res["us_per_evaluation_bare"] = u["bare_loop"] / STAGES
    res["us_per_evaluation_in_diffrax"] = (u["diffrax_fixed_step"] - u["diffrax_trivial_field"]) / STAGES
    res["in_diffrax_over_bare"] = res["us_per_evaluation_in_diffrax"] / res["us_per_evaluation_bare"]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT, json.dumps(res, indent=1) + "\n")
    print(f"evaluation: {res['us_per_evaluation_bare']:.2f} us bare, {res['us_per_evaluation_in_diffrax']:.2f} us inside "
          f"diffrax's stage loop ({res['in_diffrax_over_bare']:.1f}x); wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
