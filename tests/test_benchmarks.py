"""Benchmarks (issues 6, 12): the contenders agree on the trajectory, and the entry point runs.

No timing assertions. Both tests share one process, so the ctrljax and flat-vector-field
compilations of the first are reused by the second (the whole file takes well under a minute
on an idle 2-core machine).
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `benchmarks` lives at the repo root

pytest.importorskip("control")

from benchmarks import run as bench_run
from benchmarks.common import make_workload, normalised_error
from benchmarks.contenders import ControlContender, CtrljaxSingle, ScipyContender
from benchmarks.sections import agreement_threshold, reference_solution

HORIZON = 0.05  # the smoke horizon, so the compiled functions are shared with test_smoke_run


@pytest.fixture(scope="module")
def workload():
    return make_workload("ex1-feasible", HORIZON)


def test_contenders_agree(workload):
    w = workload
    ctrl = CtrljaxSingle(w)
    y_c, st = ctrl.run()
    assert st["status"] == "ok"
    rk45 = ScipyContender(w, "RK45")
    ref, _ = reference_solution(w, rk45.f)
    runs = {"ctrljax": (y_c, st["steps"])}
    y, s = rk45.run()
    runs["RK45"] = (y, s["steps"])
    y, s = ScipyContender(w, "LSODA").run()
    runs["LSODA"] = (y, None)
    y, s = ControlContender(w).run()
    runs["python-control"] = (y, None)
    threshold = agreement_threshold(max(runs["ctrljax"][1], runs["RK45"][1]))
    for name, (y, _) in runs.items():
        assert y.shape == ref.shape, name
        err = normalised_error(y, ref, w.rtol, w.atol)
        assert err <= threshold, f"{name}: {err:.1f} local tolerances from the reference (allowed {threshold})"
    # python-control wraps solve_ivp RK45: same vector field, same steps, same answer
    np.testing.assert_allclose(runs["python-control"][0], runs["RK45"][0], rtol=1e-12, atol=1e-14)
    # and ctrljax vs scipy RK45 directly
    assert normalised_error(runs["RK45"][0], y_c, w.rtol, w.atol) <= threshold


def test_smoke_run(tmp_path):
    res = bench_run.run("smoke", tmp_path, plot=True)
    assert not res.get("errors"), res.get("errors")
    files = list(tmp_path.glob("*.json"))
    assert len(files) == 1
    data = json.loads(files[0].read_text())
    assert data["mode"] == "smoke"
    assert data["contenders"][0]["all_agree"]
    assert data["batch_sweep"]["rows"][-1]["ok"] == data["batch_sweep"]["rows"][-1]["batch"]
    assert "| contender |" in data["table_markdown"]
    assert list(tmp_path.glob("*.png"))
    # issue 12: the numba peer runs in the same process, and the summary states its ratios
    c = data["contenders"][0]
    numba = {k: e for k, e in c["contenders"].items() if e.get("numba_based")}
    if "numba_missing" in c:
        assert not numba
        return
    assert any(k.startswith("numba RHS + RK loop") for k in numba), sorted(numba)
    assert c["best_numba"] in numba
    for e in c["contenders"].values():
        assert e["cores_used"] > 0 and e["per_core_s"] > 0
    names = [t["target"] for t in data["targets"]]
    assert any(n.startswith("single ctrljax run within 2x of the best numba contender") for n in names)
    assert any(n.startswith("vmapped ctrljax per trajectory at batch >= 256") for n in names)
    assert "not measured in this mode" in next(t["note"] for t in data["targets"] if t["target"].startswith("vmapped"))
    assert "x the numba time" in data["table_markdown"]


def test_targets_summary():
    """The four ratios of issue 12 from a hand-made result (no computation)."""
    numba = "numba RHS + RK loop (dopri8, diffrax's step control)"
    res = {
        "contenders": [{"example": "ex1-feasible", "horizon_s": 0.5, "best_numba": numba, "contenders": {
            "ctrljax (one run)": {"per_core_s": 3.0, "compile_s": 12.0},
            numba: {"per_core_s": 1.0, "numba_based": True, "agrees": True, "wall_s": 1.0}}}],
        "batch_sweep": {"rows": [{"batch": 1, "speedup_per_core_vs_numba_best": 1 / 3, "numba_best": numba},
                                 {"batch": 256, "speedup_per_core_vs_numba_best": 4.0, "numba_best": numba}]},
        "vector_field": {"ratio_to_floor_per_lane": 2.5, "lane_batch": 256, "ratio_to_floor_constants": 50.0},
        "gradients": {"reverse_RecursiveCheckpointAdjoint": {"compile_s": 25.0, "ratio_to_forward": 4.0},
                      "forward_mode_ForwardMode": {"compile_s": 15.0, "ratio_to_forward": 6.0}},
        "op_counts": {"rows": {"ex1-feasible": {"stablehlo_ops": 400, "baseline_ops": 2000, "baseline": "b", "reduction": 5.0},
                               "ex2": {"stablehlo_ops": 500, "baseline_ops": 2000, "baseline": "b", "reduction": 4.0}}},
    }
    t = {e["target"].split(" (")[0] if e["target"].startswith(("single", "compile <= 20")) else e["target"]: e
         for e in bench_run.targets(res)}
    a = next(e for k, e in t.items() if k.startswith("vmapped"))
    assert a["met"] and a["value"] == 4.0 and a["at_batch"] == 256
    b = next(e for k, e in t.items() if k.startswith("single"))
    assert not b["met"] and b["value"] == 3.0
    c = next(e for k, e in t.items() if k.startswith("per-lane"))
    assert c["met"]
    d = [e for e in bench_run.targets(res) if e["target"].startswith("compile")]
    assert [e["met"] for e in d] == [False, False, True]  # simulate 12 s > 10; reverse 25 s > 20; forward mode 15 s
    ops = [e for e in bench_run.targets(res) if e["target"].startswith("StableHLO ops")]
    assert [(e["value"], e["met"]) for e in ops] == [(5.0, True), (4.0, False)]  # at least 5x fewer


def test_hlo_counts():
    import jax
    import jax.numpy as jnp

    from benchmarks.sections import hlo_counts

    text = jax.jit(lambda x: jnp.sin(x) * 2.0 + jnp.cos(x)).lower(jnp.ones(3)).compile().as_text()
    counts = hlo_counts(text)
    assert counts["hlo_entry_instructions"] >= 1 and counts["hlo_fusions"] >= 1, counts


def test_op_counts_attribute_every_op_of_the_field_to_a_source():
    """by_source splits the field's StableHLO ops by ctrljax file: the parts add up to the count, and
    the law's own files are among them (the controller, the funnel transformation (18), the gain (19))."""
    from benchmarks.op_counts import counts, flat_field

    c = counts(*flat_field("ex1-feasible", "closed-form"))
    assert sum(c["by_source"].values()) == c["stablehlo_ops"]
    assert {"controller.py", "funnel.py", "gain.py", "(constants)"} <= set(c["by_source"]), c["by_source"]
    assert c["by_source"]["(constants)"] == dict(c["most_common"]).get("stablehlo.constant")


