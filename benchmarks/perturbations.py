"""How much the default 20 s run's outcome depends on its last bits (issue 10):
``python -m benchmarks.perturbations [--example ex2] [--horizon 20]``.

ex2's default run goes through bursts of chattering (``benchmarks/burst.py``) in which no two runs
agree pointwise. This benchmark measures what that means for a user's run: the default run, the
same run with the initial output x_{1,1}(0) changed by a relative ``DELTAS`` (1e-13 is a few ulps,
the size of a change in rounding anywhere in the vector field), and with rtol changed by
``RTOL_FACTORS``. Per run: the status, the time it ended, the solver's steps, ISE_normalised and the
largest funnel use |e|/bound of each output; a run that ends ``solver_failed`` is run again
with the ``STALL_PROBE`` values of ``stall_ratio``. The parameters are traced, so the x0 variants share
one compile; each rtol is a compile of its own.

Found by a refactor of the vector field that changed only its rounding (stop 34; merged in stop 35):
before the noise floor below, its default ex2 run ended ``solver_failed`` in the first burst. The cause was the turning-point check of ``MemoryRefresh`` reading v's rounding noise
as an overshoot (its docstring); since commit 584faab an overshoot counts only beyond twice that
noise. ``--label`` keeps runs of other code next to the current code's in the same file: run this
script from a worktree that has the other code (``cd WORKTREE && PYTHONPATH=. python -m
benchmarks.perturbations --label L``, with this file and the JSON copied there), then copy the JSON back.

Writes ``benchmarks/results/<example>-perturbations.json`` (one entry per label, default "main"; each entry
records the commit it ran on).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

DELTAS = (1e-13, -1e-13, 1e-11, -1e-11, 1e-9, -1e-9)
RTOL_FACTORS = (0.99, 1.01)
STALL_PROBE = (1e-15, 0.0)   # a run that ends solver_failed is run again with these stall_ratio (0: the check off)
OUT = Path(__file__).resolve().parent / "results"


def runs(cfg) -> list:
    """(label, overrides) of the default run and its perturbations."""
    x11 = float(np.asarray(cfg.params["x0"])[0, 0])
    out = [("default", [])]
    out += [(f"x0[1,1] x (1 {d:+.0e})", [f"x0[1,1]={x11 * (1.0 + d)!r}"]) for d in DELTAS]
    out += [(f"rtol x {f:g}", [f"rtol={cfg.options.rtol * f!r}"]) for f in RTOL_FACTORS]
    return out


def ending(res) -> dict:
    """How a run ended: status, the time it stopped and the solver's steps."""
    return {"status": str(res.status), "t_end": float(res.metrics["t_end"]), "num_steps": int(res.metrics["num_steps"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--example", default="ex2")
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--label", default="main", help="the entry of the JSON this run replaces")
    a = ap.parse_args(argv)
    import ctrljax
    from ctrljax.io import atomic_write_text

    from .common import code_provenance, machine_info

    cfg = ctrljax.load_config(a.example)
    rows = []
    for label, overrides in runs(cfg):
        t0 = time.perf_counter()
        res = ctrljax.simulate(cfg, overrides=overrides, t1=a.horizon)
        outs = res.metrics["outputs"]
        rows.append({"run": label, "overrides": overrides, **ending(res),
                     "ISE_normalised": [float(o["ISE_normalised"]) for o in outs],
                     "max_funnel_ratio": [float(o["max_funnel_ratio"]) for o in outs],
                     "wall_s": round(time.perf_counter() - t0, 1)})
        print(rows[-1], flush=True)
        if rows[-1]["status"] == "solver_failed":  # the stall check: does a smaller ratio, or none, get through?
            rows[-1]["stall_ratio_probe"] = []
            for ratio in STALL_PROBE:
                again = ctrljax.simulate(cfg, overrides=overrides + [f"stall_ratio={ratio!r}"], t1=a.horizon)
                rows[-1]["stall_ratio_probe"].append({"stall_ratio": ratio, **ending(again)})
                print("  stall_ratio", rows[-1]["stall_ratio_probe"][-1], flush=True)
    code = code_provenance()
    path = OUT / f"{a.example}-perturbations.json"
    doc = json.loads(path.read_text()) if path.exists() else {"doc": __doc__, "example": a.example, "labels": {}}
    doc["doc"] = __doc__
    doc["labels"][a.label] = {"commit": code["commit"] + (" + local changes" if code["ctrljax_dirty"] else ""), "horizon": a.horizon,
                              "machine": machine_info(), "rows": rows}
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
