"""CMA-ES (``cma``) on the same objective, parametrisation and training batch: the baseline."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .._optional import require
from ..io import atomic_write_text
from .objective import Problem
from .report import _jsonable, _progress
from .spec import TuneSettings

__all__ = ["cma_baseline"]


def cma_baseline(prob: Problem, z0, settings: TuneSettings, out: Optional[Path] = None, progress: bool = False,
                 callback: Optional[Callable[[str, dict], None]] = None, evaluations: Optional[int] = None,
                 validate: bool = True) -> dict:
    """CMA-ES (``cma``) on the same objective, parametrisation and training batch; each
    generation's candidates are evaluated as one vmapped batch (``Problem.population_objective``).

    ``evaluations`` candidates (default ``settings.cma_evaluations``); ``validate=False`` skips the
    validation of the best-so-far (the exploration of ``[tune] start = "cma"``, whose best point is
    validated by the gradient phase)."""
    cma = require("cma", "tune", "the CMA-ES baseline")
    budget = settings.cma_evaluations if evaluations is None else int(evaluations)

    start_sims = prob.n_sims
    es = cma.CMAEvolutionStrategy(
        list(np.asarray(z0, dtype=float)), settings.cma_sigma0,
        {"popsize": settings.cma_popsize, "seed": settings.seed + 1, "maxfevals": budget, "verbose": -9},
    )
    history, best_f, best_z = [], np.inf, np.asarray(z0)
    n_eval, gen = 0, 0
    t0 = time.perf_counter()
    total = int(math.ceil(budget / settings.cma_popsize))
    bar = _progress(range(total), total, progress, "cma-es")
    for _ in bar:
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
            rec["val_objective"] = float(prob.objective(best_z, "val")["J"])
            prob.n_sims -= prob.batch_size("val")  # validation is not counted as search cost
        history.append(rec)
        if callback is not None:
            callback("cma", rec)
        gen += 1
        if n_eval >= budget:
            break
    if validate and "val_objective" not in history[-1]:
        history[-1]["val_objective"] = float(prob.objective(best_z, "val")["J"])
        prob.n_sims -= prob.batch_size("val")
    res = dict(history=history, best_objective=best_f, final_val_objective=history[-1].get("val_objective"),
               n_sims=prob.n_sims - start_sims, evaluations=n_eval, wall_s=time.perf_counter() - t0, best_z=np.asarray(best_z).tolist(),
               params=prob.reparam.value_lists(best_z))
    if out is not None:
        atomic_write_text(Path(out) / "cma_history.json", json.dumps(_jsonable(res), indent=1) + "\n")
    return res
