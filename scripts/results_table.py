"""Regenerate the README's results tables from real runs: python scripts/results_table.py OUT.json [--t1 T]

Each row is one `ctrljax.simulate` call; the table lists status, steps and the main metrics.
"""

import argparse
import json
import sys
import time

import ctrljax

CASES = [
    # (label, example, controller, overrides, horizon key)
    ("ex1-feasible, c_hat law printed (59), c_hat0=0.05", "ex1-feasible", "paper", ["c_hat_law=printed", "c_hat0=0.05"], "short"),
    ("ex1-feasible, output-error law, c_hat0=0.05", "ex1-feasible", "paper", ["c_hat_law=output-error", "c_hat0=0.05"], "short"),
    ("ex1-feasible, swapping law, c_hat0=0.05", "ex1-feasible", "paper", ["c_hat_law=swapping", "c_hat0=0.05"], "short"),
    ("ex1-feasible, fixed c_hat=0.05 (printed value)", "ex1-feasible", "paper", ["c_hat0=0.05"], "short"),
    ("ex1-feasible, output-error law, c_hat0=5", "ex1-feasible", "paper", ["c_hat_law=output-error"], "short"),
    ("ex1-feasible, printed step-1 term (E1)", "ex1-feasible", "paper", ["step1_term=printed"], "short"),
    ("ex1-feasible, printed signs in (57) (E2)", "ex1-feasible", "paper", ["last_step=printed"], "short"),
    ("ex2, c_hat law printed (59), c_hat0=0.1", "ex2", "paper", ["c_hat_law=printed", "c_hat0=0.1"], "short"),
    ("ex2, output-error law, c_hat0=5", "ex2", "paper", ["c_hat_law=output-error"], "short"),
    ("ex2, LF-PPC", "ex2", "lf-ppc", [], "short"),
    ("ex2, LF-DSC", "ex2", "lf-dsc", [], "short"),
    ("ex1 as printed (3 s)", "ex1", "paper", ["t1=3.0"], "short"),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--t1", type=float, default=1.0)
    ap.add_argument("--max-steps", type=int, default=300_000, help="bound per run, so stiff cases end in minutes")
    ap.add_argument("--skip", type=int, default=0, help="skip the first SKIP cases")
    args = ap.parse_args()
    rows = []
    for label, ex, ctrl, sets, _ in CASES[args.skip :]:
        start = time.perf_counter()
        sets = sets + [f"max_steps={args.max_steps}"]
        own_horizon = any(x.startswith("t1=") for x in sets)
        res = ctrljax.simulate(ex, controller=ctrl, overrides=sets, t1=None if own_horizon else args.t1)
        m = res.metrics
        row = {
            "case": label, "example": ex, "controller": ctrl, "overrides": sets, "t1": res.options.t1,
            "status": res.status, "detail": res.status_detail, "num_steps": m["num_steps"],
            "wall_s": round(time.perf_counter() - start, 1),
            "max_funnel_ratio": [o["max_funnel_ratio"] for o in m["outputs"]],
            "final_abs_e": [o["final_abs_e"] for o in m["outputs"]],
            "max_abs_u": [o["max_abs_u"] for o in m["outputs"]],
            "c_hat_end": [float(x) for x in res.c_hat[~__import__("numpy").isnan(res.c_hat[:, 0])][-1]],
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        with open(args.out, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    sys.exit(main())
