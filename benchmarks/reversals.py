"""Where the bursts of chattering start: turning points of v at which the hysteresis (2) reverses the
sign of its slope (issue 10, items 1 and 3).

Dividing (2) by dv/dt gives du/dv = D - rho s h (h = u - c v, s = sign(dv/dt)), so where v turns
back, u first moves with that slope; it is negative once rho |h| > D, which the printed data of
Example 1 (rho = 1, c = 5, D = 0.5; |h| up to (c - D)/rho = 4.5) allow, and which D >= c/2 rules out
(``ctrljax/hysteresis.py``). A high-gain loop whose input gain changes sign at a turning point is
locally unstable there. This benchmark measures whether that is where the bursts of the default
runs start, and what other hysteresis data do:

1. For each example, runs over ``--horizon`` on a ``--save-dt`` grid (0.1 ms: the bursts oscillate
   at ~1.9 kHz, above the Nyquist frequency of a 0.5 ms grid): the default (D = 0.5, printed for
   Example 1 and taken over for Example 2, whose data are unprinted: NOTES E9), and D = c/2 and
   D = 0.6 c (the model monotone: no negative slope for any |h| <= (c - D)/rho), each at the
   default's tolerances and as its own rate-form reference (Dopri8 at rtol 1e-10, the convergence
   study's ``ref-rate``): a second formulation of (2), so that a burst seen in both is the ODE's.
2. Every isolated turning point of v (``ctrljax.reversals``: monotone for 20 ms before), its slope
   after the turn, that slope as a loop gain (``loop_gain``: divided by c_hat and scaled by the funnel's
   (mu_inf/mu)^2, 1 for the oracle on a major branch at the final width), and v's total variation
   per second over the next 20 ms; a *burst* is a turn
   after which that exceeds ``BURST_TV``. The table gives how many turns had a negative slope, how
   many bursts followed turns with a negative and with a non-negative slope, and the gap between
   the loudest turn that was not a burst and the quietest that was (which shows the threshold is
   not what decides the count). A burst that starts within 20 ms after another output's is marked
   ``coupled`` (driven through the plant's coupling) and left out of the loop-gain extremes.
3. Per run: steps, status, TV/s of v on the last three quarters of the run ([5, 20] s) on the 0.1 ms, 0.5 ms (issue 10's criterion grid)
   and 10 ms (the default save grid) grids, the seconds with TV/s above 50 after the first, ISE_normalised,
   and for each closed-form run its errors against its own rate-form reference (the convergence
   study's measure, ``benchmarks/convergence.py``), with the burst times of both.

    python -m benchmarks.reversals [--horizon 20] [--examples ex1-feasible ex2] [--save-dt 1e-4]
    python -m benchmarks.reversals --merge A.json B.json   # the examples of runs made side by side, into --out

Writes ``benchmarks/results/reversals.json`` and ``reversals.png`` (the loop gain after each turn
against what followed it, per example and run).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

import ctrljax
from ctrljax.io import atomic_write_text
from ctrljax.plots import new_figure, save_figure

from .burst import seconds, tv_rate
from .common import code_provenance, machine_info
from .convergence import REFERENCES, SIGNALS, errors, run

RESULTS = Path(__file__).resolve().parent / "results"
BURST_TV = 1000.0  # TV/s of v over the WINDOW_S after a turn above which it counts as a burst
WINDOW_S = 0.02    # the window after a turn (and the monotone stretch before it, ctrljax.reversals' settle)
SMOOTH_TV = 50.0   # issue 10's smoothness threshold, TV/s of v
GRIDS_S = (1e-4, 5e-4, 1e-2)  # grids for TV/s on [5 s, t1]: 0.1 ms, issue 10's 0.5 ms, the default 10 ms
TV_FROM = 0.25  # TV/s on [TV_FROM t1, t1]: the last three quarters, as the metric v_variation_rate ([5, 20] s at 20 s)


def variants(example: str) -> dict:
    """name -> --set overrides: the default's hysteresis data and two monotone ones, from the example's c."""
    c = np.unique(np.asarray(ctrljax.load_config(example).params["c"], float))
    if c.size != 1:
        raise ValueError(f"reversals: {example} has several c ({c.tolist()}); the D variants assume one")
    c = float(c[0])
    return {"default (D = 0.5)": [], f"D = c/2 = {c / 2:g}": [f"D={c / 2:g}"], f"D = 0.6 c = {0.6 * c:g}": [f"D={0.6 * c:g}"]}


def slim(res) -> SimpleNamespace:
    """What this benchmark keeps of a SimulationResult (the full states of a 0.1 ms grid are large)."""
    return SimpleNamespace(t=res.t, **{k: getattr(res, k) for k in SIGNALS}, c_hat=res.c_hat, status=res.status,
                           metrics=res.metrics, hysteresis={k: np.asarray(res.params[k], float).ravel().tolist() for k in ("rho", "c", "D")},
                           funnel={k: np.broadcast_to(np.asarray(res.params[k], float).ravel(), (res.v.shape[1],))
                                   for k in ("mu0", "mu_inf", "a")})


def loop_gain(r, rev) -> np.ndarray:
    """The slope after each turn as the last step's input gain relative to the loop's final design gain:
    (slope / c_hat) (mu_inf / mu(t))^2, with mu(t) of (15) (the step-1 gain K = (4 + tau)/mu^2, NOTES
    E5, is at its final value once mu = mu_inf; c_hat the estimate the law divides by, (57)). -1 where the
    turn reverses a loop that the oracle (c_hat = c) would see at gain -1 at the funnel's final width."""
    i = np.searchsorted(r.t, rev["t"])
    m = rev["output"] - 1
    mu = np.asarray(ctrljax.performance_mu(rev["t"], r.funnel["mu0"][m], r.funnel["mu_inf"][m], r.funnel["a"][m])[0])
    return rev["slope"] / r.c_hat[i, m] * (r.funnel["mu_inf"][m] / mu) ** 2


