"""Lock-step waste of vmapped adaptive solves, and what re-batching saves (issue 12, item 4):
``python -m benchmarks.lockstep``.

A chunk of a sweep is one vmapped ``diffeqsolve``: its while loop runs until the slowest lane has
finished, and every lane pays for every iteration (finished lanes are masked, not skipped). The
useful work of a chunk is the sum of its lanes' own accepted-plus-rejected step counts; what it
costs is ``chunk x`` its largest count. The waste is 1 - useful / cost.

Runs a cut of the ready Monte Carlo sweep ``sweeps/mc_ex1_feasible_ic.toml`` (its axes, seed,
max_steps and chunk; the first ``--samples`` draws, horizon ``--t1``) twice in this process:

- in one pass (``first_pass_steps = 0``: every lane up to max_steps in its own chunk, as before);
- re-batched (``ctrljax.sweep``'s default: a first pass of max_steps // 4 steps per run, the
  unfinished runs continued from where they stopped, pooled into full chunks),

and records the wall time of each, whether their results agree, and from the one-pass step counts
(a lane's count does not depend on which lanes share its chunk) the waste in lane-steps of

- the sweep's own order (chunks of consecutive runs, as run);
- chunks formed after sorting by a cheap predictor known before the solve: the initial funnel
  ratio max_m |e_m(0)| / mu0 (a run that starts near the funnel edge is stiff);
- chunks formed after sorting by the measured counts (the best any ordering can do);
- re-batching as implemented (:func:`rebatched`),

for chunks of 8, 16, 32 and ``--chunk`` runs.

Writes ``benchmarks/results/lockstep.json``.

``--steps-from RESULTS.json`` instead models a finished sweep from its recorded per-run step counts
(no solve): a results file with ``config`` (the sweep's TOML) and ``runs[i].num_steps``, such as
``benchmarks/results/robustness-unknown-hysteresis.json``. Waste as run, in the best order and under
re-batching for the config's chunk and 8, 16, 32, to ``benchmarks/results/lockstep-<file>``. (Those
counts are the sweep's own, with its re-batching: a continued run's count differs a little from one
pass, which the model does not know.)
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


def rebatched(steps: np.ndarray, chunk: int, budget: float) -> dict:
    """Lane-steps of ``ctrljax.sweep``'s re-batching for runs that take ``steps`` in one pass: every
    chunk's first pass runs min(its slowest lane, ``budget``) steps; the runs over the budget continue
    in run order, ``chunk`` at a time, each batch as long as its slowest remainder. (The continued
    runs restart their step size, so their own counts differ a little from one pass; this models
    the one-pass counts.)"""
    s = np.asarray(steps, dtype=float)
    first = sum(chunk * min(s[k:k + chunk].max(), budget) for k in range(0, len(s), chunk))
    rest = s[s > budget] - budget
    second = sum(chunk * rest[k:k + chunk].max() for k in range(0, len(rest), chunk))
    as_run = sum(chunk * s[k:k + chunk].max() for k in range(0, len(s), chunk))
    return {"budget_steps": float(budget), "runs_continued": int(rest.size), "cost_lane_steps": float(first + second),
            "as_run_lane_steps": float(as_run), "speedup_vs_as_run": float(as_run / (first + second)),
            "waste": float(1.0 - s.sum() / (first + second))}


def chunk_table(steps: np.ndarray, chunk: int, budget: int, orders: dict | None = None) -> dict:
    """Waste per chunk size (8, 16, 32 and ``chunk``, those not above the number of runs): as run,
    in each of ``orders`` (name -> permutation of the runs), in the best order (by the counts
    themselves), and under re-batching with a first pass of ``budget`` steps (None without one)."""
    return {str(k): {"as_run": waste(steps, k),
                     **{name: waste(steps, k, order) for name, order in (orders or {}).items()},
                     "sorted_by_measured_steps": waste(steps, k, np.argsort(steps)),
                     "rebatched": rebatched(steps, k, budget) if budget else None}
            for k in sorted({8, 16, 32, chunk}) if k <= len(steps)}


def model_from_steps(path: Path) -> dict:
    """The waste of a finished sweep, modelled from the step counts its results file records."""
    from ctrljax.sweep import first_pass_budget, load_sweep

    rec = json.loads(Path(path).read_text())
    doc = tomllib.loads((ROOT / rec["config"]).read_text())
    chunk, budget = int(doc["sweep"].get("chunk", 1)), first_pass_budget(load_sweep(doc))
    steps = np.array([r["num_steps"] for r in rec["runs"]], dtype=float)
    full = Path(path).resolve()
    return {"source": str(full.relative_to(ROOT)) if full.is_relative_to(ROOT) else str(path),
            "config": rec["config"], "runs": int(steps.size), "chunk": chunk, "first_pass_steps": budget,
            "steps_quantiles": {q: float(np.quantile(steps, q)) for q in (0.0, 0.5, 0.9, 1.0)},
            "by_chunk": chunk_table(steps, chunk, budget)}


def _agreement(one, two, ok) -> dict:
    """Largest relative difference of each metric between the two sweeps, over the runs ok in both."""
    out = {}
    for v in ("ISE", "IAE", "ISE_normalised", "control_energy", "max_abs_u", "max_abs_v", "final_abs_e", "max_funnel_ratio"):
        a, b = one[v].values[ok], two[v].values[ok]
        out[v] = float(np.nanmax(np.abs(a - b) / np.maximum(np.abs(a), 1e-300))) if ok.any() else None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.lockstep", description=__doc__)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--t1", type=float, default=20.0)
    ap.add_argument("--chunk", type=int, default=None, help="runs per chunk (default: the ready config's)")
    ap.add_argument("--stall-ratio", type=float, default=None, help="Options.stall_ratio for both sweeps (default: the default; 0: off)")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--keep", type=Path, default=None, help="keep the sweeps' output folders under here (default: temporary)")
    ap.add_argument("--steps-from", type=Path, default=None, help="model a finished sweep from its results JSON's step counts")
    ap.add_argument("--from-sweep", type=Path, default=None, help="analyse a finished one-pass sweep folder instead of running")
    a = ap.parse_args(argv)
    if a.steps_from is not None:
        from ctrljax.io import atomic_write_text

        res = model_from_steps(a.steps_from)
        out = OUT.with_name(f"lockstep-{a.steps_from.name}")
        atomic_write_text(out, json.dumps(res, indent=1) + "\n")
        for c, r in res["by_chunk"].items():
            print(f"chunk {c}: as run {r['as_run']['waste']:.1%}, best order {r['sorted_by_measured_steps']['waste']:.1%}"
                  + (f", re-batched {r['rebatched']['waste']:.1%}" if r["rebatched"] else ""))
        print(f"wrote {out}")
        return 0

    import ctrljax
    from ctrljax.io import atomic_write_text
    from ctrljax.sweep import first_pass_budget, load_results, load_sweep, run_sweep

    from .common import code_provenance

    doc = tomllib.loads((ROOT / "sweeps" / "mc_ex1_feasible_ic.toml").read_text())
    doc["sweep"].update(samples=a.samples, trajectories=False)
    if a.chunk is not None:
        doc["sweep"]["chunk"] = a.chunk
    doc["set"].update(t1=a.t1, n_save=int(a.t1 * 10) + 1)
    if a.stall_ratio is not None:
        doc["set"]["stall_ratio"] = a.stall_ratio
    from ctrljax.params import Options

    stall_ratio = Options().stall_ratio if a.stall_ratio is None else a.stall_ratio
    chunk = int(doc["sweep"]["chunk"])
    budget = first_pass_budget(load_sweep(doc))
    walls, rebatch = {}, None
    with tempfile.TemporaryDirectory() as tmp:
        root = a.keep or Path(tmp)
        if a.from_sweep is not None:
            ds = load_results(a.from_sweep).load()
        else:
            for name, fp in (("one_pass", 0), ("rebatched", None)):
                d = json.loads(json.dumps(doc))
                if fp is not None:
                    d["sweep"]["first_pass_steps"] = fp
                start = time.perf_counter()
                got = run_sweep(d, root / name, progress=True, plots=False, _print=False).load()
                walls[name] = time.perf_counter() - start
                ds, rebatch = (got, rebatch) if name == "one_pass" else (ds, got)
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
    measured = None
    if rebatch is not None:
        same = [ctrljax.STATUS_NAMES[int(c)] for c in rebatch["status"].values] == status
        ok = (ds["status_name"].values == "ok") & (rebatch["status_name"].values == "ok")
        measured = {
            "first_pass_steps": budget, "wall_s": walls, "speedup": walls["one_pass"] / walls["rebatched"],
            "same_statuses": same, "steps_rebatched": rebatch["num_steps"].values.astype(float).tolist(),
            "max_relative_difference_ok_runs": _agreement(ds, rebatch, ok),
            "note": "both include their compilation (the re-batched sweep compiles its continuation too); a "
                    "continued run restarts its step size, so it is another solution at the same tolerances",
        }
    res = {
        "config": "sweeps/mc_ex1_feasible_ic.toml", "samples": a.samples, "t1_s": a.t1, "chunk": chunk, "stall_ratio": stall_ratio,
        "code": code_provenance(), "measured": measured, "steps": steps.tolist(), "status": status, "initial_funnel_ratio": e0.tolist(),
        "steps_quantiles": {q: float(np.quantile(steps, q)) for q in (0.0, 0.25, 0.5, 0.75, 0.9, 1.0)},
        "spearman_steps_vs_initial_funnel_ratio": spearman,
        "spearman_steps_vs_inputs": per_input,
        "by_chunk": chunk_table(steps, chunk, budget, {"sorted_by_initial_funnel_ratio": np.argsort(e0)}),
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out, json.dumps(res, indent=1))
    for c, rows in res["by_chunk"].items():
        for k, r in rows.items():
            if r is not None:
                extra = f", x{r['speedup_vs_as_run']:.2f} vs as run" if "speedup_vs_as_run" in r else f" (x{r['speedup_if_no_waste']:.2f} if none)"
                print(f"chunk {c}, {k}: waste {r['waste']:.1%}{extra}")
    if measured:
        print(f"measured: one pass {walls['one_pass']:.0f} s, re-batched {walls['rebatched']:.0f} s (x{measured['speedup']:.2f}); "
              f"same statuses: {measured['same_statuses']}")
    print(f"steps {res['steps_quantiles']}, Spearman(steps, |e(0)|/mu0) = {spearman:.2f}; wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
