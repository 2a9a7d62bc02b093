"""How much memory does reverse mode's one checkpoint per step cost, per step and scenario? (issue 16)

    python -m benchmarks.checkpoint_memory [--configs sweeps/tune_ex1_feasible.toml sweeps/tune_ex2.toml] [--solvers example tsit5]
                                           [--checkpoints 1000 3000] [--out benchmarks/results/checkpoint-memory.json]

The tuner's reverse mode (``adjoint = "reverse"``, ``checkpoints = 0``) keeps one solver state per
step so that its backward pass recomputes nothing (docs/tuning.md, "Is the gradient right?"). Its
working memory therefore grows with the steps a training scenario takes, which at 20 s are
10^5 or more. This compiles (does not run) the tuner's gradient, ``value_and_grad`` of the
config's training batch on its own model, at two numbers of checkpoints and reads XLA's temp
buffer size (``memory_analysis``): the slope is the memory per checkpoint, divided by the batch
size the memory per checkpoint per scenario. The horizon does not enter the compiled program
(``t1`` is data), so a short one is used. For comparison: forward mode's temp buffer at the same
point (no per-step storage) and the size of the solver's flat state. The loop's stops are checked in the
step-size controller, not as a ``diffrax.Event`` (whose dense output diffrax would keep in every
checkpoint: ``checkpoint-memory-event.json`` is this script's measurement from before commit 5702ddb,
with the event). The measured slope times the
steps of the 20 s runs (benchmarks/results/gradient-horizon.json, the tuning runs) is the memory a
20 s reverse-mode gradient needs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ctrljax import tuning as T  # noqa: E402
from ctrljax.io import atomic_write_text  # noqa: E402
from ctrljax.tuning import objective as O  # noqa: E402

from benchmarks.common import code_provenance, machine_info  # noqa: E402
from benchmarks.tuning_gradients import _timed_compile  # noqa: E402


def _temp_bytes(prob, z) -> tuple[int, float]:
    """XLA's temp buffer of the tuner's compiled gradient (``objective.value_and_grad`` on the
    training batch), and the trace + compile time."""
    *data, static = prob.args("train", gradient=True)
    _, trace_s, compile_s, temp = _timed_compile(lambda zz, *a: O.value_and_grad(zz, *a, static), z, *data)
    return int(temp), trace_s + compile_s


def measure(config: str, checkpoints: list[int], t1: float, solver: str | None = None) -> dict:
    doc = T.parse_tune_config(config)
    doc["tune"].update(t1=t1, cma_evaluations=0)
    if solver is not None:
        doc["tune"]["solver"] = solver
    rows = {}
    for adjoint in ("reverse", "forward"):
        doc["tune"]["adjoint"] = adjoint
        prob = T.Problem(T.build_setup(doc))
        z = jnp.asarray(prob.reparam.init_z())
        if adjoint == "forward":
            rows["forward"] = dict(zip(("temp_bytes", "compile_s"), _temp_bytes(prob, z)))
            continue
        rows["reverse"] = []
        for ck in checkpoints:
            prob.static = dataclasses.replace(prob.static, checkpoints=ck)
            temp, wall = _temp_bytes(prob, z)
            rows["reverse"].append(dict(checkpoints=ck, temp_bytes=temp, compile_s=wall))
        batch = prob.batch_size("train")
        params = prob.loop.prepare(jax.tree_util.tree_map(lambda a: a[0], prob.batches["train"]))
        y0 = prob.loop.initial_state(params)
        state_floats = int(prob.loop.layout(y0).pack(y0).size)
    a, b = rows["reverse"][0], rows["reverse"][-1]
    per_checkpoint = (b["temp_bytes"] - a["temp_bytes"]) / (b["checkpoints"] - a["checkpoints"])
    return dict(config=config, solver=prob.loop.options.solver, batch=batch, trainable_entries=int(prob.reparam.size), state_floats=state_floats,
                bytes_per_checkpoint=per_checkpoint, bytes_per_checkpoint_per_scenario=per_checkpoint / batch,
                state_bytes=8 * state_floats, **rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", nargs="+", default=["sweeps/tune_ex1_feasible.toml", "sweeps/tune_ex2.toml"])
    ap.add_argument("--checkpoints", type=int, nargs=2, default=[1000, 3000])
    ap.add_argument("--solvers", nargs="+", default=["example"],
                    help="solvers to measure ('example': the example's own); a diffrax.Event would add the dense "
                         "output of a step, which grows with the solver's stages (checkpoint-memory-event.json)")
    ap.add_argument("--t1", type=float, default=0.2, help="horizon of the compiled problem (data: does not change the program)")
    ap.add_argument("--out", default="benchmarks/results/checkpoint-memory.json")
    a = ap.parse_args(argv)
    rows, t0, code = [], time.perf_counter(), code_provenance()
    for config, solver in ((c, v) for c in a.configs for v in a.solvers):
        r = measure(config, a.checkpoints, a.t1, None if solver == "example" else solver)
        rows.append(r)
        print(f"{config} ({r['solver']}): {r['bytes_per_checkpoint_per_scenario'] / 1e3:.1f} kB per checkpoint per scenario "
              f"(flat state {r['state_floats']} floats = {r['state_bytes']} B); forward mode temp "
              f"{r['forward']['temp_bytes'] / 1e6:.1f} MB", flush=True)
        atomic_write_text(Path(a.out), json.dumps(dict(
            checkpoints=a.checkpoints, t1=a.t1, code=code, machine=machine_info(), wall_s=time.perf_counter() - t0, rows=rows), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
