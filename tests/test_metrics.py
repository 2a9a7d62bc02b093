"""ctrljax.metrics against closed forms on synthetic trajectories (no solves).

One definition serves metrics.json, the sweep dataset and the tuner's report; these tests pin
what it computes. The grid t = linspace(0, 2 pi / w, 4 k + 1) holds the extrema of sin(w t) and
the start of the variation window (t1 / 4) exactly, so every value below is exact up to rounding.
"""

import jax
import numpy as np
import pytest

from ctrljax.closed_loop import COST_NAMES
from ctrljax.metrics import METRIC_NAMES, trajectory_metrics, valid_rows

W = 3.0
T1 = 2 * np.pi / W
TS = np.linspace(0.0, T1, 4 * 50 + 1)
A, OFFSET = np.array([1.0, 0.5]), np.array([0.25, 0.0])   # e_m = A_m sin(w t) + OFFSET_m
B, C = np.array([2.0, 3.0]), np.array([4.0, 0.5])         # v_m = B_m sin(w t), u_m = C_m cos(w t)
D = np.array([[0.1, -0.2], [0.3, 0.0]])                   # x - x_hat, per output and step
UPPER, LOWER = 2.0, -1.0
STEP_EXISTS = np.array([[True, True], [True, False]])     # orders (2, 1)
COST = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, np.nan, 7.0, 8.0]])


def synthetic(valid=None):
    s = np.sin(W * TS)[:, None]
    e = A * s + OFFSET
    y_ref = np.full_like(e, 0.7)
    x = np.zeros((len(TS), 2, 2))
    x[:, :, 0] = y_ref + e
    x[:, :, 1] = np.cos(TS)[:, None]
    return dict(
        ts=TS, valid=np.ones(len(TS), bool) if valid is None else valid, x=x, x_hat=x - D, u=C * np.cos(W * TS)[:, None],
        v=B * s, y_ref=y_ref, upper=np.full_like(e, UPPER), lower=np.full_like(e, LOWER), cost_end=COST, step_exists=STEP_EXISTS,
    )


def metrics(**arrays):
    return jax.tree_util.tree_map(np.asarray, jax.jit(trajectory_metrics)(**arrays))


def test_closed_forms_on_the_full_horizon():
    m = metrics(**synthetic())
    assert set(METRIC_NAMES) | {"observer_error_rms"} == set(m)
    # |e| / bound: (A + offset) / upper on the positive side, (A - offset) / |lower| on the negative
    np.testing.assert_allclose(m["max_funnel_ratio"], np.maximum((A + OFFSET) / UPPER, (A - OFFSET) / -LOWER), rtol=1e-14)
    np.testing.assert_allclose(m["final_abs_e"], OFFSET, atol=1e-14)           # sin(2 pi) = 0
    np.testing.assert_allclose(m["max_abs_v"], B, rtol=1e-14)
    np.testing.assert_allclose(m["max_abs_u"], C, rtol=1e-14)
    # v over [T1/4, T1]: sin from 1 to -1 to 0, variation 3 B in 3 pi / (2 w) seconds
    np.testing.assert_allclose(m["v_variation_rate"], 2 * B * W / np.pi, rtol=1e-12)
    np.testing.assert_allclose(m["observer_error_rms"], np.where(STEP_EXISTS, np.abs(D), np.nan), rtol=1e-14)
    for k, name in enumerate(COST_NAMES):  # the solver's integrals; an output with a non-finite one: NaN
        np.testing.assert_array_equal(m[name], [COST[0, k], np.nan])


def test_points_after_t_end_and_non_finite_rows_are_not_used():
    arrays = synthetic()
    stop = len(TS) // 8                      # t_end = T1 / 8: sin rises to sin(pi / 4)
    valid = np.asarray(valid_rows(TS, TS[stop], False))
    assert valid.sum() == stop + 1
    arrays["valid"] = valid
    arrays["x"][stop + 1:] = np.inf           # what diffrax leaves after an early stop
    arrays["v"][stop + 1:] = 1e300
    # a blown-up point before t_end: e non-finite there, so that row is left out everywhere
    bad = stop // 2
    arrays["x"][bad, 1, 0] = np.nan
    arrays["u"][bad] = 1e9
    m = metrics(**arrays)
    used = np.arange(stop + 1) != bad
    s = np.sin(W * TS[: stop + 1])[used]
    np.testing.assert_allclose(m["max_abs_u"], C * np.max(np.abs(np.cos(W * TS[: stop + 1])[used])), rtol=1e-14)
    np.testing.assert_allclose(m["max_abs_v"], B * np.max(np.abs(s)), rtol=1e-14)
    np.testing.assert_allclose(m["final_abs_e"], np.abs(A * np.sin(W * TS[stop]) + OFFSET), rtol=1e-14)
    assert np.isnan(m["v_variation_rate"]).all()   # the window was not reached


