"""The tuning loop: :func:`tune` (optax steps, validation, early stop, checkpoints, resume)."""

from __future__ import annotations

import io as _io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .._float64 import float64
from .._optional import require
from ..io import atomic_write_bytes, atomic_write_text, code_provenance
from .baseline import cma_baseline
from .objective import Problem
from .report import _before_after, compare_to_cma, _jsonable, long_check, _plot_before_after, _plot_comparison, _progress, _write_history, write_tuned_toml
from .spec import TERMS, _err, _hurwitz_problem, build_setup
from .start import explore
from .step import lbfgs_step, make_optimizer, retry_step, train_step

__all__ = ["tune", "TuneResult"]

_ARRAYS = ("z", "best_z", "norm", "accepted_z", "accepted_g")
#: the stop reason ``finish=True`` gives; ``resume=True`` continues a run that ended so
FINISHED = "finished on request (--finish)"


def _save_checkpoint(path: Path, state: dict, opt_state, accepted_opt=None) -> None:
    """The loop's state; ``accepted_opt`` is the optimiser state before the step from the last
    accepted iterate (``state["accepted_z"]``), which a backtrack retries."""
    leaves = jax.tree_util.tree_leaves(opt_state)
    arrays = {f"opt_{i}": np.asarray(a) for i, a in enumerate(leaves)}
    if accepted_opt is not None:
        arrays.update({f"accepted_opt_{i}": np.asarray(a) for i, a in enumerate(jax.tree_util.tree_leaves(accepted_opt))})
    for key in _ARRAYS:
        if state.get(key) is not None:
            arrays[key] = np.asarray(state[key])
    meta = {k: v for k, v in state.items() if k not in _ARRAYS}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = _io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _load_checkpoint(path: Path, opt_template):
    """(state, optimiser state, optimiser state of the accepted iterate or None)."""
    with np.load(path) as data:
        meta = json.loads(bytes(data["meta"]).decode())
        state = dict(meta)
        for key in _ARRAYS:
            state[key] = np.array(data[key]) if key in data else None
        treedef = jax.tree_util.tree_structure(opt_template)
        n = treedef.num_leaves
        opt = lambda prefix: jax.tree_util.tree_unflatten(treedef, [jnp.asarray(data[f"{prefix}{i}"]) for i in range(n)])
        accepted_opt = opt("accepted_opt_") if "accepted_opt_0" in data else None
        return state, opt("opt_"), accepted_opt


def _search_sims(state: dict, iteration: int, batch: int) -> int:
    """The search cost of iterate ``iteration``: the exploration plus the training gradients taken
    before its own iteration (Adam: one batch per iteration; L-BFGS: every line-search trial, which
    includes the one that found this iterate). Checkpoints written before the count was kept (no
    ``train_sims``) were Adam runs."""
    return state.get("explore_sims", 0) + state.get("train_sims", iteration * batch)


