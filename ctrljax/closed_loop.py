"""The closed loop: plant (1) + hysteresis (2) + observer (7) + controller (29)-(59),
as one state PyTree and one vector field ``(t, y, params)`` for diffrax.

Only y = x_{m,1} of the plant reaches the controller. The hysteresis (2) has two formulations
(``Options.hysteresis``):

- ``"closed-form"`` (default): u is the closed form (3) evaluated from a memory point
  (v_mem, u_mem) = (v, u) at the start of the current solver step, u = H(v; v_mem, u_mem)
  (``backlash_from_memory``); :class:`MemoryRefresh` moves the memory point after every
  accepted step. The vector field then needs no dv/dt. Exact for inputs that are monotone over
  each step, i.e. it converges to (2) as the steps shrink.
- ``"rate"``: u is an ODE state driven by (2), du/dt = rho |dv/dt| (c v - u) + D dv/dt, with
  dv/dt the exact derivative of the control law along the vector field (the law is linearised
  once with ``jax.linearize`` and its tangent is evaluated in the direction of the state
  derivative; the law never reads u, so there is no circularity). The independent second
  formulation, used by the reference runs.

Why two: near e = 0 the control law's sensitivity to y is ~(4 + tau)/(mu_inf^2 varpi c_hat)
(NOTES E5), ~1e6 at the default constants, so dv/dt evaluated at a Runge-Kutta stage amplifies
the stage's rounding and truncation errors by that factor, and the step-size controller, which sees them in
u, takes several times more steps than the rest of the state needs (README "Numerics", the
convergence table). The closed form uses v itself, which is only as sensitive as the state.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _float64  # noqa: F401  (ctrljax computes in float64; README, "Float64")
from .controller import ENERGY_LAWS, ControlTerms, control_law, c_hat_floor_rate, c_hat_rate, observer_nn_terms, step_masks
from .funnel import funnel_bounds, performance_mu
from .hysteresis import backlash_from_memory, backlash_rate
from .observer import observer_rhs
from .padding import select
from .params import Options
from .plant import NonstrictFeedbackPlant

__all__ = ["State", "StateLayout", "FieldArgs", "ClosedLoop", "MemoryRefresh", "BLOWUP_THRESHOLD"]

#: States beyond this magnitude are treated as non-finite (the run has diverged).
BLOWUP_THRESHOLD = 1e8
#: A Runge-Kutta stage state beyond this magnitude makes its step fail (``ClosedLoop.flat_vector_field``):
#: the square of the blow-up threshold, so it never cuts short an accepted step that ends beyond
#: BLOWUP_THRESHOLD (the run stops there with status "non_finite"), and the law's products of a few
#: states stay far from float64's overflow.
STAGE_LIMIT = BLOWUP_THRESHOLD**2

# cost accumulators, per subsystem: int e^2, int |e|, int (e/mu)^2, int v^2
COST_NAMES = ("ISE", "IAE", "ISE_normalised", "control_energy")


class State(eqx.Module):
    """Closed-loop state. Per-step arrays are padded to (N, n_max); padding stays zero."""

    x: jax.Array         # plant state x_{m,j}
    z: jax.Array         # plant-internal states (e.g. LuGre bristles)
    x_hat: jax.Array     # observer state (7)
    W: jax.Array         # NN weights W_{m,j}, (N, n_max, p)
    c_filter: jax.Array  # DSC filter outputs: column j-1 holds c_j, j = 2..n_m (column 0 unused)
    c_hat: jax.Array     # hysteresis-slope estimates, (N,)
    xi: jax.Array        # swapping filter of v (c_hat "swapping" law), (N, n_max)
    zeta: jax.Array      # swapping filter of c_hat v, (N, n_max)
    d_hat: jax.Array     # offset estimate of the least-squares c_hat law, (N,)
    v_lp: jax.Array      # low-passed v of the energy-reading c_hat laws (controller.ENERGY_LAWS), (N,): v - v_lp is v's high-frequency part
    hf_energy: jax.Array # normalised high-frequency energy of v, in [0, 1), (N,) (controller.ENERGY_LAWS)
    c_hat_floor: jax.Array  # the c_hat at which the loop last stopped chattering, (N,) ("funnel-floor" law)
    c_hat_P: jax.Array   # covariance of the least-squares law for (c_hat, d_hat), (N, 2, 2)
    u: jax.Array         # hysteresis outputs u_m, (N,): the ODE state of (2) ("rate"), or u at the
                         # memory point ("closed-form"; the saved trajectories carry u(t) itself)
    v_mem: jax.Array     # hysteresis input at the memory point, (N,) ("closed-form" only)
    cost: jax.Array      # running integrals (N, 4), see COST_NAMES


class ClosedLoop(eqx.Module):
    """Plant + static options. All numbers live in the ``params`` dict passed as ``args``."""

    plant: NonstrictFeedbackPlant
    options: Options = eqx.field(static=True)

    # ---- helpers -------------------------------------------------------------------
    @property
    def orders(self):
        return self.plant.orders

    def reference(self, t, params):
        """(y_d, dy_d/dt), each (N,); the derivative by forward-mode AD."""
        ref = lambda tt: self.plant.reference(tt, params) * params["ref_scale"]
        return jax.jvp(ref, (t,), (jnp.ones_like(t),))

    def initial_error(self, params):
        yd0, _ = self.reference(jnp.asarray(0.0), params)
        return params["x0"][:, 0] - yd0

    def initial_error_sign(self, params):
        """+1 where e(0) >= 0, -1 where e(0) < 0: selects (16) or (17)."""
        if "_e0_sign" in params:  # precomputed by `prepare`
            return params["_e0_sign"]
        return jnp.where(self.initial_error(params) >= 0, 1.0, -1.0)

    def infeasible_start(self, params):
        """|e(0)| >= mu0 for any output (only meaningful with a prescribed-performance controller)."""
        if not self.options.ppc:
            return jnp.asarray(False)
        if "_infeasible" in params:
            return params["_infeasible"]
        return jnp.any(jnp.abs(self.initial_error(params)) >= params["mu0"])

    def prepare(self, params) -> dict:
        """``params`` plus the run's constants, computed once instead of in every vector-field
        evaluation: the plant's derived constants (``with_plant_constants``) and those that depend on
        y_d(0) (the sign of e(0), whether the start is infeasible; piecewise constant in the parameters)."""
        params = self.with_plant_constants(params)
        return dict(params, _e0_sign=self.initial_error_sign(params), _infeasible=self.infeasible_start(params))

    def with_plant_constants(self, params) -> dict:
        """``params`` with the plant's derived constants (``NonstrictFeedbackPlant.constants``) computed
        from them; smooth in the parameters, so a derivative along them must recompute these."""
        return params if self.plant.constants is None else dict(params, **self.plant.constants(params))

    def active_leaves(self) -> tuple:
        """The State leaves the solver integrates under these options; the others keep their
        initial values for the whole run (zero derivative) and are left out of the solver's state."""
        law, rate = self.options.c_hat_law, self.options.hysteresis == "rate"
        names = ["x", "z"] if self.plant.num_internal else ["x"]
        names += ["x_hat", "W", "c_filter"]
        names += [] if law == "fixed" else ["c_hat"]
        names += ["xi", "zeta"] if law in ("swapping", "least-squares") else []
        names += ["d_hat", "c_hat_P"] if law == "least-squares" else []
        names += ["v_lp", "hf_energy"] if law in ENERGY_LAWS else []
        names += ["c_hat_floor"] if law == "funnel-floor" else []
        # u: the ODE state of (2), or (closed form) the memory point that MemoryRefresh moves with v_mem
        names += ["u"] if rate else ["u", "v_mem"]
        return tuple(names + ["cost"])

    def layout(self, y0: State) -> "StateLayout":
        names = self.active_leaves()
        return StateLayout(names=names, shapes=tuple(tuple(getattr(y0, n).shape) for n in names))

    def atol(self, params, layout: "StateLayout"):
        """The solver's absolute tolerance per entry of the flat state: ``options.atol``, or under
        ``tol_scale = "law"`` atol + rtol s for the chatter detector's filters, with s the scale at
        which the c_hat law reads them: kappa_c for the energy E (its dead zone) and 1 for v_lp (v_hf =
        v - v_lp enters q = v_hf^2/(1 + v_hf^2), which bends at |v_hf| = 1). The step-size controller
        then measures their error against atol + rtol (s + |y|) instead of atol + rtol |y|: E is
        ~1e-3 while v is smooth, so with atol alone its error was held to ~1e-11 and set the step.
        Measured: ``python -m benchmarks.step_limits`` (benchmarks/README.md, "What sets the step")."""
        opt = self.options
        if opt.tol_scale == "state" or "hf_energy" not in layout.names:
            return opt.atol
        n = sum(layout.sizes)
        scale = jnp.zeros((n,))
        scale = scale.at[layout.span("hf_energy")].set(jnp.broadcast_to(params["kappa_c"], (len(self.orders),)))
        scale = scale.at[layout.span("v_lp")].set(1.0)
        return opt.atol + opt.rtol * scale

    def field_args(self, params, y0: State) -> "FieldArgs":
        """The ``args`` of ``flat_vector_field`` for ``params = prepare(params)`` and the initial state y0."""
        layout = self.layout(y0)
        return FieldArgs(params=params, template=y0, layout=layout, fallback=layout.pack(y0))

    # ---- control ---------------------------------------------------------------------
    def control(self, t, y: State, params) -> ControlTerms:
        yd, yd_dot = self.reference(t, params)
        return control_law(
            t, y, params, self.orders, self.options, yd, yd_dot, self.initial_error_sign(params)
        )

    # ---- initial state ---------------------------------------------------------------
    def initial_state(self, params) -> State:
        N, n_max = len(self.orders), self.plant.max_order
        p = params["W0"].shape[-1]
        mask = self.step_mask()
        y = State(
            x=params["x0"] * mask,
            z=jnp.zeros((self.plant.num_internal,)),
            x_hat=params["x_hat0"] * mask,
            W=params["W0"] * mask[..., None],
            c_filter=jnp.zeros((N, n_max)),
            c_hat=params["c_hat0"],
            xi=jnp.zeros((N, n_max)),
            # zeta_1(0) = -x_tilde_1(0) cancels the measured part of the observer's free response
            # C e^{At} x_tilde(0) in the swapping identity x_tilde_1 + zeta_1 = c xi_1 + ... (docs/c_hat.md)
            zeta=jnp.zeros((N, n_max)).at[:, 0].set(-(params["x0"][:, 0] - params["x_hat0"][:, 0])),
            d_hat=jnp.zeros((N,)),
            v_lp=jnp.zeros((N,)),
            hf_energy=jnp.zeros((N,)),
            c_hat_floor=jnp.zeros((N,)),
            c_hat_P=jnp.stack([params["gamma_c"], params["gamma_d"]], -1)[:, :, None] * jnp.eye(2),
            u=params["u0"],
            v_mem=jnp.zeros((N,)),
            cost=jnp.zeros((N, len(COST_NAMES))),
        )
        # DSC filters start at their inputs, c_j(0) = alpha_{j-1}(0): alpha_j depends only
        # on c_2..c_j, so n_max - 1 sweeps fix all of them.
        for _ in range(n_max - 1):
            terms = self.control(jnp.asarray(0.0), y, params)
            c0 = jnp.concatenate([jnp.zeros((N, 1)), terms.alpha[:, :-1]], axis=1) * mask
            y = eqx.tree_at(lambda s: s.c_filter, y, c0.at[:, 0].set(0.0))
        # the hysteresis memory starts at (v(0), u(0))
        v0 = self.control(jnp.asarray(0.0), y, params).v
        return eqx.tree_at(lambda s: s.v_mem, y, v0)

    def step_mask(self):
        """1.0 where step j of subsystem m exists, 0.0 on the padding, (N, n_max)."""
        return jnp.asarray(step_masks(self.orders, self.plant.max_order)[0], dtype=float)

    # ---- vector field ----------------------------------------------------------------
    def control_rate(self, t, y: State, params):
        """(control terms, dv/dt, state derivative without du/dt): dv/dt is the exact
        directional derivative of the control law along the vector field (forward-mode AD)."""
        terms, control_tangent = jax.linearize(lambda tt, yy: self.control(tt, yy, params), t, y)
        y_u = eqx.tree_at(lambda s: s.u, y, self.hysteresis_output(t, y, params, terms.v))  # u(t) in either form
        dy = self._rates_without_u(t, y_u, params, terms)
        v_dot = control_tangent(jnp.ones_like(t), dy).v
        return terms, v_dot, dy

    def hysteresis_output(self, t, y: State, params, v=None):
        """u(t) reaching the plant: the state of (2) ("rate"), or (3) from the memory point."""
        if self.options.hysteresis == "rate":
            return y.u
        if v is None:
            v = self.control(t, y, params).v
        return backlash_from_memory(v, y.v_mem, y.u, params["rho"], params["c"], params["D"])  # (3)

    def refresh_memory(self, t, y: State, params, v=None) -> State:
        """Move the hysteresis memory point to (v(t), u(t)) ("closed-form"; identity for "rate");
        ``v``: the control v(t, y) where the caller has it already."""
        if self.options.hysteresis == "rate":
            return y
        v = self.control(t, y, params).v if v is None else v
        u = self.hysteresis_output(t, y, params, v)
        return eqx.tree_at(lambda s: (s.u, s.v_mem), y, (u, v))

    def with_hysteresis_output(self, ts, ys: State, params) -> State:
        """Saved states with ``u`` replaced by u(t) (vmapped over the leading time axis)."""
        if self.options.hysteresis == "rate":
            return ys
        u = jax.vmap(lambda t, y: self.hysteresis_output(t, y, params))(ts, ys)
        return eqx.tree_at(lambda s: s.u, ys, u)

    def vector_field(self, t, y: State, params) -> State:
        """dy/dt of the closed loop (zero for an infeasible start, which is a status, not a run)."""
        frozen = self.infeasible_start(params)
        return jax.tree_util.tree_map(lambda a: jnp.where(frozen, 0.0, a), self._rates(t, y, params))

    def flat_vector_field(self, t, z, args):
        """The vector field on the solver's flat state; ``args`` is a :class:`FieldArgs` (``field_args``).

        A trial step far too long for this stiff loop (the first one from ``dt0``, or one after a
        large step-size increase) can carry a stage state to inf or nan. The step is rejected, but
        reverse-mode AD still differentiates the vector field at that stage: its cotangent is zero,
        and zero times the inf partials of the law there is nan, which then reaches every gradient
        (measured: ``jax.grad`` through ``RecursiveCheckpointAdjoint`` was nan on the rate form (2)
        at any horizon). So a stage state that no accepted step can continue from (beyond
        ``STAGE_LIMIT`` or non-finite; the cost integrals, which the law never reads, excepted) is
        replaced by y0 (``args.fallback``) before the law is evaluated, and its derivative is set to nan: diffrax's
        step-size controller reads a nan step as one into a region where the vector field is not
        defined (error inf, scale from y0) and shrinks the step by its ``factormin``. (An inf
        derivative is not that: an inf candidate makes the error scale inf/inf = nan, and the next
        step size nan, which stalled a Tsit5 run at max_steps, measured.)"""
        params, template, layout, fallback = args
        usable = jnp.all(jnp.abs(layout.without_cost(z)) < STAGE_LIMIT)  # False for nan / inf
        y = layout.unpack(select(usable, z, fallback), template)
        # an unusable stage: nan; an infeasible start (a status, not a run): zero
        frozen = self.infeasible_start(params)
        return select(usable & ~frozen, layout.pack(self._rates(t, y, params)), select(frozen, 0.0, jnp.nan))

    def _rates(self, t, y: State, params) -> State:
        if self.options.hysteresis == "rate":
            terms, v_dot, dy = self.control_rate(t, y, params)
            du = backlash_rate(terms.v, v_dot, y.u, params["rho"], params["c"], params["D"])  # (2)
            dy = eqx.tree_at(lambda s: s.u, dy, du)
        else:
            terms = self.control(t, y, params)
            u = self.hysteresis_output(t, y, params, terms.v)  # (3)
            dy = self._rates_without_u(t, eqx.tree_at(lambda s: s.u, y, u), params, terms)
        return dy

    def _rates_without_u(self, t, y: State, params, terms: ControlTerms) -> State:
        dx, dz = self.plant.dynamics(t, y.x, y.u, y.z, params)
        exists, last = step_masks(self.orders, self.plant.max_order)
        c_eff = terms.c_eff
        nn = observer_nn_terms(y, params, self.orders, terms.rbf_sq)
        dx_hat = observer_rhs(y.x_hat, y.x[:, 0], c_eff * terms.v, nn, params["l"], exists, last)  # (7)
        e = terms.e
        F = e / terms.mu  # the funnel use: read by the funnel-balance law and integrated as (e/mu)^2
        dc_hat, dd_hat, dP = c_hat_rate(y, params, terms, self.orders, self.options, funnel_use=F)
        law = self.options.c_hat_law
        zeros = jnp.zeros_like
        # the energy laws (ENERGY_LAWS): v_lp low-passes v at omega_c; hf_energy averages
        # q = v_hf^2/(1 + v_hf^2), v_hf = v - v_lp, at the same rate (both held constant under the other laws)
        if law in ENERGY_LAWS:
            v_hf = terms.v - y.v_lp
            v_hf2 = v_hf**2
            dv_lp = params["omega_c"] * v_hf
            d_energy = params["omega_c"] * (v_hf2 / (1.0 + v_hf2) - y.hf_energy)
        else:
            dv_lp, d_energy = zeros(y.v_lp), zeros(y.hf_energy)
        # swapping filters of the c_hat law: dxi/dt = A xi + e_n v, dzeta/dt = A zeta + e_n c_hat v,
        # A the observer matrix of (7) (observer_rhs with y = 0 and no NN term is exactly A xi + e_n w)
        if law in ("swapping", "least-squares"):
            dxi = observer_rhs(y.xi, 0.0, terms.v, 0.0, params["l"], exists, last)
            dzeta = observer_rhs(y.zeta, 0.0, c_eff * terms.v, 0.0, params["l"], exists, last)
        else:
            dxi, dzeta = zeros(y.xi), zeros(y.zeta)
        dcost = jnp.stack([e**2, jnp.abs(e), F**2, terms.v**2], axis=1)
        return State(
            x=dx,
            z=dz,
            x_hat=dx_hat,
            W=terms.W_dot,
            c_filter=terms.c_filter_dot,
            c_hat=dc_hat,
            xi=dxi,
            zeta=dzeta,
            d_hat=dd_hat,
            v_lp=dv_lp,
            hf_energy=d_energy,
            c_hat_floor=c_hat_floor_rate(y, params, self.options),
            c_hat_P=dP,
            u=zeros(y.u),
            v_mem=zeros(y.v_mem),
            cost=dcost,
        )

    # ---- run-time checks used as diffrax events ------------------------------------------
    def funnel_margin(self, t, y: State, params):
        """min over outputs of the distance to the funnel, normalised by mu (> 0 inside)."""
        if not self.options.ppc:
            return jnp.asarray(1.0)
        e = y.x[:, 0] - self.reference(t, params)[0]
        upper, lower, _, _ = funnel_bounds(
            t, self.initial_error_sign(params), params["mu0"], params["mu_inf"], params["a"], params["k"]
        )
        mu, _ = performance_mu(t, params["mu0"], params["mu_inf"], params["a"])
        margin = jnp.min(jnp.minimum(upper - e, e - lower) / mu)
        return jnp.where(self.infeasible_start(params), 1.0, margin)

    def diverged(self, t, y: State, params):
        """|e| beyond e_max: the loop has lost the reference (mostly for LF-DSC, which has no funnel)."""
        e = y.x[:, 0] - self.reference(t, params)[0]
        return jnp.any(jnp.abs(e) > self.options.e_max)

    @staticmethod
    def flat_blown_up(z, layout: "StateLayout"):
        """On the solver's flat state: a non-finite or huge entry in any integrated leaf but the cost
        integrals (which may grow large in a long, poor run). One reduction over the flat array
        instead of one per State leaf, inside every step's event check."""
        a = layout.without_cost(z)
        return jnp.any(~jnp.isfinite(a) | (jnp.abs(a) > BLOWUP_THRESHOLD))


