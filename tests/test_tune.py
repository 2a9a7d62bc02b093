"""Gain tuning (issue 4): reparametrisation, gradient vs finite differences, optimiser steps,
resume, NaN handling, tuned TOML, bad input.

Every solve-based test uses the same short problem (ex1-feasible, t1 = 0.1 s, one training and
one validation scenario, gamma trainable, tight tolerances), so the objective and its gradient
compile once for the whole module (compilation, not solving, dominates the run time).
"""

import json
import math
import re
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import ctrljax
from ctrljax import tuning as T
from ctrljax.params import ParameterError
from tests.helpers import counted_compiles, edited_config, register_third_order_example

BASE = {
    "tune": {
        "example": "ex1-feasible",
        "t1": 0.1,
        "n_save": 6,
        "rtol": 1e-9,
        "atol": 1e-11,
        "iterations": 3,
        "learning_rate": 0.2,
        "lr_schedule": "constant",
        "validate_every": 1,
        "patience": 5,
        "cma_evaluations": 0,
    },
    "trainable": {"gamma": {"lower": 0.1, "upper": 20.0}},
    "objective": {"ISE_normalised": 1.0, "control_energy": 0.05, "max_u": 0.05, "funnel_barrier": 1.0, "observer_error": 0.0},
    "scenarios": {"n_train": 0, "n_val": 1, "seed": 3, "perturb": {"x0": 0.02}},
}


def cfg(**changes):
    return edited_config(BASE, **changes)


# ----------------------------------------------------------------- parametrisation (no solves)
def test_reparam_round_trip_and_bounds():
    trainables = [
        T.Trainable("gamma", (0, 1, 2), (3,), np.array([0.1, 0.5, 1.0]), np.array([20.0, 2.0, 1.5]), np.array([1.5, 0.6, 1.499])),
        T.Trainable("tau", (0,), (), np.array([0.0]), np.array([np.inf]), np.array([1e-3])),
    ]
    rp = T.Reparam(trainables)
    x0 = np.concatenate([t.init for t in trainables])
    z = rp.init_z()
    np.testing.assert_allclose(rp.values_np(z), x0, rtol=1e-10)
    rng = np.random.default_rng(0)
    for scale in (1.0, 10.0, 30.0):
        zz = rng.normal(scale=scale, size=z.shape)
        x = rp.values_np(zz)
        assert np.all(x >= rp.lower) and np.all(x <= np.where(rp.box, rp.upper, np.inf))
        assert np.all(x[-1:] > 0)
        # round trip where the map is well conditioned
        if scale == 1.0:
            np.testing.assert_allclose(rp.to_z(x), zz, rtol=1e-7, atol=1e-9)


def test_config_trainables_and_layout():
    setup = T.build_setup(cfg(trainable__varpi={"lower": 1e-4, "upper": 2.5e-3}))
    names = [t.name for t in setup.trainables]
    assert names == ["gamma", "varpi"]
    gamma, varpi = setup.trainables
    assert len(gamma.index) == 4            # both steps of both subsystems
    assert len(varpi.index) == 2            # varpi_{m,1} does not exist (DSC filters j >= 2)
    rp = setup.reparam
    arrays = rp.as_arrays(rp.init_z(), setup.cfg.params)
    np.testing.assert_allclose(arrays["gamma"], setup.cfg.params["gamma"], rtol=1e-12)


@pytest.mark.parametrize(
    "changes, words",
    [
        (dict(trainable__bogus={}), ["bogus", "unknown"]),
        (dict(trainable__x0={}), ["x0", "not a design parameter"]),
        (dict(trainable__gamma={"lower": 2.0, "upper": 1.0}), ["gamma", "lower", ">= upper"]),
        (dict(trainable__gamma={"lower": 0.1, "upper": 1.0}), ["gamma", "init", "inside"]),
        (dict(trainable__gamma={"lower": -1.0, "upper": 5.0}), ["gamma", "lower", "constraint"]),
        (dict(objective__IAE=-1.0), ["IAE", "-1.0", ">= 0"]),
        (dict(scenarios__n_train=0, scenarios__include_nominal=False), ["zero scenarios", "n_train"]),
        (dict(scenarios__n_val=0), ["zero scenarios", "n_val"]),
        (dict(tune__learning_rate=0), ["learning_rate"]),
        (dict(tune__adjoint="magic"), ["adjoint", "forward"]),
        (dict(tune__start="random"), ["start", "'random'", "multistart"]),
        (dict(tune__optimizer="newton"), ["optimizer", "'newton'", "lbfgs"]),
        (dict(tune__linesearch_steps=0), ["linesearch_steps", "0"]),
        (dict(tune__lbfgs_memory=1.5), ["lbfgs_memory", "integer"]),
        (dict(tune__starts=0), ["starts", "0"]),
        (dict(tune__start_radius=-1.0), ["start_radius", "> 0"]),
        (dict(tune__check_t1=-1.0), ["check_t1", "-1.0", ">= 0"]),
        (dict(tune__check_set="hysteresis=rate"), ["check_set", "list"]),
        (dict(tune__example=None), ["example"]),
        (dict(scenarios__ranges={"gamma": [1.0, 2.0]}), ["gamma", "trainable"]),
    ],
)
def test_bad_input(changes, words):
    with pytest.raises(ParameterError) as err:
        T.build_setup(cfg(**changes))
    msg = str(err.value)
    for w in words:
        assert w in msg, msg


def test_scenario_counts_default_to_two_each():
    doc = cfg()
    del doc["scenarios"]["n_train"], doc["scenarios"]["n_val"]
    setup = T.build_setup(doc)
    assert len(setup.train_labels) == 1 + 2 and setup.train_labels[0] == "nominal"
    assert len(setup.val_labels) == 2
    assert setup.train["gamma"].shape[0] == 3 and setup.val["gamma"].shape[0] == 2


