"""Stalls, and the choice of ``dtmin`` (``python -m benchmarks.stalls``).

A run whose vector field is too large for any step -- ex1's plant escaping in finite time
(f22 = x21 x22 exp(x22)), where the stage guard of ``ClosedLoop.flat_vector_field`` fails every
trial step -- used to reject steps until ``max_steps``: 5 of 64 runs of the ready Monte Carlo cut
took 400,000 steps each without passing t = 0.5 ms (benchmarks/results/lockstep.json). With
``Options.dtmin`` a proposed step below it ends the run as ``solver_failed`` at once.

The rule for the default: far below the smallest step any run that finishes takes, so that no
run that finishes is touched. Measured here on a cut of ``sweeps/mc_ex1_feasible_ic.toml``
(its axes and seed, the first ``--samples`` draws, horizon ``--t1``, which holds the initial
transient where the steps are smallest) for each ``--dtmin`` value: the statuses and steps of every
run against ``dtmin = 0`` (off). The largest value that changes no run that is ok without it
bounds the smallest step those runs propose from below, so the margin of the default is the
ratio. (Any dtmin is a differently compiled program, and this loop's step sequence follows the
rounding: the ok runs' step counts move by tenths of a per cent either way, which is why the
criterion is the status, with the ISE of the ok runs as the check that they are the same solutions.)
Also the two nominal 20 s runs (ex1-feasible, ex2), with and without the default.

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.stalls", description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--t1", type=float, default=2.0)
    ap.add_argument("--dtmin", type=float, nargs="+", default=[1e-14, 1e-12, 1e-10, 1e-9, 1e-8])
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)

    import ctrljax
    from ctrljax.io import atomic_write_text
    from ctrljax.params import Options
    from ctrljax.sweep import run_sweep

    doc = tomllib.loads((ROOT / "sweeps" / "mc_ex1_feasible_ic.toml").read_text())
    doc["sweep"].update(samples=a.samples, trajectories=False)
    doc["set"].update(t1=a.t1, n_save=int(a.t1 * 10) + 1)
    cut = {}
    with tempfile.TemporaryDirectory() as tmp:
        for dtmin in [0.0] + list(a.dtmin):
            d = json.loads(json.dumps(doc))
            d["set"]["dtmin"] = dtmin
            start = time.perf_counter()
            ds = run_sweep(d, Path(tmp) / f"dtmin-{dtmin:g}", progress=True, plots=False, _print=False).load()
            cut[dtmin] = dict(wall_s=time.perf_counter() - start, status=[str(s) for s in ds["status_name"].values],
                              steps=ds["num_steps"].values.astype(int).tolist(), ISE=ds["ISE"].values.sum(axis=1).tolist(),
                              failure_time=[None if not np.isfinite(f) else float(f) for f in ds["failure_time"].values])
    off = cut[0.0]
    ok_off = [i for i, s in enumerate(off["status"]) if s == "ok"]
    rows = []
    for dtmin, r in cut.items():
        # a different dtmin is a differently compiled program, and this loop's step sequence follows
        # the rounding: the steps of an ok run move by tenths of a per cent either way, so "changed"
        # means its status changed; the ISE column says the ok runs are the same solutions
        changed_ok = [i for i in ok_off if r["status"][i] != "ok"]
        same = [i for i in ok_off if r["status"][i] == "ok"]
        ise = max((abs(r["ISE"][i] - off["ISE"][i]) / abs(off["ISE"][i]) for i in same), default=None)
        rows.append(dict(dtmin=dtmin, wall_s=r["wall_s"], total_steps=int(sum(r["steps"])),
                         statuses={s: r["status"].count(s) for s in sorted(set(r["status"]))},
                         ok_runs_changed=len(changed_ok), max_rel_ISE_difference_ok_runs=ise, largest_failed_steps=max([st for st, s in zip(r["steps"], r["status"]) if s != "ok"], default=0)))
    safe = [r["dtmin"] for r in rows if r["dtmin"] > 0 and r["ok_runs_changed"] == 0]
    nominal = {}
    for ex in ("ex1-feasible", "ex2"):
        on = ctrljax.simulate(ex)
        unset = ctrljax.simulate(ex, overrides=["dtmin=0"])
        nominal[ex] = dict(steps_default=on.metrics["num_steps"], steps_off=unset.metrics["num_steps"],
                           status_default=on.status, status_off=unset.status,
                           max_abs_e_difference=float(np.nanmax(np.abs(on.e - unset.e))))
    res = dict(config="sweeps/mc_ex1_feasible_ic.toml", samples=a.samples, t1_s=a.t1, max_steps=doc["set"].get("max_steps"),
               default_dtmin=Options().dtmin, rows=rows, largest_dtmin_changing_no_ok_run=max(safe) if safe else None,
               margin_of_default=(max(safe) / Options().dtmin) if safe else None, nominal_20s=nominal, runs=cut)
    res = json.loads(json.dumps(res, default=str).replace("NaN", "null"))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out, json.dumps(res, indent=1) + "\n")
    for r in rows:
        print(r)
    print("nominal", nominal, "; wrote", a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
