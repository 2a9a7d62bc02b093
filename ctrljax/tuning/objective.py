"""The tuning objective: a scenario batch -> one scalar, its gradient, and the :class:`Problem`
that evaluates both on the training and validation batches (built on ctrljax.simulate)."""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._float64 import float64
from ..metrics import PEAK_SPAN, peak_points
from ..simulate import make_loop, solve_closed_loop
from ..status import RunStatus
from .reparam import bounded, insert
from .spec import TERMS, TuneSetup, _err, build_setup

__all__ = ["AUTO_FORWARD_MAX", "resolve_adjoint", "value_and_grad", "Problem", "central_differences", "finite_difference_check"]


@dataclass(frozen=True)
class _Static:
    loop: Any
    layout: tuple
    adjoint: str
    checkpoints: int
    max_u_p: float
    margin_target: float
    failure_penalty: float
    max_u_limit: float = 0.0


#: "auto" uses forward mode up to this many trainable entries, reverse mode above (measured:
#: ForwardMode costs ~2 + 1 forward solves per entry, reverse ~8 regardless; docs/tuning.md)
AUTO_FORWARD_MAX = 6


def resolve_adjoint(kind: str, n_trainable: int) -> str:
    if kind == "auto":
        return "forward" if n_trainable <= AUTO_FORWARD_MAX else "reverse"
    return kind


def checkpoints_for(steps: int) -> int:
    """Reverse-mode checkpoints for a solve of ``steps`` steps: one per step with 25 % headroom, so
    the backward pass recomputes nothing (right whether or not a recomputation would repeat the
    forward steps: ``Problem._check_recomputation``)."""
    return int(1.25 * steps) + 1


def _adjoint(kind: str, checkpoints: int = 0):
    """diffrax's adjoint for ``kind``; reverse mode stores ``checkpoints`` solver states (0 here:
    diffrax's default, far fewer than the steps, with recomputation; ``Problem`` sizes them instead)."""
    if kind == "forward":
        return diffrax.ForwardMode()
    return diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints or None)


def _scenario(z, lower, upper_safe, box, params, ts, static: _Static):
    """Objective terms of one scenario, whether it ended ok, its end time and its solver steps."""
    loop = static.loop
    params = insert(params, bounded(z, lower, upper_safe, box), static.layout)
    raw = solve_closed_loop(loop, params, ts, adjoint=_adjoint(static.adjoint, static.checkpoints))
    ok = raw.result == RunStatus.ok
    fin = lambda a: jnp.where(jnp.isfinite(a), a, 0.0)
    ys = jax.tree_util.tree_map(fin, raw.ys)
    cost = fin(raw.y_end.cost)
    mask = loop.step_mask()
    # smooth max |u|: p-norm over the save grid and the outputs (>= max, <= (T N)^(1/p) max)
    absu = jnp.sqrt(ys.u**2 + 1e-12)
    scale = jax.lax.stop_gradient(jnp.max(absu))
    p = static.max_u_p
    max_u_smooth = scale * jnp.sum((absu / scale) ** p) ** (1.0 / p)
    margin = jax.vmap(lambda t, y: loop.funnel_margin(t, y, params))(ts, ys)
    # time averages on the (non-uniform) save grid: trapezoid weights summing to 1
    dt = jnp.diff(ts)
    tw = (jnp.concatenate([dt, jnp.zeros(1)]) + jnp.concatenate([jnp.zeros(1), dt])) / (2.0 * ts[-1])
    tgt = static.margin_target
    k = 10.0 / tgt
    barrier = jnp.sum(tw * (jax.nn.softplus(k * (tgt - margin)) / k / tgt) ** 2)
    obs = jnp.sum(tw * jnp.sum(((ys.x - ys.x_hat) * mask) ** 2, axis=(1, 2)))
    terms = jnp.stack([jnp.sum(cost[:, 2]), jnp.sum(cost[:, 1]), jnp.sum(cost[:, 3]), max_u_smooth, barrier, obs])
    return terms, ok, jax.lax.stop_gradient(raw.t_end), raw.num_steps


def with_start_points(ts, n: int, t1: float) -> np.ndarray:
    """The grid ``ts`` on [0, t1] with the ``n`` geometric points of :func:`ctrljax.metrics.peak_points`
    (over PEAK_SPAN = [1e-7 s, min(1 s, t1)], where the control peak of both examples sits, before the
    first point after 0 of a uniform or power-law grid: benchmarks/u_peak.py) merged in (sorted, exact
    repeats dropped); ``ts`` itself where n = 0 or t1 ends before the span starts."""
    ts = np.asarray(ts, dtype=np.float64)
    if n == 0 or min(PEAK_SPAN[1], float(t1)) <= PEAK_SPAN[0]:
        return ts
    return np.unique(np.concatenate([ts, np.asarray(peak_points(float(t1), int(n)))]))


