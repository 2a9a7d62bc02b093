"""The default run is converged (issue 10): against a tight reference of the same formulation and
against the independent rate formulation (2), on the first second of ex1-feasible.

The full 20 s study is ``python -m benchmarks.convergence`` (README "Numerics"); this is the
part that fits the test budget. Criterion (the issue's): max_t |a - b| / max_t |b| <= 1e-3 for
y, e, v, u, x_hat, and |a/b - 1| <= 1e-3 for each cost integral. The default controls the
local error to rtol 1e-9; over one second of a contracting loop the global error is a modest
multiple of that, so 1e-3 leaves room only for the turning-point and formulation effects the
test is there to catch (a closed form without the turning-point error estimate was 1.5e-3 off
in u on this horizon, measured while building it).
"""

import sys
from pathlib import Path

import pytest

import ctrljax

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `benchmarks` lives at the repo root
from benchmarks.convergence import SIGNALS, errors  # noqa: E402  (the 20 s study's own error measure)

T1, N_SAVE = 1.0, 1001


def _run(*sets):
    return ctrljax.simulate("ex1-feasible", overrides=list(sets) + [f"n_save={N_SAVE}"], t1=T1)


def _errors(a, b):
    """max-norm errors per signal and the largest cost-integral error (the issue's criterion)."""
    err = errors(a, b)
    return {**{k: err[f"{k}_max"] for k in SIGNALS}, "costs": err["cost_max"]}


@pytest.fixture(scope="module")
def runs():
    return {
        "default": _run(),
        "ref-closed-form": _run("solver=dopri8", "rtol=1e-11", "atol=1e-13"),
        "ref-rate": _run("hysteresis=rate", "solver=dopri8", "rtol=1e-10", "atol=1e-12"),
    }


@pytest.mark.parametrize("ref", ["ref-closed-form", "ref-rate"])
def test_default_is_converged(runs, ref):
    assert all(r.status == "ok" for r in runs.values())
    err = _errors(runs["default"], runs[ref])
    assert max(err.values()) <= 1e-3, err


def test_the_two_references_agree(runs):
    err = _errors(runs["ref-rate"], runs["ref-closed-form"])
    assert max(err.values()) <= 1e-3, err


def test_closed_form_takes_fewer_steps_than_the_rate_form_at_equal_tolerance(runs):
    rate = _run("hysteresis=rate")
    assert rate.status == "ok"
    assert runs["default"].metrics["num_steps"] < rate.metrics["num_steps"]
    err = _errors(rate, runs["ref-closed-form"])
    assert max(err.values()) <= 1e-3, err


@pytest.mark.parametrize("D, bursts_expected", [(0.5, True), (2.5, False)])
def test_bursts_start_only_at_turns_after_which_the_hysteresis_slope_is_negative(D, bursts_expected):
    # ex2 to 0.85 s on a 0.1 ms grid holds its first burst (0.777 s; README "Where each burst starts"). With the
    # default data (D = 0.5 < c/2) every burst follows a turn of v whose slope D - rho s h is negative;
    # with D = c/2 no turn can have a negative slope (|h| <= (c - D)/rho), and no turn bursts.
    from benchmarks.reversals import BURST_TV, slim, turn_stats

    res = ctrljax.simulate("ex2", overrides=[f"D={D}", "n_save=8501"], t1=0.85)
    assert res.status == "ok"
    stats = turn_stats(slim(res))
    assert stats["turns"] > 0
    assert stats["bursts_after_nonnegative"] == 0, stats["burst_turns"]
    assert (stats["bursts"] > 0) == bursts_expected, stats["burst_turns"]
    if not bursts_expected:
        assert stats["negative_slope"] == 0 and stats["min_slope"] >= 2 * D - 5.0
    assert all(b["tv_rate_after"] > BURST_TV for b in stats["burst_turns"])
