"""The compiled peer of issue 12: the closed loop as a numba ``@njit`` right-hand side, and a
fixed-tableau explicit Runge--Kutta loop with diffrax's error control, both in numba.

What it implements
------------------
The ODE that ``benchmarks.common.make_workload(example, horizon)`` builds: the rate form (2) of
the hysteresis (``hysteresis="rate"``), controller ``"paper"`` (nonlinear gain (19)-(21), consistent
readings E1/E2), c_hat law ``"funnel-floor"``, ``"funnel-balance"``, ``"hf-energy"`` or ``"fixed"``; examples **ex1 / ex1-feasible** (eq. 70)
and **ex2** (the CE 150 helicopter (71) with its two LuGre bristle states). Any other option raises
``NotImplementedError`` (``supported(w)`` says why). Every number comes from ``w.params``.

- ``rhs(t, z, out)``: the njit vector field on a flat float64 state ``z`` (writes ``out``). dv/dt of
  the rate form is the exact directional derivative of the control law along the state derivative
  (what ctrljax gets from ``jax.linearize``), by **hand-written forward mode**: every intermediate of
  the law carries its tangent, the piecewise pieces (``|i|``, ``sign``, the ``where`` branches of the
  gain and the funnel, ``max(c_hat, c_hat_min)``) take the derivative of the branch they select,
  as JAX's rules do (``max`` at a tie: half, as ``lax.max``). The law is evaluated once: the only
  tangent input that needs v itself (dx_hat_n/dt = ... + c_hat v) enters the last step linearly, so
  its coefficient is accumulated in the same pass (see ``rhs_impl``).
- Parameters: ``rhs_impl(t, z, out, PS, PM, PJ, CENT, PP, ORD, FL)`` takes them **as arrays** (``PS``
  scalars, ``PM`` per subsystem, ``PJ`` per step, RBF centres, plant constants, layout / flags); it
  and the RK loop are module-level functions compiled with ``cache=True``, i.e. once per machine into
  numba's on-disk cache, shared by every workload and by CI. ``NumbaPeer.rhs`` is ``rhs(t, z, out)``
  with the same arrays **baked in as constants** (a closure over frozen arrays, compiled per
  workload). In a compiled loop the two cost about the same (each contenders run measures both:
  ``numba_rhs`` in the results JSON, ``_bench_rhs`` here); called from Python, the 3-argument
  closure is the cheaper call, so the Python-called contenders (solve_ivp, CVODE) use it and the RK
  loop uses the cached array form.
- State: ctrljax's ``State`` leaves that the options integrate, by **leaf name**
  (``LEAF_ORDER``): x, z, x_hat, W, c_filter (columns 2..n only; column 1 is unused and constant),
  c_hat, xi and zeta (only where ctrljax integrates the swapping filters, i.e. they are on its
  flat layout, see ``filters_integrated``), v_lp and hf_energy
  (``funnel-floor`` / ``funnel-balance`` / ``hf-energy`` laws), c_hat_floor (``funnel-floor``), u, cost. d_hat, c_hat_P and v_mem are constant under these options and
  are left out. ``to_numba(state)``, ``derivative_by_name(dz)`` and ``to_ctrljax_flat(Z)`` are the
  only places that know both layouts; they go through ``ctrljax_leaf_indices(w)``, which finds each
  leaf's positions in ctrljax's raveled state by unravelling ``arange`` -- a change of ctrljax's
  State only needs that mapping touched.
- ``NumbaPeer.solve_rk`` (``_rk_core``): explicit RK with any diffrax tableau (``tableau_from_diffrax``: ``a_lower``,
  ``b_sol``, ``b_error``, ``c`` read from ``diffrax.Dopri8()`` / ``Dopri5()`` / ``Tsit5()``), FSAL,
  stage times ``t0 + c_i dt`` (``t1`` where c_i = 1), and diffrax's ``PIDController`` with its
  defaults (I-controller: factor = clip(0.9 * err^(-1/q), 1 or 0.2, 10 or 0.9), q = diffrax's
  ``solver.error_order`` (8 for Dopri8); error =
  RMS over the state of y_err / (atol + rtol max(|y0|, |y1|)), the mean taken over ``n_norm``
  components = the size of ctrljax's whole raveled state, whose constant leaves contribute exactly
  zero error; first step ``dt0`` of the options; end clipping within 100 ULP of t1, and a rejected
  step there halves towards t1, as ``diffrax._integrate._clip_to_end``). It **saves by diffrax's own
  dense output** (the polynomial weights of ``solver.interpolation_cls`` evaluated at the save
  times), so saving does not change the steps. Returns steps (accepted + rejected, diffrax's
  ``num_steps``), rejected steps and RHS evaluations.

How it is checked: ``tests/test_numba_peer.py`` (the RHS against ``loop.vector_field`` leaf by leaf
at y0, at states of a short ctrljax solve and at perturbed states on both sides of the funnel and
of the c_hat bounds; the RK loop's step count against ctrljax's) and the benchmark's agreement check
against the DOP853 reference. ``python -m benchmarks.numba_peer [--example ex2]`` prints the check
and the timings.

Two limits of "equal", both float64 rounding, not modelling:

- Along the run the closed loop is ill-conditioned: dv/dt differentiates a law whose sensitivity to
  the state is ~1e6 (ctrljax.closed_loop's docstring), and dc_j/dt = (alpha_{j-1} - c_j)/varpi
  subtracts nearly equal numbers. So du/dt, and what depends on v, differ from ctrljax's by up to
  ~1e-8 relative at states of a solve -- less than ctrljax's own answer moves when its input moves
  by one ulp (``compare_rhs``'s ``ulp_rel``). Away from those cancellations (the perturbed states)
  the two agree to a few 1e-15.
- The step sequence of this loop is sensitive to rounding: moving rtol by one ulp changes the step
  count by about 1-2 % (the benchmark reports that spread next to the step counts), so the loop
  and ctrljax take about, not exactly, the same number of steps.
"""

from __future__ import annotations

import math
import time

import numpy as np

try:
    import numba
    from numba import njit
except ImportError:  # pragma: no cover - the benchmarks and tests skip the peer without numba
    numba = None

    def njit(*a, **k):
        def deco(f):
            return f

        return deco if not (a and callable(a[0])) else a[0]


__all__ = [
    "LEAF_ORDER",
    "NumbaPeer",
    "supported",
    "ctrljax_leaf_indices",
    "tableau_from_diffrax",
    "rhs_impl",
    "compare_rhs",
    "check_states",
    "available",
]

#: ctrljax State leaves, in the order the numba state stores those it integrates
LEAF_ORDER = ("x", "z", "x_hat", "W", "c_filter", "c_hat", "xi", "zeta", "v_lp", "hf_energy", "c_hat_floor", "u", "cost")
#: leaves that are constant under every option the peer supports (zero derivative in ctrljax)
CONSTANT_LEAVES = ("d_hat", "c_hat_P", "v_mem")

