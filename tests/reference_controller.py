"""Test oracle: the per-subsystem, per-step formulation of the controller and closed-loop vector
field (Python loops over m and j, as ctrljax computed them before the vectorised
``ctrljax.controller.control_law``). tests/test_vectorised.py checks the library against it.

The equations, with their numbers from the paper, are those of ``ctrljax/controller.py``'s docstring
((22)-(58), the printed readings E1 and E2, LF-PPC and LF-DSC); this module evaluates them one
subsystem and one step at a time.

The c_hat laws are ctrljax's own ``c_hat_rate`` (not vectorised; tests/test_c_hat_laws.py).
v always divides by max(c_hat, c_hat_min).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ctrljax.basis import rbf_basis
# the library's result type, and its c_hat laws (not vectorised, checked by tests/test_c_hat_laws.py)
from ctrljax.controller import ENERGY_LAWS, ControlTerms, c_hat_floor_rate, c_hat_rate
from ctrljax.funnel import error_transform, performance_mu
from ctrljax.gain import gain_C_f, gain_C_h_plus
from ctrljax.hysteresis import backlash_from_memory, backlash_rate

__all__ = ["control_law", "reference_vector_field"]


def _subsystem(t, m, n, y, params, options, yd, yd_dot, e0_sign):
    """Steps 1..n of the design for subsystem m of order n."""
    kind = options.gain_kind
    o, m_bar, tau = params["o"], params["m_bar"], params["tau"]
    Cf = lambda s: gain_C_f(s, o, m_bar, kind, params["joint_width"])
    Ch = lambda s: gain_C_h_plus(s, o, m_bar, kind, params["joint_width"])
    S = lambda Z: rbf_basis(Z, params["rbf_centres"], params["rbf_width"])
    gamma, mg, delta, r = (params[k][m] for k in ("gamma", "m", "delta", "r"))
    l, varpi = params["l"][m], params["varpi"][m]
    x_hat, W = y.x_hat[m], y.W[m]
    y_m = y.x[m, 0]
    e = y_m - yd[m]
    x_tilde_1 = y_m - x_hat[0]

    if options.ppc:
        tr = error_transform(e, t, e0_sign[m], params["mu0"], params["mu_inf"], params["a"], params["k"])
        s1, g, phi, F_phi_dot, F = tr.s1, tr.g, tr.phi, tr.F * tr.phi_dot, tr.F
    else:
        s1, g, phi, F_phi_dot, F = e, jnp.ones_like(e), jnp.ones_like(e), jnp.zeros_like(e), jnp.zeros_like(e)

    # step 1, (29)-(30)
    S1 = S(x_hat[:1])
    step1_den = g if options.step1_term == "consistent" else g**2  # E1
    alpha_prev = (
        -gamma[0] * (Cf(s1) * phi + g * s1 / mg[0])
        + F_phi_dot
        - (2.0 + tau / 2.0) * Cf(s1) / step1_den
        - W[0] @ S1
        + yd_dot[m]
    )
    s_list, alpha_list, cdot_list = [s1], [alpha_prev], [jnp.zeros_like(e)]
    W_dot = [delta[0] * Cf(s1) * S1 / g - r[0] * W[0]]
    s_prev = s1
    bracket = None
    for j in range(2, n + 1):  # paper's 1-based step index
        c_j = y.c_filter[m, j - 1]
        c_dot = (alpha_prev - c_j) / varpi[j - 1]             # (32),(42),(52)
        s_j = x_hat[j - 1] - c_j
        S_j = S(x_hat[:j])
        X_j = Cf(s_prev) / (g * Ch(s_j)) if j == 2 else Cf(s_prev) / Ch(s_j)
        nn_j = W[j - 1] @ S_j
        if j < n:  # (39),(49)
            alpha_j = (
                -gamma[j - 1] * (Cf(s_j) + s_j / mg[j - 1])
                - (1.0 + tau / 2.0) * Cf(s_j)
                + c_dot
                - l[j - 1] * x_tilde_1
                - nn_j
                - X_j
            )
            alpha_list.append(alpha_j)
            alpha_prev = alpha_j
        else:  # (57)
            stab = -gamma[j - 1] * (Cf(s_j) + s_j / mg[j - 1])
            rest = -0.5 * Cf(s_j) - l[j - 1] * x_tilde_1 + c_dot - nn_j - X_j
            bracket = stab + rest if options.last_step == "consistent" else stab - rest  # E2
        s_list.append(s_j)
        cdot_list.append(c_dot)
        W_dot.append(delta[j - 1] * Cf(s_j) * S_j - r[j - 1] * W[j - 1])  # (40),(50),(58)
        s_prev = s_j
    return e, F, s_list, alpha_list, cdot_list, W_dot, bracket


def _pad(values, n_max, tail=()):
    stacked = jnp.stack(values)
    pad = [(0, n_max - stacked.shape[0])] + [(0, 0)] * len(tail)
    return jnp.pad(stacked, pad)


def control_law(t, y, params, orders, options, yd, yd_dot, e0_sign) -> ControlTerms:
    """All controller signals at (t, y); pure, so it can be linearised for dv/dt."""
    n_max = max(orders)
    p = y.W.shape[-1]
    out = {k: [] for k in ("e", "F", "s", "alpha", "cdot", "W_dot", "bracket")}
    for m, n in enumerate(orders):
        e, F, s_list, a_list, cdot_list, W_dot, bracket = _subsystem(
            t, m, n, y, params, options, yd, yd_dot, e0_sign
        )
        out["e"].append(e)
        out["F"].append(F)
        out["s"].append(_pad(s_list, n_max))
        out["alpha"].append(_pad(a_list, n_max))
        out["cdot"].append(_pad(cdot_list, n_max))
        out["W_dot"].append(_pad(W_dot, n_max, (p,)))
        out["bracket"].append(bracket)
    bracket = jnp.stack(out["bracket"])
    c_eff = jnp.maximum(y.c_hat, params["c_hat_min"])
    return ControlTerms(
        v=bracket / c_eff,
        e=jnp.stack(out["e"]),
        F=jnp.stack(out["F"]),
        s=jnp.stack(out["s"]),
        alpha=jnp.stack(out["alpha"]),
        c_filter_dot=jnp.stack(out["cdot"]),
        W_dot=jnp.stack(out["W_dot"]),
        bracket=bracket,
    )


def observer_nn_terms(y, params, orders):
    """W_{m,j}^T S(X_hat) of the observer (7), X_hat = all observer states stacked."""
    X_hat = jnp.concatenate([y.x_hat[m, :n] for m, n in enumerate(orders)])
    S = rbf_basis(X_hat, params["rbf_centres"], params["rbf_width"])
    return [y.W[m, :n] @ S for m, n in enumerate(orders)]


def _observer_rhs(x_hat, y, c_hat_v, nn_terms, l):
    x_tilde_1 = y - x_hat[0]
    shifted = jnp.concatenate([x_hat[1:], jnp.zeros((1,))])
    last = jnp.zeros_like(x_hat).at[-1].set(c_hat_v)
    return shifted + l * x_tilde_1 + nn_terms + last


def _plant_rates(plant, t, xs, u, z, params):
    """(dx_m/dt for each subsystem m, dz/dt) of the plant (1), one subsystem at a time."""
    f = plant.f(t, xs, z, params)
    d = plant.d(t, params) if plant.d is not None else [jnp.zeros_like(x) for x in xs]
    b = plant.b(t, xs, z, params) if plant.b is not None else jnp.ones((len(xs),))
    dz = plant.internal(t, xs, z, params) if plant.internal is not None else jnp.zeros((plant.num_internal,))
    dxs = []
    for m, x in enumerate(xs):
        chain = jnp.concatenate([x[1:], jnp.zeros((1,))]).at[-1].set(b[m] * u[m])
        dxs.append(chain + f[m] + d[m])
    return dxs, dz


def reference_vector_field(loop, t, y, params):
    """The closed-loop vector field of ``loop`` (a ctrljax ClosedLoop) computed subsystem by subsystem."""
    orders, options = loop.orders, loop.options
    n_max = max(orders)
    pad = lambda parts: jnp.stack([jnp.pad(p, (0, n_max - p.shape[0])) for p in parts])
    yd, yd_dot = loop.reference(t, params)
    sign = loop.initial_error_sign(params)
    control = lambda tt, yy: control_law(tt, yy, params, orders, options, *loop.reference(tt, params), sign)

    def rates(yy, terms):
        xs = tuple(yy.x[m, :n] for m, n in enumerate(orders))
        dxs, dz = _plant_rates(loop.plant, t, xs, yy.u, yy.z, params)
        nn = observer_nn_terms(yy, params, orders)
        c_eff = jnp.maximum(yy.c_hat, params["c_hat_min"])
        dx_hat = pad([_observer_rhs(yy.x_hat[m, :n], yy.x[m, 0], c_eff[m] * terms.v[m], nn[m], params["l"][m, :n])
                      for m, n in enumerate(orders)])
        mu, _ = performance_mu(t, params["mu0"], params["mu_inf"], params["a"])
        dc_hat, dd_hat, dP = c_hat_rate(yy, params, terms, orders, options, funnel_use=terms.e / mu)
        if options.c_hat_law in ENERGY_LAWS:
            v_hf2 = (terms.v - yy.v_lp) ** 2
            dv_lp = params["omega_c"] * (terms.v - yy.v_lp)
            d_energy = params["omega_c"] * (v_hf2 / (1.0 + v_hf2) - yy.hf_energy)
        else:
            dv_lp, d_energy = jnp.zeros_like(yy.v_lp), jnp.zeros_like(yy.hf_energy)
        swap = options.c_hat_law in ("swapping", "least-squares")
        dxi = pad([_observer_rhs(yy.xi[m, :n], 0.0, terms.v[m], 0.0, params["l"][m, :n]) * swap for m, n in enumerate(orders)])
        dzeta = pad([_observer_rhs(yy.zeta[m, :n], 0.0, c_eff[m] * terms.v[m], 0.0, params["l"][m, :n]) * swap
                     for m, n in enumerate(orders)])
        e = terms.e
        dcost = jnp.stack([e**2, jnp.abs(e), (e / mu) ** 2, terms.v**2], axis=1)
        return type(yy)(x=pad(dxs), z=dz, x_hat=dx_hat, W=terms.W_dot, c_filter=terms.c_filter_dot, c_hat=dc_hat,
                        xi=dxi, zeta=dzeta, d_hat=dd_hat, v_lp=dv_lp, hf_energy=d_energy,
                        c_hat_floor=c_hat_floor_rate(yy, params, options), c_hat_P=dP,
                        u=jnp.zeros_like(yy.u), v_mem=jnp.zeros_like(yy.v_mem), cost=dcost)

    if options.hysteresis == "rate":
        terms, tangent = jax.linearize(control, t, y)
        dy = rates(y, terms)
        v_dot = tangent(jnp.ones_like(t), dy).v
        dy = eqx.tree_at(lambda s: s.u, dy, backlash_rate(terms.v, v_dot, y.u, params["rho"], params["c"], params["D"]))
    else:
        terms = control(t, y)
        u = backlash_from_memory(terms.v, y.v_mem, y.u, params["rho"], params["c"], params["D"])
        dy = rates(eqx.tree_at(lambda s: s.u, y, u), terms)
    frozen = loop.infeasible_start(params)
    return jax.tree_util.tree_map(lambda a: jnp.where(frozen, 0.0, a), dy)
