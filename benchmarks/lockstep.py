"""Lock-step waste of vmapped adaptive solves (issue 12, item 4): ``python -m benchmarks.lockstep``.

A chunk of a sweep is one vmapped ``diffeqsolve``: its while loop runs until the slowest lane has
finished, and every lane pays for every iteration (finished lanes are masked, not skipped). The
useful work of a chunk is the sum of its lanes' own accepted-plus-rejected step counts; what it
costs is ``chunk x`` its largest count. The waste is 1 - useful / cost.

Runs a cut of the ready Monte Carlo sweep ``sweeps/mc_ex1_feasible_ic.toml`` (its axes and seed,
the first ``--samples`` draws, horizon ``--t1``), and from the per-run step counts (a lane's count
does not depend on which lanes share its chunk) evaluates the waste of

- the sweep's own order (chunks of consecutive runs, as run);
- chunks formed after sorting by a cheap predictor of the cost known before the solve: the
  initial funnel ratio max_m |e_m(0)| / mu0 (a run that starts near the funnel edge is stiff);
- chunks formed after sorting by the measured counts (the best any ordering can do),

- re-batching (estimated, not implemented): a first pass with max_steps = 2x the median count,
  the runs that need more restarted together in a second pass (:func:`two_pass`),

each for chunks of 8, 16, 32 (the ready config's) and ``--chunk`` runs.

Writes ``benchmarks/results/lockstep.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "lockstep.json"


def waste(steps: np.ndarray, chunk: int, order=None) -> dict:
    """Waste of chunks of ``chunk`` consecutive runs of ``steps[order]`` (the last one padded with
    copies of its first run, as ``ctrljax.sweep`` pads, so it pays for its lanes like a full chunk)."""
    s = np.asarray(steps, dtype=float)[order if order is not None else slice(None)]
    useful = cost = 0.0
    per = []
    for k in range(0, len(s), chunk):
        c = s[k:k + chunk]
        pad = np.full(chunk - len(c), c[0])
        lanes = np.concatenate([c, pad])
        per.append(1.0 - lanes.sum() / (chunk * lanes.max()))
        useful += c.sum()
        cost += chunk * lanes.max()
    return {"waste": 1.0 - useful / cost, "per_chunk": per, "speedup_if_no_waste": cost / useful}


def two_pass(steps: np.ndarray, chunk: int, budget: float) -> dict:
    """Cost of re-batching (not implemented in ``ctrljax.sweep``; estimated from the measured counts):
    every chunk runs with max_steps = ``budget``; the runs that need more start again from t = 0 in a
    second pass, batched together in chunks of ``chunk``. Cost in lane-steps, against the as-run cost."""
    s = np.asarray(steps, dtype=float)
    cost1 = sum(chunk * min(s[k:k + chunk].max(), budget) for k in range(0, len(s), chunk))
    late = np.sort(s[s > budget])
    cost2 = sum(chunk * late[k:k + chunk].max() for k in range(0, len(late), chunk))
    as_run = sum(chunk * s[k:k + chunk].max() for k in range(0, len(s), chunk))
    return {"budget_steps": float(budget), "runs_in_second_pass": int(late.size), "cost_lane_steps": float(cost1 + cost2),
            "as_run_lane_steps": float(as_run), "speedup_vs_as_run": float(as_run / (cost1 + cost2)),
            "waste": float(1.0 - s.sum() / (cost1 + cost2))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.lockstep", description=__doc__)
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--t1", type=float, default=5.0)
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--keep", type=Path, default=None, help="keep the sweep's output folder here (default: a temporary one)")
    ap.add_argument("--from-sweep", type=Path, default=None, help="analyse a finished sweep folder instead of running one")
    a = ap.parse_args(argv)

    import ctrljax
    from ctrljax.io import atomic_write_text
    from ctrljax.sweep import run_sweep

    doc = tomllib.loads((ROOT / "sweeps" / "mc_ex1_feasible_ic.toml").read_text())
    doc["sweep"].update(samples=a.samples, chunk=a.chunk, trajectories=False)
    doc["set"].update(t1=a.t1, n_save=int(a.t1 * 10) + 1)
    from ctrljax.sweep import load_results

    start = time.perf_counter()
    if a.from_sweep is not None:
        ds = load_results(a.from_sweep).load()
    else:
        with tempfile.TemporaryDirectory() as tmp:
            ds = run_sweep(doc, a.keep or Path(tmp) / "sweep", progress=True, plots=False, _print=False).load()
    wall = time.perf_counter() - start
    steps = ds["num_steps"].values.astype(float)
    status = [ctrljax.STATUS_NAMES[int(c)] for c in ds["status"].values]
    # predictor: initial funnel ratio, from the sampled x0[m,1] and y_d(0) of the example
    cfg = ctrljax.load_config("ex1-feasible")
    loop = ctrljax.make_loop(cfg)
    e0 = []
    for i in range(ds.sizes["run"]):
        x01 = np.array([float(ds["x0_1_1"].values[i]), float(ds["x0_2_1"].values[i])])
        params = dict(cfg.params, x0=np.stack([x01, np.zeros(2)], axis=1))
        e0.append(np.max(np.abs(np.asarray(loop.initial_error(params)))) / float(cfg.params["mu0"]))
    e0 = np.asarray(e0)
    rank_corr = lambda x: float(np.corrcoef(np.argsort(np.argsort(x)), np.argsort(np.argsort(steps)))[0, 1])
    spearman = rank_corr(e0)
    from ctrljax.sweep import input_names

    per_input = {v: rank_corr(ds[v].values) for v in input_names(ds)}
    res = {
        "config": "sweeps/mc_ex1_feasible_ic.toml", "samples": a.samples, "t1_s": a.t1, "chunk": a.chunk,
        "wall_s": wall if a.from_sweep is None else None, "steps": steps.tolist(), "status": status, "initial_funnel_ratio": e0.tolist(),
        "steps_quantiles": {q: float(np.quantile(steps, q)) for q in (0.0, 0.25, 0.5, 0.75, 0.9, 1.0)},
        "spearman_steps_vs_initial_funnel_ratio": spearman,
        "spearman_steps_vs_inputs": per_input,
        "by_chunk": {
            str(k): {
                "as_run": waste(steps, k),
                "sorted_by_initial_funnel_ratio": waste(steps, k, np.argsort(e0)),
                "sorted_by_measured_steps": waste(steps, k, np.argsort(steps)),
                "two_pass_budget_2x_median": two_pass(steps, k, 2.0 * float(np.median(steps))),
            }
            for k in sorted({8, 16, 32, a.chunk})
            if k <= len(steps)
        },
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out, json.dumps(res, indent=1))
    for chunk, rows in res["by_chunk"].items():
        for k, r in rows.items():
            extra = f", x{r['speedup_vs_as_run']:.2f} vs as run" if "speedup_vs_as_run" in r else f" (x{r['speedup_if_no_waste']:.2f} if none)"
            print(f"chunk {chunk}, {k}: waste {r['waste']:.1%}{extra}")
    print(f"steps {res['steps_quantiles']}, Spearman(steps, |e(0)|/mu0) = {spearman:.2f}; wrote {a.out} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