EXAMPLE_CODES = {"ex1": 0, "ex1-feasible": 0, "ex2": 1}
LAW_CODES = {"fixed": 0, "hf-energy": 1, "funnel-balance": 2, "funnel-floor": 3}


def available() -> bool:
    return numba is not None


# index constants of the parameter arrays (module-level ints are compile-time constants in numba)
S_MU0, S_MUINF, S_A, S_K, S_LNO, S_MBAR, S_TAU, S_W2, S_REFSCALE = range(9)
N_PS = 9
M_CMIN, M_CMAX, M_GAMMAC, M_OMEGAC, M_KAPPAC, M_RHO, M_C, M_D, M_E0SIGN, M_GAMMAE, M_EPSE, M_GAMMAF = range(12)
N_PM = 12
J_GAMMA, J_M, J_DELTA, J_R, J_VARPI, J_L, J_DAMP = range(7)
N_PJ = 7
# plant constants of ex2: inertia, m g l_c, then per axis sigma0, sigma1, sigma2, T_c, T_s, omega_s
P_I, P_MGLC = 0, 1
P_AXIS0 = 2  # + 6 * axis + (0..5)
# flags / layout (int64 array)
(F_EX, F_LAW, F_FILT, F_FROZEN, F_NSTATE, F_OX, F_OZ, F_OXH, F_OW, F_OC, F_OCH, F_OXI, F_OZE, F_OVLP, F_OHF,
 F_OU, F_OCOST, F_OCF) = range(18)
N_FL = 18


# ------------------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def _gain_f(i, lno, m_bar):
    """(C_f(i), dC_f/di) of (19)-(20), nonlinear kind; the branch ctrljax's jnp.where selects."""
    if abs(i) <= m_bar:
        return 2.0 * i, 2.0
    sg = 1.0 if i > 0 else -1.0
    ex = lno * (abs(i) - m_bar)
    C = sg * (math.log1p(ex) / lno + m_bar)
    Cd = 1.0 / (1.0 + ex)
    # d/di: dC = Cd, dCd = -lno sign(i) / (1 + ex)^2
    return Cd * i + C, (-lno * sg * Cd * Cd) * i + Cd + Cd


@njit(cache=True, error_model="numpy", inline="always")
def _gain_h(i, Cf, Cfp, m_bar):
    """(C_h+(i), dC_h+/di) of (21), given C_f(i) and its derivative."""
    if abs(i) <= m_bar:
        return 2.0, 0.0
    return Cf / i, Cfp / i - Cf / (i * i)


@njit(cache=True, error_model="numpy", inline="always")
def _reference(ex, m, t, scale):
    """(y_d, dy_d/dt, d2y_d/dt2) of output m, times ref_scale."""
    if ex == 0:
        st, ct = math.sin(t), math.cos(t)
        if m == 0:
            y = 0.5 * st + 0.5 * math.sin(t / 2.0)
            y1 = 0.5 * ct + 0.25 * math.cos(t / 2.0)
            y2 = -0.5 * st - 0.125 * math.sin(t / 2.0)
        else:
            y = 0.5 * st - 0.25 * math.cos(2.0 * t)
            y1 = 0.5 * ct + 0.5 * math.sin(2.0 * t)
            y2 = -0.5 * st + math.cos(2.0 * t)
    else:
        y, y1, y2 = math.sin(t), math.cos(t), -math.sin(t)
    return y * scale, y1 * scale, y2 * scale


@njit(cache=True, error_model="numpy", inline="always")
def _lugre(omega, zz, PP, axis):
    b = P_AXIS0 + 6 * axis
    s0, s1, s2, Tc, Ts, ws = PP[b], PP[b + 1], PP[b + 2], PP[b + 3], PP[b + 4], PP[b + 5]
    g = Tc + (Ts - Tc) * math.exp(-((omega / ws) ** 2))
    z_dot = omega - s0 * abs(omega) * zz / g
    return z_dot, s0 * zz + s1 * z_dot + s2 * omega


