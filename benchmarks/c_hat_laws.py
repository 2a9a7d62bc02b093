"""Which c_hat design works on the smooth loop? Fixed values and adaptive laws over 20 s (issue 11).

Every row is one ``simulate`` run at the example's defaults (smooth loop: varpi = 5e-4, mu_inf = 0.05,
Dopri8 at 1e-9; c_hat from the printed c_hat(0) = 0.05 / 0.1 under the funnel-balance law) with the
c_hat settings of the row, capped at ``--max-steps`` steps (a chattering loop needs millions; the
cap turns it into status ``max_steps`` at the time it was reached):

- the default (funnel-balance) and its neighbours (eps_e halved and doubled, gamma_e one step either
  side, gamma_c and kappa_c one step down), and the hf-energy law alone (the previous default, gamma_c = 30, and at 300);
- ``fixed c_hat0=c``: the oracle, told the true slope c = 5 (the previous default);
- ``fixed c_hat0=<printed>``: the paper's initial value held fixed (0.05 / 0.1);
- ``fixed c_hat0=0.5 | 1 | 20``: how far from c a fixed design still works;
- ``output-error``, ``swapping``, ``least-squares`` from the printed c_hat0: the identification laws
  (docs/c_hat.md), and ``printed`` (59) (E4).

Per run: status, time reached, steps, TV/s of v over [5, 20] s (smooth ~1, chattering >= 1e2),
ISE_normalised on [5, 20] s (int (e/mu)^2 dt on the save grid), max |u|, c_hat(end)/c and min c_hat.

    python -m benchmarks.c_hat_laws [--examples ex1-feasible ex2] [--max-steps 300000] [--workers 2]

Writes ``benchmarks/results/c-hat-laws.json`` and ``docs/c_hat_results.md`` (generated; do not edit).
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "c-hat-laws.json"
DOC = ROOT / "docs" / "c_hat_results.md"
PRINTED_C_HAT0 = {"ex1-feasible": 0.05, "ex2": 0.1}


def rows(example: str) -> list[tuple[str, list[str]]]:
    c0 = PRINTED_C_HAT0[example]
    return [
        ("default: funnel-balance, gamma_c = 300, eps_e = 0.005, gamma_e = 1", []),
        ("funnel-balance, eps_e = 0.0025", ["eps_e=0.0025"]),
        ("funnel-balance, eps_e = 0.01", ["eps_e=0.01"]),
        ("funnel-balance, gamma_e = 0.3", ["gamma_e=0.3"]),
        ("funnel-balance, gamma_e = 3", ["gamma_e=3"]),
        ("funnel-balance, gamma_c = 100", ["gamma_c=100"]),
        ("funnel-balance, kappa_c = 0.1", ["kappa_c=0.1"]),
        ("hf-energy (previous default), gamma_c = 30", ["c_hat_law=hf-energy", "gamma_c=30"]),
        ("hf-energy, gamma_c = 300", ["c_hat_law=hf-energy"]),
        ("fixed, c_hat0 = c = 5 (oracle)", ["c_hat_law=fixed", "c_hat0=5"]),
        (f"fixed, c_hat0 = {c0} (printed)", ["c_hat_law=fixed"]),
        ("fixed, c_hat0 = 0.5", ["c_hat_law=fixed", "c_hat0=0.5"]),
        ("fixed, c_hat0 = 1", ["c_hat_law=fixed", "c_hat0=1"]),
        ("fixed, c_hat0 = 20", ["c_hat_law=fixed", "c_hat0=20"]),
        ("fixed, c_hat0 = 100", ["c_hat_law=fixed", "c_hat0=100", "c_hat_max=100"]),
        ("output-error, gamma_c = 100", ["c_hat_law=output-error", "gamma_c=100"]),
        ("swapping, gamma_c = 10", ["c_hat_law=swapping", "gamma_c=10"]),
        ("least-squares, P0 = 100 I", ["c_hat_law=least-squares", "gamma_c=100", "gamma_d=100"]),
        ("printed (59)", ["c_hat_law=printed"]),
    ]


def run_one(job):
    example, label, sets, max_steps, t1 = job
    from ctrljax import simulate  # computes in float64 (README "Float64")
    from ctrljax.funnel import performance_mu

    start = time.perf_counter()
    r = simulate(example, overrides=[*sets, f"max_steps={max_steps}"], t1=t1)
    p = r.params
    mu = np.asarray(performance_mu(r.t, float(p["mu0"]), float(p["mu_inf"]), float(p["a"]))[0])
    late = r.t >= 5.0
    out = {
        "example": example,
        "label": label,
        "overrides": sets,
        "status": r.status,
        "t_end": r.status_time,
        "num_steps": r.metrics["num_steps"],
        "wall_s": time.perf_counter() - start,
        "c": np.asarray(p["c"]).tolist(),
        "v_variation_rate": [o["v_variation_rate"] for o in r.metrics["outputs"]],
        "ISE_normalised_late": [float(np.trapezoid((r.e[late, m] / mu[late]) ** 2, r.t[late])) for m in range(r.e.shape[1])],
        "max_abs_u": [o["max_abs_u"] for o in r.metrics["outputs"]],
    }
    finite = np.isfinite(r.c_hat[:, 0])
    out["c_hat_end_over_c"] = (r.c_hat[finite][-1] / np.asarray(p["c"])).tolist()
    out["c_hat_min"] = np.nanmin(r.c_hat, axis=0).tolist()
    return out


def describing_function(amplitudes=(0.01, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0), c=5.0, D=0.5, rho=1.0):
    """In-phase gain N_p(A) = (1/(pi A)) int u sin dt of the rate form (2) driven by v = A sin t, after
    20 periods; scipy's Radau on (2) itself, independent of ctrljax's closed form."""
    from scipy.integrate import solve_ivp

    out = []
    for A in amplitudes:
        f = lambda t, u: [rho * abs(A * np.cos(t)) * (c * A * np.sin(t) - u[0]) + D * A * np.cos(t)]
        T = 2 * np.pi
        sol = solve_ivp(f, (0, 20 * T), [0.0], method="Radau", rtol=1e-10, atol=1e-12, dense_output=True, max_step=0.01)
        t = np.linspace(19 * T, 20 * T, 20001)
        u = sol.sol(t)[0]
        out.append({"A": A, "in_phase_gain": float(2 / T * np.trapezoid(u * np.sin(t), t) / A),
                    "quadrature_gain": float(2 / T * np.trapezoid(u * np.cos(t), t) / A)})
    return out


def identifiability(example: str) -> list[dict]:
    """On the oracle run (c_hat = c): what the hysteresis delivers, LS of G0[u] on G0[v], against what the
    swapping regression sees, LS of z = l_n (x_tilde_1 + zeta_1) on phi = G0[v], over [5, 20] s."""
    from scipy import signal

    from ctrljax import simulate

    r = simulate(example, overrides=["c_hat_law=fixed", "c_hat0=5", "n_save=20001"], t1=20.0)
    out = []
    for m in range(r.v.shape[1]):
        l = np.asarray(r.params["l"])[m]
        G0 = signal.lti([l[-1]], np.r_[1.0, l])
        v, u, c_hat = r.v[:, m], r.u[:, m], r.c_hat[:, m]
        phi = signal.lsim(G0, v, r.t)[1]
        Gu = signal.lsim(G0, u, r.t)[1]
        zeta = signal.lsim(G0, c_hat * v, r.t)[1]
        x_tilde_1 = r.x[:, m, 0] - r.x_hat[:, m, 0]
        z = l[-1] * x_tilde_1 + zeta
        w = r.t >= 5.0
        out.append({"example": example, "output": f"y{m + 1}",
                    "delivered_gain": float(Gu[w] @ phi[w] / (phi[w] @ phi[w])),
                    "regression_gain": float(z[w] @ phi[w] / (phi[w] @ phi[w]))})
    return out


def _fmt(x, spec=".2g"):
    return "–" if x is None or not np.isfinite(x) else format(x, spec)


def markdown(results: list[dict], max_steps: int, df: list[dict], ident: list[dict]) -> str:
    lines = [
        "<!-- generated by `python -m benchmarks.c_hat_laws`; do not edit -->",
        "# c_hat designs on the smooth loop, 20 s (measured)",
        "",
        f"Each row: one `ctrljax simulate` run at the example's defaults with the row's c_hat settings, "
        f"capped at {max_steps:,} steps. TV/s of v and ISE_normalised are over [5, 20] s "
        "(– when the run stopped before 20 s). Per output: y1 / y2.",
        "",
    ]
    for example in dict.fromkeys(r["example"] for r in results):
        lines += [f"## {example}", "",
                  "| c_hat design | status (t reached) | steps | TV/s of v | ISE_norm [5,20] | max abs u | c_hat(end)/c | min c_hat |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in (r for r in results if r["example"] == example):
            ok = r["status"] == "ok"
            pair = lambda key, spec=".2g", need_ok=True: " / ".join(_fmt(x if (ok or not need_ok) else None, spec) for x in r[key])
            lines.append(
                f"| {r['label']} | {r['status']} ({r['t_end']:.3g} s) | {r['num_steps']:,} | {pair('v_variation_rate')} | "
                f"{pair('ISE_normalised_late')} | {pair('max_abs_u', '.3g', False)} | {pair('c_hat_end_over_c', '.3g', False)} | "
                f"{pair('c_hat_min', '.3g', False)} |"
            )
        lines.append("")
    lines += ["## Describing function of the hysteresis (c = 5, D = 0.5, rho = 1; v = A sin t)", "",
              "| A | in-phase gain N_p(A) | quadrature gain |", "|---|---|---|"]
    lines += [f"| {d['A']:g} | {d['in_phase_gain']:.3f} | {d['quadrature_gain']:.3f} |" for d in df]
    lines += ["", "## What x_tilde_1 tells about c: the oracle run (c_hat = c = 5), [5, 20] s", "",
              "| example | output | gain the hysteresis delivers, LS G0[u] ~ G0[v] | gain the swapping regression sees, LS z ~ phi |",
              "|---|---|---|---|"]
    lines += [f"| {d['example']} | {d['output']} | {d['delivered_gain']:.3g} | {d['regression_gain']:.3g} |" for d in ident]
    lines.append("")
    return "\n".join(lines)


def main(argv=None):
    from ctrljax.io import atomic_write_text

    from .common import code_provenance

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", nargs="+", default=list(PRINTED_C_HAT0))
    ap.add_argument("--max-steps", type=int, default=400_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", nargs="+", help="run only the rows whose label contains one of these strings")
    ap.add_argument("--t1", type=float, default=20.0)
    args = ap.parse_args(argv)
    jobs = [(ex, label, sets, args.max_steps, args.t1) for ex in args.examples for label, sets in rows(ex)
            if not args.only or any(k in label for k in args.only)]
    results = []
    with ProcessPoolExecutor(args.workers) as pool:
        for k, res in enumerate(pool.map(run_one, jobs), 1):
            results.append(res)
            print(f"[{k}/{len(jobs)}] {res['example']:13s} {res['label']:32s} {res['status']:10s} "
                  f"t={res['t_end']:.3g} steps={res['num_steps']} wall={res['wall_s']:.0f}s", flush=True)
    df = describing_function()
    ident = [d for ex in args.examples for d in identifiability(ex)]
    atomic_write_text(RESULTS, json.dumps({"max_steps": args.max_steps, "t1": args.t1, "code": code_provenance(), "runs": results,
                                           "describing_function": df, "identifiability": ident}, indent=1))
    atomic_write_text(DOC, markdown(results, args.max_steps, df, ident) + "\n")
    print(f"wrote {RESULTS} and {DOC}")


if __name__ == "__main__":
    main()
