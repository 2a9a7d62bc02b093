"""The contenders of issue 6, each returning the raveled state on the workload's save grid.

1. ``scipy.integrate.solve_ivp`` (RK45, LSODA) calling the jitted flat vector field, one run at a time;
2. python-control ``input_output_response`` with the same vector field as the update function;
3. ctrljax ``solve_closed_loop``, one run at a time (jitted);
4. ctrljax vmapped over a batch of parameter sets (see ``run.py``).

Every contender uses the workload's rtol/atol and the same vector field ``ClosedLoop.vector_field``.
"""

from __future__ import annotations

import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

import ctrljax

from .common import Stopwatch, Workload, flat_vector_field, workload_key

__all__ = ["ScipyContender", "ControlContender", "CtrljaxSingle", "ravel_trajectory"]


def ravel_trajectory(ys) -> np.ndarray:
    """State PyTree with a leading time axis -> (T, n) numpy array (same order as ravel_pytree)."""
    return np.asarray(jax.vmap(lambda y: ravel_pytree(y)[0])(ys))


class _Counted:
    """Wraps the jitted f(t, z) for Python callers and counts its evaluations."""

    def __init__(self, f):
        self.f = f
        self.calls = 0

    def __call__(self, t, z):
        self.calls += 1
        return np.asarray(self.f(np.float64(t), np.asarray(z, dtype=np.float64)))


class ScipyContender:
    """``solve_ivp(method)`` on the jitted flat vector field (params baked in as constants)."""

    def __init__(self, w: Workload, method: str = "RK45"):
        self.w = w
        self.method = method
        self.f = flat_vector_field(w)
        t0 = time.perf_counter()
        _Counted(self.f)(0.0, w.z0)  # compile once, outside the timed runs
        self.compile_s = time.perf_counter() - t0

    @property
    def name(self) -> str:
        return f"solve_ivp {self.method}"

    def run(self):
        w = self.w
        fc = _Counted(self.f)
        ts = np.asarray(w.ts)
        sol = solve_ivp(fc, (0.0, float(ts[-1])), w.z0, method=self.method, t_eval=ts, rtol=w.rtol, atol=w.atol)
        if not sol.success:
            raise RuntimeError(f"{self.name} failed: {sol.message}")
        stats = {"nfev": int(sol.nfev), "njev": int(getattr(sol, "njev", 0) or 0), "calls": fc.calls}
        # solve_ivp does not report accepted steps; RK45 makes 6 evaluations per step (FSAL)
        if self.method == "RK45":
            stats["steps"] = int(round((sol.nfev - 2) / 6))
        return sol.y.T, stats


class ControlContender:
    """python-control ``nlsys`` + ``input_output_response`` (it calls solve_ivp RK45 underneath)."""

    name = "python-control input_output_response"

    def __init__(self, w: Workload):
        import control

        self.w = w
        self.f = flat_vector_field(w)
        _Counted(self.f)(0.0, w.z0)
        n = w.z0.shape[0]
        self._fc = None

        def updfcn(t, x, u, params):
            return self._fc(t, x)

        self.sys = control.nlsys(updfcn, None, inputs=0, states=n, outputs=n, name="closed_loop")
        self.control = control

    def run(self):
        w = self.w
        self._fc = _Counted(self.f)
        ts = np.asarray(w.ts)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            resp = self.control.input_output_response(
                self.sys,
                timepts=ts,
                initial_state=w.z0,
                solve_ivp_method="RK45",
                solve_ivp_kwargs={"rtol": w.rtol, "atol": w.atol},
            )
        x = np.asarray(resp.states)
        return x.T, {"nfev": self._fc.calls, "calls": self._fc.calls}


_SINGLE_CACHE: dict = {}


class CtrljaxSingle:
    """ctrljax ``solve_closed_loop`` jitted once (params are arguments), called one run at a time.
    The compiled function is cached per workload (the CI test and the smoke run share it)."""

    name = "ctrljax (one run)"

    def __init__(self, w: Workload):
        self.w = w
        key = workload_key(w)
        if key not in _SINGLE_CACHE:
            loop, ts = w.loop, w.ts
            fn = jax.jit(lambda p: ctrljax.solve_closed_loop(loop, p, ts))
            with Stopwatch() as trace:
                lowered = fn.lower(w.params)
            with Stopwatch() as comp:
                compiled = lowered.compile()
            _SINGLE_CACHE[key] = (compiled, trace, comp)
        self.compiled, trace, comp = _SINGLE_CACHE[key]
        self.trace_s = trace.wall
        self.compile_s = trace.wall + comp.wall
        self.compile_cpu_s = trace.cpu + comp.cpu

    def raw(self, params=None):
        return jax.block_until_ready(self.compiled(self.w.params if params is None else params))

    def run(self):
        raw = self.raw()
        status = ctrljax.STATUS_NAMES[int(raw.status)]
        return ravel_trajectory(raw.ys), {"steps": int(raw.num_steps), "status": status}
