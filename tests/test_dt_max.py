"""Options.dt_max: the cap on the solver's step reaches the step-size controller."""

import pytest

import ctrljax
from ctrljax.params import Options, ParameterError


def test_dt_max_caps_the_step():
    """With a cap c no accepted step is longer than c, so a run over t1 takes at least t1 / c steps;
    c is set to half the uncapped run's mean step, so the capped run must take at least twice its steps."""
    t1 = 0.02
    free = ctrljax.simulate("ex1-feasible", t1=t1, overrides=["n_save=3"]).metrics["num_steps"]
    cap = t1 / (2 * free)
    capped = ctrljax.simulate("ex1-feasible", t1=t1, overrides=["n_save=3", f"dt_max={cap!r}"])
    assert capped.status == "ok"
    assert capped.metrics["num_steps"] >= t1 / cap * (1 - 1e-9), (free, capped.metrics["num_steps"])


@pytest.mark.parametrize("value", [-1e-3, float("inf"), float("nan"), True])
def test_dt_max_rejects_a_bad_value_with_the_fix(value):
    with pytest.raises(ParameterError, match=r"dt_max=.*finite number >= 0.*--set dt_max=1e-3"):
        Options(dt_max=value)