def test_non_hurwitz_init_of_a_third_order_observer_is_refused():
    """l > 0 makes a second-order observer Hurwitz, not a third-order one: s^3 + s^2 + s + 5 is not."""
    ok = {"tune": {"example": register_third_order_example(), "t1": 0.1}, "trainable": {"l": {"lower": 0.1, "upper": 50.0}}}
    assert [t.name for t in T.build_setup(ok).trainables] == ["l"]
    bad = edited_config(ok, trainable__l={"lower": 0.1, "upper": 50.0, "init": [1.0, 1.0, 5.0]})
    with pytest.raises(ParameterError, match=r"trainable l: init l\[1,:\]=\[1.0, 1.0, 5.0\].*non-Hurwitz"):
        T.build_setup(bad)


def test_cli_bad_input_exit_code(tmp_path):
    from ctrljax.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[tune]\nexample = "ex1-feasible"\n[trainable]\ngamma = { lower = 3.0, upper = 1.0 }\n')
    with pytest.raises(SystemExit) as exc:
        main(["tune", str(bad), "--out", str(tmp_path / "o")])
    assert exc.value.code == 2


# ----------------------------------------------------------------- solve-based tests
def _with_hysteresis(form):
    doc = cfg()
    # at the oracle c_hat = c = 5, where the 6e-5 below was measured; at the adaptive default the first
    # 0.1 s is the high-gain start (c_hat = 0.05, v chattering through the backlash's turning points),
    # where the two formulations' gradients differ by 4.7e-3 (measured): the turning-point timing of
    # issue 10, not the derivative machinery this test checks
    doc["tune"]["set"] = [f"hysteresis={form}", "c_hat_law=fixed", "c_hat0=5"]
    return doc


def test_max_u_hinge_is_a_soft_constraint_at_the_limit():
    from ctrljax.tuning.objective import max_u_hinge

    for limit in (0.5, 1.1, 3.0):
        x = np.linspace(0.0, 3 * limit, 301)
        h = np.asarray(max_u_hinge(x, limit))
        assert np.all(np.diff(h) > 0) and np.all(h > 0)
        assert np.max(h[x <= 0.85 * limit]) <= np.log1p(np.exp(-3.0)) / 20 * limit * (1 + 1e-12)  # its value at 0.85 L
        assert np.allclose(h[x >= 2 * limit], x[x >= 2 * limit] - limit, rtol=0, atol=1e-6 * limit)


def test_max_u_limit_replaces_the_linear_max_u_term_by_the_hinge():
    """Under ``max_u_limit`` the max_u term of each scenario is hinge(its max |u| / its own value at the
    initial gains): at the initial gains hinge(1) on every scenario, the other terms unchanged; the
    reference solves are not counted as search simulations (two training scenarios, so the per-scenario
    reference differs from the batch mean the plain objective divides by)."""
    from ctrljax.tuning.objective import max_u_hinge

    two = dict(scenarios__n_train=1)
    plain = T.Problem(T.build_setup(cfg(**two)))
    limited = T.Problem(T.build_setup(cfg(objective__max_u_limit=0.8, **two)))
    z0 = plain.setup.reparam.init_z()
    norm = plain.initial_norm(z0)
    plain.set_norm(norm)
    limited.set_norm(norm)
    a, b = plain.objective(z0), limited.objective(z0)
    assert limited.n_sims == plain.n_sims - 2 == 2             # initial_norm's 2 solves, then one objective each
    i = T.TERMS.index("max_u")
    x = a["scenario_terms"][:, i] / norm[i]                   # the plain objective's normalised max_u
    assert abs(x[0] - x[1]) > 1e-3 and np.mean(x) == pytest.approx(1.0, rel=1e-12)
    w = plain.setup.weights[i]
    np.testing.assert_allclose(b["scenario_terms"], a["scenario_terms"], rtol=0, atol=0)
    np.testing.assert_allclose(b["per_scenario"], a["per_scenario"] + w * (float(max_u_hinge(1.0, 0.8)) - x), rtol=1e-12)
    with pytest.raises(ParameterError, match="max_u_limit"):
        T.build_setup(cfg(objective__max_u_limit=-1.0))


def test_with_start_points_merges_a_geometric_start_into_the_grid():
    ts = np.linspace(0.0, 2.0, 4)
    g = T.with_start_points(ts, 50, 2.0)
    assert g.size == 54 and np.all(np.diff(g) > 0) and np.all(np.isin(ts, g)) and g[-1] == 2.0
    start = g[(g >= 1e-7) & (g <= 1.0) & ~np.isin(g, ts)]
    np.testing.assert_allclose(np.diff(np.log(start)), np.log(1e7) / 49, rtol=1e-9)   # 50 points, 1e-7 ... 1 s
    np.testing.assert_array_equal(T.with_start_points(ts, 0, 2.0), ts)
    short = T.with_start_points(np.linspace(0.0, 1e-3, 3), 10, 1e-3)
    assert short.size == 12 and short[-1] == 1e-3 and np.all(np.diff(short) > 0)      # the span ends at t1
    with pytest.raises(ParameterError, match="metrics_start_points"):
        T.build_setup(cfg(objective__metrics_start_points=-1))


def test_report_grid_resolves_the_control_peak_of_the_first_microseconds():
    """ex1's u peaks ~0.1 ms after t = 0, between the points of a uniform 1 ms grid (benchmarks/u_peak.py).
    With ``metrics_start_points`` merged in, the report's max |u| equals the max on a 0.1 us grid of the
    same solve up to the sampling error of the geometric points: 2.5 % of t apart over [1e-7, 2e-3] s, i.e.
    ~2.5 us at the peak, whose half-width is ~100 us, so a relative error ~ (1.25/100)^2 / 2 ~ 1e-4; the
    bound is 1e-3. Without them, the grid sees less than half of the peak."""
    from ctrljax.tuning.report import _before_after, _params_batch, _report_batch

    short = dict(tune__t1=2e-3, tune__n_save=3, objective__metrics_n_save=3)
    peak = {}
    for n in (0, 400):
        prob = T.Problem(T.build_setup(cfg(objective__metrics_start_points=n, **short)))
        z0 = prob.setup.reparam.init_z()
        prob.set_norm(prob.initial_norm(z0))
        peak[n] = np.asarray(_before_after(prob, z0, z0)["validation"]["before"]["max_abs_u_per_scenario"])
    raw, _, _, _ = _report_batch(prob.loop, _params_batch(prob, z0, "val"), np.linspace(0.0, 2e-3, 20001))
    fine = np.abs(np.asarray(raw.ys.u)).reshape(raw.ys.u.shape[0], raw.ys.u.shape[1], -1).max(axis=(1, 2))
    np.testing.assert_allclose(peak[400], fine, rtol=1e-3)
    assert np.all(peak[0] < 0.5 * fine)


