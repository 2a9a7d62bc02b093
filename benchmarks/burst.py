"""Where ex2's v and u are not converged: a burst of chattering early in the run (issue 10, item 3).

The convergence study (``benchmarks/convergence.py``) finds ex2's v and u off both references, and
the two references off each other, by percent in max-norm. This benchmark locates that difference
and measures what goes with it:

1. ex2's default run and the convergence study's two references (closed form and rate form, Dopri8
   at rtol 1e-10) over the horizon on a 1 ms grid. The *unsettled window* spans the save times at
   which the two references' v differ by more than 1e-3 of max_t |v| (the criterion's threshold),
   padded by ``--pad`` on each side. Errors (the convergence study's measure, same scales) over the
   whole run and outside the windows, for each pair of runs.
   Also the intervals where the default run differs from the closed-form reference by more than
   the threshold, and the default run's TV/s of v in each second with c_hat at its start and end
   (the smoothness criterion of issue 10, TV/s < 50, per second instead of over [5, 20] s).
2. Along the default run, every ``--jac-dt`` from 0.3 s before the window to 0.05 s after it: the
   eigenvalues of the vector field's Jacobian (as ``benchmarks/stiffness_bound.py``), the least
   damped oscillatory mode (damping ratio zeta = -Re lambda / |lambda| over the modes with
   |Im lambda| > 100 1/s) with the subsystem that holds most of its eigenvector, and c_hat.
3. The closed-form reference with the stall check on (the references run with it off) on
   [0, ``--probe-t1``]: where it stops.
4. ``VARIANTS`` of the c_hat law over the whole horizon (eps_e doubled to 0.01, the funnel term's
   target; the funnel-floor law; the chatter term's dead zone kappa_c halved to 0.15, and with the
   floor at kappa_c = 0.125, 0.15, 0.175), each with the default's tolerances and as the rate-form reference: steps, errors,
   the unsettled windows, TV/s of v per second, ISE_normalised against the default's, the range of
   c_hat. ``CROSS_CHECK`` runs the same for one variant on another example (``--cross-example``).
   For the default run and each variant: the largest normalised energy E of v above omega_c (the
   chatter term's input, compared with kappa_c) in each second, from a solve on the same grid.
5. A probe on [0, ``--probe-t1``]: the default run and the rate-form reference again with
   c_hat_min = c_hat(0), so that the funnel term of the c_hat law cannot lower c_hat below its
   start: whether the burst happens without the fall of c_hat, and how v's total variation and
   the agreement with the reference change.

    python -m benchmarks.burst [--horizon 20] [--example ex2]
    python -m benchmarks.burst --variant c_hat_law=funnel-floor kappa_c=0.1 [--horizon 20]   # one variant, printed only

Writes ``benchmarks/results/<example>-burst.json`` and ``<example>-burst.png`` (v, u and c_hat of
the three runs around the window, and the least damped mode's zeta).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import ctrljax
from ctrljax.io import atomic_write_text
from ctrljax.plots import new_figure, save_figure

from .common import code_provenance, machine_info
from .convergence import REFERENCES, SIGNALS, errors, run
from .stiffness_bound import field_jacobian

RESULTS = Path(__file__).resolve().parent / "results"
THRESHOLD = 1e-3  # the convergence criterion's relative threshold (issue 10, item 3)
VARIANTS = (["eps_e=0.01"], ["c_hat_law=funnel-floor"], ["kappa_c=0.15"],
            *(["c_hat_law=funnel-floor", f"kappa_c={k}"] for k in (0.125, 0.15, 0.175)))  # run with the default's tolerances and with the rate-form reference's
CROSS_CHECK = ["c_hat_law=funnel-floor", "kappa_c=0.15"]  # the variant that settles ex2, on --cross-example
OSCILLATORY = 100.0  # |Im lambda| above which a mode counts as an oscillation, 1/s (the reference is ~1 rad/s)


def unsettled_windows(a, b, pad: float):
    """The save times at which v of runs a and b differ by more than THRESHOLD of max_t |v_b|, as
    intervals [first, last] (times closer than 2 pad joined), each widened by ``pad`` on both sides,
    and the number of such save times."""
    diff = np.nanmax(np.abs(a.v - b.v).reshape(len(b.t), -1), axis=1) / np.nanmax(np.abs(b.v))
    bad = b.t[diff > THRESHOLD]
    windows = []
    for t in bad:
        if windows and t - windows[-1][1] <= 2 * pad:
            windows[-1][1] = float(t)
        else:
            windows.append([float(t), float(t)])
    return [[lo - pad, hi + pad] for lo, hi in windows], int(bad.size)


def outside(t, windows):
    """Mask of the times outside every window."""
    keep = np.ones(len(t), bool)
    for lo, hi in windows:
        keep &= (t < lo) | (t > hi)
    return keep


def subsystem_index(y):
    """ravel_pytree(State) position -> subsystem m (leaves with a leading subsystem axis), -1 otherwise."""
    N = y.x.shape[0]
    marked = {f: (jnp.broadcast_to(jnp.arange(N, dtype=float).reshape((N,) + (1,) * (getattr(y, f).ndim - 1)), getattr(y, f).shape)
                  if f != "z" and getattr(y, f).ndim >= 1 and getattr(y, f).shape[0] == N else jnp.full(getattr(y, f).shape, -1.0))
              for f in y.__dataclass_fields__}
    return np.asarray(ravel_pytree(type(y)(**marked))[0]).astype(int)


def least_damped(example: str, ts) -> list:
    """At each t of ``ts`` along the default run: c_hat and the least damped oscillatory mode."""
    cfg = ctrljax.load_config(example)
    loop = ctrljax.make_loop(cfg)
    params = {k: jnp.asarray(v) for k, v in cfg.params.items()}
    prepared = loop.prepare(params)
    raw = ctrljax.solve_closed_loop(loop, prepared, jnp.asarray(ts))
    y_at = lambda i: jax.tree_util.tree_map(lambda a: a[i], raw.ys)
    jac = field_jacobian(loop, prepared, y_at(0))
    owner = subsystem_index(y_at(0))
    rows = []
    for i, t in enumerate(ts):
        z, _ = ravel_pytree(y_at(i))
        ev, vec = np.linalg.eig(np.asarray(jac(t, z)))
        osc = np.flatnonzero(np.abs(ev.imag) > OSCILLATORY)
        row = {"t": float(t), "c_hat": np.asarray(y_at(i).c_hat).tolist(), "max_real": float(np.max(ev.real))}
        if osc.size:
            zeta = -ev.real[osc] / np.abs(ev[osc])
            k = osc[int(np.argmin(zeta))]
            energy = np.abs(vec[:, k]) ** 2
            share = [float(energy[owner == m].sum() / energy.sum()) for m in range(len(loop.orders))]
            row.update(zeta=float(np.min(zeta)), eig=[float(ev[k].real), float(abs(ev[k].imag))],
                       subsystem=int(np.argmax(share)) + 1, share=share)
        rows.append(row)
    return rows


def seconds(horizon: float) -> np.ndarray:
    """The starts of the whole seconds of [0, horizon] that the per-second figures cover."""
    return np.arange(0.0, horizon - 0.5, 1.0)


def c_hat_range(res) -> list:
    """[min_t c_hat, max_t c_hat] per output of a run."""
    return [np.nanmin(res.c_hat, axis=0).tolist(), np.nanmax(res.c_hat, axis=0).tolist()]


def energy_per_second(example: str, sets, horizon: float, save_dt: float = 1e-3) -> list:
    """The largest normalised high-frequency energy E of v (state ``hf_energy``, the chatter term's
    input) in each second of a run with ``sets``, per output, on a ``save_dt`` grid."""
    cfg = ctrljax.load_config(example, overrides=list(sets) + ["max_steps=3000000"])
    loop = ctrljax.make_loop(cfg)
    ts = np.arange(0.0, horizon + 0.5 * save_dt, save_dt)
    raw = ctrljax.solve_closed_loop(loop, loop.prepare({k: jnp.asarray(v) for k, v in cfg.params.items()}), jnp.asarray(ts))
    E = np.asarray(raw.ys.hf_energy).reshape(len(ts), -1)
    return [np.nanmax(E[(ts >= t) & (ts < t + 1.0)], axis=0).tolist() for t in seconds(horizon)]


def variant(example: str, sets, horizon: float, pad: float, default) -> dict:
    """A c_hat-law variant over the whole horizon against its own rate-form reference."""
    d, r = run(example, sets, horizon), run(example, sets + REFERENCES["ref-rate"], horizon)
    return {**against_reference(d, r, pad),
            "max_tv_rate_per_second": [max(tv_rate(d, t, t + 1.0)) for t in seconds(horizon)],
            "ISE_normalised": [o["ISE_normalised"] for o in d.metrics["outputs"]],
            "ISE_normalised_default": [o["ISE_normalised"] for o in default.metrics["outputs"]],
            "c_hat_range": c_hat_range(d),
            "c_hat_max_param": np.asarray(d.params["c_hat_max"]).ravel().tolist(),
            "max_energy_per_second": energy_per_second(example, sets, horizon)}


def tv_rate(res, t_lo: float, t_hi: float) -> list:
    """Total variation of v per second on [t_lo, t_hi], per output."""
    sel = (res.t >= t_lo) & (res.t <= t_hi)
    return (np.sum(np.abs(np.diff(res.v[sel], axis=0)), axis=0) / (t_hi - t_lo)).tolist()


def against_reference(d, r, pad: float) -> dict:
    """Run ``d`` against its rate-form reference ``r``: statuses, steps, max-norm errors, where v
    differs most and the windows beyond THRESHOLD."""
    e = errors(d, r)
    return {"status": [d.status, r.status], "num_steps": [d.metrics["num_steps"], r.metrics["num_steps"]],
            "default_vs_ref_rate": {k: e[f"{k}_max"] for k in SIGNALS}, "argmax_t_v": e["v_argmax_t"],
            "windows_vs_ref_rate": unsettled_windows(d, r, pad)[0]}


def pair_errors(a, b, keep) -> dict:
    whole, outside = errors(a, b), errors(a, b, keep=keep)
    pick = lambda e: {**{k: e[f"{k}_max"] for k in SIGNALS}, "argmax_t_v": e["v_argmax_t"], "costs": e["cost_max"]}
    return {"whole": pick(whole), "outside": pick(outside)}


def figure(doc, runs):
    lo, hi = doc["window"]
    m = doc["burst_output"] - 1
    fig, axes = new_figure(4, 1, figsize=(8, 9), sharex=True)
    t_from = doc["modes"][0]["t"]
    for name, res in runs.items():
        sel = (res.t >= t_from) & (res.t <= hi + 0.05)
        axes[0].plot(res.t[sel], res.v[sel, m], lw=0.8, label=name)
        axes[1].plot(res.t[sel], res.u[sel, m], lw=0.8, label=name)
        for j in range(res.c_hat.shape[1]):
            axes[2].semilogy(res.t[sel], res.c_hat[sel, j], lw=0.8, ls="-" if j == m else ":",
                             label=f"{name}, output {j + 1}")
    jr = [r for r in doc["modes"] if "zeta" in r]
    axes[3].plot([r["t"] for r in jr], [r["zeta"] for r in jr], "o-", ms=3, label="least damped mode of the default run")
    for ax in axes:
        ax.axvspan(lo, hi, color="0.85", zorder=0)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel(f"v, output {m + 1}")
    axes[1].set_ylabel(f"u, output {m + 1}")
    axes[2].set_ylabel("c_hat")
    axes[3].set_ylabel("damping ratio zeta")
    axes[3].set_xlabel("t [s] (grey: the references disagree)")
    axes[0].set_title(f"{doc['example']}: the unsettled window of the convergence study")
    return fig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--example", default="ex2")
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--pad", type=float, default=0.01, help="widening of the window on each side, s")
    ap.add_argument("--jac-dt", type=float, default=0.01)
    ap.add_argument("--probe-t1", type=float, default=3.0)
    ap.add_argument("--cross-example", default="ex1-feasible", help="where CROSS_CHECK also runs ('' = nowhere)")
    ap.add_argument("--variant", nargs="+", metavar="NAME=VALUE",
                    help="only run these --set overrides as one variant (against its own rate-form reference and the "
                         "default) over --horizon and print the result; writes nothing")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    if args.variant:
        v = variant(args.example, list(args.variant), args.horizon, args.pad, run(args.example, [], args.horizon))
        print(json.dumps({"example": args.example, "horizon_s": args.horizon, "sets": args.variant, **v}, indent=1))
        return 0
    runs = {"default": run(args.example, [], args.horizon)}
    runs.update({name: run(args.example, sets, args.horizon) for name, sets in REFERENCES.items()})
    for name, res in runs.items():
        print(f"{name}: {res.status}, {res.metrics['num_steps']:,} steps", flush=True)
    windows, n_bad = unsettled_windows(runs["ref-rate"], runs["ref-closed-form"], args.pad)
    if not windows:
        print("the two references agree to the threshold everywhere: no unsettled window")
        return 0
    window = windows[0]  # the first (the burst); the others are listed in the JSON
    ref = runs["ref-closed-form"]
    keep = outside(ref.t, windows)
    diff_v = np.nanmax(np.abs(runs["ref-rate"].v - ref.v), axis=0)
    doc = {"doc": __doc__, "cpu_model": machine_info()["cpu_model"], "example": args.example, "horizon_s": args.horizon, "save_dt_s": float(ref.t[1] - ref.t[0]),
           "threshold": THRESHOLD, "pad_s": args.pad, "window": window, "windows": windows, "unsettled_save_times": n_bad,
           "burst_output": int(np.argmax(diff_v)) + 1,
           "runs": {name: {"status": r.status, "num_steps": r.metrics["num_steps"],
                           "tv_rate_window": tv_rate(r, *window),
                           "tv_rate_outside": tv_rate(r, windows[-1][1], args.horizon)} for name, r in runs.items()},
           "default_windows": unsettled_windows(runs["default"], ref, args.pad)[0],
           "tv_rate_per_second": [{"t": float(t), "default": tv_rate(runs["default"], t, t + 1.0),
                                   "c_hat": [runs["default"].c_hat[np.searchsorted(ref.t, t)].tolist(),
                                             runs["default"].c_hat[np.searchsorted(ref.t, t + 1.0) - 1].tolist()]}
                                  for t in seconds(args.horizon)],
           "errors": {"default vs ref-closed-form": pair_errors(runs["default"], ref, keep),
                      "default vs ref-rate": pair_errors(runs["default"], runs["ref-rate"], keep),
                      "ref-rate vs ref-closed-form": pair_errors(runs["ref-rate"], ref, keep)}}
    for pair, e in doc["errors"].items():
        print(pair, {k: {q: f"{x:.1e}" for q, x in v.items()} for k, v in e.items()}, flush=True)
    doc["modes"] = least_damped(args.example, np.arange(max(window[0] - 0.3, 0.0), window[1] + 0.05, args.jac_dt))
    # the probe: c_hat cannot fall below its start
    floor = float(np.min(ctrljax.load_config(args.example).params["c_hat0"]))
    probe = {name: run(args.example, sets + [f"c_hat_min={floor}"], args.probe_t1)
             for name, sets in (("default", []), ("ref-rate", REFERENCES["ref-rate"]))}
    base = {name: run(args.example, sets, args.probe_t1) for name, sets in (("default", []), ("ref-rate", REFERENCES["ref-rate"]))}
    doc["probe"] = {"c_hat_min": floor, "t1_s": args.probe_t1, "tv_from_s": 1.0}
    for label, pr in (("c_hat_min = c_hat0", probe), ("default c_hat_min", base)):
        d, r = pr["default"], pr["ref-rate"]
        doc["probe"][label] = {**against_reference(d, r, args.pad),
                               "min_c_hat": np.nanmin(d.c_hat, axis=0).tolist(), "c_hat_end": d.c_hat[-1].tolist(),
                               "tv_rate": tv_rate(d, 1.0, args.probe_t1), "ref_tv_rate": tv_rate(r, 1.0, args.probe_t1)}
    # the VARIANTS of the c_hat law over the whole horizon, each against its own rate-form reference
    doc["max_energy_per_second"] = energy_per_second(args.example, [], args.horizon)
    doc["variants"] = {}
    for sets in VARIANTS:
        doc["variants"][" ".join(sets)] = variant(args.example, sets, args.horizon, args.pad, runs["default"])
        print("variant", sets, doc["variants"][" ".join(sets)], flush=True)
    if args.cross_example:
        base = run(args.cross_example, [], args.horizon)
        doc["cross_check"] = {"example": args.cross_example, "sets": CROSS_CHECK,
                              "default_num_steps": base.metrics["num_steps"],
                              "default_c_hat_range": c_hat_range(base),
                              **variant(args.cross_example, CROSS_CHECK, args.horizon, args.pad, base)}
        print("cross-check", doc["cross_check"], flush=True)
    # the stall check on the closed-form reference (which the references switch off)
    cut = run(args.example, [x for x in REFERENCES["ref-closed-form"] if not x.startswith("stall_ratio")], args.probe_t1)
    doc["stall_check"] = {"stall_ratio": cut.options.stall_ratio, "t1_s": args.probe_t1, "status": cut.status,
                          "status_time": float(cut.status_time), "num_steps": cut.metrics["num_steps"]}
    doc["wall_s"] = time.perf_counter() - start
    doc["code"] = code_provenance()
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / f"{args.example}-burst.json"
    atomic_write_text(out, json.dumps(doc, indent=1) + "\n")
    save_figure(figure(doc, runs), out.with_suffix(".png"))
    print(json.dumps({k: v for k, v in doc.items() if k not in ("doc", "modes")}, indent=1))
    print(f"wrote {out} and .png ({doc['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