def max_u_hinge(x, limit: float):
    """The max |u| term under ``[objective] max_u_limit`` L: softplus(s (x - L)) / s with s = 20/L, x
    the scenario's smooth max |u| over its own value at the initial parameters (``Problem._norm``),
    whatever ``normalise`` says. About 0 below 0.85 L, slope 1 above L: a soft constraint "max |u|
    at most L times the initial gains'" instead of a cost on every unit of max |u|."""
    s = 20.0 / limit
    return jax.nn.softplus(s * (x - limit)) / s


def _batch_objective(z, lower, upper_safe, box, batch, ts, weights, norm, static: _Static):
    terms, ok, t_end, steps = jax.vmap(_scenario, in_axes=(None, None, None, None, 0, None, None))(
        z, lower, upper_safe, box, batch, ts, static
    )
    scaled = terms / norm
    if static.max_u_limit > 0:
        scaled = scaled.at[:, TERMS.index("max_u")].set(max_u_hinge(scaled[:, TERMS.index("max_u")], static.max_u_limit))
    per = jnp.sum(weights * scaled, axis=1)
    t1 = ts[-1]
    penalty = static.failure_penalty * (2.0 - t_end / t1)
    per = jnp.where(ok, per, penalty)
    J = jnp.mean(per)
    okf = ok.astype(float)
    mean_terms = jnp.sum(terms * okf[:, None], axis=0) / jnp.maximum(jnp.sum(okf), 1.0)
    return J, dict(J=J, terms=mean_terms, per_scenario=per, ok=ok, num_steps=steps, scenario_terms=terms)


def value_and_grad(z, lower, upper_safe, box, batch, ts, weights, norm, static):
    """(aux, gradient in z) of the batch objective: ``jax.jacfwd`` through diffrax.ForwardMode for
    few trainables, reverse mode (RecursiveCheckpointAdjoint) for many (``resolve_adjoint``)."""
    f = lambda zz: _batch_objective(zz, lower, upper_safe, box, batch, ts, weights, norm, static)
    if static.adjoint == "forward":
        g, aux = jax.jacfwd(f, has_aux=True)(z)
    else:
        (_, aux), g = jax.value_and_grad(f, has_aux=True)(z)
    return aux, g


_objective_jit = eqx.filter_jit(_batch_objective)
_value_and_grad_jit = eqx.filter_jit(value_and_grad)


@eqx.filter_jit
def _population_jit(zs, lower, upper_safe, box, batch, ts, weights, norm, static):
    """The objective of every candidate in ``zs`` (P, n): one vmapped batch of P x B solves."""
    return jax.vmap(lambda z: _batch_objective(z, lower, upper_safe, box, batch, ts, weights, norm, static)[0])(zs)


