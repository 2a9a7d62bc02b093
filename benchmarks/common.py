"""Shared pieces of the benchmarks: workloads, the flat vector field, machine description, timers."""

from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import ctrljax
from ctrljax.io import code_provenance  # noqa: F401  (re-exported: the benchmarks record it)

__all__ = [
    "Workload",
    "make_workload",
    "flat_vector_field",
    "machine_info",
    "code_provenance",
    "machine_tag",
    "timed",
    "best_of",
    "normalised_error",
]


@dataclass
class Workload:
    """One example at one horizon: config, loop, params (jnp), save grid and flat-state helpers."""

    name: str
    horizon: float
    cfg: object
    loop: object
    params: dict
    ts: jax.Array
    z0: np.ndarray
    unravel: Callable
    args: tuple = ()      # ctrljax.closed_loop.FieldArgs: the solver's own flat vector field arguments

    @property
    def layout(self):
        return self.args.layout

    def ravel(self, ys) -> np.ndarray:
        """States with a leading time axis -> (T, n) on the flat layout (the active leaves)."""
        return np.asarray(jax.vmap(self.layout.pack)(ys))

    @property
    def rtol(self) -> float:
        return self.cfg.options.rtol

    @property
    def atol(self) -> float:
        return self.cfg.options.atol


def make_workload(example: str, horizon: float, n_save: int | None = None, sets=(), **option_changes) -> Workload:
    """Default controller and solver of ``example``, horizon ``horizon`` s, save grid every 10 ms.

    The hysteresis is the rate form (2) unless ``hysteresis=`` says otherwise: the Python
    contenders integrate one plain ODE ``f(t, z)``, and the closed form (3) needs its memory point
    moved after every step (``ctrljax.closed_loop.MemoryRefresh``), which a generic solver does
    not do. So every contender, ctrljax included, solves the same ODE here; what the closed form
    gains is measured in ``benchmarks/convergence.py``."""
    option_changes.setdefault("hysteresis", "rate")
    if n_save is None:
        n_save = max(int(round(horizon * 100)) + 1, 3)
    cfg = ctrljax.load_config(example).with_overrides(list(sets), t1=float(horizon), n_save=int(n_save), **option_changes)
    loop = ctrljax.make_loop(cfg)
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    ts = jnp.linspace(0.0, cfg.options.t1, cfg.options.n_save)
    prepared = loop.prepare(params)
    y0 = loop.initial_state(prepared)
    args = loop.field_args(prepared, y0)  # args.layout: the solver's flat state, the leaves the options integrate
    unravel = lambda z: args.layout.unpack(jnp.asarray(z), y0)
    return Workload(example, float(horizon), cfg, loop, params, ts, np.asarray(args.fallback), unravel, args)


_FLAT_CACHE: dict = {}


def workload_key(w: Workload):
    return (w.name, w.horizon, int(w.ts.shape[0]), w.cfg.options)


def flat_vector_field(w: Workload):
    """Jitted ``f(t, z) -> dz`` on the flat state (``ClosedLoop.flat_vector_field``, the function
    ctrljax's solver integrates): what a user without ctrljax would hand to solve_ivp. Params are baked in as constants (the fastest way to call it from Python).
    Cached per workload so that every Python contender shares one compiled function."""
    key = workload_key(w)
    if key in _FLAT_CACHE:
        return _FLAT_CACHE[key]
    loop, args = w.loop, w.args

    def f(t, z):
        return loop.flat_vector_field(jnp.asarray(t, dtype=jnp.float64), z, args)

    jf = jax.jit(f)
    if jax.default_backend() != "cpu":
        # on a GPU machine the Python contenders still evaluate f on the CPU, as a user would
        # (one kernel launch per evaluation from Python would only slow them down); untested here
        cpu = jax.devices("cpu")[0]
        fast = jf

        def jf(t, z):
            with jax.default_device(cpu):
                return fast(t, z)

    _FLAT_CACHE[key] = jf
    return _FLAT_CACHE[key]


def machine_info() -> dict:
    """The machine and JAX setup a results file was measured on. ``x64`` is JAX's x64 mode once
    ctrljax's numerics are loaded (they switch it on unless ``CTRLJAX_GLOBAL_X64=0``; the entry points
    and ``solve_closed_loop`` compute in float64 either way). Files written before this read the flag
    before the numerics had loaded and say ``false`` for runs that computed in float64."""
    from ctrljax import _float64  # noqa: F401  (loads the numerics' x64 switch, as any ctrljax solve does)

    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    dev = jax.devices()[0]
    return {
        "cpu_model": cpu,
        "cpu_cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax_version": jax.__version__,
        "jax_backend": jax.default_backend(),
        "device_kind": getattr(dev, "device_kind", str(dev)),
        "num_devices": jax.device_count(),
        "x64": bool(jax.config.jax_enable_x64),
        "hostname": platform.node(),
        "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def machine_tag(info: dict) -> str:
    kind = info["device_kind"].lower().replace(" ", "_")
    cpu = "".join(c if c.isalnum() else "_" for c in info["cpu_model"].lower()).strip("_")
    cpu = "_".join(p for p in cpu.split("_") if p)[:40]
    return f"{info['jax_backend']}-{kind}-{cpu}-{info['cpu_cores']}c" if info["jax_backend"] != "cpu" else f"cpu-{cpu}-{info['cpu_cores']}c"


class Stopwatch:
    """Wall and process-CPU seconds of a block (CPU < wall * cores in use means the machine was shared)."""

    def __enter__(self):
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.process_time() - self.c0


def timed(fn, *args, **kw):
    """(result, seconds), with jax.block_until_ready on the result."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kw))
    return out, time.perf_counter() - t0


def best_of(fn, repeats: int, *args, min_time: float = 0.0, **kw):
    """Minimum wall time over ``repeats`` calls (more calls while the total is below ``min_time``)."""
    times = []
    out = None
    total = 0.0
    while len(times) < repeats or total < min_time:
        out, dt = timed(fn, *args, **kw)
        times.append(dt)
        total += dt
        if len(times) >= 50:
            break
    return out, min(times), times


def normalised_error(a: np.ndarray, b: np.ndarray, rtol: float, atol: float) -> float:
    """max |a - b| / (atol + rtol * scale), scale = max |b| of each state component over time.

    ``a``, ``b``: (T, n). A value of 1 is a difference of one local tolerance; the global error of an
    adaptive solve grows with the number of steps, so agreement is judged against a multiple of it.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    scale = np.max(np.abs(b), axis=0, keepdims=True)
    return float(np.max(np.abs(a - b) / (atol + rtol * scale)))
