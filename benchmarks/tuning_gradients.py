"""Gradient cost of the tuning objective: RecursiveCheckpointAdjoint vs ForwardMode.

    .venv/bin/python benchmarks/tuning_gradients.py --config sweeps/tune_ex1_feasible.toml \
        --t1 0.5 --batch 2 --repeat 3 --out /tmp/tuning_gradients.json

For the tuning objective (the same function `ctrljax tune` differentiates: a vmapped batch of
closed-loop solves, weighted terms) it measures, per adjoint:
trace+compile time, run time (median of --repeat after a warm-up), XLA's temp-buffer size of the
compiled program (``memory_analysis``; the working memory of the solve + derivative), and the
ratio gradient time / forward time (forward = the objective alone, default adjoint, no derivative).
The forward gradient is ``jax.jacfwd`` through ``diffrax.ForwardMode`` (one tangent per trainable
entry, vmapped); the reverse one is ``jax.grad`` through ``RecursiveCheckpointAdjoint``, twice: with
diffrax's default number of checkpoints (the backward pass recomputes the steps between them) and
with one checkpoint per step (``reverse-every-step``, the tuner's reverse mode: checkpoints = 1.25 x the
most steps a training scenario takes, so nothing is recomputed). Each gradient is compared with the forward one
(``vs_forward``: ||g - g_forward|| / ||g_forward||): the recomputed backward pass is a differently
compiled program, and the reverse gradient is right only where it repeats the forward steps (on the
rate form (2) of the examples it does since commit c612e2b, on the closed form (3) it does not:
``benchmarks/recomputation.py``, docs/tuning.md "Is the gradient right?"). Records the code that
measured it (``code``).
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ctrljax  # noqa: E402,F401
from ctrljax import tuning as T  # noqa: E402
from ctrljax.io import atomic_write_text  # noqa: E402


def _timed_compile(fn, *args):
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    mem = compiled.memory_analysis()
    temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
    return compiled, t1 - t0, t2 - t1, temp


def _run(compiled, args, repeat):
    jax.block_until_ready(compiled(*args))  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


LABELS = ("forward", "reverse", "reverse-every-step")


def measure(doc: dict, repeat: int, labels=LABELS) -> dict:
    out = {}
    fwd_time = None
    # results under "forward" / "reverse" / "reverse-every-step"; the plain objective under "objective"
    for label in labels:
        adjoint = label.split("-")[0]
        d = copy.deepcopy(doc)
        d["tune"]["adjoint"] = adjoint
        setup = T.build_setup(d)
        prob = T.Problem(setup)
        if adjoint == "reverse":   # "reverse": diffrax's default checkpoints; "reverse-every-step": the tuner's
            prob.auto_checkpoints = False
            if label == "reverse-every-step":
                prob._size_checkpoints(max(out["objective"]["num_steps"]))
        z = jnp.asarray(prob.reparam.init_z())
        batch = prob.batches["train"]
        st = prob.static
        common = (prob.lower, prob.upper_safe, prob.box, batch, prob.ts, prob.weights, prob.norm)

        def obj(z, lower, upper, box, batch, ts, w, n):
            return T.objective._batch_objective(z, lower, upper, box, batch, ts, w, n, st)[0]

        if adjoint == "forward":
            grad = lambda z, *a: jax.jacfwd(obj)(z, *a)  # noqa: E731
        else:
            grad = lambda z, *a: jax.grad(obj)(z, *a)  # noqa: E731
        if fwd_time is None:
            # forward objective alone (its adjoint setting does not matter without a derivative)
            c, tr, co, mem = _timed_compile(obj, z, *common)
            med, times = _run(c, (z, *common), repeat)
            raw = jax.jit(lambda p: jax.vmap(lambda q: ctrljax.solve_closed_loop(prob.loop, q, prob.ts).num_steps)(p))(batch)
            fwd_time = med
            out["objective"] = dict(trace_s=tr, compile_s=co, run_s=med, runs_s=times, temp_bytes=mem,
                                  num_steps=np.asarray(raw).tolist())
        c, tr, co, mem = _timed_compile(grad, z, *common)
        med, times = _run(c, (z, *common), repeat)
        g = np.asarray(c(z, *common))
        out[label] = dict(trace_s=tr, compile_s=co, run_s=med, runs_s=times, temp_bytes=mem,
                          grad_over_forward=med / fwd_time, grad_norm=float(np.linalg.norm(g)), grad=g.tolist(),
                          checkpoints=prob.static.checkpoints if adjoint == "reverse" else None)
        if "forward" in out:
            g_fwd = np.asarray(out["forward"]["grad"])
            out[label]["vs_forward"] = float(np.linalg.norm(g - g_fwd) / np.linalg.norm(g_fwd))
    out["n_trainable"] = int(prob.reparam.size)
    out["batch"] = int(prob.batch_size("train"))
    out["t1"] = float(setup.cfg.options.t1)
    out["rtol"], out["atol"] = setup.cfg.options.rtol, setup.cfg.options.atol
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="sweeps/tune_ex1_feasible.toml")
    ap.add_argument("--t1", type=float, default=0.5)
    ap.add_argument("--batch", type=int, default=2, help="training scenarios (nominal + random)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=None)
    ap.add_argument("--gradients", nargs="+", choices=LABELS, default=list(LABELS),
                    help="which gradients to time (without forward: no vs_forward)")
    args = ap.parse_args(argv)
    doc = T.parse_tune_config(args.config)
    doc = copy.deepcopy(doc)
    doc.setdefault("tune", {})["t1"] = args.t1
    sc = doc.setdefault("scenarios", {})
    sc["include_nominal"] = True
    sc["n_train"] = max(args.batch - 1, 0)
    sc["n_val"] = 1
    res = measure(doc, args.repeat, args.gradients)
    res["config"] = args.config
    res["gradients"] = list(args.gradients)
    from benchmarks.common import code_provenance

    res["code"] = code_provenance()
    res["cpu_count"] = __import__("os").cpu_count()
    try:
        res["loadavg_1min"] = __import__("os").getloadavg()[0]
    except OSError:
        pass
    print(json.dumps({k: v for k, v in res.items()}, indent=1, default=float))
    if args.out:
        atomic_write_text(Path(args.out), json.dumps(res, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
