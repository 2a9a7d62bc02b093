"""Where max |u| is and which grid sees it (issue 16, item 4's "max |u| at most +10 %"):
``python -m benchmarks.u_peak``.

The tuning reports measured max |u| on a grid: ``ctrljax tune``'s tables on a uniform grid of
``metrics_n_save`` = 2001 points (10 ms apart over 20 s), ``benchmarks/tuning_budgets.py --check``
and the objective on the power-law save grid t1 (k/80)^2 (3.1 ms, 12.5 ms, ... at 20 s). Both
examples' control u peaks within microseconds (ex2) to tenths of a millisecond (ex1-feasible) after
t = 0 (the first controller outputs, before the observer, the filters and c_hat have moved), before
the first point after 0 of either grid. For the paper's gains and the tuned gains of the 20 s runs in
``benchmarks/results/`` (the validation scenarios of their config, over 20 s on the default model,
as ``ctrljax tune``'s final check), this records per scenario max |u| on

- ``uniform``: the uniform grid of 2001 points;
- ``save grid``: the objective's save grid (``n_save``, ``grid_power`` of the config);
- ``uniform + N start points``: the uniform grid with N geometric points over [1e-7, 1] s merged in
  (``ctrljax.tuning.with_start_points``: the report's grid since this benchmark, N = 400 by default,
  ``[objective] metrics_start_points``), for N = 100, 200, 400, 800;

all from one solve on the union of those grids (the config's solver, Tsit5 at rtol 1e-6), and a
**reference**: a second solve over [0, 10 ms] with another solver at tight tolerance (Dopri8, rtol
1e-10, atol 1e-12, dt0 1e-8) saved every 0.5 us. The largest |u| after 10 ms (on the union grid) is
recorded too, to show where the peak is.

Writes ``benchmarks/results/u-peak.json`` (table ``u-peak`` in docs/tuning.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
OUT = RESULTS / "u-peak.json"
START_POINTS = (100, 200, 400, 800)
#: the reference: [0, T_REF] every DT_REF, on another solver at tight tolerance
T_REF, DT_REF = 0.01, 5e-7
REFERENCE_SOLVER = dict(solver="dopri8", rtol=1e-10, atol=1e-12, dt0=1e-8)
#: (example label, config, tuned parameter sets: (label, results file, how to read it))
SOURCES = (
    ("ex1-feasible", "sweeps/tune_ex1_feasible.toml", (
        ("ctrljax tune, stop 42", "tune-ex1-20s-reverse/metrics.json", "tune"),
        ("ISE objective (tune_ex1_ise.toml)", "tune-ex1-20s-ise/metrics.json", "tune"),
    )),
    ("ex2", "sweeps/tune_ex2.toml", (
        ("ctrljax tune, stop 42", "tune-ex2-20s-reverse/metrics.json", "tune"),
        ("20 s budgets (stop 43)", "tuning-budgets-ex2-20s.json", "budgets"),
        ("ISE objective (tune_ex2_ise.toml)", "tune-ex2-20s-ise/metrics.json", "tune"),
    )),
)


def _param_sets(label: str, path: Path, kind: str) -> list:
    """(label, params) of a results file: a ``ctrljax tune`` run's tuned parameters or every run of a
    ``tuning_budgets`` file; none where the file is missing."""
    if not path.exists():
        return []
    doc = json.loads(path.read_text())
    source = str(path.relative_to(RESULTS))
    if kind == "tune":
        return [(label, doc["validation"]["after"]["params"], source)]
    return [(f"{label}: {r['method']}, seed {r['seed']}", r["params"], source) for r in doc["runs"]]


def _max_abs_u(prob, z, ts):
    """Per scenario: |u| (max over the outputs) at every point of ``ts``, and the statuses."""
    import jax
    import jax.numpy as jnp

    from ctrljax.tuning.report import _params_batch, _report_batch

    raw, _, _, _ = jax.tree_util.tree_map(np.asarray, _report_batch(prob.loop, _params_batch(prob, z, "val"), jnp.asarray(ts)))
    absu = np.abs(raw.ys.u).reshape(raw.ys.u.shape[0], raw.ys.u.shape[1], -1).max(axis=2)
    return absu, raw


def grids(t1: float, n_save: int, power: float, n_uniform: int) -> tuple[np.ndarray, dict]:
    """The union grid and, per named grid, the indices of its points in the union."""
    from ctrljax.tuning import with_start_points

    uniform = np.linspace(0.0, t1, n_uniform)
    named = {"uniform": uniform, "save grid": t1 * np.linspace(0.0, 1.0, n_save) ** power}
    for n in START_POINTS:
        named[f"uniform + {n} start points"] = with_start_points(uniform, n, t1)
    union = np.unique(np.concatenate(list(named.values())))
    return union, {k: np.searchsorted(union, np.unique(v)) for k, v in named.items()}


def measure(example: str, config: str, sets: list, t1: float = 20.0) -> dict:
    import ctrljax.tuning as T
    from benchmarks.tuning_budgets import flat_values
    from ctrljax.status import STATUS_NAMES

    from ctrljax.tuning.report import check_doc

    base = T.build_setup(T.parse_tune_config(ROOT / config))   # as ctrljax tune's final check runs it
    doc = check_doc(base, t1=t1)
    setup = T.build_setup(doc)
    prob = T.Problem(setup)
    ref_prob = T.Problem(T.build_setup(check_doc(base, t1=T_REF, n_save=2, **REFERENCE_SOLVER)))
    union, idx = grids(t1, setup.cfg.options.n_save, setup.objective["grid_power"], setup.objective["metrics_n_save"])
    ts_ref = np.linspace(0.0, T_REF, int(round(T_REF / DT_REF)) + 1)
    late = union > T_REF
    rows = []
    for label, params, source in [("paper gains", None, None)] + sets:
        t0 = time.perf_counter()
        z = setup.reparam.init_z() if params is None else setup.reparam.to_z(flat_values(setup.reparam, params))
        absu, raw = _max_abs_u(prob, z, union)
        absu_ref, raw_ref = _max_abs_u(ref_prob, z, ts_ref)
        k = np.argmax(absu, axis=1)
        rows.append(dict(
            label=label,
            source=source,
            status=[STATUS_NAMES[int(s)] for s in raw.status],
            reference_status=[STATUS_NAMES[int(s)] for s in raw_ref.status],
            max_abs_u={g: absu[:, i].max(axis=1).tolist() for g, i in idx.items()},
            union_max_abs_u=absu.max(axis=1).tolist(),
            peak_t=union[k].tolist(),
            reference_max_abs_u=absu_ref.max(axis=1).tolist(),
            reference_peak_t=ts_ref[np.argmax(absu_ref, axis=1)].tolist(),
            max_abs_u_after_t_ref=absu[:, late].max(axis=1).tolist(),
            wall_s=time.perf_counter() - t0,
        ))
        ref = np.asarray(rows[-1]["reference_max_abs_u"])
        print(f"{example}, {label}: reference max |u| {np.round(ref, 1)}, uniform {np.round(rows[-1]['max_abs_u']['uniform'], 1)}, "
              f"after {T_REF * 1e3:g} ms {np.round(rows[-1]['max_abs_u_after_t_ref'], 1)} ({rows[-1]['wall_s']:.0f} s)", flush=True)
    return dict(example=example, config=config, t1=t1, model_set=doc["tune"]["set"], n_uniform=setup.objective["metrics_n_save"],
                n_save=setup.cfg.options.n_save, grid_power=setup.objective["grid_power"], rows=rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--t1", type=float, default=20.0, help="horizon of the main solve (the ready configs' check: 20)")
    a = ap.parse_args(argv)
    from benchmarks.common import code_provenance, machine_info
    from ctrljax.io import atomic_write_text

    t0 = time.perf_counter()
    res = dict(doc=__doc__, start_points=list(START_POINTS), t_ref=T_REF, dt_ref=DT_REF, reference_solver=REFERENCE_SOLVER,
               machine=machine_info(), code=code_provenance(), examples=[])
    for example, config, sources in SOURCES:
        sets = [s for label, f, kind in sources for s in _param_sets(label, RESULTS / f, kind)]
        res["examples"].append(dict(measure(example, config, sets, a.t1), sources=[f for _, f, _ in sources if (RESULTS / f).exists()]))
    res["wall_s"] = time.perf_counter() - t0
    atomic_write_text(Path(a.out), json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
