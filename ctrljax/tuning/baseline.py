"""CMA-ES (``cma``) on the same objective, parametrisation and training batch: the baseline.

With an output folder the baseline checkpoints itself after every generation (``cma_checkpoint.pkl``:
the strategy, NumPy's global random state, which ``cma`` samples from, and the history so far), so a
``--resume`` continues it from the last finished generation along the same samples instead of
starting it again. The file is a pickle: load only checkpoints this tool wrote."""

from __future__ import annotations

import json
import math
import pickle
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .._optional import require
from ..io import atomic_write_bytes, atomic_write_text
from .objective import Problem
from .report import _jsonable, _progress
from .spec import TuneSettings, _err

__all__ = ["cma_baseline", "CMA_CHECKPOINT"]

#: the baseline's checkpoint in the output folder (written after every generation)
CMA_CHECKPOINT = "cma_checkpoint.pkl"


def _load_checkpoint(path: Path, key: dict) -> dict:
    """The baseline's state from ``path``, refused if it was made with other settings than ``key``."""
    state = pickle.loads(path.read_bytes())
    old = state.get("key", {})
    for name, want in key.items():
        if old.get(name) != want:
            _err(f"--resume: {path} holds a CMA-ES baseline with {name} = {old.get(name)!r}, this run has {want!r}; "
                 f"delete {path.name} to start the baseline again, or use the config it was made with")
    return state


def _validated_best(prob: Problem, history: list, val_f: float, val_z, val_gen, val_from: int) -> dict:
    """The best validated point (the rule by which the gradient tuner keeps its parameters), next to
    the best training point that ``params`` holds. A baseline resumed from a checkpoint that predates
    this record knows its validated points only from generation ``val_from`` on: when an earlier
    generation validated lower, its point is unknown and ``val_best_params`` is None (said in
    ``val_best_note``)."""
    seen = [r["val_objective"] for r in history if "val_objective" in r]
    out = dict(val_best_objective=min(seen) if seen else None, val_best_generation=val_gen, val_best_from=val_from,
               val_best_z=None, val_best_params=None)
    if val_z is not None and seen and val_f <= min(seen):
        out.update(val_best_z=np.asarray(val_z).tolist(), val_best_params=prob.reparam.value_lists(val_z))
    else:
        out["val_best_note"] = (f"the lowest validation objective ({min(seen) if seen else None}) is from a generation before "
                                f"{val_from}, validated before this baseline kept its validated points; its parameters are unknown")
    return out


