"""Stalls, and the choice of ``stall_ratio`` (``python -m benchmarks.stalls``).

A run whose vector field is too large for any step -- ex1's plant escaping in finite time
(f22 = x21 x22 exp(x22) ~ 1e18 at x22 = 40) -- keeps proposing steps of about one rounding unit of
t and advances by nothing until ``max_steps``: 5 of 64 runs of the ready Monte Carlo cut took
400,000 steps each without passing t = 0.5 ms (benchmarks/results/lockstep-dtmin-0.json). With
``Options.stall_ratio`` a proposed step shorter than ``stall_ratio * t`` ends the run as
``solver_failed`` (``ctrljax.simulate.StallCheck``).

An absolute minimum step cannot separate such a stall from a stiff transient that the solver does
get through: at t ~ 1e-6 s the printed c_hat law's start (errata rows of the README) proposes steps
below 1e-14 s and finishes. So the check is relative to t, and its default is chosen between two
measured sides, for each ``--ratios`` value:

- the stalls it must catch: a cut of ``sweeps/mc_ex1_feasible_ic.toml`` (its axes, seed and
  max_steps; the first ``--samples`` draws over ``--t1``), statuses and steps against the check off;
- the runs it must not touch: the same cut's runs that are ok with the check off, and the stiffest
  starts we have that the solver gets through, the printed c_hat law (59) on ex1-feasible and ex2
  over ``--stiff-t1`` (their stiff part is the first microseconds; over 20 s they chatter into
  max_steps after more than a second, README errata rows).

Also the two nominal 20 s runs (ex1-feasible, ex2), with the default and with the check off.

Writes ``benchmarks/results/stalls.json``.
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
OUT = ROOT / "benchmarks" / "results" / "stalls.json"
STIFF = {"ex1-feasible, c_hat law printed (59)": ("ex1-feasible", ["c_hat_law=printed"]),
         "ex2, c_hat law printed (59)": ("ex2", ["c_hat_law=printed"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.stalls", description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--t1", type=float, default=2.0)
    ap.add_argument("--stiff-t1", type=float, default=0.2)
    ap.add_argument("--ratios", type=float, nargs="+", default=[1e-15, 1e-14, 1e-13, 1e-12, 1e-11, 1e-10])
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)

    import ctrljax
    from ctrljax.io import atomic_write_text

    from .common import code_provenance
    from ctrljax.params import Options
    from ctrljax.sweep import run_sweep

    doc = tomllib.loads((ROOT / "sweeps" / "mc_ex1_feasible_ic.toml").read_text())
    doc["sweep"].update(samples=a.samples, trajectories=False)
    doc["set"].update(t1=a.t1, n_save=int(a.t1 * 10) + 1)
    cut, stiff = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for ratio in [0.0] + list(a.ratios):
            d = json.loads(json.dumps(doc))
            d["set"]["stall_ratio"] = ratio
            start = time.perf_counter()
            ds = run_sweep(d, Path(tmp) / f"ratio-{ratio:g}", progress=True, plots=False, _print=False).load()
            cut[ratio] = dict(wall_s=time.perf_counter() - start, status=[str(s) for s in ds["status_name"].values],
                              steps=ds["num_steps"].values.astype(int).tolist(), ISE=ds["ISE"].values.sum(axis=1).tolist())
            stiff[ratio] = {}
            for name, (ex, ov) in STIFF.items():
                r = ctrljax.simulate(ex, overrides=ov + [f"stall_ratio={ratio}", f"max_steps={doc['set']['max_steps']}"], t1=a.stiff_t1)
                stiff[ratio][name] = dict(status=r.status, t_end=r.status_time, steps=r.metrics["num_steps"])
    off = cut[0.0]
    ok_off = [i for i, s in enumerate(off["status"]) if s == "ok"]
    rows = []
    for ratio, r in cut.items():
        same = [i for i in ok_off if r["status"][i] == "ok"]
        ise = max((abs(r["ISE"][i] - off["ISE"][i]) / abs(off["ISE"][i]) for i in same), default=None)
        stiff_changed = [n for n, v in stiff[ratio].items() if v["status"] != stiff[0.0][n]["status"]]
        rows.append(dict(stall_ratio=ratio, wall_s=r["wall_s"], total_steps=int(sum(r["steps"])),
                         statuses={s: r["status"].count(s) for s in sorted(set(r["status"]))},
                         ok_runs_failed=len(ok_off) - len(same), max_rel_ISE_difference_ok_runs=ise,
                         largest_failed_steps=max([st for st, s in zip(r["steps"], r["status"]) if s != "ok"], default=0),
                         stiff_runs=stiff[ratio], stiff_runs_changed=stiff_changed))
    stalled_off = [i for i, s in enumerate(off["status"]) if s == "max_steps"]
    catches = [r["stall_ratio"] for r in rows if r["stall_ratio"] > 0 and r["statuses"].get("max_steps", 0) == 0 and stalled_off]
    harmless = [r["stall_ratio"] for r in rows if r["stall_ratio"] > 0 and r["ok_runs_failed"] == 0 and not r["stiff_runs_changed"]]
    nominal = {}
    for ex in ("ex1-feasible", "ex2"):
        on, unset = ctrljax.simulate(ex), ctrljax.simulate(ex, overrides=["stall_ratio=0"])
        nominal[ex] = dict(steps_default=on.metrics["num_steps"], steps_off=unset.metrics["num_steps"],
                           status_default=on.status, status_off=unset.status,
                           max_abs_e_difference=float(np.nanmax(np.abs(on.e - unset.e))))
    res = dict(config="sweeps/mc_ex1_feasible_ic.toml", samples=a.samples, t1_s=a.t1, stiff_t1_s=a.stiff_t1, max_steps=doc["set"].get("max_steps"),
               default_stall_ratio=Options().stall_ratio, code=code_provenance(), rows=rows,
               smallest_ratio_catching_every_stall=min(catches) if catches else None,
               largest_ratio_touching_no_finishing_run=max(harmless) if harmless else None,
               nominal_20s=nominal, runs=cut)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out, json.dumps(res, indent=1) + "\n")
    for r in rows:
        print({k: v for k, v in r.items() if k != "stiff_runs"}, {n: v["status"] for n, v in r["stiff_runs"].items()})
    print("catches every stall from", res["smallest_ratio_catching_every_stall"], "; harmless up to",
          res["largest_ratio_touching_no_finishing_run"], "; nominal", nominal, "; wrote", a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