def test_sizing_reverse_checkpoints_does_not_recompile_the_objective():
    """An objective without gradient runs with checkpoints = 0 (``Problem._evaluation_static``):
    reverse mode's checkpoints shape only the backward pass, so the forward solve with the sized
    checkpoints is the same to the bit, and sizing them compiles the gradient anew, not the objective."""
    import jax
    import jax.numpy as jnp

    from ctrljax.tuning.objective import _objective_jit

    doc = cfg()
    doc["tune"]["adjoint"] = "reverse"
    prob = T.Problem(T.build_setup(doc))
    z0 = prob.reparam.init_z()
    before = prob.objective(z0)
    prob._size_checkpoints(int(np.max(before["num_steps"])))
    assert prob.static.checkpoints > int(np.max(before["num_steps"]))
    with counted_compiles() as compiles:
        after = prob.objective(z0)
    assert not compiles, "sizing the checkpoints recompiled the objective"
    sized = prob.args("train", gradient=True)
    assert sized[-1].checkpoints == prob.static.checkpoints > 0
    with_checkpoints = jax.tree_util.tree_map(np.asarray, _objective_jit(jnp.asarray(z0), *sized)[1])
    for name in ("J", "terms", "per_scenario", "num_steps", "scenario_terms"):
        np.testing.assert_array_equal(after[name], before[name], err_msg=name)
        np.testing.assert_array_equal(with_checkpoints[name], before[name], err_msg=name)


def test_gradient_matches_central_differences():
    """ForwardMode gradient vs central differences in z, float64, t1 = 0.1 s, rate form (2).

    Tolerance: the solver's local error is controlled to rtol = 1e-9 (atol = 1e-11), so the
    objective (O(1), normalised) is reproduced to ~1e-8 between neighbouring z; with h = 1e-3 the
    difference quotient carries ~1e-8 / 1e-3 = 1e-5 of step-adaptation noise plus O(h^2) = 1e-6
    truncation, against a gradient of norm ~0.04: ~3e-4 relative; the test allows 2e-3.
    Measured: 1.1e-5 (h = 1e-2), 1.3e-5 (1e-3), 8.1e-5 (1e-4).

    The rate form is used here because its objective is the smoother function of z: the
    closed form's per-step memory point and turning-point error estimate make the accepted step
    sequence, and so the objective, jump by ~1e-7 between neighbouring z, so central
    differences need h >= 1e-2 there (measured rel. error 1.2e-3 at h = 1e-2, 2.9e-3 at 1e-3,
    4.4e-2 at 1e-4: the 1/h growth of that noise). Its AD gradient is checked against this one
    below."""
    res = T.finite_difference_check(T.build_setup(_with_hysteresis("rate")), h=1e-3)
    assert np.all(np.isfinite(res["grad"]))
    assert np.linalg.norm(res["grad"]) > 1e-4
    assert res["rel_error"] < 2e-3, res


def test_gradient_agrees_across_hysteresis_formulations():
    """The default (closed form (3), per-step memory) and the rate form (2) are two
    discretisations of one ODE, each solved to rtol 1e-9: their objectives and AD gradients
    differ by the solutions' global error (measured 6e-5 relative); the test allows 1e-3 (the
    size of a real error in either derivative, e.g. a missing memory term, is O(1))."""
    g = {}
    for form in ("closed-form", "rate"):
        prob = T.Problem(T.build_setup(_with_hysteresis(form)))
        z = prob.reparam.init_z()
        prob.set_norm(prob.initial_norm(z))
        aux, g[form] = prob.value_and_grad(z)
        assert np.all(np.isfinite(g[form]))
    rel = np.linalg.norm(g["closed-form"] - g["rate"]) / np.linalg.norm(g["rate"])
    assert rel < 1e-3, (rel, g)



