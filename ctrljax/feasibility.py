"""Reference feasibility (NOTES E6): does a bounded internal state exist that tracks y_d exactly?

For plants whose subsystems all have order 2, exact tracking x_{m,1} = y_{m,d}(t) requires the
second states z_m = x_{m,2} to solve, for all m at once,

    G(z, t) = z - (dy_{m,d}/dt - f_{m,1}(X) - d_{m,1}(t)) = 0,   X = [(y_{1,d}, z_1), ..., (y_{N,d}, z_N)]

(from the first row of (1)). Starting from the solution at t = 0, the branch is continued in t
(tangent predictor dz/dt = -G_z^{-1} G_t, Newton corrector, step halving). Where det G_z
passes through zero the branch folds: beyond it no nearby bounded internal state tracks y_d and
the control authority of x_{m,2} over y_m is lost. Plant-internal states (friction) are held at 0:
they do not enter f_{m,1} in the examples.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config
from .io import atomic_write_text
from .params import ParameterError

__all__ = ["FeasibilityReport", "reference_feasibility"]


@dataclass
class FeasibilityReport:
    example: str
    horizon: float
    t: np.ndarray          # times reached along the branch
    z: np.ndarray          # (T, N) internal states x_{m,2} along the branch
    det: np.ndarray        # det G_z
    cond: np.ndarray       # condition number of G_z
    fold_time: Optional[float]
    trackable: bool
    reason: str

    def summary(self) -> str:
        lines = [f"reference feasibility for {self.example} over [0, {self.horizon:g}] s:"]
        if self.trackable:
            lines.append(
                f"  trackable: the exact-tracking state stays regular (min |det G_z| = {np.min(np.abs(self.det)):.3g}, "
                f"max cond = {np.max(self.cond):.3g}, max |x_2| = {np.max(np.abs(self.z)):.3g})"
            )
        else:
            lines.append(f"  NOT trackable: {self.reason}")
            lines.append(
                f"  last regular point t = {self.t[-1]:.4f} s: det G_z = {self.det[-1]:.3g}, cond = {self.cond[-1]:.3g}, "
                f"x_2 = {np.round(self.z[-1], 4).tolist()}"
            )
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "example": self.example,
            "horizon": self.horizon,
            "trackable": self.trackable,
            "fold_time": self.fold_time,
            "reason": self.reason,
            "min_abs_det": float(np.min(np.abs(self.det))),
            "max_cond": float(np.max(self.cond)),
            "t_last": float(self.t[-1]),
        }

    def save(self, directory) -> None:
        directory = Path(directory)
        atomic_write_text(directory / "feasibility.json", json.dumps(self.to_dict(), indent=2) + "\n")
        from .plots import plot_feasibility

        plot_feasibility(self, directory / "feasibility.png")


def _residual_fn(cfg: Config):
    plant = cfg.example.plant
    if any(n != 2 for n in plant.orders):
        raise ParameterError(
            f"example {cfg.example.name!r} has orders {plant.orders}: reference_feasibility handles order-2 "
            "subsystems only (higher orders make the exact-tracking condition a differential-algebraic system)"
        )
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    ref = lambda t: plant.reference(t, params) * params["ref_scale"]
    z_internal = jnp.zeros((plant.num_internal,))

    def G(z, t):
        yd, yd_dot = jax.jvp(ref, (t,), (jnp.ones_like(t),))
        xs = tuple(jnp.stack([yd[m], z[m]]) for m in range(len(plant.orders)))
        f = plant.f(t, xs, z_internal, params)
        d = plant.d(t, params) if plant.d is not None else [jnp.zeros(2) for _ in xs]
        return z - jnp.stack([yd_dot[m] - f[m][0] - d[m][0] for m in range(len(xs))])

    G_jit = jax.jit(G)
    Gz = jax.jit(jax.jacfwd(G, argnums=0))
    Gt = jax.jit(jax.jacfwd(G, argnums=1))
    return G_jit, Gz, Gt, ref


def reference_feasibility(cfg: Config, t1: float = 20.0, dt: float = 0.01, dt_min: float = 1e-7) -> FeasibilityReport:
    """Continue the exact-tracking internal state along the reference over [0, t1]."""
    G, Gz, Gt, ref = _residual_fn(cfg)
    N = cfg.example.plant.num_subsystems
    # initial point: Newton from z = dy_d/dt(0)
    _, yd_dot0 = jax.jvp(ref, (jnp.asarray(0.0),), (jnp.asarray(1.0),))
    z, ok = _newton(G, Gz, np.asarray(yd_dot0, dtype=float), 0.0)
    if not ok:
        raise ParameterError(f"example {cfg.example.name!r}: no exact-tracking state found at t = 0")
    ts, zs, dets, conds = [0.0], [z], [], []
    J = np.asarray(Gz(jnp.asarray(z), 0.0))
    dets.append(float(np.linalg.det(J)))
    conds.append(float(np.linalg.cond(J)))
    t, h = 0.0, dt
    reason, fold_time = "", None
    while t < t1 - 1e-12:
        h = min(h, t1 - t)
        J = np.asarray(Gz(jnp.asarray(z), t))
        dz_dt = -np.linalg.solve(J, np.asarray(Gt(jnp.asarray(z), t)))
        z_new, ok = _newton(G, Gz, z + h * dz_dt, t + h)
        if ok:
            J_new = np.asarray(Gz(jnp.asarray(z_new), t + h))
            det_new = float(np.linalg.det(J_new))
            if np.sign(det_new) != np.sign(dets[-1]) or np.linalg.norm(z_new - z) > 0.5:
                ok = False  # jumped over the fold or onto another branch
        if not ok:
            h *= 0.5
            if h < dt_min:
                fold_time = t
                reason = (
                    f"the exact-tracking branch folds at t ~ {t:.4f} s (det G_z -> {dets[-1]:.2e}); "
                    "beyond it no nearby bounded internal state tracks the reference"
                )
                break
            continue
        t, z = t + h, z_new
        ts.append(t)
        zs.append(z)
        dets.append(det_new)
        conds.append(float(np.linalg.cond(J_new)))
        h = min(dt, 2 * h)
    trackable = fold_time is None
    return FeasibilityReport(
        example=cfg.example.name,
        horizon=float(t1),
        t=np.asarray(ts),
        z=np.asarray(zs).reshape(-1, N),
        det=np.asarray(dets),
        cond=np.asarray(conds),
        fold_time=fold_time,
        trackable=trackable,
        reason=reason,
    )


def _newton(G, Gz, z0, t, tol=1e-12, max_iter=30):
    z = np.asarray(z0, dtype=float)
    for _ in range(max_iter):
        r = np.asarray(G(jnp.asarray(z), t))
        if not np.all(np.isfinite(r)):
            return z, False
        if np.max(np.abs(r)) < tol:
            return z, True
        J = np.asarray(Gz(jnp.asarray(z), t))
        try:
            z = z - np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            return z, False
    r = np.asarray(G(jnp.asarray(z), t))
    return z, bool(np.max(np.abs(r)) < 1e-9)
