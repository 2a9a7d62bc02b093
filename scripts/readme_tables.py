"""Write the README's generated tables from the result files: ``python scripts/readme_tables.py [--check]``.

Every block between ``<!-- BEGIN generated:NAME -->`` and ``<!-- END generated:NAME -->`` in
README.md is replaced by the table NAME built from:

- ``results``: benchmarks/results/results-table.json (``scripts/results_table.py``);
- ``convergence``: benchmarks/results/convergence.json (``python -m benchmarks.convergence``);
- ``burst``: benchmarks/results/ex2-burst.json (``python -m benchmarks.burst``);
- ``reversals``: benchmarks/results/reversals.json (``python -m benchmarks.reversals``);
- ``perturbations-ex2``, ``perturbations-ex1``: benchmarks/results/ex2-perturbations.json and
  ex1-feasible-perturbations.json (``python -m benchmarks.perturbations --example EX [--label L]``);
- ``smoothness``: benchmarks/results/smoothness-map.json (``python -m benchmarks.smoothness_map``);
- ``stiffness``: benchmarks/results/stiffness-bound.json (``python -m benchmarks.stiffness_bound``);
  ``stiffness-monotone``: stiffness-bound-monotone.json (the same with ``--set D=2.5 --out ...``);
- ``step-limits``, ``step-floor``: benchmarks/results/step-limits.json (``python -m benchmarks.step_limits``);
- ``robustness-unknown-hysteresis``, ``robustness-previous-default``, ``robustness-eps-half``:
  benchmarks/results/robustness-unknown-hysteresis.json, -hf-energy.json and -eps-half.json
  (``python sweeps/make_robustness_unknown_hysteresis.py --collect DIR`` after the sweep);
- ``cma-partial-ise-ex{1,2}-20s-1000``: the CMA-ES seeds of benchmarks/work/tuning-budgets-ise-exN-20s-1000/
  not yet in benchmarks/results/tuning-budgets-ise-exN-20s-1000.json (their checkpoints);
- ``ci-timing``, ``notebook-smoke``: benchmarks/results/ci-timing.json (``python scripts/ci_timing.py``);
- ``dask-scale``: benchmarks/results/dask-scale.json (``python -m benchmarks.dask_scale``);
- ``bench-targets``: the quick benchmark run ``BENCH_QUICK`` (``make bench-quick``);
- ``op-counts``: benchmarks/results/op-counts.json (``python -m benchmarks.op_counts``);
- ``step-overhead``: benchmarks/results/step-overhead.json (``python -m benchmarks.step_overhead``);
- ``stage-loops``, ``stage-loops-rate``: benchmarks/results/stage-loops.json and stage-loops-rate.json
  (``python -m benchmarks.stage_loops [--hysteresis rate --no-unrolled --batch 0 --no-gradient --out ...]``);
- ``lockstep``: benchmarks/results/lockstep.json (``python -m benchmarks.lockstep``);
- ``lockstep-robustness``: benchmarks/results/lockstep-robustness-unknown-hysteresis.json
  (``python -m benchmarks.lockstep --steps-from benchmarks/results/robustness-unknown-hysteresis.json``);
- ``cpu-threads``: benchmarks/results/cpu-threads.json (``python -m benchmarks.cpu_threads``);
- ``gradient-validity``: benchmarks/results/gradient-validity.json (``python -m benchmarks.gradient_validity``);
- ``recomputation``: benchmarks/results/recomputation.json (``python -m benchmarks.recomputation``);
- ``tangent-error``: benchmarks/results/tangent-error.json (``python -m benchmarks.tangent_error``);
- ``tuning-budgets-ex1-5s``, ``tuning-budgets-ex1-5s-multistart``, ``tuning-budgets-ex2-5s``,
  ``tuning-budgets-ex2-5s-starts``: benchmarks/results/tuning-budgets-ex1-5s.json, -multistart.json,
  tuning-budgets-ex2-5s.json and -starts.json (``python -m benchmarks.tuning_budgets``);
- ``ise-sensitivity``, ``ise-sensitivity-line``: benchmarks/results/ise-sensitivity.json
  (``python -m benchmarks.ise_sensitivity``); ``ise-scan-check``: its ``--check``; ``ise-sensitivity-ex2``,
  ``ise-sensitivity-line-ex2``: ise-sensitivity-ex2.json (``--example ex2 --grids tau-m c_hat0``);
- ``tuning-verdict-ex1-5s``, ``tuning-verdict-ex2-5s``: the verdicts of tuning-budgets-ex1-5s.json and
  tuning-budgets-ex2-5s.json, one line each; ``tuning-verdict-ex1-5s-starts``, ``tuning-verdict-ex2-5s-starts``:
  the exploring starts of tuning-budgets-ex1-5s-multistart.json and tuning-budgets-ex2-5s-starts.json
  against the CMA-ES seeds of tuning-budgets-ex1-5s.json and tuning-budgets-ex2-5s.json;
  ``tuning-budgets-ex2-5s-lbfgs``, ``tuning-verdict-ex2-5s-lbfgs``: the L-BFGS runs of
  tuning-budgets-ex2-5s-lbfgs.json (``--optimizers lbfgs --budget 0``), the verdict against the same CMA-ES seeds;
  ``tuning-paths-ex2-5s-lbfgs``: how each of those runs went (training objective, line-search trials);
- ``tune-ex1-5s``, ``tune-ex1-5s-ise``: benchmarks/results/tune-ex1-5s/metrics.json and
  tune-ex1-5s-ise/metrics.json (``ctrljax tune sweeps/tune_ex1_5s.toml``, ``..._ise.toml``).
- ``tune-ex1-20s`` and its ``-cost`` and ``-path`` lines: benchmarks/results/tune-ex1-20s/ (metrics.json,
  history.json, time.txt; ``/usr/bin/time -v ctrljax tune sweeps/tune_ex1_feasible.toml --no-baseline``);
  ``tune-ex2-20s-recomputed-path``, ``-cost``: benchmarks/results/tune-ex2-20s-recomputed/ (the same for
  ``sweeps/tune_ex2.toml``, made before the tuner's loop sized its checkpoints);
- ``tune-ex2-20s`` and its ``-cost`` and ``-path`` lines: benchmarks/results/tune-ex2-20s/ (the same for
  ``sweeps/tune_ex2.toml`` with the fixed tuner, run in forward mode: docs/tuning.md "Tuning on 20 s");
- ``gradient-horizon``: benchmarks/results/gradient-horizon.json (``python -m benchmarks.gradient_horizon``);
  ``gradient-roughness``: gradient-horizon-ex2-own.json and -ex2-monotone.json (the same, ``--set D=... --direction-from``);
- ``tune-ex1-20s-reverse``, ``tune-ex2-20s-reverse`` and their ``-path``, ``-cost``, ``-cma`` and
  ``-checkpoints``, ``-targets``, ``-summary`` lines: the ready 20 s configs in reverse mode with the CMA-ES baseline (stop 42);
- ``tuning-budgets-ex2-20s``, ``tuning-verdict-ex2-20s``, ``tuning-repeat-ex2-20s``: benchmarks/results/
  tuning-budgets-ex2-20s.json (``sweeps/tune_ex2.toml`` at 20 s over three CMA-ES seeds, with ``--check``),
  its verdict line, and its CMA-ES seed 0 against the baseline in tune-ex2-20s-reverse/ (stop 43);
  ``tuning-budgets-ex1-20s``, ``tuning-verdict-ex1-20s``: tuning-budgets-ex1-20s.json (``sweeps/tune_ex1_feasible.toml``
  at 20 s, CMA-ES to 128 simulations over three seeds, the gradient tuner to 64; stop 44);
- ``u-peak``: benchmarks/results/u-peak.json (``python -m benchmarks.u_peak``: where max |u| is, what each grid sees);
  ``tune-ex1-20s-ise``, ``tune-ex2-20s-ise`` and their ``-path``, ``-cost``, ``-targets``, ``-summary`` lines: benchmarks/results/
  tune-ex*-20s-ise/ (``ctrljax tune sweeps/tune_ex*_ise.toml`` under ``/usr/bin/time -v``, stop 44);
  ``tune-ex1-20s-ise-multistart``, ``tune-ex2-20s-ise-multistart`` and their ``-path``, ``-cost``, ``-cma``, ``-targets``,
  ``-summary`` lines: the same objective with a multistart and a CMA-ES baseline (``sweeps/tune_ex*_ise_multistart.toml``, stop 45);
  ``tune-ex1-20s-ise-tuners``, ``tune-ex2-20s-ise-tuners``: both gradient runs on that objective against its CMA-ES baseline;
  ``tune-ex1-20s-ise-chat0`` and its ``-path``, ``-cost``, ``-targets``, ``-summary`` lines: the same objective with c_hat0
  trainable (``sweeps/tune_ex1_ise_chat0.toml``, stop 46), and ``tune-ex1-20s-ise-chat0-from-scan`` with its lines: the
  same from the scan's point (``sweeps/tune_ex1_ise_chat0_from_scan.toml``), and ``tune-ex2-20s-ise-chat0-from-scan`` with its lines
  (``sweeps/tune_ex2_ise_chat0_from_scan.toml``, stop 47); ``tuning-paths-ise-ex1-20s-lbfgs``: L-BFGS on it (stop 46);
  ``ise-cma-seeds-ex1``, ``ise-cma-seeds-ex2``: CMA-ES seeds 1, 2 on it (tuning-budgets-ise-ex*-20s.json) with seed 0, the baseline;
  ``tuning-budgets-ise-ex*-20s-pooled``, ``tuning-verdict-ise-ex*-20s-pooled``: all of those runs pooled
  (tuning-budgets-ise-ex*-20s-pooled.json: ``tuning_budgets.py --combine ... --import-tune ...``, then ``--check``);
- ``checkpoint-memory``: benchmarks/results/checkpoint-memory.json (``python -m benchmarks.checkpoint_memory``), and
  checkpoint-memory-event.json (the same before commit 5702ddb, with the loop's stops as a diffrax.Event).

The blocks may sit in README.md, benchmarks/README.md or docs/tuning.md (``DOCUMENTS``).
``--check`` exits 1 if a document is not what the result files say (nothing is written).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import sys
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "README.md"
DOCUMENTS = (README, ROOT / "benchmarks" / "README.md", ROOT / "docs" / "tuning.md")
#: the quick benchmark run the bench-targets block reports (rename when a newer run replaces it)
BENCH_QUICK = "cpu-amd_epyc-2c-2026-12-23-stop41.json"


def _g(x, digits=3):
    if x is None:
        return "–"
    if isinstance(x, float) and x != x:
        return "nan"
    return f"{x:.{digits}g}"


def _pair(values, digits=3):
    return ", ".join(_g(v, digits) for v in values)


def _status(r):
    if r["status"] == "ok":
        return "ok"
    return f"{r['status']} at t = {r['status_time']:.3g} s"


def results_table(doc, group) -> str:
    # rows from before Options.peak_points have max_abs_u on the save grid only, and no max_abs_u_save_grid
    kick = all("max_abs_u_save_grid" in r for r in doc["rows"] if r["group"] == group)
    u_head = "max \\|u\\| (with the kick at t ≈ 0) | max \\|u\\| on the save grid" if kick else "max \\|u\\|"
    head = (f"| case | t1 | status | steps | max \\|e\\|/bound | final \\|e\\| | {u_head} | TV/s of v (last 3/4) "
            "| ∫(e/μ)² | ĉ at end |")
    lines = [head, "|" + "---|" * (head.replace("\\|", "").count("|") - 1)]
    for r in (r for r in doc["rows"] if r["group"] == group):
        u = f"{_pair(r['max_abs_u'])} | {_pair(r['max_abs_u_save_grid'])}" if kick else _pair(r["max_abs_u"])
        lines.append(
            f"| {r['case']} | {r['t1']:g} s | {_status(r)} | {r['num_steps']:,} | {_pair(r['max_funnel_ratio'])} | "
            f"{_pair(r['final_abs_e'], 2)} | {u} | {_pair(r['v_variation_rate'])} | "
            f"{_pair(r['ISE_normalised'])} | {_pair(r['c_hat_end'] or [])} |")
    return "\n".join(lines)


def convergence_table(doc) -> str:
    sig = ("y", "e", "v", "u", "x_hat")
    head = "| example | run | steps | " + " | ".join(f"{k} max (rms)" for k in sig) + " | costs |"
    lines = [f"Horizon {doc['horizon_s']:g} s, errors on a {doc['save_dt_s'] * 1e3:g} ms grid relative to "
             "`ref-closed-form` (Dopri8, rtol 1e-10); `max` = max_t |a − b| / max_t |b|, `rms` the same in RMS; "
             "costs = max over the four integrals and outputs of |a/b − 1|."
             + (f" Measured on {doc['cpu_model']} (step counts move by tenths of a per cent from one CPU to another: XLA's "
                "code for each rounds differently)." if "cpu_model" in doc else ""), "", head, "|" + "---|" * (head.count("|") - 1)]
    for ex, d in doc["examples"].items():
        agree = d["reference_agreement"]
        ref_rate = d["references"]["ref-rate"]["num_steps"]
        lines.append(f"| {ex} | `ref-rate` (rate form (2), Dopri8 1e-10) | {ref_rate:,} | "
                     + " | ".join(f"{agree[k + '_max']:.1e} ({agree[k + '_rms']:.1e})" for k in sig) + f" | {agree['cost_max']:.1e} |")
        for name, r in d["candidates"].items():
            e = r.get("vs_ref_closed_form")
            cells = (" | ".join(f"{e[k + '_max']:.1e} ({e[k + '_rms']:.1e})" for k in sig) + f" | {e['cost_max']:.1e}") if e \
                else " | ".join(["–"] * 6)
            lines.append(f"| {ex} | {name} | {r['num_steps']:,} | {cells} |")
    return "\n".join(lines)


def _windows(windows) -> str:
    """'all in [a, b] s' or 'in n intervals: [a, b], [c, d] s'."""
    spans = ", ".join(f"[{lo:.3f}, {hi:.3f}]" for lo, hi in windows)
    return f"all in {spans} s" if len(windows) == 1 else f"in {len(windows)} intervals: {spans} s"


def burst_table(doc) -> str:
    """``benchmarks/burst.py``: where the convergence study's references disagree, the errors outside
    that window, the least damped mode before it, the c_hat floor probe and the stall check."""
    sig = ("y", "e", "v", "u", "x_hat")
    (lo, hi), m = doc["window"], doc["burst_output"]
    d = doc["runs"]["default"]
    lines = [f"{doc['example']} over {doc['horizon_s']:g} s on a {doc['save_dt_s'] * 1e3:g} ms grid (`python -m benchmarks.burst`, "
             f"{doc['wall_s'] / 60:.0f} min" + (f" on {doc['cpu_model']}" if "cpu_model" in doc else " here") + f"): the two references' v differ by more than {doc['threshold']:g} of max_t \\|v\\| at "
             f"{doc['unsettled_save_times']} save times, " + _windows(doc["windows"]) + f" (widened by {doc['pad_s'] * 1e3:g} ms), "
             f"the first on output {m}: a burst of chattering (the default run's TV/s of v in it {_pair(d['tv_rate_window'])}, against "
             f"{_pair(d['tv_rate_outside'])} from the last window's end to {doc['horizon_s']:g} s). Errors as in the convergence table, "
             "over the whole run / outside the windows (costs: whole run):", "",
             "| pair | " + " | ".join(sig) + " | costs |", "|---|" + "---|" * (len(sig) + 1)]
    for pair, e in doc["errors"].items():
        lines.append(f"| {pair} | " + " | ".join(f"{e['whole'][k]:.1e} / {e['outside'][k]:.1e}" for k in sig)
                     + f" | {e['whole']['costs']:.1e} |")
    loud = [r for r in doc["tv_rate_per_second"] if max(r["default"]) > 50]
    if loud:
        parts = []
        for r in loud:
            k = max(range(len(r["default"])), key=r["default"].__getitem__)
            parts.append(f"{r['t']:g}–{r['t'] + 1:g} s: {max(r['default']):.0f} (output {k + 1}, ĉ {r['c_hat'][0][k]:.3g} → {r['c_hat'][1][k]:.3g})")
        lines += ["", f"The default run's TV/s of v, per second instead of over [5, 20] s, is above issue 10's 50 in {len(loud)} of "
                  f"{len(doc['tv_rate_per_second'])} seconds: " + "; ".join(parts) + ". It differs from the closed-form reference "
                  f"by more than {doc['threshold']:g} (v) " + _windows(doc["default_windows"]) + "."]
    modes = [r for r in doc["modes"] if "zeta" in r]
    before = [r for r in modes if r["t"] < lo]
    after = [r for r in doc["modes"] if r["t"] > hi]
    max_real = max(r["max_real"] for r in doc["modes"] if r["t"] < lo)
    lines += ["", f"Along the default run (Jacobian every {1e3 * (doc['modes'][1]['t'] - doc['modes'][0]['t']):.0f} ms from "
              f"{doc['modes'][0]['t']:.2f} s): the least damped oscillatory mode has damping ratio ζ = {before[0]['zeta']:.3f} at "
              f"{before[0]['t']:.2f} s and {min(r['zeta'] for r in before):.3f} just before the first window "
              f"(λ = {before[-1]['eig'][0]:,.0f} ± {before[-1]['eig'][1]:,.0f}i 1/s, {100 * max(before[-1]['share']):.0f} % of its eigenvector in subsystem "
              f"{before[-1]['subsystem']}); the largest real part of any eigenvalue before it is "
              f"{max_real:.3g} 1/s" + (" (no growing mode)" if max_real <= 0 else "")
              + f". ĉ of output {m} goes "
              f"{before[-1]['c_hat'][m - 1]:.3g} → {after[-1]['c_hat'][m - 1]:.3g} across it (the chatter term)."]
    if "max_energy_per_second" in doc:
        E = doc["max_energy_per_second"]
        quiet = [max(x) for x, r in zip(E, doc["tv_rate_per_second"]) if max(r["default"]) <= 50 and r["t"] >= 1.0]
        noisy = [max(x) for x, r in zip(E, doc["tv_rate_per_second"]) if max(r["default"]) > 50 and r["t"] >= 1.0]
        lines += ["", "The chatter term's input, the normalised energy E of v above ω_c (dead zone κ_c = 0.3 at the default), "
                  f"peaks per second after 1 s at {_g(min(quiet), 2)}–{_g(max(quiet), 2)} in the seconds with TV/s ≤ 50"
                  + (f" and at {_g(min(noisy), 2)}–{_g(max(noisy), 2)} in the loud ones" if noisy else "")
                  + ": the dead zone sits between the two, the chattering is caught only after E has risen through it."]

    def variant_line(label, v, horizon):
        loud_v = [f"{i}–{i + 1} s" for i, x in enumerate(v["max_tv_rate_per_second"]) if x > 50]
        dv = v["default_vs_ref_rate"]
        line = (f"{label} over {horizon:g} s: {v['num_steps'][0]:,} steps (its rate-form reference "
                f"{v['num_steps'][1]:,}), TV/s of v above 50 in {len(loud_v)} second{'' if len(loud_v) == 1 else 's'} ({', '.join(loud_v) or 'none'}), differs from its reference by v {dv['v']:.1e}, "
                f"u {dv['u']:.1e}, x̂ {dv['x_hat']:.1e}, y {dv['y']:.1e} (" + (_windows(v["windows_vs_ref_rate"]) if v["windows_vs_ref_rate"]
                else "nowhere beyond the threshold") + f" for v); ISE_normalised {_pair(v['ISE_normalised'])} against the default's "
                f"{_pair(v['ISE_normalised_default'])}")
        if "c_hat_range" in v:
            top = [hi >= 0.999 * cap for hi, cap in zip(v["c_hat_range"][1], v["c_hat_max_param"])]
            line += f"; max ĉ {_pair(v['c_hat_range'][1])}" + (" (at the ceiling c_hat_max on output " + ", ".join(str(i + 1) for i, t in enumerate(top) if t) + ")" if any(top) else "")
            line += f"; E after 1 s peaks at {_g(max(max(x) for x in v['max_energy_per_second'][1:]), 2)}"
        return line

    for name, v in doc.get("variants", {}).items():
        lines += ["", variant_line(f"`--set {name}`", v, doc["horizon_s"]) + "."]
    if "cross_check" in doc:
        cc = doc["cross_check"]
        lines += ["", variant_line(f"The same `--set {' '.join(cc['sets'])}` on {cc['example']}", cc, doc["horizon_s"])
                  + f" ({cc['example']}'s default: {cc['default_num_steps']:,} steps, max ĉ {_pair(cc['default_c_hat_range'][1])})."]
    pr = doc["probe"]
    held, base = pr["c_hat_min = c_hat0"], pr["default c_hat_min"]
    win = held["windows_vs_ref_rate"]
    lines += ["", f"With ĉ held at or above ĉ(0) (`--set c_hat_min={pr['c_hat_min']:g}`, {pr['t1_s']:g} s; min ĉ "
              f"{_pair(held['min_c_hat'])} against {_pair(base['min_c_hat'])} at the default floor): the default run and the rate-form "
              f"reference differ by v {held['default_vs_ref_rate']['v']:.1e}, u {held['default_vs_ref_rate']['u']:.1e} "
              f"(at the default floor {base['default_vs_ref_rate']['v']:.1e}, {base['default_vs_ref_rate']['u']:.1e}), "
              + (f"beyond 1e-3 " + _windows(win) if win else "nowhere beyond 1e-3")
              + f"; TV/s of v from 1 s: {_pair(held['tv_rate'])} (default floor {_pair(base['tv_rate'])})."]
    sc = doc["stall_check"]
    lines += ["", f"The closed-form reference with the stall check on (stall_ratio {sc['stall_ratio']:g}, {sc['t1_s']:g} s): "
              + ("ok" if sc["status"] == "ok" else f"{sc['status']} at t = {sc['status_time']:.4g} s after {sc['num_steps']:,} steps")
              + "; the references run with it off (`stall_ratio=0`)."]
    return "\n".join(lines)


def reversals_table(doc) -> str:
    """The turning points of v and the bursts after them (benchmarks/reversals.py)."""
    grids = list(next(iter(next(iter(doc["examples"].values())).values()))["closed_form"]["tv_rate_last_3_4"])
    lines = [f"{doc['horizon_s']:g} s on a {doc['save_dt_s'] * 1e3:g} ms grid (`python -m benchmarks.reversals`, {doc['cpu_model']}). "
             f"A turn is a turning point of v after 20 ms of monotone motion; its slope is du/dv just after it, D − ρ s h of (2); "
             f"a burst is a turn after which v's TV/s over the next 20 ms exceeds {doc['burst_tv']:g}. "
             f"Each run at the default's tolerances (closed form (3)) and as its own rate-form reference (Dopri8, rtol 1e-10).", "",
             "| example | hysteresis | run | status | steps | turns (with a negative slope) | bursts after a negative / a non-negative slope "
             "| loudest turn without a burst / quietest burst (TV/s) | TV/s of v, last 3/4, on " + " / ".join(grids)
             + f" | seconds after the first with TV/s > {doc['smooth_tv']:g} | y, v, u, x̂, costs against the reference (max) | ISE_normalised | ĉ at end |",
             "|" + "---|" * 13]
    for ex, rows in doc["examples"].items():
        for name, row in rows.items():
            for kind, label in (("closed_form", "default tolerances"), ("rate_reference", "rate-form reference")):
                r = row[kind]
                tv = " / ".join(_pair(r["tv_rate_last_3_4"][g]) for g in grids)
                vs = row.get("vs_rate_reference") if kind == "closed_form" else None
                vs_cell = ", ".join(f"{vs[k]:.1e}" for k in ("y", "v", "u", "x_hat", "costs")) if vs else "–"
                loud = len(r["loud_seconds"])
                lines.append(f"| {ex} | {name} | {label} | {r['status']} | {r['num_steps']:,} | {r['turns']} ({r['negative_slope']}) | "
                             f"{r['bursts_after_negative']} / {r['bursts_after_nonnegative']} | {_g(r['loudest_non_burst'])} / {_g(r['quietest_burst'])} | "
                             f"{tv} | {loud} | {vs_cell} | {_pair(r['ISE_normalised'])} | {_pair(r['c_hat_end'])} |")
    lines.append("")
    for ex, rows in doc["examples"].items():
        name, row = next(iter(rows.items()))
        when = lambda r: ", ".join(f"{b['t']:.3f} s (output {b['output']}, slope {b['slope']:.2g}" + (", coupled" if b["coupled"] else "") + ")"
                                   for b in r["burst_turns"]) or "none"
        gains = lambda r: (f"the input gain (slope/ĉ)(μ∞/μ)² after the turns that burst (coupled: within 20 ms after a burst of the "
                           f"other output, left out) is at most {_g(r['highest_loop_gain_with_burst'])}, after the turns that did not at least "
                           f"{_g(r['lowest_loop_gain_without_burst'])}")
        lines.append(f"Bursts of {ex}, {name}: at default tolerances {when(row['closed_form'])}; "
                     f"rate-form reference {when(row['rate_reference'])}. At default tolerances, {gains(row['closed_form'])}.")
        lines.append("")
    return "\n".join(lines).rstrip()


def smoothness_table(doc) -> str:
    varpi = doc["varpi"]
    head = "| example | μ∞ | K = (4+τ)/μ∞² [1/s] | " + " | ".join(f"ϖ = {v:g}" for v in varpi) + " |"
    sets = doc.get("set") or {}
    held = ", ".join(f"{k} = {v}" for k, v in sets.items()) if sets else "the defaults (ĉ adaptive)"
    lines = [f"TV/s of v (max over outputs) on [{doc['window'][0]:g}, {doc['window'][1]:g}] s of a "
             f"{doc['horizon_s']:g} s run at {held}, {doc['save_dt_s'] * 1e3:g} ms grid; in brackets ϖK.", "",
             head, "|" + "---|" * (head.count("|") - 1)]
    for ex, d in doc["examples"].items():
        for mu in doc["mu_inf"]:
            cells = []
            for v in varpi:
                c = next(c for c in d["cells"] if c["varpi"] == v and c["mu_inf"] == mu)
                tv = _g(max(c["v_variation_rate"]), 2) if c["status"] == "ok" else f"{c['status']} at {c['num_steps']:,} steps"
                cells.append(f"{tv} ({c['varpi_times_K']:.2g})")
            K = cells and next(c for c in d["cells"] if c["mu_inf"] == mu)["varpi_times_K"] / next(
                c for c in d["cells"] if c["mu_inf"] == mu)["varpi"]
            lines.append(f"| {ex} | {mu:g} | {K:,.0f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def stiffness_table(doc) -> str:
    lines = ["| example | default run (solver, rtol) | steps taken | stability bound N_min, Dopri8 | N_min, Tsit5 "
             "| ∫ max\\|λ\\| dt (fast time constants) | max \\|λ\\| after 1 s |", "|" + "---|" * 7]
    for d in doc["examples"]:
        late = max(r["max_abs_eig"] for r in d["rows"] if r["t"] >= 1.0)
        example = d["example"] + "".join(f", `{x}`" for x in d.get("sets", []))
        lines.append(f"| {example} | {d['solver']}, {d['rtol']:g} | {d['default_steps']:,} | {d['N_min_dopri8']:,.0f} | "
                     f"{d['N_min_tsit5']:,.0f} | {d['fast_time_constants']:,.0f} | {late:,.0f} |")
    return "\n".join(lines)


def step_limits_table(doc) -> str:
    sig = ("y", "e", "v", "u", "x_hat")
    lines = ["Error shares along the default run (each accepted step taken again; share of the summed squared scaled error, "
             "and in brackets the steps in which the leaf holds the largest entry):", "",
             "| example | window | steps (rejected) | median step | leaves (share ≥ 0.1 %) | slope of the error norm in h where it crosses 1 |",
             "|" + "---|" * 6]
    for ex, d in doc["examples"].items():
        s = d["error_shares"]
        leaves = sorted(((k, v) for k, v in s["leaves"].items() if v["share"] >= 1e-3), key=lambda kv: -kv[1]["share"])
        cells = ", ".join(f"{k} {v['share']:.3f} ({v['steps_largest']:,})" for k, v in leaves)
        slopes = ", ".join(f"{r['slope_at_1']:.1f}" for r in s["norm_vs_length"])
        lines.append(f"| {ex} | [{s['window'][0]:g}, {s['window'][1]:g}] s | {s['steps']:,} ({s['rejected']:,}) | "
                     f"{s['median_step']:.2e} s | {cells} | {slopes} |")
    lines += ["", f"{doc['horizon_s']:g} s runs against `ref-closed-form` (Dopri8, rtol 1e-10; max-norm errors on a 1 ms grid as in the convergence table):", "",
              "| example | run | status | steps | " + " | ".join(sig) + " | costs |", "|" + "---|" * (5 + len(sig))]
    for ex, d in doc["examples"].items():
        ref = d["horizon_runs"]["reference"]
        lines.append(f"| {ex} | `ref-closed-form` | {ref['status']} | {ref['num_steps']:,} | " + " | ".join("–" for _ in sig) + " | – |")
        for name, r in d["horizon_runs"]["runs"].items():
            e = r.get("vs_ref_closed_form")
            cells = [f"{e[k + '_max']:.1e}" for k in sig] + [f"{e['cost_max']:.1e}"] if e else ["–"] * (len(sig) + 1)
            lines.append(f"| {ex} | {name} | {r['status']} | {r['num_steps']:,} | " + " | ".join(cells) + " |")
    fs = next(iter(doc["examples"].values()))["first_second"]
    lines += ["", f"The initial transient: the first {fs['horizon_s']:g} s against Dopri8 at rtol 1e-11 (max-norm errors relative "
              "to the reference's max, 10 ms grid):", "",
              "| example | run | status | steps (reference's) | x | x_hat | u | c_hat |", "|" + "---|" * 8]
    for ex, d in doc["examples"].items():
        f = d["first_second"]
        for name, r in f["runs"].items():
            lines.append(f"| {ex} | {name} | {r['status']} | {r['num_steps']:,} ({f['reference_steps']:,}) | "
                         + " | ".join(f"{r[k + '_max']:.1e}" for k in ("x", "x_hat", "u", "c_hat")) + " |")
    floors = {ex: d["tolerance_floor"] for ex, d in doc["examples"].items() if "tolerance_floor" in d}
    if floors:
        fl = next(iter(floors.values()))
        lines += ["", f"Steps against the tolerance (`tolerance_floor`): the default loop over {fl['horizon_s']:g} s, atol = rtol/100; "
                  f"accepted steps (rejected in brackets) and the median accepted step after {fl['settled_from_s']:g} s:", "",
                  "| example | solver | rtol | step cap | accepted (rejected) | median step |", "|" + "---|" * 6]
        for ex, f in floors.items():
            for r in f["rows"]:
                cap = f"{r['dt_max']:g} s" if r["dt_max"] else "–"
                end = "" if r["finished"] else f", stopped at t = {r['reached']:.3g} s"
                lines.append(f"| {ex} | {r['solver']} | {r['rtol']:g} | {cap} | {r['accepted']:,} ({r['rejected']:,}){end} | "
                             f"{r['median_step_settled']:.2e} s |")
    first = next(iter(next(iter(doc["examples"].values()))["implicit_probes"].values()))
    lines += ["", f"Implicit probes from the default run's state at t = {first['t0']:g} s to {first['t1']:g} s, through `MemoryRefresh`, "
              f"at most {first['max_steps']:,} steps (steps, rejected in brackets, and the median step; a run that stopped "
              "at its step budget says where; wall time of a compiled call):", ""]
    solvers = ("dopri8", "kvaerno5, VeryChord", "kvaerno5, Newton")
    lines += ["| example | c_hat | rtol | " + " | ".join(solvers) + " |", "|" + "---|" * (3 + len(solvers))]
    for ex, d in doc["examples"].items():
        for case, c in d["implicit_probes"].items():
            for rtol in sorted({r["rtol"] for r in c["rows"]}, reverse=True):
                cells = []
                for name in solvers:
                    r = next((r for r in c["rows"] if r["solver"] == name and r["rtol"] == rtol), None)
                    if r is None:
                        cells.append("–")
                        continue
                    where = "" if r["finished"] else f", stopped at t = {r['reached']:.4f} s"
                    cells.append(f"{r['steps']:,} ({r['rejected']:,}), {r['median_step']:.1e} s, {r['wall_s']:.2g} s wall{where}")
                label = "adaptive (default)" if case == "default" else "oracle, " + " ".join(f"`{x}`" for x in c["sets"])
                lines.append(f"| {ex} | {label} | {rtol:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def step_floor_line(doc) -> str:
    """The fewest solver steps (accepted + rejected) of step-limits.json's tolerance floor, per
    example, against the default's, with the accuracy it costs (the Dopri8 rows)."""
    parts = []
    for ex, d in doc["examples"].items():
        rows = [r for r in d["tolerance_floor"]["rows"] if r["finished"]]
        best = min(rows, key=lambda r: r["accepted"] + r["rejected"])
        default = next(r for r in rows if r["solver"] == "dopri8" and r["rtol"] == 1e-9 and not r["dt_max"])
        cap = f", step cap {best['dt_max']:g} s" if best["dt_max"] else ""
        parts.append(f"{ex}: fewest {best['accepted'] + best['rejected']:,} steps ({best['solver']}, rtol {best['rtol']:g}{cap}: "
                     f"{best['accepted']:,} accepted, {best['rejected']:,} rejected) against the default's "
                     f"{default['accepted'] + default['rejected']:,} ({default['rejected']:,} rejected)")
    return (f"Steps over {doc['horizon_s']:g} s against the tolerance (`python -m benchmarks.step_limits`, its tolerance floor; "
            "rtol 1e-4 to 1e-9, with and without a step cap): " + "; ".join(parts) + ".")