def _prepare_out(out: Path, resume: bool) -> Path:
    """Refuse an --out that is a file, or that holds files but no run to resume; then create it."""
    if out.exists() and not out.is_dir():
        _err(f"--out {str(out)!r} is a file; give a folder (nothing was written)")
    held = out.is_dir() and any(out.iterdir())
    if held and not resume:
        _err(f"--out {str(out)!r} already holds files; pass --resume to continue the tuning run in it, or choose a new "
             f"folder (nothing was overwritten)")
    if held and not (out / "checkpoint.npz").is_file():
        _err(f"--resume: {str(out)!r} holds files but no tuning run (no checkpoint.npz); choose a new or empty folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        _err(f"--out {str(out)!r}: cannot create it ({err.strerror or err}); choose a writable folder")
    return out


@dataclass
class TuneResult:
    params: dict              # tuned parameter arrays (by name) -- the best validated iterate
    z: np.ndarray             # its unconstrained vector
    history: list             # one dict per iteration
    stop_reason: str
    out_dir: Path
    metrics: dict = field(default_factory=dict)   # validation metrics before/after
    cma: Optional[dict] = None


@float64
def tune(
    config, out_dir, resume: bool = False, progress: bool = True, baseline: Optional[bool] = None, figures: bool = True,
    callback: Optional[Callable[[str, dict], None]] = None, finish: bool = False,
) -> TuneResult:
    """Tune the trainable parameters by optax on the gradient through diffrax.

    Writes to ``out_dir``: ``checkpoint.npz`` (every iteration), ``history.json``/``.csv``,
    ``tuned.toml``, ``metrics.json``, figures (``figures=False``: no figures, and the validation
    metrics on the objective's save grid instead of a fine uniform grid); with ``cma_evaluations > 0`` also the CMA-ES
    baseline (``cma_history.json``, ``comparison.png``). ``resume=True`` continues from the
    checkpoint along the same iterate trajectory. ``finish=True`` (implies ``resume``) takes no further
    iteration: it ends a run stopped part way (killed, or out of time) from its checkpoint, with the
    best validated iterate so far, and writes everything a completed run writes; a later
    ``resume=True`` continues it from there.

    ``callback(stage, record)`` is called after every gradient iteration (``stage="gradient"``,
    the history record) and every CMA-ES generation (``stage="cma"``); e.g.
    :class:`ctrljax.notebook.LiveObjective` redraws a plot of the objective in Jupyter.
    """
    require("optax", "tune", "tuning")
    require("tomli_w", "tune", "writing tuned.toml")  # checked now, not after the run
    setup = build_setup(config)
    run_cma = (setup.settings.cma_evaluations > 0) if baseline is None else baseline
    if run_cma:
        require("cma", "tune", "the CMA-ES baseline")
    resume = resume or finish
    if finish and not (Path(out_dir) / "checkpoint.npz").is_file():
        _err(f"--finish: {str(out_dir)!r} holds no checkpoint.npz; give the --out folder of a started `ctrljax tune` run")
    out = _prepare_out(Path(out_dir), resume)
    s = setup.settings
    prob = Problem(setup)
    reparam = prob.reparam
    opt = make_optimizer(s)
    ckpt = out / "checkpoint.npz"
    z0 = reparam.init_z()
    opt_state = opt.init(jnp.asarray(z0))
    accepted_opt = None
    if resume and ckpt.exists():
        state, opt_state, accepted_opt = _load_checkpoint(ckpt, opt_state)
        if state["z"].shape != z0.shape:
            _err(f"--resume: {ckpt} holds {state['z'].shape[0]} trainable entries but the config has {z0.shape[0]}; use a fresh --out")
        prob.set_norm(state["norm"])
        prob.n_sims = state["n_sims"]
    else:
        if resume:
            print(f"ctrljax tune: no checkpoint in {out}; starting from the initial parameters")
        norm = prob.initial_norm(z0)    # at the initial parameters, whatever the start
        prob.set_norm(norm)
        prob.n_sims = 0
        t0 = time.perf_counter()
        z_start, rec = explore(prob, z0, s, progress)
        history = [] if rec is None else [dict(rec, wall_s=time.perf_counter() - t0)]
        explore_sims = 0 if rec is None else rec["search_sims"]
        opt_state = opt.init(jnp.asarray(z_start))
        state = dict(z=z_start, best_z=z_start, norm=norm, iteration=0, best_val=None, best_iteration=0, bad_validations=0,
                     history=history, stop_reason=None, n_sims=prob.n_sims, wall_s=0.0, explore_sims=explore_sims)
        if rec is not None:   # a resume after this point does not explore again
            _save_checkpoint(ckpt, state, opt_state)
    history = state["history"]
    z = np.asarray(state["z"])
    base = setup.cfg.params
    orders = setup.cfg.example.plant.orders
    stop_reason = state.get("stop_reason")
    start_it = int(state["iteration"])
    if finish and stop_reason is None:
        stop_reason = f"{FINISHED} after {start_it} of {s.iterations} iterations"
    elif not finish and stop_reason is not None and stop_reason.startswith(FINISHED):
        stop_reason = None   # --resume after --finish: the run goes on where --finish ended it
        if history and history[-1].get("final"):
            history.pop()    # --finish's validation of the last iterate; the loop validates on its own schedule
    bar = _progress(range(start_it, s.iterations), s.iterations - start_it, progress and stop_reason is None, "tune")
    batch = prob.batch_size("train")
    hurwitz_problem = lambda zz: _hurwitz_problem(reparam.as_arrays(zz, base), orders)
    carry = {}   # L-BFGS: the objective and gradient where the last line search ended
    for it in bar:
        if stop_reason is not None:
            break
        t0 = time.perf_counter()
        search = _search_sims(state, it, batch)
        sims_before = prob.n_sims
        if s.optimizer == "lbfgs":
            aux, g, z_new, opt_state_new, ls = lbfgs_step(prob, z, opt_state, opt, s, carry, feasible=lambda zz: hurwitz_problem(zz) is None)
            spent = prob.n_sims - sims_before
        else:
            aux, g, z_new, opt_state_new = train_step(prob, z, opt_state, opt)
            ls, spent = None, batch
        state["train_sims"] = search - state.get("explore_sims", 0) + spent
        rec = dict(
            iteration=it, objective=float(aux["J"]), grad_norm=float(np.linalg.norm(g)),
            n_ok=int(np.sum(aux["ok"])), most_steps=int(np.max(aux["num_steps"])), n_sims=prob.n_sims,
            train_sims=state["train_sims"], search_sims=search,
            # when the training objective at this iterate was known: after its own gradient (Adam), or
            # at the line-search trial that found it (L-BFGS)
            objective_sims=search + (0 if ls is not None and ls["gradient_reused"] else batch),
            **{f"term_{k}": float(v) for k, v in zip(TERMS, aux["terms"])},
            params=reparam.value_lists(z),
            **({} if ls is None else ls),
        )
        n_ok = rec["n_ok"]
        finite = bool(np.isfinite(aux["J"]) and np.all(np.isfinite(g)))
        why = None
        if not finite:
            bad = [f"z[{i}]" for i in np.flatnonzero(~np.isfinite(g))]
            why = f"non-finite objective or gradient at iteration {it} (objective={float(aux['J'])!r}, non-finite entries {bad[:6]})"
        elif state.get("accepted_z") is not None and n_ok < state["accepted_n_ok"]:
            why = (f"iteration {it}: {state['accepted_n_ok'] - n_ok} more training scenario(s) failed than at iteration "
                   f"{state['accepted_iteration']} (objective {float(aux['J']):.6g})")
        if why is not None:
            if state.get("accepted_z") is None or state.get("backtracks", 0) >= s.max_backtracks:
                stop_reason = why + ("; stopped, kept the last good parameters" if state.get("accepted_z") is None else
                                     f"; stopped after {state.get('backtracks', 0)} backtracks, kept the last good parameters")
                rec.update(event=stop_reason, rejected=True)
                history.append(rec)
                print(f"ctrljax tune: {stop_reason}")
                break
            # reject: the step from the last accepted iterate again, half as long as the last try
            state["backtracks"] = state.get("backtracks", 0) + 1
            scale = 0.5 ** state["backtracks"]
            z, opt_state = retry_step(state["accepted_z"], accepted_opt, state["accepted_g"], opt, scale)
            rec["event"] = f"rejected, {why}; the step from iteration {state['accepted_iteration']} retried x{scale:g}"
            rec["rejected"] = True
        else:
            # accept: validation on the iterate the gradient was taken at
            state.update(accepted_z=z.copy(), accepted_g=np.asarray(g), accepted_n_ok=n_ok, accepted_iteration=it, backtracks=0)
            accepted_opt = opt_state
            if it % s.validate_every == 0 or it == s.iterations - 1:
                vaux = prob.objective(z, "val")
                val = float(vaux["J"])
                rec["val_objective"] = val
                rec["val_n_ok"] = int(np.sum(vaux["ok"]))
                if state["best_val"] is None or val < state["best_val"] * (1 - s.min_delta):
                    state["best_val"], state["best_z"], state["best_iteration"] = val, z.copy(), it
                    state["bad_validations"] = 0
                else:
                    state["bad_validations"] += 1
            # the next iterate must keep the observer Hurwitz (n_m > 2): else the step is halved, no solve
            msg = hurwitz_problem(z_new)
            k = 0
            while msg is not None and k < s.max_backtracks:
                k += 1
                z_new, opt_state_new = retry_step(z, accepted_opt, g, opt, 0.5 ** k)
                msg = hurwitz_problem(z_new)
            if msg is not None:
                stop_reason = (f"iteration {it}: the step {msg}" + (f" after {k} halvings" if k else "")
                               + "; stopped, kept the last good parameters")
                rec["event"] = stop_reason
            else:
                if k:
                    rec["event"] = f"the full step left the observer's Hurwitz set; taken x{0.5 ** k:g}"
                z, opt_state = z_new, opt_state_new
                if ls is not None and not ls["accepted"]:
                    stop_reason = (f"iteration {it}: the line search found no decrease along the {ls['direction']} direction "
                                   f"in {ls['linesearch_trials']} trials (steps 1 down to {0.5 ** (s.linesearch_steps - 1):g}); "
                                   "stopped, kept the best validated parameters")
                    rec["event"] = stop_reason
        rec["wall_s"] = time.perf_counter() - t0
        state["wall_s"] = state.get("wall_s", 0.0) + rec["wall_s"]
        history.append(rec)
        if stop_reason is None and state["bad_validations"] >= s.patience:
            stop_reason = f"early stop at iteration {it}: no validation improvement in {s.patience} validations"
        state.update(z=z, iteration=it + 1, history=history, stop_reason=stop_reason, n_sims=prob.n_sims)
        _save_checkpoint(ckpt, state, opt_state, accepted_opt)
        _write_history(out, history)
        if callback is not None:
            callback("gradient", rec)
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(J=f"{rec['objective']:.4g}", val=f"{state['best_val']:.4g}" if state["best_val"] is not None else "-")
    if stop_reason is None:
        stop_reason = f"completed {s.iterations} iterations"
    # make sure the final iterate is validated too
    # (not after a rejected iterate: z is then that iterate or an untried retry, not a candidate)
    if history and "val_objective" not in history[-1] and not history[-1].get("rejected"):
        vaux = prob.objective(z, "val")
        val = float(vaux["J"])
        if state["best_val"] is None or val < state["best_val"] * (1 - s.min_delta):
            state["best_val"], state["best_z"], state["best_iteration"] = val, z.copy(), int(state["iteration"])
        history.append(dict(iteration=int(state["iteration"]), val_objective=val, n_sims=prob.n_sims, final=True,
                            search_sims=_search_sims(state, int(state["iteration"]), prob.batch_size("train"))))
    state.update(stop_reason=stop_reason, history=history, n_sims=prob.n_sims)
    _save_checkpoint(ckpt, state, opt_state, accepted_opt)
    _write_history(out, history)
    best_z = np.asarray(state["best_z"])
    tuned = reparam.as_arrays(best_z, base)
    write_tuned_toml(out / "tuned.toml", setup, tuned, info=dict(best_iteration=state["best_iteration"], best_val_objective=state["best_val"]))
    metrics = _before_after(prob, z0, best_z, dense=figures)
    if s.check_t1 > 0:   # the validation again on the check's horizon and model (e.g. 20 s, default model)
        metrics["check"] = long_check(setup, z0, best_z, prob.norm, dense=figures)
    metrics.update(stop_reason=stop_reason, best_iteration=state["best_iteration"], best_val_objective=state["best_val"],
                   n_sims_gradient=prob.n_sims, wall_s_gradient=state.get("wall_s", 0.0), adjoint=prob.adjoint,
                   code=code_provenance())
    result = TuneResult(params=tuned, z=best_z, history=history, stop_reason=stop_reason, out_dir=out, metrics=metrics)
    if run_cma:
        result.cma = cma_baseline(prob, z0, s, out, progress, callback, resume=resume)
        metrics["cma"] = {k: v for k, v in result.cma.items() if k != "history"}
        metrics["comparison"] = compare_to_cma(history, result.cma)
        if figures:
            _plot_comparison(out, history, result.cma)
    atomic_write_text(out / "metrics.json", json.dumps(_jsonable(metrics), indent=2) + "\n")
    if figures:
        _plot_before_after(out, prob, z0, best_z)
    return result