@njit(cache=True, error_model="numpy")
def rhs_impl(t, z, out, PS, PM, PJ, CENT, PP, ORD, FL):
    """The closed-loop vector field: writes dz/dt into ``out``. See the module docstring."""
    ns = FL[F_NSTATE]
    if FL[F_FROZEN] != 0:  # infeasible start: ctrljax freezes the whole state
        for i in range(ns):
            out[i] = 0.0
        return
    N = ORD.shape[0]
    NM = PJ.shape[2]
    P = CENT.shape[0]
    ex, law, filt = FL[F_EX], FL[F_LAW], FL[F_FILT]
    OX, OZ, OXH, OW, OC, OCH = FL[F_OX], FL[F_OZ], FL[F_OXH], FL[F_OW], FL[F_OC], FL[F_OCH]
    OXI, OZE, OVLP, OHF, OU, OCOST, OCF = FL[F_OXI], FL[F_OZE], FL[F_OVLP], FL[F_OHF], FL[F_OU], FL[F_OCOST], FL[F_OCF]
    mu0, mu_inf, a, k = PS[S_MU0], PS[S_MUINF], PS[S_A], PS[S_K]
    lno, m_bar, tau, w2 = PS[S_LNO], PS[S_MBAR], PS[S_TAU], PS[S_W2]
    ref_scale = PS[S_REFSCALE]

    # ---- plant (1): dx, dz (no tangent needed: only its value is a direction)
    st = math.sin(t)
    if ex == 0:
        x11, x12, x21, x22 = z[OX], z[OX + 1], z[OX + NM], z[OX + NM + 1]
        p = x11 * x12 * x21 * x22
        cp = math.cos(p)
        f11 = 1.0 - cp + x11
        f12 = 2.0 * x11 * math.cos(x11 * x12) + p * math.exp(x12)
        f21 = 2.0 - cp + 3.0 * p
        f22 = x21 * x22 * math.exp(x22) + x11 * x12 * x22
        out[OX] = x12 + f11 + PJ[J_DAMP, 0, 0] * st
        out[OX + 1] = z[OU] + f12 + PJ[J_DAMP, 0, 1] * st
        out[OX + NM] = x22 + f21 + PJ[J_DAMP, 1, 0] * st
        out[OX + NM + 1] = z[OU + 1] + f22 + PJ[J_DAMP, 1, 1] * st
    else:
        ct = math.cos(t)
        phd, th, thd = z[OX + 1], z[OX + NM], z[OX + NM + 1]  # (phi, phi', theta, theta'): phi unused
        inertia, mglc = PP[P_I], PP[P_MGLC]
        dz_az, T_az = _lugre(phd, z[OZ], PP, 0)
        dz_el, T_el = _lugre(thd, z[OZ + 1], PP, 1)
        cth, sth = math.cos(th), math.sin(th)
        c2 = cth * cth
        f12 = (-T_az / inertia) / c2 + 2.0 * (sth / cth) * thd * phd
        f22 = -T_el / inertia - cth * sth * phd * phd - (mglc / inertia) * cth
        out[OX] = phd + 0.0 + PJ[J_DAMP, 0, 0] * ct
        out[OX + 1] = (1.0 / c2) * z[OU] + f12 + PJ[J_DAMP, 0, 1] * ct
        out[OX + NM] = thd + 0.0 + PJ[J_DAMP, 1, 0] * st
        out[OX + NM + 1] = 1.0 * z[OU + 1] + f22 + PJ[J_DAMP, 1, 1] * st
        out[OZ] = dz_az
        out[OZ + 1] = dz_el

    # ---- observer NN terms W_{m,j}^T S(X_hat), X_hat = all observer states: into out[x_hat]
    for m in range(N):
        for j in range(ORD[m]):
            out[OXH + m * NM + j] = 0.0
    for q in range(P):
        cq = CENT[q]
        acc = 0.0
        for m in range(N):
            for j in range(ORD[m]):
                d = z[OXH + m * NM + j] - cq
                acc += d * d
        Sq = math.exp(-acc / w2)
        for m in range(N):
            for j in range(ORD[m]):
                out[OXH + m * NM + j] += z[OW + (m * NM + j) * P + q] * Sq

    # ---- funnel (15)-(17) and its time derivative
    dec = math.exp(-a * t)
    ddec = dec * -a
    mu = (mu0 - mu_inf) * dec + mu_inf
    mud = -a * (mu0 - mu_inf) * dec
    dmu = (mu0 - mu_inf) * ddec
    dmud = -a * (mu0 - mu_inf) * ddec

    for m in range(N):
        n = ORD[m]
        xo, ho, wo = OX + m * NM, OXH + m * NM, OW + m * NM * P
        co = OC + m * (NM - 1)
        ym, dym = z[xo], out[xo]
        yd, yd1, yd2 = _reference(ex, m, t, ref_scale)
        e = ym - yd
        de = dym - yd1
        xt = ym - z[ho]
        # observer (7), rows 1..n-1 (no v in them)
        for i in range(n - 1):
            out[ho + i] = z[ho + i + 1] + PJ[J_L, m, i] * xt + out[ho + i]
        nn_last_obs = out[ho + n - 1]
        dxt = dym - out[ho]
        # c_hat law and c_eff = max(c_hat, c_hat_min)
        ch = z[OCH + m]
        cmin = PM[M_CMIN, m]
        if law >= 1:
            en, kap = z[OHF + m], PM[M_KAPPAC, m]
            chatter = en - kap if en > kap else 0.0
            rel = PM[M_GAMMAC, m] * chatter
            if law >= 2:  # funnel-balance / funnel-floor: while v is smooth, balance the funnel use e/mu around eps_e
                gate = 1.0 - en / kap
                fu2, eps2 = (e / mu) * (e / mu), PM[M_EPSE, m] * PM[M_EPSE, m]
                rel += PM[M_GAMMAE, m] * (gate if gate > 0.0 else 0.0) * (eps2 - fu2) / (eps2 + fu2)
            raw = ch * rel
            lo = cmin
            if law == 3:  # funnel-floor: the floor c_f follows c_hat up while v chatters and bounds it below
                cf = z[OCF + m]
                out[OCF + m] = PM[M_GAMMAF, m] * chatter * (ch - cf if ch > cf else 0.0)
                lo = cf if cf > cmin else cmin
            blocked = (ch >= PM[M_CMAX, m] and raw > 0.0) or (ch <= lo and raw < 0.0)
            dch = 0.0 if blocked else raw
        else:
            dch = 0.0
        out[OCH + m] = dch
        if ch > cmin:
            ceff, dceff = ch, dch
        elif ch == cmin:
            ceff, dceff = ch, 0.5 * dch
        else:
            ceff, dceff = cmin, 0.0
        # error transformation (18),(22): the active bound phi = fac * mu
        if PM[M_E0SIGN, m] >= 0:
            fac = 1.0 if e >= 0 else -k
        else:
            fac = k if e >= 0 else -1.0
        phi, phid, dphi, dphid = fac * mu, fac * mud, fac * dmu, fac * dmud
        F = e / phi
        dF = de / phi - dphi * e / (phi * phi)
        omf = 1.0 - F
        s1 = F / omf
        ds1 = dF / omf + dF * F / (omf * omf)
        g = omf * omf * phi
        dg = -2.0 * omf * dF * phi + omf * omf * dphi
        Fpd = F * phid
        dFpd = dF * phid + F * dphid
        # step 1, (29)-(30)
        gam, mg, dl, rr = PJ[J_GAMMA, m, 0], PJ[J_M, m, 0], PJ[J_DELTA, m, 0], PJ[J_R, m, 0]
        Cf1, Cfp1 = _gain_f(s1, lno, m_bar)
        dCf1 = Cfp1 * ds1
        xh0 = z[ho]
        dxh0 = out[ho]
        nn = 0.0
        dnn = 0.0
        kw = dl * Cf1
        for q in range(P):
            d0 = xh0 - CENT[q]
            Sq = math.exp(-(d0 * d0) / w2)
            dSq = Sq * (-(2.0 * d0 * dxh0) / w2)
            Wq = z[wo + q]
            Wd = kw * Sq / g - rr * Wq
            out[wo + q] = Wd
            nn += Wq * Sq
            dnn += Wd * Sq + Wq * dSq
        k1 = 2.0 + tau / 2.0
        alpha = -gam * (Cf1 * phi + g * s1 / mg) + Fpd - k1 * Cf1 / g - nn + yd1
        dalpha = (-gam * (dCf1 * phi + Cf1 * dphi + (dg * s1 + g * ds1) / mg) + dFpd
                  - (k1 * dCf1 / g - k1 * Cf1 * dg / (g * g)) - dnn + yd2)
        Cf_prev, dCf_prev = Cf1, dCf1
        v = 0.0
        dv = 0.0
        for j in range(2, n + 1):  # the paper's 1-based step index
            jj = j - 1
            gam, mg, dl, rr = PJ[J_GAMMA, m, jj], PJ[J_M, m, jj], PJ[J_DELTA, m, jj], PJ[J_R, m, jj]
            lj = PJ[J_L, m, jj]
            cj = z[co + jj - 1]
            cdot = (alpha - cj) / PJ[J_VARPI, m, jj]  # (32),(42),(52)
            out[co + jj - 1] = cdot
            dcdot = (dalpha - cdot) / PJ[J_VARPI, m, jj]
            sj = z[ho + jj] - cj
            Cfj, Cfpj = _gain_f(sj, lno, m_bar)
            Chj, Chpj = _gain_h(sj, Cfj, Cfpj, m_bar)
            den = g * Chj if j == 2 else Chj  # X_2 = C_f(s_1)/(g C_h+(s_2)), X_j = C_f(s_{j-1})/C_h+(s_j)
            X = Cf_prev / den
            last = j == n
            # RBF S(x_hat_1..x_hat_j): tangent split into the part along the known directions and
            # the coefficient of dx_hat_j/dt, which for the last step needs v (known after the loop)
            kw = dl * Cfj
            nn = 0.0
            dWS = 0.0
            WSA = 0.0
            WSB = 0.0
            wj = wo + jj * P
            for q in range(P):
                cq = CENT[q]
                acc = 0.0
                A = 0.0
                for i in range(j):
                    d = z[ho + i] - cq
                    acc += d * d
                    if i < jj or not last:
                        A += d * out[ho + i]
                Sq = math.exp(-acc / w2)
                Wq = z[wj + q]
                Wd = kw * Sq - rr * Wq
                out[wj + q] = Wd
                WS = Wq * Sq
                nn += WS
                dWS += Wd * Sq
                WSA += WS * A
                if last:
                    WSB += WS * (z[ho + jj] - cq)
            if last:
                stab = -gam * (Cfj + sj / mg)
                rest = -0.5 * Cfj - lj * xt + cdot - nn - X
                bracket = stab + rest
                v = bracket / ceff
                dxh_last = lj * xt + nn_last_obs + ceff * v
                out[ho + jj] = dxh_last
                dsj = dxh_last - cdot
                dnn = dWS + (-2.0 / w2) * (WSA + WSB * dxh_last)
            else:
                dsj = out[ho + jj] - cdot
                dnn = dWS + (-2.0 / w2) * WSA
            dCfj = Cfpj * dsj
            dChj = Chpj * dsj
            dden = dg * Chj + g * dChj if j == 2 else dChj
            dX = dCf_prev / den - Cf_prev * dden / (den * den)
            if last:
                dbr = (-gam * (dCfj + dsj / mg)) + (-0.5 * dCfj - lj * dxt + dcdot - dnn - dX)
                dv = dbr / ceff - dceff * bracket / (ceff * ceff)
            else:  # (39),(49)
                k2 = 1.0 + tau / 2.0
                alpha = -gam * (Cfj + sj / mg) - k2 * Cfj + cdot - lj * xt - nn - X
                dalpha = -gam * (dCfj + dsj / mg) - k2 * dCfj + dcdot - lj * dxt - dnn - dX
            Cf_prev, dCf_prev = Cfj, dCfj
        # hysteresis (2), rate form
        u = z[OU + m]
        out[OU + m] = PM[M_RHO, m] * abs(dv) * (PM[M_C, m] * v - u) + PM[M_D, m] * dv
        # hf-energy / funnel-balance laws' filters
        if law >= 1:
            vh = v - z[OVLP + m]
            vh2 = vh * vh
            out[OVLP + m] = PM[M_OMEGAC, m] * vh
            out[OHF + m] = PM[M_OMEGAC, m] * (vh2 / (1.0 + vh2) - z[OHF + m])
        # swapping filters dxi = A xi + e_n v, dzeta = A zeta + e_n c_eff v (while ctrljax integrates them)
        if filt != 0:
            xo_, zo_ = OXI + m * NM, OZE + m * NM
            xi0, ze0 = z[xo_], z[zo_]
            for i in range(n - 1):
                li = PJ[J_L, m, i]
                out[xo_ + i] = z[xo_ + i + 1] + li * (0.0 - xi0)
                out[zo_ + i] = z[zo_ + i + 1] + li * (0.0 - ze0)
            ln_ = PJ[J_L, m, n - 1]
            out[xo_ + n - 1] = ln_ * (0.0 - xi0) + v
            out[zo_ + n - 1] = ln_ * (0.0 - ze0) + ceff * v
        # running costs: e^2, |e|, (e/mu)^2, v^2
        oc = OCOST + 4 * m
        out[oc] = e * e
        out[oc + 1] = abs(e)
        em = e / mu
        out[oc + 2] = em * em
        out[oc + 3] = v * v


