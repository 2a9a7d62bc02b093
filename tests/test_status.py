"""Run statuses: one enumeration, stable codes, messages that name the fix, `simulate --strict`."""

import json

import pytest

from ctrljax.cli import main
from ctrljax.status import STATUS_MESSAGES, STATUS_NAMES, RunStatus, code, is_ok

#: the codes stored in existing metrics.json files and sweep datasets (flag_values)
LEGACY_CODES = ("ok", "funnel_violated", "non_finite", "max_steps", "infeasible_start", "solver_failed", "diverged")


def test_codes_are_the_stored_ones():
    assert STATUS_NAMES == LEGACY_CODES
    for i, name in enumerate(LEGACY_CODES):
        assert code(name) == i and int(getattr(RunStatus, name)._value) == i
        assert RunStatus[getattr(RunStatus, name)] == STATUS_MESSAGES[i]
    assert is_ok([0, 3]).tolist() == [True, False]


@pytest.mark.parametrize("name", [n for n in LEGACY_CODES if n != "ok"])
def test_every_failure_message_says_what_to_change(name):
    what, _, fix = STATUS_MESSAGES[code(name)].partition("; ")
    assert what and fix, STATUS_MESSAGES[code(name)]


def test_strict_exits_1_when_a_run_does_not_end_ok(tmp_path, capsys):
    argv = ["simulate", "--example", "ex1-feasible", "--t1", "0.05", "--set", "n_save=11", "--set", "max_steps=5"]
    assert main(argv + ["--out", str(tmp_path / "lenient")]) == 0
    capsys.readouterr()
    assert main(argv + ["--strict", "--out", str(tmp_path / "strict")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "paper: max_steps" in err[0] and "raise max_steps" in err[0], err
    metrics = json.loads((tmp_path / "strict" / "metrics.json").read_text())
    assert metrics["status"] == "max_steps"
    assert metrics["status_message"] == STATUS_MESSAGES[code("max_steps")]
    assert "max_steps=5" in metrics["status_detail"]
