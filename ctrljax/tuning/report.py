"""What a tuning run leaves behind: history files, tuned.toml, the before/after validation
report (metrics from ctrljax.metrics), the comparison with CMA-ES and the figures."""

from __future__ import annotations

import csv
import io as _io
import json
from pathlib import Path
from typing import Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._optional import require
from ..config import load_config
from ..io import atomic_write_text
from ..metrics import PEAK_SPAN, run_metrics, signals
from ..simulate import solve_closed_loop
from ..status import STATUS_NAMES, is_ok
from .objective import Problem, with_start_points
from .spec import TERMS, TuneSetup, build_setup

def _progress(iterable, total, enabled, desc):
    if not enabled:
        return iterable
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return iterable
    return tqdm(iterable, total=total, desc=desc)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def _write_history(out: Path, history: list):
    atomic_write_text(out / "history.json", json.dumps(_jsonable(history), indent=1) + "\n")
    cols = ["iteration", "objective", "val_objective", "grad_norm", "n_ok", "most_steps", "rejected", "n_sims", "search_sims", "wall_s"] + [f"term_{k}" for k in TERMS]
    if any("linesearch_trials" in rec for rec in history):   # an L-BFGS run
        cols += ["linesearch_trials", "step_length", "gradient_reused"]
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for rec in history:
        w.writerow([rec.get(c, "") for c in cols])
    atomic_write_text(out / "history.csv", buf.getvalue())


def write_tuned_toml(path, setup: TuneSetup, tuned: dict, info: Optional[dict] = None) -> None:
    """Tuned parameters as a TOML for ``ctrljax simulate --config`` (and sweeps): one section
    ``[tuned]`` with full arrays; the options the tuning changed (controller, c_hat_law) in
    ``[options]``; horizon and tolerances are left to the example, and so are ``hysteresis`` and
    ``gain_joint``: they pick the model the gradient is taken on (docs/tuning.md, "Is the gradient
    right?"), and the tuned gains run on the example's default model."""
    tomli_w = require("tomli_w", "tune", "writing tuned.toml")

    ex_default = load_config(setup.cfg.example.name)
    doc = {}
    opts = {}
    for name in ("controller", "c_hat_law", "step1_term", "last_step"):
        if getattr(setup.cfg.options, name) != getattr(ex_default.options, name):
            opts[name] = getattr(setup.cfg.options, name)
    if opts:
        doc["options"] = opts
    # parameters changed from the example's defaults by [tune] set = [...]
    base = {k: v for k, v in setup.cfg.params.items() if not np.array_equal(v, ex_default.params[k]) and k not in tuned}
    if base:
        doc["base"] = {k: np.asarray(v).tolist() for k, v in base.items()}
    doc["tuned"] = {k: (np.asarray(v).item() if np.ndim(v) == 0 else np.asarray(v).tolist()) for k, v in tuned.items()}
    header = f"# tuned by `ctrljax tune` for example {setup.cfg.example.name!r}"
    if info:
        header += "\n# " + ", ".join(f"{k}={v}" for k, v in info.items())
    header += f"\n# use: ctrljax simulate --example {setup.cfg.example.name} --config {Path(path).name} --out DIR\n"
    atomic_write_text(path, header + tomli_w.dumps(doc))


@eqx.filter_jit
def _report_batch(loop, batch, ts):
    """Forward solves of a scenario batch on the grid ``ts``: solution, funnel margin, e and the
    run metrics (ctrljax.metrics), for the report and the figures."""

    def one(params):
        raw = solve_closed_loop(loop, params, ts)
        sig = signals(loop, params, ts, raw.ys)
        margin = jax.vmap(lambda t, y: loop.funnel_margin(t, y, params))(ts, raw.ys)
        return raw, margin, raw.ys.x[:, :, 0] - sig["y_ref"], run_metrics(loop, params, raw, sig)

    return jax.vmap(one)(batch)


def _params_batch(prob: Problem, z, which: str) -> dict:
    arrays = prob.reparam.as_arrays(z, prob.setup.cfg.params)
    batch = dict(prob.batches[which])
    B = prob.batch_size(which)
    for k, v in arrays.items():
        batch[k] = jnp.broadcast_to(jnp.asarray(v), (B,) + v.shape)
    return batch