# ------------------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def _rk_core(z0, ts, t0, t1, t1_floor, dt0, rtol, atol, n_norm, max_steps, A, B, BE, C, fsal, ssal, inv_order,
             DP, PS, PM, PJ, CENT, PP, ORD, FL):
    """Explicit RK (tableau A, B, BE, C) with diffrax's PIDController (I part only, its defaults) and
    diffrax's dense output (weights b_i(theta) = theta * polyval(DP[i], theta)) at ``ts``.
    Returns (ys, steps, rejected, evaluations, status): status 0 ok, 1 max_steps reached."""
    n = z0.shape[0]
    s = B.shape[0]
    T = ts.shape[0]
    K = np.empty((s, n))
    y = z0.copy()
    yi = np.empty(n)
    y1 = np.empty(n)
    f = np.empty(n)
    f0 = np.empty(n)
    ys = np.full((T, n), np.inf)
    deg = DP.shape[1]
    wts = np.empty(s)
    tprev = t0
    tnext = min(t0 + dt0, t1)
    rhs_impl(tprev, y, f0, PS, PM, PJ, CENT, PP, ORD, FL)
    nfev = 1
    steps = 0
    rejected = 0
    save_i = 0
    status = 0
    while tprev < t1:
        if steps >= max_steps:
            status = 1
            break
        dt = tnext - tprev
        for r in range(n):
            K[0, r] = f0[r] * dt
        for i in range(1, s):
            for r in range(n):
                acc = 0.0
                for jj in range(i):
                    acc += A[i, jj] * K[jj, r]
                yi[r] = y[r] + acc
            ti = tnext if C[i] == 1.0 else tprev + C[i] * dt
            rhs_impl(ti, yi, f, PS, PM, PJ, CENT, PP, ORD, FL)
            nfev += 1
            for r in range(n):
                K[i, r] = f[r] * dt
        # y1 = y0 + b_sol . k (the last stage's point when the tableau is SSAL, as diffrax);
        # error = b_error . k; RMS over n_norm components of error / (atol + rtol max(|y0|, |y1|))
        nan = False
        for r in range(n):
            if ssal:
                y1[r] = yi[r]
            else:
                acc = 0.0
                for i in range(s):
                    acc += B[i] * K[i, r]
                y1[r] = y[r] + acc
            if y1[r] != y1[r]:
                nan = True
        ss = 0.0
        for r in range(n):
            err = 0.0
            for i in range(s):
                err += BE[i] * K[i, r]
            if err != err:
                err = np.inf
            a1 = abs(y[r]) if nan else abs(y1[r])
            sc = max(abs(y[r]), a1)
            x = err / (atol + sc * rtol)
            ss += x * x
        scaled = math.sqrt(ss) / math.sqrt(n_norm)
        keep = scaled < 1.0
        inv = 1.0 / scaled
        factor = 0.9 * inv ** inv_order
        fmin = 1.0 if keep else 0.2
        fmax = 10.0 if keep else 0.9
        factor = min(max(factor, fmin), fmax)
        new_dt = dt * factor
        steps += 1
        if keep:
            # save at every ts up to tnext from this step's dense output
            while save_i < T and ts[save_i] <= tnext:
                th = (ts[save_i] - tprev) / dt if tnext != tprev else 0.0
                for i in range(s):
                    acc = 0.0
                    for d in range(deg):
                        acc = acc * th + DP[i, d]
                    wts[i] = acc * th
                for r in range(n):
                    acc = 0.0
                    for i in range(s):
                        acc += wts[i] * K[i, r]
                    ys[save_i, r] = y[r] + acc
                save_i += 1
            for r in range(n):
                y[r] = y1[r]
            if fsal:  # first same as last: the last stage was f(t1, y1)
                for r in range(n):
                    f0[r] = f[r]
            else:
                rhs_impl(tnext, y, f0, PS, PM, PJ, CENT, PP, ORD, FL)
                nfev += 1
            nt0 = tnext
        else:
            rejected += 1
            nt0 = tprev
        nt1 = nt0 + new_dt
        tprev = min(nt0, t1)
        if nt1 > t1_floor:  # diffrax._integrate._clip_to_end
            nt1 = t1 if keep else tprev + 0.5 * (t1 - tprev)
        tnext = nt1
    return ys, steps, rejected, nfev, status


