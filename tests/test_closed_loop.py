"""Closed loop: exact dv/dt, a third-order subsystem, the examples, statuses."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctrljax
from ctrljax import load_config, make_loop, simulate
from tests.helpers import counted_compiles, register_third_order_example


def _params(cfg):
    return {k: jnp.asarray(v) for k, v in cfg.params.items()}


def test_dv_dt_matches_finite_difference_along_trajectory():
    rtol, atol = 1e-10, 1e-12
    cfg = load_config("ex1-feasible", overrides=[f"rtol={rtol}", f"atol={atol}"])
    loop, params = make_loop(cfg), _params(cfg)
    h = 1e-6
    centres = np.array([0.002, 0.004, 0.006])
    ts = jnp.asarray(np.sort(np.concatenate([centres - h, centres, centres + h])))
    raw = ctrljax.solve_closed_loop(loop, params, ts)
    assert ctrljax.STATUS_NAMES[int(raw.status)] == "ok"
    at = lambda i: jax.tree_util.tree_map(lambda a: a[i], raw.ys)
    law = jax.jit(lambda t, y: loop.control(t, y, params).v)          # compiled once, not op by op
    law_rate = jax.jit(lambda t, y: loop.control_rate(t, y, params)[1])
    for k in range(len(centres)):
        i_minus, i_0, i_plus = 3 * k, 3 * k + 1, 3 * k + 2
        v = lambda i: law(ts[i], at(i))
        fd = (v(i_plus) - v(i_minus)) / (2 * h)
        v_dot = law_rate(ts[i_0], at(i_0))
        # central difference: truncation O(h^2 v''') plus interpolation noise ~ (dv/dy) atol / h;
        # both are below 1e-4 of |dv/dt| here, so a 1e-3 relative bound has margin
        np.testing.assert_allclose(np.asarray(v_dot), np.asarray(fd), rtol=1e-3, atol=1e-3 * float(jnp.max(jnp.abs(v_dot))))



@pytest.mark.parametrize("hysteresis", ["closed-form", "rate"])
def test_a_stage_state_no_step_can_use_fails_the_step_with_finite_partials(hysteresis):
    """A Runge-Kutta stage at inf / nan / beyond STAGE_LIMIT (a trial step far too long) gets a nan
    derivative, which the step-size controller rejects, and its VJP is exactly zero, not nan: a
    rejected stage's cotangent is zero, and 0 * inf partials would otherwise make every reverse-mode
    gradient nan (measured on the rate form before this guard). A usable state is untouched."""
    from ctrljax.closed_loop import STAGE_LIMIT
    cfg = load_config("ex1-feasible", overrides=[f"hysteresis={hysteresis}"])
    loop = make_loop(cfg)
    params = loop.prepare(_params(cfg))
    y0 = jax.jit(loop.initial_state)(params)
    layout = loop.layout(y0)
    z0 = layout.pack(y0)
    field = jax.jit(lambda z, gamma: loop.flat_vector_field(0.0, z, loop.field_args(dict(params, gamma=gamma), y0)))
    reference = field(z0, params["gamma"])
    assert np.all(np.isfinite(np.asarray(reference)))
    i = layout.span("x").start
    for bad in (np.inf, np.nan, 2.0 * STAGE_LIMIT):
        z = z0.at[i].set(bad)
        out, pull = jax.vjp(field, z, params["gamma"])
        assert np.all(np.isnan(np.asarray(out))), bad
        for cot in pull(jnp.ones_like(out)):
            np.testing.assert_array_equal(np.asarray(cot), 0.0)
    # the cost integrals are never read by the law: a huge one is no reason to fail a step
    z = z0.at[layout.span("cost").start].set(2.0 * STAGE_LIMIT)
    np.testing.assert_array_equal(np.asarray(field(z, params["gamma"])), np.asarray(reference))


register_third_order_example()


@pytest.mark.parametrize("hysteresis", ["rate", "closed-form"])
def test_a_solve_stopped_at_its_step_budget_ends_at_its_own_time_and_continues(hysteresis):
    """A solve that hits ``max_steps`` ends at the time it stopped, inside a save interval (diffrax
    writes that final state into the first unused save slot, which is not a save-grid point), keeps
    the save points it reached, and ``resume=`` continues it to the uninterrupted solution.

    Bounds (rtol 1e-10, atol 1e-12, 0.3 s). The first solve takes the uninterrupted solve's steps
    until it stops, so their rows agree to rounding. The continued solve restarts the step size at
    dt0, so it is another solution at the same tolerances: on the smooth rate form (2) it is within
    the sum of the local errors, N (atol + rtol |x|) for N steps, of the uninterrupted one (times
    V_GAIN = 100 for u, a high-gain function of the states: tests/test_sweep.py). The closed form (3)
    is not converged at any rtol in this sense (its memory point moves at step ends: two solutions that
    differ only in dt0 differ by ~6e-6 in x here), so there the continued solve must be no further
    from the uninterrupted one than such a second solution is."""
    rtol, atol, v_gain = 1e-10, 1e-12, 100.0
    cfg = load_config("ex1-feasible", overrides=[f"rtol={rtol}", f"atol={atol}", f"hysteresis={hysteresis}"])
    loop, params = make_loop(cfg), _params(cfg)
    ts = jnp.linspace(0.0, 0.3, 31)
    solve = jax.jit(lambda p, max_steps=None: ctrljax.solve_closed_loop(loop, p, ts, max_steps=max_steps), static_argnums=1)
    full = solve(params)
    first = solve(params, int(full.num_steps) // 2)
    cont = jax.jit(lambda p, r: ctrljax.solve_closed_loop(loop, p, ts, resume=r))(params, first)
    assert ctrljax.STATUS_NAMES[int(first.status)] == "max_steps" and ctrljax.STATUS_NAMES[int(cont.status)] == "ok"
    k = int(np.sum(np.asarray(ts) <= float(first.t_end)))
    assert ts[k - 1] <= first.t_end < ts[k]
    assert int(cont.num_steps) > int(first.num_steps) == int(full.num_steps) // 2
    names = ("x", "x_hat", "u", "W", "c_hat", "cost")
    if hysteresis == "closed-form":
        other = ctrljax.solve_closed_loop(make_loop(cfg.with_overrides(["dt0=3e-5"])), params, ts)
    for name in names:
        want, got = np.asarray(getattr(full.ys, name)), np.asarray(getattr(cont.ys, name))
        before = np.asarray(getattr(first.ys, name))
        np.testing.assert_allclose(before[:k], want[:k], rtol=1e-12, atol=1e-14, err_msg=name)
        assert np.isinf(before[k:]).all(), name
        if hysteresis == "rate":
            bound = int(cont.num_steps) * (atol + rtol * np.max(np.abs(want))) * (v_gain if name == "u" else 1.0)
        else:
            bound = np.max(np.abs(np.asarray(getattr(other.ys, name)) - want))
        assert np.max(np.abs(got - want)) <= bound, (name, np.max(np.abs(got - want)), bound)


def test_a_plant_escaping_in_finite_time_ends_as_a_stall_instead_of_creeping_to_max_steps():
    """A draw of the ready Monte Carlo sweep (sweeps/mc_ex1_feasible_ic.toml, seed 2024, run 9):
    x22 grows past 40 within 0.5 ms, where ex1's f22 = x21 x22 exp(x22) is ~1e18, so no step longer
    than about one rounding unit of t passes the error test. Without the stall check the solver
    creeps at that t until max_steps; with the default stall_ratio the run ends as solver_failed
    at once, at that t (benchmarks/results/stalls.json: no run that finishes is touched)."""
    draw = ["x0[1,1]=-0.32897932435019606", "x0[1,2]=0.4149881336524096", "x0[2,1]=0.20184941111721955",
            "x0[2,2]=0.3820300479126545", "x_hat0[1,1]=0.08407671787496152", "x_hat0[2,1]=0.3918082520171233",
            "W0=0.15830928722668483"]
    cfg = load_config("ex1-feasible", overrides=draw + ["max_steps=20000"])
    ts = jnp.linspace(0.0, 0.01, 11)
    fast = ctrljax.solve_closed_loop(make_loop(cfg), _params(cfg), ts)
    stall = ctrljax.solve_closed_loop(make_loop(cfg.with_overrides(["stall_ratio=0"])), _params(cfg), ts)
    assert ctrljax.STATUS_NAMES[int(fast.status)] == "solver_failed" and int(fast.num_steps) < 1000
    assert ctrljax.STATUS_NAMES[int(stall.status)] == "max_steps" and int(stall.num_steps) == 20000
    assert float(stall.t_end) < 1e-3 and abs(float(fast.t_end) - float(stall.t_end)) <= 1e-9   # neither passes the escape
    assert float(fast.y_end.x[1, 1]) > 30.0


def test_solve_closed_loop_from_python_is_one_compiled_program():
    """``solve_closed_loop`` called from Python compiles once per loop and shape (eqx.filter_jit),
    instead of dispatching its ops one by one: new parameter values run without a compile."""
    cfg = load_config("ex1-feasible")
    loop, params, ts = make_loop(cfg), _params(cfg), jnp.linspace(0.0, 0.01, 3)
    other = dict(params, gamma=jnp.asarray(1.1 * cfg.params["gamma"]))
    with counted_compiles() as compiles:
        first = ctrljax.solve_closed_loop(loop, params, ts)
        before = len(compiles)
        assert before > 0
        second = ctrljax.solve_closed_loop(loop, other, ts)
        assert len(compiles) == before, "new parameter values recompiled the solve"
    assert ctrljax.STATUS_NAMES[int(first.status)] == ctrljax.STATUS_NAMES[int(second.status)] == "ok"
    assert not np.array_equal(np.asarray(first.ys.x), np.asarray(second.ys.x))


def test_reverse_mode_gradient_through_the_closed_form_agrees_with_forward_mode():
    """jax.grad (RecursiveCheckpointAdjoint) and jax.jacfwd (ForwardMode) differentiate the same
    discrete solve, so they agree up to what the reverse pass's recomputation changes: on the closed
    form the recomputed steps are not the forward ones (benchmarks/recomputation.py), and here, with
    the example's max_steps (1,413 checkpoints for ~2,000 steps), reverse mode recomputes a few of
    them: measured 8e-4 (relative to the largest entry) on this loss, against 3e-6 on the rate form
    (2), whose recomputation repeats the forward steps. Until stop 37 the closed form's wrapped solver ran its Runge-Kutta stages in diffrax's
    "bounded" loop under RecursiveCheckpointAdjoint (diffrax itself leaves them "checkpointed"), and
    the reverse gradient here was off by 2.8e-2; 5e-3 separates the two."""
    import diffrax

    cfg = load_config("ex1-feasible")
    loop, p0, ts = make_loop(cfg), _params(cfg), jnp.linspace(0.0, 0.5, 51)

    def loss(theta, adjoint):
        p = dict(p0, gamma=p0["gamma"] * theta[0], delta=p0["delta"] * theta[1], m=p0["m"] * theta[2])
        return jnp.sum(ctrljax.solve_closed_loop(loop, p, ts, adjoint=adjoint).y_end.cost)

    theta = jnp.ones(3)
    reverse = np.asarray(jax.jit(jax.grad(lambda th: loss(th, diffrax.RecursiveCheckpointAdjoint())))(theta))
    forward = np.asarray(jax.jit(jax.jacfwd(lambda th: loss(th, diffrax.ForwardMode())))(theta))
    assert np.all(np.isfinite(reverse))
    assert np.max(np.abs(reverse - forward)) <= 5e-3 * np.max(np.abs(forward)), (reverse, forward)


def test_reverse_mode_recomputation_repeats_the_forward_steps_on_the_rate_form():
    """RecursiveCheckpointAdjoint with fewer checkpoints than steps recomputes the steps between them in
    the backward pass, a differently compiled program. On the rate form (2) that program repeats the
    forward steps, so the gradient does not depend on the number of checkpoints: bitwise equal on this
    machine (benchmarks/recomputation.py). That has held since commit c612e2b (stop 34's vector field);
    before it the recomputed steps were other ones and the gradient with diffrax's default checkpoints
    was O(1) off at 0.3 s (stop 38's bisection), which is what made ``ctrljax tune`` keep one checkpoint
    per step. It depends on how XLA compiles the field, so it is guarded here. Bound: two programs that
    take the same steps and round differently give gradients of this loss ~6e-5 apart at 0.3 s (forward
    against reverse mode, measured in stop 38), other steps O(1); 1e-3 separates them, as in
    test_tune.py::test_reverse_mode_equals_forward_mode_when_nothing_is_recomputed. (On the closed
    form (3) recomputation changes the gradient: docs/tuning.md, "Is the gradient right?".)"""
    import diffrax

    cfg = load_config("ex1-feasible", overrides=["hysteresis=rate"])
    loop, p0, ts = make_loop(cfg), _params(cfg), jnp.linspace(0.0, 0.3, 31)

    def loss(theta, checkpoints):
        p = dict(p0, gamma=p0["gamma"] * theta[0], delta=p0["delta"] * theta[1], m=p0["m"] * theta[2])
        adjoint = diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints)
        return jnp.sum(ctrljax.solve_closed_loop(loop, p, ts, adjoint=adjoint).y_end.cost[:, 2])   # ISE_normalised

    theta = jnp.ones(3)
    steps = int(ctrljax.solve_closed_loop(loop, p0, ts).num_steps)
    assert steps > 2000
    every = np.asarray(jax.jit(jax.grad(lambda th: loss(th, steps + 10)))(theta))
    few = np.asarray(jax.jit(jax.grad(lambda th: loss(th, 5)))(theta))
    assert np.all(np.isfinite(every)) and np.max(np.abs(every)) > 0
    assert np.linalg.norm(few - every) <= 1e-3 * np.linalg.norm(every), (few, every)


def test_controller_with_third_order_subsystem():
    # Exercises steps 1..3 of the design (X_3 = C_f(s_2)/C_h+(s_3), two DSC filters) on a plant the
    # controller knows nothing about. With these untuned gains the loop stays in the funnel and cuts
    # |e| by more than 10x in 0.5 s, but is not stable for long: it diverges near t ~ 0.85 s (README).
    res = simulate("test-third-order")
    assert res.status == "ok", res.status_detail
    assert res.x.shape[1:] == (1, 3)
    assert res.metrics["outputs"][0]["max_funnel_ratio"] < 1.0
    assert res.metrics["outputs"][0]["final_abs_e"] < 0.1 * abs(float(res.e[0, 0]))


def test_turning_point_estimate_is_not_trapped_by_the_rounding_noise_of_v():
    # In ex2's first burst v is ~6e6 times as sensitive to y as y is to its last bit, so at steps below
    # ~1e-10 s the probes of MemoryRefresh saw a jitter of v of ~6e-10 that does not shrink with the step.
    # Read as a turning point it rejected every step down to a few ulps of t, and this run (the convergence
    # study's closed-form reference with the default stall check) ended solver_failed at t = 1.532 s after
    # 13,403 steps (stop 34, this machine). With the overshoot counted only beyond twice the rounding noise
    # of v, it runs through. The noise is measured, not assumed: the assertion holds on any CPU.
    res = simulate("ex2", overrides=["solver=dopri8", "rtol=1e-10", "atol=1e-12"], t1=1.6)
    assert res.status == "ok", res.status_detail
    assert float(res.metrics["t_end"]) == 1.6


@pytest.mark.parametrize("example", ["ex1-feasible", "ex2"])
def test_default_controller_tracks_inside_funnel_over_20s(example):
    res = simulate(example)  # the example's default horizon, 20 s
    assert res.options.t1 == 20.0
    assert res.status == "ok", res.status_detail
    for out in res.metrics["outputs"]:
        assert out["max_funnel_ratio"] < 1.0
    assert np.all(np.isfinite(res.y))


def test_printed_example1_is_not_trackable():
    # max_steps bounded: past the fold the loop keeps e small by driving x_2 without bound and the
    # step size collapses, so an unbounded run only burns steps
    res = simulate("ex1", t1=3.0, overrides=["max_steps=100000"])
    # E6: the exact-tracking branch folds at t ~ 1.22 s; the loop cannot stay in the funnel past it
    assert res.status in ("funnel_violated", "non_finite", "max_steps"), res.status_detail
    assert 1.0 < res.status_time < 3.0


@pytest.mark.parametrize("controller", ["lf-ppc", "lf-dsc"])
def test_linear_feedback_baselines_run(controller):
    res = simulate("ex1-feasible", controller=controller, t1=0.5)
    assert res.status == "ok", res.status_detail
    assert np.all(np.isfinite(res.v))


def test_infeasible_start_is_a_status():
    res = simulate("ex1-feasible", overrides=["x0[1,1]=0.9"], t1=0.1)
    assert res.status == "infeasible_start"
    assert "mu0" in res.status_detail


def test_printed_c_hat_law_decays():
    # E4: both terms of (59) are <= 0 for c_hat > 0, so c_hat can only fall, down to the projection
    # floor. Checked on the law itself over random closed-loop states (integrating it is hopeless:
    # it reaches the floor within microseconds and the loop then needs millions of steps).
    from ctrljax.controller import c_hat_rate

    cfg = load_config("ex1-feasible", overrides=["c_hat_law=printed"])
    loop, params = make_loop(cfg), _params(cfg)
    y0 = loop.initial_state(params)
    rng = np.random.default_rng(0)
    for _ in range(20):
        c_hat = jnp.asarray(rng.uniform(0.02, 5.0, size=2))
        y = eqx_tree_at(y0, x_hat=y0.x_hat + jnp.asarray(rng.normal(0, 0.1, size=(2, 2))), c_hat=c_hat)
        terms = loop.control(jnp.asarray(0.3), y, params)
        rate = np.asarray(c_hat_rate(y, params, terms, loop.orders, loop.options)[0])
        assert np.all(rate < 0)
        # with a_c > 0 the rate is at least a_c c_hat in magnitude
        assert np.all(-rate >= np.asarray(params["a_c"] * c_hat) * (1 - 1e-12))
    at_floor = eqx_tree_at(y0, c_hat=params["c_hat_min"])
    terms = loop.control(jnp.asarray(0.3), at_floor, params)
    np.testing.assert_array_equal(np.asarray(c_hat_rate(at_floor, params, terms, loop.orders, loop.options)[0]), 0.0)


def eqx_tree_at(y, **fields):
    import equinox as eqx

    names = list(fields)
    return eqx.tree_at(lambda s: [getattr(s, n) for n in names], y, [fields[n] for n in names])


def test_variation_rate_matches_closed_form():
    # v = sin(w t) on [0, 4 pi / w]: over the last three quarters, [pi/w, 4 pi/w], it sweeps three
    # half-periods, each of total variation 2, in 3 pi / w seconds: TV/s = 2 w / pi. On a grid that
    # hits the extrema exactly the sum of |dv| is exact up to rounding.
    w = 3.0
    t = np.linspace(0.0, 4 * np.pi / w, 4001)
    v = np.stack([np.sin(w * t), 2 * np.sin(w * t)], axis=1)
    np.testing.assert_allclose(ctrljax.variation_rate(t, v), [2 * w / np.pi, 4 * w / np.pi], rtol=1e-9)
    v_bad = v.copy()
    v_bad[-5, 1] = np.nan
    out = ctrljax.variation_rate(t, v_bad)
    assert np.isfinite(out[0]) and np.isnan(out[1])


@pytest.mark.parametrize("solver", ["kvaerno5", "tsit5"])
def test_other_solvers_set_up_with_the_default_hysteresis(solver):
    """The closed form (3) wraps the solver in MemoryRefresh; diffrax must see through the wrapper
    (an implicit solver's root finder, an explicit one's stage loop). Tracing the solve is enough:
    the wrapper once made every implicit solver fail in diffeqsolve's setup (issue 15)."""
    from ctrljax.simulate import solve_closed_loop

    cfg = load_config("ex1-feasible", overrides=[f"solver={solver}"])
    loop = make_loop(cfg)
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    import diffrax

    for adjoint in (None, diffrax.ForwardMode(), diffrax.DirectAdjoint()):   # each sets the stage loop its own way
        out = jax.eval_shape(lambda p: solve_closed_loop(loop, p, jnp.linspace(0.0, 0.01, 3), adjoint=adjoint), params)
        assert out.ys.x.shape == (3, 2, 2)


def test_simulate_max_u_includes_the_control_kick_and_nothing_else_changes():
    """ex1's u peaks ~0.1 ms after t = 0, between any uniform grid's points (benchmarks/u_peak.py).
    simulate() also saves the options' peak_points (400 geometric points over [1e-7 s, min(1 s, t1)]):
    its max |u| equals the max on a 0.1 us grid of the same solve (saving interpolates, so the steps
    are the same) up to the sampling error of those points, 4 % of t apart, i.e. ~4 us at the peak of
    half-width ~100 us: a relative error ~ (2 / 100)^2 / 2 ~ 2e-4; the bound is 1e-3. Without them the
    grid sees under half of the peak. The trajectories on the save grid and the other metrics are those
    of peak_points = 0, to the bit."""
    fine = simulate("ex1-feasible", t1=2e-3, n_save=20001, peak_points=0)
    runs = {n: simulate("ex1-feasible", t1=2e-3, n_save=3, peak_points=n) for n in (0, 400)}
    u_fine = np.nanmax(np.abs(fine.u), axis=0)
    peak = {n: np.array([o["max_abs_u"] for o in r.metrics["outputs"]]) for n, r in runs.items()}
    np.testing.assert_allclose(peak[400], u_fine, rtol=1e-3)
    assert np.all(peak[0] < 0.5 * u_fine)
    assert runs[400].metrics["peak_points"] == 400
    for name, a in runs[400].arrays().items():
        np.testing.assert_array_equal(a, runs[0].arrays()[name], err_msg=name)
    for o400, o0 in zip(runs[400].metrics["outputs"], runs[0].metrics["outputs"]):
        for name in set(o0) - {"max_abs_u", "max_abs_v", "max_funnel_ratio", "output"}:
            np.testing.assert_array_equal(o400[name], o0[name], err_msg=name)