class StateLayout(eqx.Module):
    """The solver's flat state: the active State leaves (``ClosedLoop.active_leaves``), raveled and
    concatenated once, so every Runge-Kutta stage combination is one array operation."""

    names: tuple = eqx.field(static=True)
    shapes: tuple = eqx.field(static=True)

    @property
    def sizes(self):
        return tuple(int(np.prod(shape, dtype=int)) for shape in self.shapes)

    def span(self, name) -> slice:
        k = self.names.index(name)
        start = sum(self.sizes[:k])
        return slice(start, start + self.sizes[k])

    def pack(self, y: State) -> jax.Array:
        return jnp.concatenate([jnp.ravel(getattr(y, n)) for n in self.names])

    def without_cost(self, z) -> jax.Array:
        """The entries of ``z`` the control law reads: every active leaf but the cost integrals,
        which ``ClosedLoop.active_leaves`` puts last."""
        return z[: self.span("cost").start]

    def unpack(self, z, template: State) -> State:
        """``template`` (the initial state) with the active leaves read from ``z``."""
        leaves = {f: getattr(template, f) for f in template.__dataclass_fields__}
        start = 0
        for name, shape, size in zip(self.names, self.shapes, self.sizes):
            leaves[name] = z[start:start + size].reshape(shape)
            start += size
        return State(**leaves)


