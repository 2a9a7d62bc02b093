"""The closed loop's stops (funnel, blow-up, divergence) end a solve where a diffrax.Event would.

``solve_closed_loop`` checks them in its step-size controller (``StallCheck(stops=LoopStops)``)
instead of passing a ``diffrax.Event``, whose dense output diffrax would keep in every reverse-mode
checkpoint. The reference here is the event formulation: the same three conditions as a
``diffrax.Event`` without a root finder (each ends the solve at the end of the step where it first
holds, the first of them in this order being the one reported), on the same loop, solver, tolerances
and save grid."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctrljax
from ctrljax.simulate import StallCheck, closed_form_solver, make_loop, make_solver, solve_closed_loop
from ctrljax.status import STATUS_NAMES


def _event_solve(loop, params, ts):
    """(t_end, the events that fired, accepted steps, flat end state) of the event formulation. Its
    inputs are traced, as in solve_closed_loop (as constants XLA would fold them, and round differently)."""

    @jax.jit
    def solve(params, ts):
        o = loop.options
        params = loop.prepare(params)
        y0 = loop.initial_state(params)
        layout = loop.layout(y0)
        unpack = lambda z, args: layout.unpack(z, args.template)
        event = diffrax.Event((lambda t, z, args, **kw: loop.funnel_margin(t, unpack(z, args), args.params),
                               lambda t, z, args, **kw: loop.flat_blown_up(z, layout),
                               lambda t, z, args, **kw: loop.diverged(t, unpack(z, args), args.params)))
        solver = make_solver(o.solver)
        if o.hysteresis == "closed-form":
            solver = closed_form_solver(solver, loop)
        return diffrax.diffeqsolve(
            diffrax.ODETerm(loop.flat_vector_field), solver, 0.0, ts[-1], o.dt0, layout.pack(y0),
            args=loop.field_args(params, y0), saveat=diffrax.SaveAt(ts=ts, t1=True),
            stepsize_controller=StallCheck(rtol=o.rtol, atol=loop.atol(params, layout), stall_ratio=o.stall_ratio),
            max_steps=o.max_steps, event=event, throw=False)

    sol = solve(params, ts)
    assert sol.result == diffrax.RESULTS.event_occurred
    fired = [n for n, m in zip(("funnel_violated", "non_finite", "diverged"), sol.event_mask) if bool(m)]
    final = int(jnp.sum(jnp.isfinite(sol.ts))) - 1
    return float(sol.ts[final]), fired, int(sol.stats["num_accepted_steps"]), np.asarray(sol.ys[final])


@pytest.mark.parametrize("example, t1, sets, expected", [
    ("ex1", 3.0, ["max_steps=100000"], "non_finite"),                                  # E6: the plant escapes at ~1.4 s
    ("ex1-feasible", 1.0, ["controller=lf-dsc", "e_max=0.2", "d_amp=10"], "diverged"),  # |e| passes e_max at ~0.35 s
])
def test_a_stop_ends_the_run_where_the_event_formulation_does(example, t1, sets, expected):
    cfg = ctrljax.load_config(example).with_overrides(sets, t1=t1, n_save=5)
    loop = make_loop(cfg)
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    ts = jnp.linspace(0.0, t1, 5)
    raw = solve_closed_loop(loop, params, ts)
    t_event, fired, accepted, z_event = _event_solve(loop, params, ts)
    assert fired[:1] == [expected] and STATUS_NAMES[int(raw.status)] == expected
    assert 0.0 < t_event < t1
    # the same steps, so the same end time; the end state to the rounding of two compiled programs
    assert float(raw.t_end) == pytest.approx(t_event, rel=1e-12)
    z_end = loop.layout(raw.y_end).pack(raw.y_end)
    finite = np.isfinite(z_event) & (np.abs(z_event) < 1e6)
    np.testing.assert_allclose(np.asarray(z_end)[finite], z_event[finite], rtol=1e-9, atol=1e-12)
    assert int(raw.num_steps) >= accepted


def test_a_stop_that_holds_at_the_start_ends_the_run_there():
    """|e(0)| > e_max: the run ends at t = 0 with the initial state, as the event formulation's does."""
    res = ctrljax.simulate("ex1-feasible", t1=0.5, overrides=["controller=lf-dsc", "e_max=0.05", "n_save=3"])
    assert res.status == "diverged" and res.status_time == 0.0
