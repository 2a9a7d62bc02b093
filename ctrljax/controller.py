"""Observer-based adaptive NN dynamic-surface controller, eqs. (22)-(59).

Consistent reading (README "Deviations from the printed paper", NOTES section 7), per subsystem m (index dropped),
e = y - y_d, x_hat_bar_j = [x_hat_1..x_hat_j], x_tilde_1 = y - x_hat_1:

  s_1 = F/(1-F) (22);   s_j = x_hat_j - c_j (j >= 2);   varpi_j dc_j/dt + c_j = alpha_{j-1}  (32),(42),(52)
  alpha_1 = -gamma_1 (C_f(s_1) phi + g s_1/m_1) + F dphi/dt - (2 + tau/2) C_f(s_1)/g
            - W_1^T S(x_hat_bar_1) + dy_d/dt                                                  (29)
  dW_1/dt = delta_1 C_f(s_1) S(x_hat_bar_1)/g - r_1 W_1                                        (30)
  alpha_j = -gamma_j (C_f(s_j) + s_j/m_j) - (1 + tau/2) C_f(s_j) + dc_j/dt - l_j x_tilde_1
            - W_j^T S(x_hat_bar_j) - X_j                                                     (39),(49)
  dW_j/dt = delta_j C_f(s_j) S(x_hat_bar_j) - r_j W_j                                          (40),(50)
  X_2 = C_f(s_1)/(g C_h+(s_2)),  X_j = C_f(s_{j-1})/C_h+(s_j) (j >= 3)
  v = (1/c_hat)[-gamma_n (C_f(s_n) + s_n/m_n) - C_f(s_n)/2 - l_n x_tilde_1 + dc_n/dt
                - W_n^T S(x_hat_m) - X_n]                                                   (57)
  dW_n/dt = delta_n C_f(s_n) S(x_hat_m) - r_n W_n                                              (58)

Printed readings kept selectable: ``step1_term="printed"`` uses C_f(s_1)/((1-F)^4 phi^2) in (29)
(E1); ``last_step="printed"`` flips the signs of every term but the gamma term in (57) (E2).
LF-PPC: C(i) = i. LF-DSC: C(i) = i and no PPC (s_1 = e, phi = g = 1, no F dphi/dt term).

c_hat laws (E4):
  printed (59):  dc_hat/dt = -eps q c_hat ||P||^2 v^2 - a_c c_hat, projected to c_hat >= c_hat_min
  output-error:  dc_hat/dt = Proj_[c_hat_min, c_hat_max]( gamma_c x_tilde_1 v - sigma_c (c_hat - c_hat0) )
  swapping:      dc_hat/dt = Proj_[c_hat_min, c_hat_max]( gamma_c (z - c_hat phi) phi/(1 + phi^2) - sigma_c (c_hat - c_hat0) ),
                 z = l_n (x_tilde_1 + zeta_1), phi = l_n xi_1, with the filters dxi/dt = A xi + e_n v and
                 dzeta/dt = A zeta + e_n c_hat v (A of (7)), zeta_1(0) = -x_tilde_1(0): the normalised-gradient
                 law of the swapping lemma (Ioannou & Sun, Robust Adaptive Control, ch. 4) on the regression
                 z = c phi + G0[h + approximation errors], G0 = l_n/det(sI - A) of unit DC gain.
  least-squares: the same regression with an offset, z = c phi + d: theta = (c_hat, d_hat),
                 dtheta/dt = P (z - theta.r) r/m^2, dP/dt = -P r r^T P/m^2, r = (phi, 1), m^2 = 1 + |r|^2,
                 P(0) = diag(gamma_c, gamma_d), c_hat projected.  Derivation and measurements: docs/c_hat.md.
  hf-energy:     dc_hat/dt = Proj_[.., c_hat_max]( gamma_c c_hat max(E - kappa_c, 0) ), with
                 dv_lp/dt = omega_c (v - v_lp), dE/dt = omega_c (q - E), q = v_hf^2/(1 + v_hf^2), v_hf = v - v_lp:
                 c_hat grows (at most at the relative rate gamma_c) while the normalised energy E in [0, 1) of v
                 above omega_c exceeds kappa_c, i.e. while the last step's loop gain c/c_hat makes the loop
                 chatter; a dead zone as in lambda-tracking. It identifies nothing (docs/c_hat.md: c is not
                 identifiable from x_tilde_1 in this observer structure).
  funnel-balance: the hf-energy term plus, while v is smooth, a two-sided term on the funnel use F = e/mu(t):
                 dc_hat/dt = Proj_[c_hat_min, c_hat_max]( c_hat [ gamma_c max(E - kappa_c, 0)
                             + gamma_e max(1 - E/kappa_c, 0) (eps_e^2 - F^2)/(eps_e^2 + F^2) ] ):
                 c_hat (the inverse of the last step's gain) rises while the error uses less than eps_e of
                 the funnel and falls while it uses more, at most at the relative rate gamma_e, and the
                 term is gated off while v chatters; in equilibrium |F| sits around eps_e. Same filters
                 as hf-energy (docs/c_hat.md section 3).
  funnel-floor:  funnel-balance with a floor that remembers where the loop chattered: dc_f/dt =
                 gamma_f max(E - kappa_c, 0) max(c_hat - c_f, 0), c_f(0) = 0, and c_hat projected to
                 [max(c_hat_min, c_f), c_hat_max]. While v chatters c_f follows c_hat up; with s the
                 integral of gamma_c max(E - kappa_c, 0) (c_hat grows as e^s) and k = gamma_f/gamma_c,
                 c_f/c_hat -> k/(k + 1), so it ends near the c_hat that stopped the chatter;
                 the funnel term cannot lower c_hat below it afterwards, which stops the hunting of the
                 chattering onset that funnel-balance does (README "Convergence", benchmarks/burst.py).
  fixed:         dc_hat/dt = 0
v always divides by max(c_hat, c_hat_min).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .funnel import error_transform, performance_mu
from .gain import gain_C_f_h
from .observer import lyapunov_P
from .padding import select, step_masks

__all__ = ["ControlTerms", "control_law", "c_hat_rate", "c_hat_floor_rate", "observer_nn_terms", "step_masks",
           "ENERGY_LAWS"]

#: the c_hat laws that read v's high-frequency energy (the filters v_lp and hf_energy)
ENERGY_LAWS = ("hf-energy", "funnel-balance", "funnel-floor")


class ControlTerms(NamedTuple):
    v: jax.Array             # (N,) control signals (hysteresis inputs)
    e: jax.Array             # (N,) tracking errors
    F: jax.Array             # (N,) e/phi (0 for LF-DSC)
    s: jax.Array             # (N, n_max) surfaces s_1..s_n
    alpha: jax.Array         # (N, n_max) virtual controls alpha_1..alpha_{n-1} (column j-1)
    c_filter_dot: jax.Array  # (N, n_max) dc_j/dt in column j-1 (j >= 2)
    W_dot: jax.Array         # (N, n_max, p) NN adaptive laws (30),(40),(50),(58)
    bracket: jax.Array       # (N,) the bracket of (57), v = bracket / c_hat
    mu: jax.Array = None     # mu(t) of the performance function (15), also for LF-DSC (its cost ISE_normalised reads e/mu)
    rbf_sq: jax.Array = None  # (N, n_max, p) (x_hat_{m,j} - c_q)^2, 0 on the padding; the observer's NN term reads it too
    c_eff: jax.Array = None  # (N,) max(c_hat, c_hat_min), the slope estimate v divides by (57) and the observer (7) multiplies


def _squared_distances(x, exists, centres):
    """(x_{m,j} - c_q)^2 for every existing step and scalar centre, 0 on the padding, (N, n_max, p)."""
    return select(exists[..., None], (x[..., None] - centres) ** 2, 0.0)


def _cumulative_rbf(sq, width):
    """S(x_bar_j) for every (m, j) at once, (N, n_max, p), from the squared distances ``sq``
    (``_squared_distances``): x_bar_j = (x_1..x_j) of subsystem m and scalar centres, so
    ||x_bar_j - c_q (1..1)||^2 is a running sum over j (Section 2.2)."""
    return jnp.exp(-jnp.cumsum(sq, axis=1) / width**2)


def control_law(t, y, params, orders, options, yd, yd_dot, e0_sign) -> ControlTerms:
    """All controller signals at (t, y), every subsystem and step at once on (N, n_max) arrays;
    pure, so it can be linearised for dv/dt.

    Only the DSC chain is sequential: with B_j all of alpha_j but its filter term,
    alpha_j = B_j + dc_j/dt and dc_j/dt = (alpha_{j-1} - c_j)/varpi_j ((32),(42),(52)), a linear
    recurrence of n_max - 1 vector updates. Padded steps (j >= n_m) carry zeros."""
    n_max = y.x_hat.shape[1]
    exists, last = step_masks(orders, n_max)
    first = np.arange(n_max) == 0
    kind = options.gain_kind
    o, m_bar, tau = params["o"], params["m_bar"], params["tau"]
    gamma, mg, delta, r = params["gamma"], params["m"], params["delta"], params["r"]
    l, varpi = params["l"], params["varpi"]
    x_hat, W, c_f = y.x_hat, y.W, y.c_filter
    y_out = y.x[:, 0]
    e = y_out - yd
    x_tilde_1 = (y_out - x_hat[:, 0])[:, None]

    if options.ppc:  # (18),(22)
        tr = error_transform(e, t, e0_sign, params["mu0"], params["mu_inf"], params["a"], params["k"])
        s1, g, phi, F_phi_dot, F, mu = tr.s1, tr.g, tr.phi, tr.F * tr.phi_dot, tr.F, tr.mu
    else:  # LF-DSC
        s1, g, phi, F_phi_dot, F = e, jnp.ones_like(e), jnp.ones_like(e), jnp.zeros_like(e), jnp.zeros_like(e)
        mu, _ = performance_mu(t, params["mu0"], params["mu_inf"], params["a"])

    s = select(exists, select(first, s1[:, None], x_hat - c_f), 0.0)   # s_1 (22); s_j = x_hat_j - c_j
    # C_f at every step; C_h+ is read at steps j >= 2 only, where X_j needs it (columns 1: below)
    Cf, Ch = gain_C_f_h(s, o, m_bar, kind, params["joint_width"])
    Cf1, Cf_hi, Ch_hi = Cf[:, 0], Cf[:, 1:], Ch[:, 1:]
    rbf_sq = _squared_distances(x_hat, exists, params["rbf_centres"])
    S = _cumulative_rbf(rbf_sq, params["rbf_width"])
    nn = jnp.einsum("mjp,mjp->mj", W, S)                                    # W_j^T S(x_hat_bar_j)
    # step 1, (29)
    step1_den = g if options.step1_term == "consistent" else g**2  # E1
    B1 = (-gamma[:, 0] * (Cf1 * phi + g * s1 / mg[:, 0]) + F_phi_dot
          - (2.0 + tau / 2.0) * Cf1 / step1_den - nn[:, 0] + yd_dot)
    # steps 2..n: (39),(49) and the bracket of (57), all but dc_j/dt;
    # X_j = C_f(s_{j-1}) / (g^[j=2] C_h+(s_j))
    second = np.arange(1, n_max) == 1
    X = Cf[:, :-1] / (select(second, g[:, None], 1.0) * Ch_hi)
    last_hi = last[:, 1:]
    stab = -gamma[:, 1:] * (Cf_hi + s[:, 1:] / mg[:, 1:])
    rest = select(last_hi, -0.5, -(1.0 + tau / 2.0)) * Cf_hi - l[:, 1:] * x_tilde_1 - nn[:, 1:] - X
    if options.last_step == "consistent":
        B, c_sign = stab + rest, None
    else:  # E2: every term but the gamma term of (57) flipped, dc_n/dt included
        B, c_sign = select(last_hi, stab - rest, stab + rest), np.where(last_hi, -1.0, 1.0)
    alpha, c_dot = [B1], [jnp.zeros_like(e)]
    for j in range(1, n_max):  # the DSC chain (32),(42),(52)
        c_dot.append((alpha[-1] - c_f[:, j]) / varpi[:, j])
        alpha.append(B[:, j - 1] + (c_dot[-1] if c_sign is None else c_sign[:, j - 1] * c_dot[-1]))
    alpha, c_dot = jnp.stack(alpha, axis=1), jnp.stack(c_dot, axis=1)
    c_dot = select(exists, c_dot, 0.0)
    last_col = np.asarray(orders) - 1                                         # the bracket is alpha at j = n_m
    bracket = alpha[:, -1] if np.all(last_col == n_max - 1) else alpha[np.arange(len(orders)), last_col]
    g_col = select(first, g[:, None], 1.0)                                # g divides step 1's law (30)
    W_dot = select(exists[..., None], (delta * Cf / g_col)[..., None] * S - r[..., None] * W, 0.0)  # (30),(40),(50),(58)
    c_eff = jnp.maximum(y.c_hat, params["c_hat_min"])
    return ControlTerms(
        v=bracket / c_eff,
        e=e,
        F=F,
        s=s,
        alpha=select(exists & ~last, alpha, 0.0),
        c_filter_dot=c_dot,
        W_dot=W_dot,
        bracket=bracket,
        mu=mu,
        rbf_sq=rbf_sq,
        c_eff=c_eff,
    )


def observer_nn_terms(y, params, orders, rbf_sq=None):
    """W_{m,j}^T S(X_hat) of the observer (7), X_hat = all observer states stacked, as (N, n_max).
    ``rbf_sq``: the control law's ``ControlTerms.rbf_sq`` at the same state (computed from y when not
    given). (Summing the law's running sums instead, their last column, made the field vmapped over
    256 states 12 % slower on CPU: benchmarks/README.md.)"""
    exists, _ = step_masks(orders, y.x_hat.shape[1])
    if rbf_sq is None:
        rbf_sq = _squared_distances(y.x_hat, exists, params["rbf_centres"])
    S = jnp.exp(-jnp.sum(rbf_sq, axis=(0, 1)) / params["rbf_width"] ** 2)
    return select(exists, y.W @ S, 0.0)


def c_hat_floor_rate(y, params, options):
    """dc_f/dt of the funnel-floor law's floor (module docstring); zero under the other laws."""
    if options.c_hat_law != "funnel-floor":
        return jnp.zeros_like(y.c_hat_floor)
    chatter = jnp.maximum(y.hf_energy - params["kappa_c"], 0.0)
    return params["gamma_f"] * chatter * jnp.maximum(y.c_hat - y.c_hat_floor, 0.0)