def _budget_result(path, runs, seeds, t1=5.0, budget=1000):
    from benchmarks import tuning_budgets as tb

    res = dict(config="sweeps/tune_ex1_5s_gamma.toml", t1=t1, seeds=seeds, budget=budget, gradient_budget=200,
               wall_s=10.0, runs=runs, summary=tb.summarise(runs, [200, 1000], 200, 1000))
    path.write_text(json.dumps(res))


def test_tuning_budgets_combine_pools_seeds_run_in_separate_processes(tmp_path):
    """``--combine`` pools runs from separate result files into one verdict, and refuses a pair twice
    or a file of another horizon (synthetic runs: the combination logic, not the tuners)."""
    from benchmarks import tuning_budgets as tb

    grad = dict(method="gradient (init)", seed=0, curve=[[8, 1.30], [200, 1.27]])
    cma = [dict(method="cma-es", seed=s, curve=[[8, 1.40], [1000, f]]) for s, f in ((0, 1.26), (1, 1.28), (2, 1.29))]
    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    _budget_result(a, [grad, cma[0]], [0])
    _budget_result(b, [cma[1]], [1])
    _budget_result(c, [cma[2]], [2])
    out = tmp_path / "all.json"
    argv = ["--config", "sweeps/tune_ex1_5s_gamma.toml", "--budgets", "200", "1000", "--out", str(out)]
    assert tb.main(argv + ["--combine", str(a), str(b), str(c)]) == 0
    res = json.loads(out.read_text())
    assert res["seeds"] == [0, 1, 2] and len(res["runs"]) == 4 and res["wall_s"] == 30.0
    verdict = res["summary"]["target"]["gradient (init)"]
    # the seed-free gradient run (1.27) against CMA-ES seeds 1.26, 1.28, 1.29
    assert verdict["beats_cma_per_seed"] == {"0": False, "1": True, "2": True}
    assert verdict["all_seeds"] is False
    assert res["summary"]["table"]["cma-es"]["1000"] == dict(median=1.28, min=1.26, max=1.29, n=3)
    assert out.with_suffix(".png").exists()
    with pytest.raises(SystemExit, match="repeats the runs"):
        tb.main(argv + ["--combine", str(a), str(a)])
    _budget_result(c, [cma[2]], [2], t1=20.0)
    with pytest.raises(SystemExit, match="has t1=20.0"):
        tb.main(argv + ["--combine", str(a), str(c)])
    # the gradient tuner alone (--budget 0) pools with CMA-ES runs of any budget; CMA-ES runs of another budget do not
    g, m = tmp_path / "g.json", tmp_path / "m.json"
    _budget_result(g, [grad], [0], budget=0)
    _budget_result(m, [cma[1]], [1])
    assert tb.main(argv + ["--combine", str(g), str(m)]) == 0
    _budget_result(m, [cma[1]], [1], budget=500)
    with pytest.raises(SystemExit, match="has budget=500"):
        tb.main(argv + ["--combine", str(g), str(m)])


