"""Options.tol_scale: the per-state absolute tolerance of ClosedLoop.atol and the runs that use it."""

import jax.numpy as jnp
import numpy as np
import pytest

import ctrljax
from ctrljax.params import ParameterError
from ctrljax.simulate import make_loop, solve_closed_loop


def _loop(example="ex1-feasible", *sets, t1=1.0):
    cfg = ctrljax.load_config(example).with_overrides(list(sets), t1=t1)
    loop = make_loop(cfg)
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    return loop, params


@pytest.mark.parametrize("example", ["ex1-feasible", "ex2"])
def test_law_scale_floors_only_the_detector_filters(example):
    """Under "law" the absolute tolerance is atol + rtol s with s = kappa_c on the energy E and 1 on
    v_lp, and atol on every other entry of the flat state; "state" and the laws without the detector's
    filters keep the scalar atol."""
    loop, params = _loop(example, "tol_scale=law")
    o = loop.options
    prepared = loop.prepare(params)
    layout = loop.layout(loop.initial_state(prepared))
    atol = np.asarray(loop.atol(prepared, layout))
    expected = np.full(sum(layout.sizes), o.atol)
    expected[layout.span("hf_energy")] = o.atol + o.rtol * np.broadcast_to(np.asarray(params["kappa_c"]), (2,))
    expected[layout.span("v_lp")] = o.atol + o.rtol * 1.0
    np.testing.assert_array_equal(atol, expected)
    for sets in (["tol_scale=state"], ["tol_scale=law", "c_hat_law=fixed"]):
        other, p = _loop(example, *sets)
        pp = other.prepare(p)
        assert other.atol(pp, other.layout(other.initial_state(pp))) == other.options.atol


def test_tol_scale_rejects_an_unknown_value_with_the_choices():
    with pytest.raises(ParameterError, match=r"tol_scale='relative'.*state, law"):
        ctrljax.load_config("ex1-feasible").with_overrides(["tol_scale=relative"])


def test_sensitivity_under_the_law_scale_integrates_the_same_state():
    """solve_sensitivity takes the per-state atol for its state half (and the scalar atol for the
    tangent half): its state agrees with solve_closed_loop's under the same option to 1e3 rtol (two
    solves of one ODE with different step sequences, as tests/test_sensitivity.py)."""
    ts = jnp.asarray([0.0, 2.5e-4, 1e-3])
    loop, params = _loop("ex1-feasible", "tol_scale=law", "hysteresis=rate", t1=float(ts[-1]))
    sen = ctrljax.solve_sensitivity(loop, params, {"gamma": params["gamma"]}, ts)
    assert bool(sen.successful)
    raw = solve_closed_loop(loop, params, ts)
    for name in ("x", "x_hat", "hf_energy"):
        a, b = np.ravel(np.asarray(getattr(sen.ys, name))), np.ravel(np.asarray(getattr(raw.ys, name)))
        assert np.linalg.norm(a - b) <= 1e3 * loop.options.rtol * np.linalg.norm(b), name


@pytest.mark.parametrize("scale", ["state", "law"])
def test_retaken_steps_reproduce_the_controllers_error_estimate(scale):
    """benchmarks.step_limits.error_shares retakes every accepted step of a window from its start
    state: each was accepted, so its RMS scaled error is at most 1 (to rounding: the retaken step is
    compiled in another program), and the leaves' shares of the squared error sum to 1."""
    from benchmarks.step_limits import error_shares

    d = error_shares("ex1-feasible", window=(0.5, 0.52), n_lengths=1, sets=[f"tol_scale={scale}"])
    assert d["steps"] > 10
    assert d["replayed_norm_max"] <= 1.0 + 1e-9
    assert abs(sum(v["share"] for v in d["leaves"].values()) - 1.0) < 1e-12
    assert sum(v["steps_largest"] for v in d["leaves"].values()) == d["steps"]