def _before_after(prob: Problem, z0, z1, dense: bool = True) -> dict:
    """Validation metrics at the initial and the returned parameters.

    ``dense``: max |u| and the funnel margin on a uniform grid of ``metrics_n_save`` points over
    [0, t1] with the ``metrics_start_points`` geometric points of ``with_start_points`` merged in,
    which resolve the control peak of the first microseconds (benchmarks/u_peak.py; forward solves,
    default adjoint); otherwise on the objective's save grid. The
    integrals (ISE_normalised, IAE, control_energy) are the solver's running integrals either way."""
    out = {}
    if dense:
        n_dense, n_start, t1 = prob.setup.objective["metrics_n_save"], prob.setup.objective["metrics_start_points"], prob.setup.cfg.options.t1
        ts = jnp.asarray(with_start_points(np.linspace(0.0, t1, n_dense), n_start, t1))
        grid = f"uniform grid of {n_dense} points over [0, {t1}] s" + (
            f" and {n_start} geometric points over [{PEAK_SPAN[0]:g}, {min(PEAK_SPAN[1], t1):g}] s" if n_start else "")
    else:
        ts = prob.ts
        grid = f"objective save grid ({prob.ts.shape[0]} points, power {prob.setup.objective['grid_power']})"
    for label, z in (("before", z0), ("after", z1)):
        aux = prob.objective(z, "val")
        raw, margin, _, m = jax.tree_util.tree_map(np.asarray, _report_batch(prob.loop, _params_batch(prob, z, "val"), ts))
        max_u = np.max(m["max_abs_u"], axis=1)  # per scenario, over outputs
        rec = dict(
            objective=float(aux["J"]),
            n_ok=int(np.sum(aux["ok"])),
            terms={k: float(v) for k, v in zip(TERMS, aux["terms"])},
            ISE_normalised=float(np.mean(np.sum(m["ISE_normalised"], axis=1))),
            IAE=float(np.mean(np.sum(m["IAE"], axis=1))),
            control_energy=float(np.mean(np.sum(m["control_energy"], axis=1))),
            max_abs_u=float(np.max(max_u)),
            max_abs_u_per_scenario=max_u.tolist(),
            min_funnel_margin=float(np.nanmin(margin)),
            max_funnel_ratio=float(np.nanmax(m["max_funnel_ratio"])),
            # smoothness: total variation of v per second over the last 3/4 of the horizon (ctrljax.metrics)
            max_v_variation_rate=float(np.nanmax(m["v_variation_rate"])),
            all_ok=bool(np.all(is_ok(raw.status))),
            metrics_grid=grid,
            status=[STATUS_NAMES[int(s)] for s in raw.status],
            params=prob.reparam.value_lists(z),
        )
        out[label] = rec
    b, a = out["before"], out["after"]
    out["change"] = dict(
        ISE_normalised_pct=100.0 * (a["ISE_normalised"] / b["ISE_normalised"] - 1.0),
        max_abs_u_pct=100.0 * (a["max_abs_u"] / b["max_abs_u"] - 1.0),
        control_energy_pct=100.0 * (a["control_energy"] / b["control_energy"] - 1.0),
    )
    out["note"] = "means over the held-out validation scenarios; max_abs_u is the max over scenarios, time and outputs"
    return {"validation": out}


def check_doc(setup: TuneSetup, **tune) -> dict:
    """The config document of the final check: ``[tune] check_t1`` on the model of ``check_set`` (the
    example's defaults when empty), no baseline, the metrics grid at the training report's spacing;
    ``tune`` then replaces [tune] keys (e.g. another horizon or solver)."""
    s = setup.settings
    doc = json.loads(json.dumps(setup.raw))
    doc["tune"].update(t1=float(s.check_t1), set=list(s.check_set), cma_evaluations=0, check_t1=0.0)
    doc["tune"].update(tune)
    n_dense = setup.objective["metrics_n_save"]
    doc.setdefault("objective", {})["metrics_n_save"] = int(round((n_dense - 1) * s.check_t1 / setup.cfg.options.t1)) + 1
    return doc


def long_check(setup: TuneSetup, z0, z1, norm, dense: bool = True, **tune) -> dict:
    """The validation report of ``_before_after`` again at ``[tune] check_t1`` on the model of
    ``check_set`` (the example's defaults when empty): the same validation scenarios and the same
    reparametrisation, so z0 and z1 are the paper's and the tuned gains there too. The dense grid
    keeps the training report's spacing; the objective uses the training normalisers ``norm``.
    ``tune`` replaces [tune] keys of the check (``check_doc``; e.g. tighter ``rtol``/``atol``,
    ``benchmarks/check_tolerance.py``)."""
    s = setup.settings
    prob = Problem(build_setup(check_doc(setup, **tune)))
    prob.set_norm(norm)
    out = _before_after(prob, z0, z1, dense)["validation"]
    out.update(t1=float(s.check_t1), set=list(tune.get("set", s.check_set)), n_sims=prob.n_sims)
    return out


