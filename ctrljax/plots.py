"""Figures: analogues of the paper's Figs 1, 3-9 (Example 1) and 11-17 (Example 2).

Every ``*_figure`` function returns a :class:`matplotlib.figure.Figure` built without pyplot,
so nothing here touches the user's backend: in Jupyter the figure shows when displayed (or
returned from a cell), from the CLI it is written with :func:`save_figure`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .gain import gain_C, gain_C_f
from .io import atomic_path

__all__ = [
    "new_figure",
    "save_figure",
    "write_figures",
    "tracking_figure",
    "error_figure",
    "observer_figure",
    "weights_figure",
    "control_figure",
    "c_hat_figure",
    "turns_figure",
    "gain_function_figure",
    "feasibility_figure",
    "plot_gain_function",
    "plot_feasibility",
]

CONTROLLER_LABELS = {"paper": "proposed (NG + PPC)", "lf-ppc": "LF-PPC", "lf-dsc": "LF-DSC"}
CONTROLLER_STYLES = {"paper": "-", "lf-ppc": "--", "lf-dsc": ":"}


def new_figure(nrows: int = 1, ncols: int = 1, figsize=(7, 3), layout="constrained", **subplots_kw):
    """``(Figure, axes)`` like ``plt.subplots`` but without pyplot's global figure registry."""
    fig = Figure(figsize=figsize, layout=layout)
    axes = fig.subplots(nrows, ncols, **subplots_kw)
    return fig, axes


def save_figure(fig, path: Path) -> Path:
    """Write atomically (:func:`ctrljax.io.atomic_path`)."""
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    return Path(path)


def _fig_numbers(example: str) -> dict:
    base = {"tracking": 3, "error": 4, "states1": 6, "states2": 7, "weights": 8, "control": 9}
    if example == "ex2":
        base = {k: v + 8 for k, v in base.items()}
    return base


def _as_results(results) -> dict:
    """A SimulationResult or a {label: SimulationResult} mapping, as a mapping."""
    return results if isinstance(results, dict) else {results.options.controller: results}


def _label(name: str) -> str:
    return CONTROLLER_LABELS.get(name, name)


def tracking_figure(results) -> Figure:
    """Outputs against the reference (paper Fig. 3 / 11); several runs are overlaid."""
    results = _as_results(results)
    main = next(iter(results.values()))
    N = main.y.shape[1]
    fig, axes = new_figure(N, 1, figsize=(7, 2.6 * N), sharex=True, squeeze=False)
    for m in range(N):
        ax = axes[m, 0]
        ax.plot(main.t, main.y_ref[:, m], "k--", label=f"$y_{{{m + 1}d}}$")
        for k, (name, res) in enumerate(results.items()):
            ax.plot(res.t, res.y[:, m], CONTROLLER_STYLES.get(name, "-"), color=f"C{k}", label=f"$y_{m + 1}$ {_label(name)}")
        ax.set_ylabel(f"output {m + 1}")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{main.example}: tracking (paper Fig. {_fig_numbers(main.example)['tracking']})")
    return fig


def error_figure(results) -> Figure:
    """Tracking errors inside the prescribed funnel (paper Figs. 4-5 / 12-13), runs overlaid."""
    results = _as_results(results)
    main = next(iter(results.values()))
    nums = _fig_numbers(main.example)
    N = main.y.shape[1]
    fig, axes = new_figure(N, 1, figsize=(7, 2.8 * N), sharex=True, squeeze=False)
    for m in range(N):
        ax = axes[m, 0]
        ax.plot(main.t, main.bound_upper[:, m], "r", lw=0.8, label="funnel")
        ax.plot(main.t, main.bound_lower[:, m], "r", lw=0.8)
        for k, (name, res) in enumerate(results.items()):
            ax.plot(res.t, res.e[:, m], CONTROLLER_STYLES.get(name, "-"), color=f"C{k}", label=_label(name))
        ax.set_ylabel(f"$e_{m + 1}$")
        ax.set_ylim(1.2 * np.nanmin(main.bound_lower[:, m]), 1.2 * np.nanmax(main.bound_upper[:, m]))
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{main.example}: tracking errors in the funnel (paper Figs. {nums['error']}-{nums['error'] + 1})")
    return fig


