"""Does the gradient of a ready tuning config predict what a step of the tuner's size does, at 5 s
and at the paper's 20 s? (issue 16)

    python -m benchmarks.gradient_horizon [--configs sweeps/tune_ex2.toml sweeps/tune_ex1_feasible.toml]
                                          [--horizons 5 20] [--out benchmarks/results/gradient-horizon.json]
    python -m benchmarks.gradient_horizon --configs sweeps/tune_ex2.toml --horizons 20 --set D=3 --range D=2.75:3.3 \
        --direction-from benchmarks/results/gradient-horizon.json --out ...   # the same steps on another model

Per config and horizon, at the paper's gains (the tuner's first iterate) and on the config's own
model, trainable entries, training batch and adjoint: the objective J and its gradient g (exactly
the tuner's first ``value_and_grad``), then J at z0 +- h d along the unit vector d = -g/|g| for
h = 1e-1 (about the length of the tuner's first clipped Adam steps in z), 1e-2 and 1e-3. Two
independent estimates of the slope along d follow: -|g| from the AD gradient, and the central
difference (J(z0 + h d) - J(z0 - h d)) / 2h. Where the objective is smooth at the scale h the two
agree; the one-sided change J(z0 + h d) - J(z0) is what the tuner's step would do. Written after
the tuning loop's reverse-mode gradient was found wrong (its checkpoints were not sized): this is
the checkpointed gradient the loop now takes (docs/tuning.md, "Tuning on 20 s").
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from ctrljax import tuning as T  # noqa: E402
from ctrljax.io import atomic_write_text  # noqa: E402

from benchmarks.common import code_provenance, machine_info  # noqa: E402

STEPS = (1e-1, 1e-2, 1e-3)


def measure(config: str, t1: float, extra_set=(), direction=None, ranges=None) -> dict:
    """One row. ``extra_set``: --set strings appended to the config's model; ``ranges``: {name: [lo, hi]}
    replacing entries of its [scenarios.ranges]; ``direction``: a gradient (of an earlier row) whose
    -g/|g| replaces this row's own AD gradient, which is then not taken."""
    doc = T.parse_tune_config(config)
    doc["tune"].update(t1=t1, cma_evaluations=0)
    doc["tune"]["set"] = list(doc["tune"].get("set", [])) + list(extra_set)
    if ranges:
        doc.setdefault("scenarios", {}).setdefault("ranges", {}).update(ranges)
    prob = T.Problem(T.build_setup(doc))
    z0 = prob.reparam.init_z()
    t0 = time.perf_counter()
    prob.set_norm(prob.initial_norm(z0))
    if direction is None:
        aux, g = prob.value_and_grad(z0)
    else:
        aux, g = prob.objective(z0), np.asarray(direction, float)
    wall_grad = time.perf_counter() - t0
    gnorm = float(np.linalg.norm(g))
    d = -g / gnorm
    J0 = float(aux["J"])
    rows = []
    for h in STEPS:
        jp, jm = (float(prob.objective(z0 + s * h * d)["J"]) for s in (1.0, -1.0))
        rows.append(dict(h=h, J_plus=jp, J_minus=jm, slope_fd=(jp - jm) / (2 * h), change_of_step=jp - J0))
    names = [f"{t.name}[{int(np.unravel_index(i, t.shape)[0]) + 1}{''.join(f',{int(k) + 1}' for k in np.unravel_index(i, t.shape)[1:])}]"
             if t.shape else t.name for t in prob.reparam.trainables for i in t.index]
    big = int(np.argmax(np.abs(g)))
    return dict(config=config, t1=t1, extra_set=list(extra_set), ranges=dict(ranges or {}), direction_given=direction is not None, J=J0,
                grad_norm=None if direction is not None else gnorm, slope_ad=None if direction is not None else -gnorm,
                grad=g.tolist(), names=names,
                largest_entry=dict(name=names[big], value=float(g[big])),
                num_steps=np.asarray(aux["num_steps"]).tolist(), n_ok=int(np.sum(aux["ok"])),
                wall_s_gradient=wall_grad, steps=rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", nargs="+", default=["sweeps/tune_ex2.toml", "sweeps/tune_ex1_feasible.toml"])
    ap.add_argument("--horizons", type=float, nargs="+", default=[5.0, 20.0])
    ap.add_argument("--out", default="benchmarks/results/gradient-horizon.json")
    ap.add_argument("--set", nargs="+", default=[], metavar="NAME=VALUE", dest="extra_set",
                    help="append these to each config's model (e.g. D=2.5: a monotone hysteresis, README 'Where each burst starts')")
    ap.add_argument("--range", nargs="+", default=[], metavar="NAME=LO:HI", dest="ranges",
                    help="replace the config's [scenarios.ranges] entry NAME (the random scenarios' uniform range), e.g. "
                         "D=2.75:3.3 with --set D=3 for a monotone hysteresis on every scenario")
    ap.add_argument("--direction-from", type=Path, metavar="JSON",
                    help="an earlier results file of this script: step along its gradient of the same config and horizon "
                         "instead of taking a new AD gradient (central differences only)")
    a = ap.parse_args(argv)
    ranges = {}
    for item in a.ranges:
        name, _, span = item.partition("=")
        try:
            lo, hi = (float(x) for x in span.split(":"))
        except ValueError:
            ap.error(f"--range {item!r}: write NAME=LO:HI, e.g. D=2.75:3.3")
        ranges[name] = [lo, hi]
    given = {}
    if a.direction_from:
        given = {(r["config"], r["t1"]): r["grad"] for r in json.loads(a.direction_from.read_text())["rows"]}
        missing = [(c, t) for c in a.configs for t in a.horizons if (c, t) not in given]
        if missing:
            ap.error(f"--direction-from {a.direction_from}: no row for {missing}; run those configs and horizons there first")
    rows, t0 = [], time.perf_counter()
    for config in a.configs:
        for t1 in a.horizons:
            r = measure(config, t1, a.extra_set, given.get((config, t1)), ranges)
            rows.append(r)
            fd = ", ".join(f"h={s['h']:g}: {s['slope_fd']:.3g} (step {s['change_of_step']:+.3g})" for s in r["steps"])
            ad = f"{r['slope_ad']:.3g}" if r["slope_ad"] is not None else "not taken (given direction)"
            print(f"{config} t1={t1:g} s {' '.join(a.extra_set)}: J {r['J']:.4g}, AD slope {ad}; FD slope {fd}", flush=True)
            atomic_write_text(Path(a.out), json.dumps(dict(
                configs=a.configs, horizons=a.horizons, steps=list(STEPS), extra_set=a.extra_set, ranges=ranges,
                direction_from=str(a.direction_from) if a.direction_from else None, machine=machine_info(),
                code=code_provenance(), wall_s=time.perf_counter() - t0, rows=rows), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
