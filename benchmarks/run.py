"""Benchmark entry point (issues 6, 12): ``python -m benchmarks.run [--quick | --smoke]``.

Writes ``benchmarks/results/<machine>-<date>.json`` (and a batch plot ``.png``) and prints a
markdown table. Every section runs in this one process, so the ratios compare like with like.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import time
import traceback
from pathlib import Path

import jax
import numpy as np

import ctrljax  # noqa: F401  (enables float64)
from ctrljax.io import atomic_write_text

from . import sections as S
from .common import code_provenance, machine_info, machine_tag, make_workload

RESULTS = Path(__file__).resolve().parent / "results"

MODES = {
    # CI: contenders on a very short horizon, a tiny vmapped batch; no gradients / solver study
    "smoke": dict(examples=["ex1-feasible"], horizon=0.05, batch_horizon=0.05, batches=[2], grad=False,
                  vf=False, solver_study=None, matmul_n=512, repeats=1, min_time=0.0),
    # several minutes on 2 cores (the JSON's total_seconds): one example fully, the second for the contenders only
    # (batch 256: the size at which the vmapped target of issue 12 is judged)
    "quick": dict(examples=["ex1-feasible", "ex2"], horizon=0.5, batch_horizon=0.5, batches=[8, 256], grad=True,
                  grad_horizon=0.5, vf=True,
                  solver_study=dict(horizon=0.5, solvers=["tsit5", "dopri5", "bosh3"], rtols=[1e-4, 1e-6, 1e-8]),
                  matmul_n=2048, repeats=3, min_time=0.5),
    "full": dict(examples=["ex1-feasible", "ex2"], horizon=2.0, batch_horizon=0.5,
                 batches=[4, 16, 64, 256, 1024, 4096], grad=True, grad_horizon=0.5, vf=True,
                 solver_study=dict(horizon=2.0, solvers=["tsit5", "dopri5", "bosh3", "kvaerno5", "kvaerno4"],
                                   rtols=[1e-4, 1e-6, 1e-8]),
                 matmul_n=4096, repeats=3, min_time=1.0),
}


def _section(results, name, fn, *args, **kw):
    print(f"[{name}]", flush=True)
    t0 = time.perf_counter()
    try:
        value = fn(*args, **kw)
    except Exception as err:  # one failing figure must not hide the others
        traceback.print_exc()
        results.setdefault("errors", {})[name] = f"{type(err).__name__}: {err}"
        value = None
    results.setdefault("section_seconds", {})[name] = time.perf_counter() - t0
    return value


SECTIONS = ("contenders", "batch", "vf", "grad", "solver")


def run(mode: str = "full", out_dir: Path = RESULTS, horizon: float | None = None, plot: bool = True,
        only=None, batches=None, solvers=None, examples=None, tag: str = "", study_horizon=None) -> dict:
    """Run the benchmarks of ``mode``; ``only`` restricts to some of SECTIONS (the others are skipped)."""
    cfg = dict(MODES[mode])
    if horizon is not None:
        cfg["horizon"] = float(horizon)
    if batches:
        cfg["batches"] = list(batches)
    if examples:
        cfg["examples"] = list(examples)
    if solvers and cfg["solver_study"]:
        cfg["solver_study"] = dict(cfg["solver_study"], solvers=list(solvers))
    if study_horizon and cfg["solver_study"]:
        cfg["solver_study"] = dict(cfg["solver_study"], horizon=float(study_horizon))
    only = set(only or SECTIONS)
    if "contenders" not in only:
        cfg["examples"] = []
    if "vf" not in only:
        cfg["vf"] = False
    if "grad" not in only:
        cfg["grad"] = False
    if "solver" not in only:
        cfg["solver_study"] = None
    cfg["only"] = sorted(only)
    start = time.perf_counter()
    info = machine_info()
    res = {"mode": mode, "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "machine": info,
           "code": code_provenance(), "settings": {k: v for k, v in cfg.items()}}
    print(f"# ctrljax benchmarks ({mode}) on {info['cpu_model']} x{info['cpu_cores']}, jax {info['jax_version']}, "
          f"{info['device_kind']}", flush=True)
    peak = _section(res, "peak_flops", S.peak_flops, cfg["matmul_n"])
    res["peak_flops"] = peak

    res["contenders"] = []
    ctrl_single = {}
    for ex in cfg["examples"]:
        w = make_workload(ex, cfg["horizon"])
        c = _section(res, f"contenders/{ex}", S.contenders, w, cfg["repeats"], cfg["min_time"])
        if c is not None:
            ctrl_single[ex] = c.pop("_ctrljax")
            res["contenders"].append(c)
            _print_contenders(c)

    # vmapped batch sweep on the first example; its single-run and scipy baselines on the same horizon
    ex = (cfg["examples"] or MODES[mode]["examples"])[0]
    wb = make_workload(ex, cfg["batch_horizon"])
    base = next((c for c in res["contenders"] if c["example"] == ex and c["horizon_s"] == wb.horizon), None)
    if base is None and "batch" in only:
        base = _section(res, f"contenders/{ex}@{wb.horizon}", S.contenders, wb, cfg["repeats"], cfg["min_time"])
        if base is not None:
            base.pop("_ctrljax")
            res["contenders"].append(base)
            _print_contenders(base)
    if base is not None and "batch" in only:
        single = base["contenders"]["ctrljax (one run)"]["wall_s"]
        scipy_t = {k: v["wall_s"] for k, v in base["contenders"].items() if not k.startswith("ctrljax")}
        nb = base.get("best_numba")
        numba_best = {"name": nb, "per_core_s": base["contenders"][nb]["per_core_s"]} if nb else None
        sweep = _section(res, "batch_sweep", S.batch_sweep, wb, cfg["batches"], single, scipy_t, numba_best=numba_best)
        if sweep is not None:
            se = base["contenders"]["ctrljax (one run)"]
            row1 = {"batch": 1, "wall_s": single, "per_trajectory_s": single, "trajectories_per_s": 1 / single,
                    "cores_used": se["cores_used"], "per_trajectory_per_core_s": se["per_core_s"],
                    "speedup_vs_single": 1.0, "note": "un-vmapped single run",
                    **{f"speedup_vs_{k}": t / single for k, t in scipy_t.items()}}
            if numba_best:
                row1["numba_best"] = nb
                row1["speedup_per_core_vs_numba_best"] = numba_best["per_core_s"] / se["per_core_s"]
            sweep["rows"].insert(0, row1)
            res["batch_sweep"] = sweep
            if plot:
                png = out_dir / f"{_stem(info)}{tag}-batch.png"
                _section(res, "plot", S.plot_batch, sweep, scipy_t, single, png)
                res["batch_plot"] = str(png.name)

    if cfg["vf"] and peak is not None:
        res["vector_field"] = _section(res, "vector_field", S.vector_field_cost, make_workload(ex, 0.1), peak["gflops"])
    if cfg["vf"]:
        res["op_counts"] = _section(res, "op_counts", S.op_counts_vs_baseline)
    if cfg["grad"]:
        # the formulation the tuner differentiates (the default closed form (3)): reverse mode through
        # the rate form (2) gives NaN (benchmarks/README.md, "Gradients")
        res["gradients"] = _section(res, "gradients", S.gradients, make_workload(ex, cfg["grad_horizon"], hysteresis="closed-form"))
    if cfg["solver_study"]:
        ss = cfg["solver_study"]
        res["solver_study"] = _section(res, "solver_study", S.solver_study, ex, ss["horizon"], ss["solvers"], ss["rtols"])
    res["targets"] = targets(res)
    res["total_seconds"] = time.perf_counter() - start
    res["load_average_at_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    table = markdown(res)
    res["table_markdown"] = table
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{_stem(info)}{tag}.json"
    atomic_write_text(path, json.dumps(res, indent=1, default=_jsonable))
    res["path"] = str(path)
    print(table)
    print(f"\nwrote {path} ({res['total_seconds']:.0f} s)")
    return res


def _stem(info) -> str:
    return f"{machine_tag(info)}-{_dt.date.today().isoformat()}"


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _print_contenders(c):
    for name, e in c["contenders"].items():
        print(f"  {name}: {e.get('wall_s', float('nan')):.4f} s, err/ref {e['error_vs_reference']:.1f} "
              f"(<= {e['threshold']:.0f}: {e['agrees']})", flush=True)


# ---------------------------------------------------------------------------------------------
def targets(res) -> list[dict]:
    """The targets of issue 12 (item 3) and those of issue 6 that still apply, each met / missed.

    Every ratio is per core (wall x cores used, cores measured as process CPU / wall over the timed
    calls) and against the *best* numba contender, the fastest warm per-trajectory one that agrees
    with the reference, measured in this same run on the same workload."""
    out = []
    conts = res.get("contenders", [])
    missing = next((c.get("numba_missing") for c in conts if c.get("numba_missing")), None)
    sweep = res.get("batch_sweep")
    T_A = "vmapped ctrljax per trajectory at batch >= 256, per core, at least 3x faster than the best numba contender"
    if sweep:
        rows = [r for r in sweep["rows"] if r["batch"] > 1 and "speedup_per_core_vs_numba_best" in r]
        big = [r for r in rows if r["batch"] >= 256]
        if rows:
            r = max(big or rows[-1:], key=lambda r: r["speedup_per_core_vs_numba_best"])
            v = r["speedup_per_core_vs_numba_best"]
            out.append({"target": T_A, "value": v, "unit": "x faster", "at_batch": r["batch"], "vs": r["numba_best"],
                        "met": bool(big) and v >= 3,
                        "note": None if big else f"largest batch run was {r['batch']} (< 256): not measured in this mode"})
        else:
            out.append({"target": T_A, "value": None, "met": False, "note": f"no numba contender in this run ({missing})"})
    for c in conts:
        nb = c.get("best_numba")
        T_B = f"single ctrljax run within 2x of the best numba contender, per core ({c['example']}, {c['horizon_s']} s)"
        ctrl = c["contenders"].get("ctrljax (one run)", {})
        if nb is None or "per_core_s" not in ctrl:
            out.append({"target": T_B, "value": None, "met": False,
                        "note": "no agreeing numba contender was timed" + (f" ({c['numba_missing']})" if c.get("numba_missing") else "")})
            continue
        v = ctrl["per_core_s"] / c["contenders"][nb]["per_core_s"]
        out.append({"target": T_B, "value": v, "unit": "x the numba time", "vs": nb, "met": v <= 2})
    vf = res.get("vector_field")
    if vf:
        if "ratio_to_floor_per_lane" in vf:
            v = vf["ratio_to_floor_per_lane"]
            out.append({"target": f"per-lane vector-field evaluation (vmapped over {vf.get('lane_batch')}) within 3x of the FLOP floor",
                        "value": v, "unit": "x the floor", "met": v <= 3})
        v = vf["ratio_to_floor_constants"]
        out.append({"target": "cost per vector-field evaluation within 5x of the floor (fused loop, one lane; issue 6)",
                    "value": v, "unit": "x the floor", "met": v <= 5})
    for ex, r in ((res.get("op_counts") or {}).get("rows") or {}).items():
        out.append({"target": f"StableHLO ops per evaluation of the default vector field at least 5x below the baseline ({ex}; "
                              f"baseline {r['baseline_ops']:,}: {r['baseline']})",
                    "value": r["reduction"], "unit": f"x fewer ({r['stablehlo_ops']} ops)", "met": r["reduction"] >= 5})
    comp = [c["contenders"]["ctrljax (one run)"]["compile_s"] for c in conts if "ctrljax (one run)" in c["contenders"]]
    if comp:
        v = max(comp)
        out.append({"target": "compile <= 10 s for simulate (ctrljax single run, trace + compile; worst example)",
                    "value": v, "unit": "s", "met": v <= 10})
    g = res.get("gradients")
    if g:
        for k in ("reverse_RecursiveCheckpointAdjoint", "forward_mode_ForwardMode"):
            v = g[k]["compile_s"]
            out.append({"target": f"compile <= 20 s for a gradient ({k})", "value": v, "unit": "s", "met": v <= 20})
        for k in ("reverse_RecursiveCheckpointAdjoint", "forward_mode_ForwardMode"):
            v = g[k]["ratio_to_forward"]
            finite = bool(np.isfinite(g[k].get("rel_diff_vs_fd", np.nan)))
            out.append({"target": f"gradient ({k}) at most 5x a forward solve", "value": v, "unit": "x", "met": finite and v <= 5,
                        "note": None if finite else "the gradient is not finite (NaN): not a gradient"})
    return out


def _f(x, nd=3):
    if x is None:
        return "-"
    if isinstance(x, float):
        if not np.isfinite(x):
            return "nan"
        if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
            return f"{x:.2e}"
        return f"{x:.{nd}g}"
    return str(x)


def markdown(res) -> str:
    m = res["machine"]
    L = [f"Machine: {m['cpu_model']}, {m['cpu_cores']} cores, JAX {m['jax_version']} ({m['jax_backend']}, "
         f"device {m['device_kind']}), mode `{res['mode']}`, {res['date']}, load average at start "
         f"{m.get('load_average_at_start')}, total {res.get('total_seconds', float('nan')):.0f} s", ""]
    if res.get("peak_flops"):
        p = res["peak_flops"]
        L += [f"Measured peak: {p['gflops']:.1f} GFLOP/s (float64 matmul n={p['matmul_n']}).", ""]
    for c in res.get("contenders", []):
        L += [f"**Contenders, {c['example']}, {c['horizon_s']} s horizon** (rtol {c['rtol']:g}, atol {c['atol']:g}, "
              f"{c['n_save']} save points; reference DOP853 rtol 1e-11)", "",
              "| contender | warm wall / trajectory (s) | cores used | per core (s) | compile wall / CPU (s) | steps (rejected) | f evals | us / eval | error vs ref (local tols) | agrees |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for name, e in c["contenders"].items():
            steps = _f(e["stats"].get("steps"))
            if e["stats"].get("rejected") is not None:
                steps += f" ({e['stats']['rejected']})"
            comp = f"{_f(e.get('compile_s'))} / {_f(e.get('compile_cpu_s'))}"
            if e.get("numba_based"):
                comp = f"{_f(e.get('compile_s'))} ({'numba cache' if e.get('numba_cache_hit') else 'compiled'})"
            L.append(f"| {name} | {_f(e.get('wall_s'))} | {_f(e.get('cores_used'), 2)} | {_f(e.get('per_core_s'))} | {comp} | {steps} | "
                     f"{_f(e.get('evals'))} | {_f(e.get('us_per_eval'))} | {_f(e['error_vs_reference'])} (<= {e['threshold']:.0f}) | {'yes' if e['agrees'] else 'NO'} |")
        L.append("")
        rk = next((e for e in c["contenders"].values() if "steps_ctrljax" in e), None)
        if c.get("best_numba"):
            L.append(f"Best numba contender: **{c['best_numba']}**. The numba contenders run one thread; ctrljax (XLA) may use "
                     f"more, so the ratios below are per core (wall x cores used; cores used = process CPU / wall over the timed calls).")
        if rk:
            spread = rk.get("steps_with_rtol_moved_by_ulps") or []
            L.append(f"Steps: numba RK loop {rk['stats']['steps']} vs ctrljax {rk['steps_ctrljax']} "
                     f"(ratio {_f(rk['steps_over_ctrljax'])}); the same numba loop with rtol moved by +-1, 2 ulps: "
                     f"{', '.join(str(x) for x in spread)} steps (the step sequence is sensitive to rounding).")
        nr = c.get("numba_rhs")
        if nr:
            L.append(f"The numba RHS alone in a compiled loop: {_f(nr['us_per_eval_args'])} us / evaluation with the parameters "
                     f"passed as arrays (the RK loop's way, cached on disk), {_f(nr['us_per_eval_constants'])} us baked in as "
                     f"constants (the closure the Python-called contenders use).")
        if c.get("numba_missing"):
            L.append(f"No numba contender: {c['numba_missing']}.")
        L.append("")
    sw = res.get("batch_sweep")
    if sw:
        L += [f"**Vmapped ctrljax, {sw['example']}, {sw['horizon_s']} s horizon**", "",
              "| batch | wall (s) | per trajectory (s) | cores used | per trajectory per core (s) | trajectories/s | x vs one run | x vs best numba (per core) | x vs solve_ivp RK45 | x vs LSODA | compiled memory (MiB) | compile (s) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sw["rows"]:
            L.append(f"| {r['batch']} | {_f(r['wall_s'])} | {_f(r['per_trajectory_s'])} | {_f(r.get('cores_used'), 2)} | "
                     f"{_f(r.get('per_trajectory_per_core_s'))} | {_f(r['trajectories_per_s'])} | "
                     f"{_f(r.get('speedup_vs_single'))} | {_f(r.get('speedup_per_core_vs_numba_best'))} | "
                     f"{_f(r.get('speedup_vs_solve_ivp RK45'))} | {_f(r.get('speedup_vs_solve_ivp LSODA'))} | "
                     f"{_f(r.get('mem_total_mib'))} | {_f(r.get('compile_s'))} |")
        nb = next((r["numba_best"] for r in sw["rows"] if r.get("numba_best")), None)
        if nb:
            L.append("")
            L.append(f"Best numba contender on this workload: {nb} (one thread).")
        L.append("")
    g = res.get("gradients")
    if g:
        L += [f"**Gradients** of sum(y_end.cost) w.r.t. {len(g['wrt'])} gain scales ({', '.join(S.GAIN_NAMES)}), "
              f"{g['example']}, {g['horizon_s']} s", "",
              "| method | wall (s) | / forward | / finite differences | compile (s) | max rel diff vs FD |", "|---|---|---|---|---|---|"]
        L.append(f"| forward solve | {_f(g['forward']['wall_s'])} | 1 | - | {_f(g['forward']['compile_s'])} | - |")
        for k in ("reverse_RecursiveCheckpointAdjoint", "forward_mode_ForwardMode"):
            e = g[k]
            L.append(f"| {k} | {_f(e['wall_s'])} | {_f(e['ratio_to_forward'])} | {_f(e['ratio_to_finite_differences'])} | "
                     f"{_f(e['compile_s'])} | {_f(e['rel_diff_vs_fd'])} |")
        fd = g["finite_differences"]
        L.append(f"| central finite differences ({fd['solves']} solves) | {_f(fd['wall_s'])} | {_f(fd['ratio_to_forward'])} | 1 | - | - |")
        L.append("")
    vf = res.get("vector_field")
    if vf:
        L += ["**Vector field cost**", "", "| quantity | value |", "|---|---|",
              f"| FLOPs / evaluation (XLA cost analysis) | {_f(vf['flops_per_eval'])} |",
              f"| HLO ops (lowered StableHLO lines with ' = ') | {vf['hlo_ops']} |",
              f"| optimized HLO: ENTRY instructions / fusions | {vf.get('hlo_entry_instructions', '-')} / {vf.get('hlo_fusions', '-')} |",
              f"| floor = FLOPs / peak (us) | {_f(vf['floor_us'])} |",
              f"| fused loop, params constant (us / eval) | {_f(vf['us_per_eval_fused_params_as_constants'])} |",
              f"| fused loop, params as arguments (us / eval) | {_f(vf['us_per_eval_fused_params_as_arguments'])} |",
              f"| one Python call of the jitted f (us) | {_f(vf['us_per_eval_python_call'])} |",
              f"| ratio to floor (constants) | {_f(vf['ratio_to_floor_constants'])} |",
              f"| per lane, vmapped over {vf.get('lane_batch', '-')} (us / eval; cores used) | {_f(vf.get('us_per_lane_eval'))}; {_f(vf.get('lane_cores_used'), 2)} |",
              f"| per-lane ratio to floor | {_f(vf.get('ratio_to_floor_per_lane'))} |",
              f"| fraction of floor reached | {_f(vf['fraction_of_floor_reached'])} |", ""]
    ss = res.get("solver_study")
    if ss:
        L += [f"**Solver study**, {ss['example']}, {ss['horizon_s']} s, atol = rtol/100, reference dopri8 rtol 1e-12 "
              f"({ss['reference']['steps']} steps); state error = max over save points and raveled state components of "
              f"|z - ref| / max|ref|; output error = the same for the plant outputs y_m = x_(m,1) only", "",
              "| solver | rtol | steps | rejected | f evals | wall (s) | state error | output error | compile (s) |",
              "|---|---|---|---|---|---|---|---|---|"]
        for r in ss["rows"]:
            if "skipped" in r:
                L.append(f"| {r['solver']} | {r['rtol']:g} | skipped: {r['skipped']} | | | | | | |")
                continue
            L.append(f"| {r['solver']} | {r['rtol']:g} | {r['steps']} | {r['rejected']} | {_f(r['evals'])} | {_f(r['wall_s'])} | "
                     f"{_f(r['max_rel_error'])} | {_f(r.get('output_rel_error'))} | {_f(r['compile_s'])} |")
        rec = ss["recommendation"]
        L += ["", f"Recommendation: **{rec.get('solver')}** (rtol {rec.get('rtol')}) -- {rec.get('rule', rec.get('reason'))}."]
        sa = rec.get("state_accurate")
        if sa:
            L.append(f"Whole state: **{sa.get('solver')}** (rtol {sa.get('rtol')}) -- {sa['rule']}.")
        L.append("")
    t = res.get("targets")
    if t:
        L += ["**Targets**", "", "| target | measured | met |", "|---|---|---|"]
        for e in t:
            unit = f" {e['unit']}" if e.get("unit") and e.get("value") is not None else ""
            extra = f" (batch {e['at_batch']})" if "at_batch" in e else ""
            vs = f", vs {e['vs']}" if e.get("vs") else ""
            note = f"; {e['note']}" if e.get("note") else ""
            L.append(f"| {e['target']} | {_f(e['value'])}{unit}{extra}{vs}{note} | {'met' if e['met'] else 'missed'} |")
        L.append("")
    if res.get("errors"):
        L += ["**Errors**", ""] + [f"- {k}: {v}" for k, v in res["errors"].items()] + [""]
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="short horizons, batches 8 and 256, the vector-field and gradient sections")
    g.add_argument("--smoke", action="store_true", help="tiny run for CI (under a minute): contenders + a batch of 2")
    ap.add_argument("--horizon", type=float, default=None, help="override the contenders' horizon in seconds")
    ap.add_argument("--out", type=Path, default=RESULTS, help="results folder (default benchmarks/results)")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, help="run only these sections")
    ap.add_argument("--batches", nargs="+", type=int, help="override the vmapped batch sizes")
    ap.add_argument("--solvers", nargs="+", help="override the solver-study solvers")
    ap.add_argument("--examples", nargs="+", help="override the examples of the contenders section")
    ap.add_argument("--study-horizon", type=float, help="override the solver-study horizon in seconds")
    ap.add_argument("--tag", default="", help="suffix of the result file names, e.g. -batch")
    a = ap.parse_args(argv)
    mode = "smoke" if a.smoke else "quick" if a.quick else "full"
    res = run(mode, a.out, a.horizon, plot=not a.no_plot, only=a.only, batches=a.batches, solvers=a.solvers,
              examples=a.examples, tag=a.tag, study_horizon=a.study_horizon)
    return 1 if res.get("errors") else 0


if __name__ == "__main__":
    sys.exit(main())