class FieldArgs(NamedTuple):
    """The ``args`` of ``ClosedLoop.flat_vector_field``, of the solve's events and of ``MemoryRefresh``
    (``ClosedLoop.field_args``)."""

    params: dict          # ClosedLoop.prepare(params)
    template: State       # y0: the leaves the solver does not integrate are read from it
    layout: StateLayout   # the solver's flat state
    fallback: jax.Array   # layout.pack(y0): what the stage guard evaluates the law at instead of an unusable stage


def _ulp(z):
    """The spacing of float64 at each entry of z."""
    return jnp.abs(jnp.nextafter(z, jnp.inf) - z)


def _alternating_signs(n):
    """+1, -1, +1, ... (n entries): the signs of a rounding-sized tangent, mixed as rounding errors are."""
    return jnp.where(jnp.arange(n) % 2 == 0, 1.0, -1.0)


class MemoryRefresh(diffrax.AbstractAdaptiveSolver, diffrax.AbstractWrappedSolver):
    """Wraps a diffrax solver; after each step, moves the hysteresis memory point of the
    closed form (3) to the step's end (``ClosedLoop.refresh_memory``).

    It runs on the flat state of ``ClosedLoop.flat_vector_field`` (``args``: a :class:`FieldArgs`).
    Inside a step the memory leaves have zero derivative, so the wrapped solver, its error
    estimate and its dense output see a fixed memory point; a rejected step is discarded with
    its refresh. At the step's end u = H(v; old memory) equals u of the new memory point, so the
    first-same-as-last stage of the wrapped solver stays valid.

    Turning points. (3) from the step's start is exact only if v is monotone over the step. If v
    turns back inside it, by an overshoot delta beyond the interval between v(t0) and v(t1), the
    true u differs from the computed one by 2 rho |h| delta to first order (h = u - c v the
    hysteresis memory: the branch slope D -+ rho h of (2) is taken one way instead of both). The
    wrapper samples v on the step's dense output at ``probes`` interior points, estimates delta,
    and reports 2 rho |h| delta as the error of u, so the step-size controller shrinks the steps
    that contain a turning point until that error is within tolerance, as it would for any
    other local error.

    Rounding. v is far more sensitive to the state than the state is to its last bits (near e = 0;
    measured in ex2's first burst, stop 34: dv/dy ~ -6e6), so v evaluated at the probe states jitters
    by about sum_i |dv/dz_i| ulp(z_i) (6e-10 there), whatever the step. An overshoot at that level is not a
    turning point that a shorter step would resolve: counted, it rejected every step down to a few
    ulps of t, and a run ended ``solver_failed`` by the stall check (tests/test_closed_loop.py,
    ``benchmarks/perturbations.py``). So the overshoot counts only where it exceeds twice that noise,
    estimated at the step's end by one forward-mode derivative of v along the state's ulps with
    alternating signs (rounding errors have mixed signs; where one state dominates, as y does, the
    sign pattern does not matter).
    """

    solver: diffrax.AbstractSolver
    loop: "ClosedLoop"
    probes: tuple = eqx.field(static=True, default=(0.25, 0.5, 0.75))

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def scan_kind(self):
        # diffrax reads (and, if None, edits) `scan_kind` of Runge-Kutta solvers; solve_closed_loop
        # sets it on the wrapped solver, so it is never None here
        return self.solver.scan_kind

    @property
    def interpolation_cls(self):
        return self.solver.interpolation_cls

    @property
    def root_finder(self):
        # diffrax treats a wrapper of an implicit solver as implicit and sets the tolerances of
        # its root finder (`eqx.tree_at` through this property reaches the wrapped solver's)
        return self.solver.root_finder

    @property
    def term_compatible_contr_kwargs(self):
        return self.solver.term_compatible_contr_kwargs

    def order(self, terms):
        return self.solver.order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def init(self, terms, t0, t1, y0, args):
        return self.solver.init(terms, t0, t1, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        y1, y_error, dense_info, solver_state, result = self.solver.step(
            terms, t0, t1, y0, args, solver_state, made_jump
        )
        params, template, layout = args.params, args.template, args.layout
        unpack = lambda z: layout.unpack(z, template)
        # v at the step's end, and its rounding noise (below) as the derivative of v along the state's
        # ulps with alternating signs: one forward-mode evaluation gives both. The noise is a threshold,
        # not a quantity to differentiate: its tangent is built from stopped inputs, and it is stopped
        v1, noise = jax.jvp(lambda zz: self.loop.control(t1, unpack(zz), params).v, (y1,),
                            (_alternating_signs(y1.shape[0]) * _ulp(jax.lax.stop_gradient(y1)),))
        noise = jax.lax.stop_gradient(jnp.abs(noise))
        s0, s1 = unpack(y0), self.loop.refresh_memory(t1, unpack(y1), params, v=v1)
        y1 = y1.at[layout.span("u")].set(s1.u).at[layout.span("v_mem")].set(s1.v_mem)
        # turning points inside the step: overshoot of v beyond [v(t0), v(t1)] on the dense output
        interp = self.solver.interpolation_cls(t0=t0, t1=t1, **dense_info)
        t_probe = t0 + (t1 - t0) * jnp.asarray(self.probes)
        v_probe = jax.vmap(lambda t: self.loop.control(t, unpack(interp.evaluate(t)), params).v)(t_probe)
        lo, hi = jnp.minimum(s0.v_mem, s1.v_mem), jnp.maximum(s0.v_mem, s1.v_mem)
        overshoot = jnp.max(jnp.maximum(jnp.maximum(v_probe - hi, lo - v_probe), 0.0), axis=0)
        # an overshoot within the rounding noise of v is not a turning point: v's sensitivity to the
        # state (~1e6 to y near e = 0) turns the last bits of the probe states into a jitter of v that
        # does not shrink with the step, so counting it traps the step size at a few ulps of t
        overshoot = jnp.where(overshoot > 2.0 * noise, overshoot, 0.0)
        h_mem = s0.u - params["c"] * s0.v_mem
        u_error = 2.0 * params["rho"] * jnp.abs(h_mem) * overshoot
        y_error = y_error.at[layout.span("u")].set(u_error)
        return y1, y_error, dense_info, solver_state, result

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)
