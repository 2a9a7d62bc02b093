"""How far the tracking cost moves with the trainable gains (issue 16, the -50 % ISE target):
``python -m benchmarks.ise_sensitivity``.

The tuners of ``docs/tuning.md`` lower the validation ISE_normalised = sum_m int (e_m/mu)^2 by
15-30 %, never by the issue's 50 %. This scans the trainable design constants one pair at a time
with ``ctrljax sweep`` on ex1-feasible from the paper's initial state (default model, ``--t1`` s;
the paper's gains are also run over 20 s, to show how much of a 20 s run's ISE the short horizon
holds) and records, per run, the ISE_normalised (summed over the outputs), max |u| (on a 0.5 ms grid
and, since ``Options.peak_points``, the control kick of the first microseconds: ``peak_points`` in the
result) and the status, next to the paper's gains:

- ``gains``: the step-1 gains gamma[1,1] x gamma[2,1] (the paper's 1.5, 2.5 times 1 ... 16) x the
  observer gain l (all entries, 25 and 100);
- ``tau-m``: tau (the paper's 1) x m (all entries, the paper's 1; 0.1 is the lower bound of the ready
  tuning configs' box) x gamma (all entries 0.75 or 1.5; the paper's are 1.5 and 2.5).

Writes ``benchmarks/results/ise-sensitivity.json`` (table "ISE sensitivity" in docs/tuning.md).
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
}


def _n_save(t1: float) -> int:
    """Save points of a 0.5 ms grid over [0, t1] (max |u|'s peaks are a few ms wide)."""
    return int(round(t1 / 5e-4)) + 1


def _doc(axes: dict, t1: float) -> dict:
    ax = {name: {"kind": "grid", "values": values} for name, values in axes.items()}
    return {"sweep": {"description": "ISE sensitivity", "example": "ex1-feasible", "controller": "paper", "seed": 0,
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


def _paper(t1: float) -> dict:
    """The paper's gains, same model, grid and horizon (the reference of every ratio)."""
    import ctrljax

    res = ctrljax.simulate("ex1-feasible", t1=t1, n_save=_n_save(t1))
    outs = res.metrics["outputs"]
    return dict(status=res.status, ISE_normalised=float(sum(o["ISE_normalised"] for o in outs)),
                max_abs_u=float(max(o["max_abs_u"] for o in outs)), num_steps=int(res.metrics["num_steps"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=1.0)
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args(argv)
    from ctrljax.io import atomic_write_text
    from benchmarks.common import code_provenance, machine_info
    from ctrljax.params import Options

    t0 = time.perf_counter()
    # peak_points: where max |u| also looks (ctrljax.metrics; 0 or absent: the 0.5 ms grid alone)
    res = dict(doc=__doc__, t1=a.t1, machine=machine_info(), code=code_provenance(), peak_points=Options().peak_points,
               paper=_paper(a.t1), paper_20s=_paper(20.0), grids={})
    with tempfile.TemporaryDirectory() as tmp:
        for name, axes in GRIDS.items():
            res["grids"][name] = dict(axes=dict(axes), runs=_runs(_doc(axes, a.t1), Path(tmp), name))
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