def test_tuning_budgets_reads_both_tuners_parameters_back_to_the_same_iterate():
    """``--check`` rebuilds each run's iterate from its params: CMA-ES's (the trainable entries) and
    the gradient tuner's (whole arrays) give the same flat values, and ``to_z`` returns the iterate."""
    from benchmarks import tuning_budgets as tb
    from ctrljax import tuning as T

    setup = T.build_setup(T.parse_tune_config("sweeps/tune_ex2.toml"))
    rp = setup.reparam
    z = rp.init_z() + np.linspace(-0.7, 0.9, rp.size)
    as_cma = rp.value_lists(z)
    as_gradient = {k: np.asarray(v).tolist() for k, v in rp.as_arrays(z, setup.cfg.params).items()}
    assert any(len(np.ravel(as_gradient[k])) != len(as_cma[k]) for k in as_cma)   # the two forms differ here
    for params in (as_cma, as_gradient):
        np.testing.assert_allclose(rp.to_z(tb.flat_values(rp, params)), z, rtol=1e-12, atol=1e-12)


def test_u_peak_reads_every_grid_back_from_the_one_union_solve():
    """``benchmarks/u_peak.py`` solves once on the union of the grids it compares; each grid's indices
    pick exactly its own points out of the union (the uniform one, the save grid, each start set)."""
    from benchmarks import u_peak
    from ctrljax import tuning as T

    union, idx = u_peak.grids(20.0, 81, 2.0, 2001)
    assert np.all(np.diff(union) > 0) and union[0] == 0.0 and union[-1] == 20.0
    np.testing.assert_array_equal(union[idx["uniform"]], np.linspace(0.0, 20.0, 2001))
    np.testing.assert_array_equal(union[idx["save grid"]], np.unique(20.0 * np.linspace(0.0, 1.0, 81) ** 2))
    for n in u_peak.START_POINTS:
        np.testing.assert_array_equal(union[idx[f"uniform + {n} start points"]],
                                      T.with_start_points(np.linspace(0.0, 20.0, 2001), n, 20.0))


