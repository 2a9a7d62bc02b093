"""How far the tracking cost moves with the trainable gains (issue 16, the -50 % ISE target):
``python -m benchmarks.ise_sensitivity``.

The tuners of ``docs/tuning.md`` lower the validation ISE_normalised = sum_m int (e_m/mu)^2 by
15-30 %, never by the issue's 50 %. This scans the trainable design constants one pair at a time
with ``ctrljax sweep`` on ex1-feasible (``--example``) from the paper's initial state (default model, ``--t1`` s;
the paper's gains are also run over 20 s, to show how much of a 20 s run's ISE the short horizon
holds) and records, per run, the ISE_normalised (summed over the outputs), max |u| (on a 0.5 ms grid
and, since ``Options.peak_points``, the control kick of the first microseconds: ``peak_points`` in the
result) and the status, next to the paper's gains:

- ``gains``: the step-1 gains gamma[1,1] x gamma[2,1] (the paper's 1.5, 2.5 times 1 ... 16) x the
  observer gain l (all entries, 25 and 100);
- ``tau-m``: tau (the paper's 1) x m (all entries, the paper's 1; 0.1 is the lower bound of the ready
  tuning configs' box) x gamma (all entries 0.75 or 1.5; the paper's are 1.5 and 2.5);
- ``c_hat0``: the initial hysteresis-slope estimate c_hat(0) (both outputs; printed 0.05, the true c = 5),
  whose smallness makes the control kick of the first microseconds, x tau (to 16, past the tuning box's
  10) x m (to 0.05, below its 0.1).

Writes ``benchmarks/results/ise-sensitivity.json`` (table "ISE sensitivity" in docs/tuning.md).

``--check CONFIG`` runs no scan: it takes the scan's lowest-ISE gain set among those within +10 % max |u|
of the paper's gains whose scanned values CONFIG's tuner can reach (inside its ``[trainable]`` box) and checks it as ``ctrljax tune`` checks tuned gains (``tuning_budgets.final_check``:
CONFIG's held-out validation scenarios over its ``check_t1`` on the model of ``check_set``, against the
paper's gains), a second measurement of the 1 s, one-scenario scan; written into the result file as ``check``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "ise-sensitivity.json"

GRIDS = {
    "gains": {"gamma[1,1]": [1.5, 3.0, 6.0, 12.0, 24.0], "gamma[2,1]": [2.5, 5.0, 10.0, 20.0, 40.0], "l": [25.0, 100.0]},
    "tau-m": {"tau": [0.25, 0.5, 1.0, 2.0, 4.0, 8.0], "m": [0.1, 0.25, 1.0, 4.0], "gamma": [0.75, 1.5]},
    "c_hat0": {"c_hat0": [0.05, 0.2, 0.5, 1.0, 2.0, 5.0], "tau": [1.0, 4.0, 8.0, 10.0, 16.0], "m": [0.05, 0.1, 0.25, 1.0]},
}


def _n_save(t1: float) -> int:
    """Save points of a 0.5 ms grid over [0, t1] (max |u|'s peaks are a few ms wide)."""
    return int(round(t1 / 5e-4)) + 1


def _doc(axes: dict, t1: float, example: str = "ex1-feasible") -> dict:
    ax = {name: {"kind": "grid", "values": values} for name, values in axes.items()}
    return {"sweep": {"description": "ISE sensitivity", "example": example, "controller": "paper", "seed": 0,
                      "chunk": 25, "trajectories": False},
            "set": {"t1": t1, "n_save": _n_save(t1), "max_steps": 400000}, "axes": ax}


def _runs(doc: dict, tmp: Path, name: str) -> list:
    import ctrljax
    from ctrljax.sweep import run_sweep

    out = tmp / name
    run_sweep(doc, out, progress=False, plots=False, _print=False)
    ds = ctrljax.load_results(out)
    coords = [c for c in ds.coords if c not in ("run", "output", "step")]
    rows = []
    for i in range(ds.sizes["run"]):
        rows.append(dict({c: float(ds[c].values[i]) for c in coords}, status=str(ds.status_name.values[i]),
                         ISE_normalised=float(np.sum(ds.ISE_normalised.values[i])),
                         max_abs_u=float(np.max(ds.max_abs_u.values[i])), num_steps=int(ds.num_steps.values[i])))
    return rows


def _paper(t1: float, example: str = "ex1-feasible") -> dict:
    """The paper's gains, same model, grid and horizon (the reference of every ratio)."""
    import ctrljax

    res = ctrljax.simulate(example, t1=t1, n_save=_n_save(t1))
    outs = res.metrics["outputs"]
    return dict(status=res.status, ISE_normalised=float(sum(o["ISE_normalised"] for o in outs)),
                max_abs_u=float(max(o["max_abs_u"] for o in outs)), num_steps=int(res.metrics["num_steps"]))


def _axes(doc: dict) -> dict:
    """Result-file coordinate name -> the scanned parameter's name (``gamma_1_1`` -> ``gamma[1,1]``)."""
    return {n.replace("[", "_").replace(",", "_").replace("]", ""): n for g in doc["grids"].values() for n in g["axes"]}


def lowest_within(doc: dict, limit: float = 1.1, inside=lambda run: True) -> dict:
    """The scan's run that ended ok with the lowest ISE_normalised among those with max |u| at most
    ``limit`` times the paper gains' and ``inside(run)``."""
    ok = [r for g in doc["grids"].values() for r in g["runs"]
          if r["status"] == "ok" and r["max_abs_u"] <= limit * doc["paper"]["max_abs_u"] and inside(r)]
    if not ok:
        raise SystemExit(f"ise_sensitivity --check: no scanned gain set within {limit:g} x the paper gains' max |u| and the config's box")
    return min(ok, key=lambda r: r["ISE_normalised"])


def check_point(config: str, out: Path) -> dict:
    """``--check``: the lowest-ISE gain set within the limit and inside CONFIG's trainable box (a point the
    config's tuner can reach), through ``tuning_budgets.final_check`` on CONFIG."""
    from ctrljax import tuning as T
    from ctrljax.io import atomic_write_text
    from benchmarks.common import code_provenance
    from benchmarks.tuning_budgets import final_check

    doc = json.loads(out.read_text())
    cfg = T.parse_tune_config(config)
    setup = T.build_setup(cfg)
    box = {t.name: (float(np.max(t.lower)), float(np.min(t.upper))) for t in setup.trainables}
    axes = _axes(doc)

    def settable(run):   # every scanned name of the run is trained by CONFIG, whole, at a value inside its box
        named = [(axes[k], v) for k, v in run.items() if k in axes]
        return all("[" not in n and n in box and box[n][0] <= v <= box[n][1] for n, v in named)

    point = lowest_within(doc, inside=settable)
    params = {t.name: np.asarray(t.init, dtype=float).tolist() for t in setup.trainables}
    for key, value in point.items():
        if key in axes:      # not status, ISE_normalised, max_abs_u, num_steps
            params[axes[key]] = [float(value)] * len(params[axes[key]])
    t0 = time.perf_counter()
    chk = final_check(cfg, dict(seed=int(cfg["tune"].get("seed", 0)), params=params))
    doc["check"] = dict(chk, config=config, point=point, box={k: list(v) for k, v in box.items()}, code=code_provenance(),
                        wall_s=time.perf_counter() - t0)
    atomic_write_text(out, json.dumps(doc, indent=1) + "\n")
    return doc["check"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=1.0)
    ap.add_argument("--example", default="ex1-feasible", help="the example scanned (its nominal scenario)")
    ap.add_argument("--grids", nargs="+", choices=list(GRIDS), default=list(GRIDS),
                    help="the grids to scan (the gains grid starts at ex1's paper gammas)")
    ap.add_argument("--out", default=None, help="default: benchmarks/results/ise-sensitivity.json for ex1-feasible, "
                                                "ise-sensitivity-EXAMPLE.json otherwise")
    ap.add_argument("--check", metavar="CONFIG", default=None,
                    help="run no scan: check the lowest-ISE gain set within +10 %% max |u| on CONFIG's validation scenarios")
    a = ap.parse_args(argv)
    a.out = a.out or str(OUT if a.example == "ex1-feasible" else OUT.with_name(f"ise-sensitivity-{a.example}.json"))
    if a.check:
        c = check_point(a.check, Path(a.out))
        print(f"{c['point']}: {c['t1']:g} s check ISE_normalised {c['change']['ISE_normalised_pct']:+.1f} %, "
              f"max |u| {c['change']['max_abs_u_pct']:+.1f} %, all ok {c['after']['all_ok']}")
        return 0
    from ctrljax.io import atomic_write_text
    from benchmarks.common import code_provenance, machine_info
    from ctrljax.params import Options

    t0 = time.perf_counter()
    # peak_points: where max |u| also looks (ctrljax.metrics; 0 or absent: the 0.5 ms grid alone)
    res = dict(doc=__doc__, t1=a.t1, machine=machine_info(), code=code_provenance(), peak_points=Options().peak_points,
               example=a.example, paper=_paper(a.t1, a.example), paper_20s=_paper(20.0, a.example), grids={})
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.grids:
            axes = GRIDS[name]
            res["grids"][name] = dict(axes=dict(axes), runs=_runs(_doc(axes, a.t1, a.example), Path(tmp), name))
            print(f"{name}: {len(res['grids'][name]['runs'])} runs", flush=True)
    res["wall_s"] = time.perf_counter() - t0
    atomic_write_text(Path(a.out), json.dumps(res, indent=1) + "\n")
    ok = [r for g in res["grids"].values() for r in g["runs"] if r["status"] == "ok"]
    best = min(ok, key=lambda r: r["ISE_normalised"])
    print(f"paper ISE_normalised {res['paper']['ISE_normalised']:.5g}; lowest in the scans {best['ISE_normalised']:.5g} "
          f"({100 * (best['ISE_normalised'] / res['paper']['ISE_normalised'] - 1):+.1f} %) at {best}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