def test_reverse_mode_equals_forward_mode_when_nothing_is_recomputed(tmp_path, capsys):
    """Reverse mode differentiates the same discretised solve as forward mode; with one checkpoint
    per step (the tuner's reverse mode: ``checkpoints = 0`` sizes them from the steps taken) the
    backward pass recomputes nothing and the two gradients agree. They are two compiled programs,
    whose step sequences differ by rounding: each gradient is that of a solve to rtol 1e-9, so they
    differ at ~1e-5 relative (measured 7.8e-6 at 1 s, 15 entries, benchmarks/tuning_gradients.py);
    1e-3 allows that, while a recomputation that takes other steps makes the error O(1) (docs/tuning.md). Rate form
    (2) with the smooth joint, the model whose forward gradient matches central differences; before
    the stage guard of ``ClosedLoop.flat_vector_field`` its reverse gradient was nan.

    The reverse gradient is the one ``tune``'s own step (``train_step``) takes, not only
    ``Problem.value_and_grad``'s (both size the checkpoints through ``Problem.prepare_gradient``):
    before that fix the loop ran with diffrax's default checkpoints, whose recomputed backward pass
    is wrong here (on ex2 at 20 s the first gradient norm was 4.3e7 against 0.90 checkpointed,
    benchmarks/results/gradient-horizon.json; on this model the recomputation has repeated the forward
    steps since commit c612e2b, test_closed_loop.py). With explicit checkpoints below the steps the tuner warns."""
    doc = cfg(tune__iterations=1)
    doc["tune"]["set"] = ["hysteresis=rate", "gain_joint=smooth"]
    doc["tune"]["adjoint"] = "forward"
    prob = T.Problem(T.build_setup(doc))
    z0 = prob.reparam.init_z()
    prob.set_norm(prob.initial_norm(z0))
    _, g_forward = prob.value_and_grad(z0)
    assert np.all(np.isfinite(g_forward))
    doc["tune"]["adjoint"] = "reverse"
    capsys.readouterr()
    T.tune(doc, tmp_path, progress=False, figures=False)
    sized = re.search(r"keeps ([\d,]+) checkpoints per scenario \(one per solver step, ([\d,]+) steps seen\)", capsys.readouterr().out)
    checkpoints, steps = (int(v.replace(",", "")) for v in sized.groups())
    assert checkpoints > steps > 100
    with np.load(tmp_path / "checkpoint.npz") as ck:
        g_tuner = ck["accepted_g"]   # the gradient at iteration 0, i.e. at z0
    rel = np.linalg.norm(g_tuner - g_forward) / np.linalg.norm(g_forward)
    assert rel < 1e-3, (rel, g_tuner, g_forward)
    prob = T.Problem(T.build_setup(doc))
    prob.auto_checkpoints = False   # as with an explicit [tune] checkpoints
    prob._size_checkpoints(steps)
    with pytest.warns(UserWarning, match="recomputes steps between checkpoints"):
        prob._check_recomputation(2 * prob.static.checkpoints)   # what value_and_grad does with the steps it took


def test_steps_decrease_objective_and_outputs(tmp_path):
    # check_t1 = t1 on the same model: the final check must reproduce the validation report exactly
    doc = cfg(tune__cma_evaluations=4, tune__cma_popsize=2, tune__check_t1=BASE["tune"]["t1"])
    calls = []
    res = T.tune(doc, tmp_path, progress=False, figures=False, callback=lambda stage, rec: calls.append((stage, rec)))
    objs = [h["objective"] for h in res.history if "objective" in h]
    assert len(objs) == 3
    # each iteration records the most solver steps of its training batch (the cost of its gradient)
    assert all(isinstance(h["most_steps"], int) and h["most_steps"] > 100 for h in res.history if "objective" in h)
    assert "most_steps" in (tmp_path / "history.csv").read_text().splitlines()[0].split(",")
    assert objs[-1] < objs[0]
    # the callback saw every gradient iteration's record, then every CMA-ES generation
    assert [r["objective"] for st, r in calls if st == "gradient"] == objs
    assert [r for st, r in calls if st == "cma"] == res.cma["history"]
    for name in ("tuned.toml", "history.json", "history.csv", "metrics.json", "checkpoint.npz", "cma_history.json"):
        assert (tmp_path / name).exists(), name
    assert res.cma is not None and res.cma["evaluations"] == 4
    # the comparison also targets CMA-ES's best validated objective (the gradient tuner's own rule), at or below its final
    comp, cma_vals = res.metrics["comparison"], [r["val_objective"] for r in res.cma["history"] if "val_objective" in r]
    assert comp["cma_best_val_objective"] == min(cma_vals) <= comp["cma_final_val_objective"] == cma_vals[-1]
    first = next((h["search_sims"] for h in res.history if h.get("val_objective", np.inf) <= min(cma_vals)), None)
    assert comp["gradient_sims_to_reach_cma_best"] == first
    # metrics.json says which code wrote it (this checkout's commit)
    import subprocess
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                          cwd=Path(ctrljax.__file__).resolve().parents[1]).stdout.strip()
    code = json.loads((tmp_path / "metrics.json").read_text())["code"]
    assert code["commit"] == (head or None) and code["version"] == ctrljax.__version__
    # the tuned TOML loads in simulate's loader and holds the returned parameters
    loaded = ctrljax.load_config("ex1-feasible", config_file=tmp_path / "tuned.toml")
    np.testing.assert_allclose(loaded.params["gamma"], res.params["gamma"], rtol=1e-12)
    assert np.all(loaded.params["gamma"] > 0.1) and np.all(loaded.params["gamma"] < 20.0)
    # the returned parameters are the best validated iterate, found by the steps (not the start):
    # the report's validation objective is that iterate's, and lower than at the start
    val = {h["iteration"]: h["val_objective"] for h in res.history if "val_objective" in h}
    best = res.metrics["best_iteration"]
    assert best > 0 and val[best] == min(val.values())
    after, before = res.metrics["validation"]["after"]["objective"], res.metrics["validation"]["before"]["objective"]
    assert after == pytest.approx(val[best], rel=1e-12) and before == pytest.approx(val[0], rel=1e-12)
    assert after < before
    check, validation = res.metrics["check"], res.metrics["validation"]
    assert check["t1"] == BASE["tune"]["t1"] and check["set"] == []
    for side in ("before", "after"):
        assert check[side]["params"] == validation[side]["params"]
        for key in ("objective", "ISE_normalised", "control_energy", "max_abs_u", "min_funnel_margin"):
            assert check[side][key] == pytest.approx(validation[side][key], rel=1e-12), (side, key)


def test_sobol_points_include_the_start_and_fill_the_cube():
    z0 = np.array([0.3, -1.0, 2.0])
    a = T.sobol_points(z0, 17, 1.5, seed=0)
    assert a.shape == (17, 3)
    np.testing.assert_array_equal(a[0], z0)                    # the initial point is one of the starts
    assert np.all(np.abs(a[1:] - z0) <= 1.5)
    np.testing.assert_array_equal(T.sobol_points(z0, 17, 1.5, seed=0), a)   # seeded
    assert not np.allclose(T.sobol_points(z0, 17, 1.5, seed=1)[1:], a[1:])
    # 16 scrambled Sobol points are balanced: each quarter of every coordinate's range holds 4
    quarter = np.floor((a[1:] - z0 + 1.5) / 0.75)
    for d in range(3):
        np.testing.assert_array_equal(np.bincount(quarter[:, d].astype(int), minlength=4), [4, 4, 4, 4])


