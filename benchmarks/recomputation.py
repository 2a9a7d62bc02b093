"""Does reverse mode's backward pass repeat the forward steps? ``python -m benchmarks.recomputation``.

``RecursiveCheckpointAdjoint`` stores ``checkpoints`` solver states in the forward pass; with fewer
checkpoints than steps its backward pass recomputes the steps between them, in a differently
compiled program. If that program repeats the forward steps exactly, the gradient does not depend on
the number of checkpoints; if it takes other steps (other accept/reject decisions, another step
sequence), the gradient is that of a solve that was never made.

Per workload (example, hysteresis form, horizon) this measures the Jacobian of three losses
(``LOSSES``: ISE_normalised and the control energy at t1, the observer's output on the save grid)
with respect to scales of the gains gamma, delta and m by ``jax.jacrev`` through
``RecursiveCheckpointAdjoint`` with diffrax's default checkpoints (O(sqrt(max_steps)), max_steps =
200,000 here), with 7 checkpoints, and with one per step (nothing recomputed), and by ``jax.jacfwd``
through ``ForwardMode``; and their differences from the every-step Jacobian (bitwise equal or not,
and per loss ``|a - b|/|b|`` of its gradient, the largest over the losses in ``rel``).

``--ablate`` repeats the closed form (3) with parts of ``ctrljax.closed_loop.MemoryRefresh.step``
removed, each in its own process (the solve is traced once per process): ``no-threshold`` counts every
overshoot of v at the probes as a turning point (no rounding-noise threshold), ``no-turning`` drops
the turning-point error estimate altogether (u's error is zero; only the memory refresh is left).
These change the solution, so they say which part the recomputation's difference needs, not what
the default computes. Writes ``benchmarks/results/recomputation.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "recomputation.json"
WORKLOADS = ("ex1-feasible:rate:1.0", "ex1-feasible:closed-form:1.0", "ex2:rate:0.5", "ex2:closed-form:1.0")
ABLATIONS = ("no-threshold", "no-turning")
MAX_STEPS, FEW = 200_000, 7
#: the losses differentiated (rows of the Jacobian), each summed over the outputs
LOSSES = ("int (e/mu)^2 dt (ISE_normalised)", "int v^2 dt (control energy)", "sum of y_hat^2 on the save grid")


def _patch(mode: str) -> None:
    """The ablation ``mode`` of ``MemoryRefresh.step`` (module docstring), by replacing its inputs, not
    its code: ``no-threshold`` makes the rounding-noise estimate zero (its tangent is built from the
    state's ulps), ``no-turning`` zeroes the error of u that the step reports."""
    import jax.numpy as jnp

    import ctrljax.closed_loop as cl

    if mode == "no-threshold":
        cl._ulp = lambda z: jnp.zeros_like(z)
        return
    original = cl.MemoryRefresh.step

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        y1, y_error, dense_info, solver_state, result = original(self, terms, t0, t1, y0, args, solver_state, made_jump)
        return y1, y_error.at[args[2].span("u")].set(0.0), dense_info, solver_state, result

    cl.MemoryRefresh.step = step


def measure(spec: str, ablation: str = "none") -> dict:
    import diffrax
    import jax
    import jax.numpy as jnp
    import numpy as np

    import ctrljax
    from ctrljax.simulate import make_loop, solve_closed_loop

    if ablation != "none":
        _patch(ablation)
    example, hysteresis, t1 = spec.split(":")
    t1 = float(t1)
    cfg = ctrljax.load_config(example).with_overrides([], hysteresis=hysteresis, t1=t1, n_save=31)
    loop, p0 = make_loop(cfg), {k: jnp.asarray(v) for k, v in cfg.params.items()}
    ts = jnp.linspace(0.0, t1, 31)

    def loss(theta, adjoint):
        p = dict(p0, gamma=p0["gamma"] * theta[0], delta=p0["delta"] * theta[1], m=p0["m"] * theta[2])
        raw = solve_closed_loop(loop, p, ts, adjoint=adjoint, max_steps=MAX_STEPS)
        cost = jnp.sum(raw.y_end.cost, axis=0)   # per integral of COST_NAMES, summed over the outputs
        return jnp.stack([cost[2], cost[3], jnp.sum(raw.ys.x_hat[..., 0] ** 2)]), raw.num_steps

    theta = jnp.ones(3)
    steps = int(jax.jit(lambda th: loss(th, diffrax.RecursiveCheckpointAdjoint())[1])(theta))
    every = int(1.25 * steps) + 1
    grads, seconds = {}, {}
    for label, make in (("forward", lambda: diffrax.ForwardMode()),
                        ("default", lambda: diffrax.RecursiveCheckpointAdjoint()),
                        (f"{FEW}", lambda: diffrax.RecursiveCheckpointAdjoint(checkpoints=FEW)),
                        ("every step", lambda: diffrax.RecursiveCheckpointAdjoint(checkpoints=every))):
        d = jax.jacfwd if label == "forward" else jax.jacrev
        t0 = time.perf_counter()
        grads[label] = np.asarray(jax.jit(d(lambda th, a=make(): loss(th, a)[0]))(theta))
        seconds[label] = time.perf_counter() - t0
        print(f"  {spec} [{ablation}] {label}: {grads[label]} ({seconds[label]:.0f} s with compile)", flush=True)
    ref = grads["every step"]
    # per loss (row of the Jacobian): |a - b| / |b|; the largest over the losses is the cell
    rel = lambda a: float(np.max(np.linalg.norm(a - ref, axis=1) / np.linalg.norm(ref, axis=1)))
    return {"workload": spec, "ablation": ablation, "steps": steps, "every_step_checkpoints": every, "losses": list(LOSSES),
            "gradients": {k: v.tolist() for k, v in grads.items()},
            "vs_every_step": {k: {"bitwise": bool(np.array_equal(v, ref)), "rel": rel(v),
                                  "rel_per_loss": (np.linalg.norm(v - ref, axis=1) / np.linalg.norm(ref, axis=1)).tolist()}
                              for k, v in grads.items() if k != "every step"},
            "seconds_with_compile": seconds}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.recomputation", description=__doc__.split("\n")[0])
    ap.add_argument("--workloads", nargs="+", default=list(WORKLOADS), help="EXAMPLE:HYSTERESIS:T1")
    ap.add_argument("--ablate", nargs="*", default=list(ABLATIONS), help="ablations of the closed form, on ex1-feasible at 1 s")
    ap.add_argument("--one", help=argparse.SUPPRESS)       # internal: one workload in this process, JSON to stdout
    ap.add_argument("--ablation", default="none", help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    if a.one:
        print("RESULT " + json.dumps(measure(a.one, a.ablation)))
        return 0
    from benchmarks.common import code_provenance, machine_info
    from ctrljax.io import atomic_write_text

    jobs = [(w, "none") for w in a.workloads] + [("ex1-feasible:closed-form:1.0", m) for m in a.ablate]
    rows, t0 = [], time.perf_counter()
    for spec, ablation in jobs:   # one process each: the solve is traced once per process (and patched in ablations)
        out = subprocess.run([sys.executable, "-m", "benchmarks.recomputation", "--one", spec, "--ablation", ablation],
                             cwd=ROOT, capture_output=True, text=True)
        lines = [line for line in out.stdout.splitlines() if line.startswith("RESULT ")]
        if out.returncode or not lines:
            raise SystemExit(f"{spec} [{ablation}] failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}")
        rows.append(json.loads(lines[-1][len("RESULT "):]))
        r = rows[-1]
        said = lambda v: "bitwise equal" if v["bitwise"] else f"{v['rel']:.1e}"
        print(f"{spec} [{ablation}] {r['steps']:,} steps: " + "; ".join(
            f"{k} vs every step {said(v)}" for k, v in r["vs_every_step"].items()), flush=True)
    atomic_write_text(a.out, json.dumps({"doc": __doc__, "max_steps": MAX_STEPS, "few_checkpoints": FEW, "machine": machine_info(),
                                         "code": code_provenance(), "wall_s": time.perf_counter() - t0, "rows": rows}, indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