def compare_to_cma(history: list, cma_res: dict) -> dict:
    """Search simulations the gradient tuner needs to reach CMA-ES's validation objectives.

    For CMA-ES's final validation objective, its best validated one (``cma_best_val_objective``, which
    over-fitting CMA-ES runs reach before their end) and each of its intermediate validation points:
    the simulations CMA-ES spent, and the search simulations (exploration + gradients) behind the
    first validated gradient iterate at or below that value (None: never reached)."""

    def reach(target):
        for rec in history:
            if "val_objective" in rec and rec["val_objective"] <= target:
                return rec["search_sims"]
        return None

    target = cma_res["final_val_objective"]
    r = reach(target)
    g_val = min((rec["val_objective"] for rec in history if "val_objective" in rec), default=float("nan"))
    # the same rule by which the gradient tuner keeps its parameters: CMA-ES's best validated point
    # (``cma_baseline``'s ``val_best_objective``, at or below its final one; None for baselines before it)
    best = cma_res.get("val_best_objective")
    rb = None if best is None else reach(best)
    milestones = []
    for rec in cma_res["history"]:
        if "val_objective" in rec:
            rr = reach(rec["val_objective"])
            milestones.append(dict(cma_sims=rec["n_sims"], cma_val_objective=rec["val_objective"], gradient_sims=rr,
                                   ratio=(rec["n_sims"] / rr) if rr else (float("inf") if rr == 0 else None)))
    return dict(
        cma_final_val_objective=target,
        cma_best_val_objective=best,
        gradient_sims_to_reach_cma_best=rb,
        cma_sims=cma_res["n_sims"],
        gradient_best_val_objective=g_val,
        gradient_gap_to_cma_pct=100.0 * (g_val / target - 1.0),
        gradient_sims_to_reach_cma=r,
        sims_ratio=(cma_res["n_sims"] / r) if r else (float("inf") if r == 0 else None),
        milestones=milestones,
        note="simulations = scenario solves on the training batch; one gradient (all parameters) counts as one solve "
             "per scenario; the gradient tuner's count includes its exploration (start = multistart / cma)",
    )


# ----------------------------------------------------------------------------- figures
def gradient_curves(history) -> tuple[list, list]:
    """(train, validation) points (search simulations, objective) of a gradient tuner's history:
    the validated iterate costs its ``search_sims``; the train objective at an iterate is known at its
    ``objective_sims`` (Adam: once its own gradient, one training batch more, is spent; L-BFGS: at the
    line-search trial that found it). Histories written before ``objective_sims`` are Adam's."""
    g = [(r.get("objective_sims", r["search_sims"] + r["train_sims"] // (r["iteration"] + 1)), r["objective"])
         for r in history if "objective" in r]
    gv = [(r["search_sims"], r["val_objective"]) for r in history if "val_objective" in r]
    return g, gv


def _plot_comparison(out: Path, history, cma_res):
    from ..plots import new_figure, save_figure

    g, gv = gradient_curves(history)
    c = [(r["n_sims"], r["best_objective"]) for r in cma_res["history"]]
    cv = [(r["n_sims"], r["val_objective"]) for r in cma_res["history"] if "val_objective" in r]
    fig, ax = new_figure(figsize=(7, 4), layout="tight")
    if g:
        ax.plot(*zip(*g), "-o", ms=3, label="gradient (optax Adam): train objective")
    if gv:
        ax.plot(*zip(*gv), "s--", label="gradient: validation")
    ax.plot(*zip(*c), "-", label="CMA-ES: best train objective")
    if cv:
        ax.plot(*zip(*cv), "^--", label="CMA-ES: validation of best")
    ax.set_xlabel("number of simulations (training-scenario solves)")
    ax.set_ylabel("objective (normalised)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out / "comparison.png")


def _plot_before_after(out: Path, prob: Problem, z0, z1):
    from ..funnel import funnel_bounds
    from ..plots import new_figure, save_figure

    loop = prob.loop
    ts = jnp.linspace(0.0, prob.setup.cfg.options.t1, prob.setup.objective["metrics_n_save"])
    tsn = np.asarray(ts)
    N = len(loop.orders)
    fig, axes = new_figure(2, N, figsize=(5 * N, 6), layout="tight", squeeze=False)
    for label, z in (("paper values", z0), ("tuned", z1)):
        batch = _params_batch(prob, z, "val")
        raw, _, e, _ = jax.tree_util.tree_map(np.asarray, _report_batch(loop, batch, ts))
        for m in range(N):
            axes[0, m].plot(tsn, e[0, :, m], label=f"e, {label}")
            axes[1, m].plot(tsn, raw.ys.u[0, :, m], label=f"u, {label}")
    params = {k: jnp.asarray(v[0]) for k, v in prob.batches["val"].items()}
    up, lo, _, _ = jax.vmap(lambda t: funnel_bounds(t, loop.initial_error_sign(params), params["mu0"], params["mu_inf"], params["a"], params["k"]))(ts)
    for m in range(N):
        axes[0, m].plot(tsn, np.asarray(up)[:, m], "k--", lw=0.8, label="funnel")
        axes[0, m].plot(tsn, np.asarray(lo)[:, m], "k--", lw=0.8)
        axes[0, m].set_title(f"tracking error e{m + 1} (validation scenario 1)")
        axes[1, m].set_title(f"actuator output u{m + 1}")
        axes[1, m].set_xlabel("t [s]")
        for a in axes[:, m]:
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
    save_figure(fig, out / "before_after.png")
