"""The closed loop's sensitivity to its parameters from the forward sensitivity ODE, under error control.

AD through an adaptive solve (``jax.jacfwd`` with ``diffrax.ForwardMode``, or reverse mode, which
computes the same discrete derivative) differentiates the Runge-Kutta steps that the *solution*
chose: diffrax holds the step sizes fixed and the error control never sees the tangent. Where the
tangent needs shorter steps than the solution, that discrete derivative is not the sensitivity of
the ODE, however accurate the solution is (measured: LF-PPC's start on the rate form,
``python -m benchmarks.tangent_error``, docs/tuning.md "Is the gradient right?").

:func:`solve_sensitivity` integrates the state z and its directional derivative s = dz/dp . dp
together, ``ds/dt = (df/dz) s + (df/dp) dp`` (one ``jax.jvp`` of ``ClosedLoop.flat_vector_field`` per
evaluation), in one ``diffrax.diffeqsolve`` with the loop's solver and tolerances, so the step-size
control covers the tangent too. It is a second method for a derivative, not a faster one: it takes
more steps than the solution alone (2.4x at 1 s on LF-PPC's start, and up to 11x at 5 s on the
tuner's model, where the tangent grows; benchmarks/results/tangent-error.json).

Limits: the rate form (2) of the hysteresis only (the closed form (3) moves its memory point between
steps, which the tangent would have to follow); no events (the funnel, blow-up and divergence checks
of :func:`ctrljax.solve_closed_loop` are not made: compare its status); one direction per call
(``jax.vmap`` over ``dparams`` gives several). A sensitivity ODE has no term for a jump of the vector
field on a surface that the trajectory crosses (a saltation term): where the field jumps (the printed
gain joint of (20)), it misses the same part as AD does.
"""

from __future__ import annotations

from typing import Optional

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ._float64 import require_float64
from .closed_loop import ClosedLoop, FieldArgs, State
from .simulate import StallCheck, make_solver


class Sensitivity(eqx.Module):
    ts: jax.Array          # (T,) save times
    ys: State              # the states at ts
    dys: State             # their directional derivatives along dparams
    num_steps: jax.Array   # steps of the joint solve
    successful: jax.Array  # the joint solve reached ts[-1] (no event is checked: see the module docstring)


def _directions(params: dict, dparams: dict) -> tuple[dict, dict]:
    """The real-valued parameters and their tangents (``dparams``' entries, zeros for the others)."""
    unknown = sorted(set(dparams) - set(params))
    if unknown:
        raise ValueError(f"solve_sensitivity: dparams has {unknown}, which are not parameters of the loop; "
                         f"use keys of params (e.g. {{'gamma': params['gamma']}} for a common scale of gamma)")
    primal, tangent = {}, {}
    for k, v in params.items():
        v = jnp.asarray(v)
        if not jnp.issubdtype(v.dtype, jnp.floating):
            if k in dparams:
                raise ValueError(f"solve_sensitivity: dparams[{k!r}]: {k} is not a real-valued parameter ({v.dtype}); drop it from dparams")
            continue
        d = jnp.asarray(dparams[k], dtype=v.dtype) if k in dparams else jnp.zeros_like(v)
        if d.shape != v.shape:
            raise ValueError(f"solve_sensitivity: dparams[{k!r}] has shape {d.shape}, params[{k!r}] has {v.shape}; "
                             "give a direction of the parameter's own shape")
        primal[k], tangent[k] = v, d
    return primal, tangent


@eqx.filter_jit
def solve_sensitivity(loop: ClosedLoop, params: dict, dparams: dict, ts: jax.Array, *,
                      max_steps: Optional[int] = None, stall_ratio: float = 0.0) -> Sensitivity:
    """The states of the closed loop at ``ts`` and their derivatives along the parameter direction
    ``dparams`` (a dict of some of ``params``' keys; the others are held), from the forward
    sensitivity ODE solved with the state under the loop's error control (module docstring).
    Pure and vmappable; rate form (2) only.

    ``stall_ratio`` (static) is the stall check of ``solve_closed_loop``'s step-size controller,
    off by default here: where the vector field's slope jumps (the printed gain joint of (20)) the
    tangent's right-hand side jumps with it, and the joint solve passes the jump in steps far
    shorter than the solution needs (measured: with the loop's ``stall_ratio`` the rate form with
    the printed joint stalled after 5,755 steps, before t = 0.3 s, where the plain controller went on;
    ``python -m benchmarks.tangent_error``). ``max_steps`` (static) bounds it instead."""
    require_float64("solve_sensitivity")
    opt = loop.options
    if opt.hysteresis != "rate":
        raise ValueError(f"solve_sensitivity: loop.options.hysteresis = {opt.hysteresis!r}; the sensitivity ODE needs "
                         "the rate form (2): build the loop with hysteresis='rate' (--set hysteresis=rate)")
    primal, tangent = _directions(params, dparams)
    # the run's constants of ``prepare`` that depend on y_d(0) (the sign of e(0), whether the start is
    # infeasible) are piecewise constant in the parameters, so held at their values here, once, as
    # solve_closed_loop computes them; the plant's derived constants are smooth in them, so recomputed
    # from the parameters inside the field, where the tangent sees them
    prepared = loop.prepare(params)
    at = lambda q: loop.with_plant_constants({**prepared, **q})   # the parameters q with their plant constants

    y0, dy0 = jax.jvp(lambda p: loop.initial_state(at(p)), (primal,), (tangent,))
    layout = loop.layout(y0)
    z0, s0 = layout.pack(y0), layout.pack(dy0)
    n = z0.shape[0]

    def rhs(t, w, args):
        # the states the solver does not integrate are read from the template; z0 is the stage guard's fallback
        p, dp, template, dtemplate, fallback, dfallback = args

        def field(z, q, y, zf):
            return loop.flat_vector_field(t, z, FieldArgs(params=at(q), template=y, layout=layout, fallback=zf))

        dz, ds = jax.jvp(field, (w[:n], p, template, fallback), (w[n:], dp, dtemplate, dfallback))
        return jnp.concatenate([dz, ds])

    # the tangent's error is measured against atol + rtol |s|, as before tol_scale existed
    atol = jnp.concatenate([jnp.broadcast_to(loop.atol(at(primal), layout), (n,)), jnp.full((n,), opt.atol)])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), make_solver(opt.solver), t0=0.0, t1=ts[-1], dt0=opt.dt0,
        y0=jnp.concatenate([z0, s0]), args=(primal, tangent, y0, dy0, z0, s0), saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=StallCheck(rtol=opt.rtol, atol=atol, dtmax=opt.dt_max or None, stall_ratio=stall_ratio),
        max_steps=opt.max_steps if max_steps is None else max_steps, throw=False,
    )
    ys = jax.vmap(lambda w: layout.unpack(w[:n], y0))(sol.ys)
    dys = jax.vmap(lambda w: layout.unpack(w[n:], dy0))(sol.ys)
    return Sensitivity(ts=ts, ys=ys, dys=dys, num_steps=sol.stats["num_steps"],
                       successful=sol.result == diffrax.RESULTS.successful)
