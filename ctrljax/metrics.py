"""Run metrics: the one definition behind ``metrics.json``, the sweep dataset and the tuner's report.

Pure JAX on one run (jit, vmap): :func:`run_metrics` takes a :class:`~ctrljax.simulate.RawSolution`
and returns, per output m,

- ``max_funnel_ratio``: max over the save grid of |e| / bound, the bound on e's side
  (``upper`` for e >= 0, ``-lower`` for e < 0; < 1 inside the funnel);
- ``ISE``, ``IAE``, ``ISE_normalised`` (int (e/mu)^2), ``control_energy`` (int v^2): the solver's
  running integrals up to ``t_end`` (the ``cost`` state, ``closed_loop.COST_NAMES``), NaN if not finite;
- ``final_abs_e``: |e| at the last save point used; ``max_abs_v``, ``max_abs_u``: max |v|, |u| on the
  save grid and its peak points (below);
- ``v_variation_rate``: :func:`variation_rate` of v (smoothness);
- ``observer_error_rms`` (per output and step, NaN for steps a subsystem does not have):
  sqrt(mean (x - x_hat)^2).

"The save grid" is the save points up to ``t_end`` (only t = 0 for an infeasible start) at which
every output's e is finite; a metric with no such point is NaN. The maxima (``max_funnel_ratio``,
``max_abs_v``, ``max_abs_u``) are also taken over the *peak points*: ``Options.peak_points``
geometric points over [1e-7 s, min(1 s, t1)] (:func:`peak_points`) that ``simulate`` and ``sweep``
save besides the save grid (:func:`with_peak_points`), because the control kick of the first
microseconds after t = 0 falls between the points of any uniform grid (docs/tuning.md, "Where max
|u| is"). The other metrics use the save grid only.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _float64  # noqa: F401  (ctrljax computes in float64; README, "Float64")
from .closed_loop import COST_NAMES
from .funnel import funnel_bounds, performance_mu
from .hysteresis import backlash_reversal_slope

__all__ = ["METRIC_NAMES", "METRIC_NOTES", "PEAK_SPAN", "peak_points", "with_peak_points", "signals", "valid_rows",
           "trajectory_metrics", "run_metrics", "variation_rate", "reversals"]

#: per-output scalar metrics (plus ``observer_error_rms``, per output and step)
METRIC_NAMES = ("max_funnel_ratio", "ISE", "IAE", "ISE_normalised", "control_energy", "final_abs_e", "max_abs_v", "max_abs_u", "v_variation_rate")

METRIC_NOTES = (
    "ISE, IAE, ISE_normalised (int (e/mu)^2) and control_energy (int v^2) are integrated by the solver "
    "up to t_end; final/RMS values are taken on the save grid, the maxima (max_funnel_ratio, max_abs_v, "
    "max_abs_u) on the save grid and the peak_points geometric points over [1e-7 s, min(1 s, t1)] "
    "where the control kick of the first microseconds sits (peak_points: in metrics.json; 0: the save "
    "grid only); v_variation_rate is the total "
    "variation of v per second over the last three quarters of the horizon, on the save grid "
    "(smoothness: ~1 for the smooth loop, 1e4 when it chatters; NaN if the run stopped before the window)."
)


#: the span in seconds of the peak points: the control kick after t = 0 sits at 2-150 us for both
#: examples' paper and tuned gains (benchmarks/u_peak.py), and [1e-7, 1] s holds it with margin
PEAK_SPAN = (1e-7, 1.0)


def peak_points(t1, n: int):
    """``n`` geometric points over [PEAK_SPAN[0], min(PEAK_SPAN[1], t1)] (jnp; ``t1`` may be traced),
    clipped to t1 where the horizon ends before the span starts."""
    t1 = jnp.asarray(t1, dtype=float)
    lo = PEAK_SPAN[0]
    return jnp.minimum(jnp.geomspace(lo, jnp.maximum(jnp.minimum(PEAK_SPAN[1], t1), lo), int(n)), t1)


def with_peak_points(ts, n: int):
    """(grid, save_index): the save grid ``ts`` (increasing, from 0) with the ``n`` :func:`peak_points`
    of its horizon merged in, sorted (a point equal to a save point stays, as a repeat), and the rows
    of ``grid`` that are ``ts`` (``grid[save_index] == ts``). Static shapes (len(ts) + n), so it works
    on a traced ``ts`` inside jit / vmap; n = 0 gives ``ts`` itself."""
    ts = jnp.asarray(ts, dtype=float)
    if int(n) == 0:
        return ts, jnp.arange(ts.shape[0])
    merged = jnp.concatenate([ts, peak_points(ts[-1], n)])
    order = jnp.argsort(merged, stable=True)               # a save point sorts before a repeat of it
    position = jnp.argsort(order, stable=True)             # position[i]: where merged[i] went
    return merged[order], position[: ts.shape[0]]


def _variation_rate(t, v, start_fraction=0.25):
    t = jnp.asarray(t)
    v = jnp.asarray(v, dtype=float)
    in_window = t >= start_fraction * t[-1]                    # monotone: a suffix of the grid
    t_first = jnp.min(jnp.where(in_window, t, jnp.inf))
    shape = (-1,) + (1,) * (v.ndim - 1)
    steps = jnp.where(in_window[:-1].reshape(shape), jnp.abs(jnp.diff(v, axis=0)), 0.0)
    tv = jnp.sum(steps, axis=0) / (t[-1] - t_first)
    finite = jnp.all(jnp.where(in_window.reshape(shape), jnp.isfinite(v), True), axis=0)
    return jnp.where(finite, tv, jnp.nan)


def variation_rate(t, v, start_fraction=0.25):
    """Total variation of ``v`` per second over [start_fraction * t[-1], t[-1]] (time on axis 0).

    The smoothness measure of the control signal: a smooth loop tracking a 1 rad/s reference has
    ~1, a chattering one 1e3-1e4. NaN where v is not finite over the whole window (an early stop).
    Resolution-dependent: it can only see oscillations slower than the save grid.
    """
    return np.asarray(_variation_rate(t, v, start_fraction))


def reversals(t, v, u, rho, c, D, settle: float = 0.02, window: float = 0.02) -> dict:
    """The isolated turning points of v along a saved run and what follows each (numpy, one run).

    ``t`` (T,), ``v`` and ``u`` (T, M) on a uniform save grid; ``rho``, ``c``, ``D`` the hysteresis
    (2) per output (scalars broadcast). A turning point is a save time where the sign of the
    increment of v flips after v moved monotonically for at least ``settle`` seconds (so the turns
    inside an oscillation do not count, only the first). For each, sorted by time: ``t``,
    ``output`` (1-based), ``v``, ``h`` = u - c v, ``slope`` = du/dv just after the turn from (2)
    (:func:`ctrljax.hysteresis.backlash_reversal_slope`; negative: u first moves against v) and
    ``tv_rate_after``, the total variation of v per second over the next ``window`` seconds.
    Resolution-dependent like :func:`variation_rate`: use a grid well below the oscillation's
    period (README, "Convergence", uses 0.1 ms)."""
    t = np.asarray(t, float)
    if t.ndim != 1 or len(t) < 3 or not np.all(np.diff(t) > 0):
        raise ValueError(f"reversals: t must be increasing with at least 3 points (got shape {t.shape}); pass the run's save grid")
    v, u = np.asarray(v, float), np.asarray(u, float)
    for name, x in (("v", v), ("u", u)):
        if x.shape[:1] != t.shape:
            raise ValueError(f"reversals: {name} has shape {x.shape}, t has {len(t)} points; pass {name} time first, as saved")
    if not (settle > 0 and window > 0):
        raise ValueError(f"reversals: settle = {settle} and window = {window} must be > 0 seconds (the defaults are 0.02)")
    v, u = v.reshape(len(t), -1), u.reshape(len(t), -1)
    M = v.shape[1]
    rho, c, D = (np.broadcast_to(np.asarray(p, float).ravel(), (M,)) for p in (rho, c, D))
    dt = float(np.median(np.diff(t)))
    n_settle, n_window = max(int(round(settle / dt)), 1), max(int(round(window / dt)), 1)
    rows, cols, direction = [], [], []
    for m in range(M):
        step = np.sign(np.diff(v[:, m]))                 # step[i]: sign of v[i+1] - v[i]
        for i in np.flatnonzero(step[:-1] * step[1:] < 0) + 1:
            before = step[max(i - n_settle, 0):i]
            if i >= n_settle and i + n_window < len(t) and np.all(before == before[-1]):
                rows.append(i)
                cols.append(m)
                direction.append(step[i])
    i, m = np.asarray(rows, int), np.asarray(cols, int)
    tv_after = np.array([np.sum(np.abs(np.diff(v[k:k + n_window + 1, j]))) for k, j in zip(i, m)]) / (n_window * dt)
    out = {"t": t[i], "output": m + 1, "v": v[i, m], "h": u[i, m] - c[m] * v[i, m],
           "slope": np.asarray(backlash_reversal_slope(v[i, m], u[i, m], np.asarray(direction, float), rho[m], c[m], D[m])),
           "tv_rate_after": tv_after.reshape(-1)}
    order = np.argsort(out["t"], kind="stable")
    return {k: x[order] for k, x in out.items()}


def signals(loop, params, ts, ys) -> dict:
    """Controller and funnel signals on the save grid: y_ref, e, upper, lower, mu, v, s (time first)."""
    sign = loop.initial_error_sign(params)

    def one(t, y):
        terms = loop.control(t, y, params)
        y_ref, _ = loop.reference(t, params)
        upper, lower, _, _ = funnel_bounds(t, sign, params["mu0"], params["mu_inf"], params["a"], params["k"])
        mu, _ = performance_mu(t, params["mu0"], params["mu_inf"], params["a"])
        return dict(y_ref=y_ref, e=terms.e, upper=upper, lower=lower, mu=mu, v=terms.v, s=terms.s)

    return jax.vmap(one)(ts, ys)


def valid_rows(ts, t_end, infeasible_start):
    """Save points the run reached: t <= t_end, or only t = 0 for an infeasible start."""
    reached = ts <= t_end + 1e-12
    return jnp.where(infeasible_start, jnp.arange(ts.shape[0]) == 0, reached)


def trajectory_metrics(ts, valid, x, x_hat, u, v, y_ref, upper, lower, cost_end, step_exists, save_index=None) -> dict:
    """The metrics of one run from its saved arrays (time first): ``x``, ``x_hat`` (T, N, n_max),
    ``u``, ``v``, ``y_ref``, ``upper``, ``lower`` (T, N); ``valid`` (T,) the points reached;
    ``cost_end`` (N, 4) the running integrals at t_end; ``step_exists`` (N, n_max). ``save_index``:
    the rows that are the save grid when the others are peak points (:func:`with_peak_points`), over
    which only the maxima are taken; None: every row is the save grid."""
    nan = jnp.nan
    row = valid[:, None]
    x = jnp.where(row[..., None], x, nan)
    x_hat = jnp.where(row[..., None], x_hat, nan)
    u, v = jnp.where(row, u, nan), jnp.where(row, v, nan)
    e = x[:, :, 0] - y_ref
    used = jnp.all(jnp.isfinite(e), axis=1)                     # (T,) every output finite

    def max_abs(a):
        m = jnp.max(jnp.where(used[:, None], jnp.abs(a), -jnp.inf), axis=0)
        return jnp.where(jnp.any(used), m, nan)

    safe = lambda a: jnp.where(used[:, None], a, 1.0)           # no 0/0 on unused rows
    ratio = jnp.where(e >= 0, e / safe(upper), e / safe(lower))
    maxima = {"max_funnel_ratio": max_abs(ratio), "max_abs_v": max_abs(v), "max_abs_u": max_abs(u)}
    if save_index is not None:                                   # the rest on the save grid only
        ts, x, x_hat, v, e, used = (a[save_index] for a in (ts, x, x_hat, v, e, used))
    any_used = jnp.any(used)
    last = jnp.max(jnp.where(used, jnp.arange(ts.shape[0]), 0))
    cost_ok = jnp.all(jnp.isfinite(cost_end), axis=1, keepdims=True)
    cost = jnp.where(cost_ok, cost_end, nan)
    err2 = jnp.where(used[:, None, None], (x - x_hat) ** 2, 0.0)
    count = jnp.sum(used)
    rms = jnp.sqrt(jnp.sum(err2, axis=0) / jnp.maximum(count, 1))
    out = {
        "max_funnel_ratio": maxima["max_funnel_ratio"],
        "final_abs_e": jnp.where(any_used, jnp.abs(e[last]), nan),
        "max_abs_v": maxima["max_abs_v"],
        "max_abs_u": maxima["max_abs_u"],
        "v_variation_rate": _variation_rate(ts, v),
        "observer_error_rms": jnp.where(step_exists & (count > 0), rms, nan),
    }
    for k, name in enumerate(COST_NAMES):
        out[name] = cost[:, k]
    return out


def run_metrics(loop, params, raw, sig=None, save_index=None) -> dict:
    """:func:`trajectory_metrics` of a ``solve_closed_loop`` result (jit / vmap over runs);
    ``sig``: its :func:`signals`, if already computed; ``save_index``: as for trajectory_metrics, when
    ``raw`` was solved on :func:`with_peak_points`' grid."""
    sig = signals(loop, params, raw.ts, raw.ys) if sig is None else sig
    valid = valid_rows(raw.ts, raw.t_end, loop.infeasible_start(params))
    return trajectory_metrics(
        raw.ts, valid, raw.ys.x, raw.ys.x_hat, raw.ys.u, sig["v"], sig["y_ref"], sig["upper"], sig["lower"],
        raw.y_end.cost, loop.step_mask() > 0, save_index,
    )
