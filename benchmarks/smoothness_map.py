"""The evidence for the DSC filter constant varpi (issue 10): a varpi x mu_inf map of smoothness.

For each example, one ``ctrljax sweep`` over a grid of varpi (all subsystems and steps) and
mu_inf, from the paper's initial state, closed-form hysteresis, Tsit5 at rtol 1e-6 (``SOLVER``).
Per cell: total variation of v per second over the last three quarters of the horizon
(``v_variation_rate``, on a 0.5 ms save grid), max |u|, max |e|/bound, status, solver steps.
The x axis of the figure is also shown as varpi * K with K = (4 + tau) / mu_inf^2, the step-1 loop gain at the funnel's final width (NOTES E5): if the smooth/chattering boundary sits
at one value of varpi * K for every mu_inf, the rule "varpi = kappa / K" is confirmed.

    python -m benchmarks.smoothness_map [--horizon 8] [--out out/smoothness-map] [--hold-c-hat] [--name NAME]

``--hold-c-hat`` holds c_hat at the true slope c = 5 (``c_hat_law=fixed``): the loop then has the
design's gain, so the map isolates the filter against the loop it sits in, the relation the rule for
varpi is about. Without it the map is of the adaptive default, where the chatter term of the c_hat law
lifts c_hat while v chatters and so lowers the loop gain c/c_hat by itself.

Writes ``benchmarks/results/NAME.json`` and ``NAME.png`` (NAME: ``smoothness-map``, or
``smoothness-map-adaptive`` without ``--hold-c-hat``).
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
from ctrljax.plots import new_figure, save_figure

from .common import code_provenance

RESULTS = Path(__file__).resolve().parent / "results"
VARPI = [3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2]
MU_INF = [0.015, 0.025, 0.05]
EXAMPLES = ("ex1-feasible", "ex2")
#: The map classifies TV/s of ~1 (smooth) against 1e3-1e4 (limit cycle); Tsit5 at rtol 1e-6 does
#: that at a fraction of the default's cost in the chattering cells (the default solver and
#: tolerance are what the convergence study checks, at the chosen constants).
SOLVER = {"solver": "tsit5", "rtol": 1e-6, "atol": 1e-8}


#: c_hat held at the true slope c = 5 of both examples (``--hold-c-hat``)
HOLD_C_HAT = {"c_hat_law": "fixed", "c_hat0": 5.0}


def sweep_config(example: str, horizon: float, varpi, mu_inf, save_dt: float, sets: dict | None = None) -> dict:
    return {
        "sweep": {"description": f"{example}: varpi x mu_inf smoothness map", "example": example,
                  "controller": "paper", "seed": 0, "chunk": len(varpi) * len(mu_inf), "trajectories": False},
        "set": {"t1": horizon, "n_save": int(round(horizon / save_dt)) + 1, "max_steps": 1_000_000, **SOLVER, **(sets or {})},
        "axes": {"varpi": {"kind": "grid", "values": list(varpi)}, "mu_inf": {"kind": "grid", "values": list(mu_inf)}},
    }


def run(horizon: float, out: Path, varpi=VARPI, mu_inf=MU_INF, save_dt=5e-4, examples=EXAMPLES, sets=None) -> dict:
    doc = {"horizon_s": horizon, "save_dt_s": save_dt, "window": [horizon / 4, horizon], "solver": SOLVER,
           "set": dict(sets or {}), "varpi": list(varpi), "mu_inf": list(mu_inf), "examples": {}}
    for ex in examples:
        t0 = time.perf_counter()
        ds = ctrljax.run_sweep(sweep_config(ex, horizon, varpi, mu_inf, save_dt, sets), out / ex, plots=False)
        tau = float(ctrljax.load_config(ex).params["tau"])
        cells = []
        for i in range(ds.sizes["run"]):
            r = ds.isel(run=i)
            mu = float(r["mu_inf"])
            cells.append({
                "varpi": float(r["varpi"]), "mu_inf": mu, "varpi_times_K": float(r["varpi"]) * (4 + tau) / mu**2,
                "status": str(ctrljax.STATUS_NAMES[int(r["status"])]), "num_steps": int(r["num_steps"]),
                "v_variation_rate": r["v_variation_rate"].values.tolist(),
                "max_abs_u": r["max_abs_u"].values.tolist(),
                "max_funnel_ratio": r["max_funnel_ratio"].values.tolist(),
            })
        doc["examples"][ex] = {"cells": cells, "wall_s": time.perf_counter() - t0}
        print(f"{ex}: {len(cells)} cells in {doc['examples'][ex]['wall_s']:.0f} s", flush=True)
    return doc


def figure(doc: dict):
    exs = list(doc["examples"])
    fig, axes = new_figure(2, len(exs), figsize=(6.5 * len(exs), 8.5), squeeze=False)
    for col, ex in enumerate(exs):
        cells = doc["examples"][ex]["cells"]
        for mu in doc["mu_inf"]:
            sel = sorted((c for c in cells if c["mu_inf"] == mu), key=lambda c: c["varpi"])
            tv = [max(c["v_variation_rate"]) if c["status"] == "ok" else np.nan for c in sel]
            for row, x in enumerate(([c["varpi"] for c in sel], [c["varpi_times_K"] for c in sel])):
                ax = axes[row, col]
                ax.loglog(x, tv, "o-", label=f"mu_inf = {mu}")
                for c, xx in zip(sel, x):
                    if c["status"] != "ok":
                        ax.annotate(c["status"], (xx, 1.0), fontsize=7, rotation=90)
        for row, label in enumerate(("varpi [s]", "varpi * K,  K = (4 + tau)/mu_inf^2")):
            ax = axes[row, col]
            ax.axhline(50, color="k", lw=0.8, ls="--")
            ax.set_xlabel(label)
            ax.set_ylabel(f"TV/s of v on [{doc['window'][0]:g}, {doc['window'][1]:g}] s (max over outputs)")
            ax.set_title(ex)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
    return fig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=8.0)
    ap.add_argument("--out", type=Path, default=Path("out/smoothness-map"))
    ap.add_argument("--hold-c-hat", action="store_true", help="c_hat fixed at the true c = 5 (the rule's map)")
    ap.add_argument("--name", help="result file stem (default: smoothness-map, or smoothness-map-adaptive)")
    args = ap.parse_args(argv)
    name = args.name or ("smoothness-map" if args.hold_c_hat else "smoothness-map-adaptive")
    doc = {**run(args.horizon, args.out / name, sets=HOLD_C_HAT if args.hold_c_hat else None), "code": code_provenance()}
    RESULTS.mkdir(exist_ok=True)
    atomic_write_text(RESULTS / f"{name}.json", json.dumps(doc, indent=1) + "\n")
    save_figure(figure(doc), RESULTS / f"{name}.png")
    print(f"wrote {RESULTS / name}.json and .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
