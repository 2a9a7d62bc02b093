"""The measurements of issue 6, one function per figure. Each returns a JSON-able dict."""

from __future__ import annotations

import json
import resource
import time

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import ctrljax
from ctrljax.simulate import make_solver

from .common import Stopwatch, Workload, best_of, flat_vector_field, make_workload, normalised_error, timed
from .contenders import ControlContender, CtrljaxSingle, NumbaRK, ScipyContender, numba_contenders

#: explicit RK stages that cost a new vector-field evaluation per step (FSAL counted once)
#: (Dopri8 has 14 stages, the last at (t1, y1): 13 new ones per step; the loop of numba_peer counts
#: 1 + 13 x steps for it, rejected steps included)
EVALS_PER_STEP = {"tsit5": 6, "dopri5": 6, "dopri8": 13, "bosh3": 3}


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------------------------------------
def peak_flops(n: int = 2048, repeats: int = 3) -> dict:
    """Measured float64 matmul throughput (all cores XLA uses), the machine's practical peak."""
    key = jax.random.PRNGKey(0)
    a = jax.random.normal(key, (n, n), dtype=jnp.float64)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), dtype=jnp.float64)
    mm = jax.jit(lambda x, y: x @ y)
    timed(mm, a, b)
    _, best, _ = best_of(mm, repeats, a, b)
    flops = 2.0 * n**3
    return {"matmul_n": n, "dtype": "float64", "seconds": best, "gflops": flops / best / 1e9}


# ---------------------------------------------------------------------------------------------
def hlo_counts(compiled_text: str) -> dict:
    """Instructions of the optimized HLO's ENTRY computation, and fusion instructions in the whole
    module (``compiled.as_text()``)."""
    entry, in_entry, fusions = 0, False, 0
    for line in compiled_text.splitlines():
        st = line.strip()
        if st.startswith("ENTRY "):
            in_entry = True
            continue
        if in_entry:
            if st == "}":
                in_entry = False
            elif " = " in st:
                entry += 1
        if " = " in st and " fusion(" in st.split(" = ", 1)[1]:
            fusions += 1
    return {"hlo_entry_instructions": entry, "hlo_fusions": fusions}