@pytest.mark.parametrize("start", ["multistart", "cma"])
def test_exploring_start_hands_its_best_point_to_the_gradient(tmp_path, start):
    doc = cfg(tune__start=start, tune__starts=4, tune__explore_evaluations=4, tune__cma_popsize=2, tune__iterations=2)
    res = T.tune(doc, tmp_path, progress=False, figures=False)
    explore, first = res.history[0], res.history[1]
    assert explore["phase"] == "explore" and explore["start"] == start
    assert explore["search_sims"] == 4                           # 4 candidates x 1 training scenario
    if start == "multistart":
        assert len(explore["start_objectives"]) == 4 and explore["explore_objective"] == min(explore["start_objectives"])
        # row 0 is the initial point: the chosen start is no worse than it on the training objective
        assert explore["explore_objective"] <= explore["start_objectives"][0]
        setup = T.build_setup(doc)
        z = T.sobol_points(setup.reparam.init_z(), 4, 1.5, seed=0)[explore["chosen_start"]]
        np.testing.assert_allclose(explore["start_params"]["gamma"], setup.reparam.values_np(z), rtol=1e-15)
    # the gradient phase starts at the exploration's best point
    assert first["iteration"] == 0 and first["params"] == explore["start_params"]
    assert [h["search_sims"] for h in res.history[1:] if "objective" in h] == [4, 5]
    # a resume after the run does not explore again
    again = T.tune(doc, tmp_path, resume=True, progress=False, figures=False)
    assert sum(h.get("phase") == "explore" for h in again.history) == 1


def test_resume_continues_same_trajectory(tmp_path):
    doc = cfg(tune__iterations=4)
    full = T.tune(doc, tmp_path / "full", progress=False, figures=False)

    def crash_after_two(stage, rec):  # after iteration 1 is checkpointed, as a kill would
        if rec["iteration"] == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        T.tune(doc, tmp_path / "part", progress=False, figures=False, callback=crash_after_two)
    shutil.copytree(tmp_path / "part", tmp_path / "finished")
    resumed = T.tune(doc, tmp_path / "part", resume=True, progress=False, figures=False)
    a = [h["params"]["gamma"] for h in full.history if "params" in h]
    b = [h["params"]["gamma"] for h in resumed.history if "params" in h]
    assert len(a) == len(b) == 4
    np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-10)
    np.testing.assert_allclose(resumed.params["gamma"], full.params["gamma"], rtol=1e-10)
    # --finish ends the interrupted run where it stood: no further gradient, the best validated iterate
    fin = T.tune(doc, tmp_path / "finished", finish=True, progress=False, figures=False)
    assert fin.stop_reason == "finished on request (--finish) after 2 of 4 iterations"
    assert [h["iteration"] for h in fin.history if "params" in h] == [0, 1]
    np.testing.assert_allclose(np.array([h["params"]["gamma"] for h in fin.history if "params" in h]), np.array(a[:2]), rtol=1e-10)
    assert (tmp_path / "finished" / "tuned.toml").is_file() and fin.metrics["stop_reason"] == fin.stop_reason
    # ... and --resume goes on from there along the same trajectory
    more = T.tune(doc, tmp_path / "finished", resume=True, progress=False, figures=False)
    assert more.stop_reason == "completed 4 iterations"
    np.testing.assert_allclose(np.array([h["params"]["gamma"] for h in more.history if "params" in h]), np.array(a), rtol=1e-10)
    np.testing.assert_allclose(more.params["gamma"], full.params["gamma"], rtol=1e-10)
    with pytest.raises(ParameterError, match="--finish: .* holds no checkpoint.npz"):
        T.tune(doc, tmp_path / "empty", finish=True, progress=False, figures=False)


def test_resume_continues_the_cma_baseline_from_its_last_generation(tmp_path):
    """A run killed during the CMA-ES baseline resumes it where it stood: the same candidates, and the
    simulations and generations of the uninterrupted baseline, each counted once."""
    doc = cfg(tune__iterations=1, tune__cma_evaluations=8, tune__cma_popsize=2, tune__validate_every=2)
    full = T.tune(doc, tmp_path / "full", progress=False, figures=False)
    seen = []

    def crash_in_cma(stage, rec):   # after generation 1 is checkpointed, as a kill would
        if stage == "cma":
            seen.append(rec["generation"])
            if rec["generation"] == 1:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        T.tune(doc, tmp_path / "part", progress=False, figures=False, callback=crash_in_cma)
    assert (tmp_path / "part" / T.CMA_CHECKPOINT).is_file()
    np.random.seed(12345)   # what ran in between may have drawn from NumPy's global generator
    later = []
    resumed = T.tune(doc, tmp_path / "part", resume=True, progress=False, figures=False,
                     callback=lambda stage, rec: later.append(rec["generation"]) if stage == "cma" else None)
    assert seen == [0, 1] and later == [2, 3]   # no generation repeated or lost
    a, b = full.cma, resumed.cma
    assert b["history"] == a["history"]
    assert (b["n_sims"], b["evaluations"], b["best_z"]) == (a["n_sims"], a["evaluations"], a["best_z"])
    # a resume after the baseline finished does not run it again; another baseline setting is refused
    again = T.tune(doc, tmp_path / "part", resume=True, progress=False, figures=False,
                   callback=lambda stage, rec: pytest.fail("a finished baseline ran again") if stage == "cma" else None)
    assert again.cma["history"] == a["history"]
    with pytest.raises(ParameterError, match=r"cma_popsize = 2, this run has 4.*delete cma_checkpoint.pkl"):
        T.tune(cfg(tune__iterations=1, tune__cma_evaluations=8, tune__cma_popsize=4, tune__validate_every=2),
               tmp_path / "part", resume=True, progress=False, figures=False)