def cma_baseline(prob: Problem, z0, settings: TuneSettings, out: Optional[Path] = None, progress: bool = False,
                 callback: Optional[Callable[[str, dict], None]] = None, evaluations: Optional[int] = None,
                 validate: bool = True, resume: bool = False) -> dict:
    """CMA-ES (``cma``) on the same objective, parametrisation and training batch; each
    generation's candidates are evaluated as one vmapped batch (``Problem.population_objective``).

    ``evaluations`` candidates (default ``settings.cma_evaluations``); ``validate=False`` skips the
    validation of the best-so-far (the exploration of ``[tune] start = "cma"``, whose best point is
    validated by the gradient phase). With ``out``, the state is checkpointed to
    ``out/cma_checkpoint.pkl`` after every generation; ``resume=True`` continues from it (the same
    candidates as an uninterrupted run; its simulations and wall time are counted once)."""
    cma = require("cma", "tune", "the CMA-ES baseline")
    budget = settings.cma_evaluations if evaluations is None else int(evaluations)
    ckpt = None if out is None else Path(out) / CMA_CHECKPOINT
    # what the samples depend on: a checkpoint made with other values is not this baseline
    key = dict(evaluations=budget, cma_popsize=settings.cma_popsize, cma_sigma0=settings.cma_sigma0, seed=settings.seed,
               validate=validate, validate_every=settings.validate_every, z0=[float(v) for v in np.asarray(z0, dtype=float)])

    if resume and ckpt is not None and ckpt.is_file():
        st = _load_checkpoint(ckpt, key)
        es, history, best_f, best_z = st["es"], st["history"], st["best_f"], np.asarray(st["best_z"])
        n_eval, gen, spent, wall0 = st["n_eval"], st["gen"], st["n_sims"], st["wall_s"]
        # checkpoints written before the validated best was kept have none: it is kept from here on
        val_f, val_z, val_gen = st.get("val_best_f", np.inf), st.get("val_best_z"), st.get("val_best_generation")
        val_from = st.get("val_best_from", gen if "val_best_f" not in st else 0)
        np.random.set_state(st["np_random"])   # cma draws its samples from NumPy's global generator
    else:
        es = cma.CMAEvolutionStrategy(
            list(np.asarray(z0, dtype=float)), settings.cma_sigma0,
            {"popsize": settings.cma_popsize, "seed": settings.seed + 1, "maxfevals": budget, "verbose": -9},
        )
        history, best_f, best_z = [], np.inf, np.asarray(z0)
        n_eval, gen, spent, wall0 = 0, 0, 0, 0.0
        val_f, val_z, val_gen, val_from = np.inf, None, None, 0
    start_sims = prob.n_sims - spent
    t0 = time.perf_counter() - wall0

    def validate_best(generation: int) -> float:
        """The validation objective of the best training point so far (not counted as search cost),
        kept as the validated best when it is the lowest yet."""
        nonlocal val_f, val_z, val_gen
        v = float(prob.objective(best_z, "val")["J"])
        prob.n_sims -= prob.batch_size("val")
        if v < val_f:
            val_f, val_z, val_gen = v, np.asarray(best_z), generation
        return v

    total = int(math.ceil(budget / settings.cma_popsize))
    bar = _progress(range(gen, total), total - gen, progress, "cma-es")
    for _ in bar:   # a resumed baseline that had finished: gen == total, nothing left
        if es.stop() and gen > 0:
            break
        cands = es.ask()
        fs = [float(f) if np.isfinite(f) else 1e6 for f in prob.population_objective(np.stack(cands), "train")]
        es.tell(cands, fs)
        n_eval += len(cands)
        i = int(np.argmin(fs))
        if fs[i] < best_f:
            best_f, best_z = fs[i], np.asarray(cands[i])
        rec = dict(generation=gen, evaluations=n_eval, n_sims=prob.n_sims - start_sims, best_objective=best_f,
                   generation_best=float(fs[i]))
        if validate and (gen % settings.validate_every == 0 or n_eval >= budget):
            rec["val_objective"] = validate_best(gen)
        history.append(rec)
        gen += 1
        if ckpt is not None:
            atomic_write_bytes(ckpt, pickle.dumps(dict(
                key=key, es=es, np_random=np.random.get_state(), history=history, best_f=best_f, best_z=np.asarray(best_z),
                n_eval=n_eval, gen=gen, n_sims=prob.n_sims - start_sims, wall_s=time.perf_counter() - t0,
                val_best_f=val_f, val_best_z=val_z, val_best_generation=val_gen, val_best_from=val_from)))
        if callback is not None:
            callback("cma", rec)
        if n_eval >= budget:
            break
    if validate and "val_objective" not in history[-1]:
        history[-1]["val_objective"] = validate_best(history[-1]["generation"])
    res = dict(history=history, best_objective=best_f, final_val_objective=history[-1].get("val_objective"),
               n_sims=prob.n_sims - start_sims, evaluations=n_eval, wall_s=time.perf_counter() - t0, best_z=np.asarray(best_z).tolist(),
               params=prob.reparam.value_lists(best_z))
    if validate:
        res.update(_validated_best(prob, history, val_f, val_z, val_gen, val_from))
    if out is not None:
        atomic_write_text(Path(out) / "cma_history.json", json.dumps(_jsonable(res), indent=1) + "\n")
    return res