def test_infeasible_start_uses_t0_only():
    valid = np.asarray(valid_rows(TS, TS[-1], True))
    assert valid.tolist() == [True] + [False] * (len(TS) - 1)
    m = metrics(**synthetic(valid))
    np.testing.assert_allclose(m["max_funnel_ratio"], OFFSET / UPPER, atol=1e-14)   # e(0) = offset
    np.testing.assert_allclose(m["max_abs_u"], C, rtol=1e-14)                       # cos(0) = 1
    np.testing.assert_allclose(m["final_abs_e"], OFFSET, atol=1e-14)


def test_no_usable_point_gives_nan_not_a_number():
    arrays = synthetic()
    arrays["x"][:] = np.nan
    m = metrics(**arrays)
    for name in ("max_funnel_ratio", "final_abs_e", "max_abs_v", "max_abs_u", "observer_error_rms"):
        assert np.isnan(m[name]).all(), name
    # the variation rate reads v at every point reached, whatever e did
    np.testing.assert_allclose(m["v_variation_rate"], 2 * B * W / np.pi, rtol=1e-12)


@pytest.mark.parametrize("start_fraction", [0.25, 0.5])
def test_variation_rate_window(start_fraction):
    from ctrljax.metrics import variation_rate

    # a ramp v = t has variation rate 1 over any window
    np.testing.assert_allclose(variation_rate(TS, TS[:, None], start_fraction), [1.0], rtol=1e-12)


def test_reversals_on_a_sine_through_the_hysteresis():
    # v = sin t on a fine grid, u from the exact memory form (3) refreshed at every grid point: the turns
    # are at t = pi/2 + k pi, each with the slope D - rho s h of (2) at that point, and a smooth v has
    # TV/s over the next window = (1 - cos(window)) / window (v moves away from its extreme as 1 - cos)
    from ctrljax import backlash_from_memory, reversals

    rho, c, D = 1.0, 5.0, 0.5
    t = np.linspace(0.0, 3 * np.pi, 30001)
    v = np.sin(t)

    def refresh(u_prev, pair):   # the memory point moved to every grid point (what MemoryRefresh does per step)
        v_prev, v_now = pair
        u_now = backlash_from_memory(v_now, v_prev, u_prev, rho, c, D)
        return u_now, u_now

    _, u_rest = jax.lax.scan(refresh, 0.0, (v[:-1], v[1:]))
    u = np.concatenate([[0.0], np.asarray(u_rest)])
    r = reversals(t, v[:, None], u[:, None], rho, c, D, settle=0.02, window=0.05)
    np.testing.assert_allclose(r["t"], [np.pi / 2, 3 * np.pi / 2, 5 * np.pi / 2], atol=t[1] - t[0])
    np.testing.assert_array_equal(r["output"], [1, 1, 1])
    s_after = np.array([-1.0, 1.0, -1.0])
    np.testing.assert_allclose(r["slope"], D - rho * s_after * (r["h"]), rtol=1e-12)
    np.testing.assert_allclose(r["h"], u[np.searchsorted(t, r["t"])] - c * v[np.searchsorted(t, r["t"])], rtol=1e-12)
    assert np.all(r["slope"] < 0)  # the sine turns with the band nearly full: |h| > D / rho
    np.testing.assert_allclose(r["tv_rate_after"], (1 - np.cos(0.05)) / 0.05, rtol=2e-3)