class Problem:
    """A tuning problem ready to evaluate: objective and gradient on the train / val batches."""

    def __init__(self, setup: TuneSetup):
        self.setup = setup
        self.reparam = setup.reparam
        cfg = setup.cfg
        self.loop = make_loop(cfg)
        # save grid t1 (k/(n-1))^power, dense at the start, and the geometric points of grid_start_points
        # (0 by default), which the control peak of the first microseconds needs (with_start_points)
        t1 = cfg.options.t1
        power_grid = t1 * np.linspace(0.0, 1.0, cfg.options.n_save) ** setup.objective["grid_power"]
        self.ts = jnp.asarray(with_start_points(power_grid, setup.objective["grid_start_points"], t1))
        self.lower, self.upper_safe = self.reparam.bounds()
        self.box = jnp.asarray(self.reparam.box)
        self.adjoint = resolve_adjoint(setup.settings.adjoint, self.reparam.size)
        # reverse mode with checkpoints = 0: one checkpoint per step, sized from the steps the
        # scenarios take (``_size_checkpoints``), so the backward pass recomputes nothing
        self.auto_checkpoints = self.adjoint == "reverse" and setup.settings.checkpoints == 0
        self.steps_seen = 0
        self._warned = False
        self.static = _Static(
            self.loop, self.reparam.layout(), self.adjoint, setup.settings.checkpoints,
            setup.objective["max_u_p"], setup.objective["margin_target"], setup.objective["failure_penalty"],
            setup.objective["max_u_limit"],
        )
        self.batches = {k: {n: jnp.asarray(v) for n, v in b.items()} for k, b in (("train", setup.train), ("val", setup.val))}
        self.weights = jnp.asarray(setup.weights)
        self.norm = jnp.ones(len(TERMS))
        self.n_sims = 0
        self._max_u_reference = {}

    def batch_size(self, which):
        return int(next(iter(self.batches[which].values())).shape[0])

    def set_norm(self, norm):
        self.norm = jnp.asarray(norm)

    def args(self, which: str, gradient: bool = False) -> tuple:
        """The arguments after z of the objective functions, for the ``which`` batch; ``gradient``:
        for a gradient (``value_and_grad``, the tuner's step), with reverse mode's sized checkpoints."""
        return self._args(which, self._norm(which), gradient)

    def _args(self, which: str, norm, gradient: bool = False) -> tuple:
        return (self.lower, self.upper_safe, self.box, self.batches[which], self.ts, self.weights, norm,
                self.static if gradient else self._evaluation_static())

    def _evaluation_static(self) -> _Static:
        """``static`` for an objective without gradient: reverse mode's checkpoints only shape the
        backward pass, so an evaluation runs with 0 (diffrax's default) and sizing them for the
        gradient does not compile the objective again. The forward solve is the same to the bit
        whatever the checkpoints (tests/test_tune.py); the adjoint's kind stays, since forward
        mode's while loop is compiled otherwise and the chaotic loop's steps then differ by rounding."""
        return dataclasses.replace(self.static, checkpoints=0)

    def _norm(self, which: str):
        """The normalisers of the ``which`` batch: ``self.norm`` for every scenario, except that under
        ``max_u_limit`` each scenario's max_u is divided by its own value at the initial parameters
        (so the limit reads "at most L times this scenario's max |u| at the paper's gains")."""
        if self.static.max_u_limit <= 0:
            return self.norm
        if which not in self._max_u_reference:
            n_sims, i = self.n_sims, TERMS.index("max_u")
            z0 = jnp.asarray(self.setup.reparam.init_z())
            aux = jax.tree_util.tree_map(np.asarray, _objective_jit(z0, *self._args(which, jnp.ones(len(TERMS))))[1])
            self.n_sims = n_sims   # a reference, not a step of the search
            ref = aux["scenario_terms"][:, i]
            # a scenario that fails at the initial parameters has no value of its own: the batch mean
            ok = aux["ok"] & (ref > 0)
            self._max_u_reference[which] = np.where(ok, ref, np.mean(ref[ok]) if ok.any() else 1.0)
        norm = jnp.broadcast_to(self.norm, (self.batch_size(which), len(TERMS)))
        return norm.at[:, TERMS.index("max_u")].set(jnp.asarray(self._max_u_reference[which]))

    def objective(self, z, which="train") -> dict:
        aux = _objective_jit(jnp.asarray(z), *self.args(which))[1]
        self.n_sims += self.batch_size(which)
        aux = jax.tree_util.tree_map(np.asarray, aux)
        self.steps_seen = max(self.steps_seen, int(np.max(aux["num_steps"])))
        return aux

    def population_objective(self, zs, which="train") -> np.ndarray:
        """Objective of each row of ``zs``, all candidates solved in one vmapped batch."""
        zs = jnp.asarray(np.asarray(zs, dtype=np.float64))
        out = np.asarray(_population_jit(zs, *self.args(which)))
        self.n_sims += zs.shape[0] * self.batch_size(which)
        return out

    def value_and_grad(self, z):
        while True:
            self.prepare_gradient(z)
            aux, g = _value_and_grad_jit(jnp.asarray(z), *self.args("train", gradient=True))
            aux = self.gradient_taken(aux)
            if aux is not None:
                return aux, np.asarray(g)

    def prepare_gradient(self, z) -> None:
        """Before a gradient on the training batch (``value_and_grad``, the tuner's ``train_step``):
        reverse mode with ``checkpoints = 0`` gets one checkpoint per step of the most steps seen
        (or, before any solve, of a forward run at ``z``), so its backward pass recomputes nothing."""
        if self.auto_checkpoints and self.static.checkpoints <= self.steps_seen:
            self._size_checkpoints(self.steps_seen or self.most_steps(z))

    def gradient_taken(self, aux):
        """After a gradient on the training batch: counts its simulations and returns its aux as
        numpy, or None when a scenario took more steps than there were checkpoints (they are resized
        then: take the gradient again, ``prepare_gradient`` and all)."""
        self.n_sims += self.batch_size("train")
        aux = jax.tree_util.tree_map(np.asarray, aux)
        # sized from the scenarios that end ok: a failed one (e.g. at max_steps) scores the penalty,
        # whose gradient is zero, and its iterate is rejected (``tune``); sizing from it would
        # recompile the gradient with checkpoints for max_steps, a memory cost for every later iteration
        ok = np.asarray(aux["ok"], dtype=bool)
        steps = int(np.max(aux["num_steps"][ok] if ok.any() else aux["num_steps"]))
        self.steps_seen = max(self.steps_seen, steps)
        if self.auto_checkpoints and steps > self.static.checkpoints:   # the solve grew: redo it without recomputation
            self._size_checkpoints(steps)
            return None
        self._check_recomputation(steps)
        return aux

    def _size_checkpoints(self, steps: int) -> None:
        """One reverse-mode checkpoint per step (``checkpoints_for``; a new compile of the gradient)."""
        self.static = dataclasses.replace(self.static, checkpoints=checkpoints_for(steps))
        print(f"ctrljax tune: reverse mode keeps {self.static.checkpoints:,} checkpoints per scenario (one per "
              f"solver step, {steps:,} steps seen), so its backward pass recomputes nothing; memory grows with "
              "them (docs/tuning.md, 'Which adjoint')", flush=True)

    def most_steps(self, z, which: str = "train") -> int:
        """The most solver steps a scenario of the ``which`` batch takes at ``z`` (one objective
        evaluation): the number of checkpoints at which reverse mode recomputes nothing."""
        return int(np.max(self.objective(z, which)["num_steps"]))

    def _check_recomputation(self, steps: int) -> None:
        """Warn (once) when reverse mode recomputes steps between checkpoints. The recomputation is a
        differently compiled program, and the gradient is right only where it repeats the forward
        steps exactly: it does on the rate form (2) of the examples (since commit c612e2b;
        tests/test_closed_loop.py), it does not on the closed form (3), and for another plant or field
        nothing says which (docs/tuning.md, "Is the gradient right?")."""
        ck = self.static.checkpoints
        if self.adjoint != "reverse" or steps <= ck or self._warned:
            return
        self._warned = True
        have = f"checkpoints = {ck}" if ck else "diffrax's default checkpoints"
        warnings.warn(
            f"[tune] adjoint = 'reverse' with {have}, but a training scenario took {steps} solver steps: the "
            "backward pass recomputes steps between checkpoints, and the gradient is right only where the "
            "recomputed steps repeat the forward ones (measured: on the rate form (2) of the examples they do, on "
            "the closed form (3) they do not; docs/tuning.md, 'Is the gradient right?'). Fix: set [tune] "
            f"checkpoints >= {checkpoints_for(steps)} (memory grows with it), or 0 (one per step, sized "
            "automatically), or adjoint = 'forward'.", stacklevel=2)

    def initial_norm(self, z0) -> np.ndarray:
        """Per-term normalisers: the initial parameters' mean terms on the training batch."""
        if not self.setup.objective["normalise"]:
            return np.ones(len(TERMS))
        aux = self.objective(z0, "train")
        if not np.any(aux["ok"]):
            _err("the initial parameters fail on every training scenario; shorten t1 or change init")
        norm = np.maximum(np.abs(aux["terms"]), 1e-12)
        # the barrier is dimensionless (~1 at margin 0) and ~0 at sound gains: dividing by its
        # initial value would turn it into a hard wall of arbitrary height, so it is not normalised
        norm[TERMS.index("funnel_barrier")] = 1.0
        return norm


def central_differences(prob: Problem, z, h: float, which: str = "train") -> np.ndarray:
    """The gradient in z of ``prob``'s objective by central differences of step ``h`` (2 solves per entry)."""
    z = np.asarray(z, dtype=np.float64)
    fd = np.zeros_like(z)
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = h
        fd[i] = (prob.objective(z + e, which)["J"] - prob.objective(z - e, which)["J"]) / (2 * h)
    return fd


@float64
def finite_difference_check(setup_or_config, z=None, h: float = 1e-4, which: str = "train") -> dict:
    """Gradient of the training objective against central finite differences in z."""
    setup = setup_or_config if isinstance(setup_or_config, TuneSetup) else build_setup(setup_or_config)
    prob = Problem(setup)
    z = prob.reparam.init_z() if z is None else np.asarray(z)
    prob.set_norm(prob.initial_norm(z))
    aux, g = prob.value_and_grad(z)
    fd = central_differences(prob, z, h)
    rel = np.linalg.norm(g - fd) / max(np.linalg.norm(fd), 1e-300)
    return dict(grad=g, fd=fd, rel_error=float(rel), objective=float(aux["J"]))