def vector_field_cost(w: Workload, peak_gflops: float, n_evals: int = 2000, lane_batch: int = 256, lane_evals: int = 200) -> dict:
    """Time per vector-field evaluation in a fused loop vs the floor flops / peak; op counts per
    evaluation (lowered StableHLO lines, optimized-HLO entry instructions and fusions); and the time
    per lane of one evaluation vmapped over ``lane_batch`` states (the per-lane cost of the batch)."""
    f = flat_vector_field(w)
    compiled = jax.jit(f).lower(0.0, w.z0).compile()
    ca = compiled.cost_analysis()
    if isinstance(ca, list):
        ca = ca[0]
    flops = float(ca.get("flops", float("nan")))
    transcendentals = float(ca.get("transcendentals", 0.0))
    hlo_ops = sum(1 for line in jax.jit(f).lower(0.0, w.z0).as_text().splitlines() if " = " in line)
    counts = hlo_counts(compiled.as_text())
    loop = w.loop

    def chain(params, z0):
        # each evaluation feeds the next (tiny Euler step), so nothing can be hoisted or skipped
        prepared = loop.prepare(params)
        args = loop.field_args(prepared, loop.initial_state(prepared))

        def body(i, z):
            t = i.astype(jnp.float64) * 1e-6
            return z + 1e-9 * loop.flat_vector_field(t, z, args)

        return jax.lax.fori_loop(0, n_evals, body, z0)

    out = {"flops_per_eval": flops, "transcendentals_per_eval": transcendentals, "hlo_ops": hlo_ops, **counts}
    z0 = jnp.asarray(w.z0)
    for label, fn, args in (
        ("params_as_constants", jax.jit(lambda z: chain(w.params, z)), (z0,)),
        ("params_as_arguments", jax.jit(chain), (w.params, z0)),
    ):
        timed(fn, *args)
        _, best, _ = best_of(fn, 3, *args)
        out[f"us_per_eval_fused_{label}"] = best / n_evals * 1e6
    # per lane: the same chain vmapped over lane_batch states (params shared), as in the vmapped batch
    def lanes(zb):
        def body(i, zz):
            t = i.astype(jnp.float64) * 1e-6
            dz = jax.vmap(lambda z: loop.flat_vector_field(t, z, w.args))(zz)
            return zz + 1e-9 * dz

        return jax.lax.fori_loop(0, lane_evals, body, zb)

    zb = jnp.asarray(w.z0)[None, :] * (1.0 + 1e-6 * jnp.arange(lane_batch, dtype=jnp.float64)[:, None])
    lane_fn = jax.jit(lanes)
    timed(lane_fn, zb)
    walls, cpus = [], []
    for _ in range(3):
        with Stopwatch() as sw:
            jax.block_until_ready(lane_fn(zb))
        walls.append(sw.wall)
        cpus.append(sw.cpu)
    out["lane_batch"] = lane_batch
    out["us_per_lane_eval"] = min(walls) / (lane_batch * lane_evals) * 1e6
    out["lane_cores_used"] = sum(cpus) / sum(walls)
    out["us_per_lane_eval_per_core"] = out["us_per_lane_eval"] * out["lane_cores_used"]
    # one Python call of the jitted flat f (what solve_ivp pays per evaluation)
    fz = np.asarray(w.z0)
    np.asarray(f(np.float64(0.0), fz))
    t0 = time.perf_counter()
    for _ in range(200):
        np.asarray(f(np.float64(0.0), fz))
    out["us_per_eval_python_call"] = (time.perf_counter() - t0) / 200 * 1e6
    floor_us = flops / (peak_gflops * 1e9) * 1e6
    out["floor_us"] = floor_us
    out["peak_gflops"] = peak_gflops
    out["ratio_to_floor_constants"] = out["us_per_eval_fused_params_as_constants"] / floor_us
    out["ratio_to_floor_arguments"] = out["us_per_eval_fused_params_as_arguments"] / floor_us
    out["fraction_of_floor_reached"] = floor_us / out["us_per_eval_fused_params_as_constants"]
    # per lane against the floor: both over the whole machine (the peak is an all-core matmul)
    out["ratio_to_floor_per_lane"] = out["us_per_lane_eval"] / floor_us
    return out


def op_counts_vs_baseline() -> dict:
    """StableHLO ops per evaluation of each example's default flat vector field (the closed form (3)),
    counted as ``benchmarks.op_counts`` counts them, against that script's baseline rows in
    benchmarks/results/op-counts.json (label "before": the tree before the vectorisation of issue 12,
    whose default was the rate form (2), counted by the same function)."""
    from . import op_counts as oc

    base = json.loads(oc.OUT.read_text())["before"]
    rows = {}
    for ex in ("ex1-feasible", "ex2"):
        n = oc.counts(*oc.flat_field(ex, "closed-form"))["stablehlo_ops"]
        b = base["rows"][f"{ex} / rate"]["stablehlo_ops"]
        rows[ex] = {"stablehlo_ops": n, "baseline_ops": b, "baseline": f"{base['commit']}, rate form (2)", "reduction": b / n}
    return {"rows": rows}


# ---------------------------------------------------------------------------------------------
def reference_solution(w: Workload, f=None) -> tuple[np.ndarray, dict]:
    """Tight-tolerance DOP853 (rtol 1e-11, atol 1e-13) on the same flat vector field."""
    f = f or flat_vector_field(w)
    ts = np.asarray(w.ts)
    t0 = time.perf_counter()
    sol = solve_ivp(
        lambda t, z: np.asarray(f(np.float64(t), np.asarray(z, dtype=np.float64))),
        (0.0, float(ts[-1])), w.z0, method="DOP853", t_eval=ts, rtol=1e-11, atol=1e-13,
    )
    if not sol.success:
        raise RuntimeError(f"reference DOP853 failed: {sol.message}")
    return sol.y.T, {"method": "DOP853", "rtol": 1e-11, "atol": 1e-13, "nfev": int(sol.nfev), "seconds": time.perf_counter() - t0}