def turn_stats(r) -> dict:
    """The turning points of a run (``ctrljax.reversals``) and the bursts after them."""
    h = r.hysteresis
    rev = ctrljax.reversals(r.t, r.v, r.u, h["rho"], h["c"], h["D"], settle=WINDOW_S, window=WINDOW_S)
    gain = loop_gain(r, rev)
    burst = rev["tv_rate_after"] > BURST_TV
    neg = rev["slope"] < 0
    # a burst that starts within WINDOW_S after another output's burst is driven by it through the coupling
    coupled = np.array([burst[k] and np.any(burst & (rev["output"] != rev["output"][k]) & (rev["t"] < rev["t"][k])
                                            & (rev["t"] >= rev["t"][k] - WINDOW_S)) for k in range(rev["t"].size)], bool)
    pick = lambda mask: [{"t": float(t), "output": int(o), "slope": float(s), "loop_gain": float(g), "tv_rate_after": float(tv), "coupled": bool(cp)}
                         for t, o, s, g, tv, cp in zip(rev["t"][mask], rev["output"][mask], rev["slope"][mask], gain[mask],
                                                       rev["tv_rate_after"][mask], coupled[mask])]
    first = burst & ~coupled
    return {"turns": int(rev["t"].size), "negative_slope": int(neg.sum()), "bursts": int(burst.sum()),
            "bursts_after_negative": int((burst & neg).sum()), "bursts_after_nonnegative": int((burst & ~neg).sum()),
            "min_slope": float(rev["slope"].min()) if rev["t"].size else None,
            "loudest_non_burst": float(rev["tv_rate_after"][~burst].max()) if (~burst).any() else None,
            "quietest_burst": float(rev["tv_rate_after"][burst].min()) if burst.any() else None,
            "burst_turns": pick(burst),
            "lowest_loop_gain_without_burst": float(gain[~burst].min()) if (~burst).any() else None,
            "highest_loop_gain_with_burst": float(gain[first].max()) if first.any() else None,  # the bursts not driven by another's
            "scatter": {"t": rev["t"].tolist(), "output": rev["output"].tolist(), "slope": rev["slope"].tolist(),
                        "loop_gain": gain.tolist(), "tv_rate_after": rev["tv_rate_after"].tolist()}}


def tv_on_grids(r) -> dict:
    """TV/s of v on [TV_FROM t1, t1] per output (the metric ``ctrljax.variation_rate``), on each of GRIDS_S
    (subsampling the save grid)."""
    dt = float(r.t[1] - r.t[0])
    steps = {g: max(int(round(g / dt)), 1) for g in GRIDS_S}
    return {f"{g * 1e3:g} ms": ctrljax.variation_rate(r.t[::k], r.v[::k], TV_FROM).tolist() for g, k in steps.items()}


def loud_seconds(r) -> list:
    """The whole seconds after the first in which v's TV/s (max over outputs) exceeds SMOOTH_TV."""
    per_second = ((float(t0), max(tv_rate(r, t0, t0 + 1.0))) for t0 in seconds(float(r.t[-1])) if t0 >= 1.0)
    return [[t0, tv] for t0, tv in per_second if tv > SMOOTH_TV]


