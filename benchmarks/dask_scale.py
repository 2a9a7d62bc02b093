"""Sweeps in process vs on a Dask LocalCluster (issue 14): ``python -m benchmarks.dask_scale``.

Runs a cut of the ready Monte Carlo sweep (``sweeps/mc_ex1_feasible_ic.toml``: its axes, the
first ``--samples`` Latin-hypercube draws of its seed, horizon ``--t1``) in process and with
``--dask local:N``, both from a fresh process state (the first chunk of each includes its
compilation), measures the per-task scheduling overhead of the cluster with no-op tasks that
return a chunk-sized result, and extrapolates to 1,000,000 runs of 20 s from the measured cost
per solver step and lane and the step count of a default 20 s run (results-table.json).
Writes ``benchmarks/results/dask-scale.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "dask-scale.json"


def _doc(samples: int, t1: float, chunk: int) -> dict:
    doc = tomllib.loads((ROOT / "sweeps" / "mc_ex1_feasible_ic.toml").read_text())
    doc["sweep"].update(samples=samples, chunk=chunk, trajectories=False)
    doc["set"].update(t1=t1, n_save=201)
    return doc


def _timed_sweep(doc, out: Path, client=None) -> dict:
    from ctrljax.sweep import run_sweep

    start = time.perf_counter()
    ds = run_sweep(doc, out, progress=False, plots=False, _print=False, client=client)
    wall = time.perf_counter() - start
    summary = json.loads((out / "summary.json").read_text())
    chunks = summary["timing"]["chunk_wall_s"]
    return {"wall_s": wall, "runs": int(ds.sizes["run"]), "runs_per_s": ds.sizes["run"] / wall,
            "chunk_wall_s": chunks, "steps": ds["num_steps"].values.tolist(),
            "ok": int((ds["status"].values == 0).sum())}


def _noop_overhead(client, result_bytes: int, n: int = 200) -> dict:
    payload = np.zeros(result_bytes // 8)

    def task(i, payload=payload):
        return payload

    start = time.perf_counter()
    for i in range(20):                      # one at a time: the round-trip latency
        client.submit(task, i, pure=False).result()
    latency = (time.perf_counter() - start) / 20
    start = time.perf_counter()
    futures = [client.submit(task, i, pure=False) for i in range(n)]
    client.gather(futures)
    pipelined = (time.perf_counter() - start) / n
    return {"latency_s": latency, "pipelined_per_task_s": pipelined, "result_bytes": result_bytes, "tasks": n}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--t1", type=float, default=2.0)
    ap.add_argument("--chunk", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from ctrljax.cluster import connect
    from ctrljax.io import atomic_write_text

    doc = _doc(args.samples, args.t1, args.chunk)
    with tempfile.TemporaryDirectory() as tmp:
        inproc = _timed_sweep(doc, Path(tmp) / "inproc")
        start = time.perf_counter()
        with connect(f"local:{args.workers}") as client:
            startup = time.perf_counter() - start
            dask = _timed_sweep(doc, Path(tmp) / "dask", client=client)
            chunk_file = next((Path(tmp) / "dask" / "chunks").iterdir())
            overhead = _noop_overhead(client, chunk_file.stat().st_size)
        from ctrljax.sweep import load_results

        a, b = load_results(Path(tmp) / "inproc"), load_results(Path(tmp) / "dask")
        differ = [v for v in list(a.data_vars) + list(a.coords)
                  if not (np.array_equal(a[v].values, b[v].values, equal_nan=True) if a[v].dtype.kind in "fc"
                          else np.array_equal(a[v].values, b[v].values))]
    steps = np.asarray(inproc["steps"], dtype=float)
    # cost per solver step and lane, from the in-process chunks after the first (which compiles)
    later = inproc["chunk_wall_s"][1:]
    n_chunks = len(inproc["chunk_wall_s"])
    per_chunk_steps = [steps[k * args.chunk:(k + 1) * args.chunk] for k in range(n_chunks)]
    # a vmapped adaptive solve runs until its slowest lane is done: charge each chunk its max steps x lanes
    lane_steps = [float(s.max()) * args.chunk for s in per_chunk_steps[1:]]
    s_per_lane_step = float(np.sum(later) / np.sum(lane_steps)) if later else math.nan
    results = json.loads((ROOT / "benchmarks" / "results" / "results-table.json").read_text())
    default = next(r for r in results["rows"] if r["group"] == "default" and r["case"].startswith("ex1-feasible") and "oracle" not in r["case"])
    steps_20s = default["num_steps"]
    core_hours = 1e6 * steps_20s * s_per_lane_step / 3600
    doc_out = {
        "config": "sweeps/mc_ex1_feasible_ic.toml", "samples": args.samples, "t1": args.t1, "chunk": args.chunk,
        "workers": args.workers, "cpu_count": os.cpu_count(),
        "datasets_identical": not differ, "variables_that_differ": differ,
        "in_process": inproc, "dask_local": dask, "cluster_startup_s": startup, "noop_tasks": overhead,
        "estimate_1e6_runs_20s": {
            "steps_per_run_20s": steps_20s, "source": f"results-table.json, case {default['case']!r}",
            "s_per_lane_step": s_per_lane_step, "core_hours": core_hours,
            "hours_on_1000_cores": core_hours / 1000,
            "note": "one lane of a vmapped chunk per core; the chunk runs as long as its slowest lane",
        },
    }
    atomic_write_text(OUT, json.dumps(doc_out, indent=2) + "\n")
    print(json.dumps({k: v for k, v in doc_out.items() if k not in ("in_process", "dask_local")}, indent=2))
    print(f"in process: {inproc['runs_per_s']:.3f} runs/s ({inproc['wall_s']:.1f} s); "
          f"local:{args.workers}: {dask['runs_per_s']:.3f} runs/s ({dask['wall_s']:.1f} s, + {startup:.1f} s cluster start)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