def test_burst_windows_and_the_masked_convergence_error():
    """benchmarks/burst.py's unsettled windows (joined within 2 pad, widened by pad) and
    convergence.errors restricted to the times outside them, on synthetic runs (no solves)."""
    from types import SimpleNamespace

    from benchmarks.burst import outside, unsettled_windows
    from benchmarks.convergence import SIGNALS, errors

    t = np.round(np.arange(0.0, 1.0001, 0.001), 6)
    v_ref = np.stack([np.sin(t), 2.0 * np.cos(t)], axis=1)         # max |v| = 2
    bump = np.zeros_like(v_ref)
    bump[(t >= 0.300) & (t <= 0.302), 1] = 0.1                     # 5e-2 of max |v|: beyond 1e-3
    bump[(t >= 0.310) & (t <= 0.311), 1] = -0.1                    # 8 ms later: joined at pad 5 ms
    bump[t == 0.700, 0] = 0.01                                     # a second window
    bump[t == 0.500, 0] = 1e-3                                     # 5e-4 of max |v|: not beyond
    run = lambda v: SimpleNamespace(t=t, **{k: v for k in SIGNALS}, metrics={"outputs": [{"ISE": 1.0, "IAE": 1.0,
                                    "ISE_normalised": 1.0, "control_energy": 1.0}] * 2})
    a, b = run(v_ref + bump), run(v_ref)
    windows, n_bad = unsettled_windows(a, b, pad=0.005)
    assert n_bad == 6
    np.testing.assert_allclose(windows, [[0.295, 0.316], [0.695, 0.705]], atol=1e-12)
    keep = outside(t, windows)
    assert not keep[(t >= 0.295) & (t <= 0.316)].any() and keep[t == 0.5].all()
    whole, out = errors(a, b), errors(a, b, keep=keep)
    assert whole["v_max"] == pytest.approx(0.1 / 2.0) and whole["v_argmax_t"] == pytest.approx(0.300)
    assert out["v_max"] == pytest.approx(1e-3 / 2.0) and out["v_argmax_t"] == pytest.approx(0.5)
    assert out["cost_max"] == 0.0


def test_lockstep_waste_rebatching_and_the_model_of_a_finished_sweep(tmp_path):
    """benchmarks/lockstep.py's lane-step accounting on counts small enough to do by hand, and the
    model of a finished sweep from its recorded counts (no solve)."""
    from benchmarks.lockstep import model_from_steps, rebatched, waste
    from ctrljax.sweep import first_pass_budget, load_sweep

    # chunks [1, 3] (cost 2 x 3, useful 4) and [2] padded with its own first run (cost 2 x 2, useful 2)
    assert waste([1, 3, 2], 2)["waste"] == pytest.approx(1 - 6 / 10, abs=1e-15)
    assert waste([1, 3, 2], 2, order=np.argsort([1, 3, 2]))["waste"] == pytest.approx(1 - 6 / 10, abs=1e-15)  # [1, 2], [3, 3]
    assert waste([2, 2], 2)["waste"] == 0.0
    # first pass: 2 x min(100, 50); the run over the budget continues alone: 2 x 50; as run: 2 x 100
    rb = rebatched(np.array([10.0, 100.0]), 2, 50)
    assert (rb["cost_lane_steps"], rb["as_run_lane_steps"], rb["runs_continued"]) == (200.0, 200.0, 1)
    assert rb["waste"] == pytest.approx(1 - 110 / 200, abs=1e-15)
    config = "sweeps/robustness_unknown_hysteresis.toml"
    steps = [40_000, 400_000, 50_000, 60_000, 45_000]
    src = tmp_path / "results.json"
    src.write_text(json.dumps({"config": config, "runs": [{"num_steps": s} for s in steps]}))
    m = model_from_steps(src)
    import tomllib
    doc = tomllib.loads((Path(__file__).resolve().parents[1] / config).read_text())
    assert m["chunk"] == doc["sweep"]["chunk"] and m["first_pass_steps"] == first_pass_budget(load_sweep(doc))
    assert m["by_chunk"][str(m["chunk"])]["as_run"] == waste(steps, m["chunk"])
    assert m["by_chunk"][str(m["chunk"])]["rebatched"] == rebatched(np.array(steps, float), m["chunk"], m["first_pass_steps"])
    assert set(m["by_chunk"]) == {str(m["chunk"])}   # chunks of 8 and more exceed the 5 runs


