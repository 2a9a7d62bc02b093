"""Benchmarks (issue 6): the contenders agree on the trajectory, and the entry point runs.

No timing assertions. Both tests share one process, so the ctrljax and flat-vector-field
compilations of the first are reused by the second (the whole file takes well under a minute
on an idle 2-core machine).
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `benchmarks` lives at the repo root

pytest.importorskip("control")

from benchmarks import run as bench_run
from benchmarks.common import make_workload, normalised_error
from benchmarks.contenders import ControlContender, CtrljaxSingle, ScipyContender
from benchmarks.sections import agreement_threshold, reference_solution

HORIZON = 0.05  # the smoke horizon, so the compiled functions are shared with test_smoke_run


@pytest.fixture(scope="module")
def workload():
    return make_workload("ex1-feasible", HORIZON)


def test_contenders_agree(workload):
    w = workload
    ctrl = CtrljaxSingle(w)
    y_c, st = ctrl.run()
    assert st["status"] == "ok"
    rk45 = ScipyContender(w, "RK45")
    ref, _ = reference_solution(w, rk45.f)
    runs = {"ctrljax": (y_c, st["steps"])}
    y, s = rk45.run()
    runs["RK45"] = (y, s["steps"])
    y, s = ScipyContender(w, "LSODA").run()
    runs["LSODA"] = (y, None)
    y, s = ControlContender(w).run()
    runs["python-control"] = (y, None)
    threshold = agreement_threshold(max(runs["ctrljax"][1], runs["RK45"][1]))
    for name, (y, _) in runs.items():
        assert y.shape == ref.shape, name
        err = normalised_error(y, ref, w.rtol, w.atol)
        assert err <= threshold, f"{name}: {err:.1f} local tolerances from the reference (allowed {threshold})"
    # python-control wraps solve_ivp RK45: same vector field, same steps, same answer
    np.testing.assert_allclose(runs["python-control"][0], runs["RK45"][0], rtol=1e-12, atol=1e-14)
    # and ctrljax vs scipy RK45 directly
    assert normalised_error(runs["RK45"][0], y_c, w.rtol, w.atol) <= threshold


def test_smoke_run(tmp_path):
    res = bench_run.run("smoke", tmp_path, plot=True)
    assert not res.get("errors"), res.get("errors")
    files = list(tmp_path.glob("*.json"))
    assert len(files) == 1
    data = json.loads(files[0].read_text())
    assert data["mode"] == "smoke"
    assert data["contenders"][0]["all_agree"]
    assert data["batch_sweep"]["rows"][-1]["ok"] == data["batch_sweep"]["rows"][-1]["batch"]
    assert "| contender |" in data["table_markdown"]
    assert list(tmp_path.glob("*.png"))