def test_cma_baseline_keeps_its_validated_best_point_and_knows_it_only_from_a_resume_of_an_older_checkpoint(tmp_path):
    """The baseline records its best *validated* point next to its best training point: the lowest
    validation objective of its history, whose parameters re-evaluate to it. A checkpoint written before
    that record (no ``val_best_*``) resumes with the validated points known from its generation on;
    if an earlier generation validated lower, the point is said unknown, not replaced by a later one."""
    import pickle

    doc = cfg(tune__iterations=1, tune__cma_evaluations=8, tune__cma_popsize=2, tune__validate_every=1)
    setup = T.build_setup(doc)
    prob = T.Problem(setup)
    z0 = setup.reparam.init_z()
    prob.set_norm(prob.initial_norm(z0))
    full = T.cma_baseline(prob, z0, setup.settings, tmp_path / "full")
    vals = [r["val_objective"] for r in full["history"]]
    assert full["val_best_objective"] == min(vals) and full["val_best_from"] == 0
    assert full["val_best_generation"] == int(np.argmin(vals))
    again = float(prob.objective(np.asarray(full["val_best_z"]), "val")["J"])
    np.testing.assert_allclose(again, full["val_best_objective"], rtol=1e-12)
    assert full["val_best_params"] == prob.reparam.value_lists(np.asarray(full["val_best_z"]))
    # an older checkpoint after generation 1: the same state without the validated-best record
    part = tmp_path / "part"
    part.mkdir()
    calls = []

    def stop_after_1(stage, rec):
        calls.append(rec["generation"])
        if rec["generation"] == 1:
            raise KeyboardInterrupt

    np.random.seed(0)
    with pytest.raises(KeyboardInterrupt):
        T.cma_baseline(prob, z0, setup.settings, part, callback=stop_after_1)
    ckpt = part / T.CMA_CHECKPOINT
    st = pickle.loads(ckpt.read_bytes())
    assert st["val_best_generation"] == int(np.argmin(vals[:2]))
    for k in ("val_best_f", "val_best_z", "val_best_generation", "val_best_from"):
        del st[k]
    ckpt.write_bytes(pickle.dumps(st))
    res = T.cma_baseline(prob, z0, setup.settings, part, resume=True)
    assert res["history"] == full["history"] and res["val_best_from"] == 2
    unknown = min(vals[:2]) < min(vals[2:])   # the lowest validation before the record began
    assert (res["val_best_params"] is None) == unknown and ("val_best_note" in res) == unknown
    if not unknown:
        assert res["val_best_params"] == full["val_best_params"]
    # the rule itself, on a history whose lowest validation is before the record began
    from ctrljax.tuning.baseline import _validated_best

    hist = [dict(val_objective=0.5), dict(val_objective=0.9), dict(val_objective=0.7)]
    gone = _validated_best(prob, hist, 0.7, z0, 2, val_from=1)
    assert gone["val_best_objective"] == 0.5 and gone["val_best_params"] is None and "before 1" in gone["val_best_note"]
    kept = _validated_best(prob, hist[1:], 0.7, z0, 2, val_from=1)
    assert kept["val_best_objective"] == 0.7 and kept["val_best_params"] == prob.reparam.value_lists(z0)


def test_lbfgs_descends_counts_every_line_search_trial_and_resumes(tmp_path):
    doc = cfg(tune__optimizer="lbfgs", tune__iterations=3)
    full = T.tune(doc, tmp_path / "full", progress=False, figures=False)
    recs = [h for h in full.history if "objective" in h]
    assert full.stop_reason == "completed 3 iterations" and len(recs) == 3
    # every accepted line-search trial decreased the training objective (Armijo), and was the next iterate
    objs = [h["objective"] for h in recs]
    assert all(b < a for a, b in zip(objs, objs[1:])), objs
    assert all(h["accepted"] and 0 < h["step_length"] <= 1 for h in recs)
    assert [h["gradient_reused"] for h in recs] == [False, True, True]   # the trial's gradient is the next iteration's
    # one training scenario: each trial and each fresh gradient is one simulation, and every one is counted
    spent = np.cumsum([h["linesearch_trials"] + (0 if h["gradient_reused"] else 1) for h in recs])
    assert [h["train_sims"] for h in recs] == spent.tolist()
    assert [h["search_sims"] for h in recs] == [0] + spent[:-1].tolist()
    assert [h["objective_sims"] for h in recs] == [1] + spent[:-1].tolist()
    assert "linesearch_trials" in (tmp_path / "full" / "history.csv").read_text().splitlines()[0]

    # a resume recomputes the gradient the interrupted process held, and goes on along the same iterates
    def crash_after_one(stage, rec):
        if rec["iteration"] == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        T.tune(doc, tmp_path / "part", progress=False, figures=False, callback=crash_after_one)
    resumed = T.tune(doc, tmp_path / "part", resume=True, progress=False, figures=False)
    again = [h for h in resumed.history if "objective" in h]
    assert [h["gradient_reused"] for h in again] == [False, False, True]
    np.testing.assert_allclose(np.array([h["params"]["gamma"] for h in again]), np.array([h["params"]["gamma"] for h in recs]), rtol=1e-10)
    np.testing.assert_allclose(resumed.params["gamma"], full.params["gamma"], rtol=1e-10)
    assert again[-1]["train_sims"] == recs[-1]["train_sims"] + 1   # the recomputed gradient is counted too