def test_reversals_count_only_the_first_turn_of_an_oscillation_and_reject_a_bad_grid():
    from ctrljax import reversals

    t = np.linspace(0.0, 1.0, 10001)
    # a ramp up to 0.5 s, then an oscillation of period 2 ms riding on a ramp down
    v = np.where(t < 0.5, t, 1.0 - t + 0.01 * np.sin(2 * np.pi * 500 * (t - 0.5)))
    r = reversals(t, v[:, None], np.zeros((len(t), 1)), 1.0, 5.0, 0.5, settle=0.02, window=0.02)
    # the one turn is the oscillation's first crest: dv/dt = -1 + 10 pi cos(1000 pi (t - 0.5)) = 0
    first_crest = 0.5 + np.arccos(1 / (10 * np.pi)) / (1000 * np.pi)
    assert len(r["t"]) == 1 and abs(r["t"][0] - first_crest) <= t[1] - t[0], (r["t"], first_crest)
    # 10 periods in the 20 ms after it, each swinging up and down by ~2 x 0.01 (the ramp takes 0.001 per ms
    # off the rises and adds it to the falls): TV ~ 0.4 in 20 ms, 20/s
    assert 18.0 < r["tv_rate_after"][0] < 22.0, r["tv_rate_after"]
    with pytest.raises(ValueError, match="t must be increasing"):
        reversals(t[::-1], v[:, None], v[:, None], 1.0, 5.0, 0.5)
    with pytest.raises(ValueError, match="v has shape"):
        reversals(t, v[1:, None], v[:, None], 1.0, 5.0, 0.5)
    with pytest.raises(ValueError, match="settle = 0"):
        reversals(t, v[:, None], v[:, None], 1.0, 5.0, 0.5, settle=0)


def test_peak_points_merge_into_the_save_grid_under_jit():
    """with_peak_points under jit with a traced grid: sorted, the save grid at save_index exactly,
    and the geometric points over [1e-7 s, min(1 s, t1)] in between (a repeat of a save point kept)."""
    from ctrljax.metrics import PEAK_SPAN, peak_points, with_peak_points

    for t1, n_save, n in ((20.0, 2001, 400), (0.5, 3, 7), (1e-8, 3, 4)):
        ts = np.linspace(0.0, t1, n_save)
        grid, idx = jax.jit(with_peak_points, static_argnums=1)(ts, n)
        grid, idx = np.asarray(grid), np.asarray(idx)
        assert grid.shape == (n_save + n,) and np.all(np.diff(grid) >= 0)
        np.testing.assert_array_equal(grid[idx], ts)
        rest = np.delete(grid, idx)
        expect = np.minimum(np.geomspace(PEAK_SPAN[0], max(min(PEAK_SPAN[1], t1), PEAK_SPAN[0]), n), t1)
        np.testing.assert_allclose(rest, expect, rtol=1e-14)
        np.testing.assert_allclose(rest, np.asarray(peak_points(t1, n)), rtol=1e-14)   # eager: XLA rounds pow differently
    grid, idx = with_peak_points(np.linspace(0.0, 1.0, 5), 0)
    np.testing.assert_array_equal(idx, np.arange(5))


def test_maxima_see_the_peak_rows_and_the_rest_only_the_save_grid():
    """save_index: rows outside it (peak points) enter max |u|, |v| and the funnel ratio only; every
    other metric is that of the save grid alone, to the bit."""
    base = synthetic()
    spike = dict(base)
    i = 3                                           # a peak row between save points 2 and 3
    t_peak = 0.5 * (TS[2] + TS[3])
    ins = lambda a, val: np.insert(a, i, val, axis=0)
    x_peak = base["x"][2].copy()
    x_peak[:, 0] = base["y_ref"][2] + np.array([0.9 * UPPER, 0.8 * LOWER])   # e inside the funnel, above the grid's
    spike.update(ts=ins(TS, t_peak), valid=ins(base["valid"], True), x=ins(base["x"], x_peak), x_hat=ins(base["x_hat"], x_peak),
                 u=ins(base["u"], [100.0, -200.0]), v=ins(base["v"], [-50.0, 60.0]), y_ref=ins(base["y_ref"], base["y_ref"][2]),
                 upper=ins(base["upper"], UPPER), lower=ins(base["lower"], LOWER))
    save_index = np.delete(np.arange(len(TS) + 1), i)
    m0, m = metrics(**base), metrics(**spike, save_index=save_index)
    np.testing.assert_array_equal(m["max_abs_u"], [100.0, 200.0])
    np.testing.assert_array_equal(m["max_abs_v"], [50.0, 60.0])
    np.testing.assert_allclose(m["max_funnel_ratio"], [0.9, 0.8], rtol=1e-14)
    for name in set(m) - {"max_abs_u", "max_abs_v", "max_funnel_ratio"}:
        np.testing.assert_array_equal(m[name], m0[name], err_msg=name)
