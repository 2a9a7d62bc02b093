"""UnrolledERK: the wrapped explicit method with its stages unrolled (ctrljax/solvers.py)."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import ctrljax
from ctrljax.params import ParameterError
from ctrljax.solvers import UnrolledERK

EXPLICIT = (diffrax.Tsit5, diffrax.Dopri5, diffrax.Dopri8, diffrax.Bosh3)
A = np.array([[-1.0, 2.0], [-3.0, -0.5]])
Y0 = np.array([1.0, 0.0])
EPS = np.finfo(float).eps


def _linear(t, y, args):
    return jnp.asarray(A) @ y


def _step(solver, term, t0, t1, y0, args):
    state = solver.init(term, t0, t1, y0, args)
    return solver.step(term, t0, t1, y0, args, state, False)


@pytest.mark.parametrize("method", EXPLICIT, ids=lambda m: m.__name__)
def test_one_step_is_the_wrapped_methods_step_to_rounding(method):
    """y1, the error estimate and the dense output of one step equal diffrax's: the same tableau,
    the stage sums taken in another order. Bound: a few ulps of the sum of |terms| entering y1,
    |y0| + sum_j |b_j k_j| <= |y0| + stages * max|k| (k = dt f), and the same for the error estimate."""
    term, y0 = diffrax.ODETerm(_linear), jnp.asarray(Y0)
    ref, new = method(), UnrolledERK(method())
    y1_r, err_r, dense_r, _, _ = _step(ref, term, 0.0, 0.1, y0, None)
    y1_n, err_n, dense_n, _, _ = _step(new, term, 0.0, 0.1, y0, None)
    k_scale = float(np.max(np.abs(dense_r["k"])))
    stages = method.tableau.num_stages
    np.testing.assert_allclose(dense_n["k"], dense_r["k"], rtol=0, atol=16 * stages * EPS * (1 + k_scale))
    np.testing.assert_allclose(y1_n, y1_r, rtol=0, atol=16 * EPS * (np.max(np.abs(Y0)) + stages * k_scale))
    np.testing.assert_allclose(err_n, err_r, rtol=0, atol=16 * stages * EPS * k_scale)
    for t in (0.013, 0.05, 0.091):
        i_r = ref.interpolation_cls(t0=0.0, t1=0.1, **dense_r).evaluate(t)
        i_n = new.interpolation_cls(t0=0.0, t1=0.1, **dense_n).evaluate(t)
        np.testing.assert_allclose(i_n, i_r, rtol=0, atol=64 * stages * EPS * (1 + k_scale))


@pytest.mark.parametrize("method", EXPLICIT, ids=lambda m: m.__name__)
def test_adaptive_solve_matches_the_closed_form_and_the_wrapped_solver(method):
    """y' = A y has y(t) = expm(A t) y0. The error estimate is a sum that cancels to ~1e-4 of its
    terms, so its rounding (another summation order) moves the step sizes a little and the step
    sequences part; both runs are then the same method at the same tolerance, and each is as close
    to the closed form as the other (within 2x, or within rtol of the solution's scale)."""
    ts = np.linspace(0.0, 5.0, 11)
    exact = np.stack([scipy.linalg.expm(A * t) @ Y0 for t in ts])
    rtol, atol = 1e-8, 1e-10
    runs = {}
    for name, solver in (("loop", method()), ("unrolled", UnrolledERK(method()))):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(_linear), solver, 0.0, 5.0, 1e-3, jnp.asarray(Y0),
                                  saveat=diffrax.SaveAt(ts=jnp.asarray(ts)), max_steps=100_000,
                                  stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol))
        runs[name] = (np.max(np.abs(np.asarray(sol.ys) - exact)), int(sol.stats["num_steps"]))
    (err_loop, n_loop), (err_unr, n_unr) = runs["loop"], runs["unrolled"]
    assert abs(n_unr - n_loop) <= max(1, 0.05 * n_loop)
    assert err_unr <= 2 * max(err_loop, rtol * np.max(np.abs(exact)))


def test_vmap_equals_one_by_one():
    """Under vmap the first-same-as-last ``lax.cond`` becomes a select; each lane is its own solve."""
    solver = UnrolledERK(diffrax.Dopri8())

    def solve(y0):
        return diffrax.diffeqsolve(diffrax.ODETerm(_linear), solver, 0.0, 2.0, 1e-3, y0,
                                   saveat=diffrax.SaveAt(t1=True),
                                   stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-11)).ys[-1]

    y0s = jnp.asarray([[1.0, 0.0], [0.0, 2.0], [-1.0, 0.5]])
    batched = jax.jit(jax.vmap(solve))(y0s)
    one = jax.jit(solve)
    for i in range(3):
        np.testing.assert_array_equal(batched[i], one(y0s[i]))


def test_gradient_through_the_unrolled_steps_matches_the_closed_form():
    """d/dy0 of y(T) = expm(A T) y0 is expm(A T): reverse mode through the unrolled steps."""
    solver = UnrolledERK(diffrax.Tsit5())

    def yT(y0):
        return diffrax.diffeqsolve(diffrax.ODETerm(_linear), solver, 0.0, 1.0, 1e-3, y0,
                                   saveat=diffrax.SaveAt(t1=True),
                                   stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12)).ys[-1]

    jac = jax.jacrev(yT)(jnp.asarray(Y0))
    np.testing.assert_allclose(jac, scipy.linalg.expm(A), rtol=0, atol=1e-8)


def test_implicit_solver_refused():
    with pytest.raises(ValueError, match="explicit Runge-Kutta"):
        UnrolledERK(diffrax.Kvaerno5())
    with pytest.raises(ParameterError, match="stages='unrolled' with solver='kvaerno5'"):
        ctrljax.Options(solver="kvaerno5", stages="unrolled")
    with pytest.raises(ParameterError, match="stages"):
        ctrljax.Options(stages="unroled")


def test_closed_loop_unrolled_agrees_with_the_stage_loop():
    """The default closed loop (ex2, closed form with MemoryRefresh, Dopri8 at its rtol) over 0.2 s:
    both end ok, and each is as far from a tight reference (rtol 1e-12) as the other within a factor
    that rounding-level differences in a stiff loop allow (the step sequences part at rounding)."""
    kw = dict(t1=0.2, overrides=["n_save=21"])
    ref = ctrljax.simulate("ex2", rtol=1e-12, atol=1e-14, **kw)
    loop = ctrljax.simulate("ex2", **kw)
    unrolled = ctrljax.simulate("ex2", stages="unrolled", **kw)
    assert loop.status == unrolled.status == "ok"
    assert abs(unrolled.metrics["num_steps"] - loop.metrics["num_steps"]) <= 0.1 * loop.metrics["num_steps"]
    rtol = loop.options.rtol
    for name in ("y", "x_hat"):
        scale = np.max(np.abs(getattr(ref, name)))
        err_loop = np.max(np.abs(getattr(loop, name) - getattr(ref, name)))
        err_unr = np.max(np.abs(getattr(unrolled, name) - getattr(ref, name)))
        assert err_unr <= 10 * max(err_loop, rtol * scale), (name, err_unr, err_loop)