def agreement_threshold(steps: int) -> float:
    """Allowed error in units of one local tolerance (atol + rtol |y|max): the global error of an
    adaptive solve is bounded by the sum of its local errors, i.e. about ``steps`` local tolerances
    when the flow is not expanding; the factor 10 covers the amplification on these short horizons."""
    return 10.0 * max(steps, 10)


def _timed_runs(run, first: Stopwatch, repeats: int, min_time: float, slow_s: float = 2.0, budget_s: float = 20.0):
    """Warm wall and CPU seconds of ``run``: at least ``repeats`` calls and ``min_time`` seconds, unless
    the calls add up to more than ``budget_s``. A correctness run slower than ``slow_s`` (already warm:
    every contender compiles in its constructor) counts as the first sample, so the slow Python
    contenders at tight tolerances are not run four times."""
    walls, cpus = ([first.wall], [first.cpu]) if first.wall >= slow_s else ([], [])
    while (len(walls) < repeats or sum(walls) < min_time) and not (walls and sum(walls) > budget_s):
        with Stopwatch() as sw:
            run()
        walls.append(sw.wall)
        cpus.append(sw.cpu)
        if len(walls) >= 50:
            break
    return walls, cpus


def contenders(w: Workload, repeats: int = 3, min_time: float = 0.5, check_only: bool = False) -> dict:
    """Build, check (against a tight reference and each other) and time every single-run contender.

    The numba contenders (issue 12) run in the same process, in every mode (CI's smoke run too:
    compiling the peer costs a few seconds once per machine, numba caches it on disk). Every entry
    reports the cores it used over its timed calls (process CPU / wall) and its time per core
    (wall x cores used): the numba contenders run one thread, XLA may use more."""
    ctrl = CtrljaxSingle(w)
    entries = [ctrl, ScipyContender(w, "RK45"), ScipyContender(w, "LSODA"), ControlContender(w)]
    ref, ref_info = reference_solution(w, entries[1].f)
    with Stopwatch() as sw:
        numba_entries = numba_contenders(w)
    entries += numba_entries
    results = {"example": w.name, "horizon_s": w.horizon, "rtol": w.rtol, "atol": w.atol,
               "n_save": int(w.ts.shape[0]), "solver": w.cfg.options.solver, "reference": ref_info, "contenders": {},
               "numba_setup_s": sw.wall if numba_entries else None}
    if not numba_entries:
        from . import numba_peer as NP

        results["numba_missing"] = ("numba is not installed" if not NP.available() else
                                    f"the peer does not implement this workload: {NP.supported(w)[1]}")
    trajs, stats_all, first_runs = {}, {}, {}
    for c in entries:
        with Stopwatch() as sw:
            y, stats = c.run()  # correctness run (warm: each contender compiled in its constructor)
        trajs[c.name], stats_all[c.name], first_runs[c.name] = y, stats, sw
    # one threshold for every contender: the step count of the explicit RK solves (ctrljax, RK45)
    threshold = agreement_threshold(max(stats_all[ctrl.name]["steps"], stats_all[entries[1].name]["steps"]))
    for c in entries:
        y, stats = trajs[c.name], stats_all[c.name]
        err_ref = normalised_error(y, ref, w.rtol, w.atol)
        entry = {"stats": stats, "error_vs_reference": err_ref, "threshold": threshold}
        entry["agrees"] = bool(np.isfinite(err_ref) and err_ref <= threshold)
        entry["numba_based"] = bool(getattr(c, "numba_based", False))
        if isinstance(c, CtrljaxSingle):
            entry["compile_s"] = c.compile_s
            entry["compile_cpu_s"] = c.compile_cpu_s
            entry["trace_s"] = c.trace_s
            per_step = EVALS_PER_STEP.get(w.cfg.options.solver)
            entry["evals"] = per_step * stats["steps"] + 1 if per_step else None
            entry["status"] = stats["status"]
            entry["agrees"] = entry["agrees"] and stats["status"] == "ok"
        else:
            entry["evals"] = stats["nfev"]
        if entry["numba_based"]:
            entry["compile_s"] = c.compile_s  # first call: numba compile, or its on-disk cache loaded
            entry["numba_cache_hit"] = c.cache_hit
            entry["threads"] = 1
        if isinstance(c, NumbaRK):
            entry["steps_ctrljax"] = stats_all[ctrl.name]["steps"]
            entry["steps_over_ctrljax"] = stats["steps"] / max(stats_all[ctrl.name]["steps"], 1)
            entry["steps_with_rtol_moved_by_ulps"] = c.steps_under_rounding()
        if not check_only:
            walls, cpus = _timed_runs(c.run, first_runs[c.name], repeats, min_time)
            entry["wall_s"] = min(walls)
            entry["wall_s_all"] = walls
            entry["cpu_s_all"] = cpus
            entry["cores_used"] = sum(cpus) / sum(walls)
            entry["per_core_s"] = entry["wall_s"] * entry["cores_used"]
            if entry["evals"]:
                entry["us_per_eval"] = entry["wall_s"] / entry["evals"] * 1e6
        results["contenders"][c.name] = entry
    base = trajs[ctrl.name]
    for name, y in trajs.items():
        results["contenders"][name]["error_vs_ctrljax"] = normalised_error(y, base, w.rtol, w.atol)
    results["all_agree"] = all(e["agrees"] for e in results["contenders"].values())
    results["best_numba"] = best_numba(results)
    if numba_entries and not check_only:
        from . import numba_peer as NP

        # the peer's RHS alone in a compiled loop: parameters as arrays (what the RK loop uses) vs baked in
        results["numba_rhs"] = NP._bench_rhs(numba_entries[0].peer)
    results["_ctrljax"] = ctrl  # dropped before writing; reused by the batch sweep
    return results


