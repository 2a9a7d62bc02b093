"""Figures: analogues of the paper's Figs 1, 3-9 (Example 1) and 11-17 (Example 2)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .gain import gain_C, gain_C_f  # noqa: E402

__all__ = ["write_figures", "plot_gain_function", "plot_feasibility", "save_figure"]

CONTROLLER_LABELS = {"paper": "proposed (NG + PPC)", "lf-ppc": "LF-PPC", "lf-dsc": "LF-DSC"}
CONTROLLER_STYLES = {"paper": "-", "lf-ppc": "--", "lf-dsc": ":"}


def save_figure(fig, path: Path) -> Path:
    """Write atomically: temp file in the same folder, then rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".png")
    os.close(fd)
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _fig_numbers(example: str) -> dict:
    base = {"tracking": 3, "error": 4, "states1": 6, "states2": 7, "weights": 8, "control": 9}
    if example == "ex2":
        base = {k: v + 8 for k, v in base.items()}
    return base


def write_figures(results: dict, directory) -> list[Path]:
    """All figures for one example: results maps controller name -> SimulationResult."""
    directory = Path(directory)
    main = results.get("paper", next(iter(results.values())))
    nums = _fig_numbers(main.example)
    N = main.y.shape[1]
    out = []
    t = main.t

    fig, axes = plt.subplots(N, 1, figsize=(7, 2.6 * N), sharex=True, squeeze=False)
    for m in range(N):
        ax = axes[m, 0]
        ax.plot(t, main.y_ref[:, m], "k--", label=f"$y_{{{m + 1}d}}$")
        ax.plot(t, main.y[:, m], "C0", label=f"$y_{m + 1}$")
        ax.set_ylabel(f"output {m + 1}")
        ax.legend(loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{main.example}: tracking (paper Fig. {nums['tracking']})")
    out.append(save_figure(fig, directory / f"fig{nums['tracking']:02d}_tracking.png"))

    fig, axes = plt.subplots(N, 1, figsize=(7, 2.8 * N), sharex=True, squeeze=False)
    for m in range(N):
        ax = axes[m, 0]
        ax.plot(t, main.bound_upper[:, m], "r", lw=0.8, label="funnel")
        ax.plot(t, main.bound_lower[:, m], "r", lw=0.8)
        for name, res in results.items():
            ax.plot(res.t, res.e[:, m], CONTROLLER_STYLES.get(name, "-"), label=CONTROLLER_LABELS.get(name, name))
        ax.set_ylabel(f"$e_{m + 1}$")
        ax.set_ylim(1.2 * np.nanmin(main.bound_lower[:, m]), 1.2 * np.nanmax(main.bound_upper[:, m]))
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{main.example}: tracking errors in the funnel (paper Figs. {nums['error']}-{nums['error'] + 1})")
    out.append(save_figure(fig, directory / f"fig{nums['error']:02d}-{nums['error'] + 1:02d}_errors.png"))

    for m in range(N):
        n = main.orders[m]
        fig, axes = plt.subplots(n, 1, figsize=(7, 2.4 * n), sharex=True, squeeze=False)
        for j in range(n):
            ax = axes[j, 0]
            ax.plot(t, main.x[:, m, j], "C0", label=f"$x_{{{m + 1},{j + 1}}}$")
            ax.plot(t, main.x_hat[:, m, j], "C1--", label=f"$\\hat x_{{{m + 1},{j + 1}}}$")
            ax.legend(loc="upper right")
        axes[-1, 0].set_xlabel("t [s]")
        key = "states1" if m == 0 else "states2"
        num = nums[key] if m < 2 else nums["states2"]
        fig.suptitle(f"{main.example}: states and observer estimates, subsystem {m + 1} (paper Fig. {num})")
        out.append(save_figure(fig, directory / f"fig{num:02d}_observer_subsystem{m + 1}.png"))

    fig, ax = plt.subplots(figsize=(7, 3))
    for m in range(N):
        for j in range(main.orders[m]):
            ax.plot(t, main.W_norm2[:, m, j], label=f"$\\|W_{{{m + 1},{j + 1}}}\\|^2$")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    ax.set_title(f"{main.example}: NN weight norms (paper Fig. {nums['weights']})")
    out.append(save_figure(fig, directory / f"fig{nums['weights']:02d}_weights.png"))

    fig, axes = plt.subplots(N, 1, figsize=(7, 2.6 * N), sharex=True, squeeze=False)
    for m in range(N):
        ax = axes[m, 0]
        ax.plot(t, main.v[:, m], "C0", lw=0.8, label=f"$v_{m + 1}$ (controller)")
        ax.plot(t, main.u[:, m], "C3", lw=0.8, alpha=0.8, label=f"$u_{m + 1}$ (after hysteresis)")
        ax.legend(loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{main.example}: control signals (paper Fig. {nums['control']})")
    out.append(save_figure(fig, directory / f"fig{nums['control']:02d}_control.png"))

    fig, ax = plt.subplots(figsize=(7, 2.6))
    for m in range(N):
        ax.plot(t, main.c_hat[:, m], label=f"$\\hat c_{m + 1}$ ({main.options.c_hat_law})")
    ax.set_xlabel("t [s]")
    ax.legend()
    ax.set_title(f"{main.example}: hysteresis-slope estimates")
    out.append(save_figure(fig, directory / "c_hat.png"))

    out.append(plot_gain_function(directory / "fig01_gain_function.png", o=float(main.params["o"]), m_bar=float(main.params["m_bar"])))
    return out


def plot_gain_function(path, o=10.0, m_bar=0.005, span=None) -> Path:
    """Fig. 1: linear C(i) = i against the nonlinear gain function (19), with C_f."""
    span = span if span is not None else max(40 * m_bar, 0.2)
    i = np.linspace(-span, span, 801)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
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
    fig.suptitle("Fig. 1: linear vs nonlinear gain", y=1.04)
    return save_figure(fig, Path(path))


def plot_feasibility(report, path) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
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
    return save_figure(fig, Path(path))
