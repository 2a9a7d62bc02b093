"""The optimisers and one training step: Adam (value_and_grad -> optax update -> apply, one
eqx.filter_jit) or L-BFGS (optax's direction, then a backtracking line search of counted gradients)."""

from __future__ import annotations

import functools

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._optional import require
from .objective import Problem, value_and_grad
from .spec import TuneSettings

__all__ = ["ARMIJO_C1", "lbfgs_step", "make_optimizer", "retry_step", "train_step"]

#: sufficient decrease of the line search: J(z + a d) <= J(z) + ARMIJO_C1 a g.d (Nocedal & Wright's c1)
ARMIJO_C1 = 1e-4


def make_optimizer(settings: TuneSettings):
    """``optimizer = "adam"``: gradient clipping then Adam, constant or cosine-decayed learning rate.
    ``"lbfgs"``: optax's L-BFGS direction (``scale_by_lbfgs``, negated), whose length the line search
    of :func:`lbfgs_step` chooses. Equal settings give the same (cached) transformation, so the
    jitted step compiles once for all of them."""
    if settings.optimizer == "lbfgs":
        return _lbfgs(settings.lbfgs_memory)
    if settings.lr_schedule == "cosine":
        return _optimizer(settings.learning_rate, settings.clip_norm, settings.iterations, settings.lr_final_fraction)
    return _optimizer(settings.learning_rate, settings.clip_norm)


@functools.lru_cache(maxsize=None)
def _optimizer(learning_rate, clip_norm, iterations=None, final_fraction=None):
    optax = require("optax", "tune", "tuning")
    if iterations is None:
        lr = optax.constant_schedule(learning_rate)
    else:
        lr = optax.cosine_decay_schedule(learning_rate, iterations, alpha=final_fraction)
    return optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(lr))


@functools.lru_cache(maxsize=None)
def _lbfgs(memory_size):
    optax = require("optax", "tune", "tuning")
    return optax.chain(optax.scale_by_lbfgs(memory_size=memory_size), optax.scale(-1.0))


@eqx.filter_jit
def _step_jit(z, opt_state, optimizer, *args):
    aux, g = value_and_grad(z, *args)
    updates, opt_state = optimizer.update(g, opt_state, z)
    return aux, g, eqx.apply_updates(z, updates), opt_state


def train_step(prob: Problem, z, opt_state, optimizer):
    """One iteration on the training batch, one compiled function: objective and gradient at z
    (value_and_grad), the optimiser's update, z + update. Returns (aux, g, z_new, opt_state).
    Reverse mode's checkpoints are sized as in ``Problem.value_and_grad`` (one per step; the step is
    taken again if a scenario outgrew them): without it diffrax's default checkpoints recompute
    steps, and on this loop that gradient is wrong (docs/tuning.md, "Is the gradient right?")."""
    while True:
        prob.prepare_gradient(z)
        aux, g, z_new, opt_state_new = _step_jit(jnp.asarray(z), opt_state, optimizer, *prob.args("train", gradient=True))
        aux = prob.gradient_taken(aux)
        if aux is not None:
            return aux, np.asarray(g), np.asarray(z_new), opt_state_new


@eqx.filter_jit
def _retry_jit(z, opt_state, g, optimizer, scale):
    updates, opt_state = optimizer.update(g, opt_state, z)
    return z + scale * updates, opt_state


def retry_step(z, opt_state, g, optimizer, scale: float):
    """The optimiser's step from an accepted iterate ``z`` (its state before the step and its gradient
    ``g``) again, ``scale`` times as long: the backtrack after a rejected iterate (``tune``). No solve;
    ``scale`` is traced, so every retry reuses one compiled function."""
    z_new, opt_state = _retry_jit(jnp.asarray(z), opt_state, jnp.asarray(g), optimizer, jnp.asarray(scale, dtype=jnp.float64))
    return np.asarray(z_new), opt_state


