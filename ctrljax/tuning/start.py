"""Where the gradient phase starts: the initial parameters, the best of a Sobol multi-start, the
best point of a short CMA-ES exploration, or given values (``[tune] start``, issue 16).

Adam from the paper's gains settles in the first basin it meets (docs/tuning.md). The two
exploring starts spend part of the simulation budget on a global look first; the simulations they
use count as search cost like the gradients do (``Problem.n_sims``).
"""

from __future__ import annotations

import numpy as np

from .baseline import cma_baseline
from .objective import Problem
from .spec import TuneSettings

__all__ = ["sobol_points", "explore"]


def sobol_points(z0: np.ndarray, n: int, radius: float, seed: int) -> np.ndarray:
    """``n`` points (rows) of a scrambled Sobol sequence in the cube ``z0 +- radius``; row 0 is ``z0``
    itself, so a multi-start never does worse on the training objective than starting at ``z0``."""
    from scipy.stats import qmc

    z0 = np.asarray(z0, dtype=np.float64)
    if n <= 1:
        return z0[None, :]
    m = int(np.ceil(np.log2(n - 1)))    # draw a power of 2 (Sobol's balanced size), keep the first n - 1
    u = qmc.Sobol(d=z0.size, scramble=True, seed=seed).random_base2(m)[: n - 1]
    return np.vstack([z0, z0 + radius * (2.0 * u - 1.0)])


def explore(prob: Problem, z0: np.ndarray, settings: TuneSettings, progress: bool = False):
    """The gradient phase's start for ``settings.start``: ``(z_start, record)``; ``record`` (None
    for ``init``) says what the exploration spent (``search_sims``) and found (training objective)."""
    if settings.start == "init":
        return np.asarray(z0), None
    before = prob.n_sims
    if settings.start == "values":   # each trainable's `start` (its init where it has none): one evaluation
        rp = prob.reparam
        z_start = rp.to_z(np.concatenate([t.init if t.start is None else t.start for t in rp.trainables]))
        best = float(prob.population_objective(z_start[None, :], "train")[0])
        detail = dict(given=sorted(t.name for t in rp.trainables if t.start is not None))
    elif settings.start == "multistart":
        zs = sobol_points(z0, settings.starts, settings.start_radius, settings.seed)
        # in groups of cma_popsize candidates: one vmapped batch each, the same compiled function as CMA-ES
        f = np.concatenate([prob.population_objective(zs[i:i + settings.cma_popsize], "train")
                            for i in range(0, zs.shape[0], settings.cma_popsize)])
        f = np.where(np.isfinite(f), f, np.inf)
        i = int(np.argmin(f))
        z_start, best = zs[i], float(f[i])
        detail = dict(starts=int(zs.shape[0]), start_radius=settings.start_radius, chosen_start=i,
                      start_objectives=[float(x) for x in f])
    else:  # cma
        res = cma_baseline(prob, z0, settings, None, progress, evaluations=settings.explore_evaluations,
                           validate=False)
        z_start, best = np.asarray(res["best_z"]), float(res["best_objective"])
        detail = dict(explore_evaluations=res["evaluations"])
    record = dict(phase="explore", start=settings.start, search_sims=prob.n_sims - before, n_sims=prob.n_sims,
                  explore_objective=best, start_params=prob.reparam.value_lists(z_start), **detail)
    return np.asarray(z_start, dtype=np.float64), record
