"""Analysis of a sweep's dataset (``run_sweep`` / ``load_results``): sensitivities and figures.

Every ``*_figure`` returns a matplotlib Figure (no pyplot, see :mod:`ctrljax.plots`);
``ctrljax.sweep.write_plots`` saves the same figures into ``DIR/plots/``.
"""

from __future__ import annotations


import jax.numpy as jnp
import numpy as np

from .funnel import funnel_bounds
from .plots import new_figure
from .status import STATUS_NAMES, code as status_code, is_ok
from .sweep import FUNNEL_PARAMS, funnel_params, input_names

__all__ = [
    "MAIN_METRICS",
    "input_names",
    "sensitivity",
    "envelope_figure",
    "histogram_figure",
    "metrics_vs_input_figure",
    "failure_map_figure",
    "sensitivity_figure",
]

#: the metrics shown by default (names of per-output variables of the dataset)
MAIN_METRICS = ("max_funnel_ratio", "ISE_normalised", "IAE", "control_energy", "max_abs_u")


def _ranks(x: np.ndarray) -> np.ndarray:
    from scipy.stats import rankdata

    return rankdata(x, method="average")


def sensitivity(ds, metrics=MAIN_METRICS):
    """Spearman rank correlation of each metric with each varied input, over the ok runs.

    Returns an ``xarray.DataArray`` with dims ``(metric, output, input)``, values in [-1, 1]:
    +1 when the metric rises monotonically with the input, 0 when the input does not move it
    (for n independent runs the sampling noise of a zero correlation is about 1/sqrt(n - 1)).
    NaN where fewer than 3 ok runs have a finite value or the input or metric is constant.
    The ``n`` attribute holds the number of runs each entry used.
    """
    import xarray as xr

    for m in metrics:
        if m not in ds:
            raise KeyError(f"metrics: {m!r} is not a variable of the dataset; choose from {list(MAIN_METRICS)}")
    inputs = input_names(ds)
    outputs = [str(o) for o in ds["output"].values]
    ok = is_ok(ds["status"].values)
    vals = np.full((len(metrics), len(outputs), len(inputs)), np.nan)
    counts = np.zeros(vals.shape, dtype=int)
    for a, m in enumerate(metrics):
        for b in range(len(outputs)):
            y = ds[m].values[:, b]
            for c, v in enumerate(inputs):
                x = ds[v].values
                use = ok & np.isfinite(y) & np.isfinite(x)
                counts[a, b, c] = int(use.sum())
                if use.sum() < 3 or np.ptp(x[use]) == 0 or np.ptp(y[use]) == 0:
                    continue
                vals[a, b, c] = np.corrcoef(_ranks(x[use]), _ranks(y[use]))[0, 1]
    labels = [ds[v].attrs.get("parameter", v) for v in inputs]
    return xr.DataArray(
        vals,
        dims=("metric", "output", "input"),
        coords={"metric": list(metrics), "output": outputs, "input": labels},
        attrs={"long_name": "Spearman rank correlation over ok runs", "n": counts.tolist()},
    )


def envelope_figure(ds):
    """Every run's tracking error against the prescribed funnel (needs ``trajectories = true``)."""
    if "e" not in ds:
        raise ValueError("the dataset holds no trajectories: run the sweep with [sweep] trajectories = true")
    t = ds["time"].values
    outputs = [str(o) for o in ds["output"].values]
    status = ds["status"].values
    p = funnel_params(ds)
    swept = any(ds[v].attrs.get("parameter") in FUNNEL_PARAMS for v in input_names(ds))
    fig, axs = new_figure(len(outputs), 1, figsize=(8, 2.6 * len(outputs)), sharex=True, squeeze=False)
    for m, ax in enumerate(axs[:, 0]):
        e = ds["e"].values[:, :, m]
        for sign, style in ((1.0, "k-"), (-1.0, "k--")):
            up, lo, _, _ = funnel_bounds(jnp.asarray(t), sign, *(p[k] for k in FUNNEL_PARAMS))
            ax.plot(t, np.asarray(up), style, lw=1)
            ax.plot(t, np.asarray(lo), style, lw=1)
        ok = is_ok(status)
        if ok.any():
            ax.plot(t, e[ok].T, color="tab:blue", alpha=max(0.03, min(0.5, 20 / ok.sum())), lw=0.7)
        if (~ok).any():
            ax.plot(t, e[~ok].T, color="tab:red", alpha=0.6, lw=0.7)
        ax.set_ylabel(f"e{m + 1}" + (" (funnel swept: base funnel shown)" if swept else ""))
        ax.set_ylim(-1.1 * p["mu0"], 1.1 * p["mu0"])
    axs[0, 0].set_title(f"{len(status)} runs: ok (blue), failed (red); funnel for e(0) >= 0 (solid) and < 0 (dashed)")
    axs[-1, 0].set_xlabel("t [s]")
    return fig