def _ok_share(runs) -> str:
    ok = sum(r["status"] == "ok" for r in runs)
    return f"{ok} of {len(runs)} runs ok ({100 * ok / len(runs):.0f} %)"


def robustness_table(doc) -> str:
    runs = doc["runs"]
    lines = [f"{_ok_share(runs)}, each 20 s at the defaults (`{doc['config']}`).", "",
             "| c | ρ | D/c | d_amp[m,2] | status | t reached | steps | TV/s of v | max \\|e\\|/bound |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(runs, key=lambda r: (r["status"] == "ok", r["t_end"], -r["num_steps"])):
        x = r["inputs"]
        c = [x["c[1]"], x["c[2]"]]
        extra = f" | {_pair(r['v_variation_rate'], 2)} | {_pair(r['max_funnel_ratio'], 2)}"
        lines.append(f"| {_pair(c)} | {_pair([x['rho[1]'], x['rho[2]']])} | {_pair([x['D[1]'] / c[0], x['D[2]'] / c[1]], 2)} | "
                     f"{_pair([x['d_amp[1,2]'], x['d_amp[2,2]']], 2)} | {r['status']} | {r['t_end']:.3g} s | {r['num_steps']:,}{extra} |")
    steps = sorted(r["num_steps"] for r in runs)
    tv = [v for r in runs if r["status"] == "ok" for v in r["v_variation_rate"]]
    lines += ["", f"Steps per run: median {steps[len(steps) // 2]:,}, largest {steps[-1]:,} (cap {doc['max_steps']:,})"
              + (f"; largest TV/s of v over the ok runs {max(tv):.3g} (10 ms save grid)." if tv else ".")]
    return "\n".join(lines)


def robustness_summary_line(doc) -> str:
    runs = doc["runs"]
    fails = [r for r in runs if r["status"] != "ok"]
    kinds = sorted({r["status"] for r in fails})
    line = f"{doc['c_hat_law']}: {_ok_share(runs)}"
    if fails:
        lo, hi = min(r["t_end"] for r in fails), max(r["t_end"] for r in fails)
        when = f"{lo:.3g} s" if lo == hi else f"{lo:.3g}–{hi:.3g} s"
        line += f"; the {'failure is' if len(fails) == 1 else 'failures are'} {', '.join(kinds)}, reached at t = {when}"
    steps = sorted(r["num_steps"] for r in runs if r["status"] == "ok")
    if steps:
        line += f"; the ok runs took {steps[0]:,}–{steps[-1]:,} steps"
    return line + f" (cap {doc['max_steps']:,})."


def _minutes(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s} s" if m else f"{s} s"


def ci_timing_line(doc) -> str:
    t, d = doc["make_test"], doc["make_demo"]
    line = (f"Measured on a fresh clone of commit `{doc['commit'][:7]}` ({doc['date']}, {doc['cpu_count']} cores; "
            f"`python scripts/ci_timing.py`): `make test` (`.ci/run`, the venv install included) {_minutes(t['wall_s'])}, "
            f"{t['passed']} tests passed" + (f", {t['failed']} failed" if t["failed"] else ""))
    if d is not None:
        line += f"; `make demo` after it (venv installed) {_minutes(d['wall_s'])}" + ("" if d["rc"] == 0 else f" (exit {d['rc']})")
    line += "."
    report = t.get("compile_report")
    if report:   # tests/compile_report.py: JAX's compile events per test, summed over both workers
        tot = report["total"]
        books = sum(c["wall_s"] for unit, c in report["per_file"].items() if "test_notebook_executes_in_smoke_mode" in unit)
        inproc = tot["wall_s"] - books
        share = lambda key: f"{tot.get(key, 0.0):,.0f} s ({100 * tot.get(key, 0.0) / inproc:.0f} %)"
        line += (f" Summed over both workers the tests took {tot['wall_s']:,.0f} s: the four notebook smoke runs "
                 f"{books:,.0f} s (in their own kernels, not broken down), the rest {inproc:,.0f} s, of which XLA's backend "
                 f"compile {share('backend_compile_s')} for {tot.get('backend_compile_n', 0):,} programs, tracing "
                 f"{share('trace_s')}, lowering {share('lower_s')}; the persistent cache's hits saved "
                 f"{tot.get('cache_saved_s', 0.0):,.0f} s ({tot.get('cache_saved_n', 0)} programs; `tests/compile_report.py`).")
    return line


def notebook_smoke_line(doc) -> str:
    """Each notebook's smoke run in the fresh-clone ``make test`` of ``scripts/ci_timing.py``."""
    per = doc["make_test"]["compile_report"]["per_file"]
    runs = {unit.split("[", 1)[1].rstrip("]"): c["wall_s"] for unit, c in per.items() if "test_notebook_executes_in_smoke_mode[" in unit}
    return (f"Smoke runs (`CTRLJAX_SMOKE=1`) in the fresh-clone `make test` of commit `{doc['commit'][:7]}` ({doc['date']}, "
            f"{doc['cpu_count']} cores, beside the other worker's tests): "
            + ", ".join(f"{name} {_minutes(t)}" for name, t in sorted(runs.items())) + ".")


def compile_cache_line(doc) -> str:
    """``benchmarks/compile_cache.py``: a fresh process's first simulate with and without JAX's cache."""
    b = doc["best_first_simulate_s"]
    return (f"Measured (`python -m benchmarks.compile_cache`, commit `{doc['commit']}`, {doc['cpu_cores']} cores, best of "
            f"{doc['repeats']} fresh processes each): the first `ctrljax.simulate({doc['example']!r}, t1={doc['t1']})` of a process "
            f"takes {b['default']:.1f} s by default and {b['nan, cache warm']:.1f} s from a warm cache "
            f"({doc['warm_over_default']:.2f}x); the run that writes the cache {b['nan, cache cold']:.1f} s, "
            f"`EQX_ON_ERROR=nan` without a cache {b['nan, no cache']:.1f} s; "
            + ("every run took the same steps to the same ISE" if doc["same_result_in_every_row"] else "the runs differ in steps or ISE")
            + f" (load average {doc['load_average_at_start'][0]:.1f} at the start).")


def dask_scale_table(doc) -> str:
    a, b, o, e = doc["in_process"], doc["dask_local"], doc["noop_tasks"], doc["estimate_1e6_runs_20s"]
    lines = [f"`{doc['config']}`, its first {doc['samples']} samples, horizon {doc['t1']:g} s, chunks of {doc['chunk']}, "
             f"{doc['cpu_count']} cores (`python -m benchmarks.dask_scale`):", "",
             "| | wall | runs/s | first chunk (compiles) | later chunks |", "|---|---|---|---|---|",
             f"| in process | {a['wall_s']:.1f} s | {a['runs_per_s']:.3f} | {a['chunk_wall_s'][0]:.1f} s | "
             f"{_pair(a['chunk_wall_s'][1:])} s |",
             f"| `--dask local:{doc['workers']}` | {b['wall_s']:.1f} s (+ {doc['cluster_startup_s']:.1f} s cluster start) | "
             f"{b['runs_per_s']:.3f} | {_pair(sorted(b['chunk_wall_s'])[-doc['workers']:])} s (the {doc['workers']} longest: one compile per worker) | "
             f"{_pair(sorted(b['chunk_wall_s'])[:-doc['workers']])} s |", "",
             f"`local:{doc['workers']}` / in process: {b['runs_per_s'] / a['runs_per_s']:.2f}x the runs per second. "
             f"The two `results.nc` are {'identical, variable for variable (statuses, steps, metrics)' if doc['datasets_identical'] else 'NOT identical: ' + ', '.join(doc['variables_that_differ'])}. "
             f"Scheduling overhead per task (no-op tasks returning a chunk-sized {o['result_bytes']:,}-byte result): "
             f"{1e3 * o['latency_s']:.1f} ms one at a time, {1e3 * o['pipelined_per_task_s']:.1f} ms pipelined. "
             f"Estimate for 1,000,000 runs of 20 s: {e['steps_per_run_20s']:,} steps per run ({e['source']}) x "
             f"{1e6 * e['s_per_lane_step']:.0f} µs per step and lane (measured above, later in-process chunks) = "
             f"{e['core_hours']:,.0f} core-hours, {e['hours_on_1000_cores']:.1f} h on 1,000 one-core workers "
             f"({e['note']})."]
    return "\n".join(lines)


def bench_targets_table(doc) -> str:
    m = doc["machine"]
    lines = [f"`make bench-quick` on {m['cpu_model']} ({m['cpu_cores']} cores, load average at start "
             f"{_pair(m.get('load_average_at_start') or [], 2)}), {doc['date']}, file `results/{BENCH_QUICK}`:", "",
             "| target | measured | met |", "|---|---|---|"]
    sys.path.insert(0, str(ROOT))
    from benchmarks.run import targets  # the rules of the current tree, applied to the run's measurements

    for t in targets(doc):
        where = f" (batch {t['at_batch']})" if "at_batch" in t else ""
        vs = f" vs {t['vs']}" if t.get("vs") else ""
        note = f"; {t['note']}" if t.get("note") else ""
        lines.append(f"| {t['target']} | {_g(t['value'])} {t.get('unit', '')}{where}{vs}{note} | {'met' if t['met'] else '**missed**'} |")
    fd = (doc.get("gradients") or {}).get("finite_differences")
    if fd:  # a check on the timings: n central-difference solves are n forward solves of work
        lines += ["", f"Check on the gradient timings: the {fd['solves']} finite-difference solves of the same run took "
                  f"{fd['ratio_to_forward']:.3g}x one forward solve, for {fd['solves']}x the work."]
    return "\n".join(lines)


def perturbations_line(doc) -> str:
    """One row per label of ``benchmarks/perturbations.py``'s JSON: how the default run ends, how many
    of it and its rounding-level perturbations end ok, their step range and ISE_normalised spread, and
    where the others end (with the stall-check probe of a run that ends solver_failed)."""
    first = next(iter(doc["labels"].values()))
    n = len(first["rows"])

    def ending(r):
        text = f"{r['status']} in {r['num_steps']:,} steps" if r["status"] == "ok" else \
            f"{r['status']} at t = {r['t_end']:.4g} s after {r['num_steps']:,} steps"
        probe = []
        for q in r.get("stall_ratio_probe", []):
            setting = f"stall_ratio {q['stall_ratio']:g}" if q["stall_ratio"] else "the stall check off"
            probe.append(f"with {setting}: {q['status']} at t = {q['t_end']:.4g} s after {q['num_steps']:,} steps")
        return text + (f" ({'; '.join(probe)})" if probe else "")

    lines = [f"{doc['example']} over {_g(first['horizon'])} s, the default run and {n - 1} perturbations of it at the "
             f"level of its rounding (x_1,1(0) times 1 ± 1e-13, 1e-11, 1e-9, and rtol times 0.99, 1.01; "
             f"`python -m benchmarks.perturbations --example {doc['example']}`, {first['machine']['cpu_model']}); "
             f"spread = (max − min)/mean over the runs that end ok:", "",
             "| code | commit | the default run | end ok | steps of those | ISE_normalised (spread) | the others |",
             "|---|---|---|---|---|---|---|"]
    for label, entry in doc["labels"].items():
        rows = entry["rows"]
        ok = [r for r in rows if r["status"] == "ok"]
        default = next(r for r in rows if r["run"] == "default")
        steps = ise = "–"
        if ok:
            st = [r["num_steps"] for r in ok]
            arr = np.array([r["ISE_normalised"] for r in ok])
            spread = (arr.max(0) - arr.min(0)) / arr.mean(0)
            steps = f"{min(st):,}–{max(st):,}"
            ise = f"{_pair(arr.mean(0), 4)} ({_pair(spread, 2)})"
        others = "; ".join(f"{r['run']}: {ending(r)}" for r in rows if r["status"] != "ok" and r is not default) or "–"
        lines.append(f"| {label} | {entry['commit']} | {ending(default)} | {len(ok)} of {len(rows)} | {steps} | {ise} | {others} |")
    return "\n".join(lines)


def op_counts_table(doc) -> str:
    before, after = doc["before"], doc["after"]
    lines = [f"Per evaluation of the flat vector field, parameters as constants (`python -m benchmarks.op_counts`; "
             f"before: commit {before['commit']}, after: commit {after['commit']}):", "",
             "| workload | StableHLO ops | arithmetic ops | XLA kernels (fusions) | FLOPs | state size |", "|---|---|---|---|---|---|"]
    for k, a in after["rows"].items():
        b = before["rows"][k]
        cell = lambda q, digits=4: f"{_g(b[q], digits)} → {_g(a[q], digits)} ({b[q] / a[q]:.2g}x)"
        lines.append(f"| {k} | {cell('stablehlo_ops')} | {cell('arithmetic_ops')} | {cell('fusions')} | "
                     f"{_g(b['flops'], 4)} → {_g(a['flops'], 4)} | {b['state_size']} → {a['state_size']} |")
    defaults = [(k.split(" / ")[0], before["rows"][k.replace("closed-form", "rate")], a) for k, a in after["rows"].items()
                if k.endswith("closed-form") and k.replace("closed-form", "rate") in before["rows"]]
    if defaults:
        lines += ["", "Each default field against the default before (issue 12's count: the rate form (2) was the default at "
                  f"{before['commit']}, the closed form (3) is now): "
                  + "; ".join(f"{ex} {b['stablehlo_ops']} → {a['stablehlo_ops']} ({b['stablehlo_ops'] / a['stablehlo_ops']:.2f}x)"
                              for ex, b, a in defaults) + "."]
    for k, a in after["rows"].items():
        if "by_source" in a and k.endswith("closed-form"):
            lines += ["", f"Where the after field's ops come from, {k} (StableHLO ops per file of `ctrljax/`): "
                      + ", ".join(f"{src} {n}" for src, n in a["by_source"].items()) + "."]
    g = after.get("stage_guard")
    if g:
        label = {"none": "without it", "input": "its input `where` alone", "output": "its output `where` alone", "both": "both (the field)"}
        lines += ["", f"The stage guard of `ClosedLoop.flat_vector_field`, {g['workload']} (ops / kernels / FLOPs): "
                  + "; ".join(f"{label[k]} {g[k]['stablehlo_ops']} / {g[k]['fusions']} / {_g(g[k]['flops'], 4)}" for k in label) + "."]
        if "timing" in g:
            tm = g["timing"]
            rel = lambda k, q: f"{g[k][q]:.3g} µs ({g[k][q] / g['none'][q] - 1:+.0%})"
            lines += ["", f"Their wall time (`--time`; a chain of {tm['chain']:,} evaluations each feeding the next, and per lane of "
                      f"a {tm['lane_chain']}-long chain vmapped over {tm['lanes']} states; best of {tm['repeats']} interleaved rounds): "
                      + "; ".join(f"{label[k]} {rel(k, 'us_per_eval')} per evaluation, {rel(k, 'us_per_lane_eval')} per lane" for k in label)
                      + " (in brackets: against the field without the guard)."]
    ag = after.get("against")
    if ag:
        lines += ["", f"Against commit `{ag['rev']}` (`--against {ag['rev']}`: both trees' default field, closed form, in one process, "
                  f"interleaved; chain of {ag['chain']:,} evaluations / per lane of {ag['lanes']} states, best of {ag['repeats']}): "
                  + "; ".join(f"{ex} {r['rev']['stablehlo_ops']} → {r['tree']['stablehlo_ops']} ops, "
                              f"{r['rev']['us_per_eval']:.3g} → {r['tree']['us_per_eval']:.3g} µs per evaluation "
                              f"({r['tree']['us_per_eval'] / r['rev']['us_per_eval'] - 1:+.0%}), "
                              f"{r['rev']['us_per_lane_eval']:.3g} → {r['tree']['us_per_lane_eval']:.3g} µs per lane "
                              f"({r['tree']['us_per_lane_eval'] / r['rev']['us_per_lane_eval'] - 1:+.0%})" for ex, r in ag["rows"].items()) + "."]
    return "\n".join(lines)


def step_overhead_table(doc) -> str:
    u = doc["us_per_step"]
    return "\n".join([
        f"{doc['steps']:,} Dopri8 steps of {doc['stages']} evaluations, ex1-feasible rate form, state of {doc['state_size']} "
        f"(`python -m benchmarks.step_overhead`, µs per step, best of 3):", "",
        "| the 13 evaluations of a step ... | µs per step |", "|---|---|",
        f"| in a plain `fori_loop` | {u['bare_loop']:.1f} |",
        f"| in a hand-written RK step with a (13, n) stage buffer | {u['stage_buffer_loop']:.1f} |",
        f"| in `diffeqsolve` (Dopri8, constant step) | {u['diffrax_fixed_step']:.1f} |",
        f"| `diffeqsolve` of `-z + sin t` (diffrax's own work) | {u['diffrax_trivial_field']:.1f} |", "",
        f"One evaluation costs {doc['us_per_evaluation_bare']:.2f} µs in the plain loop and "
        f"{doc['us_per_evaluation_in_diffrax']:.2f} µs inside diffrax's stage loop ({doc['in_diffrax_over_bare']:.1f}x)."])


def stage_loops_table(doc) -> str:
    """``benchmarks.stage_loops``: one run of each example, a vmapped batch and (closed form) the
    reverse-mode gradient, under each Runge-Kutta stage loop."""
    form = doc.get("hysteresis", "closed-form")
    what = "the default closed form (3)" if form == "closed-form" else "the rate form (2)"
    batch = f", a vmapped batch of {doc['batch']} runs over {doc['batch_t1']:g} s" if doc["batch"] else ""
    cmd = "python -m benchmarks.stage_loops" + ("" if form == "closed-form" else f" --hysteresis {form} --no-unrolled --batch 0 --no-gradient")
    lines = [f"The closed loop with {what}: one run over {doc['t1']:g} s at a time{batch} (`{cmd}`, "
             f"{doc['machine']['cpu_model'].split('(')[0].strip()}, best of 3, variants interleaved; for a batch the µs "
             "per step are per lock-step of all its lanes):", "",
             "| example | runs | loops | compile + first run (s) | warm wall (s) | steps | µs per step | solution equal to the first row's |",
             "|---|---|---|---|---|---|---|---|"]
    for kind, label in (("single", "one"), ("batch_runs", f"{doc['batch']} vmapped")):
        for ex, rows in doc[kind].items():
            for name, r in rows.items():
                if isinstance(r, dict):
                    lines.append(f"| {ex} | {label} | {name} | {r['compile_and_first_s']:.1f} | {r['warm_s']:.2f} | {r['steps']:,} | "
                                 f"{r['us_per_step']:.1f} | {'to the bit' if r['bitwise_equal_to_default'] else 'no (rounding)'} |")
    grads = doc.get("gradients") or {}
    if grads:
        t1 = next(iter(grads.values()))["t1"]
        lines += ["", f"The gradient of sum(y_end.cost) in the scale factors of gamma, delta and m, over {t1:g} s:", "",
                  "| example | method | compile + first run (s) | warm wall (s) | max difference from forward-mode AD (relative) |",
                  "|---|---|---|---|---|"]
        for ex, g in grads.items():
            for name, r in g.items():
                if isinstance(r, dict):
                    diff = r.get("rel_diff_vs_forward_mode")
                    lines.append(f"| {ex} | {name} | {r['compile_and_first_s']:.1f} | {r['warm_s']:.3f} | "
                                 f"{'(the reference)' if diff is None else f'{diff:.1e}'} |")
    return "\n".join(lines)


def lockstep_model_line(doc) -> str:
    """``benchmarks.lockstep --steps-from``: a finished sweep's waste, modelled from its step counts."""
    q = doc["steps_quantiles"]
    cells = []
    for c, r in doc["by_chunk"].items():
        rb = r["rebatched"]
        cells.append(f"chunk {c}{' (the config' + chr(39) + 's)' if int(c) == doc['chunk'] else ''}: {r['as_run']['waste']:.0%} as run, "
                     f"{r['sorted_by_measured_steps']['waste']:.0%} in the best order"
                     + (f", {rb['waste']:.0%} re-batched ({rb['runs_continued']} runs continued)" if rb else ""))
    return (f"`{doc['config']}` modelled from its {doc['runs']} recorded step counts (`{doc['source']}`; "
            f"`python -m benchmarks.lockstep --steps-from {doc['source']}`, no solve): steps per run median {q['0.5']:,.0f}, "
            f"max {q['1.0']:,.0f}; lock-step waste " + "; ".join(cells) + ". (The recorded counts are the sweep's own, "
            "re-batched where a run outran the first pass, so the model's one-pass counts are approximate for those runs.)")


def lockstep_table(doc) -> str:
    q = doc["steps_quantiles"]
    lines = [f"`{doc['config']}`, {doc['samples']} runs of {doc['t1_s']:g} s, chunk {doc['chunk']}, stall_ratio {doc['stall_ratio']:g}"
             f"{' (off)' if not doc['stall_ratio'] else ''} (`python -m benchmarks.lockstep`): "
             f"steps per run in one pass min {q['0.0']:,.0f}, median {q['0.5']:,.0f}, 90 % {q['0.9']:,.0f}, max {q['1.0']:,.0f} "
             f"({sum(s != 'ok' for s in doc['status'])} not ok: {', '.join(sorted(set(s for s in doc['status'] if s != 'ok')))}); "
             f"Spearman(steps, max|e(0)|/μ₀) = {doc['spearman_steps_vs_initial_funnel_ratio']:.2f}.", ""]
    m = doc.get("measured")
    if m:
        w = m["wall_s"]
        diff = m["max_relative_difference_ok_runs"]
        cont = sum(st > m["first_pass_steps"] for st in m["steps_rebatched"])
        why = (f"{cont} runs continued in the second pass" if cont else
               "no run needed the second pass, so the two did the same work and the ratio is run-to-run noise")
        lines += [f"**Measured, same process:** one pass {w['one_pass']:.0f} s, re-batched (first pass {m['first_pass_steps']:,} steps "
                  f"per run) {w['rebatched']:.0f} s: **{m['speedup']:.2f}x** ({why}), both including compilation; statuses "
                  f"{'identical' if m['same_statuses'] else 'DIFFERENT'}; on the runs ok in both, the largest relative difference of "
                  f"ISE {diff['ISE']:.1e}, control energy {diff['control_energy']:.1e}, max|u| {diff['max_abs_u']:.1e} "
                  "(a continued run is another solution at the same tolerances).", ""]
    lines += ["Waste = 1 − Σ steps / (chunk × slowest lane), in lane-steps from the one-pass counts, per chunking:", "",
              "| chunk | as run | sorted by max\\|e(0)\\|/μ₀ | sorted by the measured steps (best possible order) | re-batched (model of what `ctrljax.sweep` does) |",
              "|---|---|---|---|---|"]
    for c, r in doc["by_chunk"].items():
        rb = r.get("rebatched")
        rb_cell = f"{rb['waste']:.0%} ({rb['speedup_vs_as_run']:.2f}x fewer lane-steps than as run, {rb['runs_continued']} runs continued)" if rb else "off"
        lines.append(f"| {c} | {r['as_run']['waste']:.0%} | {r['sorted_by_initial_funnel_ratio']['waste']:.0%} | "
                     f"{r['sorted_by_measured_steps']['waste']:.0%} | {rb_cell} |")
    rho = doc.get("spearman_steps_vs_inputs", {})
    if rho:
        lines += ["", f"Rank correlation of the steps with each sampled input: largest |Spearman| "
                      f"{max(abs(v) for v in rho.values()):.2f} ({', '.join(f'{k} {v:+.2f}' for k, v in rho.items())})."]
    return "\n".join(lines)


def stalls_table(doc) -> str:
    stiff_names = list(doc["rows"][0]["stiff_runs"])
    lines = [f"`{doc['config']}`, the first {doc['samples']} draws over {doc['t1_s']:g} s, max_steps {doc['max_steps']:,}, and the "
             f"stiffest starts the solver gets through ({'; '.join(stiff_names)}) over {doc['stiff_t1_s']:g} s (`python -m benchmarks.stalls`):", "",
             "| stall_ratio | cut: statuses | cut: runs ok with the check off that fail | cut: largest relative ISE difference of the others "
             "| cut: steps of all runs | cut: wall | " + " | ".join(f"{n}: status, steps" for n in stiff_names) + " |",
             "|---|---|---|---|---|---|" + "---|" * len(stiff_names)]
    for r in doc["rows"]:
        st = ", ".join(f"{n} {k}" for n, k in r["statuses"].items())
        label = f"{r['stall_ratio']:g}" if r["stall_ratio"] else "0 (off)"
        ise = "–" if r["max_rel_ISE_difference_ok_runs"] is None else f"{r['max_rel_ISE_difference_ok_runs']:.1e}"
        stiff = " | ".join(f"{v['status']}, {v['steps']:,}" for v in r["stiff_runs"].values())
        lines.append(f"| {label} | {st} | {r['ok_runs_failed']} | {ise} | {r['total_steps']:,} | {r['wall_s']:.0f} s | {stiff} |")
    lines.append("")
    lo, hi = doc["smallest_ratio_catching_every_stall"], doc["largest_ratio_touching_no_finishing_run"]
    lines.append(f"Every stall is caught from stall_ratio = {lo:g}; no finishing run is touched up to {hi:g}; the default is "
                 f"{doc['default_stall_ratio']:g}." if lo and hi else "The two sides do not leave a window here.")
    nom = "; ".join(f"{ex}: {v['steps_default']:,} steps with the default, {v['steps_off']:,} with the check off, both {v['status_default']}, "
                    f"max |Δe| {v['max_abs_e_difference']:.1e}" for ex, v in doc["nominal_20s"].items())
    lines.append(f"The nominal 20 s runs: {nom}.")
    return "\n".join(lines)


def cpu_threads_table(doc) -> str:
    nb = doc["numba_rk_loop_s"]
    label = {"default": "default (all cores visible, one device)", "pinned": "pinned to one core (`taskset -c 0`)",
             "devices": "one host device per core, batch sharded (`--devices`)"}
    lines = [f"ex1-feasible, rate form, {doc['horizon_s']:g} s, warm, best of 3 (`python -m benchmarks.cpu_threads`, "
             f"{doc['machine']['cpu_model']}, {doc['machine']['cpu_cores']} cores); numba RK loop {1e3 * nb:.1f} ms (one thread):", "",
             f"| ctrljax | single run | cores | / numba, per core | vmapped batch of {doc['batch']}, per trajectory | cores | per trajectory per core vs numba |",
             "|---|---|---|---|---|---|---|"]
    for mode, r in doc["modes"].items():
        lines.append(f"| {label.get(mode, mode)} | {1e3 * r['single_wall_s']:.0f} ms | {r['single_cores_used']:.2f} | "
                     f"{r['single_per_core_over_numba']:.1f}x | {1e3 * r['batch_per_trajectory_s']:.1f} ms | {r['batch_cores_used']:.2f} | "
                     f"{r['batch_per_trajectory_per_core_speedup_vs_numba']:.2f}x |")
    return "\n".join(lines)


def gradient_validity_table(doc) -> str:
    h0, h1 = doc["steps"]
    lines = [f"`{doc['config']}`'s objective, nominal scenario, `gamma` (4 entries) trainable; relative errors "
             f"‖a − b‖/‖b‖, FD = central differences in z at h = {h0:g} (`python -m benchmarks.gradient_validity`):", "",
             f"| model | t1 | steps | FD h = {h0:g} vs {h1:g} (is there a derivative at that scale?) | forward AD (ForwardMode) vs FD | "
             "reverse AD (RecursiveCheckpointAdjoint, default checkpoints) vs FD | reverse AD, every step checkpointed, vs FD | "
             "objective from 3 compiled programs, spread | `ctrljax/` as of |",
             "|---|---|---|---|---|---|---|---|---|"]
    order = {v: i for i, v in enumerate(dict.fromkeys(r["variant"] for r in doc["rows"]))}   # as measured
    # rows without the every-step column were measured before the stage guard (ClosedLoop.flat_vector_field),
    # when reverse mode through the rate form was nan
    for r in sorted(doc["rows"], key=lambda r: (order[r["variant"]], r["t1"])):
        new = "reverse_every_step_vs_fd" in r
        rev = ("NaN" if new else "NaN (before the stage guard)") if r["reverse_vs_fd"] != r["reverse_vs_fd"] else f"{r['reverse_vs_fd']:.1e}"
        every = f"{r['reverse_every_step_vs_fd']:.1e}" if new else "–"
        lines.append(f"| {r['variant']} | {r['t1']:g} s | {r['num_steps']:,} | " if new else f"| {r['variant']} | {r['t1']:g} s | – | ")
        code = r.get("code")
        code = (code["ctrljax_commit"] + (" + local changes" if code.get("ctrljax_dirty") else "")) if code else "not recorded (stop 35 or earlier)"
        lines[-1] += (f"{r['fd_self_consistency']:.1e} | {r['forward_vs_fd']:.1e} | {rev} | {every} | "
                      f"{r['objective_spread']:.0e} | {code} |")
    return "\n".join(lines)


def recomputation_table(doc) -> str:
    """benchmarks/recomputation.py: reverse mode's gradient by number of checkpoints, against one per step."""
    ck = doc["few_checkpoints"]
    losses = doc["rows"][0]["losses"]
    lines = [f"Gradients of {len(losses)} losses ({'; '.join(losses)}) in scales of γ, δ, m, against reverse mode with one "
             f"checkpoint per step (nothing recomputed): `=` bitwise equal, else the largest ‖a − b‖/‖b‖ over the "
             f"losses (`python -m benchmarks.recomputation`, max_steps = {doc['max_steps']:,}):", "",
             f"| workload | steps | diffrax's default checkpoints | {ck} checkpoints | forward mode (ForwardMode) |",
             "|---|---|---|---|---|"]
    names = {"none": "", "no-threshold": ", turning-point check without its noise threshold",
             "no-turning": ", no turning-point check (u's error zero)"}
    cell = lambda v: "=" if v["bitwise"] else f"{v['rel']:.1e}"
    for r in doc["rows"]:
        ex, hyst, t1 = r["workload"].split(":")
        form = {"rate": "rate form (2)", "closed-form": "closed form (3)"}[hyst]
        d = r["vs_every_step"]
        lines.append(f"| {ex}, {form}, {float(t1):g} s{names[r['ablation']]} | {r['steps']:,} | {cell(d['default'])} | "
                     f"{cell(d[str(ck)])} | {cell(d['forward'])} |")
    return "\n".join(lines)


def tangent_error_table(doc) -> str:
    """benchmarks/tangent_error.py: forward-mode AD and the error-controlled sensitivity ODE against central differences."""
    h, hc = doc["h"], doc["h_check"]
    names = list(doc["rows"][0]["per_quantity"])
    lines = [f"Derivative along a common scale θ of the γ entries (all four unless the row says), on the tuner's save grid "
             f"({doc['n_save']} points, t1 (k/{doc['n_save'] - 1})^{doc['grid_power']:g}). Each cell: ‖a − b‖/‖b‖ of forward-mode "
             f"AD / of the sensitivity ODE (`ctrljax.solve_sensitivity`) against central differences at h = {h:g}, and in brackets "
             f"the differences' own disagreement, h = {hc:g} against {h:g} (`python -m benchmarks.tangent_error`):", "",
             "| model | t1 | steps: solve / sensitivity ODE | " + " | ".join(names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    label = lambda r: r["variant"] + ("" if r.get("direction", "all gamma") == "all gamma" else f"; θ scales {r['direction']} only")
    for r in doc["rows"]:
        q = r["per_quantity"]
        ode = lambda v: "stopped" if v is None else f"{v:.1e}"
        cells = [f"{q[n]['ad_vs_fd']:.1e} / {ode(q[n]['augmented_vs_fd'])} ({q[n]['fd_self_consistency']:.0e})" for n in names]
        lines.append(f"| {label(r)} | {r['t1']:g} s | {r['steps']:,} / {r['augmented_steps']:,} | " + " | ".join(cells) + " |")
    fmt = lambda v: ", ".join(f"{x:.4g}" for x in v)
    lines += ["", "The save point where AD's error in u is largest, and du/dθ there by each method:", "",
              "| model | t1 | t | u | AD | sensitivity ODE | central differences |", "|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        w = r["worst_u_point_of_ad"]
        lines.append(f"| {label(r)} | {r['t1']:g} s | {w['t']:.3g} s | {fmt(w['u'])} | {fmt(w['ad'])} | {fmt(w['augmented'])} | {fmt(w['fd'])} |")
    return "\n".join(lines)


def peak_u_line(doc) -> str:
    """max |u| of the default runs on the convergence study's fine grid, against the results table's."""
    parts = []
    for ex, d in doc["examples"].items():
        c, r = d["candidates"]["default"], d["references"]["ref-rate"]
        parts.append(f"{ex} {_pair(c['max_abs_u'])} (the rate-form reference: {_pair(r['max_abs_u'])})")
    return (f"On the convergence study's {doc['save_dt_s'] * 1e3:g} ms grid the default runs reach max |u| = "
            + "; ".join(parts) + " (`benchmarks/results/convergence.json`).")


def tuning_gradients_table(doc) -> str:
    """One run of ``benchmarks/tuning_gradients.py``: the gradient's cost and error per adjoint."""
    label = {"objective": "objective alone (no derivative)",
             "forward": "`jax.jacfwd` + `diffrax.ForwardMode()`",
             "reverse": "`jax.grad` + `RecursiveCheckpointAdjoint()`, diffrax's default checkpoints (recomputes)",
             "reverse-every-step": "`jax.grad` + `RecursiveCheckpointAdjoint(checkpoints=...)`, one per step (the tuner's reverse mode)"}
    steps = doc["objective"]["num_steps"]
    lines = [f"`{doc['config']}`'s objective at t1 = {doc['t1']:g} s, {doc['n_trainable']} trainable entries, batch of "
             f"{doc['batch']} scenarios ({', '.join(f'{n:,}' for n in steps)} Dopri8 steps, rtol {doc['rtol']:g}), "
             f"{doc['cpu_count']} cores, load average {doc.get('loadavg_1min', float('nan')):.1f} "
             f"(`python benchmarks/tuning_gradients.py --t1 {doc['t1']:g} --batch {doc['batch']}"
             + ("" if "forward" in doc else " --gradients " + " ".join(doc.get("gradients", []))) + "`):", "",
             "| | run time (median) | / objective | trace + compile | XLA temp buffers | checkpoints | gradient vs forward mode |",
             "|---|---|---|---|---|---|---|"]
    for k in ("objective", "forward", "reverse", "reverse-every-step"):
        if k not in doc:
            continue
        r = doc[k]
        ck = r.get("checkpoints")
        ck = "–" if ck is None else ("default" if ck == 0 else f"{ck:,}")
        err = "–" if "vs_forward" not in r else ("(reference)" if k == "forward" else f"{r['vs_forward']:.1e}")
        lines.append(f"| {label[k]} | {r['run_s']:.2f} s | {r.get('grad_over_forward', 1.0):.1f}x | "
                     f"{r['trace_s']:.0f} s + {r['compile_s']:.0f} s | {r['temp_bytes'] / 1e6:.1f} MB | {ck} | {err} |")
    return "\n".join(lines)


def tune_run_table(doc) -> str:
    """One ``ctrljax tune`` run's metrics.json: validation before/after at the training horizon and
    the final check (``check``) on its horizon and model."""
    lines = [f"Stopped: {doc['stop_reason']}; best iteration {doc['best_iteration']}, {doc['n_sims_gradient']} simulations, "
             f"{doc['wall_s_gradient'] / 60:.0f} min here, adjoint {doc['adjoint']}.", "",
             "| | objective | ISE_normalised | control energy | max \\|u\\| (grid) | max \\|e\\|/bound | max TV/s of v | all ok |",
             "|---|---|---|---|---|---|---|---|"]
    blocks = [("validation, training horizon and model", doc["validation"])]
    if "check" in doc:
        c = doc["check"]
        blocks.append((f"check, {c['t1']:g} s, {'default model' if not c['set'] else ', '.join(c['set'])}", c))
    for name, v in blocks:
        for side in ("before", "after"):
            r = v[side]
            lines.append(f"| {name}, {'paper gains' if side == 'before' else 'tuned gains'} | {r['objective']:.4g} | "
                         f"{r['ISE_normalised']:.4g} | {r['control_energy']:.4g} | {r['max_abs_u']:.4g} | {r['max_funnel_ratio']:.3g} | "
                         f"{r['max_v_variation_rate']:.3g} | {r['all_ok']} |")
        ch = v["change"]
        lines.append(f"| {name}, change | | {ch['ISE_normalised_pct']:+.1f} % | {ch['control_energy_pct']:+.1f} % | "
                     f"{ch['max_abs_u_pct']:+.1f} % | | | |")
    grids = sorted({v["before"].get("metrics_grid", "a uniform grid") for _, v in blocks if not _sees_peak(v)})
    if grids:
        lines += ["", f"max \\|u\\| (grid) is taken on the {' and the '.join(grids)}, which miss the control peak of the "
                      "first microseconds (the `u-peak` table of docs/tuning.md measures that peak for the 20 s runs)."]
    return "\n".join(lines)


def _grid_sees_peak(grid: str | None) -> bool:
    """Whether a report's ``metrics_grid`` has the start points that resolve the control peak
    (``[objective] metrics_start_points``, benchmarks/u_peak.py)."""
    return "geometric points" in (grid or "")


def _sees_peak(report: dict) -> bool:
    """``_grid_sees_peak`` of a validation report (its ``before`` side's grid)."""
    return _grid_sees_peak(report.get("before", {}).get("metrics_grid"))


def _peak_change(report: dict, folder: str) -> float | None:
    """The report's max |u| change in % where its grid sees the control peak, else the peak's change
    from u-peak.json for the run in benchmarks/results/FOLDER (None where it has no row)."""
    return report["change"]["max_abs_u_pct"] if _sees_peak(report) else true_peak_change(f"{folder}/metrics.json")


def true_peak_change(source: str) -> float | None:
    """max |u| of the tuned gains in ``source`` (a file under benchmarks/results/) against the paper's,
    in %, on the reference of ``benchmarks/u_peak.py`` (max over the validation scenarios, as the
    reports), or None where u-peak.json has no row for it."""
    path = RESULTS / "u-peak.json"
    if not path.exists():
        return None
    for ex in json.loads(path.read_text())["examples"]:
        rows = [r for r in ex["rows"] if r["source"] == source]
        if len(rows) == 1:
            return 100.0 * (max(rows[0]["reference_max_abs_u"]) / max(ex["rows"][0]["reference_max_abs_u"]) - 1.0)
    return None


def u_peak_table(doc) -> str:
    """``benchmarks/u_peak.py``: per example and gain set, where max |u| is and what each grid sees of it."""
    n = doc["start_points"]
    lines = []
    for ex in doc["examples"]:
        p0 = ex["rows"][0]
        lines += [f"**{ex['example']}** (`{ex['config']}`'s {len(ex['rows'][0]['reference_max_abs_u'])} validation scenarios, "
                  f"{ex['t1']:g} s on {'the default model' if not ex['model_set'] else ', '.join(ex['model_set'])}; max over the scenarios, "
                  "in brackets the change against the paper's gains in the same column):", "",
                  "| gains | peak at (us) | max \\|u\\|, reference | uniform grid | save grid | uniform + N start points: "
                  f"largest relative error against the reference, N = {', '.join(map(str, n))} | largest \\|u\\| after {doc['t_ref'] * 1e3:g} ms | all ok |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in ex["rows"]:
            ref = np.asarray(r["reference_max_abs_u"])
            # each column against the paper gains' value in the same column
            cell = lambda v, v0: f"{max(v):.4g} ({100 * (max(v) / max(v0) - 1):+.0f} %)" if r is not p0 else f"{max(v):.4g}"
            errs = ", ".join(f"{np.max(np.abs(np.asarray(r['max_abs_u'][f'uniform + {k} start points']) / ref - 1)):.0e}" for k in n)
            peak = np.asarray(r["reference_peak_t"]) * 1e6
            ok = all(s == "ok" for s in r["status"]) and all(s == "ok" for s in r["reference_status"])
            lines.append(f"| {r['label']} | {peak.min():.3g}–{peak.max():.3g} | {cell(ref, p0['reference_max_abs_u'])} | "
                         f"{cell(r['max_abs_u']['uniform'], p0['max_abs_u']['uniform'])} | "
                         f"{cell(r['max_abs_u']['save grid'], p0['max_abs_u']['save grid'])} | {errs} | {max(r['max_abs_u_after_t_ref']):.3g} | {ok} |")
        lines.append("")
    rs = doc["reference_solver"]
    lines.append(f"Reference: {rs['solver']} at rtol {rs['rtol']:g}, atol {rs['atol']:g}, dt0 {rs['dt0']:g} over [0, {doc['t_ref'] * 1e3:g} ms], "
                 f"saved every {doc['dt_ref'] * 1e6:g} us; the grids: one solve of the config's solver on their union "
                 f"(`python -m benchmarks.u_peak`, {doc['wall_s'] / 60:.0f} min here).")
    return "\n".join(lines)


def tune_comparison_line(doc) -> str:
    """One ``ctrljax tune`` run's CMA-ES baseline (metrics.json ``cma`` and ``comparison``): the
    simulations each tuner spent and the validation objective each reached."""
    c, cma = doc["comparison"], doc["cma"]
    reach = c["gradient_sims_to_reach_cma"]
    line = (f"CMA-ES on the same objective, parametrisation and training batch: {cma['evaluations']:,} evaluations, "
            f"{c['cma_sims']:,} simulations, {cma['wall_s'] / 60:.0f} min here; final validation objective "
            f"{c['cma_final_val_objective']:.4g}. The gradient tuner's best validated objective {c['gradient_best_val_objective']:.4g} "
            f"({c['gradient_gap_to_cma_pct']:+.1f} % against CMA-ES's final), its run having spent {doc['n_sims_gradient']:,} "
            "simulations in all (validations included); "
            + (f"it reached CMA-ES's final value after {reach:,} simulations ({c['sims_ratio']:.1f}x fewer)" if reach is not None
               else "it did not reach CMA-ES's final value"))
    ms = [m for m in c["milestones"]]
    if ms:
        line += ("; CMA-ES's validation objective along its run, and the gradient tuner's simulations to reach it: "
                 + ", ".join(f"{m['cma_val_objective']:.4g} at {m['cma_sims']:,} ("
                             + (f"gradient: {m['gradient_sims']:,}" if m["gradient_sims"] is not None else "gradient: not reached") + ")"
                             for m in ms))
    return line + "."


def tune_targets_line(folder: str):
    """Issue 16's item-4 targets for the ``ctrljax tune`` run in benchmarks/results/FOLDER with its CMA-ES
    baseline: the gradient tuner at or below CMA-ES's final validation objective within 200
    simulations; ISE_normalised -50 % against the paper's gains with max |u| at most +10 % (the final
    check; max |u| of the control peak, from u-peak.json where the check's grid misses it); every
    validation scenario ok and smooth (TV/s of v below issue 10's 50) there."""
    def build(doc) -> str:
        chk = doc.get("check", doc["validation"])
        du = _peak_change(chk, folder)
        if du is None:
            raise ValueError(f"{folder}: the check's max |u| misses the control peak and u-peak.json has no row for it; "
                             "run python -m benchmarks.u_peak")
        return _targets(doc, chk, du, "" if _sees_peak(chk) else ", max |u| of the control peak from `u-peak`")
    return build


def _targets(doc, chk, du, where) -> str:
    ch = chk["change"]
    ise = ch["ISE_normalised_pct"] <= -50.0 and du <= 10.0
    smooth = bool(chk["after"]["all_ok"]) and chk["after"]["max_v_variation_rate"] < 50.0
    verdict = lambda ok: "**met**" if ok else "**missed**"
    if "comparison" in doc:
        c = doc["comparison"]
        reach = c["gradient_sims_to_reach_cma"]
        budget = f"after {c['cma_sims']:,} simulations" + ("" if c["cma_sims"] >= 1000 else ", not the issue's 1,000")
        first = (f"at or below CMA-ES's final validation objective ({budget}) within 200 simulations "
                 f"{verdict(reach is not None and reach <= 200)} "
                 + (f"(reached after {reach:,})" if reach is not None else f"(best {c['gradient_best_val_objective']:.4g} against "
                                                                            f"{c['cma_final_val_objective']:.4g})"))
    else:
        first = "against CMA-ES not measured (no baseline in this run)"
    return (f"Item 4 of issue 16: {first}; ISE_normalised -50 % at max |u| +10 % at most {verdict(ise)} ({ch['ISE_normalised_pct']:+.1f} %, "
            f"{du:+.1f} %, {chk['t1']:g} s check{where}); tuned gains ok and smooth on every validation scenario "
            f"{verdict(smooth)} (all ok: {chk['after']['all_ok']}, max TV/s of v {chk['after']['max_v_variation_rate']:.3g}).")


def item4_table(ex: str):
    """Every gain set of ``ex`` checked over 20 s on the held-out validation scenarios (the final check of
    ``ctrljax tune`` runs ``tune-EX-20s*``, of the ``tuning_budgets.py`` runs with a check, and of the ISE
    scans' points), sorted by ISE_normalised, against issue 16's item-4 target: -50 % at max |u| +10 % at
    most (the control peak included), every scenario ok and smooth (TV/s of v below 50)."""
    def row(where, what, chk, du):
        ch = chk["change"]
        met = ch["ISE_normalised_pct"] <= -50.0 and du is not None and du <= 10.0 and bool(chk["after"]["all_ok"]) \
            and chk["after"]["max_v_variation_rate"] < 50.0
        return (ch["ISE_normalised_pct"], f"| {where} | {what} | {ch['ISE_normalised_pct']:+.1f} % | "
                + (f"{du:+.1f} %" if du is not None else "– (grid misses the peak)")
                + f" | {chk['after']['all_ok']}, {chk['after']['max_v_variation_rate']:.3g} | {'**met**' if met else 'missed'} |")

    def build(doc) -> str:
        rows = []
        for d in sorted(RESULTS.glob(f"tune-{ex}-20s*/metrics.json")):
            m = json.loads(d.read_text())
            if "check" in m and float(m["check"]["t1"]) >= 20.0:
                rows.append(row(f"`{d.parent.name}/`", "`ctrljax tune`", m["check"], _peak_change(m["check"], d.parent.name)))
        for f in sorted(RESULTS.glob(f"tuning-budgets*-{ex}-20s*.json")):
            b = json.loads(f.read_text())
            for r in b["runs"]:
                if "check" in r and "imported_from" not in r and float(r["check"]["t1"]) >= 20.0 and r["check"].get("metrics_grid"):
                    du = r["check"]["change"]["max_abs_u_pct"] if _grid_sees_peak(r["check"]["metrics_grid"]) else None
                    what = r["method"] + (f" ({_cma_point(r)} point)" if r["method"] == "cma-es" else "")
                    rows.append(row(f"`{f.name}` (`{Path(b['config']).name}`)", f"{what}, seed {r['seed']}, {r['sims']} simulations", r["check"], du))
        scan = RESULTS / ("ise-sensitivity.json" if ex == "ex1" else f"ise-sensitivity-{ex}.json")
        c = json.loads(scan.read_text()).get("check") if scan.exists() else None
        if c:
            rows.append(row(f"`{scan.name}`", f"scan point ({_scan_point(c)}), not tuned", c, c["change"]["max_abs_u_pct"]))
        lines = ["| result | gains | ISE_normalised | max \\|u\\| (with the kick) | all ok, max TV/s of v | −50 % at ≤ +10 % |",
                 "|---|---|---|---|---|---|"] + [r for _, r in sorted(rows, key=lambda x: x[0])]
        return "\n".join(lines)
    return build


def check_tolerance_table(doc) -> str:
    """``benchmarks/check_tolerance.py``: one tuned run's 20 s check again at tighter tolerances and on the
    rate form (2); the spread of its changes across the rows is the numerical error of the reported ones."""
    lines = ["| check | ISE_normalised | max \\|u\\| (with the kick) | control energy | all ok (paper, tuned) | wall |",
             "|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        ch = r["change"]
        ok = r["before"]["all_ok"] and r["after"]["all_ok"]
        lines.append(f"| {r['label']} | {ch['ISE_normalised_pct']:+.4f} % | {ch['max_abs_u_pct']:+.4f} % | "
                     f"{ch['control_energy_pct']:+.4f} % | {r['before']['all_ok']}, {r['after']['all_ok']}"
                     + ("" if ok else f" (no reference: {', '.join(sorted(set(r['before']['status'] + r['after']['status'])))})")
                     + f" | {r['wall_s'] / 60:.0f} min |")
    good = [r for r in doc["rows"] if r["before"]["all_ok"] and r["after"]["all_ok"]]
    spread = {k: max(r["change"][k] for r in good) - min(r["change"][k] for r in good)
              for k in ("ISE_normalised_pct", "max_abs_u_pct", "control_energy_pct")}
    lines += ["", f"`python -m benchmarks.check_tolerance {doc['config']} {doc['folder']}"
              + (" --rate" if any("rate" in r["label"] for r in doc["rows"]) else "") + f"` ({doc['rows'][0]['t1']:g} s, "
              f"the validation scenarios of the config). Largest difference between the rows that ended ok, in percentage points: "
              f"ISE_normalised {spread['ISE_normalised_pct']:.1e}, max \\|u\\| {spread['max_abs_u_pct']:.1e}, "
              f"control energy {spread['control_energy_pct']:.1e}."]
    return "\n".join(lines)


def tune_summary_line(label: str, folder: str):
    """The ``ctrljax tune`` run in benchmarks/results/FOLDER in a sentence, after ``label``: how it
    stopped, the validation objective before/after and the final check's changes (max |u| of the
    control peak: from u-peak.json where the check's grid misses it)."""
    def build(doc) -> str:
        v, c = doc["validation"], doc.get("check", doc["validation"])
        ch = c["change"]
        where = f"{c['t1']:g} s check on the {'default model' if not c.get('set') else ', '.join(c['set'])}" if "check" in doc else "validation"
        peak = _peak_change(c, folder)
        if _sees_peak(c):
            du = f"max \\|u\\| {peak:+.1f} %"
        else:
            du = (f"max \\|u\\| {ch['max_abs_u_pct']:+.1f} % on its grid, which misses the control peak of the first microseconds"
                  + (f" (the peak: {peak:+.1f} %, `u-peak`)" if peak is not None else ""))
        return (f"{label}: {doc['stop_reason'][0].upper() + doc['stop_reason'][1:]} (adjoint {doc['adjoint']}): validation objective "
                f"{v['before']['objective']:.4g} -> {v['after']['objective']:.4g}; {where}, tuned against the paper's gains: "
                f"ISE_normalised {ch['ISE_normalised_pct']:+.1f} %, {du}, control energy "
                f"{ch['control_energy_pct']:+.1f} %, every scenario ok: {c['after']['all_ok']}.")
    return build


def _ise_baseline_seed(ex: str) -> int:
    """The seed of the CMA-ES baseline in the multistart run on the 20 s ISE objective of ``ex`` (its config's)."""
    return tomllib.loads((ROOT / "sweeps" / f"tune_{ex}_ise_multistart.toml").read_text())["tune"]["seed"]


def ise_tuners_line(ex: str):
    """Both gradient runs on the 20 s ISE objective of ``ex`` (from the paper's gains, tune-EX-20s-ise/, and
    from the multistart, tune-EX-20s-ise-multistart/) against the one CMA-ES baseline on it (the
    multistart run's): the same objective, normalisation (at the paper's gains) and training batch."""
    from ctrljax.tuning.report import compare_to_cma

    def build(doc) -> str:
        cma = json.loads((RESULTS / f"tune-{ex}-20s-ise-multistart" / "cma_history.json").read_text())
        parts = []
        for folder, label in ((f"tune-{ex}-20s-ise", "from the paper's gains"), (f"tune-{ex}-20s-ise-multistart", "from the multistart")):
            c = compare_to_cma(_history(folder), cma)
            reach = c["gradient_sims_to_reach_cma"]
            parts.append(f"the gradient tuner {label} {c['gradient_best_val_objective']:.4g} ({c['gradient_gap_to_cma_pct']:+.1f} %), "
                         + (f"at or below CMA-ES's final after {reach:,} search simulations" if reach is not None else "not reaching CMA-ES's final"))
        return (f"{ex}, 20 s ISE objective, best validation objective: CMA-ES (seed {_ise_baseline_seed(ex)}) "
                f"{cma['final_val_objective']:.4g} after {cma['n_sims']:,} simulations; " + "; ".join(parts) + ".")
    return build


def ise_cma_seeds_line(ex: str):
    """CMA-ES over three seeds on the 20 s ISE objective of ``ex``: seed 0 the baseline of the multistart run
    (tune-EX-20s-ise-multistart/), the others from ``benchmarks/tuning_budgets.py`` (tuning-budgets-ise-EX-20s.json,
    CMA-ES only), against the best validation objective of both gradient runs on that objective."""
    def build(doc) -> str:
        base = json.loads((RESULTS / f"tune-{ex}-20s-ise-multistart" / "cma_history.json").read_text())
        seed0 = _ise_baseline_seed(ex)
        # each seed's best validated objective within its budget (tuning_budgets' anytime curve; every point
        # of a run's curve is within its own budget, so the minimum; benchmarks/ is not importable from here)
        cma = {seed0: (min(r["val_objective"] for r in base["history"] if "val_objective" in r), base["n_sims"])}
        for r in doc["runs"]:
            if r["method"] != "cma-es" or r["seed"] in cma:
                raise ValueError(f"{doc['config']}: expected CMA-ES runs of seeds other than {seed0}, got {r['method']} seed {r['seed']}")
            cma[r["seed"]] = (min(v for _, v in r["curve"]), r["sims"])
        if len({n for _, n in cma.values()}) != 1:
            raise ValueError(f"{ex}: the CMA-ES runs spent different budgets {sorted(cma.items())}")
        vals = [cma[k][0] for k in sorted(cma)]
        parts = []
        for folder, label in ((f"tune-{ex}-20s-ise", "from the paper's gains"), (f"tune-{ex}-20s-ise-multistart", "from the multistart")):
            g = json.loads((RESULTS / folder / "metrics.json").read_text())["best_val_objective"]
            parts.append(f"{label} {g:.4g}, below CMA-ES on {sum(g <= v for v in vals)} of {len(vals)} seeds")
        return (f"{ex}, 20 s ISE objective: CMA-ES at {cma[seed0][1]} simulations, seeds {', '.join(map(str, sorted(cma)))}: "
                + " / ".join(f"{v:.4g}" for v in vals) + f" (median {statistics.median(vals):.4g}; seed {seed0} the multistart run's baseline, "
                f"the others `python -m benchmarks.tuning_budgets`, {doc['wall_s'] / 60:.0f} min here); the gradient tuner's best validation "
                "objective " + "; ".join(parts) + ".")
    return build


def _history(folder: str) -> list:
    """The history.json of the ``ctrljax tune`` run in ``benchmarks/results/FOLDER``."""
    return json.loads((RESULTS / folder / "history.json").read_text())


def _gradient_iterations(history: list) -> list:
    """The gradient iterations of a tune history (without the exploration and the final validation records)."""
    return [r for r in history if "objective" in r and "grad_norm" in r]


def tune_cost_line(folder: str):
    """The cost of one ``ctrljax tune`` run in ``benchmarks/results/FOLDER``: wall per gradient iteration
    from its history.json and, where the run was started under ``/usr/bin/time -v`` (its output kept
    as ``time.txt``), the peak resident memory and the CPU share."""
    def build(doc) -> str:
        its = _gradient_iterations(_history(folder))
        first, rest = its[0], sorted(r["wall_s"] for r in its[1:])
        val = [r["wall_s"] for r in its[1:] if "val_objective" in r]
        plain = [r["wall_s"] for r in its[1:] if "val_objective" not in r]
        med = statistics.median
        line = (f"Cost here: {len(its)} gradient iterations in {doc['wall_s_gradient'] / 60:.0f} min; the first (compilation "
                f"and a validation) {first['wall_s']:.0f} s, then median {med(plain):.0f} s per iteration"
                + (f" and {med(val):.0f} s with a validation" if val else "") + f" (range {rest[0]:.0f}–{rest[-1]:.0f} s)")
        def timing(name):
            path = RESULTS / folder / name
            if not path.exists():
                return None
            t = dict(l.strip().split(": ", 1) for l in path.read_text().splitlines() if ": " in l)
            return (f"{t['Elapsed (wall clock) time (h:mm:ss or m:ss)']}, peak resident memory "
                    f"{int(t['Maximum resident set size (kbytes)']) / 2**20:.2f} GiB, CPU {t['Percent of CPU this job got']}")
        whole, loop, finish = timing("time.txt"), timing("time-loop.txt"), timing("time-finish.txt")
        if whole:
            line += f"; whole command (loop, before/after, {doc['check']['t1']:g} s check, figures) {whole}"
        if loop:   # a run stopped part way: the loop's process (ended by a signal), then `--finish`
            line += f"; the loop's last process (stopped with SIGTERM) {loop}"
        if finish:
            line += (f"; `--finish` (before/after, {doc['check']['t1']:g} s check, "
                     + ("the CMA-ES baseline, " if "cma" in doc else "") + f"figures) {finish}")
        return line + "."
    return build


def tune_path_line(folder: str):
    """The path of one ``ctrljax tune`` run in ``benchmarks/results/FOLDER`` (its history.json): the
    training objective, the validations, the gradient norms, the rejected tries."""
    def build(doc) -> str:
        full = _history(folder)   # with the final iterate's validation
        hist = _gradient_iterations(full)
        ok = [r for r in hist if not r.get("rejected")]
        top = max(ok, key=lambda r: r["objective"])
        low = min(ok, key=lambda r: r["objective"])
        g = sorted(r["grad_norm"] for r in ok)
        val = ", ".join(f"{r['val_objective']:.4g} ({r['iteration']}{', final' if r.get('final') else ''})"
                        for r in full if "val_objective" in r)
        bad = [r for r in hist if r.get("rejected")]
        moves = []   # the entries that moved most (relative), first -> last accepted iterate
        for name, first in ok[0]["params"].items():
            a, b = np.ravel(first), np.ravel(ok[-1]["params"][name])
            moves += [(abs(np.log(y / x)), f"{name}[{i + 1}] {x:.3g} → {y:.3g}") for i, (x, y) in enumerate(zip(a, b)) if x > 0 and y > 0]
        moved = ", ".join(m for _, m in sorted(moves, reverse=True)[:3])
        explore = full[0] if full and full[0].get("phase") == "explore" else None
        start = "the paper's gains" if explore is None else "the start"
        lead = "" if explore is None else _explore_clause(explore)
        return lead + (f"Training objective {ok[0]['objective']:.4g} at {start}, highest {top['objective']:.4g} (iteration "
                f"{top['iteration']}), lowest {low['objective']:.4g} (iteration {low['iteration']}), last {ok[-1]['objective']:.4g}; "
                f"validation objective (iteration) {val}; gradient norm {ok[0]['grad_norm']:.3g} at {start}, "
                f"median {statistics.median(g):.3g}, range {g[0]:.3g}–{g[-1]:.3g} over the {len(ok)} accepted iterates; "
                f"largest moves of the iterate (flat index within each parameter, first → last accepted): {moved}; "
                + (f"{len(bad)} rejected tries (iterations {', '.join(str(r['iteration']) for r in bad)}: "
                   + "; ".join(r["event"].split(";")[0].removeprefix("rejected, ") for r in bad) + ")." if bad else "no rejected tries."))
    return build


def tune_gains_line(folder: str, config: str):
    """Where one ``ctrljax tune`` run in ``benchmarks/results/FOLDER`` ended (its tuned.toml), entry by entry, against
    the paper's values (the trainables' init in ``sweeps/CONFIG``) and, with ``[tune] start = "values"``, its start."""
    def build(doc) -> str:
        from ctrljax.tuning import build_setup   # the paper's values of the example: the trainables' init

        setup = build_setup(ROOT / "sweeps" / config)
        tuned = tomllib.loads((RESULTS / folder / "tuned.toml").read_text())["tuned"]
        first = _history(folder)[0]
        given = first.get("start_params", {}) if first.get("start") == "values" else {}
        parts = []
        for t in setup.trainables:
            end = np.ravel(np.asarray(tuned[t.name], dtype=float))[list(t.index)]
            path = [t.init] + ([np.asarray(given[t.name])] if t.name in first.get("given", []) else []) + [end]
            parts.append(f"{t.name} " + " → ".join(_pair(v) for v in path))
        how = "the paper's value → the start → the end" if given else "the paper's value → the end"
        return f"Trainable entries ({how}, `tuned.toml`): {'; '.join(parts)}."
    return build


def _explore_clause(rec: dict) -> str:
    """What a tune run's exploring start (its history's ``phase = explore`` record) spent and chose."""
    if rec["start"] == "multistart":
        f = rec["start_objectives"]   # start 0 is the initial parameters (start.sobol_points)
        rest = [x for x in f[1:] if math.isfinite(x)]
        spread = f"{min(rest):.4g}–{max(rest):.4g}, " if rest else ""
        return (f"Start: the best on the training objective of {rec['starts']} points (the paper's gains and a Sobol set in "
                f"z0 ± {rec['start_radius']:g}), {rec['search_sims']} simulations: point {rec['chosen_start']}, "
                f"{rec['explore_objective']:.4g} against {f[0]:.4g} at the paper's gains (the other points {spread}"
                f"{len(f) - 1 - len(rest)} not finite). ")
    if rec["start"] == "values":
        given = "; ".join(f"{k} = {', '.join(f'{v:.3g}' for v in rec['start_params'][k])}" for k in rec["given"])
        return (f"Start: given values ({given}; the other trainables at the paper's), {rec['search_sims']} simulations, "
                f"training objective {rec['explore_objective']:.4g}. ")
    return (f"Start: the best of {rec['explore_evaluations']} CMA-ES candidates, {rec['search_sims']} simulations, training "
            f"objective {rec['explore_objective']:.4g}. ")


def checkpoint_memory_line(doc) -> str:
    """``benchmarks/checkpoint_memory.py``: reverse mode's memory per checkpoint, and what the 20 s
    gradients of benchmarks/results/gradient-horizon.json need at that rate."""
    horizon = json.loads((RESULTS / "gradient-horizon.json").read_text())["rows"]
    parts, seen = [], set()
    for r in doc["rows"]:
        name = Path(r["config"]).name
        per = r["bytes_per_checkpoint_per_scenario"]
        # the 20 s step counts are the example's solver's: projected for the config's first row only
        at20 = [h for h in horizon if Path(h["config"]).name == name and h["t1"] == 20.0 and name not in seen]
        seen.add(name)
        need = "".join(f"; at 20 s and the paper's gains (the most steps of its training batch, {max(h['num_steps']):,}, "
                       f"x 1.25 headroom x {r['batch']} scenarios) {per * int(1.25 * max(h['num_steps'])) * r['batch'] / 2**30:.1f} GiB"
                       for h in at20)
        parts.append(f"`{name}` with {r['solver']}: {per / 1e3:.1f} kB per checkpoint per scenario, {per / r['state_bytes']:.0f}x the solver's flat "
                     f"state ({r['state_floats']} floats){need}; forward mode's temp buffers {r['forward']['temp_bytes'] / 2**20:.1f} MiB "
                     f"whatever the steps")
    line = (f"`python -m benchmarks.checkpoint_memory` (XLA's temp buffers of the compiled training gradient at "
            f"{doc['checkpoints'][0]:,} and {doc['checkpoints'][1]:,} checkpoints; the slope): " + "; ".join(parts) + ".")
    old = json.loads((RESULTS / "checkpoint-memory-event.json").read_text())["rows"]
    line += (" Until commit 5702ddb the loop's stops were a `diffrax.Event`, whose dense output (every Runge–Kutta stage "
             "of the last step) diffrax keeps in the loop state, and so in every checkpoint: then "
             + ", ".join(f"`{Path(r['config']).name}` with {r['solver']} {r['bytes_per_checkpoint_per_scenario'] / 1e3:.1f} kB"
                         for r in old)
             + " per checkpoint per scenario (`checkpoint-memory-event.json`, the same script then).")
    return line


def tune_checkpoints_line(folder: str, config: str, memory: str = "checkpoint-memory.json"):
    """The checkpoint sizings of a reverse-mode ``ctrljax tune`` run of ``config``, from its log
    (``tune.log`` in ``benchmarks/results/FOLDER``: the lines "reverse mode keeps N checkpoints ... S
    steps seen"), at the memory per checkpoint of benchmarks/results/MEMORY (the config's row with
    the example's solver; a run made before commit 5702ddb had the diffrax.Event's checkpoints:
    checkpoint-memory-event.json)."""
    def build(doc) -> str:
        log = (RESULTS / folder / "tune.log").read_text()
        found = re.findall(r"keeps ([\d,]+) checkpoints per scenario \(one per solver step, ([\d,]+) steps seen\)", log)
        mem = json.loads((RESULTS / memory).read_text())["rows"]
        row = next(r for r in mem if Path(r["config"]).name == config)   # the first row: the example's solver
        per, batch = row["bytes_per_checkpoint_per_scenario"], row["batch"]
        sizes = [(int(c.replace(",", "")), int(s.replace(",", ""))) for c, s in found]
        return (f"Checkpoints per scenario as the run resized them (in the order of its log; memory per checkpoint from `{memory}`): "
                + ", ".join(f"{c:,} ({s:,} steps seen; x {per / 1e3:.1f} kB x {batch} scenarios = {c * per * batch / 2**30:.1f} GiB)"
                            for c, s in sizes) + ".")
    return build


def gradient_horizon_table(doc) -> str:
    """``benchmarks/gradient_horizon.py``: the AD slope along -g against central differences."""
    hs = doc["steps"]
    lines = [f"`python -m benchmarks.gradient_horizon` ({doc['wall_s'] / 60:.0f} min here): at the paper's gains, each config's "
             "training batch, model and adjoint (reverse, one checkpoint per step); slope of J along d = -g/\\|g\\|.", "",
             "| config | t1 | J | AD slope -\\|g\\| | " + " | ".join(f"FD slope, h = {h:g}" for h in hs)
             + f" | J(z0 + {hs[0]:g} d) - J(z0) | steps (most) |",
             "|---|---|---|---|" + "---|" * len(hs) + "---|---|"]
    for r in doc["rows"]:
        fd = {s["h"]: s for s in r["steps"]}
        lines.append(f"| `{Path(r['config']).name}` | {r['t1']:g} s | {r['J']:.4g} | {r['slope_ad']:.4g} | "
                     + " | ".join(f"{fd[h]['slope_fd']:.4g}" for h in hs)
                     + f" | {fd[hs[0]]['change_of_step']:+.3g} | {max(r['num_steps']):,} |")
    return "\n".join(lines)


def gradient_roughness_table(*files: str):
    """A builder: central-difference slopes of one config's objective along one direction, on the
    models of several ``benchmarks/gradient_horizon.py --set ... --direction-from`` files."""
    def build(_doc) -> str:
        docs = [json.loads((RESULTS / f).read_text()) for f in files]
        hs = docs[0]["steps"]
        r0 = docs[0]["rows"][0]
        lines = [f"`{Path(r0['config']).name}` at t1 = {r0['t1']:g} s, the paper's gains, along the AD gradient's direction of the "
                 f"gradient-horizon table's row (`python -m benchmarks.gradient_horizon --set ... --direction-from "
                 f"benchmarks/results/gradient-horizon.json`; {', '.join(f'`{f}`' for f in files)}):", "",
                 "| model | J | " + " | ".join(f"FD slope, h = {h:g}" for h in hs)
                 + f" | h = {hs[-2]:g} against h = {hs[-1]:g} | steps (most) |",
                 "|---|---|" + "---|" * len(hs) + "---|---|"]
        for d in docs:
            for r in d["rows"]:
                slopes = [s["slope_fd"] for s in r["steps"]]
                spread = abs(slopes[-2] - slopes[-1]) / abs(slopes[-1])
                extra = [f"`{x}`" for x in r["extra_set"]] + [f"scenarios' {k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in r.get("ranges", {}).items()]
                model = "the config's model + " + ", ".join(extra) if extra else "the config's model"
                lines.append(f"| {model} | {r['J']:.4g} | " + " | ".join(f"{x:.4g}" for x in slopes)
                             + f" | {spread:.1%} | {max(r['num_steps']):,} |")
        return "\n".join(lines)
    return build


def tuning_budgets_table(doc) -> str:
    """The summary of ``benchmarks/tuning_budgets.py``: best validation objective by budget, per tuner."""
    summ = doc["summary"]
    budgets = list(next(iter(summ["table"].values())).keys())
    checks = [r["check"] for r in doc["runs"] if "check" in r]   # benchmarks/tuning_budgets.py --check
    if checks and len(checks) != len(doc["runs"]):
        raise ValueError(f"{doc['config']}: {len(checks)} of {len(doc['runs'])} runs have the final check; run --check again")
    lines = [f"`sweeps/{Path(doc['config']).name}` at t1 = {doc['t1']:g} s, seeds {', '.join(map(str, doc['seeds']))}; best validation objective "
             f"among the iterates that cost at most that many simulations, median [min, max] over seeds "
             f"(`python -m benchmarks.tuning_budgets`, {doc['wall_s'] / 60:.0f} min here):", "",
             "| tuner | " + " | ".join(f"≤ {b} sims" for b in budgets) + " | validation ISE_normalised, max \\|u\\| (save grid) vs the paper's gains | "
             + (f"{checks[0]['t1']:g} s check{' on the default model' if not checks[0]['set'] else ''}: ISE_normalised, max \\|u\\| "
                f"({'with the control peak' if all(_grid_sees_peak(c.get('metrics_grid')) for c in checks) else 'save grid'}), all ok | "
                if checks else "")
             + "wall |",
             "|---|" + "---|" * len(budgets) + "---|" * (3 if checks else 2)]
    for m, rows in summ["table"].items():
        cells = []
        for b in budgets:
            r = rows[b]
            cells.append("–" if r["median"] is None else (f"{r['median']:.4f}" if r["n"] == 1 else
                                                          f"{r['median']:.4f} [{r['min']:.4f}, {r['max']:.4f}]"))
        runs = [r for r in doc["runs"] if r["method"] == m]
        val = "; ".join("–" if r["validation"] is None else   # imported from ctrljax tune (tuning_budgets.py --import-tune)
                        f"{r['validation']['ISE_normalised']['change_pct']:+.1f} %, {r['validation']['max_abs_u']['change_pct']:+.1f} %"
                        for r in runs)
        wall = ", ".join(f"{r['wall_s'] / 60:.0f} min" for r in runs)
        chk = ("; ".join(f"{r['check']['change']['ISE_normalised_pct']:+.1f} %, {r['check']['change']['max_abs_u_pct']:+.1f} %, "
                         f"{r['check']['after']['all_ok']}" for r in runs) + " | ") if checks else ""
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {val} | {chk}{wall} |")
    if any(r["validation"] is None for r in doc["runs"]):
        lines += ["", "–: a run taken from a `ctrljax tune` output (`--import-tune`), whose validation report is on that command's "
                      "grid, not this script's; its check is in the next column."]
    cma_runs = [r for r in doc["runs"] if r["method"] == "cma-es"]
    if cma_runs:
        points = {}
        for r in sorted(cma_runs, key=lambda r: r["seed"]):
            points.setdefault(_cma_point(r), []).append(str(r["seed"]))
        which = ("; ".join(f"{pt} point for seed{'s' if len(sd) > 1 else ''} {', '.join(sd)}" for pt, sd in points.items())
                 if len(points) > 1 else f"{next(iter(points))} point (every seed)")
        lines += ["", f"CMA-ES's columns after the objective's are of its {which}. The objective columns take its best "
                      "validated point (the gradient tuner's rule); a baseline run before that point was recorded reports "
                      "its best training point instead."]
    lines.append("")
    for m, v in summ["target"].items():
        if not v["cma_at_budget"]:   # a run of the gradient tuners alone (--budget 0)
            continue
        seeds = ", ".join(f"seed {s}: {g:.4f} vs {v['cma_at_budget'][s]:.4f}" for s, g in v["per_seed"].items())
        lines.append(f"Target (≤ {doc['gradient_budget']} simulations at or below CMA-ES at {doc['budget']}), {m}: "
                     f"**{'met' if v['all_seeds'] else 'missed'}**, met on {sum(v['beats_cma_per_seed'].values())} of "
                     f"{len(v['per_seed'])} seeds ({seeds})" + (f"; {v['note']}." if v.get("note") else "."))
    return "\n".join(lines)


def _cma_point(run: dict) -> str:
    """Which of a CMA-ES run's points its parameters are: ``validated best`` or ``best training`` (runs
    recorded before ``benchmarks/tuning_budgets.py`` kept the validated best carry no ``point``)."""
    return run.get("point", "best training")


def cma_partial_line(work: str):
    """The CMA-ES seeds of ``work`` (``benchmarks/tuning_budgets.py --work``) that have a checkpoint
    but are not in the result file yet: how far each has run (a seed stopped for a session's time)."""
    def build(doc) -> str:
        import pickle

        done = {r["seed"]: r for r in doc["runs"] if r["method"] == "cma-es"}
        parts = []
        for ck in sorted((ROOT / work).glob("cma-seed*/cma_checkpoint.pkl")):
            seed = int(ck.parent.name.removeprefix("cma-seed"))
            if seed in done:
                continue
            st = pickle.loads(ck.read_bytes())   # written by ctrljax.tuning.cma_baseline
            vals = [h["val_objective"] for h in st["history"] if "val_objective" in h]
            b = st["n_sims"] // max(st["n_eval"], 1)   # training scenarios per candidate
            parts.append(f"seed {seed} stopped at {st['n_sims']:,} of {st['key']['evaluations'] * b:,} simulations "
                         f"({st['gen']} generations, {st['wall_s'] / 60:.0f} min of CMA-ES on this machine beside other runs), "
                         f"best validation objective so far {min(vals):.4f}" if vals else f"seed {seed} stopped at {st['n_sims']:,} simulations")
        if not parts:
            return f"Every CMA-ES seed with a checkpoint in `{work}/` is in the file (seeds {', '.join(map(str, sorted(done)))})."
        return f"Not in the file yet (`{work}/`, resumed by the same command with `--seeds S`): " + "; ".join(parts) + "."
    return build


def tuning_verdict_line(doc) -> str:
    """One line of ``benchmarks/tuning_budgets.py``'s verdict for the README: each gradient tuner at
    its budget against CMA-ES at its own, over the seeds."""
    summ, out = doc["summary"], []
    cma = summ["table"]["cma-es"][str(doc["budget"])]
    for m, v in summ["target"].items():
        if not v["cma_at_budget"]:
            continue
        g = summ["table"][m][str(doc["gradient_budget"])]
        gv = f"{g['median']:.4f}" if g["n"] == 1 else f"median {g['median']:.4f} [{g['min']:.4f}, {g['max']:.4f}]"
        out.append(f"`{Path(doc['config']).name}` ({doc['t1']:g} s): {m} at ≤ {doc['gradient_budget']} simulations {gv} "
                   f"against CMA-ES at {doc['budget']}: median {cma['median']:.4f} [{cma['min']:.4f}, {cma['max']:.4f}] over "
                   f"{cma['n']} seeds; at or below CMA-ES on {sum(v['beats_cma_per_seed'].values())} of {len(v['per_seed'])} seeds.")
    return " ".join(out)


def cma_repeat_line(tune_folder: str):
    """CMA-ES seed 0 of a ``benchmarks/tuning_budgets.py`` file against the CMA-ES baseline of the
    ``ctrljax tune`` run in ``benchmarks/results/TUNE_FOLDER`` (same config, seed, population and
    start, so the same candidates): the validation objective at the simulations both recorded, a
    check that the baseline repeats in another process (and commit)."""
    def build(doc) -> str:
        tune = json.loads((RESULTS / tune_folder / "metrics.json").read_text())
        base = json.loads((RESULTS / tune_folder / "cma_history.json").read_text())["history"]
        run = next((r for r in doc["runs"] if r["method"] == "cma-es" and r["seed"] == 0), None)
        if run is None:
            raise ValueError(f"{doc['config']}: no CMA-ES run of seed 0 to compare with {tune_folder}'s baseline")
        old = {r["n_sims"]: r["val_objective"] for r in base if "val_objective" in r}
        new = dict((int(n), f) for n, f in run["curve"])
        both = sorted(set(old) & set(new))
        if not both:
            raise ValueError(f"{tune_folder}: no validation of the CMA-ES baseline at the simulations of the budgets run's seed 0")
        rel = max(abs(new[n] - old[n]) / abs(old[n]) for n in both)
        return (f"CMA-ES seed 0 here repeats the baseline of `ctrljax tune` in `benchmarks/results/{tune_folder}/` "
                f"(the same config and seed; that run's code: {_recorded_code(tune) or 'not recorded'}, this file's: "
                f"{_recorded_code(doc) or 'not recorded'}): at the {len(both)} validations both made, up to "
                f"{both[-1]:,} simulations, the validation objectives agree to a relative {rel:.1e} "
                f"({', '.join(f'{old[n]:.4f}' for n in both)}); that baseline went on to {base[-1]['n_sims']:,} simulations "
                f"and {base[-1].get('val_objective', float('nan')):.4f}.")
    return build


def starts_verdict_line(doc, cma_doc, label: str = "exploring starts") -> str:
    """The gradient runs of a file run with ``--budget 0`` (exploring starts, another optimizer) at
    their budget, seed by seed, against CMA-ES at its budget in ``cma_doc`` (same config and horizon):
    same seed and the CMA-ES median. A seed-free run (``start = "init"``) is compared with every seed."""
    if (Path(doc["config"]).name, doc["t1"]) != (Path(cma_doc["config"]).name, cma_doc["t1"]):
        raise ValueError(f"the starts file ({doc['config']}, {doc['t1']} s) and the CMA-ES file ({cma_doc['config']}, "
                         f"{cma_doc['t1']} s) are not the same comparison")
    cma = next(v["cma_at_budget"] for v in cma_doc["summary"]["target"].values() if v["cma_at_budget"])
    cma_median = cma_doc["summary"]["table"]["cma-es"][str(cma_doc["budget"])]["median"]
    cma_best = min(cma.values())
    out = []
    for m, v in doc["summary"]["target"].items():
        per = v["per_seed"]
        if m in doc["summary"].get("seed_free", ()) and len(per) == 1:   # one run stands for every seed
            per = {s: next(iter(per.values())) for s in cma}
        same = [s for s, x in per.items() if s in cma and x <= cma[s]]
        below = [s for s, x in per.items() if x <= cma_median]
        best = [s for s, x in per.items() if x <= cma_best]
        out.append(f"{m} at ≤ {doc['gradient_budget']} simulations, seeds {', '.join(per)}: "
                   + " / ".join(f"{x:.4f}" for x in per.values())
                   + f"; at or below CMA-ES at {cma_doc['budget']} of the same seed on {len(same)} of {len(per)}, "
                   f"at or below the CMA-ES median {cma_median:.4f} on {len(below)} of {len(per)}, at or below its best seed "
                   f"{cma_best:.4f} on {len(best)} of {len(per)}")
    return f"`{Path(doc['config']).name}` ({doc['t1']:g} s), {label}: " + "; ".join(out) + "."


def tuning_paths_line(doc) -> str:
    """How each gradient run of a ``benchmarks/tuning_budgets.py`` file went (its ``steps``): the
    training objective from the first to the last iteration and how little the last iterations moved
    it, the line-search trials and restarts (L-BFGS), the best validation objective and the stop."""
    out = []
    for r in doc["runs"]:
        steps = r.get("steps")
        if not steps:
            continue
        J = [x["objective"] for x in steps]
        tail = J[-4:]
        trials = sum(x.get("linesearch_trials", 0) for x in steps)
        restarts = sum("restart" in x.get("direction", "") for x in steps)
        best = min(v for _, v in r["curve"])
        out.append(f"{r['method']} seed {r['seed']}: training objective {J[0]:.4f} → {J[-1]:.4f} in {len(J)} iterations, "
                   f"the last {len(tail)} within {100 * (max(tail) - min(tail)) / min(tail):.2g} % of each other"
                   + (f", {trials} line-search trials, {restarts} restart{'' if restarts == 1 else 's'} of the L-BFGS memory" if trials else "")
                   + f"; best validation {best:.4f} ({r['stop_reason']})")
    return "; ".join(out) + "."


def _starts_against(cma_file: str, label: str = "exploring starts"):
    """A builder: ``starts_verdict_line`` of a starts file against the CMA-ES seeds of ``cma_file``."""
    return lambda doc: starts_verdict_line(doc, json.loads((RESULTS / cma_file).read_text()), label)


def _ise_extremes(doc):
    """The ISE scan's runs that ended ok, those within +10 % max |u| of the paper's gains, the lowest
    ISE of each, and the change in % against the paper's gains (``pct(run, key)``)."""
    ref = doc["paper"]
    ok = [r for g in doc["grids"].values() for r in g["runs"] if r["status"] == "ok"]
    within = [r for r in ok if r["max_abs_u"] <= 1.1 * ref["max_abs_u"]]
    lowest = lambda rs: min(rs, key=lambda r: r["ISE_normalised"])
    return ok, within, lowest(ok), lowest(within), lambda r, k: 100 * (r[k] / ref[k] - 1)


def _ise_command(doc) -> str:
    """The command that wrote an ISE scan file."""
    ex = doc.get("example", "ex1-feasible")
    return "python -m benchmarks.ise_sensitivity" + ("" if ex == "ex1-feasible" else f" --example {ex} --grids {' '.join(doc['grids'])}")


def _ise_grid(doc) -> str:
    """Where the ISE scan's max |u| was taken: with the control kick since Options.peak_points, else the grid only."""
    if doc.get("peak_points"):
        return (f"max \\|u\\| on a 0.5 ms grid and {doc['peak_points']} geometric points over the first second, which "
                "hold the control kick of the first microseconds: docs/tuning.md, \"Where max |u| is\"")
    return ("max \\|u\\| on a 0.5 ms grid, which misses the control peak of the first microseconds: docs/tuning.md, "
            "\"Where max |u| is\"")


def ise_sensitivity_line(doc) -> str:
    """The ISE scan's two extremes for the README (the table is in docs/tuning.md)."""
    ok, _, lo, lw, pct = _ise_extremes(doc)
    return (f"Scanning the trainable constants on {doc.get('example', 'ex1-feasible')}'s nominal scenario over {doc['t1']:g} s ({len(ok)} gain sets, "
            f"`{_ise_command(doc)}`), the lowest "
            f"ISE_normalised is {pct(lo, 'ISE_normalised'):+.1f} % at max \\|u\\| {pct(lo, 'max_abs_u'):+.0f} %, and "
            f"{pct(lw, 'ISE_normalised'):+.1f} % among those within +10 % max \\|u\\| ({_ise_grid(doc)}).")


def _scan_point(check: dict) -> str:
    """The gain set an ISE scan's ``--check`` ran (``ise_sensitivity.py``), as ``name = value`` pairs."""
    return ", ".join(f"{k} = {v:g}" for k, v in check["point"].items() if k not in ("status", "ISE_normalised", "max_abs_u", "num_steps"))


def ise_scan_check_line(doc) -> str:
    """``ise_sensitivity.py --check``: the scan's lowest-ISE gain set within the limit, checked as tuned gains are."""
    c = doc.get("check")
    if not c:
        raise ValueError("ise-sensitivity.json has no check; run python -m benchmarks.ise_sensitivity --check CONFIG")
    point = _scan_point(c)
    ch = c["change"]
    ex = "" if doc.get("example", "ex1-feasible") == "ex1-feasible" else f" --example {doc['example']}"
    box = "; ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in c["box"].items() if k in c["point"])
    return (f"The scan's lowest ISE_normalised within +10 % max \\|u\\| and inside the config's box ({box}): {point}, the "
            "other constants the paper's; checked as "
            f"`ctrljax tune` checks tuned gains (`python -m benchmarks.ise_sensitivity{ex} --check {c['config']}`: its "
            f"held-out validation scenarios over {c['t1']:g} s on the "
            f"{'default model' if not c['set'] else ', '.join(c['set'])}, {c['wall_s'] / 60:.0f} min here): ISE_normalised "
            f"{ch['ISE_normalised_pct']:+.1f} %, max \\|u\\| {ch['max_abs_u_pct']:+.1f} % (with the control kick), control energy "
            f"{ch['control_energy_pct']:+.1f} %, every scenario ok: {c['after']['all_ok']}, max TV/s of v "
            f"{c['after']['max_v_variation_rate']:.3g} (the paper's gains: {c['before']['max_v_variation_rate']:.3g}).")


def ise_chat0_slice_line(doc) -> str:
    """The ``c_hat0`` grid of the ISE scan along c_hat0, at the tau and m of the ``--check`` point."""
    point = doc["check"]["point"]
    ref = doc["paper"]
    runs = [r for r in doc["grids"]["c_hat0"]["runs"] if r["tau"] == point["tau"] and r["m"] == point["m"]]
    cells = [f"{r['c_hat0']:g}: " + (f"{100 * (r['ISE_normalised'] / ref['ISE_normalised'] - 1):+.0f} % "
                                      f"({100 * (r['max_abs_u'] / ref['max_abs_u'] - 1):+.0f} %)" if r["status"] == "ok" else r["status"])
             for r in sorted(runs, key=lambda r: r["c_hat0"])]
    return (f"Along ĉ(0) at the checked point's tau = {point['tau']:g}, m = {point['m']:g} ({doc['t1']:g} s scan; change of "
            f"ISE_normalised, in brackets of max \\|u\\| with the kick, against the paper's gains): c_hat0 = {'; '.join(cells)}.")


def ise_sensitivity_table(doc) -> str:
    """``benchmarks/ise_sensitivity.py``: ISE_normalised and max |u| of each scanned gain set against
    the paper's gains, one table per value of each grid's third axis."""
    ref = doc["paper"]
    ok, within, lo, lw, pct = _ise_extremes(doc)
    lines = [f"{doc.get('example', 'ex1-feasible')}, default model, {doc['t1']:g} s, 0.5 ms grid{' and peak points' if doc.get('peak_points') else ''} (`{_ise_command(doc)}`, "
             f"{doc['wall_s'] / 60:.0f} min here). At the paper's gains ISE_normalised (summed over the outputs) = "
             f"{ref['ISE_normalised']:.4g} ({100 * ref['ISE_normalised'] / doc['paper_20s']['ISE_normalised']:.1f} % of its "
             f"value over 20 s), max \\|u\\| = {ref['max_abs_u']:.4g}. Cells: change of ISE_normalised, in brackets of "
             "max \\|u\\|, against the paper's gains (– where a run did not end ok)."]
    for name, g in doc["grids"].items():
        (ra, va), (cb, vb), (tc, vc) = g["axes"].items()
        key = lambda n: n.replace("[", "_").replace(",", "_").replace("]", "")
        for c in vc:
            lines += ["", f"**{name}**, {tc} = {c:g}:", "",
                      f"| {ra} \\ {cb} | " + " | ".join(f"{x:g}" for x in vb) + " |", "|---|" + "---|" * len(vb)]
            for x in va:
                cells = []
                for y in vb:
                    r = next(r for r in g["runs"] if r[key(ra)] == x and r[key(cb)] == y and r[key(tc)] == c)
                    if r["status"] != "ok":
                        cells.append("–")
                        continue
                    cells.append(f"{pct(r, 'ISE_normalised'):+.0f} % ({pct(r, 'max_abs_u'):+.0f} %)")
                lines.append(f"| {x:g} | " + " | ".join(cells) + " |")
    lines += ["", f"Lowest ISE_normalised of the {len(ok)} runs that ended ok: {pct(lo, 'ISE_normalised'):+.1f} %, with max "
              f"\\|u\\| {pct(lo, 'max_abs_u'):+.0f} %; of the {len(within)} with max \\|u\\| at most +10 % (the issue's "
              f"limit): {pct(lw, 'ISE_normalised'):+.1f} % (max \\|u\\| {pct(lw, 'max_abs_u'):+.0f} %, "
              + ", ".join(f"{k} = {v:g}" for k, v in lw.items() if k not in ("status", "ISE_normalised", "max_abs_u", "num_steps"))
              + ")" + ("; max \\|u\\| includes the control kick (peak points), so the limit is the issue's." if doc.get("peak_points") else
                     ". max \\|u\\| here is on the 0.5 ms grid, which misses the control peak of the first microseconds "
                     "(\"Where max |u| is\"): the scan's max \\|u\\| limit is the one of the grid, not of that peak.")]
    return "\n".join(lines)


def _recorded_code(doc) -> str | None:
    """The code a results file says measured it: ``code`` (``benchmarks.common.code_provenance``), or the
    commit of each label of the files that keep several (perturbations, op counts); None if not recorded."""
    fmt = lambda c: ((c["commit"] or f"ctrljax {c.get('version')} outside git") + (f" (ctrljax/ as of {c['ctrljax_commit']})" if c.get("ctrljax_commit") else "")
                     + (" + local changes to ctrljax/" if c.get("ctrljax_dirty") else ""))
    if isinstance(doc.get("code"), dict):
        return fmt(doc["code"])
    if isinstance(doc.get("commit"), str):  # ci-timing.json: the clone's commit
        return doc["commit"][:7]
    labelled = doc.get("labels") or {k: v for k, v in doc.items() if isinstance(v, dict) and "rows" in v}
    commits = [f"{label}: {entry['commit']}" for label, entry in labelled.items() if isinstance(entry, dict) and entry.get("commit")]
    return "; ".join(commits) or None


def provenance_table(_=None) -> str:
    """Which code measured each results file behind a generated block."""
    files = {}
    for name, (src, _build) in BUILDERS.items():
        if src is not None:
            files.setdefault(src, []).append(name)
    rows, unknown = [], []
    for src, names in sorted(files.items()):
        code = _recorded_code(json.loads((RESULTS / src).read_text()))
        if code is None:
            unknown.append(src)
        else:
            rows.append(f"| `{src}` | {', '.join(names)} | {code} |")
    return "\n".join([
        "| results file | blocks | code that measured it: commit (and the commit that last changed `ctrljax/` in it) |",
        "|---|---|---|", *rows, "",
        f"The other {len(unknown)} files were written before results files recorded their code (stop 35); "
        "`git log -- benchmarks/results/FILE` gives the commit that wrote each: "
        + ", ".join(f"`{u}`" for u in unknown) + "."])


BUILDERS = {
    "gradient-validity": ("gradient-validity.json", gradient_validity_table),
    "recomputation": ("recomputation.json", recomputation_table),
    "tangent-error": ("tangent-error.json", tangent_error_table),
    "tuning-budgets-ex1-5s": ("tuning-budgets-ex1-5s.json", tuning_budgets_table),
    "tuning-gradients-ex1-1s": ("tuning-gradients-ex1-1s.json", tuning_gradients_table),
    "tune-ex1-5s": ("tune-ex1-5s/metrics.json", tune_run_table),
    "tuning-gradients-ex1-5s": ("tuning-gradients-ex1-5s.json", tuning_gradients_table),
    "tuning-budgets-ex1-5s-multistart": ("tuning-budgets-ex1-5s-multistart.json", tuning_budgets_table),
    "tuning-budgets-ex2-5s": ("tuning-budgets-ex2-5s.json", tuning_budgets_table),
    "tuning-budgets-ex2-5s-starts": ("tuning-budgets-ex2-5s-starts.json", tuning_budgets_table),
    "tuning-budgets-ex2-5s-lbfgs": ("tuning-budgets-ex2-5s-lbfgs.json", tuning_budgets_table),
    "tune-ex1-5s-ise": ("tune-ex1-5s-ise/metrics.json", tune_run_table),
    "tune-ex1-20s": ("tune-ex1-20s/metrics.json", tune_run_table),
    "tune-ex1-20s-cost": ("tune-ex1-20s/metrics.json", tune_cost_line("tune-ex1-20s")),
    "tune-ex1-20s-path": ("tune-ex1-20s/metrics.json", tune_path_line("tune-ex1-20s")),
    "tune-ex2-20s-recomputed-path": ("tune-ex2-20s-recomputed/metrics.json", tune_path_line("tune-ex2-20s-recomputed")),
    "tune-ex2-20s-recomputed-cost": ("tune-ex2-20s-recomputed/metrics.json", tune_cost_line("tune-ex2-20s-recomputed")),
    "gradient-horizon": ("gradient-horizon.json", gradient_horizon_table),
    "gradient-roughness": ("gradient-horizon-ex2-monotone.json",
                           gradient_roughness_table("gradient-horizon-ex2-own.json", "gradient-horizon-ex2-monotone.json")),
    "checkpoint-memory": ("checkpoint-memory.json", checkpoint_memory_line),
    "tune-ex1-20s-checkpoints": ("tune-ex1-20s/metrics.json", tune_checkpoints_line("tune-ex1-20s", "tune_ex1_feasible.toml", "checkpoint-memory-event.json")),
    "tune-ex2-20s": ("tune-ex2-20s/metrics.json", tune_run_table),
    "tune-ex2-20s-cost": ("tune-ex2-20s/metrics.json", tune_cost_line("tune-ex2-20s")),
    "tune-ex2-20s-path": ("tune-ex2-20s/metrics.json", tune_path_line("tune-ex2-20s")),
    **{f"tune-{ex}-20s-reverse{part}": (f"tune-{ex}-20s-reverse/metrics.json", fn)
       for ex, config in (("ex1", "tune_ex1_feasible.toml"), ("ex2", "tune_ex2.toml"))
       for part, fn in (("", tune_run_table), ("-path", tune_path_line(f"tune-{ex}-20s-reverse")),
                        ("-cost", tune_cost_line(f"tune-{ex}-20s-reverse")), ("-cma", tune_comparison_line),
                        ("-targets", tune_targets_line(f"tune-{ex}-20s-reverse")), ("-summary", tune_summary_line(f"- `{config}` (20 s)", f"tune-{ex}-20s-reverse")),
                        ("-checkpoints", tune_checkpoints_line(f"tune-{ex}-20s-reverse", config)))},
    **{f"tune-{ex}-20s-{run}{part}": (f"tune-{ex}-20s-{run}/metrics.json", fn)
       for ex, run, label, cma in [(ex, *r) for ex in ("ex1", "ex2")
                                   for r in (("ise", "ISE under the +10 % limit on the peak", False),
                                             ("ise-multistart", "the same with a multistart and CMA-ES", True))]
                                  + [("ex1", "ise-chat0", "the same with ĉ(0) trainable and τ to 20", False),
                                     ("ex1", "ise-chat0-from-scan", "the same from the 1 s scan's point, start = values", False),
                                     ("ex2", "ise-chat0-from-scan", "ĉ(0) trainable, τ to 20, from the 1 s scan's point", False)]
       for part, fn in (("", tune_run_table), ("-path", tune_path_line(f"tune-{ex}-20s-{run}")),
                        ("-cost", tune_cost_line(f"tune-{ex}-20s-{run}")), *((("-cma", tune_comparison_line),) if cma else ()),
                        ("-targets", tune_targets_line(f"tune-{ex}-20s-{run}")),
                        ("-gains", tune_gains_line(f"tune-{ex}-20s-{run}", f"tune_{ex}_{run.replace('-', '_')}.toml")),
                        ("-summary", tune_summary_line(f"- `tune_{ex}_{run.replace('-', '_')}.toml` (20 s, {label})", f"tune-{ex}-20s-{run}")))},
    **{f"tune-{ex}-20s-ise-tuners": (f"tune-{ex}-20s-ise-multistart/metrics.json", ise_tuners_line(ex)) for ex in ("ex1", "ex2")},
    **{f"ise-cma-seeds-{ex}": (f"tuning-budgets-ise-{ex}-20s.json", ise_cma_seeds_line(ex)) for ex in ("ex1", "ex2")},
    **{f"{kind}-ise-{ex}-20s-pooled": (f"tuning-budgets-ise-{ex}-20s-pooled.json", build)
       for ex in ("ex1", "ex2") for kind, build in (("tuning-budgets", tuning_budgets_table), ("tuning-verdict", tuning_verdict_line))},
    **{f"{kind}-ise-{ex}-20s-1000-pooled": (f"tuning-budgets-ise-{ex}-20s-1000-pooled.json", build)
       for ex in ("ex1", "ex2") for kind, build in (("tuning-budgets", tuning_budgets_table), ("tuning-verdict", tuning_verdict_line))},
    **{f"{kind}-ise-{ex}-20s-chat0-pooled": (f"tuning-budgets-ise-{ex}-20s-chat0-pooled.json", build)
       for ex in ("ex1", "ex2") for kind, build in (("tuning-budgets", tuning_budgets_table), ("tuning-verdict", tuning_verdict_line))},
    "ise-sensitivity": ("ise-sensitivity.json", ise_sensitivity_table),
    **{f"check-tolerance-{run}": (f"check-tolerance-{run}.json", check_tolerance_table)
       for run in ("tune-ex1-20s-ise-chat0-from-scan",)},
    **{f"item4-{ex}": (f"tune-{ex}-20s-ise/metrics.json", item4_table(ex)) for ex in ("ex1", "ex2")},
    "u-peak": ("u-peak.json", u_peak_table),
    "ise-sensitivity-line": ("ise-sensitivity.json", ise_sensitivity_line),
    "ise-scan-check": ("ise-sensitivity.json", ise_scan_check_line),
    "ise-chat0-slice": ("ise-sensitivity.json", ise_chat0_slice_line),
    "ise-sensitivity-ex2": ("ise-sensitivity-ex2.json", ise_sensitivity_table),
    "ise-sensitivity-line-ex2": ("ise-sensitivity-ex2.json", ise_sensitivity_line),
    "ise-scan-check-ex2": ("ise-sensitivity-ex2.json", ise_scan_check_line),
    "ise-chat0-slice-ex2": ("ise-sensitivity-ex2.json", ise_chat0_slice_line),
    "tuning-budgets-ex2-20s": ("tuning-budgets-ex2-20s.json", tuning_budgets_table),
    "tuning-budgets-ex1-20s": ("tuning-budgets-ex1-20s.json", tuning_budgets_table),
    "tuning-verdict-ex1-20s": ("tuning-budgets-ex1-20s.json", tuning_verdict_line),
    "tuning-verdict-ex2-20s": ("tuning-budgets-ex2-20s.json", tuning_verdict_line),
    "tuning-repeat-ex2-20s": ("tuning-budgets-ex2-20s.json", cma_repeat_line("tune-ex2-20s-reverse")),
    "tuning-verdict-ex1-5s": ("tuning-budgets-ex1-5s.json", tuning_verdict_line),
    "tuning-verdict-ex2-5s": ("tuning-budgets-ex2-5s.json", tuning_verdict_line),
    "tuning-verdict-ex1-5s-starts": ("tuning-budgets-ex1-5s-multistart.json", _starts_against("tuning-budgets-ex1-5s.json")),
    "tuning-verdict-ex2-5s-starts": ("tuning-budgets-ex2-5s-starts.json", _starts_against("tuning-budgets-ex2-5s.json")),
    "tuning-paths-ex2-5s-lbfgs": ("tuning-budgets-ex2-5s-lbfgs.json", tuning_paths_line),
    "tuning-paths-ise-ex1-20s-lbfgs": ("tuning-budgets-ise-ex1-20s-lbfgs.json", tuning_paths_line),
    "tuning-verdict-ex2-5s-lbfgs": ("tuning-budgets-ex2-5s-lbfgs.json", _starts_against("tuning-budgets-ex2-5s.json", "L-BFGS")),
    "ci-timing": ("ci-timing.json", ci_timing_line),
    "cma-partial-ise-ex1-20s-1000": ("tuning-budgets-ise-ex1-20s-1000.json", cma_partial_line("benchmarks/work/tuning-budgets-ise-ex1-20s-1000")),
    "cma-partial-ise-ex2-20s-1000": ("tuning-budgets-ise-ex2-20s-1000.json", cma_partial_line("benchmarks/work/tuning-budgets-ise-ex2-20s-1000")),
    "notebook-smoke": ("ci-timing.json", notebook_smoke_line),
    "dask-scale": ("dask-scale.json", dask_scale_table),
    "compile-cache": ("compile-cache.json", compile_cache_line),
    "results-default": ("results-table.json", lambda d: results_table(d, "default")),
    "results-choices": ("results-table.json", lambda d: results_table(d, "choices")),
    "results-errata": ("results-table.json", lambda d: results_table(d, "errata")),
    "results-tuning": ("results-table.json", lambda d: results_table(d, "tuning")),
    "convergence": ("convergence.json", convergence_table),
    "burst": ("ex2-burst.json", burst_table),
    "reversals": ("reversals.json", reversals_table),
    "perturbations-ex2": ("ex2-perturbations.json", perturbations_line),
    "perturbations-ex1": ("ex1-feasible-perturbations.json", perturbations_line),
    "peak-u": ("convergence.json", peak_u_line),
    "smoothness": ("smoothness-map.json", smoothness_table),
    "smoothness-adaptive": ("smoothness-map-adaptive.json", smoothness_table),
    "stiffness": ("stiffness-bound.json", stiffness_table),
    "stiffness-monotone": ("stiffness-bound-monotone.json", stiffness_table),
    "step-limits": ("step-limits.json", step_limits_table),
    "step-floor": ("step-limits.json", step_floor_line),
    "robustness-unknown-hysteresis": ("robustness-unknown-hysteresis.json", robustness_table),
    "robustness-previous-default": ("robustness-unknown-hysteresis-hf-energy.json", robustness_summary_line),
    "robustness-eps-half": ("robustness-unknown-hysteresis-eps-half.json", robustness_summary_line),
    "bench-targets": (BENCH_QUICK, bench_targets_table),
    "op-counts": ("op-counts.json", op_counts_table),
    "step-overhead": ("step-overhead.json", step_overhead_table),
    "stage-loops": ("stage-loops.json", stage_loops_table),
    "stage-loops-rate": ("stage-loops-rate.json", stage_loops_table),
    "lockstep": ("lockstep.json", lockstep_table),
    "lockstep-robustness": ("lockstep-robustness-unknown-hysteresis.json", lockstep_model_line),
    "lockstep-stall-check-off": ("lockstep-stall-check-off.json", lockstep_table),
    "stalls": ("stalls.json", stalls_table),
    "cpu-threads": ("cpu-threads.json", cpu_threads_table),
    "provenance": (None, provenance_table),
}


def render(text: str) -> str:
    def block(m):
        name = m.group(1)
        src, build = BUILDERS[name]
        doc = json.loads((RESULTS / src).read_text()) if src is not None else None
        where = f"benchmarks/results/{src}" if src is not None else "every results file"
        return f"<!-- BEGIN generated:{name} (scripts/readme_tables.py from {where}) -->\n{build(doc)}\n<!-- END generated:{name} -->"

    return re.sub(r"<!-- BEGIN generated:([\w-]+)[^>]*-->.*?<!-- END generated:\1 -->", block, text, flags=re.S)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    stale = []
    for doc in DOCUMENTS:
        old = doc.read_text()
        new = render(old)
        if new == old:
            continue
        stale.append(doc.relative_to(ROOT))
        if not args.check:
            tmp = doc.with_suffix(".md.tmp")
            tmp.write_text(new)
            tmp.replace(doc)
    if args.check:
        return 1 if stale else 0
    print(f"tables rewritten in {', '.join(map(str, stale))}" if stale else "tables up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
