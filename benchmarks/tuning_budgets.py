"""Gradient tuner vs CMA-ES at equal simulation budgets, over seeds (issue 16).

    python -m benchmarks.tuning_budgets --config sweeps/tune_ex2.toml --seeds 0 1 2 \\
        --budget 1000 --gradient-budget 200 --starts init multistart cma

For each seed it runs CMA-ES (the baseline of ``ctrljax tune``) up to ``--budget`` simulations and
the gradient tuner (``ctrljax.tune``) with each ``[tune] start`` of ``--starts`` and each
``[tune] optimizer`` of ``--optimizers`` (Adam; L-BFGS, whose every line-search trial is counted) up to
``--gradient-budget`` search simulations (exploration included), all on the config's objective,
parametrisation, training and validation batches; the seed sets the tuners' randomness (Sobol
scramble, CMA-ES sampling), not the scenarios, so every run optimises the same function. A
"simulation" is one training-scenario solve; a gradient over B scenarios counts B (its wall time is
reported next to it). Each run's anytime curve is the best validation objective among its validated
iterates that cost at most s simulations; the summary gives, per budget, the median and the range
across seeds, the per-seed verdict of the issue's target (gradient at <= 200 simulations vs CMA-ES at
1000), and the validation metrics (ISE_normalised, max |u|) of each run's final parameters against
the config's initial (paper) gains. Writes ``--out`` (JSON) and the figure next to it (PNG).
``--t1`` overrides the config's horizon (for a quick look; the ready configs hold the measured one).
``--merge`` adds this call's runs to an existing ``--out`` of the same config (by file name), horizon
and budgets, replacing only the (tuner, seed) pairs it redoes: seeds can be added one session at a
time (``--starts`` with no value runs CMA-ES only). ``start = "init"`` draws nothing, so its one run
stands for every seed in the verdict. ``--combine A.json B.json ...`` runs nothing: it pools the runs
of result files written by separate processes (seeds run side by side, each to its own ``--out``)
into ``--out`` (its ``wall_s`` the sum of theirs), under the same checks as ``--merge``; a (tuner,
seed) pair in two files is an error. ``--work DIR`` checkpoints every CMA-ES run after each generation
(``DIR/cma-seedS/cma_checkpoint.pkl``) and resumes it from there on the next call with the same
``--work``, so a killed call loses at most one generation of a long baseline. ``--check`` runs no tuner:
it adds ``ctrljax tune``'s final check (the validation scenarios on ``[tune] check_t1`` and
``check_set``, e.g. 20 s on the default model, each run's parameters against the paper's gains) to
every run in ``--out`` that has none (with the code that computed it and its wall time; the checks
travel with the runs through ``--combine`` and ``--merge``); ``--check --recheck`` redoes every run's.
Its max |u| is on the report's grid, which includes the control peak of the first microseconds
(``metrics_start_points``; benchmarks/u_peak.py). ``--import-tune CONFIG DIR`` (repeatable) runs nothing
either: it adds the gradient path and the CMA-ES baseline of a finished ``ctrljax tune CONFIG --out DIR``
to ``--out`` (with ``--combine`` files, or ``--out``'s own runs when it exists), as runs of this
script: the gradient tuner's validated iterates by search simulations (its exploration included), the
baseline's validated best by simulations, the run's final check where it has one (its validation
report is on ``ctrljax tune``'s metrics grid, not the save grid of this script's: not carried). CONFIG must pose
the same search problem as ``--config`` (example, model, horizon, tolerances, trainables, objective,
scenarios); its start, optimiser, iterations and baseline size may differ (a baseline shorter than
``--budget`` is left out, said on stdout: the file compares CMA-ES at ``--budget`` simulations).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import ctrljax  # noqa: E402
from ctrljax import tuning as T  # noqa: E402
from ctrljax.io import atomic_write_text  # noqa: E402
from ctrljax.tuning.report import _before_after, _jsonable, gradient_curves, long_check  # noqa: E402

from benchmarks.common import code_provenance, machine_info  # noqa: E402


def method_name(start: str, optimizer: str = "adam") -> str:
    """The tuner's name in the results: ``gradient (START)`` for Adam, ``gradient (START, lbfgs)``."""
    return f"gradient ({start})" if optimizer == "adam" else f"gradient ({start}, {optimizer})"


#: tuners whose run does not depend on the seed: any optimizer from the paper's gains (``[tune] start = "init"``)
#: or from given values (``"values"``); the multistart's Sobol points and the CMA-ES exploration are drawn from it
SEED_FREE = tuple(method_name(start, op) for start in ("init", "values") for op in T.OPTIMIZERS)


