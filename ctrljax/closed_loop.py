"""The closed loop: plant (1) + hysteresis (2) + observer (7) + controller (29)-(59),
as one state PyTree and one vector field ``(t, y, params)`` for diffrax.

Only y = x_{m,1} of the plant reaches the controller. The hysteresis input rate dv/dt is the
exact derivative of the control law along the vector field: the law is linearised once
(``jax.linearize``) and its tangent is evaluated in the direction of the state derivative
(the law never reads u, so that derivative does not depend on du/dt).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .controller import ControlTerms, control_law, c_hat_rate, observer_nn_terms
from .funnel import funnel_bounds, performance_mu
from .hysteresis import backlash_rate
from .observer import observer_rhs
from .params import Options
from .plant import NonstrictFeedbackPlant

__all__ = ["State", "ClosedLoop", "BLOWUP_THRESHOLD"]

#: States beyond this magnitude are treated as non-finite (the run has diverged).
BLOWUP_THRESHOLD = 1e8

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
    u: jax.Array         # hysteresis outputs u_m, (N,)
    cost: jax.Array      # running integrals (N, 4), see COST_NAMES


class ClosedLoop(eqx.Module):
    """Plant + static options. All numbers live in the ``params`` dict passed as ``args``."""

    plant: NonstrictFeedbackPlant
    options: Options = eqx.field(static=True)

    # ---- helpers -------------------------------------------------------------------
    @property
    def orders(self):
        return self.plant.orders

    def split(self, x):
        return tuple(x[m, :n] for m, n in enumerate(self.orders))

    def pad(self, parts):
        n_max = self.plant.max_order
        return jnp.stack([jnp.pad(p, (0, n_max - p.shape[0])) for p in parts])

    def reference(self, t, params):
        """(y_d, dy_d/dt), each (N,); the derivative by forward-mode AD."""
        ref = lambda tt: self.plant.reference(tt, params) * params["ref_scale"]
        return jax.jvp(ref, (t,), (jnp.ones_like(t),))

    def initial_error(self, params):
        yd0, _ = self.reference(jnp.asarray(0.0), params)
        return params["x0"][:, 0] - yd0

    def initial_error_sign(self, params):
        """+1 where e(0) >= 0, -1 where e(0) < 0: selects (16) or (17)."""
        return jnp.where(self.initial_error(params) >= 0, 1.0, -1.0)

    def infeasible_start(self, params):
        """|e(0)| >= mu0 for any output (only meaningful with a prescribed-performance controller)."""
        if not self.options.ppc:
            return jnp.asarray(False)
        return jnp.any(jnp.abs(self.initial_error(params)) >= params["mu0"])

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
            zeta=jnp.zeros((N, n_max)),
            u=params["u0"],
            cost=jnp.zeros((N, len(COST_NAMES))),
        )
        # DSC filters start at their inputs, c_j(0) = alpha_{j-1}(0): alpha_j depends only
        # on c_2..c_j, so n_max - 1 sweeps fix all of them.
        for _ in range(n_max - 1):
            terms = self.control(jnp.asarray(0.0), y, params)
            c0 = jnp.concatenate([jnp.zeros((N, 1)), terms.alpha[:, :-1]], axis=1) * mask
            y = eqx.tree_at(lambda s: s.c_filter, y, c0.at[:, 0].set(0.0))
        return y

    def step_mask(self):
        n_max = self.plant.max_order
        return jnp.asarray([[1.0 if j < n else 0.0 for j in range(n_max)] for n in self.orders])

    # ---- vector field ----------------------------------------------------------------
    def control_rate(self, t, y: State, params):
        """(control terms, dv/dt, state derivative without du/dt): dv/dt is the exact
        directional derivative of the control law along the vector field (forward-mode AD)."""
        terms, control_tangent = jax.linearize(lambda tt, yy: self.control(tt, yy, params), t, y)
        dy = self._rates_without_u(t, y, params, terms)
        v_dot = control_tangent(jnp.ones_like(t), dy).v
        return terms, v_dot, dy

    def vector_field(self, t, y: State, params) -> State:
        terms, v_dot, dy = self.control_rate(t, y, params)
        du = backlash_rate(terms.v, v_dot, y.u, params["rho"], params["c"], params["D"])  # (2)
        dy = eqx.tree_at(lambda s: s.u, dy, du)
        frozen = self.infeasible_start(params)
        return jax.tree_util.tree_map(lambda a: jnp.where(frozen, 0.0, a), dy)

    def _rates_without_u(self, t, y: State, params, terms: ControlTerms) -> State:
        xs = self.split(y.x)
        dxs, dz = self.plant.dynamics(t, xs, y.u, y.z, params)
        dx = self.pad(dxs)
        nn = observer_nn_terms(y, params, self.orders)
        c_eff = jnp.maximum(y.c_hat, params["c_hat_min"])
        dx_hat = self.pad(
            [
                observer_rhs(y.x_hat[m, :n], y.x[m, 0], c_eff[m] * terms.v[m], nn[m], params["l"][m, :n])
                for m, n in enumerate(self.orders)
            ]
        )
        dc_hat = c_hat_rate(y, params, terms, self.orders, self.options)
        # swapping filters of the c_hat law: dxi/dt = A xi + e_n v, dzeta/dt = A zeta + e_n c_hat v,
        # A the observer matrix of (7) (observer_rhs with y = 0 and no NN term is exactly A xi + e_n w)
        dxi = self.pad(
            [observer_rhs(y.xi[m, :n], 0.0, terms.v[m], 0.0, params["l"][m, :n]) for m, n in enumerate(self.orders)]
        )
        dzeta = self.pad(
            [
                observer_rhs(y.zeta[m, :n], 0.0, c_eff[m] * terms.v[m], 0.0, params["l"][m, :n])
                for m, n in enumerate(self.orders)
            ]
        )
        mu, _ = performance_mu(t, params["mu0"], params["mu_inf"], params["a"])
        e = terms.e
        dcost = jnp.stack([e**2, jnp.abs(e), (e / mu) ** 2, terms.v**2], axis=1)
        return State(
            x=dx,
            z=dz,
            x_hat=dx_hat,
            W=terms.W_dot,
            c_filter=terms.c_filter_dot,
            c_hat=dc_hat,
            xi=dxi,
            zeta=dzeta,
            u=jnp.zeros_like(y.u),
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

    def blown_up(self, t, y: State, params):
        leaves = [y.x, y.x_hat, y.W, y.c_filter, y.c_hat, y.u, y.z, y.xi, y.zeta]
        bad = [jnp.any(~jnp.isfinite(a)) | jnp.any(jnp.abs(a) > BLOWUP_THRESHOLD) for a in leaves]
        return jnp.any(jnp.stack(bad))
