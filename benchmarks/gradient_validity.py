"""Is the gradient through the solve the gradient of the objective? AD against central differences
by horizon and by model variant (issue 16).

    python -m benchmarks.gradient_validity [--horizons 0.1 0.3 1.0] [--out benchmarks/results/gradient-validity.json]

The tuning objective of ``sweeps/tune_ex1_feasible.toml`` (its weights), one nominal training
scenario, the four step gains ``gamma`` trainable, the example's solver at its tolerances. Per
variant and horizon: the gradient in z by ``jax.jacfwd`` through ``diffrax.ForwardMode`` and by
``jax.grad`` through ``RecursiveCheckpointAdjoint`` (with diffrax's default checkpoints, whose backward
pass recomputes the steps between them, and with one checkpoint per step, the tuner's default), and
central differences of the same compiled
objective at two steps h (1e-3, 1e-4 in z). FD at the two steps agreeing says the objective is smooth
at that scale and FD is the reference; AD disagreeing with it then says the discretised derivative
misses something the objective's true derivative has. The variants isolate the causes: the rate form
(2) of the hysteresis instead of the closed form (3), the linear gain of LF-PPC instead of the
nonlinear gain (19), c_hat fixed instead of adapted, and the smooth joint of the gain
(``gain_joint = "smooth"``, ``ctrljax.gain``). ``--merge`` keeps the rows of an existing ``--out``
that this run does not redo (longer horizons for a few variants); each row records the code that
measured it (``code``, ``benchmarks.common.code_provenance``), the file the code of its last run.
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

#: (label, --set overrides): the default and the variants that remove one non-smooth piece each
VARIANTS = (
    ("default (closed form (3), gain (19), c_hat funnel-balance)", []),
    ("rate form (2)", ["hysteresis=rate"]),
    ("rate form (2), c_hat fixed at c", ["hysteresis=rate", "c_hat_law=fixed", "c_hat0=5"]),
    ("rate form (2), linear gain (LF-PPC)", ["hysteresis=rate", "controller=lf-ppc"]),
    ("closed form (3), linear gain (LF-PPC), c_hat fixed at c", ["controller=lf-ppc", "c_hat_law=fixed", "c_hat0=5"]),
    ("closed form (3), smooth joint", ["gain_joint=smooth"]),
    ("rate form (2), smooth joint", ["hysteresis=rate", "gain_joint=smooth"]),
)
#: rows are kept in the order of VARIANTS, then by horizon
RANK = {label: k for k, (label, _) in enumerate(VARIANTS)}
STEPS = (1e-3, 1e-4)


def _doc(config: str, t1: float, sets: list, adjoint: str) -> dict:
    doc = T.parse_tune_config(config)
    doc["tune"].update(t1=t1, cma_evaluations=0, set=list(sets), adjoint=adjoint)
    doc["trainable"] = {"gamma": {"lower": 0.1, "upper": 20.0}}
    doc["scenarios"].update(n_train=0, n_val=1)
    return doc


def _rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-300))


def measure(config: str, t1: float, sets: list) -> dict:
    grads, J = {}, {}
    # "reverse": diffrax's default checkpoints (the backward pass recomputes steps between them; the tuner
    # before it sized them); "reverse-every-step": the tuner's reverse mode, one checkpoint per step
    for label in ("forward", "reverse", "reverse-every-step"):
        prob = T.Problem(T.build_setup(_doc(config, t1, sets, label.split("-")[0])))
        prob.auto_checkpoints = label != "reverse"
        z0 = prob.reparam.init_z()
        prob.set_norm(prob.initial_norm(z0))
        steps = prob.steps_seen
        aux, g = prob.value_and_grad(z0)
        grads[label], J[label] = g, float(aux["J"])
    fd = {h: T.central_differences(prob, z0, h) for h in STEPS}
    J_plain = float(prob.objective(z0)["J"])
    ref = fd[STEPS[0]]
    return dict(
        t1=t1, sets=sets,
        grad_forward=grads["forward"].tolist(), grad_reverse=grads["reverse"].tolist(),
        grad_reverse_every_step=grads["reverse-every-step"].tolist(), num_steps=steps,
        **{f"fd_h{h:g}": fd[h].tolist() for h in STEPS},
        fd_self_consistency=_rel(fd[STEPS[1]], ref),
        forward_vs_fd=_rel(grads["forward"], ref), reverse_vs_fd=_rel(grads["reverse"], ref),
        reverse_every_step_vs_fd=_rel(grads["reverse-every-step"], ref),
        forward_vs_reverse=_rel(grads["forward"], grads["reverse"]),
        # the same objective value from three compiled programs (objective alone, in jacfwd, in grad)
        objective_spread=float(max(J_plain, *J.values()) / min(J_plain, *J.values()) - 1.0),
        objective_values=dict(plain=J_plain, **J),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="sweeps/tune_ex1_feasible.toml")
    ap.add_argument("--horizons", type=float, nargs="+", default=[0.1, 0.3, 1.0])
    ap.add_argument("--variants", type=int, nargs="+", default=list(range(len(VARIANTS))), help="indices into VARIANTS")
    ap.add_argument("--out", default="benchmarks/results/gradient-validity.json")
    ap.add_argument("--merge", action="store_true", help="keep the other rows of an existing --out")
    a = ap.parse_args(argv)
    rows, t0 = [], time.perf_counter()
    if a.merge and Path(a.out).exists():
        rows = json.loads(Path(a.out).read_text())["rows"]
    for i in a.variants:
        label, sets = VARIANTS[i]
        for t1 in a.horizons:
            r = measure(a.config, t1, sets)
            r["variant"] = label
            r["code"] = code_provenance()
            rows = [x for x in rows if (x["variant"], x["t1"]) != (label, t1)] + [r]
            rows.sort(key=lambda x: (RANK.get(x["variant"], len(RANK)), x["t1"]))
            print(f"{label}, t1 = {t1:g} s: |AD-FD|/|FD| forward {r['forward_vs_fd']:.2e} reverse {r['reverse_vs_fd']:.2e} "
                  f"reverse, every step checkpointed {r['reverse_every_step_vs_fd']:.2e}; "
                  f"FD h={STEPS[0]:g} vs {STEPS[1]:g} {r['fd_self_consistency']:.2e}", flush=True)
            atomic_write_text(Path(a.out), json.dumps(dict(
                config=a.config, steps=list(STEPS), machine=machine_info(), code=code_provenance(), wall_s=time.perf_counter() - t0,
                note="relative errors are ||a - b|| / ||b|| over the 4 gamma entries; FD at the first step is the reference",
                rows=rows), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