def best_numba(c: dict):
    """Name of the fastest (warm wall per trajectory) numba contender that agrees with the reference."""
    timed_ok = [(e["wall_s"], n) for n, e in c["contenders"].items() if e.get("numba_based") and e["agrees"] and "wall_s" in e]
    return min(timed_ok)[1] if timed_ok else None


# ---------------------------------------------------------------------------------------------
def perturbed_params(w: Workload, batch: int, seed: int = 0, spread: float = 0.05) -> dict:
    """``batch`` parameter sets: gamma, delta and l each scaled by a factor in [1-spread, 1+spread]."""
    rng = np.random.default_rng(seed)
    out = {}
    for k, v in w.params.items():
        v = np.asarray(v)
        if k in ("gamma", "delta", "l") and batch > 1:
            fac = 1.0 + spread * rng.uniform(-1.0, 1.0, size=(batch,) + (1,) * v.ndim)
            out[k] = jnp.asarray(v[None] * fac)
        else:
            out[k] = jnp.asarray(np.broadcast_to(v, (batch,) + v.shape).copy())
    return out


def batch_sweep(w: Workload, batches, single_wall_s: float, scipy_wall_s: dict, repeats: int = 2,
                numba_best: dict | None = None) -> dict:
    """Vmapped ctrljax: trajectories/s, per-trajectory time (and per core: wall x cores used / batch,
    cores used = process CPU / wall over the timed calls), compile time and compiled memory per batch.
    ``numba_best``: {"name", "per_core_s"} of the fastest numba contender on the same workload."""
    loop, ts = w.loop, w.ts
    fn = jax.jit(jax.vmap(lambda p: ctrljax.solve_closed_loop(loop, p, ts)))
    rows = []
    for b in batches:
        pb = perturbed_params(w, b)
        with Stopwatch() as sw:
            compiled = fn.lower(pb).compile()
        compile_s = sw.wall
        mem = compiled.memory_analysis()
        with Stopwatch() as first_sw:
            raw = jax.block_until_ready(compiled(pb))
        first = first_sw.wall
        walls, cpus = [first], [first_sw.cpu]
        if first < 30:
            walls, cpus = [], []
            for _ in range(repeats):
                with Stopwatch() as sw:
                    jax.block_until_ready(compiled(pb))
                walls.append(sw.wall)
                cpus.append(sw.cpu)
        best = min(walls)
        cores = sum(cpus) / sum(walls)  # XLA's threads over the timed calls, measured
        status = np.asarray(raw.status)
        steps = np.asarray(raw.num_steps)
        row = {
            "batch": b,
            "compile_s": compile_s,
            "compile_cpu_s": sw.cpu,
            "wall_s": best,
            "per_trajectory_s": best / b,
            "cores_used": cores,
            "per_trajectory_per_core_s": best * cores / b,
            "trajectories_per_s": b / best,
            "steps_mean": float(steps.mean()),
            "steps_max": int(steps.max()),
            "ok": int(np.sum(status == 0)),
            "speedup_vs_single": single_wall_s / (best / b),
            "rss_peak_mib_so_far": _rss_mib(),
        }
        for name, t in scipy_wall_s.items():
            row[f"speedup_vs_{name}"] = t / (best / b)
        if numba_best is not None:  # per core: the numba contender runs one thread
            row["numba_best"] = numba_best["name"]
            row["speedup_per_core_vs_numba_best"] = numba_best["per_core_s"] / (best * cores / b)
        if mem is not None:
            row["mem_temp_mib"] = mem.temp_size_in_bytes / 2**20
            row["mem_args_mib"] = mem.argument_size_in_bytes / 2**20
            row["mem_out_mib"] = mem.output_size_in_bytes / 2**20
            row["mem_total_mib"] = (mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes) / 2**20
        rows.append(row)
        print(f"  batch {b}: {best:.3f} s, {b / best:.1f} traj/s, compile {compile_s:.1f} s", flush=True)
    return {"example": w.name, "horizon_s": w.horizon, "rows": rows}


