"""Solving the closed loop with diffrax, run status, metrics and the result object.

``solve_closed_loop(loop, params, ts)`` is the pure, jittable, vmappable core used by
``simulate``, sweeps and tuning: it returns a :class:`RawSolution` (states at ``ts``,
final time, a :class:`~ctrljax.status.RunStatus`, step count). ``simulate(...)`` wraps it for one run and returns a
:class:`SimulationResult` with labelled numpy arrays, the status and the metrics.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass
from typing import Iterable, Optional

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._float64 import float64, require_float64
from .closed_loop import ClosedLoop, MemoryRefresh, State
from .config import Config, load_config
from .metrics import METRIC_NAMES, METRIC_NOTES, run_metrics, signals, valid_rows, variation_rate, with_peak_points
from .params import Options
from .status import STATUS_MESSAGES, STATUS_NAMES, RunStatus

__all__ = [
    "STATUS_NAMES",  # re-exported from ctrljax.status (older imports read it here)
    "RawSolution",
    "make_loop",
    "make_solver",
    "closed_form_solver",
    "StallCheck",
    "LoopStops",
    "solve_closed_loop",
    "simulate",
    "SimulationResult",
    "variation_rate",  # re-exported from ctrljax.metrics
]

class RawSolution(eqx.Module):
    ts: jax.Array        # (T,) save times
    ys: State            # states at ts (inf after an early stop)
    t_end: jax.Array     # time the solve stopped
    y_end: State         # state at t_end
    result: RunStatus    # how the run ended
    num_steps: jax.Array

    @property
    def status(self) -> jax.Array:
        """The integer code of ``result`` (index into ``STATUS_NAMES``), as stored in files."""
        return self.result._value


class LoopStops(eqx.Module):
    """The closed loop's three stops, evaluated on the solver's flat state ``z`` at time ``t``, in
    the order in which they are reported: the output leaves the funnel (its margin is no longer
    positive: zero, negative or NaN), the state blows up (``ClosedLoop.flat_blown_up``), or the error
    passes ``e_max`` (``ClosedLoop.diverged``). ``args`` are ``ClosedLoop.field_args``.
    ``start(t0, z0, args)`` records whether one already holds where the solve starts."""

    loop: ClosedLoop
    t_start: Optional[jax.Array] = None
    held_at_start: Optional[jax.Array] = None

    def __call__(self, t, z, args):
        y = args.layout.unpack(z, args.template)
        return (~(self.loop.funnel_margin(t, y, args.params) > 0), self.loop.flat_blown_up(z, args.layout),
                self.loop.diverged(t, y, args.params))

    def holds(self, t, z, args):
        return functools.reduce(jnp.logical_or, self(t, z, args))

    def start(self, t0, z0, args) -> "LoopStops":
        return LoopStops(self.loop, jnp.asarray(t0), self.holds(t0, z0, args))

    def status(self, t, z, args) -> RunStatus:
        """Which stop ended a run that stopped at (t, z): the first of them that holds there."""
        funnel, blowup, diverged = self(t, z, args)
        return RunStatus.where(funnel, RunStatus.funnel_violated,
                               RunStatus.where(blowup, RunStatus.non_finite, RunStatus.diverged))


class StallCheck(diffrax.PIDController):
    """diffrax's PID step-size controller that also ends the solve (``RESULTS.dt_min_reached``, the
    status ``solver_failed``) once a proposed step is shorter than ``stall_ratio * t``, and, given
    ``stops`` (:class:`LoopStops`), ends it (``RESULTS.event_occurred``) after the first accepted
    step at whose end one of them holds.

    Where the field is too large for any step -- ex1's plant escaping in finite time, f22 = x21 x22
    exp(x22) ~ 1e18 at x22 = 40 -- the solver otherwise keeps proposing steps of about one rounding
    unit of t, advancing by nothing, until ``max_steps`` (400,000 steps in the ready Monte Carlo
    sweep's stalled runs, at dt / t ~ 2e-16). A very stiff transient that the solver does get
    through takes far longer steps relative to t; an absolute ``dtmin`` cannot tell the two apart
    (at t ~ 1e-6 s the printed c_hat law's start needs steps below 1e-14 s). The ratio is chosen by
    measurement: ``python -m benchmarks.stalls`` (benchmarks/README.md, "Stalls").

    The stops are checked here rather than as a ``diffrax.Event`` because diffrax keeps an event's
    dense output (every Runge-Kutta stage of the last step) in the loop state, so that reverse
    mode's one checkpoint per step stored it too: 10x the memory per checkpoint, for a root find
    these stops do not use (they end the run at the end of the step, as a diffrax event without a
    root finder does). ``python -m benchmarks.checkpoint_memory`` measures both."""

    stall_ratio: float = eqx.field(static=True, default=0.0)
    stops: Optional[LoopStops] = None

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        keep, next_t0, next_t1, jump, state, result = super().adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state)
        if self.stall_ratio:
            stalled = next_t1 - next_t0 < self.stall_ratio * jnp.abs(next_t0)
            result = diffrax.RESULTS.where(stalled, diffrax.RESULTS.dt_min_reached, result)
        if self.stops is not None:
            # a stop that holds where the solve starts ends it there (its first step is not kept);
            # otherwise the first accepted step at whose end one holds ends it
            at_start = self.stops.held_at_start & (t0 == self.stops.t_start)
            keep = keep & ~at_start
            stopped = at_start | (keep & self.stops.holds(t1, y1_candidate, args))
            result = diffrax.RESULTS.where(stopped & (result == diffrax.RESULTS.successful), diffrax.RESULTS.event_occurred, result)
        return keep, next_t0, next_t1, jump, state, result


def make_solver(name: str):
    return {
        "tsit5": diffrax.Tsit5,
        "dopri5": diffrax.Dopri5,
        "dopri8": diffrax.Dopri8,
        "bosh3": diffrax.Bosh3,
        "kvaerno5": diffrax.Kvaerno5,
        "kvaerno4": diffrax.Kvaerno4,
    }[name]()


def closed_form_solver(solver, loop: ClosedLoop, adjoint=None) -> MemoryRefresh:
    """``solver`` as the closed form (3) runs it: wrapped in ``MemoryRefresh``, with its Runge-Kutta
    stage loop set for ``adjoint`` (None: diffrax's default, RecursiveCheckpointAdjoint).

    diffrax picks the stage loop from the adjoint by editing the solver's `scan_kind`, which a
    wrapper does not have: set it on the wrapped solver as diffrax would (diffrax 0.7 `_adjoint.py`):
    "lax" under ForwardMode, "bounded" under DirectAdjoint, and under every other adjoint
    (RecursiveCheckpointAdjoint) it leaves None, which the step runs as "checkpointed". (Until stop 37
    RecursiveCheckpointAdjoint got "bounded" here: reverse-mode gradients through the closed form then
    took 2.8x as long and differed from forward-mode AD of the same solve by 3-5 %;
    tests/test_closed_loop.py, benchmarks/README.md.)"""
    if getattr(solver, "scan_kind", "set") is None:
        kind = ("lax" if isinstance(adjoint, diffrax.ForwardMode)
                else "bounded" if isinstance(adjoint, diffrax.DirectAdjoint) else "checkpointed")
        solver = eqx.tree_at(lambda s: s.scan_kind, solver, kind, is_leaf=lambda x: x is None)
    return MemoryRefresh(solver, loop)


def make_loop(cfg: Config) -> ClosedLoop:
    """The closed loop for ``cfg``. Horizon and save-grid size are carried by ``ts``, not by the
    loop, so they are reset to canonical values here: runs that differ only in t1 share one compile."""
    canonical = Options()
    return ClosedLoop(plant=cfg.example.plant, options=cfg.options.replace(t1=canonical.t1, n_save=canonical.n_save))


@eqx.filter_jit
def solve_closed_loop(
    loop: ClosedLoop, params: dict, ts: jax.Array, adjoint=None, *, max_steps: Optional[int] = None,
    resume: Optional[RawSolution] = None,
) -> RawSolution:
    """Integrate the closed loop over [0, ts[-1]] and classify the outcome. Pure, vmappable and
    compiled (``eqx.filter_jit``: a call from Python runs as one program rather than op by op, whose
    dispatch cost more than twice the compile; inside a user's jit, vmap or grad it is inlined);
    needs JAX's x64 mode (on by default, README "Float64").

    ``max_steps`` (static) overrides ``loop.options.max_steps``. ``resume``, the RawSolution of an
    earlier solve of the same run on the same ``ts`` that stopped at its step budget, continues it
    from ``(resume.t_end, resume.y_end)``: the save points it reached are kept, the steps add up, and
    the step size starts again from ``options.dt0`` (so the continued run is another solution of the
    ODE at the same tolerances, not a bit-for-bit replay). ``ctrljax.sweep`` uses it to re-batch the
    runs that need many more steps than the rest (docs/sweeps.md, "Re-batching").

    Gradients: ``adjoint`` defaults to diffrax's ``RecursiveCheckpointAdjoint()``, whose backward pass
    recomputes the steps between its O(sqrt(max_steps)) checkpoints. That recomputation repeats the
    forward steps on the rate form (2) of the examples, not on the closed form (3) (the default), where
    ``jax.grad`` is then not the derivative of the solve (``python -m benchmarks.recomputation``,
    docs/tuning.md "Is the gradient right?"). For reverse mode through the closed form pass
    ``RecursiveCheckpointAdjoint(checkpoints=N)`` with N at least the steps the solve takes (as
    ``ctrljax tune`` does), or ``diffrax.ForwardMode()`` for ``jax.jacfwd``."""
    require_float64("solve_closed_loop")
    opt = loop.options
    params = loop.prepare(params)
    y0 = loop.initial_state(params)
    layout = loop.layout(y0)
    t0, z0 = (0.0, layout.pack(y0)) if resume is None else (resume.t_end, layout.pack(resume.y_end))
    # saving needs t0 <= ts: the points before t0 are saved at t0 and replaced by resume's below
    save_ts = ts if resume is None else jnp.maximum(ts, t0)
    sol_args = loop.field_args(params, y0)
    stops = LoopStops(loop).start(t0, z0, sol_args)
    solver = make_solver(opt.solver)
    if opt.hysteresis == "closed-form":
        solver = closed_form_solver(solver, loop, adjoint)
    # one flat array of the active leaves is the solver's state, and it is what diffrax saves: the
    # full States are unpacked from the saved rows after the solve. (A SaveAt `fn` that unpacks would
    # carry one save buffer per State leaf through the step loop: measured +1,570 StableHLO lines and
    # +1 s of compile per solve, ex1-feasible, Dopri8.)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(loop.flat_vector_field),
        solver,
        t0=t0,
        t1=ts[-1],
        dt0=opt.dt0,
        y0=z0,
        args=sol_args,
        saveat=diffrax.SaveAt(ts=save_ts, t1=True),
        stepsize_controller=StallCheck(rtol=opt.rtol, atol=loop.atol(params, layout), dtmax=opt.dt_max or None,
                                       stall_ratio=opt.stall_ratio, stops=stops),
        max_steps=opt.max_steps if max_steps is None else max_steps,
        throw=False,
        adjoint=adjoint if adjoint is not None else diffrax.RecursiveCheckpointAdjoint(),
    )
    # SaveAt(t1=True) writes the final state into the first unused slot: slot T after a complete
    # solve, slot k < T after a stop at max_steps or an event, with its own time sol.ts[k] < ts[k].
    # So the run ends at sol.ts[final], and only the rows before `final` are save-grid points.
    final = jnp.sum(jnp.isfinite(sol.ts)) - 1
    t_end = sol.ts[final]
    saved = jax.vmap(lambda z: layout.unpack(z, y0))(sol.ys)
    y_end = jax.tree_util.tree_map(lambda a: a[final], saved)
    rows = lambda mask, a: mask.reshape((-1,) + (1,) * (a.ndim - 1))
    grid = jnp.arange(ts.shape[0]) < final
    ys = loop.with_hysteresis_output(sol.ts[:-1], jax.tree_util.tree_map(lambda a: a[:-1], saved), params)
    ys = jax.tree_util.tree_map(lambda a: jnp.where(rows(grid, a), a, jnp.inf), ys)
    if resume is not None:   # the rows the first solve reached are its own
        before = ts <= resume.t_end
        ys = jax.tree_util.tree_map(lambda a, b: jnp.where(rows(before, a), a, b), resume.ys, ys)
    solver_result = sol.result
    result = RunStatus.where(solver_result == diffrax.RESULTS.successful, RunStatus.ok, RunStatus.solver_failed)
    result = RunStatus.where(solver_result == diffrax.RESULTS.max_steps_reached, RunStatus.max_steps, result)
    stopped_by = stops.status(t_end, sol.ys[final], sol_args)
    result = RunStatus.where(solver_result == diffrax.RESULTS.event_occurred, stopped_by, result)
    # a solve that "succeeded" into a non-finite state is reported as non-finite
    finite_end = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(y_end)]))
    result = RunStatus.where((result == RunStatus.ok) & ~finite_end, RunStatus.non_finite, result)
    result = RunStatus.where(loop.infeasible_start(params), RunStatus.infeasible_start, result)
    steps = sol.stats["num_steps"] + (0 if resume is None else resume.num_steps)
    return RawSolution(ts=ts, ys=ys, t_end=t_end, y_end=y_end, result=result, num_steps=steps)


@eqx.filter_jit
def _solve_jit(loop: ClosedLoop, params, ts):
    """The solve, the controller signals on the save grid ``ts`` and the run's metrics
    (ctrljax.metrics), in one compiled function. The solve also saves the ``peak_points`` of the
    options (metrics.with_peak_points), where the maxima look too; what it returns is on ``ts``."""
    grid, save_index = with_peak_points(ts, loop.options.peak_points)
    raw = solve_closed_loop(loop, params, grid)
    sig = signals(loop, params, grid, raw.ys)
    run = run_metrics(loop, params, raw, sig, save_index)
    on_save = lambda tree: jax.tree_util.tree_map(lambda a: a[save_index], tree)
    return eqx.tree_at(lambda r: (r.ts, r.ys), raw, (ts, on_save(raw.ys))), on_save(sig), run


@dataclass
class SimulationResult:
    """One closed-loop run, python-control style: ``.t .y .x .u`` plus status and metrics.

    Arrays are time first, then subsystem, then step: ``x[t, m, j]``; entries after an early
    stop are NaN. ``status`` is one of STATUS_NAMES; ``success`` is ``status == "ok"``;
    ``status_message`` says what the status means and what to change, ``status_detail`` when and
    with which values it happened.
    """

    example: str
    options: Options
    params: dict
    t: np.ndarray
    y: np.ndarray
    y_ref: np.ndarray
    e: np.ndarray
    bound_upper: np.ndarray
    bound_lower: np.ndarray
    x: np.ndarray
    x_hat: np.ndarray
    v: np.ndarray
    u: np.ndarray
    c_hat: np.ndarray
    W_norm2: np.ndarray
    s: np.ndarray
    status: str
    status_time: float
    status_detail: str
    status_message: str
    metrics: dict
    orders: tuple

    @property
    def success(self) -> bool:
        return self.status == "ok"

    @property
    def message(self) -> str:
        return self.status_detail

    def arrays(self) -> dict[str, np.ndarray]:
        names = ("t", "y", "y_ref", "e", "bound_upper", "bound_lower", "x", "x_hat", "v", "u", "c_hat", "W_norm2", "s")
        return {n: getattr(self, n) for n in names}

    def save(self, directory) -> None:
        """trajectory.npz and metrics.json in ``directory`` (each written atomically)."""
        from .io import atomic_write_bytes, atomic_write_text
        import io as _io

        buf = _io.BytesIO()
        np.savez_compressed(buf, **self.arrays())
        atomic_write_bytes(f"{directory}/trajectory.npz", buf.getvalue())
        atomic_write_text(f"{directory}/metrics.json", json.dumps(self.metrics, indent=2) + "\n")


def _metrics_json(metrics: dict, raw: RawSolution, status: str, status_time: float, detail: str, wall: float, orders,
                  peak_points: int) -> dict:
    """metrics.json: the status, and per output the metrics of ctrljax.metrics as floats."""
    out = {
        "status": status,
        "status_time": status_time,
        "status_detail": detail,
        "status_message": STATUS_MESSAGES[STATUS_NAMES.index(status)],
        "t_end": float(raw.t_end),
        "num_steps": int(raw.num_steps),
        "wall_time_s": wall,
        "peak_points": peak_points,
        "outputs": [],
    }
    for m, n in enumerate(orders):
        entry = {"output": f"y{m + 1}"}
        entry.update({name: float(metrics[name][m]) for name in METRIC_NAMES})
        entry["observer_error_rms"] = [float(r) for r in metrics["observer_error_rms"][m, :n]]
        out["outputs"].append(entry)
    out["metric_notes"] = METRIC_NOTES
    return out


def _status_detail(status: str, t_end: float, y_end: State, loop: ClosedLoop, params) -> str:
    if status == "ok":
        return "reached the horizon inside the funnel" if loop.options.ppc else "reached the horizon"
    if status == "funnel_violated":
        e = np.asarray(y_end.x[:, 0] - loop.reference(jnp.asarray(t_end), params)[0])
        return f"tracking error left the funnel at t={t_end:.6g} s (e={np.round(e, 6).tolist()})"
    if status == "non_finite":
        return f"state became non-finite or exceeded 1e8 at t={t_end:.6g} s"
    if status == "diverged":
        return f"|e| exceeded e_max={loop.options.e_max} at t={t_end:.6g} s"
    if status == "max_steps":
        return f"solver hit max_steps={loop.options.max_steps} at t={t_end:.6g} s"
    if status == "infeasible_start":
        e0 = np.asarray(loop.initial_error(params))
        return f"|e(0)|={np.abs(e0).round(6).tolist()} >= mu0={float(params['mu0'])}: outside the funnel at t=0"
    if loop.options.stall_ratio:
        return (f"solver failed at t={t_end:.6g} s: the proposed step fell below stall_ratio * t = {loop.options.stall_ratio * t_end:.3g} s "
                "(the field is too large there for any step, as when the plant escapes in finite time) or an implicit solve diverged")
    return f"solver failed at t={t_end:.6g} s"


def initial_error_problem(cfg: Config) -> Optional[str]:
    """A one-line message if |e(0)| >= mu0 for a prescribed-performance controller, else None."""
    if not cfg.options.ppc:
        return None
    loop = make_loop(cfg)
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    e0 = np.asarray(loop.initial_error(params))
    if np.any(np.abs(e0) >= cfg.params["mu0"]):
        return (
            f"x0: |e(0)| = |x0[m,1] - y_d(0)| = {np.abs(e0).round(6).tolist()} >= mu0 = {float(cfg.params['mu0'])}: "
            "the prescribed-performance transformation (18) is undefined; move x0[m,1] towards y_d(0) or raise mu0"
        )
    return None


@float64
def simulate(
    example: str | Config = "ex1-feasible",
    controller: Optional[str] = None,
    config_file=None,
    overrides: Iterable[str] = (),
    t1: Optional[float] = None,
    **option_changes,
) -> SimulationResult:
    """Run one closed loop and return a :class:`SimulationResult`.

    ``example`` is a name (``ex1``, ``ex1-feasible``, ``ex2``) or a ready :class:`Config`;
    ``overrides`` are ``name[i,j]=value`` strings, ``option_changes`` set options directly
    (e.g. ``c_hat_law="printed"``, ``rtol=1e-8``).
    """
    if isinstance(example, Config):
        cfg = example.with_overrides(overrides)
        if controller is not None:
            option_changes["controller"] = controller
    else:
        cfg = load_config(example, config_file, overrides, controller)
    if t1 is not None:
        option_changes["t1"] = float(t1)
    if option_changes:
        cfg = cfg.with_overrides((), **option_changes)
    loop = make_loop(cfg)
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    ts = jnp.linspace(0.0, cfg.options.t1, cfg.options.n_save)
    start = time.perf_counter()
    raw, sig, run = jax.block_until_ready(_solve_jit(loop, params, ts))
    wall = time.perf_counter() - start
    status = STATUS_NAMES[int(raw.status)]
    t_end = float(raw.t_end)
    sig, run = jax.tree_util.tree_map(np.asarray, (sig, run))
    ys = jax.tree_util.tree_map(np.asarray, raw.ys)
    valid = np.asarray(valid_rows(ts, raw.t_end, status == "infeasible_start"))

    def masked(a):
        a = np.array(a, dtype=float)
        a[~valid] = np.nan
        return a

    arrays = dict(
        t=np.asarray(ts),
        y=masked(ys.x[:, :, 0]),
        y_ref=np.asarray(sig["y_ref"]),
        e=masked(sig["e"]),
        bound_upper=np.asarray(sig["upper"]),
        bound_lower=np.asarray(sig["lower"]),
        x=masked(ys.x),
        x_hat=masked(ys.x_hat),
        v=masked(sig["v"]),
        u=masked(ys.u),
        c_hat=masked(ys.c_hat),
        W_norm2=masked(np.sum(ys.W**2, axis=-1)),
        s=masked(sig["s"]),
    )
    detail = _status_detail(status, t_end, raw.y_end, loop, params)
    metrics = _metrics_json(run, raw, status, t_end if status != "ok" else float("nan"), detail, wall, loop.orders,
                            cfg.options.peak_points)
    metrics["example"] = cfg.example.name
    metrics["controller"] = cfg.options.controller
    metrics["c_hat_law"] = cfg.options.c_hat_law
    return SimulationResult(
        example=cfg.example.name,
        options=cfg.options,
        params=cfg.params,
        status=status,
        status_time=t_end,
        status_detail=detail,
        status_message=metrics["status_message"],
        metrics=metrics,
        orders=loop.orders,
        **arrays,
    )