@pytest.mark.parametrize("name", ["Tsit5", "Dopri8"])
def test_unrolled_stages_are_the_wrapped_method(name):
    """benchmarks.stage_loops.UnrolledERK, a contender: one step of y' = A y equals diffrax's
    step to rounding (its stage sums in another order: a few ulps of sum |b_j k_j|), its dense output
    too, and an adaptive solve is as close to expm(A t) y0 as diffrax's (within 2x, or rtol)."""
    import diffrax
    import jax.numpy as jnp
    import scipy.linalg

    from benchmarks.stage_loops import UnrolledERK

    A = np.array([[-1.0, 2.0], [-3.0, -0.5]])
    y0 = np.array([1.0, 0.0])
    term = diffrax.ODETerm(lambda t, y, args: jnp.asarray(A) @ y)
    method = getattr(diffrax, name)
    eps, stages = np.finfo(float).eps, method.tableau.num_stages
    steps = {}
    for key, solver in (("loop", method()), ("unrolled", UnrolledERK(method()))):
        state = solver.init(term, 0.0, 0.1, jnp.asarray(y0), None)
        steps[key] = solver.step(term, 0.0, 0.1, jnp.asarray(y0), None, state, False)
    (y1_r, err_r, dense_r, _, _), (y1_n, err_n, dense_n, _, _) = steps["loop"], steps["unrolled"]
    k_scale = float(np.max(np.abs(dense_r["k"])))
    bound = 16 * eps * (1.0 + stages * k_scale)
    np.testing.assert_allclose(y1_n, y1_r, rtol=0, atol=bound)
    np.testing.assert_allclose(err_n, err_r, rtol=0, atol=bound)
    for t in (0.013, 0.05, 0.091):
        i_r = method().interpolation_cls(t0=0.0, t1=0.1, **dense_r).evaluate(t)
        i_n = method().interpolation_cls(t0=0.0, t1=0.1, **dense_n).evaluate(t)
        np.testing.assert_allclose(i_n, i_r, rtol=0, atol=4 * bound)
    ts = np.linspace(0.0, 5.0, 11)
    exact = np.stack([scipy.linalg.expm(A * t) @ y0 for t in ts])
    errs = {}
    for key, solver in (("loop", method()), ("unrolled", UnrolledERK(method()))):
        sol = diffrax.diffeqsolve(term, solver, 0.0, 5.0, 1e-3, jnp.asarray(y0), saveat=diffrax.SaveAt(ts=jnp.asarray(ts)),
                                  stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-10), max_steps=100_000)
        errs[key] = np.max(np.abs(np.asarray(sol.ys) - exact))
    assert errs["unrolled"] <= 2 * max(errs["loop"], 1e-8)
    with pytest.raises(ValueError, match="explicit Runge-Kutta"):
        UnrolledERK(diffrax.Kvaerno5())


def test_ise_scan_check_takes_the_lowest_ise_within_the_max_u_limit_and_the_box():
    """``ise_sensitivity.py --check``'s choice: among runs that ended ok, at most 1.1 x the paper gains'
    max |u| and accepted by ``inside`` (the config's box), the lowest ISE_normalised."""
    from benchmarks import ise_sensitivity as S

    runs = [dict(c_hat0=1.0, tau=16.0, status="ok", ISE_normalised=0.5, max_abs_u=1.0),    # the answer
            dict(c_hat0=5.0, tau=30.0, status="ok", ISE_normalised=0.4, max_abs_u=1.0),    # outside the box
            dict(c_hat0=0.05, tau=16.0, status="ok", ISE_normalised=0.3, max_abs_u=1.2),   # over the limit
            dict(c_hat0=0.5, tau=16.0, status="funnel_violated", ISE_normalised=0.1, max_abs_u=0.5),
            dict(c_hat0=0.5, tau=8.0, status="ok", ISE_normalised=0.7, max_abs_u=1.1)]     # at the limit, higher ISE
    doc = dict(paper=dict(max_abs_u=1.0, ISE_normalised=1.0), grids={"c": dict(axes={"c_hat0": [], "tau": []}, runs=runs)})
    axes = S._axes(doc)
    assert axes == {"c_hat0": "c_hat0", "tau": "tau"}
    assert S.lowest_within(doc, inside=lambda r: r["tau"] <= 20.0) is runs[0]
    assert S.lowest_within(doc) is runs[1]
    with pytest.raises(SystemExit, match="no scanned gain set"):
        S.lowest_within(doc, inside=lambda r: False)
    assert S._axes(dict(grids={"g": dict(axes={"gamma[1,1]": []})})) == {"gamma_1_1": "gamma[1,1]"}