def run_row(r) -> dict:
    return {"status": r.status, "num_steps": r.metrics["num_steps"], "hysteresis": r.hysteresis,
            "ISE_normalised": [o["ISE_normalised"] for o in r.metrics["outputs"]],
            "c_hat_end": np.asarray(r.c_hat[-1]).tolist(), "tv_rate_last_3_4": tv_on_grids(r),
            "loud_seconds": loud_seconds(r), **turn_stats(r)}


def study(example: str, horizon: float, save_dt: float) -> dict:
    out = {}
    for name, sets in variants(example).items():
        t0 = time.perf_counter()
        a = slim(run(example, sets, horizon, save_dt))
        ref = slim(run(example, sets + REFERENCES["ref-rate"], horizon, save_dt))
        row = {"sets": sets, "closed_form": run_row(a), "rate_reference": run_row(ref)}
        if a.status == "ok" and ref.status == "ok":
            e = errors(a, ref)
            row["vs_rate_reference"] = {**{k: e[f"{k}_max"] for k in SIGNALS}, "costs": e["cost_max"], "argmax_t_v": e["v_argmax_t"]}
        row["wall_s"] = time.perf_counter() - t0
        out[name] = row
        print(example, name, {k: row["closed_form"][k] for k in ("num_steps", "turns", "negative_slope", "bursts")},
              "reference bursts", row["rate_reference"]["bursts"], "errors", row.get("vs_rate_reference"), flush=True)
    return out


def figure(doc):
    examples = list(doc["examples"])
    fig, axes = new_figure(1, len(examples), figsize=(6 * len(examples), 4.5), squeeze=False)
    for ax, ex in zip(axes[0], examples):
        for (name, row), colour in zip(doc["examples"][ex].items(), ("C3", "C0", "C2")):
            for kind, marker in (("closed_form", "o"), ("rate_reference", "x")):
                sc = row[kind]["scatter"]
                ax.semilogy(sc["loop_gain"], np.maximum(sc["tv_rate_after"], 1e-2), marker, color=colour, ms=4, mfc="none",
                            label=f"{name}, {'default tolerances' if kind == 'closed_form' else 'rate-form reference'}")
        ax.set_xscale("symlog", linthresh=0.1)
        ax.axhline(BURST_TV, color="0.4", ls="--", lw=0.8)
        ax.axvline(0.0, color="0.4", lw=0.8)
        ax.set_xlabel("input gain just after the turn, (D − ρ s h)/ĉ · (μ∞/μ)²\n(1: the oracle's on a major branch at the final funnel width)")
        ax.set_ylabel("TV/s of v over the next 20 ms")
        ax.set_title(f"{ex}: turning points of v, {doc['horizon_s']:g} s")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--examples", nargs="+", default=["ex1-feasible", "ex2"])
    ap.add_argument("--save-dt", type=float, default=1e-4)
    ap.add_argument("--out", type=Path, default=RESULTS / "reversals.json")
    ap.add_argument("--merge", nargs="+", type=Path, metavar="JSON", help="combine the examples of these files (same horizon "
                    "and grid) into --out and redraw the figure; runs nothing")
    args = ap.parse_args(argv)
    if args.merge:
        docs = [json.loads(p.read_text()) for p in args.merge]
        for key in ("horizon_s", "save_dt_s", "burst_tv"):
            if len({d[key] for d in docs}) != 1:
                ap.error(f"--merge: the files differ in {key} ({[d[key] for d in docs]}); merge runs of one setting")
        doc = {**docs[0], "examples": {ex: row for d in docs for ex, row in d["examples"].items()},
               "wall_s": [d["wall_s"] for d in docs]}
        save_figure(figure(doc), args.out.with_suffix(".png"))
        atomic_write_text(args.out, json.dumps(doc, indent=1))
        print(f"wrote {args.out} and {args.out.with_suffix('.png').name}")
        return 0
    if not 0 < args.save_dt <= 5e-4:
        ap.error(f"--save-dt {args.save_dt:g}: the bursts oscillate at ~1.9 kHz; use a grid of at most 5e-4 s (1e-4 resolves them)")
    start = time.perf_counter()
    doc = {"doc": __doc__, "cpu_model": machine_info()["cpu_model"], "code": code_provenance(), "horizon_s": args.horizon,
           "save_dt_s": args.save_dt, "burst_tv": BURST_TV, "smooth_tv": SMOOTH_TV, "tv_from_fraction": TV_FROM, "examples": {}}
    for ex in args.examples:
        doc["examples"][ex] = study(ex, args.horizon, args.save_dt)
    doc["wall_s"] = time.perf_counter() - start
    save_figure(figure(doc), args.out.with_suffix(".png"))
    atomic_write_text(args.out, json.dumps(doc, indent=1))
    print(f"wrote {args.out} and {args.out.with_suffix('.png').name} ({doc['wall_s'] / 60:.0f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
