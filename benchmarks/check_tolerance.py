"""Is a tuned run's 20 s check converged? ``python -m benchmarks.check_tolerance CONFIG DIR``.

``ctrljax tune CONFIG --out DIR`` ends with a check: the config's held-out validation scenarios over
``[tune] check_t1`` on the model of ``check_set`` (the example's defaults: the closed form (3), Dopri8
at the example's rtol 1e-9, atol 1e-11), the paper's gains against ``DIR/tuned.toml``. The changes it
reports (ISE_normalised, max |u| with the control kick, control energy) are differences of two solves
each, and the headline of item 4 of issue 16 rests on them. This script computes the same check again

- at tighter tolerances (``--rtol``, each with atol = rtol / 100; default 1e-11): the same discretisation
  converged further, and
- on the rate form (2) of the hysteresis (``--rate``, at ``--rate-rtol``, default 1e-10, the rtol of the
  convergence references, benchmarks/convergence.py): another formulation of the same model, integrated
  without the closed form's memory point (README "The hysteresis formulation"), whose step count at these
  tolerances is several times the closed form's,

so that a difference between the rows measures the numerical error of the reported changes. The rows
past the check's own run with ``--max-steps`` (default 3,000,000, as the convergence references); a row
where a run did not end ok (its statuses are kept) is no reference. The
objective column of ``ctrljax tune``'s check is not computed (it needs the training batch's normalisers);
everything else is the check's own code (``ctrljax.tuning.report.long_check``). Writes
``benchmarks/results/check-tolerance-DIRNAME.json`` (line ``check-tolerance-DIRNAME`` in docs/tuning.md).
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
#: what each row keeps of the check's sides
KEEP = ("ISE_normalised", "control_energy", "max_abs_u", "max_v_variation_rate", "all_ok", "status")


def tuned_run(config: str, folder: str) -> tuple:
    """``(setup, z0, z1)`` of the finished run in ``folder`` (of ``config``): the paper's and the tuned gains."""
    from ctrljax import tuning as T
    from benchmarks.tuning_budgets import flat_values

    setup = T.build_setup(T.parse_tune_config(config))
    tuned = tomllib.loads((Path(folder) / "tuned.toml").read_text())["tuned"]
    return setup, setup.reparam.init_z(), setup.reparam.to_z(flat_values(setup.reparam, tuned))


def check_at(run: tuple, **tune) -> dict:
    """The final check of a ``tuned_run``, with ``tune`` replacing [tune] keys of the check's config
    (``rtol``, ``atol``, ``set``, ...)."""
    from ctrljax.tuning.objective import TERMS
    from ctrljax.tuning.report import long_check

    setup, z0, z1 = run
    t0 = time.perf_counter()
    chk = long_check(setup, z0, z1, np.ones(len(TERMS)), **tune)   # unit normalisers: the objective is not reported
    return dict(tune=tune, t1=chk["t1"], set=chk["set"], metrics_grid=chk["before"]["metrics_grid"],
                change={k: v for k, v in chk["change"].items() if not k.startswith("objective")},
                **{side: {k: chk[side][k] for k in KEEP} for side in ("before", "after")},
                wall_s=time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", help="the run's tuning config (sweeps/...toml)")
    ap.add_argument("folder", help="the run's --out (with tuned.toml)")
    ap.add_argument("--rtol", type=float, nargs="+", default=[1e-11], help="tighter tolerances (atol = rtol / 100)")
    ap.add_argument("--rate", action="store_true", help="also on the rate form (2), at --rate-rtol")
    ap.add_argument("--rate-rtol", type=float, default=1e-10, help="the rate form's rtol (atol = rtol / 100)")
    ap.add_argument("--max-steps", type=int, default=3_000_000, help="max_steps of the rows past the check's own")
    ap.add_argument("--out", default=None, help="default: benchmarks/results/check-tolerance-FOLDERNAME.json")
    a = ap.parse_args(argv)
    for r in [*a.rtol, a.rate_rtol]:
        if not 0 < r < 1e-9:
            raise SystemExit(f"--rtol {r:g}: give tolerances below the check's own 1e-9 (e.g. 1e-11)")
    from ctrljax.io import atomic_write_text
    from benchmarks.common import code_provenance, machine_info

    folder = Path(a.folder)
    if not (folder / "tuned.toml").exists():
        raise SystemExit(f"{folder}: no tuned.toml; give the --out of a finished `ctrljax tune {a.config}`")
    out = Path(a.out) if a.out else RESULTS / f"check-tolerance-{folder.name}.json"
    run = tuned_run(a.config, str(folder))
    rows = [dict(label="the check (example defaults)", **check_at(run))]
    print(f"{rows[-1]['label']}: {rows[-1]['change']}", flush=True)
    for r in sorted(a.rtol, reverse=True):
        rows.append(dict(label=f"closed form, rtol {r:g}", **check_at(run, rtol=r, atol=r / 100, max_steps=a.max_steps)))
        print(f"{rows[-1]['label']}: {rows[-1]['change']}", flush=True)
    if a.rate:
        r = a.rate_rtol
        rows.append(dict(label=f"rate form (2), rtol {r:g}", **check_at(run, rtol=r, atol=r / 100,
                                                                        max_steps=a.max_steps, set=["hysteresis=rate"])))
        print(f"{rows[-1]['label']}: {rows[-1]['change']}", flush=True)
    doc = dict(doc=__doc__, config=a.config, folder=str(folder), rows=rows, machine=machine_info(), code=code_provenance())
    atomic_write_text(out, json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