def c_hat_rate(y, params, terms: ControlTerms, orders, options, funnel_use=None):
    """(d c_hat/dt, d d_hat/dt, d P/dt) under the chosen law (E4); d_hat and the covariance P belong
    to the least-squares law and stay constant under the others (docs/c_hat.md). ``funnel_use`` is
    F = e/mu(t), (N,), read by the funnel-balance law only."""
    c_hat, v = y.c_hat, terms.v
    lo, hi = params["c_hat_min"], params["c_hat_max"]
    zero = jnp.zeros_like(c_hat)
    no_P = jnp.zeros_like(y.c_hat_P)
    if options.c_hat_law == "fixed":
        return zero, zero, no_P
    if options.c_hat_law == "printed":  # (59)
        P_norm2 = jnp.stack(
            [jnp.linalg.norm(lyapunov_P(params["l"][m, :n], params["Q_scale"]), 2) ** 2 for m, n in enumerate(orders)]
        )
        raw = -params["eps"] * params["q"] * c_hat * P_norm2 * v**2 - params["a_c"] * c_hat
        return select((c_hat <= lo) & (raw < 0), 0.0, raw), zero, no_P
    if options.c_hat_law in ENERGY_LAWS:
        # c_hat grows while v's normalised high-frequency energy exceeds kappa_c ...
        rel = params["gamma_c"] * jnp.maximum(y.hf_energy - params["kappa_c"], 0.0)
        if options.c_hat_law != "hf-energy":  # ... and, while v is smooth, balances F around eps_e
            eps2, F2 = params["eps_e"] ** 2, funnel_use**2
            smooth = jnp.maximum(1.0 - y.hf_energy / params["kappa_c"], 0.0)
            rel = rel + params["gamma_e"] * smooth * (eps2 - F2) / (eps2 + F2)
        raw = c_hat * rel
        if options.c_hat_law == "funnel-floor":  # the floor remembers where the loop chattered
            lo = jnp.maximum(lo, y.c_hat_floor)
        return _projected(raw, c_hat, lo, hi), zero, no_P
    x_tilde_1 = y.x[:, 0] - y.x_hat[:, 0]
    leak = params["sigma_c"] * (c_hat - params["c_hat0"])
    dd, dP = zero, no_P
    if options.c_hat_law == "output-error":
        raw = params["gamma_c"] * x_tilde_1 * v - leak
    else:  # swapping / least-squares: z = c phi + G0[h + approximation errors] (docs/c_hat.md)
        l_n = jnp.stack([params["l"][m, n - 1] for m, n in enumerate(orders)])
        phi = l_n * y.xi[:, 0]                       # G0[v], G0 = l_n G the unit-DC-gain observer filter
        z = l_n * (x_tilde_1 + y.zeta[:, 0])         # G0[u] + G0[approximation errors]
        if options.c_hat_law == "least-squares":     # theta = (c, d), regressor (phi, 1)
            reg = jnp.stack([phi, jnp.ones_like(phi)], -1)
            m2 = 1.0 + jnp.sum(reg**2, -1)
            eps = (z - c_hat * phi - y.d_hat) / m2
            Pr = jnp.einsum("nij,nj->ni", y.c_hat_P, reg)
            raw = Pr[:, 0] * eps - leak
            dd = Pr[:, 1] * eps
            dP = -jnp.einsum("ni,nj->nij", Pr, Pr) / m2[:, None, None]
        else:
            raw = params["gamma_c"] * (z - c_hat * phi) * phi / (1.0 + phi**2) - leak
    return _projected(raw, c_hat, lo, hi), dd, dP


def _projected(raw, c_hat, lo, hi):
    """The c_hat rate ``raw``, or 0 where it would push c_hat out of [lo, hi]: a decreasing rate at the
    floor, an increasing one at the ceiling (a zero rate stays zero either way)."""
    return select(select(raw < 0, c_hat <= lo, c_hat >= hi), 0.0, raw)
