"""ctrljax on a small CPU: default threads vs one pinned core vs one host device per core
(issue 12): ``python -m benchmarks.cpu_threads``.

XLA:CPU runs independent kernels of one program concurrently on its thread pool; the vector field's
kernels are tiny, so on few cores the synchronisation can cost more than it gains. Each
configuration runs in its own subprocess (the thread pool and the host devices are fixed when JAX
starts):

- ``default``: as a user starts it (all cores visible, one CPU device);
- ``pinned``: the process restricted to one core (``os.sched_setaffinity`` before JAX starts: XLA
  sizes its pool from the affinity mask), as ``taskset -c 0`` does;
- ``devices``: one host device per core (``--xla_force_host_platform_device_count``), the batch
  sharded over them as ``ctrljax sweep --devices N`` does (single runs use one device).

Workload: the benchmark's (ex1-feasible, rate form, 0.5 s, Dopri8 at rtol 1e-9); a single run and a
vmapped batch of 64 (gamma, delta, l scaled by factors in [0.95, 1.05]); warm times, best of 3,
process CPU time over the same calls. The numba RK loop (one thread) runs in this process.
Writes ``benchmarks/results/cpu-threads.json``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "cpu-threads.json"
BATCH, HORIZON = 64, 0.5

CHILD = r"""
import json, os, sys, time
mode = sys.argv[1]
if mode == "pinned":
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
import jax, jax.numpy as jnp, numpy as np
import ctrljax
from benchmarks.common import make_workload
B, H = int(sys.argv[2]), float(sys.argv[3])
w = make_workload("ex1-feasible", H)

def best(fn, *a):
    jax.block_until_ready(fn(*a))
    out = None
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(*a))
        r = (time.perf_counter() - t0, time.process_time() - c0)
        out = r if out is None or r[0] < out[0] else out
    return out

single = jax.jit(lambda p: ctrljax.solve_closed_loop(w.loop, p, w.ts).num_steps)
ws, cs = best(single, w.params)
rng = np.random.default_rng(0)
P = {k: jnp.broadcast_to(v, (B,) + v.shape) for k, v in w.params.items()}
for k in ("gamma", "delta", "l"):
    P[k] = P[k] * jnp.asarray(rng.uniform(0.95, 1.05, (B,) + (1,) * w.params[k].ndim))
ts = w.ts
if mode == "devices" and len(jax.devices()) > 1:
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as S
    mesh = Mesh(np.asarray(jax.devices()), ("b",))
    P, ts = jax.device_put(P, NamedSharding(mesh, S("b"))), jax.device_put(ts, NamedSharding(mesh, S()))
batch = jax.jit(jax.vmap(lambda p: ctrljax.solve_closed_loop(w.loop, p, ts).num_steps))
wb, cb = best(batch, P)
print(json.dumps({"mode": mode, "visible_cores": len(os.sched_getaffinity(0)), "devices": len(jax.devices()),
                  "single_wall_s": ws, "single_cpu_s": cs, "batch": B, "batch_wall_s": wb, "batch_cpu_s": cb,
                  "steps_single": int(single(w.params))}))
"""


def child(mode: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("XLA_FLAGS", None)
    if mode == "devices":
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={len(os.sched_getaffinity(0))}"
    proc = subprocess.run([sys.executable, "-c", CHILD, mode, str(BATCH), str(HORIZON)], cwd=ROOT, env=env,
                          capture_output=True, text=True, check=True)
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    r["single_cores_used"] = r["single_cpu_s"] / r["single_wall_s"]
    r["batch_cores_used"] = r["batch_cpu_s"] / r["batch_wall_s"]
    r["batch_per_trajectory_s"] = r["batch_wall_s"] / BATCH
    r["batch_per_trajectory_per_core_s"] = r["batch_cpu_s"] / BATCH
    return r


def main(argv=None) -> int:
    from ctrljax.io import atomic_write_text

    from .common import machine_info, make_workload
    from .contenders import NumbaRK

    rk = NumbaRK(make_workload("ex1-feasible", HORIZON))  # compiles (or loads numba's cache)
    rk.run()
    t = []
    for _ in range(3):
        t0 = time.perf_counter()
        rk.run()
        t.append(time.perf_counter() - t0)
    numba_s = min(t)
    res = {"doc": __doc__, "machine": machine_info(), "horizon_s": HORIZON, "batch": BATCH,
           "numba_rk_loop_s": numba_s, "modes": {}}
    for mode in ("default", "pinned", "devices"):
        r = child(mode)
        r["single_per_core_over_numba"] = r["single_cpu_s"] / numba_s
        r["single_wall_over_numba"] = r["single_wall_s"] / numba_s
        r["batch_per_trajectory_per_core_speedup_vs_numba"] = numba_s / r["batch_per_trajectory_per_core_s"]
        res["modes"][mode] = r
        print(f"{mode}: single {r['single_wall_s']:.3f} s wall ({r['single_cores_used']:.2f} cores), batch {BATCH}: "
              f"{1e3 * r['batch_per_trajectory_s']:.1f} ms per trajectory ({r['batch_cores_used']:.2f} cores); "
              f"numba {numba_s * 1e3:.1f} ms", flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT, json.dumps(res, indent=1) + "\n")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