def histogram_figure(ds, metrics=MAIN_METRICS):
    """Histograms of the metrics over all runs with a finite value."""
    outputs = [str(o) for o in ds["output"].values]
    fig, axs = new_figure(len(outputs), len(metrics), figsize=(3.2 * len(metrics), 2.6 * len(outputs)), squeeze=False)
    for m in range(len(outputs)):
        for j, name in enumerate(metrics):
            vals = ds[name].values[:, m]
            vals = vals[np.isfinite(vals)]
            if len(vals):
                axs[m, j].hist(vals, bins=min(40, max(5, len(vals) // 5)))
            axs[m, j].set_title(f"{name} {outputs[m]}", fontsize=9)
    return fig


def metrics_vs_input_figure(ds, var: str, metrics=MAIN_METRICS):
    """Each metric against one varied input (dataset variable ``var``); failed runs as red crosses."""
    outputs = [str(o) for o in ds["output"].values]
    x = ds[var].values
    ok = is_ok(ds["status"].values)
    fig, axs = new_figure(len(outputs), len(metrics), figsize=(3.2 * len(metrics), 2.6 * len(outputs)), squeeze=False)
    for m in range(len(outputs)):
        for j, name in enumerate(metrics):
            ax = axs[m, j]
            y = ds[name].values[:, m]
            ax.scatter(x[ok], y[ok], s=6, color="tab:blue", label="ok")
            if (~ok).any():
                ax.scatter(x[~ok], np.where(np.isfinite(y[~ok]), y[~ok], np.nan), s=10, color="tab:red", marker="x", label="failed")
            ax.set_title(f"{name} {outputs[m]}", fontsize=9)
            ax.set_xlabel(ds[var].attrs.get("parameter", var), fontsize=8)
    return fig


def failure_map_figure(ds, x: str | None = None, y: str | None = None):
    """Run outcomes over two varied inputs (dataset variable names; default: the first two).

    Each run is a point coloured by its status; with a single varied input the second axis is
    the failure time (the horizon for ok runs)."""
    inputs = input_names(ds)
    if not inputs:
        raise ValueError("the dataset has no varied inputs")
    x = x or inputs[0]
    if y is None and len(inputs) > 1:
        y = inputs[1] if inputs[1] != x else inputs[0]
    for name, v in (("x", x), ("y", y)):
        if v is not None and v not in inputs:
            raise KeyError(f"{name}={v!r}: not a varied input; choose from {inputs}")
    status = ds["status"].values
    xv = ds[x].values
    if y is None:
        yv = np.where(is_ok(status), float(ds.attrs["t1"]), ds["failure_time"].values)
        ylabel = "failure time [s] (horizon if ok)"
    else:
        yv, ylabel = ds[y].values, ds[y].attrs.get("parameter", y)
    fig, ax = new_figure(figsize=(6.5, 4.5))
    for name in STATUS_NAMES:
        k, ok_ = status_code(name), name == "ok"
        sel = status == k
        if sel.any():
            ax.scatter(xv[sel], yv[sel], s=14 if ok_ else 22, marker="o" if ok_ else "x",
                       color="tab:blue" if ok_ else f"C{k + 1}", label=f"{name} ({int(sel.sum())})")
    ax.set_xlabel(ds[x].attrs.get("parameter", x))
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"run outcomes: {int(is_ok(status).sum())}/{len(status)} ok")
    return fig


def sensitivity_figure(ds, metrics=MAIN_METRICS):
    """Heat map of :func:`sensitivity`: which input moves which metric most (per output)."""
    s = sensitivity(ds, metrics)
    outputs = list(s["output"].values)
    fig, axs = new_figure(1, len(outputs), figsize=(1.2 + 1.1 * len(s["input"]) * len(outputs) + 1.5, 0.9 + 0.45 * len(metrics)),
                          squeeze=False)
    im = None
    for b, o in enumerate(outputs):
        ax = axs[0, b]
        vals = s.sel(output=o).values
        im = ax.imshow(vals, vmin=-1, vmax=1, cmap="RdBu_r", aspect="auto")
        ax.set_xticks(range(len(s["input"])), list(s["input"].values), rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(len(metrics)), list(metrics) if b == 0 else [""] * len(metrics), fontsize=8)
        for i in range(vals.shape[0]):
            for j in range(vals.shape[1]):
                if np.isfinite(vals[i, j]):
                    ax.text(j, i, f"{vals[i, j]:+.2f}", ha="center", va="center", fontsize=7)
        ax.set_title(f"{o}", fontsize=9)
    fig.colorbar(im, ax=axs[0, :].tolist(), label="Spearman rank correlation")
    return fig
