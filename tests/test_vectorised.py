"""The vectorised controller and vector field (ctrljax.controller, ctrljax.closed_loop) equal the
per-subsystem, per-step formulation (tests/reference_controller.py) on every option.

Both evaluate the same expressions in float64; they differ only in the order of the sums
(cumulative RBF distances, einsum), so they agree to a few hundred ulps of each leaf's scale:
the tolerance is RTOL = 1e-12 relative to max(|leaf|, 1), where for the DSC filters dc_j/dt =
(alpha_{j-1} - c_j)/varpi_j (a difference that cancels at t = 0, where c_j(0) = alpha_{j-1}(0)) the
scale is that of its operands, max|c_j|/varpi_j, and for the plant under the closed form (3) it
is |du/dv| |v|: at y0 (u = 0, v = 252) the slope of H is D + rho |u - c v| = 1260, so the few hundred
ulps by which two compiled programs' v differ (measured: 8.9e-12 under jit against the eager v_mem)
move dx_2/dt by 1e-11."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctrljax
from ctrljax import NonstrictFeedbackPlant
from ctrljax.closed_loop import ClosedLoop

from .helpers import register_third_order_example
from .reference_controller import reference_vector_field

RTOL = 1e-12


def _random_states(loop, params, n, seed):
    """y0 and n states with every leaf perturbed (padding kept zero), inside the funnel."""
    y0 = loop.initial_state(params)
    mask = np.asarray(loop.step_mask())
    rng = np.random.default_rng(seed)
    out = [y0]
    for _ in range(n):
        def perturb(a, name):
            a = np.asarray(a)
            noise = rng.normal(0.0, 0.3, a.shape)
            if a.ndim >= 2 and a.shape[:2] == mask.shape and name != "cost":
                noise = noise * mask.reshape(mask.shape + (1,) * (a.ndim - 2))
            return jnp.asarray(a + noise)
        fields = {k: perturb(getattr(y0, k), k) for k in y0.__dataclass_fields__}
        # tracking errors of a few percent of the funnel width, both signs
        fields["x"] = fields["x"].at[:, 0].set(jnp.asarray(y0.x[:, 0]) + rng.uniform(-0.03, 0.03, mask.shape[0]))
        fields["c_hat"] = jnp.asarray(rng.uniform(0.005, 25.0, mask.shape[0]))  # below and above the projection bounds
        fields["hf_energy"] = jnp.asarray(rng.uniform(0.0, 1.0, mask.shape[0]))
        out.append(type(y0)(**fields))
    return out


def _hysteresis_scale(loop, t, y, params):
    """|du/dv| |v| of the closed form (3) at the memory point: u = H(v; v_mem, u_mem) has slope
    D + rho |u_mem - c v_mem| there, which multiplies the rounding of v into dx_n/dt = b u + f."""
    v = np.asarray(loop.control(t, y, params).v)
    slope = np.asarray(params["D"]) + np.asarray(params["rho"]) * np.abs(np.asarray(y.u) - np.asarray(params["c"]) * np.asarray(y.v_mem))
    return float(np.max(slope * np.abs(v)))


def _check(loop, params, seed=0, n=3):
    vf = jax.jit(lambda t, y: loop.vector_field(t, y, params))
    ref = jax.jit(lambda t, y: reference_vector_field(loop, t, y, params))
    for k, y in enumerate(_random_states(loop, params, n, seed)):
        t = jnp.asarray(0.1 * k)
        a, b = vf(t, y), ref(t, y)
        for name in b.__dataclass_fields__:
            x, r = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
            assert x.shape == r.shape, name
            scale = max(float(np.max(np.abs(r), initial=0.0)), 1.0)
            if name == "c_filter":
                scale = max(scale, float(np.max(np.abs(y.c_filter)) / np.min(np.asarray(params["varpi"]))))
            if name == "x" and loop.options.hysteresis == "closed-form":
                scale = max(scale, _hysteresis_scale(loop, t, y, params))
            err = float(np.max(np.abs(x - r), initial=0.0)) / scale
            assert err <= RTOL, f"{name} at state {k}: relative difference {err:.3e}"


def _loop(example, **options):
    cfg = ctrljax.load_config(example).with_overrides([], **options)
    return ctrljax.make_loop(cfg), {k: jnp.asarray(v) for k, v in cfg.params.items()}


@pytest.mark.parametrize("example", ["ex1-feasible", "ex2"])
@pytest.mark.parametrize("hysteresis", ["closed-form", "rate"])
@pytest.mark.parametrize("controller", ["paper", "lf-ppc", "lf-dsc"])
def test_vector_field_equals_per_step_formulation(example, hysteresis, controller):
    _check(*_loop(example, hysteresis=hysteresis, controller=controller))


@pytest.mark.parametrize("law, step1, last", list(itertools.product(
    ["fixed", "printed", "output-error", "swapping", "least-squares", "hf-energy", "funnel-balance", "funnel-floor"], ["consistent"],
    ["consistent"]))
    + [("fixed", "printed", "consistent"), ("fixed", "consistent", "printed"), ("hf-energy", "printed", "printed")])
def test_every_law_and_printed_reading(law, step1, last):
    _check(*_loop("ex1-feasible", c_hat_law=law, step1_term=step1, last_step=last, hysteresis="rate"), seed=1)


def test_third_order_and_mixed_orders():
    _check(*_loop(register_third_order_example(), hysteresis="rate"), seed=2)
    # subsystems of orders 2 and 3: padded steps, masks and the DSC chain of different lengths
    base, params = _loop("ex1-feasible", hysteresis="rate", c_hat_law="swapping")
    ex1 = base.plant

    def f(t, xs, z, p):
        f2 = ex1.f(t, (xs[0], xs[1][:2]), z, p)
        return [f2[0], jnp.concatenate([f2[1], 0.1 * jnp.sin(xs[1][:1])])]

    plant = NonstrictFeedbackPlant(orders=(2, 3), f=f, reference=ex1.reference, name="mixed")
    loop = ClosedLoop(plant=plant, options=base.options)
    pad = lambda a, v: jnp.concatenate([a, jnp.full(a.shape[:1] + (1,) + a.shape[2:], v)], axis=1)
    for k in ("gamma", "m", "delta", "r", "varpi", "x0", "x_hat0"):
        params[k] = pad(params[k], 0.0 if k in ("x0", "x_hat0") else params[k][0, -1])
    params["l"] = jnp.asarray([[25.0, 25.0, 0.0], [6.0, 11.0, 6.0]])
    params["W0"] = pad(params["W0"], 0.1)
    _check(loop, params, seed=3)
