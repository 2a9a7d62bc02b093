"""ctrljax.solve_sensitivity: the forward sensitivity ODE, solved with the state under one error control."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctrljax
from ctrljax.simulate import make_loop, solve_closed_loop

#: LF-PPC's start on the rate form: u reaches -7,759 at 0.16 ms (ex1-feasible), where forward-mode AD
#: of the solve is wrong (benchmarks/tangent_error.py). The solve to 1 ms takes the same steps as the
#: 1 s solve of the benchmark up to there (save points do not clip diffrax's steps).
TS = jnp.asarray([0.0, 1.5625e-4, 6.25e-4, 1e-3])


def _rel(a, b):
    a, b = np.ravel(np.asarray(a)), np.ravel(np.asarray(b))
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def lf_ppc():
    cfg = ctrljax.load_config("ex1-feasible").with_overrides(["hysteresis=rate", "controller=lf-ppc"], t1=float(TS[-1]))
    return make_loop(cfg), {k: jnp.asarray(v) for k, v in cfg.params.items()}


def test_sensitivity_matches_central_differences_where_the_tangent_outruns_the_solution(lf_ppc):
    """Along a common scale of gamma, u's sensitivity from solve_sensitivity agrees with central
    differences of solve_closed_loop to within 10x the differences' own error (estimated from two
    steps, h and h/10, in this test); the state it integrates is solve_closed_loop's to 1e3 rtol (two
    solves of one ODE at rtol with different step sequences)."""
    loop, p0 = lf_ppc
    sen = ctrljax.solve_sensitivity(loop, p0, {"gamma": p0["gamma"]}, TS)
    assert bool(sen.successful)
    raw = solve_closed_loop(loop, p0, TS)
    for name in ("x", "x_hat", "u"):
        assert _rel(getattr(sen.ys, name), getattr(raw.ys, name)) < 1e3 * loop.options.rtol, name
    u = jax.jit(lambda th: solve_closed_loop(loop, dict(p0, gamma=p0["gamma"] * th), TS).ys.u)
    fd = {h: (u(1.0 + h) - u(1.0 - h)) / (2 * h) for h in (1e-4, 1e-5)}
    fd_error = _rel(fd[1e-5], fd[1e-4])
    assert fd_error < 1e-2                       # the differences resolve a derivative at this scale
    assert _rel(sen.dys.u, fd[1e-4]) < 10 * fd_error
    assert np.all(np.asarray(sen.dys.u[0]) == 0.0)  # u(0) = 0 whatever gamma


def test_sensitivity_is_linear_in_the_direction_and_zero_along_zero(lf_ppc):
    """Two directions and their sum (vmapped over directions): the tangent of the sum is the sum of
    the tangents to the joint solve's tolerance (each solve takes its own steps), and a zero direction
    gives a zero tangent exactly."""
    loop, p0 = lf_ppc
    dirs = {"gamma": jnp.stack([p0["gamma"], jnp.zeros_like(p0["gamma"]), p0["gamma"], jnp.zeros_like(p0["gamma"])]),
            "l": jnp.stack([jnp.zeros_like(p0["l"]), p0["l"], p0["l"], jnp.zeros_like(p0["l"])])}
    sen = jax.vmap(lambda d: ctrljax.solve_sensitivity(loop, p0, d, TS))(dirs)
    assert np.all(np.asarray(sen.successful))
    for name in ("x", "x_hat", "u"):
        a, b, ab, zero = (getattr(sen.dys, name)[i] for i in range(4))
        assert _rel(a + b, ab) < 1e3 * loop.options.rtol, name
        assert np.all(np.asarray(zero) == 0.0), name


def test_sensitivity_errors_name_the_fix(lf_ppc):
    loop, p0 = lf_ppc
    with pytest.raises(ValueError, match="not parameters of the loop"):
        ctrljax.solve_sensitivity(loop, p0, {"gama": p0["gamma"]}, TS)
    with pytest.raises(ValueError, match=r"dparams\['gamma'\] has shape"):
        ctrljax.solve_sensitivity(loop, p0, {"gamma": jnp.ones(3)}, TS)
    closed = make_loop(ctrljax.load_config("ex1-feasible").with_overrides([], t1=1e-3))
    with pytest.raises(ValueError, match="hysteresis=rate"):
        ctrljax.solve_sensitivity(closed, p0, {"gamma": p0["gamma"]}, TS)
