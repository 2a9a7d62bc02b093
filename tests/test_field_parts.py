"""Parts of the vector field added for its op count (issue 12, stop 40): ``padding.select`` equals
``jnp.where``, and the plant hooks (``NonstrictFeedbackPlant.constants`` / ``.shared``) change where
a value is computed, not the value, its derivative included."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctrljax
from ctrljax.padding import select


@pytest.mark.parametrize("case", range(7))
def test_select_equals_jnp_where(case):
    x = jnp.arange(6.0).reshape(2, 3) - 2.5
    cond, a, b = [
        (x > 0, x, 0.0),                              # traced mask, a number
        (x > 0, 1.0, -1.0),                           # two numbers
        (np.array([True, False, True]), x, 2.0),      # numpy mask, broadcast along rows
        (np.ones((2, 3), bool), x, 0.0),              # all True: resolved at trace time
        (np.zeros(3, bool), x, 5.0),                  # all False: resolved at trace time
        (x[:, :1] > 0, x[:, :1], x),                  # both operands broadcast
        (x > 0, x > 1, x < -1),                       # boolean operands (the c_hat projection)
    ][case]
    got, want = select(cond, a, b), jnp.where(cond, a, b)
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    # the same under jit, where the numpy masks are constants of the traced program
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda: select(cond, a, b))()), np.asarray(want))


def _ex2():
    cfg = ctrljax.load_config("ex2")
    loop = ctrljax.make_loop(cfg)
    return loop, {k: jnp.asarray(v) for k, v in cfg.params.items()}


def test_plant_hooks_move_work_not_values():
    """Example 2 with its hooks (constants once per run, shared signals once per evaluation) and the
    same plant without them: the same dx/dt, dz/dt at random states (the same expressions, so equal
    to the last bit up to XLA's fusion: 1e-14 of each entry's scale)."""
    loop, raw = _ex2()
    bare = dataclasses.replace(loop, plant=dataclasses.replace(loop.plant, constants=None, shared=None))
    params = loop.prepare(raw)
    assert "_ce150_inertia" in params and "_ce150_inertia" not in bare.prepare(raw)
    rng = np.random.default_rng(0)
    y0 = loop.initial_state(params)
    for k in range(4):
        x = y0.x + jnp.asarray(rng.normal(0.0, 0.3, y0.x.shape))
        z = jnp.asarray(rng.normal(0.0, 1e-3, (2,)))
        u = jnp.asarray(rng.normal(0.0, 2.0, (2,)))
        t = jnp.asarray(0.37 * k)
        hooked = jax.jit(lambda x, z, u: loop.plant.dynamics(t, x, u, z, params))(x, z, u)
        plain = jax.jit(lambda x, z, u: bare.plant.dynamics(t, x, u, z, raw))(x, z, u)
        for h, p in zip(hooked, plain):
            np.testing.assert_allclose(np.asarray(h), np.asarray(p), rtol=1e-14, atol=1e-14 * float(jnp.max(jnp.abs(p))))


def test_plant_constants_carry_the_derivative_along_the_geometry():
    """solve_sensitivity recomputes the plant constants from the perturbed parameters
    (``ClosedLoop.with_plant_constants``): its field's derivative along L1 (which enters only through
    I and m g l_c) equals that of the field without the hook, which computes them in place; holding
    the prepared constants instead would miss it (checked: the held derivative differs)."""
    loop, raw = _ex2()
    bare = dataclasses.replace(loop, plant=dataclasses.replace(loop.plant, constants=None))
    prepared = loop.prepare(raw)
    y0 = loop.initial_state(prepared)
    z0 = loop.field_args(prepared, y0).fallback
    t = jnp.asarray(0.5)

    def field(L1, lp, recompute):
        p = {**prepared, "L1": L1}
        p = lp.with_plant_constants(p) if recompute else p
        return lp.flat_vector_field(t, z0, lp.field_args(p, y0))

    bare_prepared = {k: v for k, v in prepared.items() if not k.startswith("_ce150")}

    def field_bare(L1):
        return bare.flat_vector_field(t, z0, bare.field_args({**bare_prepared, "L1": L1}, y0))

    L1 = raw["L1"]
    _, d_hook = jax.jvp(lambda a: field(a, loop, True), (L1,), (jnp.ones_like(L1),))
    _, d_bare = jax.jvp(field_bare, (L1,), (jnp.ones_like(L1),))
    _, d_held = jax.jvp(lambda a: field(a, loop, False), (L1,), (jnp.ones_like(L1),))
    scale = float(jnp.max(jnp.abs(d_bare)))
    assert scale > 0
    np.testing.assert_allclose(np.asarray(d_hook), np.asarray(d_bare), rtol=1e-12, atol=1e-12 * scale)
    assert float(jnp.max(jnp.abs(d_held - d_bare))) > 1e-3 * scale
