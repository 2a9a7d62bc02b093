"""Is forward-mode AD through the solve the solution's sensitivity? The tangent against the forward
sensitivity ODE solved under error control, and against central differences.
``python -m benchmarks.tangent_error [--horizons 1.0] [--variants 0 1 2 3]``.

AD through an adaptive solve (``jax.jacfwd`` + ``diffrax.ForwardMode``, and reverse mode, which
computes the same discrete derivative) differentiates the Runge-Kutta steps that the *solution*
chose: the step sizes are held fixed (diffrax stops their gradient) and the error control never
sees the tangent. Where the tangent needs shorter steps than the solution, the discrete derivative
is not the sensitivity of the ODE, however accurate the solution is. The independent method here,
``ctrljax.solve_sensitivity``, integrates the sensitivity ODE itself, ``ds/dt = (df/dz) s + df/dtheta``
(one ``jax.jvp`` of ``ClosedLoop.flat_vector_field`` per evaluation), together with the state in one
``diffrax.diffeqsolve``, so that the same solver at the same tolerances controls the error of both.
The derivative is along one direction, a common scale theta of the step gains gamma (so
``gamma = theta * gamma_0`` at theta = 1; ``--gamma-index`` scales only those entries of the
flattened gamma, e.g. ``2 3`` for the second output's two steps), on the tuner's save grid (``t1 (k/80)^2``, the default
``grid_power`` 2 and ``n_save`` 81 of ``sweeps/tune_ex1_feasible.toml``).

Per model variant (``VARIANTS``; rate form (2) only: the closed form (3) moves its memory point
between steps, which the augmented ODE would have to repeat for the tangent) and horizon, for each
quantity the tuning objective reads (u, x and x_hat on the save grid, the cost integrals at t1), the
relative error ``||a - b|| / ||b||`` of forward-mode AD and of the augmented sensitivity against
central differences at h = 1e-4 (their agreement with h = 1e-5 says whether there is a derivative at
that scale), the save point where AD's error in u is largest, and the solver steps of the solution
and of the augmented solve. A sensitivity ODE has no term for a jump of the vector field on a
surface the trajectory crosses (a saltation term); so where the augmented solve also misses the
central differences, that is the cause, and where it matches them while AD does not, the cause is
the tangent's unchecked error. Writes ``benchmarks/results/tangent-error.json`` (``--merge`` keeps its
rows for other variants, horizons or directions).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "benchmarks" / "results" / "tangent-error.json"
#: (label, --set overrides): the rate-form variants of benchmarks/gradient_validity.py
VARIANTS = (
    ("rate form (2), smooth joint (the tuner's model)", ["hysteresis=rate", "gain_joint=smooth"]),
    ("rate form (2)", ["hysteresis=rate"]),
    ("rate form (2), c_hat fixed at c", ["hysteresis=rate", "c_hat_law=fixed", "c_hat0=5"]),
    ("rate form (2), linear gain (LF-PPC)", ["hysteresis=rate", "controller=lf-ppc"]),
)
H, H_CHECK = 1e-4, 1e-5
N_SAVE, GRID_POWER = 81, 2.0
MAX_STEPS = 2_000_000


def _rel(a, b) -> float:
    import numpy as np

    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def measure(example: str, sets: list, t1: float, gamma_index=None) -> dict:
    import diffrax
    import jax
    import jax.numpy as jnp
    import numpy as np

    import ctrljax
    from ctrljax.sensitivity import solve_sensitivity
    from ctrljax.simulate import make_loop, solve_closed_loop
    from ctrljax.status import RunStatus

    cfg = ctrljax.load_config(example).with_overrides(list(sets), t1=t1, n_save=N_SAVE)
    loop, p0 = make_loop(cfg), {k: jnp.asarray(v) for k, v in cfg.params.items()}
    ts = jnp.asarray(t1 * np.linspace(0.0, 1.0, N_SAVE) ** GRID_POWER)
    cost_names = ("int e^2", "int |e|", "int (e/mu)^2", "int v^2")

    g0 = p0["gamma"]
    if gamma_index is not None and not all(0 <= i < g0.size for i in gamma_index):
        raise ValueError(f"--gamma-index {list(gamma_index)}: gamma of {example} has {g0.size} entries; "
                         f"give flat indices from 0 to {g0.size - 1}")
    sel = np.zeros(g0.size, bool)
    sel[list(range(g0.size)) if gamma_index is None else list(gamma_index)] = True
    sel = jnp.asarray(sel.reshape(g0.shape))

    def scaled(theta):
        return dict(p0, gamma=jnp.where(sel, g0 * theta, g0))

    def quantities(u, x, x_hat, cost):
        return {"u on the save grid": u, "x on the save grid": x, "x_hat on the save grid": x_hat,
                **{f"{n} at t1": cost[:, k] for k, n in enumerate(cost_names) if k != 1}}

    def solve(theta):
        raw = solve_closed_loop(loop, scaled(theta), ts, adjoint=diffrax.ForwardMode(), max_steps=MAX_STEPS)
        return quantities(raw.ys.u, raw.ys.x, raw.ys.x_hat, raw.y_end.cost), raw.num_steps, raw.result

    # the sensitivity ODE: state z and tangent s = dz/dtheta under one error control
    @jax.jit
    def augmented():
        sen = solve_sensitivity(loop, p0, {"gamma": jnp.where(sel, g0, 0.0)}, ts, max_steps=MAX_STEPS)
        end = jax.tree_util.tree_map(lambda a: a[-1], sen.dys)
        return quantities(sen.dys.u, sen.dys.x, sen.dys.x_hat, end.cost), sen.num_steps, sen.successful

    t0 = time.perf_counter()
    plain = jax.jit(solve)
    base, steps, status = plain(1.0)
    ad = jax.jit(jax.jacfwd(lambda th: solve(th)[0]))(1.0)
    fd = {h: jax.tree_util.tree_map(lambda a, b: (a - b) / (2 * h), plain(1.0 + h)[0], plain(1.0 - h)[0]) for h in (H, H_CHECK)}
    aug, aug_steps, aug_status = augmented()
    reached = bool(aug_status)   # None below where the sensitivity solve stopped before t1 (its rows there are inf)
    per = {}
    for name in base:
        per[name] = {"fd_self_consistency": _rel(fd[H_CHECK][name], fd[H][name]), "ad_vs_fd": _rel(ad[name], fd[H][name]),
                     "augmented_vs_fd": _rel(aug[name], fd[H][name]) if reached else None}
    err_u = np.linalg.norm(np.asarray(ad["u on the save grid"]) - np.asarray(fd[H]["u on the save grid"]), axis=1)
    k = int(np.argmax(err_u))
    worst = {"index": k, "t": float(ts[k]), "u": np.asarray(base["u on the save grid"][k]).tolist(),
             "ad": np.asarray(ad["u on the save grid"][k]).tolist(), "augmented": np.asarray(aug["u on the save grid"][k]).tolist(),
             "fd": np.asarray(fd[H]["u on the save grid"][k]).tolist()}
    everything = lambda d: np.concatenate([np.asarray(v).ravel() for v in d.values()])
    return {"example": example, "sets": list(sets), "t1": t1, "direction": direction_label(gamma_index), "steps": int(steps), "augmented_steps": int(aug_steps),
            "status_ok": bool(status == RunStatus.ok),
            "augmented_successful": bool(aug_status),
            "per_quantity": per, "ad_vs_fd": _rel(everything(ad), everything(fd[H])),
            "augmented_vs_fd": _rel(everything(aug), everything(fd[H])) if reached else None,
            "worst_u_point_of_ad": worst, "seconds": time.perf_counter() - t0}


def direction_label(gamma_index) -> str:
    if gamma_index is None:
        return "all gamma"
    return "gamma entries " + ", ".join(str(i) for i in gamma_index)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.tangent_error", description=__doc__.split("\n")[0])
    ap.add_argument("--example", default="ex1-feasible")
    ap.add_argument("--horizons", type=float, nargs="+", default=[1.0])
    ap.add_argument("--variants", type=int, nargs="+", default=list(range(len(VARIANTS))), help="indices into VARIANTS")
    ap.add_argument("--gamma-index", type=int, nargs="+", help="flat indices into gamma that theta scales (default: all)")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--merge", action="store_true", help="keep the other rows of an existing --out")
    a = ap.parse_args(argv)
    from benchmarks.common import code_provenance, machine_info
    from ctrljax.io import atomic_write_text

    for i in a.variants:
        if not 0 <= i < len(VARIANTS):
            ap.error(f"--variants: {i} is not an index into VARIANTS (0 to {len(VARIANTS) - 1})")
    rows, t0 = [], time.perf_counter()
    if a.merge and a.out.exists():
        rows = json.loads(a.out.read_text())["rows"]
    for i in a.variants:
        label, sets = VARIANTS[i]
        for t1 in a.horizons:
            r = measure(a.example, sets, t1, a.gamma_index)
            r["variant"] = label
            key = lambda x: (x["variant"], x["t1"], x.get("direction", "all gamma"))
            rows = [x for x in rows if key(x) != key(r)] + [r]
            rank = {v: k for k, (v, _) in enumerate(VARIANTS)}
            rows.sort(key=lambda x: (x.get("direction", "all gamma") != "all gamma", rank.get(x["variant"], len(rank)), x["t1"]))
            aug = "stopped before t1" if r["augmented_vs_fd"] is None else f"{r['augmented_vs_fd']:.1e}"
            print(f"{label}, {t1:g} s: AD vs FD {r['ad_vs_fd']:.1e}, sensitivity ODE vs FD {aug} "
                  f"({r['steps']:,} / {r['augmented_steps']:,} steps, {r['seconds']:.0f} s)", flush=True)
            atomic_write_text(a.out, json.dumps({
                "doc": __doc__, "h": H, "h_check": H_CHECK, "n_save": N_SAVE, "grid_power": GRID_POWER,
                "machine": machine_info(), "code": code_provenance(), "wall_s": time.perf_counter() - t0, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
