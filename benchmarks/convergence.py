"""Is the default converged? Default runs against two tight references, and the solver study (issue 10).

For each example at its defaults (20 s): the default run, and two references with another
solver setting and, for the second, another formulation of the hysteresis:

- ``ref-closed-form``: closed form (3) with the per-step memory point, Dopri8 at rtol 1e-10;
- ``ref-rate``: the rate form (2) with exact dv/dt, Dopri8 at rtol 1e-10;

both with the stall check off (``stall_ratio=0``, see REFERENCES).

Errors on a 1 ms grid, per signal (y, e, v, u, x_hat): ``max_t |a - b| / max_t |b|`` over every
output and step (the issue's criterion), and the same in RMS over time; per cost integral:
``|a/b - 1|``. The agreement of the two references with each other bounds how well a reference
itself is known. Then the solver study: every candidate (solver x rtol x formulation, and the
constants before issue 10: varpi = 0.01, mu_inf = 0.015, Tsit5 at 1e-6, rate form, with the current
c_hat law) with steps, wall time
and the same errors against ``ref-closed-form``.

    python -m benchmarks.convergence [--horizon 20] [--examples ex1-feasible ex2] [--quick]

Writes ``benchmarks/results/convergence.json`` (with the markdown tables inside as
``table_markdown``) and prints the tables. ``--quick`` (2 s, two candidates) is what the test
suite runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import ctrljax
from ctrljax.io import atomic_write_text

from .common import code_provenance, machine_info

RESULTS = Path(__file__).resolve().parent / "results"
SIGNALS = ("y", "e", "v", "u", "x_hat")
COSTS = ("ISE", "IAE", "ISE_normalised", "control_energy")
# stall_ratio=0: a reference must not be cut short by the stall check. Measured (benchmarks/burst.py):
# the closed-form reference of ex2 stalls (by that check) inside the burst of chattering at t ~ 1.53 s
# and would end there as solver_failed, where with the check off it gets through.
REFERENCES = {
    "ref-closed-form": ["hysteresis=closed-form", "solver=dopri8", "rtol=1e-10", "atol=1e-12", "stall_ratio=0"],
    "ref-rate": ["hysteresis=rate", "solver=dopri8", "rtol=1e-10", "atol=1e-12", "stall_ratio=0"],
}
CANDIDATES = {
    "default": [],
    "dopri8 1e-7": ["solver=dopri8", "rtol=1e-7", "atol=1e-9"],
    "dopri8 1e-8": ["solver=dopri8", "rtol=1e-8", "atol=1e-10"],
    "dopri5 1e-8": ["solver=dopri5", "rtol=1e-8", "atol=1e-10"],
    "tsit5 1e-6": ["solver=tsit5", "rtol=1e-6", "atol=1e-8"],
    "tsit5 1e-8": ["solver=tsit5", "rtol=1e-8", "atol=1e-10"],
    "rate form, tsit5 1e-6": ["hysteresis=rate", "solver=tsit5", "rtol=1e-6", "atol=1e-8"],
    "pre-issue-10 constants (varpi 0.01, mu_inf 0.015, rate, tsit5 1e-6), c_hat adaptive": [
        "varpi=0.01", "mu_inf=0.015", "hysteresis=rate", "solver=tsit5", "rtol=1e-6", "atol=1e-8"],
}
QUICK_CANDIDATES = ("default", "tsit5 1e-6")


def run(example: str, sets, horizon: float, save_dt: float = 1e-3):
    n_save = int(round(horizon / save_dt)) + 1
    res = ctrljax.simulate(example, overrides=list(sets) + [f"n_save={n_save}", "max_steps=3000000"], t1=horizon)
    return res


def costs(res) -> np.ndarray:
    return np.array([[o[k] for k in COSTS] for o in res.metrics["outputs"]])


def errors(a, b, keep=None) -> dict:
    """Relative differences of run ``a`` against reference ``b`` (see the module docstring).

    ``keep``, a boolean mask over the save times, restricts the differences to those times; the
    scales (max_t |b| and the RMS of b) stay the whole run's, and the cost integrals are the whole run's."""
    keep = np.ones(len(b.t), bool) if keep is None else np.asarray(keep, bool)
    out = {}
    for k in SIGNALS:
        x, r = getattr(a, k), getattr(b, k)
        scale = np.nanmax(np.abs(r))
        diff = np.abs(x - r).reshape(len(b.t), -1)[keep]
        out[f"{k}_max"] = float(np.nanmax(diff) / scale)
        out[f"{k}_rms"] = float(np.sqrt(np.nanmean(diff**2)) / np.sqrt(np.nanmean(r.reshape(len(b.t), -1) ** 2)))
        out[f"{k}_argmax_t"] = float(b.t[keep][int(np.nanargmax(np.nanmax(diff, axis=1)))])
    out["cost_max"] = float(np.nanmax(np.abs(costs(a) / costs(b) - 1.0)))
    return out


def summary(res) -> dict:
    m = res.metrics
    return {"status": res.status, "num_steps": m["num_steps"], "wall_time_s": m["wall_time_s"],
            "v_variation_rate": [o["v_variation_rate"] for o in m["outputs"]],
            "max_abs_u": [o["max_abs_u"] for o in m["outputs"]],
            "max_funnel_ratio": [o["max_funnel_ratio"] for o in m["outputs"]]}


def study(example: str, horizon: float, candidates) -> dict:
    refs = {name: run(example, sets, horizon) for name, sets in REFERENCES.items()}
    ref = refs["ref-closed-form"]
    doc = {"references": {name: summary(r) for name, r in refs.items()},
           "reference_agreement": errors(refs["ref-rate"], ref), "candidates": {}}
    for name in candidates:
        t0 = time.perf_counter()
        res = run(example, CANDIDATES[name], horizon)
        row = summary(res)
        row["wall_incl_compile_s"] = time.perf_counter() - t0
        if res.status == "ok":
            row["vs_ref_closed_form"] = errors(res, ref)
            row["vs_ref_rate"] = errors(res, refs["ref-rate"])
        doc["candidates"][name] = row
        print(f"  {example} {name}: {row['status']} {row['num_steps']} steps", flush=True)
    return doc


def _fmt(x):
    return f"{x:.1e}" if isinstance(x, float) else str(x)


def tables(doc: dict) -> str:
    lines = []
    for ex, d in doc["examples"].items():
        agree = d["reference_agreement"]
        lines += [f"**{ex}, {doc['horizon_s']:g} s.** References: " + ", ".join(
            f"`{n}` {r['num_steps']:,} steps" for n, r in d["references"].items())
            + "; the two references differ by " + ", ".join(f"{k} {_fmt(agree[k + '_max'])}" for k in SIGNALS)
            + f" (max-norm), costs {_fmt(agree['cost_max'])}.", ""]
        head = "| run | status | steps | solve s | TV/s of v | " + " | ".join(f"{k} max / rms" for k in SIGNALS) + " | costs |"
        lines += [head, "|" + "---|" * (head.count("|") - 1)]
        for name, r in d["candidates"].items():
            e = r.get("vs_ref_closed_form")
            cells = [f"{_fmt(e[k + '_max'])} / {_fmt(e[k + '_rms'])}" for k in SIGNALS] + [_fmt(e["cost_max"])] if e else ["–"] * 6
            tv = ", ".join(f"{x:.3g}" for x in r["v_variation_rate"])
            lines.append(f"| {name} | {r['status']} | {r['num_steps']:,} | {r['wall_time_s']:.1f} | {tv} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--examples", nargs="+", default=["ex1-feasible", "ex2"])
    ap.add_argument("--quick", action="store_true", help="2 s and two candidates (the test suite's check)")
    ap.add_argument("--out", type=Path, default=RESULTS / "convergence.json")
    args = ap.parse_args(argv)
    horizon = 2.0 if args.quick else args.horizon
    candidates = QUICK_CANDIDATES if args.quick else tuple(CANDIDATES)
    doc = {"horizon_s": horizon, "save_dt_s": 1e-3, "doc": __doc__, "cpu_model": machine_info()["cpu_model"], "code": code_provenance(), "examples": {}}
    for ex in args.examples:
        doc["examples"][ex] = study(ex, horizon, candidates)
    doc["table_markdown"] = tables(doc)
    print(doc["table_markdown"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