def anytime(points, budget):
    """Best objective among ``points`` (sims, objective) that cost at most ``budget`` (None: none)."""
    vals = [f for s, f in points if s <= budget and f is not None and math.isfinite(f)]
    return min(vals) if vals else None


def _validation(metrics: dict) -> dict:
    """ISE_normalised and max |u| of the validation report, before/after and the change in %."""
    out = {}
    for key in ("ISE_normalised", "max_abs_u"):
        b, a = metrics["before"].get(key), metrics["after"].get(key)
        out[key] = dict(before=b, after=a, change_pct=None if not b else 100.0 * (a / b - 1.0))
    out["after_all_ok"] = metrics["after"].get("all_ok")
    out["metrics_grid"] = metrics["before"].get("metrics_grid")
    return out


def _problem(doc: dict, seed: int):
    """The config's setup for ``seed``, its Problem normalised at the initial (paper) gains, and those gains' z."""
    d = copy.deepcopy(doc)
    d["tune"]["seed"] = seed
    setup = T.build_setup(d)
    prob = T.Problem(setup)
    z0 = setup.reparam.init_z()
    prob.set_norm(prob.initial_norm(z0))
    return setup, prob, z0


def run_cma(doc: dict, seed: int, budget: int, work: Path | None = None) -> dict:
    """CMA-ES for ``seed`` up to ``budget`` simulations; with ``work``, checkpointed every generation in
    ``work/cma-seed{seed}/`` and resumed from there when a checkpoint of the same baseline is present."""
    setup, prob, z0 = _problem(doc, seed)
    prob.n_sims = 0
    b = prob.batch_size("train")
    settings = setup.settings
    if budget < settings.cma_popsize * b:
        raise SystemExit(f"--budget {budget}: one CMA-ES generation costs cma_popsize x training scenarios = "
                         f"{settings.cma_popsize} x {b} = {settings.cma_popsize * b} simulations; give at least that")
    folder = None
    if work is not None:
        folder = Path(work) / f"cma-seed{seed}"
        folder.mkdir(parents=True, exist_ok=True)
    # progress bars (stderr): a run at 20 s takes an hour or more
    res = T.cma_baseline(prob, z0, settings, folder, progress=True, evaluations=int(budget // b), resume=folder is not None)
    wall = res["wall_s"]   # the baseline's own time, its generations before a resume included
    point, z, params = cma_point(res)
    val = _before_after(prob, z0, np.asarray(z), dense=False)
    curve = [(r["n_sims"], r["val_objective"]) for r in res["history"] if "val_objective" in r]
    out = dict(method="cma-es", seed=seed, curve=curve, wall_s=wall, sims=res["n_sims"], params=params, point=point,
               train_best_params=res["params"], validation=_validation(val["validation"]))
    if res.get("val_best_note"):
        out["point_note"] = res["val_best_note"]
    return out


def cma_point(res: dict) -> tuple:
    """The point a CMA-ES run reports: its best *validated* point (the curve's minimum, the rule by which
    the gradient tuner keeps its parameters) where the baseline recorded it, else its best training point
    (baselines run before it kept its validated points; on ex2 at 1,000 that point over-fits the training
    scenarios). Returns (which, z, params)."""
    if res.get("val_best_params") is not None:
        return "validated best", res["val_best_z"], res["val_best_params"]
    return "best training", res["best_z"], res["params"]


def run_gradient(doc: dict, seed: int, start: str, budget: int, optimizer: str = "adam") -> dict:
    d = copy.deepcopy(doc)
    t = d["tune"]
    t.update(seed=seed, start=start, cma_evaluations=0, optimizer=optimizer)
    setup = T.build_setup(d)
    b = len(setup.train_labels)
    s = setup.settings
    explore = {"init": 0, "multistart": s.starts * b, "cma": s.explore_evaluations * b, "values": b}[start]
    if explore >= budget:
        raise SystemExit(f"--gradient-budget {budget}: the {start} exploration alone costs {explore} simulations; "
                         f"raise the budget or lower starts / explore_evaluations in the config")
    # one gradient per Adam iteration; an L-BFGS iteration costs at least one (its line-search trials),
    # so it may spend more than the budget: the curve counts only the iterates found within it
    t["iterations"] = int((budget - explore) // b)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res = ctrljax.tune(d, Path(tmp) / "run", progress=True, figures=False, baseline=False)
    wall = time.perf_counter() - t0
    _, val_curve = gradient_curves(res.history)
    keep = ("iteration", "objective", "val_objective", "grad_norm", "search_sims", "linesearch_trials", "step_length", "direction", "event")
    steps = [{k: r[k] for k in keep if k in r} for r in res.history if "objective" in r]   # the path, for reading the run
    return dict(method=method_name(start, optimizer), seed=seed, curve=val_curve, steps=steps, wall_s=wall, stop_reason=res.stop_reason,
                sims=max(s for s, _ in val_curve), params={k: np.asarray(v).tolist() for k, v in res.params.items()},
                validation=_validation(res.metrics["validation"]), iterations=t["iterations"])


def flat_values(reparam, params: dict) -> np.ndarray:
    """The flat trainable values of a run's ``params``: CMA-ES records the trainable entries of each
    name (``Reparam.value_lists``), the gradient tuner the whole arrays (``TuneResult.params``)."""
    flat = []
    for t in reparam.trainables:
        v = np.ravel(np.asarray(params[t.name], dtype=np.float64))
        flat.append(v if v.size == len(t.index) else v[list(t.index)])
    return np.concatenate(flat)


#: what a run's final check keeps of each side (``final_check``, and ``_check_of`` for imported runs)
CHECK_KEEP = ("objective", "ISE_normalised", "control_energy", "max_abs_u", "max_v_variation_rate", "all_ok")

#: the parts of a tuning config that define the function a tuner minimises (``--import-tune`` checks them)
PROBLEM_KEYS = dict(tune=("example", "controller", "set", "t1", "n_save", "rtol", "atol", "max_steps", "solver", "adjoint"),
                    sections=("trainable", "objective", "scenarios"))


def _same_problem(doc: dict, other: dict, where: str) -> None:
    for key in PROBLEM_KEYS["tune"]:
        if doc["tune"].get(key) != other["tune"].get(key):
            raise SystemExit(f"--import-tune {where}: [tune] {key} = {other['tune'].get(key)!r}, --config has "
                             f"{doc['tune'].get(key)!r}: not the same search problem; pool only runs of one objective")
    for sec in PROBLEM_KEYS["sections"]:
        if doc.get(sec) != other.get(sec):
            raise SystemExit(f"--import-tune {where}: its [{sec}] differs from --config's: not the same search problem")


def _check_of(metrics: dict) -> dict | None:
    """A ``ctrljax tune`` run's final check in this script's form (``final_check``), None if it has none."""
    chk = metrics.get("check")
    if not chk:
        return None
    return dict(t1=chk["t1"], set=chk["set"], change=chk["change"], metrics_grid=chk["before"]["metrics_grid"],
                code=metrics.get("code"), **{side: {k: chk[side].get(k) for k in CHECK_KEEP} for side in ("before", "after")})


def imported_runs(doc: dict, config: str, folder: str) -> list:
    """The runs of the finished ``ctrljax tune CONFIG --out FOLDER``: its gradient path and, where it ran
    one, its CMA-ES baseline, in this script's run format (``--import-tune``)."""
    import tomllib

    other, d = T.parse_tune_config(config), Path(folder)
    _same_problem(doc, other, f"{config} {folder}")
    try:
        metrics = json.loads((d / "metrics.json").read_text())
        history = json.loads((d / "history.json").read_text())
        tuned = tomllib.loads((d / "tuned.toml").read_text())["tuned"]
    except (OSError, ValueError, KeyError) as err:
        raise SystemExit(f"--import-tune {folder}: not a finished `ctrljax tune` output ({err}); give the --out of a completed run") from None
    t = other["tune"]
    seed = int(t.get("seed", 0))
    _, curve = gradient_curves(history)
    names = [tr.name for tr in T.build_setup(other).reparam.trainables]
    grad = dict(method=method_name(t.get("start", "init"), t.get("optimizer", "adam")), seed=seed, curve=curve,
                wall_s=metrics.get("wall_s_gradient"), sims=max(sm for sm, _ in curve), stop_reason=metrics.get("stop_reason"),
                # validation None: ctrljax tune's report is on its metrics grid, this script's on the save grid
                params={k: tuned[k] for k in names}, validation=None, imported_from=dict(config=str(config), folder=folder))
    chk = _check_of(metrics)
    if chk is not None:
        grad["check"] = chk
    runs = [grad]
    cma_file = d / "cma_history.json"
    if cma_file.exists():
        cma = json.loads(cma_file.read_text())
        point, _, params = cma_point(cma)
        runs.append(dict(method="cma-es", seed=seed, curve=[(r["n_sims"], r["val_objective"]) for r in cma["history"] if "val_objective" in r],
                         wall_s=cma.get("wall_s"), sims=cma["n_sims"], params=params, point=point, validation=None,
                         imported_from=dict(config=str(config), folder=folder)))
    return runs


def reaching_budget(runs: list, budget: int) -> tuple:
    """``runs`` split into those this file compares and the CMA-ES runs shorter than its CMA-ES ``budget``
    (an imported baseline of 192 simulations is no CMA-ES run at 1,000); gradient runs are all kept."""
    short = [r for r in runs if r["method"] == "cma-es" and r["sims"] < budget]
    return [r for r in runs if r not in short], short


def final_check(doc: dict, run: dict) -> dict:
    """``ctrljax tune``'s final check for one run's parameters: the validation scenarios again on
    ``[tune] check_t1`` and ``check_set`` (the ready configs: 20 s on the default model), the run's
    parameters against the config's initial (paper) gains; the changes in % and whether every scenario
    ended ok, with the largest TV/s of v. max |u| on the report's grid (``long_check``'s dense grid: uniform
    with the control peak's start points, ``metrics_start_points``), not on the save grid, which misses
    the peak (benchmarks/u_peak.py)."""
    if float(doc["tune"].get("check_t1", 0.0)) <= 0:
        raise SystemExit("--check: the config has [tune] check_t1 = 0; give check_t1 > 0 (e.g. 20.0) to check on")
    setup, prob, z0 = _problem(doc, run["seed"])
    chk = long_check(setup, z0, setup.reparam.to_z(flat_values(setup.reparam, run["params"])), prob.norm)
    return dict(t1=chk["t1"], set=chk["set"], change=chk["change"], metrics_grid=chk["before"]["metrics_grid"],
                **{side: {k: chk[side][k] for k in CHECK_KEEP} for side in ("before", "after")})


def summarise(runs: list, budgets: list, gradient_budget: int, budget: int) -> dict:
    methods = sorted({r["method"] for r in runs})
    table = {}
    for m in methods:
        rs = [r for r in runs if r["method"] == m]
        rows = {}
        for bud in budgets:
            v = [anytime(r["curve"], bud) for r in rs]
            v = [x for x in v if x is not None]
            rows[str(bud)] = dict(median=float(np.median(v)) if v else None, min=min(v) if v else None,
                                  max=max(v) if v else None, n=len(v))
        table[m] = rows
    runs = sorted(runs, key=lambda r: r["seed"])   # the verdicts list the seeds in order, whatever order the files pooled them
    cma = {r["seed"]: anytime(r["curve"], budget) for r in runs if r["method"] == "cma-es"}
    verdicts = {}
    for m in methods:
        if m == "cma-es":
            continue
        per_seed = {r["seed"]: anytime(r["curve"], gradient_budget) for r in runs if r["method"] == m}
        note = None
        if m in SEED_FREE and len(per_seed) == 1 and cma:
            # start = "init" draws nothing (the seed feeds only CMA-ES and the Sobol starts): its one
            # run is what every seed would give, so it is compared with each CMA-ES seed
            only = next(iter(per_seed.values()))
            per_seed = {sd: only for sd in cma}
            note = "seed-independent: one run, compared with every CMA-ES seed"
        beats = {s: (g is not None and cma.get(s) is not None and g <= cma[s]) for s, g in per_seed.items()}
        verdicts[m] = dict(per_seed=per_seed, cma_at_budget=cma, beats_cma_per_seed=beats, all_seeds=all(beats.values()), note=note)
    return dict(table=table, target=verdicts, seed_free=[m for m in methods if m in SEED_FREE])


def plot(runs: list, path: Path, title: str) -> None:
    from ctrljax.plots import new_figure, save_figure

    fig, ax = new_figure(figsize=(7.5, 4.5), layout="tight")
    for m in sorted({r["method"] for r in runs}):
        rs = [r for r in runs if r["method"] == m]
        grid = np.unique(np.concatenate([[s for s, _ in r["curve"]] for r in rs]))
        vals = np.array([[anytime(r["curve"], s) if anytime(r["curve"], s) is not None else np.nan for s in grid] for r in rs])
        med = np.nanmedian(vals, axis=0)
        line, = ax.step(grid, med, where="post", label=f"{m}: median of {len(rs)} seeds")
        ax.fill_between(grid, np.nanmin(vals, axis=0), np.nanmax(vals, axis=0), step="post", alpha=0.2, color=line.get_color())
    ax.set_xscale("log")
    ax.set_xlabel("simulations spent on the search (training-scenario solves)")
    ax.set_ylabel("best validation objective so far")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def _compatible(path: Path, flag: str, a, doc: dict) -> dict:
    """The result file at ``path`` if it has this call's config (by file name), horizon and budgets: the
    CMA-ES budget where the file has CMA-ES runs, the gradient budget where it has gradient runs (a file of
    the gradient tuner alone, run with ``--budget 0``, pools with CMA-ES runs of any budget)."""
    if not path.exists():
        raise SystemExit(f"{flag}: {path} does not exist; give result files written by this script")
    old = json.loads(path.read_text())
    # the config by file name: a result may have been made from a copy of the ready config elsewhere
    have = dict(old, config=Path(old.get("config") or "").name)
    methods = {r["method"] for r in old.get("runs", [])}
    keys = [("config", Path(a.config).name), ("t1", doc["tune"].get("t1"))]
    keys += [("budget", a.budget)] if "cma-es" in methods or not methods else []
    keys += [("gradient_budget", a.gradient_budget)] if methods - {"cma-es"} or not methods else []
    for key, want in keys:
        if have.get(key) != want:
            raise SystemExit(f"{flag}: {path} has {key}={have.get(key)!r}, this call {want!r}; use another --out")
    return old


def _pooled_code(codes: list):
    """The code of pooled result files: theirs if they all agree, else each file's commit (None: not recorded)."""
    if codes and all(c == codes[0] for c in codes):
        return codes[0]
    known = [c for c in codes if c]
    return None if not known else dict(commit="; ".join(c.get("commit") or "?" for c in known),
                                       ctrljax_commit=None, ctrljax_dirty=any(c.get("ctrljax_dirty") for c in known))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--budget", type=int, default=1000, help="CMA-ES simulations (0: no CMA-ES run)")
    ap.add_argument("--gradient-budget", type=int, default=200, help="gradient tuner search simulations")
    ap.add_argument("--budgets", type=int, nargs="+", default=[100, 200, 500, 1000], help="rows of the summary")
    ap.add_argument("--starts", nargs="*", default=["init", "multistart", "cma"], choices=T.START_METHODS,
                    help="gradient starts to run (none: CMA-ES only)")
    ap.add_argument("--optimizers", nargs="+", default=["adam"], choices=T.OPTIMIZERS,
                    help="[tune] optimizer of the gradient runs (each with every start)")
    ap.add_argument("--t1", type=float, default=None)
    ap.add_argument("--work", default=None, metavar="DIR",
                    help="checkpoint each CMA-ES run in DIR/cma-seedS/ and resume it from there (a killed run loses at most a generation)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--merge", action="store_true",
                    help="keep the runs already in --out (same config, horizon and budgets) that this call does not redo")
    ap.add_argument("--check", action="store_true",
                    help="run nothing else: add the config's final check (check_t1, check_set) to each run in --out that has none")
    ap.add_argument("--recheck", action="store_true",
                    help="with --check: redo the check of every run, also of those that have one (e.g. one made on a grid "
                         "that missed the control peak, before metrics_start_points)")
    ap.add_argument("--combine", nargs="+", metavar="JSON", default=None,
                    help="run nothing: pool the runs of these result files (same config, horizon and budgets) into --out")
    ap.add_argument("--import-tune", nargs=2, action="append", metavar=("CONFIG", "DIR"), default=None,
                    help="run nothing: add the gradient path and CMA-ES baseline of a finished `ctrljax tune CONFIG --out DIR` "
                         "(the same search problem as --config) to --out; repeatable")
    a = ap.parse_args(argv)
    if a.recheck and not a.check:
        raise SystemExit("--recheck: redoes the checks of --check; give --check --recheck")
    doc = T.parse_tune_config(a.config)
    if a.t1 is not None:
        doc["tune"]["t1"] = a.t1
    out = Path(a.out)
    runs, t0, seeds, wall0 = [], time.perf_counter(), list(a.seeds), 0.0
    codes = []   # --combine / --import-tune: the code of each pooled file (the runs' code, not this call's)
    pooled = bool(a.combine or a.import_tune)   # runs nothing: pools earlier results
    if a.combine or a.import_tune:
        runs, seeds = [], []
        if a.import_tune and not a.combine and out.exists():
            a.combine = [str(out)]      # add to --out's own runs
        for path in a.combine or []:
            old = _compatible(Path(path), "--combine", a, doc)
            pairs = {(r["method"], r["seed"]) for r in runs}
            twice = sorted(p for p in ((r["method"], r["seed"]) for r in old["runs"]) if p in pairs)
            if twice:
                raise SystemExit(f"--combine: {path} repeats the runs {twice} of an earlier file; combine each once")
            runs += old["runs"]
            seeds = sorted(set(seeds) | set(old["seeds"]))
            wall0 += float(old.get("wall_s") or 0.0)
            codes.append(old.get("code"))
        for config, folder in a.import_tune or []:
            new, short = reaching_budget(imported_runs(doc, config, folder), a.budget)
            for r in short:
                print(f"--import-tune {folder}: its CMA-ES baseline ({r['sims']} simulations, seed {r['seed']}) is left out: "
                      f"this file's CMA-ES runs go to --budget {a.budget}", flush=True)
            pairs = {(r["method"], r["seed"]) for r in runs}
            twice = sorted((r["method"], r["seed"]) for r in new if (r["method"], r["seed"]) in pairs)
            if twice:
                raise SystemExit(f"--import-tune {folder}: its runs {twice} are already pooled; import each once")
            runs += new
            seeds = sorted(set(seeds) | {r["seed"] for r in new})
            wall0 += sum(float(r.get("wall_s") or 0.0) for r in new)
            codes.append(json.loads((Path(folder) / "metrics.json").read_text()).get("code"))
    elif a.check:
        if not out.exists():
            raise SystemExit(f"--check: {out} does not exist; give the --out of an earlier run of this script")
        old = json.loads(out.read_text())
        if Path(old.get("config") or "").name != Path(a.config).name:
            raise SystemExit(f"--check: {out} was made with {old.get('config')!r}, not {a.config!r}")
        for r in old["runs"]:
            if "check" not in r or a.recheck:
                t_run = time.perf_counter()
                chk = final_check(doc, r)
                r["check"] = dict(chk, code=code_provenance(), wall_s=time.perf_counter() - t_run)
                c = chk["change"]
                print(f"seed {r['seed']} {r['method']}: {chk['t1']:g} s check ISE_normalised {c['ISE_normalised_pct']:+.1f} %, "
                      f"max |u| {c['max_abs_u_pct']:+.1f} % ({r['check']['wall_s']:.0f} s)", flush=True)
                atomic_write_text(out, json.dumps(_jsonable(old), indent=1) + "\n")
        return 0
    elif a.merge and out.exists():
        old = _compatible(out, "--merge", a, doc)
        redo = {(method_name(st, op), sd) for sd in a.seeds for st in a.starts for op in a.optimizers} | ({("cma-es", sd) for sd in a.seeds} if a.budget > 0 else set())
        runs = [r for r in old["runs"] if (r["method"], r["seed"]) not in redo]
        seeds, wall0 = sorted(set(old["seeds"]) | set(a.seeds)), float(old.get("wall_s") or 0.0)

    def save():
        res = dict(config=a.config, t1=doc["tune"].get("t1"), seeds=seeds, budget=a.budget,
                   gradient_budget=a.gradient_budget, machine=machine_info(), code=_pooled_code(codes) if pooled else code_provenance(), wall_s=wall0 + (0.0 if pooled else time.perf_counter() - t0),
                   runs=runs, summary=summarise(runs, a.budgets, a.gradient_budget, a.budget))
        atomic_write_text(out, json.dumps(_jsonable(res), indent=1) + "\n")
        return res

    for seed in ([] if pooled else a.seeds):
        for start, optimizer in [(st, op) for st in a.starts for op in a.optimizers]:
            runs.append(run_gradient(doc, seed, start, a.gradient_budget, optimizer))
            r = runs[-1]
            print(f"seed {seed} {r['method']}: best val {anytime(r['curve'], a.gradient_budget):.5g} "
                  f"({r['wall_s']:.0f} s)", flush=True)
            save()
        if a.budget > 0:   # --budget 0: the gradient tuners only (compare with an earlier run's CMA-ES)
            runs.append(run_cma(doc, seed, a.budget, a.work))
            r = runs[-1]
            print(f"seed {seed} cma-es: best val {anytime(r['curve'], a.budget):.5g} ({r['wall_s']:.0f} s)", flush=True)
            save()
    res = save()
    plot(runs, out.with_suffix(".png"), f"{Path(a.config).name}, t1 = {res['t1']} s, seeds {seeds}")
    print(json.dumps(res["summary"]["target"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
