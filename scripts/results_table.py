"""The README's results tables, from real runs: ``python scripts/results_table.py [--out FILE] [--max-steps N]``.

Each row is one ``ctrljax.simulate`` call at the example's defaults plus the row's overrides
(20 s unless the row says otherwise); the JSON (default ``benchmarks/results/results-table.json``)
keeps every number, and ``scripts/readme_tables.py`` writes the README's tables from it.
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

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "results-table.json"

#: the defaults before issue 10 (and before issue 11: c_hat fixed at the true c = 5)
PREVIOUS = ["varpi=0.01", "mu_inf=0.015", "hysteresis=rate", "solver=tsit5", "rtol=1e-6", "atol=1e-8", "c_hat_law=fixed", "c_hat0=5"]
#: the oracle baseline of issue 11: c_hat fixed at the true slope c = 5 (the default before issue 11)
ORACLE = ["c_hat_law=fixed", "c_hat0=5"]

#: the model the ready tuning configs differentiate (docs/tuning.md, "Is the gradient right?")
TUNING_MODEL = ["hysteresis=rate", "gain_joint=smooth"]

#: (group, label, example, controller, overrides)
CASES = [
    ("default", "ex1-feasible / paper (NG + PPC)", "ex1-feasible", "paper", []),
    ("default", "ex1-feasible / paper, oracle: c_hat fixed at c = 5", "ex1-feasible", "paper", ORACLE),
    ("default", "ex1-feasible / LF-PPC", "ex1-feasible", "lf-ppc", []),
    ("default", "ex1-feasible / LF-DSC", "ex1-feasible", "lf-dsc", []),
    ("default", "ex2 / paper (NG + PPC)", "ex2", "paper", []),
    ("default", "ex2 / paper, oracle: c_hat fixed at c = 5", "ex2", "paper", ORACLE),
    ("default", "ex2 / LF-PPC", "ex2", "lf-ppc", []),
    ("default", "ex2 / LF-DSC", "ex2", "lf-dsc", []),
    ("choices", "ex1-feasible, previous default: varpi = 0.01, mu_inf = 0.015, rate form, Tsit5 1e-6 (E11: limit cycle)",
     "ex1-feasible", "paper", PREVIOUS),
    ("choices", "ex1-feasible, mu_inf = 0.015 (the formula, E10) with the rule varpi = 4.5e-5, c_hat fixed at 5", "ex1-feasible", "paper",
     ["mu_inf=0.015", "varpi=4.5e-5", *ORACLE]),
    ("choices", "ex2, previous default (as above)", "ex2", "paper", PREVIOUS),
    ("choices", "ex1 as printed (reference not trackable after 1.22 s, E6), c_hat fixed at 5", "ex1", "paper", ORACLE),
    ("errata", "ex1-feasible, c_hat law printed (59), c_hat0 = 0.05", "ex1-feasible", "paper", ["c_hat_law=printed"]),
    ("errata", "ex1-feasible, printed step-1 term (E1)", "ex1-feasible", "paper", ["step1_term=printed"]),
    ("errata", "ex1-feasible, printed signs in (57) (E2)", "ex1-feasible", "paper", ["last_step=printed"]),
    ("errata", "ex2, c_hat law printed (59), c_hat0 = 0.1", "ex2", "paper", ["c_hat_law=printed"]),
    ("tuning", "ex1-feasible, the tuning model: rate form (2), smooth gain joint", "ex1-feasible", "paper", TUNING_MODEL),
    ("tuning", "ex2, the tuning model: rate form (2), smooth gain joint", "ex2", "paper", TUNING_MODEL),
]


def row_of(res, group, label, example, controller, sets, wall) -> dict:
    m = res.metrics
    c_hat = res.c_hat[~np.isnan(res.c_hat[:, 0])]
    return {
        "group": group, "case": label, "example": example, "controller": controller, "overrides": sets,
        "t1": res.options.t1, "status": res.status, "status_time": res.status_time, "detail": res.status_detail,
        "num_steps": m["num_steps"], "wall_s": round(wall, 1),
        **{k: [o[k] for o in m["outputs"]] for k in ("max_funnel_ratio", "final_abs_e", "max_abs_u", "v_variation_rate",
                                                   "ISE_normalised", "control_energy")},
        # max_abs_u above includes the control kick of the first microseconds (Options.peak_points); this is the save grid's
        "max_abs_u_save_grid": [float(x) for x in np.nanmax(np.abs(res.u), axis=0)],
        "peak_points": m["peak_points"],
        "observer_error_rms_x2": [o["observer_error_rms"][1] for o in m["outputs"]],
        "c_hat_end": [float(x) for x in c_hat[-1]] if len(c_hat) else None,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--max-steps", type=int, default=200_000, help="bound per run, so stalling cases end in minutes")
    ap.add_argument("--only", choices=["default", "choices", "errata", "tuning"], help="run one group, keep the others' rows")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))  # benchmarks/ lives at the repository root
    from benchmarks.common import code_provenance, machine_info

    cpu_model, code = machine_info()["cpu_model"], code_provenance()
    rows = json.loads(args.out.read_text())["rows"] if args.only and args.out.exists() else []
    rows = [r for r in rows if r["group"] != args.only]
    for group, label, ex, ctrl, sets in CASES:
        if args.only and group != args.only:
            continue
        start = time.perf_counter()
        res = ctrljax.simulate(ex, controller=ctrl, overrides=sets + [f"max_steps={args.max_steps}"])
        row = {**row_of(res, group, label, ex, ctrl, sets, time.perf_counter() - start), "max_steps": args.max_steps}
        rows.append(row)
        print(json.dumps(row), flush=True)
        atomic_write_text(args.out, json.dumps({"doc": __doc__, "cpu_model": cpu_model, "code": code, "max_steps": args.max_steps,
                                                "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