def plot_batch(sweep: dict, scipy_wall_s: dict, single_wall_s: float, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sweep["rows"]
    b = [r["batch"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].loglog(b, [r["trajectories_per_s"] for r in rows], "o-", label="ctrljax vmapped")
    ax[0].axhline(1.0 / single_wall_s, color="C1", ls="--", label="ctrljax one run at a time")
    for i, (name, t) in enumerate(scipy_wall_s.items()):
        ax[0].axhline(1.0 / t, color=f"C{i + 2}", ls=":", label=name)
    ax[0].set_xlabel("batch size")
    ax[0].set_ylabel("trajectories / s")
    ax[0].set_title(f"{sweep['example']}, {sweep['horizon_s']} s horizon")
    ax[0].legend(fontsize=7)
    ax[1].semilogx(b, [r.get("mem_total_mib", np.nan) for r in rows], "o-", label="compiled (args+out+temp)")
    ax[1].set_xlabel("batch size")
    ax[1].set_ylabel("MiB")
    ax[1].set_title("memory per batch (XLA memory_analysis)")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
GAIN_NAMES = ("gamma", "delta", "m")


def gradients(w: Workload, eps: float = 1e-3) -> dict:
    """d/d theta of sum(y_end.cost), theta = scale factors on gamma, delta, m (3 scalars):
    reverse mode (RecursiveCheckpointAdjoint), forward mode (ForwardMode + jacfwd) and central
    finite differences, each timed against one forward solve. The FD step is 1e-3 (relative, the
    thetas are scale factors): with rtol=1e-6 a smaller step would be dominated by the adaptive
    solver's tolerance-level noise (~rtol/eps)."""
    loop, ts = w.loop, w.ts
    base = w.params

    def loss(theta, adjoint):
        p = dict(base)
        for i, k in enumerate(GAIN_NAMES):
            p[k] = base[k] * theta[i]
        raw = ctrljax.solve_closed_loop(loop, p, ts, adjoint=adjoint)
        return jnp.sum(raw.y_end.cost)

    theta = jnp.ones(len(GAIN_NAMES))
    out = {"example": w.name, "horizon_s": w.horizon, "wrt": [f"scale of {k}" for k in GAIN_NAMES], "loss": "sum of y_end.cost"}
    fns = {
        "forward": jax.jit(lambda th: loss(th, diffrax.RecursiveCheckpointAdjoint())),
        "reverse_RecursiveCheckpointAdjoint": jax.jit(jax.grad(lambda th: loss(th, diffrax.RecursiveCheckpointAdjoint()))),
        "forward_mode_ForwardMode": jax.jit(jax.jacfwd(lambda th: loss(th, diffrax.ForwardMode()))),
    }
    values = {}
    for name, fn in fns.items():
        t0 = time.perf_counter()
        compiled = fn.lower(theta).compile()
        c = time.perf_counter() - t0
        val, _ = timed(compiled, theta)
        _, best, _ = best_of(compiled, 3, theta, min_time=0.3)
        values[name] = np.asarray(val)
        out[name] = {"compile_s": c, "wall_s": best}
        print(f"  {name}: {best:.4f} s (compile {c:.1f} s)", flush=True)
    fwd = fns["forward"].lower(theta).compile()
    shifts = [np.eye(len(GAIN_NAMES))[i] * eps for i in range(len(GAIN_NAMES))]
    pts = [(jnp.asarray(theta + e), jnp.asarray(theta - e)) for e in shifts]

    def fd_grad():
        return np.asarray([(float(fwd(a)) - float(fwd(b))) / (2 * eps) for a, b in pts])

    fd = fd_grad()  # warm-up
    _, fd_s, _ = best_of(fd_grad, 2)
    out["finite_differences"] = {"wall_s": fd_s, "eps": eps, "solves": 2 * len(GAIN_NAMES)}
    f_s = out["forward"]["wall_s"]
    for name in ("reverse_RecursiveCheckpointAdjoint", "forward_mode_ForwardMode"):
        g = values[name]
        out[name]["ratio_to_forward"] = out[name]["wall_s"] / f_s
        out[name]["ratio_to_finite_differences"] = out[name]["wall_s"] / fd_s
        out[name]["gradient"] = g.tolist()
        out[name]["rel_diff_vs_fd"] = float(np.max(np.abs(g - fd)) / max(np.max(np.abs(fd)), 1e-300))
    out["finite_differences"]["gradient"] = fd.tolist()
    out["finite_differences"]["ratio_to_forward"] = fd_s / f_s
    out["loss_value"] = float(values["forward"])
    return out


# ---------------------------------------------------------------------------------------------
def solver_study(example: str, horizon: float, solvers, rtols, max_steps: int = 50_000, slow_s: float = 60.0) -> dict:
    """Steps, wall time and error vs a dopri8 rtol=1e-12 reference on the same save grid.

    Uses diffeqsolve directly on ``ClosedLoop.vector_field`` (no events, status not needed) so that
    rtol/atol are traced arguments: one compile per solver rather than per tolerance. atol = rtol/100
    as in the default config (1e-6 / 1e-8)."""
    w = make_workload(example, horizon)
    loop, ts = w.loop, w.ts

    def solve(params, rtol, atol, solver, max_steps=max_steps):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(loop.vector_field), solver, 0.0, ts[-1], w.cfg.options.dt0, loop.initial_state(params),
            args=params, saveat=diffrax.SaveAt(ts=ts), stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
            max_steps=max_steps, throw=False,
        )
        return sol.ys, sol.stats["num_steps"], sol.stats["num_rejected_steps"], sol.result == diffrax.RESULTS.successful

    out = {"example": example, "horizon_s": horizon, "atol_over_rtol": 1e-2, "rows": []}
    ref_fn = jax.jit(lambda p, r, a: solve(p, r, a, diffrax.Dopri8(), max_steps=2_000_000))
    t0 = time.perf_counter()
    ys, n, _, ok = jax.block_until_ready(ref_fn(w.params, 1e-12, 1e-14))
    out["reference"] = {"solver": "dopri8", "rtol": 1e-12, "atol": 1e-14, "steps": int(n), "ok": bool(ok), "compile_plus_run_s": time.perf_counter() - t0}
    ref = w.ravel(ys)
    scale = np.max(np.abs(ref), axis=0, keepdims=True) + 1e-8
    ref_ys = jax.tree_util.tree_map(np.asarray, ys)
    for name in solvers:
        fn = jax.jit(lambda p, r, a, _s=make_solver(name): solve(p, r, a, _s))
        t0 = time.perf_counter()
        compiled = fn.lower(w.params, 1e-6, 1e-8).compile()
        c = time.perf_counter() - t0
        for rtol in sorted(rtols, reverse=True):
            atol = rtol * 1e-2
            if any(r["solver"] == name and r["wall_s"] > slow_s for r in out["rows"]):
                out["rows"].append({"solver": name, "rtol": rtol, "atol": atol, "skipped": f"a looser rtol took > {slow_s:.0f} s"})
                continue
            (ys, n, nrej, ok), first = timed(compiled, w.params, rtol, atol)
            if first < 5:
                _, best, _ = best_of(compiled, 2, w.params, rtol, atol)
            else:
                best = first
            y = w.ravel(ys)
            err = float(np.nanmax(np.abs(y - ref) / scale)) if bool(ok) else float("nan")
            fields = _field_errors(ys, ref_ys) if bool(ok) else {}
            row = {"solver": name, "rtol": rtol, "atol": atol, "steps": int(n), "rejected": int(nrej), "ok": bool(ok),
                   "wall_s": best, "max_rel_error": err, "output_rel_error": fields.get("y", float("nan")),
                   "field_rel_errors": fields, "compile_s": c,
                   "evals": EVALS_PER_STEP.get(name, None) and EVALS_PER_STEP[name] * int(n)}
            out["rows"].append(row)
            print(f"  {name} rtol={rtol:g}: {int(n)} steps, {best:.3f} s, err {err:.2e}, output err "
                  f"{row['output_rel_error']:.2e}", flush=True)
    out["recommendation"] = recommend(out["rows"])
    return out


def _field_errors(ys, ref_ys) -> dict:
    """max |a - b| / max |b| per State field (and 'y' = the plant outputs x_{m,1})."""
    out = {}
    for f in ("x", "x_hat", "W", "c_filter", "c_hat", "xi", "zeta", "u", "cost"):
        a, b = np.asarray(getattr(ys, f)), np.asarray(getattr(ref_ys, f))
        sc = np.max(np.abs(b))
        out[f] = float(np.max(np.abs(a - b)) / sc) if sc > 0 else float(np.max(np.abs(a - b)))
    a, b = np.asarray(ys.x)[:, :, 0], np.asarray(ref_ys.x)[:, :, 0]
    out["y"] = float(np.max(np.abs(a - b) / np.max(np.abs(b), axis=0, keepdims=True)))
    return out


def recommend(rows) -> dict:
    """Fastest solver (any tolerance) whose plant-output error is at most 1.5x that of the default
    (tsit5, rtol 1e-6)."""
    key = "output_rel_error"
    ok = [r for r in rows if r.get("ok") and np.isfinite(r.get(key, np.nan))]
    target_rows = [r for r in ok if r["solver"] == "tsit5" and abs(r["rtol"] - 1e-6) < 1e-12]
    if not target_rows:
        return {"solver": None, "reason": "default tsit5 rtol=1e-6 did not finish"}
    target = target_rows[0][key]
    good = [r for r in ok if r[key] <= 1.5 * target]
    best = min(good, key=lambda r: r["wall_s"])
    out = {"solver": best["solver"], "rtol": best["rtol"], "wall_s": best["wall_s"], "target_error": target,
           "error": best[key], "rule": "fastest run with plant-output error <= 1.5x that of the default (tsit5, rtol=1e-6)"}
    # the whole state (hysteresis output u, cost integrals) may converge far worse than the output
    accurate = [r for r in ok if r["max_rel_error"] <= 1e-2]
    if accurate:
        a = min(accurate, key=lambda r: r["wall_s"])
        out["state_accurate"] = {"solver": a["solver"], "rtol": a["rtol"], "wall_s": a["wall_s"], "state_error": a["max_rel_error"],
                                 "rule": "fastest run with whole-state error <= 1e-2"}
    else:
        out["state_accurate"] = {"solver": None, "rule": "no run reached whole-state error <= 1e-2"}
    return out