def test_lbfgs_stops_when_the_line_search_finds_no_decrease(tmp_path, monkeypatch):
    real = T.Problem.value_and_grad
    calls = {"n": 0}

    def worse_after_the_first(self, z):   # every trial scores worse than the iterate it starts from
        aux, g = real(self, z)
        calls["n"] += 1
        return (aux if calls["n"] == 1 else dict(aux, J=aux["J"] + 1.0)), g

    monkeypatch.setattr(T.Problem, "value_and_grad", worse_after_the_first)
    res = T.tune(cfg(tune__optimizer="lbfgs", tune__linesearch_steps=2), tmp_path, progress=False, figures=False)
    rec = [h for h in res.history if "objective" in h]
    assert len(rec) == 1 and rec[0]["linesearch_trials"] == 2 and not rec[0]["accepted"] and calls["n"] == 3
    assert res.stop_reason.startswith("iteration 0: the line search found no decrease") and "0.5" in res.stop_reason
    np.testing.assert_allclose(res.params["gamma"], ctrljax.load_config("ex1-feasible").params["gamma"], rtol=1e-12)


def _spoil(at: set, how: str):
    """A train_step that spoils the calls numbered in ``at`` (1-based): a NaN gradient entry, or one
    training scenario reported failed."""
    real = T.train_step
    calls = {"n": 0}

    def step(prob, z, opt_state, optimizer):
        aux, g, z_new, opt_state = real(prob, z, opt_state, optimizer)
        calls["n"] += 1
        if calls["n"] in at:
            if how == "nan":
                g = g.copy()
                g[1] = np.nan
            else:
                aux = dict(aux, ok=np.zeros_like(aux["ok"]))
        return aux, g, z_new, opt_state

    return step


@pytest.mark.parametrize("how", ["nan", "failed"])
def test_a_rejected_iterate_is_retried_at_half_the_step(tmp_path, monkeypatch, how):
    """A non-finite gradient, or fewer training scenarios ok than at the last accepted iterate: the
    step from that iterate is retried half as long (Adam's update from its state before the step,
    so the retry lies on the segment from the accepted iterate to the rejected one)."""
    monkeypatch.setattr(T.run, "train_step", _spoil({2}, how))
    res = T.tune(cfg(tune__iterations=3), tmp_path, progress=False, figures=False)
    assert res.stop_reason == "completed 3 iterations"
    h = [r for r in res.history if "params" in r]
    assert [bool(r.get("rejected")) for r in h] == [False, True, False]
    assert ("non-finite" if how == "nan" else "more training scenario(s) failed") in h[1]["event"]
    assert "val_objective" not in h[1] and "x0.5" in h[1]["event"]
    rp = T.build_setup(cfg()).reparam
    z = [rp.to_z(np.asarray(r["params"]["gamma"])) for r in h]
    np.testing.assert_allclose(z[2], z[0] + 0.5 * (z[1] - z[0]), rtol=1e-11, atol=1e-11)   # logit round trip in float64
    assert all(np.all(np.isfinite(v)) for v in res.params.values())


def test_repeated_rejections_stop_with_the_last_good_parameters(tmp_path, monkeypatch):
    monkeypatch.setattr(T.run, "train_step", _spoil({2, 3, 4}, "nan"))
    res = T.tune(cfg(tune__iterations=5, tune__max_backtracks=2), tmp_path, progress=False, figures=False)
    assert "non-finite" in res.stop_reason and "iteration 3" in res.stop_reason and "after 2 backtracks" in res.stop_reason
    assert [bool(r.get("rejected")) for r in res.history if "params" in r] == [False, True, True, True]
    assert all(np.all(np.isfinite(v)) for v in res.params.values())
    # the returned parameters are the last good (validated) iterate, and the TOML holds them
    loaded = ctrljax.load_config("ex1-feasible", config_file=tmp_path / "tuned.toml")
    np.testing.assert_allclose(loaded.params["gamma"], res.params["gamma"])
    assert math.isfinite(res.metrics["validation"]["after"]["objective"])


@pytest.mark.parametrize("outside", [2, 99])
def test_a_step_out_of_the_hurwitz_set_is_halved(tmp_path, monkeypatch, outside):
    """n_m > 2: a step whose l leaves the Hurwitz set is halved without a solve until it is back in
    (here the check reports the first ``outside`` proposals of iteration 0 as outside); if every
    halving is outside, the run stops with the last good parameters."""
    proposals, calls = [], []
    real = T.run.train_step

    def step(prob, z, opt_state, opt):
        out = real(prob, z, opt_state, opt)
        proposals.append(np.asarray(out[2]))
        return out

    def check(arrays, orders):
        calls.append(1)
        return "l[1,:]=[...] makes the observer non-Hurwitz" if len(calls) <= outside else None

    monkeypatch.setattr(T.run, "train_step", step)
    monkeypatch.setattr(T.run, "_hurwitz_problem", check)
    res = T.tune(cfg(tune__iterations=2, tune__max_backtracks=3), tmp_path, progress=False, figures=False)
    h = [r for r in res.history if "params" in r]
    rp = T.build_setup(cfg()).reparam
    z0 = rp.to_z(np.asarray(h[0]["params"]["gamma"]))
    if outside == 2:
        assert res.stop_reason == "completed 2 iterations" and "taken x0.25" in h[0]["event"]
        z1 = rp.to_z(np.asarray(h[1]["params"]["gamma"]))
        np.testing.assert_allclose(z1, z0 + 0.25 * (proposals[0] - z0), rtol=1e-11, atol=1e-11)
    else:
        assert len(calls) == 1 + 3 and "after 3 halvings" in res.stop_reason and "iteration 0" in res.stop_reason
        assert len(h) == 1
        np.testing.assert_allclose(res.z, z0, rtol=1e-12)   # the last good = the validated start


