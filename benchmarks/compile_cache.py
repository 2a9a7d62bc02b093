"""Does JAX's persistent compilation cache spare a new process the compile of the solve?
``python -m benchmarks.compile_cache [--repeats 2]`` → ``benchmarks/results/compile-cache.json``.

Every ``ctrljax simulate`` (CLI or Python) in a fresh process traces and compiles its solve anew
(~10 s on 2 cores), while the run itself at a short horizon takes a fraction of that. JAX can keep
compiled programs on disk (``JAX_COMPILATION_CACHE_DIR``), but it does not cache a program with host
callbacks, and diffrax's input checks (``eqx.error_if`` on traced t0/t1/dt0/saveat.ts) are host
callbacks under equinox's default ``EQX_ON_ERROR=raise``. With ``EQX_ON_ERROR=nan`` they compile
as selects (a check that fired would give NaN; ctrljax validates those inputs in Python before the
solve), and the solve can be cached. ``tests/conftest.py`` uses this for the test suite.

Each row is one fresh Python process that imports ctrljax and times its first
``ctrljax.simulate(EXAMPLE, t1=T1)`` (trace + compile + run + metrics), in this order, ``--repeats``
rounds: the default environment; ``EQX_ON_ERROR=nan`` without a cache (the mode's own cost); the
cache in a new folder (cold: compiles and writes it); the same folder again (warm: reads it).
Results (cost and steps) are compared across the rows: the cached program is the same program.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ctrljax.io import atomic_write_text

from .common import machine_info

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "compile-cache.json"
EXAMPLE, T1 = "ex1-feasible", 0.2

CHILD = f"""
import json, time
t0 = time.perf_counter()
import ctrljax
t1 = time.perf_counter()
res = ctrljax.simulate({EXAMPLE!r}, t1={T1})
t2 = time.perf_counter()
print(json.dumps(dict(import_s=t1 - t0, first_simulate_s=t2 - t1, status=res.status,
                      num_steps=int(res.metrics["num_steps"]), ISE_normalised=[o["ISE_normalised"] for o in res.metrics["outputs"]])))
"""


def child(env_changes: dict) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "EQX_ON_ERROR")}
    env.update(env_changes)
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, cwd=ROOT, check=True)
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["process_s"] = time.perf_counter() - t
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    rows = []
    for r in range(a.repeats):
        with tempfile.TemporaryDirectory(prefix="ctrljax-compile-cache-") as cache:
            for mode, env in (("default", {}), ("nan, no cache", {"EQX_ON_ERROR": "nan"}),
                              ("nan, cache cold", {"EQX_ON_ERROR": "nan", "JAX_COMPILATION_CACHE_DIR": cache}),
                              ("nan, cache warm", {"EQX_ON_ERROR": "nan", "JAX_COMPILATION_CACHE_DIR": cache})):
                row = dict(mode=mode, round=r, **child(env))
                print(f"{mode:16s} first simulate {row['first_simulate_s']:6.2f} s  process {row['process_s']:6.2f} s  "
                      f"{row['status']} {row['num_steps']} steps", flush=True)
                rows.append(row)
    same = len({(x["num_steps"], tuple(x["ISE_normalised"])) for x in rows}) == 1
    best = {m: min(x["first_simulate_s"] for x in rows if x["mode"] == m) for m in dict.fromkeys(x["mode"] for x in rows)}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    doc = dict(doc=__doc__, **machine_info(), commit=commit, example=EXAMPLE, t1=T1, repeats=a.repeats, rows=rows, best_first_simulate_s=best,
               same_result_in_every_row=same, warm_over_default=best["nan, cache warm"] / best["default"])
    atomic_write_text(a.out, json.dumps(doc, indent=1))
    print(json.dumps(best, indent=1), "same result in every row:", same)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