# ------------------------------------------------------------------------------------------------
def supported(w) -> tuple[bool, str]:
    """(True, "") if the peer implements the workload's options, else (False, why)."""
    o = w.cfg.options
    checks = [
        (w.name in EXAMPLE_CODES, f"example {w.name!r} (the peer has {', '.join(EXAMPLE_CODES)})"),
        (o.hysteresis == "rate", f"hysteresis={o.hysteresis!r} (the peer integrates the rate form (2))"),
        (o.controller == "paper", f"controller={o.controller!r} (the peer implements 'paper')"),
        (o.c_hat_law in LAW_CODES, f"c_hat_law={o.c_hat_law!r} (the peer has {', '.join(LAW_CODES)})"),
        (o.step1_term == "consistent" and o.last_step == "consistent", "printed readings E1/E2"),
        (np.ndim(w.params["rbf_centres"]) == 1, "full (p, dim) RBF centres"),
        (tuple(w.loop.orders) == (2, 2), f"orders {tuple(w.loop.orders)} (the ex1/ex2 plants are (2, 2))"),
    ]
    bad = [why for ok, why in checks if not ok]
    return (not bad, "; ".join(bad))


def ctrljax_leaf_indices(w) -> dict[str, np.ndarray]:
    """Leaf name -> positions (leaf-shaped int array) of that leaf in ctrljax's raveled state.

    Found by unravelling ``arange``, so it follows whatever order ``ravel_pytree`` uses; a State
    without some leaf simply lacks the name. (A flat state would need this function rewritten.)"""
    import dataclasses

    import jax.numpy as jnp

    n = int(np.asarray(w.z0).size)
    marked = w.unravel(jnp.arange(n, dtype=jnp.float64))
    # only the leaves on the flat layout carry indices (the others are the run's constants)
    return {name: np.asarray(getattr(marked, name)).astype(np.int64) for name in w.layout.names}


def filters_integrated(w) -> bool:
    """Does ctrljax integrate the swapping filters xi, zeta under this workload's law? Read from its
    flat layout (``ClosedLoop.active_leaves``), so that both solve the same ODE with the same norm."""
    return "xi" in w.layout.names


def _prevbefore(x: float, k: int = 100) -> float:
    for _ in range(k):
        x = float(np.nextafter(x, -np.inf))
    return x


_TABLEAUS: dict = {}


def tableau_from_diffrax(name: str) -> dict:
    """A, b_sol, b_error, c, fsal, ssal, 1/error_order and the dense-output weights of diffrax's
    solver ``name`` (``dopri8`` | ``dopri5`` | ``tsit5``), all read from diffrax's own objects.

    Dense output: y(t0 + theta dt) = y0 + sum_i w_i(theta) k_i. For Dopri8 w_i = theta *
    polyval(eval_coeffs[i], theta) with diffrax's own coefficients; for the others the (degree-5)
    polynomials are recovered from ``interpolation_cls.evaluate`` on unit stage vectors and checked
    against it at 50 points to 1e-13."""
    if name in _TABLEAUS:
        return _TABLEAUS[name]
    import diffrax
    import jax.numpy as jnp

    solver = {"dopri8": diffrax.Dopri8, "dopri5": diffrax.Dopri5, "tsit5": diffrax.Tsit5}[name]()
    tab = solver.tableau
    s = len(tab.b_sol)
    A = np.zeros((s, s))
    for i, row in enumerate(tab.a_lower):
        A[i + 1, : len(row)] = row
    C = np.concatenate([[0.0], np.asarray(tab.c, dtype=float)])
    interp = solver.interpolation_cls

    def weights(theta):
        kw = dict(t0=jnp.asarray(0.0), t1=jnp.asarray(1.0), y0=jnp.zeros(s), y1=jnp.asarray(tab.b_sol), k=jnp.eye(s))
        return np.asarray(interp(**kw).evaluate(jnp.asarray(float(theta))))

    if name == "dopri8":
        DP = np.asarray(interp.eval_coeffs, dtype=float)
    else:
        deg = 5
        th = 0.5 - 0.5 * np.cos(np.pi * (np.arange(deg) + 0.5) / deg)
        V = np.stack([th ** (deg - d) for d in range(deg)], axis=1)  # w(theta) = theta * poly(theta)
        Wt = np.stack([weights(x) for x in th])
        DP = np.linalg.solve(V, Wt).T  # (s, deg), highest power first
    for x in np.linspace(0.0, 1.0, 50):
        ours = np.array([x * np.polyval(DP[i], x) for i in range(s)])
        if not np.allclose(ours, weights(x), rtol=0, atol=1e-13):
            raise RuntimeError(f"dense output of {name} not reproduced at theta={x}")
    out = dict(name=name, A=A, B=np.asarray(tab.b_sol, dtype=float), BE=np.asarray(tab.b_error, dtype=float), C=C,
               fsal=bool(tab.fsal), ssal=bool(tab.ssal), inv_order=1.0 / float(solver.error_order(None)),
               DP=np.ascontiguousarray(DP), stages=s)
    _TABLEAUS[name] = out
    return out