def test_sigterm_mid_tuning_then_resume(tmp_path):
    """A real ``ctrljax tune`` process gets SIGTERM between checkpoints (issue 15): it exits 143
    leaving complete files only, and --resume continues from its checkpoint to the end."""
    import tomli_w

    from tests.test_faults import start, wait_for

    n_it = 10
    doc = cfg(tune__iterations=n_it, tune__patience=1000)
    path = tmp_path / "tune.toml"
    path.write_text(tomli_w.dumps(doc))
    out = tmp_path / "out"
    proc = start(["tune", path, "--out", out, "--no-progress", "--no-baseline"], tmp_path)
    wait_for(lambda: (out / "checkpoint.npz").exists(), proc, what="the first checkpoint")
    time.sleep(1.0)                          # the signal lands inside an iteration or a write
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")], "a temporary file was left"
    with np.load(out / "checkpoint.npz") as ck:
        done = json.loads(bytes(ck["meta"]).decode())["iteration"]
    assert 1 <= done < n_it
    history = [h["iteration"] for h in json.loads((out / "history.json").read_text())]
    assert history in (list(range(done)), list(range(done - 1)))   # history is written just after the checkpoint
    assert not (out / "tuned.toml").exists()
    res = T.tune(path, out, resume=True, progress=False, figures=False)
    assert [h["iteration"] for h in res.history if "params" in h] == list(range(n_it))   # none lost or repeated
    assert res.stop_reason == f"completed {n_it} iterations"
    assert json.loads((out / "metrics.json").read_text())["stop_reason"] == res.stop_reason


def test_tune_check_script_refuses_a_folder_without_a_run(tmp_path):
    """scripts/tune_check.py needs the --out folder of a finished run; anything else is a clear error."""
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "scripts" / "tune_check.py"), str(root / "sweeps" / "tune_ex1_5s.toml"),
                          str(tmp_path)], capture_output=True, text=True, cwd=root)
    assert out.returncode != 0
    assert "checkpoint.npz does not exist" in out.stderr and "ctrljax tune" in out.stderr, out.stderr[-500:]


def test_tuning_budgets_imports_a_finished_tune_run_as_its_gradient_and_cma_runs(tmp_path):
    """``benchmarks/tuning_budgets.py --import-tune``: a ``ctrljax tune`` output becomes the script's
    runs, the gradient path as (search simulations, validation objective) of its history and the
    baseline's validated best by simulations, with the same parameters and validation changes; a config
    of another objective is refused, naming the section."""
    from benchmarks import tuning_budgets as tb

    doc = cfg(tune__iterations=2, tune__cma_evaluations=4, tune__cma_popsize=2, tune__validate_every=1)
    res = T.tune(doc, tmp_path / "run", progress=False, figures=False)
    grad, cma = tb.imported_runs(doc, doc, str(tmp_path / "run"))
    assert grad["method"] == "gradient (init)" and cma["method"] == "cma-es" and grad["seed"] == cma["seed"] == 0
    assert grad["curve"] == [(r["search_sims"], r["val_objective"]) for r in res.history if "val_objective" in r]
    assert cma["curve"] == [(r["n_sims"], r["val_objective"]) for r in res.cma["history"] if "val_objective" in r]
    # the baseline's reported point is its validated best (the curve's minimum), as the gradient tuner's
    assert cma["sims"] == res.cma["n_sims"] and cma["point"] == "validated best" and cma["params"] == res.cma["val_best_params"]
    np.testing.assert_allclose(np.ravel(grad["params"]["gamma"]), np.ravel(res.params["gamma"]), rtol=1e-15)
    assert grad["validation"] is None and "check" not in grad   # another grid's report; no check_t1 here
    # a file comparing CMA-ES at more simulations than the baseline ran leaves the baseline out, never a gradient run
    assert tb.reaching_budget([grad, cma], cma["sims"]) == ([grad, cma], [])
    assert tb.reaching_budget([grad, cma], cma["sims"] + 1) == ([grad], [cma])
    with pytest.raises(SystemExit, match=r"\[objective\] differs"):
        tb.imported_runs(cfg(objective__max_u=0.5), doc, str(tmp_path / "run"))


def test_start_values_begins_at_the_given_values_with_the_initial_gains_as_the_reference(tmp_path):
    """``[tune] start = "values"``: the gradient phase begins at each trainable's ``start`` (one counted
    evaluation of the training batch), while the normalisation and the before/after report stay at the
    initial parameters, as for every start; inconsistent configs are refused, naming the fix."""
    doc = cfg(tune__iterations=1, tune__start="values", trainable__gamma={"lower": 0.1, "upper": 20.0, "start": 3.0})
    res = T.tune(doc, tmp_path / "values", progress=False, figures=False)
    rec = res.history[0]
    assert (rec["phase"], rec["start"], rec["given"]) == ("explore", "values", ["gamma"])
    np.testing.assert_allclose(rec["start_params"]["gamma"], 3.0, rtol=1e-12)
    setup = T.build_setup(doc)
    assert rec["search_sims"] == len(setup.train_labels)
    # the recorded objective is the training batch's at the given values (the same compiled population solve)
    prob = T.Problem(setup)
    z0 = setup.reparam.init_z()
    prob.set_norm(prob.initial_norm(z0))
    z_start = setup.reparam.to_z(np.concatenate([np.full(len(t.index), 3.0) for t in setup.trainables]))
    assert float(prob.population_objective(z_start[None, :], "train")[0]) == pytest.approx(rec["explore_objective"], rel=1e-12)
    # the report's "before" is the initial gains' (the report function at z0), not the start's
    from ctrljax.tuning.report import _before_after

    before = res.metrics["validation"]["before"]["objective"]
    assert before == pytest.approx(_before_after(prob, z0, z0)["validation"]["before"]["objective"], rel=1e-12)
    first = next(r for r in res.history if r.get("iteration") == 0 and "objective" in r)
    assert before != pytest.approx(first["val_objective"], rel=1e-6)
    with pytest.raises(ParameterError, match='set start = "values"'):
        T.build_setup(cfg(trainable__gamma={"lower": 0.1, "upper": 20.0, "start": 3.0}))
    with pytest.raises(ParameterError, match="no trainable has a start"):
        T.build_setup(cfg(tune__start="values"))
    with pytest.raises(ParameterError, match="not strictly inside"):
        T.build_setup(cfg(tune__start="values", trainable__gamma={"lower": 0.1, "upper": 20.0, "start": 30.0}))