def observer_figure(result, subsystem: int = 1) -> Figure:
    """States and observer estimates of one subsystem (1-based; paper Figs. 6-7 / 14-15)."""
    m = subsystem - 1
    n = result.orders[m]
    nums = _fig_numbers(result.example)
    fig, axes = new_figure(n, 1, figsize=(7, 2.4 * n), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        ax.plot(result.t, result.x[:, m, j], "C0", label=f"$x_{{{m + 1},{j + 1}}}$")
        ax.plot(result.t, result.x_hat[:, m, j], "C1--", label=f"$\\hat x_{{{m + 1},{j + 1}}}$")
        ax.legend(loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    num = nums["states1"] if m == 0 else nums["states2"]
    fig.suptitle(f"{result.example}: states and observer estimates, subsystem {m + 1} (paper Fig. {num})")
    return fig


def weights_figure(result) -> Figure:
    """Squared norms of the NN weight vectors (paper Fig. 8 / 16)."""
    fig, ax = new_figure(figsize=(7, 3))
    for m in range(result.y.shape[1]):
        for j in range(result.orders[m]):
            ax.plot(result.t, result.W_norm2[:, m, j], label=f"$\\|W_{{{m + 1},{j + 1}}}\\|^2$")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    ax.set_title(f"{result.example}: NN weight norms (paper Fig. {_fig_numbers(result.example)['weights']})")
    return fig


def control_figure(results, signals=("v", "u")) -> Figure:
    """Controller output v and actuator output u after the hysteresis (paper Fig. 9 / 17)."""
    results = _as_results(results)
    main = next(iter(results.values()))
    N = main.y.shape[1]
    names = {"v": "v (controller)", "u": "u (after hysteresis)"}
    fig, axes = new_figure(N, 1, figsize=(7, 2.6 * N), sharex=True, squeeze=False)
    for m in range(N):
        ax = axes[m, 0]
        k = 0
        for name, res in results.items():
            for sig in signals:
                lab = names[sig] + ("" if len(results) == 1 else f", {_label(name)}")
                ax.plot(res.t, getattr(res, sig)[:, m], color=f"C{k}", lw=0.8, alpha=0.85, label=f"${sig}_{m + 1}$ {lab}")
                k += 1
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{main.example}: control signals (paper Fig. {_fig_numbers(main.example)['control']})")
    return fig


def c_hat_figure(results) -> Figure:
    """Hysteresis-slope estimates c_hat(t), runs overlaid (log scale when they span decades)."""
    results = _as_results(results)
    main = next(iter(results.values()))
    fig, ax = new_figure(figsize=(7, 2.6))
    for name, res in results.items():
        for m in range(res.y.shape[1]):
            ax.plot(res.t, res.c_hat[:, m], label=f"$\\hat c_{m + 1}$ {_label(name)} ({res.options.c_hat_law})")
    # the true slopes c_m of the simulated hysteresis (the controller never reads them)
    c_true = np.atleast_1d(np.asarray(main.params["c"], dtype=float))
    for m, c in enumerate(c_true):
        ax.axhline(c, color=f"C{m}", ls=":", lw=1, label=f"true $c_{m + 1}$ = {c:g}" if m == 0 or c != c_true[0] else None)
    vals = np.concatenate([r.c_hat[np.isfinite(r.c_hat)] for r in results.values()] + [c_true])
    if len(vals) and vals.min() > 0 and vals.max() / vals.min() > 30:
        ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    ax.set_title(f"{main.example}: hysteresis-slope estimates (dotted: the true c)")
    return fig


def turns_figure(results, output: int = 1, t_range=None) -> Figure:
    """v of one output (1-based) with its turns (:func:`ctrljax.metrics.reversals`) marked by the sign
    of the hysteresis slope just after each (filled: negative, u first moves against v), and u below;
    runs overlaid. Save on a fine grid: chattering at kHz needs ~0.1 ms (README, "Where each burst starts")."""
    from .metrics import reversals

    results = _as_results(results)
    m = output - 1
    fig, axes = new_figure(2, 1, figsize=(7, 5), sharex=True)
    for k, (name, res) in enumerate(results.items()):
        sel = np.ones(len(res.t), bool) if t_range is None else (res.t >= t_range[0]) & (res.t <= t_range[1])
        hyst = [np.asarray(res.params[p], float) for p in ("rho", "c", "D")]
        rev = reversals(res.t[sel], res.v[sel], res.u[sel], *hyst)
        mine = rev["output"] == output
        colour = f"C{k}"
        axes[0].plot(res.t[sel], res.v[sel, m], color=colour, lw=0.7, label=_label(name))
        axes[1].plot(res.t[sel], res.u[sel, m], color=colour, lw=0.7, label=_label(name))
        for negative, marker_face in ((True, colour), (False, "none")):
            pick = mine & ((rev["slope"] < 0) == negative)
            axes[0].plot(rev["t"][pick], rev["v"][pick], "o", color=colour, mfc=marker_face, ms=5,
                         label=f"turns, slope after {'< 0' if negative else '>= 0'}")
    axes[0].set_ylabel(f"$v_{output}$")
    axes[1].set_ylabel(f"$u_{output}$")
    axes[1].set_xlabel("t [s]")
    axes[0].legend(fontsize=7, loc="best")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"output {output}: turns of v and the slope of the hysteresis (2) after them")
    return fig


def write_figures(results: dict, directory) -> list[Path]:
    """All figures for one example: results maps controller name -> SimulationResult."""
    directory = Path(directory)
    main = results.get("paper", next(iter(results.values())))
    nums = _fig_numbers(main.example)
    out = [
        save_figure(tracking_figure({main.options.controller: main}), directory / f"fig{nums['tracking']:02d}_tracking.png"),
        save_figure(error_figure(results), directory / f"fig{nums['error']:02d}-{nums['error'] + 1:02d}_errors.png"),
    ]
    for m in range(main.y.shape[1]):
        num = nums["states1"] if m == 0 else nums["states2"]
        out.append(save_figure(observer_figure(main, m + 1), directory / f"fig{num:02d}_observer_subsystem{m + 1}.png"))
    out.append(save_figure(weights_figure(main), directory / f"fig{nums['weights']:02d}_weights.png"))
    out.append(save_figure(control_figure({main.options.controller: main}), directory / f"fig{nums['control']:02d}_control.png"))
    out.append(save_figure(c_hat_figure({main.options.controller: main}), directory / "c_hat.png"))
    out.append(plot_gain_function(directory / "fig01_gain_function.png", o=float(main.params["o"]), m_bar=float(main.params["m_bar"])))
    return out


def gain_function_figure(o=10.0, m_bar=0.005, span=None) -> Figure:
    """Fig. 1: linear C(i) = i against the nonlinear gain function (19), with C_f."""
    span = span if span is not None else max(40 * m_bar, 0.2)
    i = np.linspace(-span, span, 801)
    fig, axes = new_figure(1, 2, figsize=(9, 3.2))
    axes[0].plot(i, i, "k--", label="linear C(i) = i")
    axes[0].plot(i, np.asarray(gain_C(i, o, m_bar)), "C0", label=f"nonlinear (19), o={o:g}, m_bar={m_bar:g}")
    axes[0].set_title("C(i)")
    axes[1].plot(i, 2 * i, "k--", label="linear: 2 i")
    axes[1].plot(i, np.asarray(gain_C_f(i, o, m_bar)), "C0", label="nonlinear")
    axes[1].set_title("C_f(i) = C_d(i) i + C(i)")
    for ax in axes:
        ax.axvline(m_bar, color="0.7", lw=0.6)
        ax.axvline(-m_bar, color="0.7", lw=0.6)
        ax.set_xlabel("i")
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 1: linear vs nonlinear gain")
    return fig


def plot_gain_function(path, o=10.0, m_bar=0.005, span=None) -> Path:
    return save_figure(gain_function_figure(o, m_bar, span), Path(path))


def feasibility_figure(report) -> Figure:
    """The exact-tracking branch x_2(t) and |det G_z| along it, with the fold marked (E6)."""
    fig, axes = new_figure(2, 1, figsize=(7, 5), sharex=True)
    for m in range(report.z.shape[1]):
        axes[0].plot(report.t, report.z[:, m], label=f"$x_{{{m + 1},2}}$ on the exact-tracking branch")
    axes[0].legend(fontsize=8)
    axes[1].semilogy(report.t, np.abs(report.det), "C3", label="|det G_z|")
    axes[1].set_xlabel("t [s]")
    axes[1].legend(fontsize=8)
    if report.fold_time is not None:
        for ax in axes:
            ax.axvline(report.fold_time, color="k", ls=":")
        axes[0].set_title(f"{report.example}: branch folds at t = {report.fold_time:.3f} s")
    else:
        axes[0].set_title(f"{report.example}: trackable over [0, {report.horizon:g}] s")
    return fig


def plot_feasibility(report, path) -> Path:
    return save_figure(feasibility_figure(report), Path(path))