def _make_baked(args):
    """rhs(t, z, out) with every parameter array frozen into the compiled code as a constant."""
    PS, PM, PJ, CENT, PP, ORD, FL = args

    @njit(error_model="numpy")
    def rhs(t, z, out):
        rhs_impl(t, z, out, PS, PM, PJ, CENT, PP, ORD, FL)

    return rhs


class NumbaPeer:
    """The numba closed loop of workload ``w`` (see the module docstring)."""

    def __init__(self, w, filters="auto"):
        ok, why = supported(w)
        if not ok:
            raise NotImplementedError(f"numba peer: unsupported {why}")
        if numba is None:
            raise ImportError("numba is not installed")
        self.w = w
        o = w.cfg.options
        p = {k: np.asarray(v, dtype=np.float64) for k, v in w.params.items()}
        orders = tuple(int(n) for n in w.loop.orders)
        N, NM = len(orders), max(orders)
        P = int(p["rbf_centres"].shape[0])
        self.cidx = ctrljax_leaf_indices(w)
        self.filters = filters_integrated(w) if filters == "auto" else bool(filters)
        law = LAW_CODES[o.c_hat_law]
        # ---- layout: (leaf name, positions kept within the raveled leaf, offset in the numba state)
        keep = {
            "x": np.arange(N * NM),
            "z": np.arange(int(np.prod(self.cidx["z"].shape)) if "z" in self.cidx else 0),
            "x_hat": np.arange(N * NM),
            "W": np.arange(N * NM * P),
            "c_filter": np.array([m * NM + j for m in range(N) for j in range(1, NM)], dtype=np.int64),
            "c_hat": np.arange(N),
            "u": np.arange(N),
            "cost": np.arange(N * 4),
        }
        if self.filters:
            keep["xi"] = keep["zeta"] = np.arange(N * NM)
        if law >= 1:
            keep["v_lp"] = keep["hf_energy"] = np.arange(N)
        if law == 3:
            keep["c_hat_floor"] = np.arange(N)
        self.layout, off = [], 0
        offsets = {}
        for name in LEAF_ORDER:
            if name not in keep:
                continue
            sel = np.asarray(keep[name], dtype=np.int64)
            self.layout.append((name, sel, off))
            offsets[name] = off
            off += sel.size
        self.n = off
        self.n_norm = int(np.asarray(w.z0).size)  # diffrax's RMS runs over ctrljax's flat state (its active leaves)
        # ---- parameter arrays
        yd0 = np.array([_reference(EXAMPLE_CODES[w.name], m, 0.0, float(p["ref_scale"]))[0] for m in range(N)])
        e0 = p["x0"][:, 0] - yd0
        e0_sign = np.where(e0 >= 0, 1.0, -1.0)
        self.frozen = bool(np.any(np.abs(e0) >= p["mu0"]))
        PS = np.zeros(N_PS)
        PS[[S_MU0, S_MUINF, S_A, S_K, S_MBAR, S_TAU, S_REFSCALE]] = [p[k] for k in ("mu0", "mu_inf", "a", "k", "m_bar", "tau", "ref_scale")]
        PS[S_LNO] = math.log(float(p["o"]))
        PS[S_W2] = float(p["rbf_width"]) * float(p["rbf_width"])
        PM = np.zeros((N_PM, N))
        for i, k in ((M_CMIN, "c_hat_min"), (M_CMAX, "c_hat_max"), (M_GAMMAC, "gamma_c"), (M_OMEGAC, "omega_c"),
                     (M_KAPPAC, "kappa_c"), (M_RHO, "rho"), (M_C, "c"), (M_D, "D"), (M_GAMMAE, "gamma_e"),
                     (M_EPSE, "eps_e"), (M_GAMMAF, "gamma_f")):
            PM[i] = p[k]
        PM[M_E0SIGN] = e0_sign
        PJ = np.zeros((N_PJ, N, NM))
        for i, k in ((J_GAMMA, "gamma"), (J_M, "m"), (J_DELTA, "delta"), (J_R, "r"), (J_VARPI, "varpi"), (J_L, "l")):
            PJ[i] = p[k]
        PJ[J_DAMP] = p["d_amp"][:, :NM]
        PP = np.zeros(P_AXIS0 + 12)
        if EXAMPLE_CODES[w.name] == 1:
            L1, L2, l1, l2 = p["L1"], p["L2"], p["l1"], p["l2"]
            m1, m2, ml, grav = p["m1"], p["m2"], p["m_l"], p["g_acc"]
            mass = ml + m1 + m2
            PP[P_I] = ml * (L1**3 + L2**3) / (3.0 * (L1 + L2)) + m1 * L1**2 + m2 * L2**2
            PP[P_MGLC] = mass * grav * ((ml * (L1 - L2) + m1 * l1 - m2 * l2) / mass)
            for ax in range(2):
                for q, k in enumerate(("sigma0", "sigma1", "sigma2", "T_c", "T_s", "omega_s")):
                    PP[P_AXIS0 + 6 * ax + q] = p[k][ax]
        FL = np.full(N_FL, -1, dtype=np.int64)
        FL[F_EX], FL[F_LAW], FL[F_FILT], FL[F_FROZEN], FL[F_NSTATE] = EXAMPLE_CODES[w.name], law, int(self.filters), int(self.frozen), self.n
        for f, name in ((F_OX, "x"), (F_OZ, "z"), (F_OXH, "x_hat"), (F_OW, "W"), (F_OC, "c_filter"), (F_OCH, "c_hat"),
                        (F_OXI, "xi"), (F_OZE, "zeta"), (F_OVLP, "v_lp"), (F_OHF, "hf_energy"), (F_OU, "u"), (F_OCOST, "cost"),
                        (F_OCF, "c_hat_floor")):
            FL[f] = offsets.get(name, -1)
        self.args = (PS, PM, PJ, np.ascontiguousarray(p["rbf_centres"]), PP, np.asarray(orders, dtype=np.int64), FL)
        self.z0 = self.from_ctrljax_flat(np.asarray(w.z0))
        self._baked = None
        self.last_stats = None

    # ---- the mapping (the only code that knows both layouts) --------------------------------------
    def to_numba(self, state) -> np.ndarray:
        """ctrljax State (or a mapping leaf name -> array) -> the numba state vector."""
        get = state.__getitem__ if isinstance(state, dict) else (lambda k: getattr(state, k))
        return np.concatenate([np.ravel(np.asarray(get(name), dtype=np.float64))[sel] for name, sel, _ in self.layout])

    def from_ctrljax_flat(self, zc: np.ndarray) -> np.ndarray:
        """ctrljax's raveled state (..., n_ctrljax) -> numba state (..., n)."""
        zc = np.asarray(zc, dtype=np.float64)
        template = self.w.args[1]  # leaves ctrljax keeps constant (off its flat layout) come from y0

        def part(name, sel):
            if name in self.cidx:
                return zc[..., self.cidx[name].ravel()[sel]]
            return np.broadcast_to(np.ravel(np.asarray(getattr(template, name)))[sel], zc.shape[:-1] + (sel.size,))

        return np.concatenate([part(name, sel) for name, sel, _ in self.layout], axis=-1)

    def derivative_by_name(self, dz: np.ndarray) -> dict[str, np.ndarray]:
        """numba derivative -> {leaf name: array of ctrljax's leaf shape}; every leaf of ctrljax's
        State is present, zero where the peer does not integrate it."""
        dz = np.asarray(dz, dtype=np.float64)
        out = {name: np.zeros(idx.shape) for name, idx in self.cidx.items()}
        for name, sel, off in self.layout:
            if name not in out:  # constant in ctrljax (off its flat layout): must be constant here too
                if np.any(dz[off: off + sel.size] != 0):
                    raise AssertionError(f"the peer moves {name}, which ctrljax holds constant")
                continue
            flat = out[name].reshape(-1)
            flat[sel] = dz[off: off + sel.size]
        return out

    def to_ctrljax_flat(self, Z: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """numba states (T, n) -> ctrljax's raveled states (T, n_ctrljax); the leaves the peer does
        not integrate keep their value in ``base`` (default: the workload's y0)."""
        Z = np.atleast_2d(np.asarray(Z, dtype=np.float64))
        base = np.asarray(self.w.z0 if base is None else base, dtype=np.float64)
        out = np.broadcast_to(base, (Z.shape[0], base.size)).copy()
        for name, sel, off in self.layout:
            if name in self.cidx:
                out[:, self.cidx[name].ravel()[sel]] = Z[:, off: off + sel.size]
        return out

    # ---- right-hand sides -------------------------------------------------------------------------
    def rhs_args(self, t, z, out):
        """njit RHS with the parameters passed as arrays (the cached, shared compile)."""
        rhs_impl(t, z, out, *self.args)

    @property
    def rhs(self):
        """``rhs(t, z, out)``: njit, parameters baked in as constants (compiled on first use)."""
        if self._baked is None:
            self._baked = _make_baked(self.args)
        return self._baked

    def f(self, t, z):
        """dz/dt as a new array (for scipy)."""
        out = np.empty(self.n)
        rhs_impl(float(t), z, out, *self.args)
        return out

    # ---- the compiled RK loop ---------------------------------------------------------------------
    def solve_rk(self, solver: str | None = None, rtol=None, atol=None, dt0=None, max_steps=None):
        """Fixed-tableau RK with diffrax's step control on the workload's grid: (ys (T, n), stats)."""
        o = self.w.cfg.options
        tab = tableau_from_diffrax(solver or o.solver)
        ts = np.asarray(self.w.ts, dtype=np.float64)
        t1 = float(ts[-1])
        ys, steps, rej, nfev, status = _rk_core(
            self.z0, ts, 0.0, t1, _prevbefore(t1), float(o.dt0 if dt0 is None else dt0),
            float(o.rtol if rtol is None else rtol), float(o.atol if atol is None else atol), float(self.n_norm),
            int(o.max_steps if max_steps is None else max_steps), tab["A"], tab["B"], tab["BE"], tab["C"],
            tab["fsal"], tab["ssal"], tab["inv_order"], tab["DP"], *self.args)
        stats = {"steps": int(steps), "rejected": int(rej), "accepted": int(steps - rej), "nfev": int(nfev),
                 "status": "ok" if status == 0 else "max_steps", "solver": tab["name"]}
        self.last_stats = stats
        return ys, stats


# ------------------------------------------------------------------------------------------------
def compare_rhs(peer: NumbaPeer, t: float, zc: np.ndarray, ulp_probes: int = 8, seed: int = 0) -> dict:
    """The peer's derivative against ctrljax's ``loop.vector_field`` at ctrljax state ``zc`` (raveled),
    leaf by leaf by name: {leaf: {"rel": max|a-b| / max(|b|, 1), "ulp_rel": the same measure of
    ctrljax against itself with its input moved by one ulp}} (``ulp_probes`` random +-1-ulp moves of
    every component; that spread is the float64 rounding scale of the expression at this state:
    e.g. at y0, c_j = alpha_{j-1}, so dc_j/dt = (alpha - c_j)/varpi is a one-ulp difference over varpi).
    Leaves that the peer does not integrate are compared with zero."""
    from .common import flat_vector_field

    f = flat_vector_field(peer.w)
    zc = np.asarray(zc, dtype=np.float64)
    b = np.asarray(f(np.float64(t), zc))
    z = peer.from_ctrljax_flat(zc)
    out = np.empty(peer.n)
    peer.rhs_args(float(t), z, out)
    got = peer.derivative_by_name(out)
    rng = np.random.default_rng(seed)
    spread = np.zeros_like(b)
    for _ in range(ulp_probes):
        moved = zc + rng.choice([-1.0, 1.0], size=zc.shape) * np.spacing(np.abs(zc))
        spread = np.maximum(spread, np.abs(np.asarray(f(np.float64(t), moved)) - b))
    res = {}
    for name, idx in peer.cidx.items():
        bi, ai, si = b[idx.ravel()], got[name].ravel(), spread[idx.ravel()]
        if bi.size == 0:
            continue
        scale = max(float(np.max(np.abs(bi))), 1.0)
        res[name] = {"rel": float(np.max(np.abs(ai - bi))) / scale, "ulp_rel": float(np.max(si)) / scale,
                     "max_abs": float(np.max(np.abs(bi))), "integrated": any(n == name for n, _, _ in peer.layout)}
    return res


def check_states(w, peer: NumbaPeer | None = None, solve_times=(0.05, 0.3)):
    """(label, t, raveled ctrljax state) at which the RHS is compared: y0, states of a short ctrljax
    solve at ``solve_times``, and perturbed states (errors on both sides of each funnel, c_hat above
    its ceiling and below its floor, hf_energy above its dead zone and inside it with |e| < eps_e mu, a
    surface inside |s| <= m_bar)."""
    import ctrljax
    import jax

    from .common import make_workload

    states = [("y0", 0.0, np.asarray(w.z0))]
    if solve_times:
        horizon = max(solve_times)
        ws = make_workload(w.name, horizon, n_save=int(round(horizon / 0.05)) + 1)
        raw = jax.jit(lambda p: ctrljax.solve_closed_loop(ws.loop, p, ws.ts))(ws.params)
        Y = w.ravel(raw.ys)
        tsv = np.asarray(ws.ts)
        for tt in solve_times:
            i = int(np.argmin(np.abs(tsv - tt)))
            states.append((f"ctrljax solve at t={tsv[i]:g}", float(tsv[i]), Y[i]))
    idx = ctrljax_leaf_indices(w)
    p = {k: np.asarray(v) for k, v in w.params.items()}
    N = len(w.loop.orders)
    base_t, base = states[-1][1], states[-1][2]
    yd = np.array([_reference(EXAMPLE_CODES[w.name], m, base_t, float(p["ref_scale"]))[0] for m in range(N)])
    mu = (p["mu0"] - p["mu_inf"]) * np.exp(-p["a"] * base_t) + p["mu_inf"]
    half_eps = 0.5 * float(np.max(p["eps_e"]))
    for label, frac, chat in (("e at +0.6 mu, c_hat above c_hat_max (its growth blocked)", (0.6, 0.6), "high"),
                              ("e at -0.6 k mu, c_hat below c_hat_min (c_eff = c_hat_min)", (-0.6, -0.6), "low"),
                              ("e at +-0.3 mu, c_hat exactly at c_hat_min (max(): half derivative)", (0.3, -0.3), "tie"),
                              ("e of mixed signs, c_hat between its bounds and growing", (-0.3, 0.3), "mid"),
                              ("e at +-eps_e/2 mu, v smooth (E = kappa_c/2), c_hat between its bounds", (half_eps, -half_eps),
                               "smooth")):
        z = np.array(base, dtype=np.float64)
        x = z[idx["x"]].copy()
        x[:, 0] = yd + np.asarray(frac) * mu * np.where(np.asarray(frac) < 0, float(p["k"]), 1.0)
        z[idx["x"].ravel()] = x.ravel()
        ch = {"high": p["c_hat_max"] * 1.5, "low": p["c_hat_min"] * 0.5, "tie": p["c_hat_min"],
              "mid": 0.5 * (p["c_hat_min"] + p["c_hat_max"]), "smooth": 0.5 * (p["c_hat_min"] + p["c_hat_max"])}[chat]
        if "c_hat" in idx:  # under the fixed law c_hat is a constant of the run, off the flat state
            z[idx["c_hat"].ravel()] = ch
        else:
            label = label.split(", c_hat")[0] + " (c_hat fixed)"
        if "hf_energy" in idx:  # above the dead zone the chatter term drives c_hat up (where not blocked);
            # below it (E = kappa_c/2) the funnel-balance law's funnel-use term acts, half-gated
            z[idx["hf_energy"].ravel()] = 0.5 * p["kappa_c"] if chat == "smooth" else p["kappa_c"] + 0.2
        states.append((label, base_t, z))
        if chat == "smooth" and "c_hat_floor" in idx:  # funnel-floor: the funnel term would lower c_hat, the floor holds it
            z = z.copy()
            x[:, 0] = yd + np.array([0.3, -0.3])[:N] * mu * np.array([1.0, float(p["k"])])[:N]
            z[idx["x"].ravel()] = x.ravel()
            z[idx["c_hat_floor"].ravel()] = ch
            states.append(("e at +-0.3 mu, v smooth, c_hat at its floor c_f (its fall blocked)", base_t, z))
    # a surface inside the linear part of the gain: s_2 = x_hat_2 - c_2 within m_bar
    z = np.array(states[1][2] if len(states) > 1 else w.z0, dtype=np.float64)
    xh = z[idx["x_hat"]].copy()
    cf = z[idx["c_filter"]]
    xh[:, 1] = cf[:, 1] + 0.5 * float(p["m_bar"]) * np.array([1.0, -1.0])[:N]
    z[idx["x_hat"].ravel()] = xh.ravel()
    states.append(("s_2 inside |s| <= m_bar", states[1][1] if len(states) > 1 else 0.0, z))
    return states


def _bench_rhs(peer: NumbaPeer, n_evals: int = 20000) -> dict:
    """us per RHS evaluation in a compiled loop, parameters as arrays vs baked in as constants."""
    out = {}
    z = peer.z0.copy()
    for label, loop in (("args", _loop_args), ("constants", None)):
        if loop is None:
            loop = _make_const_loop(peer.rhs)
            t0 = time.perf_counter()
            loop(z.copy(), 10)
            out["compile_s_constants"] = time.perf_counter() - t0
            best = min(_timeit(lambda: loop(z.copy(), n_evals)) for _ in range(3))
        else:
            loop(z.copy(), 10, *peer.args)
            best = min(_timeit(lambda: loop(z.copy(), n_evals, *peer.args)) for _ in range(3))
        out[f"us_per_eval_{label}"] = best / n_evals * 1e6
    return out


def _timeit(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


@njit(cache=True, error_model="numpy")
def _loop_args(z, n, PS, PM, PJ, CENT, PP, ORD, FL):
    out = np.empty_like(z)
    for i in range(n):  # chained tiny Euler steps: nothing can be hoisted
        rhs_impl(i * 1e-7, z, out, PS, PM, PJ, CENT, PP, ORD, FL)
        for r in range(z.shape[0]):
            z[r] += 1e-12 * out[r]
    return z


def _make_const_loop(rhs):
    @njit(error_model="numpy")
    def loop(z, n):
        out = np.empty_like(z)
        for i in range(n):
            rhs(i * 1e-7, z, out)
            for r in range(z.shape[0]):
                z[r] += 1e-12 * out[r]
        return z

    return loop


def main(argv=None) -> int:
    import argparse
    import json

    from .common import make_workload

    ap = argparse.ArgumentParser(prog="python -m benchmarks.numba_peer", description="check and time the numba peer")
    ap.add_argument("--example", default="ex1-feasible")
    ap.add_argument("--horizon", type=float, default=0.5)
    a = ap.parse_args(argv)
    w = make_workload(a.example, a.horizon)
    t0 = time.perf_counter()
    peer = NumbaPeer(w)
    out = np.empty(peer.n)
    peer.rhs_args(0.0, peer.z0, out)
    print(f"peer: {peer.n} states ({', '.join(n for n, _, _ in peer.layout)}), filters {peer.filters}, "
          f"first call incl. compile/cache load {time.perf_counter() - t0:.1f} s")
    for label, t, zc in check_states(w, peer):
        res = compare_rhs(peer, t, zc)
        worst = max(res.items(), key=lambda kv: kv[1]["rel"])
        print(f"  {label}: worst leaf {worst[0]} rel {worst[1]['rel']:.2e} (ctrljax's own one-ulp spread "
              f"{worst[1]['ulp_rel']:.2e})")
    ys, st = peer.solve_rk()
    print("rk:", json.dumps(st))
    print("rhs timing:", json.dumps(_bench_rhs(peer)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
