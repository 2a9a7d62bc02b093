"""The optimiser and one training step: value_and_grad -> optax update -> apply, one eqx.filter_jit."""

from __future__ import annotations

import functools

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._optional import require
from .objective import Problem, value_and_grad
from .spec import TuneSettings

__all__ = ["make_optimizer", "retry_step", "train_step"]

def make_optimizer(settings: TuneSettings):
    """Gradient clipping then Adam, constant or cosine-decayed learning rate. Equal settings give
    the same (cached) transformation, so the jitted step compiles once for all of them."""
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
