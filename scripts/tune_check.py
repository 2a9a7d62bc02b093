"""The final check of a finished tuning run, afterwards: ``python scripts/tune_check.py CONFIG RUN_DIR --t1 20``.

Runs ``ctrljax.tuning.report.long_check`` (the validation before/after at another horizon, on the
model of ``--set``, the example's defaults when none are given) for the paper's gains (z0 of CONFIG)
and the run's returned gains (``best_z`` of RUN_DIR/checkpoint.npz), and writes RUN_DIR/check.json
(atomically). ``ctrljax tune`` does the same by itself when the config sets ``[tune] check_t1``; this
is for runs made without it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctrljax import tuning as T  # noqa: E402
from ctrljax.io import atomic_write_text  # noqa: E402
from ctrljax.params import ParameterError  # noqa: E402
from ctrljax.tuning.report import _jsonable, long_check  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", help="the tuning config the run used")
    ap.add_argument("run_dir", type=Path, help="the run's --out folder (holds checkpoint.npz)")
    ap.add_argument("--t1", type=float, default=20.0, help="the check's horizon in seconds (default 20)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="NAME=VALUE",
                    help="the check's model (repeatable); default: the example's defaults")
    a = ap.parse_args(argv)
    ckpt = a.run_dir / "checkpoint.npz"
    if not ckpt.exists():
        raise SystemExit(f"tune_check: {ckpt} does not exist; give the --out folder of a finished `ctrljax tune` run")
    doc = T.parse_tune_config(a.config)
    doc["tune"].update(check_t1=a.t1, check_set=list(a.sets))
    try:
        setup = T.build_setup(doc)
    except ParameterError as err:
        raise SystemExit(f"tune_check: {err}")
    with np.load(ckpt) as data:
        best_z, norm = np.asarray(data["best_z"]), np.asarray(data["norm"])
    if best_z.shape != (setup.reparam.size,):
        raise SystemExit(f"tune_check: {ckpt} holds {best_z.size} trainable entries, {a.config} has {setup.reparam.size}; "
                         "give the config the run used")
    check = long_check(setup, setup.reparam.init_z(), best_z, norm)
    atomic_write_text(a.run_dir / "check.json", json.dumps(_jsonable(check), indent=2) + "\n")
    b, f = check["before"], check["after"]
    print(f"check at {a.t1:g} s ({'default model' if not a.sets else ', '.join(a.sets)}): ISE_normalised "
          f"{b['ISE_normalised']:.4g} -> {f['ISE_normalised']:.4g} ({check['change']['ISE_normalised_pct']:+.1f} %), max |u| "
          f"{b['max_abs_u']:.4g} -> {f['max_abs_u']:.4g} ({check['change']['max_abs_u_pct']:+.1f} %), all ok: "
          f"{b['all_ok']} -> {f['all_ok']}; written to {a.run_dir / 'check.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