def lbfgs_step(prob: Problem, z, opt_state, optimizer, settings: TuneSettings, carry: dict, feasible=None):
    """One L-BFGS iteration from ``z``: the objective and gradient at ``z`` (reused from ``carry``
    when the last line search ended there, else taken), the L-BFGS direction ``d`` (optax, from the
    pairs of earlier iterates), then the trials ``z + a d``, a = 1, 1/2, 1/4, ... (at most
    ``settings.linesearch_steps``), each one gradient on the training batch (``Problem.value_and_grad``:
    counted in ``prob.n_sims``, reverse mode's checkpoints sized). The first trial that keeps every
    training scenario that was ok at ``z`` ok and decreases the objective enough (Armijo,
    ``ARMIJO_C1``) is the next iterate; its objective and gradient go to ``carry`` for the next
    iteration. A trial outside ``feasible`` (e.g. the observer's Hurwitz set) is halved without a solve.
    Without curvature pairs (the first iteration, or after a pair without positive curvature, where
    the objective is not convex, restarted the memory), or if ``d`` does not descend, the search runs
    along the steepest descent ``-g/|g|``, one unit long in z.

    Returns (aux at z, g at z, next iterate, optimiser state, record) where the record says how the
    search went: ``linesearch_trials`` (solves of the training batch), ``step_length`` (a, 0 if no
    trial was accepted), ``direction`` and ``accepted``. Without an accepted trial the iterate and
    the optimiser state stay as they were."""
    z = np.asarray(z)
    cached = carry.get("z") is not None and np.array_equal(carry["z"], z)
    aux, g = (carry["aux"], carry["g"]) if cached else prob.value_and_grad(z)
    carry.clear()
    record = dict(gradient_reused=bool(cached), linesearch_trials=0, step_length=0.0, direction="lbfgs", accepted=False)
    if not (np.isfinite(aux["J"]) and np.all(np.isfinite(g))):
        return aux, g, z, opt_state, record
    memory = opt_state[0]   # optax's ScaleByLBFGSState: the last iterate and gradient it saw
    fresh = int(memory.count) == 0
    if not fresh and float(np.dot(g - np.asarray(memory.updates), z - np.asarray(memory.params))) <= 0.0:
        # the new pair (step, gradient change) has no positive curvature: it would make the inverse-
        # Hessian estimate indefinite, so the memory starts afresh from here
        opt_state, fresh = optimizer.init(jnp.asarray(z)), True
        record["direction"] = "steepest descent (restart: the last pair had no positive curvature)"
    z_full, opt_state_new = retry_step(z, opt_state, g, optimizer, 1.0)
    d = z_full - z
    slope = float(np.dot(g, d))
    if fresh or not (np.isfinite(slope) and slope < 0.0):
        # no usable curvature yet: the steepest descent, one unit long in z (the reparametrised box's
        # scale), which the line search halves as needed
        d = -g / max(float(np.linalg.norm(g)), 1e-300)
        slope = float(np.dot(g, d))
        if record["direction"] == "lbfgs":
            record["direction"] = ("steepest descent (no curvature pairs yet)" if fresh
                                   else "steepest descent (the L-BFGS direction did not descend)")
    n_ok = int(np.sum(aux["ok"]))
    a = 1.0
    for _ in range(settings.linesearch_steps):
        z_try = z + a * d
        if feasible is None or feasible(z_try):
            aux_t, g_t = prob.value_and_grad(z_try)
            record["linesearch_trials"] += 1
            J_t = float(aux_t["J"])
            if (np.isfinite(J_t) and np.all(np.isfinite(g_t)) and int(np.sum(aux_t["ok"])) >= n_ok
                    and J_t <= float(aux["J"]) + ARMIJO_C1 * a * slope):
                carry.update(z=z_try, aux=aux_t, g=g_t)
                record.update(step_length=a, accepted=True)
                return aux, g, z_try, opt_state_new, record
        a *= 0.5
    return aux, g, z, opt_state, record
