"""The contenders of issue 6, each returning the raveled state on the workload's save grid.

1. ``scipy.integrate.solve_ivp`` (RK45, LSODA) calling the jitted flat vector field, one run at a time;
2. python-control ``input_output_response`` with the same vector field as the update function;
3. ctrljax ``solve_closed_loop``, one run at a time (jitted);
4. ctrljax vmapped over a batch of parameter sets (see ``run.py``);
5. (issue 12) the compiled peer: the same closed loop as a numba ``@njit`` RHS (``numba_peer.py``,
   checked against ``ClosedLoop.vector_field``) integrated by a compiled RK loop with diffrax's
   tableau and step control, by ``solve_ivp`` LSODA / DOP853 and by CVODE BDF / Adams (scikit-sundae).

Every contender uses the workload's rtol/atol and the same ODE (1-4: ``ClosedLoop.vector_field``
itself). Each ``run()`` returns (trajectory in ctrljax's raveled layout on the save grid, stats).
"""

from __future__ import annotations

import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import ctrljax

from .common import Stopwatch, Workload, flat_vector_field, workload_key

__all__ = ["ScipyContender", "ControlContender", "CtrljaxSingle", "NumbaRK", "NumbaScipy",
           "NumbaCVODE", "numba_contenders", "numba_peer"]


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
        return self.w.ravel(raw.ys), {"steps": int(raw.num_steps), "status": status}


# ---------------------------------------------------------------------------------------------
# issue 12: the compiled peer (benchmarks/numba_peer.py): the closed loop as a numba njit RHS
_PEER_CACHE: dict = {}


def numba_peer(w: Workload):
    """The workload's NumbaPeer (one per workload and process), or None without numba."""
    from . import numba_peer as NP

    if not NP.available():
        return None
    key = workload_key(w)
    if key not in _PEER_CACHE:
        _PEER_CACHE[key] = NP.NumbaPeer(w)
    return _PEER_CACHE[key]


def _cache_hit(dispatcher) -> bool:
    try:
        return bool(sum(dispatcher.stats.cache_hits.values()))
    except AttributeError:
        return False


class _NumbaBase:
    """Shared by the numba contenders: one thread, the njit RHS ``rhs_impl`` with params as arrays."""

    numba_based = True

    def __init__(self, w: Workload):
        from . import numba_peer as NP

        self.w = w
        self.NP = NP
        self.peer = numba_peer(w)
        out = np.empty(self.peer.n)
        t0 = time.perf_counter()
        self.peer.rhs_args(0.0, self.peer.z0, out)  # compile (or load numba's on-disk cache)
        self.compile_s = time.perf_counter() - t0
        self.cache_hit = _cache_hit(NP.rhs_impl)

    def trajectory(self, Z):
        return self.peer.to_ctrljax_flat(Z)


class NumbaRK(_NumbaBase):
    """numba RHS + the compiled fixed-tableau RK loop with diffrax's step control (numba_peer.rk_solve)."""

    def __init__(self, w: Workload, solver: str | None = None):
        super().__init__(w)
        self.solver = solver or w.cfg.options.solver
        t0 = time.perf_counter()
        self.NP.tableau_from_diffrax(self.solver)
        self.peer.solve_rk(self.solver, max_steps=1)  # compiles (or loads) the loop itself
        self.compile_s += time.perf_counter() - t0
        self.cache_hit = self.cache_hit and _cache_hit(self.NP._rk_core)

    @property
    def name(self) -> str:
        return f"numba RHS + RK loop ({self.solver}, diffrax's step control)"

    def run(self):
        Z, st = self.peer.solve_rk(self.solver)
        if st["status"] != "ok":
            raise RuntimeError(f"{self.name}: {st['status']}")
        return self.trajectory(Z), dict(st)

    def steps_under_rounding(self, ulps=(-2, -1, 1, 2)) -> list[int]:
        """Steps with rtol moved by a few ulps: the spread of the step count that rounding alone causes
        (the error estimate of this loop is sensitive to rounding, see the README)."""
        rtol = self.w.rtol
        return [self.peer.solve_rk(self.solver, rtol=rtol + k * np.spacing(rtol))[1]["steps"] for k in ulps]


class _NumbaPython(_NumbaBase):
    """A contender that calls the njit RHS from Python once per evaluation: it gets the closure with
    the parameters baked in (``NumbaPeer.rhs``), whose 3-argument call costs less from Python."""

    def __init__(self, w: Workload):
        super().__init__(w)
        out = np.empty(self.peer.n)
        t0 = time.perf_counter()
        self.rhs = self.peer.rhs
        self.rhs(0.0, self.peer.z0, out)  # compiles the baked closure (one per workload)
        self.compile_s += time.perf_counter() - t0
        n, rhs = self.peer.n, self.rhs

        def f(t, z):
            dz = np.empty(n)
            rhs(t, z, dz)
            return dz

        self.f = f


class NumbaScipy(_NumbaPython):
    """``solve_ivp(method)`` on the njit RHS (called from Python once per evaluation)."""

    def __init__(self, w: Workload, method: str = "LSODA"):
        super().__init__(w)
        self.method = method

    @property
    def name(self) -> str:
        return f"numba RHS + solve_ivp {self.method}"

    def run(self):
        w, peer = self.w, self.peer
        ts = np.asarray(w.ts)
        sol = solve_ivp(self.f, (0.0, float(ts[-1])), peer.z0, method=self.method, t_eval=ts, rtol=w.rtol, atol=w.atol)
        if not sol.success:
            raise RuntimeError(f"{self.name} failed: {sol.message}")
        return self.trajectory(sol.y.T), {"nfev": int(sol.nfev), "njev": int(getattr(sol, "njev", 0) or 0)}


class NumbaCVODE(_NumbaPython):
    """SUNDIALS CVODE (scikit-sundae) on the njit RHS: BDF or Adams, dense linear solver with its
    internal finite-difference Jacobian, at the workload's rtol / atol."""

    def __init__(self, w: Workload, method: str = "BDF"):
        super().__init__(w)
        from sksundae.cvode import CVODE

        self.method = method
        self.solver = CVODE(self.rhs, method=method, rtol=w.rtol, atol=w.atol, max_num_steps=int(w.cfg.options.max_steps))

    @property
    def name(self) -> str:
        return f"numba RHS + CVODE {self.method}"

    def run(self):
        ts = np.asarray(self.w.ts)
        sol = self.solver.solve(ts, self.peer.z0.copy())
        if not sol.success:
            raise RuntimeError(f"{self.name} failed: {sol.message}")
        return self.trajectory(np.asarray(sol.y)), {"nfev": int(sol.nfev), "njev": int(sol.njev)}


def numba_contenders(w: Workload) -> list:
    """The numba contenders that this machine can build (empty without numba or for options the
    peer does not implement). The first builds (or loads from numba's cache) the shared RHS."""
    from . import numba_peer as NP

    if not NP.available() or not NP.supported(w)[0]:
        return []
    out = [NumbaRK(w), NumbaScipy(w, "LSODA"), NumbaScipy(w, "DOP853")]
    try:
        import sksundae  # noqa: F401
    except ImportError:
        return out
    out += [NumbaCVODE(w, "BDF"), NumbaCVODE(w, "Adams")]
    return out
