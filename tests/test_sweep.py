"""Batched sweeps (issue 3): design, chunking, durability, sharding, bad input.

Every sweep here uses ex1-feasible over 0.3 s with 31 save points and chunk = 2, so the whole
file compiles the chunk function once (plus one compile of ``simulate`` for the one-by-one
check and one in the 2-device subprocess, which runs in parallel with the rest).

Tolerances for vmapped vs one-by-one and sharded vs unsharded: a vmapped (or per-device)
while loop fuses its arithmetic differently from the unbatched one, so the adaptive step
sequences agree only to the last bits -- and may even differ in length (measured: 151 vs 167
steps for one run, sharded vs unsharded). The results are two solutions that each meet the
local error test |err| <= atol + rtol |x| (rtol = 1e-6, atol = 1e-8, |x_{m,1}| <= Y_MAX = 1
here), so they differ by the global error, a small multiple of that over this short,
contracting horizon: states and e get E_TOL = 10 (atol + rtol Y_MAX). Derived metrics get the
bound that follows from it: |e|/bound -> E_TOL / min mu; IAE = int |e| -> t1 E_TOL;
ISE = int e^2 -> 2 IAE E_TOL; int (e/mu)^2 -> 2 IAE E_TOL / min mu^2 (each plus 10 rtol for
the cost states' own error control). The control v is a high-gain function of e
(max|v| / max|e| = 88 here, measured: V_GAIN = 100), so |delta v| <= V_GAIN E_TOL and the
v-derived metrics get: max|v| -> V_GAIN E_TOL, max|u| (u ~ c v) -> c V_GAIN E_TOL,
int v^2 -> 2 sqrt(t1 int v^2) V_GAIN E_TOL (Cauchy-Schwarz), TV/s of v -> 2 (grid points in
the window) V_GAIN E_TOL / window (each plus 10 rtol relative). The last step's states are driven
by v: dx_2/dt = u + f with u ~ c v (1) and dx_hat_2/dt = c_hat v + ... (7), so x_2 - x_hat_2 of each
solution can be off by (c + c_hat) V_GAIN E_TOL t1 (c_hat = c here), and observer_error_rms of
step 2 gets E_TOL plus twice that (measured on run 5 against Dopri8 at rtol 1e-10: the rtol-1e-6
solutions are off by 2.7e-5 to 1.8e-4, the bound is 3.0e-4 each). A wrong row, a wrong padding or
a lost parameter changes the results by 1e-3 or more.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import equinox as eqx
import numpy as np
import pytest

import ctrljax
from ctrljax.params import ParameterError
from ctrljax import sweep as sw
from ctrljax.sampling import build_design, latin_hypercube, parse_axis
from tests.helpers import edited_config

RTOL, ATOL = 1e-6, 1e-8  # set below (looser than the examples' defaults: the bounds need few steps)
T1, Y_MAX = 0.3, 1.0
E_TOL = 10 * (ATOL + RTOL * Y_MAX)
MU_MIN = 0.25            # mu(t) >= mu(0.3) = 0.281 on [0, 0.3]
V_GAIN, C_HYST = 100.0, 5.0   # max|v|/max|e| (88 measured with c_hat fixed at c = 5), hysteresis slope c
# the batching tests run the oracle c_hat = c = 5 (the regime V_GAIN was measured in): the adaptive
# default starts at c_hat = 0.05, where v = bracket / c_hat is 100x larger and chatters
ORACLE = {"c_hat_law": "fixed", "c_hat0": 5.0}
N_SAVE = 31
X0 = [0.1, 0.25, 0.9, 0.0, 0.15]     # 0.9 >= mu0 = 0.5: infeasible start
GAMMA = [1.5, 1.0, 1.5, 2.0, 1.2]

BASE = {
    "sweep": {"example": "ex1-feasible", "seed": 3, "chunk": 2, "trajectory_points": 11},
    "set": {"t1": 0.3, "n_save": 31, "rtol": RTOL, "atol": ATOL, **ORACLE},
    "axes": {
        "x0[1,1]": {"kind": "list", "values": X0},
        "gamma[1,1]": {"kind": "list", "values": GAMMA},
    },
}


def cfg(**changes):
    return edited_config(BASE, **changes)


def assert_same_dataset(a, b):
    assert list(a.data_vars) == list(b.data_vars) and list(a.coords) == list(b.coords)
    for v in list(a.data_vars) + list(a.coords):
        x, y = a[v].values, b[v].values
        if x.dtype.kind in "fc":
            np.testing.assert_array_equal(x, y, err_msg=v)  # NaN == NaN here
        else:
            assert (x == y).all(), v


def tolerance(name, want, iae):
    """(rtol, atol) for comparing two solutions of the same run, see the module docstring."""
    if name in ("e", "y", "final_abs_e", "t_end"):
        return 0.0, E_TOL
    if name == "observer_error_rms":  # (run, output, step): the last step's x_hat_n is driven by c_hat v (7)
        return 0.0, np.array([E_TOL, E_TOL + 2 * (C_HYST + ORACLE["c_hat0"]) * V_GAIN * E_TOL * T1])
    if name == "max_funnel_ratio":
        return 0.0, E_TOL / MU_MIN
    if name == "IAE":
        return 10 * RTOL, T1 * E_TOL
    if name == "ISE":
        return 10 * RTOL, 2 * iae * E_TOL
    if name == "ISE_normalised":
        return 10 * RTOL, 2 * iae * E_TOL / MU_MIN**2
    dv = V_GAIN * E_TOL
    if name == "max_abs_v":
        return 10 * RTOL, dv
    if name == "max_abs_u":
        return 10 * RTOL, C_HYST * dv
    if name == "control_energy":
        return 10 * RTOL, 2 * np.sqrt(T1 * np.abs(want)) * dv
    if name == "v_variation_rate":
        window_points = int(np.ceil(0.75 * (N_SAVE - 1))) + 1
        return 10 * RTOL, 2 * window_points * dv / (0.75 * T1)
    raise KeyError(name)


def assert_close(name, got, want, iae):
    got, want = np.asarray(got, float), np.asarray(want, float)
    assert np.array_equal(np.isnan(got), np.isnan(want)), name
    rtol, atol = tolerance(name, want, np.asarray(iae, float))
    ok = np.isnan(want) | (np.abs(got - want) <= atol + rtol * np.abs(want))
    assert ok.all(), f"{name}: max |diff| {np.nanmax(np.abs(got - want)):.3g}, got {got[~ok]}, want {want[~ok]}"


def assert_runs_close(got, want, names=sw.METRIC_NAMES + ("observer_error_rms", "e", "y", "t_end")):
    assert np.nanmax(np.abs(want["y"].values)) <= Y_MAX
    iae = want["IAE"].values
    for name in names:
        extra = (1,) * (want[name].ndim - iae.ndim)
        assert_close(name, got[name].values, want[name].values, iae.reshape(iae.shape + extra) if name.startswith("IS") else iae.mean())


SHARDED_SCRIPT = textwrap.dedent(
    """
    import sys, jax
    assert len(jax.devices()) == 2, jax.devices()
    import json
    from ctrljax.sweep import run_sweep
    doc = json.loads(sys.argv[1])
    ds = run_sweep(doc, sys.argv[2], devices=2, progress=False, _print=False, plots=False)
    print("sharded ok", len(ds.run))
    """
)


@pytest.fixture(scope="module", autouse=True)
def sharded_proc(tmp_path_factory):
    """Start the 2-device run first: it compiles on the second core while the rest runs."""
    out = tmp_path_factory.mktemp("sharded") / "out"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(
        [sys.executable, "-c", SHARDED_SCRIPT, json.dumps(BASE), str(out)],
        env=env, cwd=Path(__file__).resolve().parents[1], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    yield proc, out
    if proc.poll() is None:
        proc.kill()


@pytest.fixture(scope="module", autouse=True)
def counted_chunk_function():
    """Every sweep of this module solves through one counted copy of the chunk function: a
    second trace (another batch size, say from a last chunk left unpadded) raises at once."""
    counted = eqx.debug.assert_max_traces(sw._chunk, max_traces=1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sw, "_solve_chunk", eqx.filter_jit(counted))
        yield counted


@pytest.fixture(scope="module")
def base_run(tmp_path_factory, sharded_proc, counted_chunk_function):
    out = tmp_path_factory.mktemp("base") / "out"
    ds = sw.run_sweep(cfg(), out, progress=False, _print=False)
    return ds, out, eqx.debug.get_num_traces(counted_chunk_function)


# ---------------------------------------------------------------------------------------
# design (no solves)
# ---------------------------------------------------------------------------------------
def test_design_product_zip_and_random_block():
    spec = sw.load_sweep({
        "sweep": {"example": "ex2", "seed": 0, "samples": 4},
        "axes": {
            "gamma": {"kind": "grid", "start": 1.0, "stop": 2.0, "num": 3},
            "rho[2]": {"kind": "list", "values": [0.5, 1.0]},
            "c[2]": {"kind": "list", "values": [4.0, 6.0]},
            "d_amp[1,2]": {"kind": "uniform", "low": 0.0, "high": 0.05},
            "ref_scale": {"kind": "normal", "mean": 1.0, "std": 0.1, "low": 0.8, "high": 1.2},
        },
    })
    d = spec.design
    assert spec.n_runs == 3 * 2 * 4
    # grid outermost, list zipped, random block innermost and the same for every grid/list point
    np.testing.assert_array_equal(d["gamma"][:8], 1.0)
    np.testing.assert_array_equal(np.unique(d["gamma"]), [1.0, 1.5, 2.0])
    assert set(zip(d["rho[2]"], d["c[2]"])) == {(0.5, 4.0), (1.0, 6.0)}
    np.testing.assert_array_equal(d["d_amp[1,2]"][:4], d["d_amp[1,2]"][4:8])
    assert np.all((d["ref_scale"] >= 0.8) & (d["ref_scale"] <= 1.2))
    # the parameters reach the right entries
    p = sw.run_params(spec, [5])
    assert np.all(p["gamma"][0] == d["gamma"][5])
    assert p["rho"][0, 1] == d["rho[2]"][5] and p["rho"][0, 0] == spec.base.params["rho"][0]
    assert p["d_amp"][0, 0, 1] == d["d_amp[1,2]"][5]


def test_lhs_is_stratified_and_seeded():
    rng = np.random.default_rng(0)
    u = latin_hypercube(rng, 50)
    np.testing.assert_array_equal(np.sort(np.floor(u * 50)), np.arange(50))
    doc = {"sweep": {"example": "ex1-feasible", "seed": 7, "samples": 20},
           "axes": {"x0[1,1]": {"kind": "lhs", "low": -0.2, "high": 0.2},
                    "x0[2,1]": {"kind": "lhs", "low": -0.3, "high": 0.1}}}
    a, b = sw.load_sweep(doc).design, sw.load_sweep(doc).design
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
        lo, hi = doc["axes"][k]["low"], doc["axes"][k]["high"]
        np.testing.assert_array_equal(np.sort(np.floor((a[k] - lo) / (hi - lo) * 20)), np.arange(20))
    doc["sweep"]["seed"] = 8
    assert not np.array_equal(sw.load_sweep(doc).design["x0[1,1]"], a["x0[1,1]"])


def test_sweep_solver_tolerances_are_the_ones_the_tests_assume():
    o = sw.load_sweep(cfg()).base.options
    assert (o.rtol, o.atol, o.t1, o.n_save) == (RTOL, ATOL, 0.3, 31)


def test_ready_configs_parse():
    root = Path(__file__).resolve().parents[1] / "sweeps"
    files = sorted(p for p in root.glob("*.toml") if not p.name.startswith("tune_"))
    assert {"mc_ex1_feasible_ic.toml", "gain_grid_ex2.toml", "robustness_hysteresis.toml"} <= {p.name for p in files}
    for p in files:
        spec = sw.load_sweep(p)
        assert spec.n_runs >= 1
        assert spec.doc["sweep"].get("description")
    assert sw.load_sweep(root / "mc_ex1_feasible_ic.toml").n_runs >= 1000


# ---------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "changes, words",
    [
        ({"axes__gammma": {"kind": "grid", "values": [1.0]}}, ["gammma", "valid names", "gamma", "x0"]),
        ({"axes__gamma": {"kind": "grid", "values": []}}, ["gamma", "no values"]),
        ({"axes__gamma": {"kind": "grid", "start": 1.0, "stop": 2.0, "num": 0}}, ["gamma", "num=0"]),
        ({"axes__rho[1]": {"kind": "uniform", "low": 2.0, "high": 1.0}}, ["rho[1]", "low < high", "low=2.0"]),
        ({"axes__c[1]": {"kind": "normal", "mean": 5.0, "std": -1.0}}, ["c[1]", "std > 0", "std=-1.0"]),
        ({"axes__c[1]": {"kind": "beta", "a": 1}}, ["c[1]", "kind='beta'", "lhs"]),
        ({"axes__D[1]": {"kind": "uniform", "lo": 0.1, "high": 1.0}}, ["D[1]", "lo", "low, high"]),
        ({"axes__x0[1,9]": {"kind": "list", "values": [0.0] * 5}}, ["x0[1,9]", "out of range"]),
        ({"axes__t1": {"kind": "grid", "values": [1.0, 2.0]}}, ["t1", "static option", "[set]"]),
        ({"axes__x0[1,1]": {"kind": "list", "values": [0.1, 0.2]}}, ["equal lengths"]),
        ({"axes__d_amp[1,2]": {"kind": "uniform", "low": 0.0, "high": 0.1}}, ["samples"]),
        ({"sweep__chunk": 0}, ["chunk=0", ">= 1"]),
        ({"sweep__seed": -1}, ["seed=-1"]),
        ({"sweep__sample": 3}, ["sample", "valid keys"]),
        ({"sweep__example": None}, ["example"]),
        # a sample that breaks a constraint of the paper: c > D
        ({"axes__D[1]": {"kind": "list", "values": [0.5, 0.5, 0.5, 6.0, 0.5]}}, ["run 3", "D[1]=6", "c > D", "Narrow"]),
        ({"axes__gamma[2,2]": {"kind": "list", "values": [1.0, 1.0, -1.0, 1.0, 1.0]}}, ["run 2", "gamma", "> 0"]),
    ],
)
def test_bad_config(changes, words):
    with pytest.raises(ParameterError) as err:
        sw.load_sweep(cfg(**changes))
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_bad_chunk_and_devices(tmp_path):
    with pytest.raises(ParameterError, match="chunk=-2"):
        sw.run_sweep(cfg(), tmp_path / "a", chunk=-2, progress=False)
    with pytest.raises(ParameterError, match="--devices 99: only 1"):
        sw.run_sweep(cfg(), tmp_path / "b", devices=99, progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_cli_bad_input_exits_2(tmp_path, capsys):
    from ctrljax.cli import main

    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nexample = "ex1-feasible"\n[axes."x0[1,1]"]\nkind = "grid"\nvalues = []\n')
    with pytest.raises(SystemExit) as ex:
        main(["sweep", str(path), "--out", str(tmp_path / "o")])
    assert ex.value.code == 2
    msg = capsys.readouterr().err
    assert "x0[1,1]" in msg and "no values" in msg and msg.count("\n") == 1
    with pytest.raises(SystemExit) as ex:
        main(["sweep", str(path), "--out", str(tmp_path / "o"), "--chunk", "0"])
    assert ex.value.code == 2 and "--chunk 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ex:
        main(["sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")])
    assert ex.value.code == 2 and "file not found" in capsys.readouterr().err


def test_refuses_existing_dir_and_unwritable_dir(tmp_path):
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    with pytest.raises(ParameterError, match="already exists.*--resume"):
        sw.run_sweep(cfg(), existing, progress=False)
    assert (existing / "keep.txt").read_text() == "mine" and len(list(existing.iterdir())) == 1
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(ParameterError, match="cannot write there"):
        sw.run_sweep(cfg(), blocker / "out", progress=False)
    with pytest.raises(ParameterError, match="holds no sweep"):
        sw.run_sweep(cfg(), tmp_path / "empty", resume=True, progress=False)


def test_resume_refuses_a_different_config(tmp_path):
    out = tmp_path / "out"
    sw._prepare_dir(out, sw.load_sweep(cfg()), resume=False)  # what a started sweep leaves
    other = copy.deepcopy(BASE)
    other["axes"]["gamma[1,1]"]["values"] = [1.5, 1.0, 1.5, 2.0, 1.3]
    with pytest.raises(ParameterError, match="config differs.*doc"):
        sw.run_sweep(other, out, resume=True, progress=False)
    with pytest.raises(ParameterError, match="chunk=4 differs from the stored chunk=2"):
        sw.run_sweep(cfg(), out, resume=True, chunk=4, progress=False)
    meta = json.loads((out / "sweep.json").read_text())
    meta["devices"]["count"] = 2
    (out / "sweep.json").write_text(json.dumps(meta))
    with pytest.raises(ParameterError, match="started on 2 cpu device.*--devices 2"):
        sw.run_sweep(cfg(), out, resume=True, progress=False)


# ---------------------------------------------------------------------------------------
# runs (one compile of the chunk function for everything below)
# ---------------------------------------------------------------------------------------
def test_dataset_layout_and_files(base_run):
    ds, out, _ = base_run
    assert ds.sizes["run"] == 5 and list(ds["output"].values) == ["y1", "y2"]
    np.testing.assert_array_equal(ds["x0_1_1"].values, X0)
    assert ds["x0_1_1"].attrs["parameter"] == "x0[1,1]"
    for name in sw.METRIC_NAMES + ("observer_error_rms", "status", "failure_time", "e", "y"):
        assert name in ds
    assert ds.sizes["time"] == 11
    for f in ("results.nc", "summary.json", "sweep.json", "plots/funnel_envelope.png",
              "plots/metric_histograms.png", "plots/metrics_vs_x0_1_1.png", "plots/metrics_vs_gamma_1_1.png"):
        assert (out / f).is_file(), f
    assert sorted(p.name for p in (out / "chunks").iterdir()) == [f"chunk_{k:06d}.npz" for k in range(3)]
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["ctrljax_version"] == ctrljax.__version__ and meta["identity"]["doc"] == json.loads(json.dumps(BASE))
    assert_same_dataset(sw.load_results(out), ds)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status_counts"]["infeasible_start"] == 1 and summary["success_rate"] == pytest.approx(0.8)
    assert summary["worst_runs"][0]["run"] == 2 and summary["worst_runs"][0]["inputs"]["x0[1,1]"] == 0.9
    # inputs are coordinates on `run`, with their axis settings as plain attributes (issue 14)
    assert sw.input_names(ds) == ["x0_1_1", "gamma_1_1"] and "x0_1_1" in ds.coords
    np.testing.assert_array_equal(ds["gamma_1_1"].attrs["values"], GAMMA)
    assert ds["time"].attrs["units"] == "s" and ds.attrs["funnel_mu0"] == 0.5


def test_inputs_unstack_into_an_nd_array(base_run):
    """ds.set_index(run=[inputs]).unstack("run"): one labelled axis per input (issue 14)."""
    ds, _, _ = base_run
    grid = ds.set_index(run=["x0_1_1", "gamma_1_1"]).unstack("run")
    assert grid["ISE_normalised"].dims == ("output", "x0_1_1", "gamma_1_1")
    for i, (x0, g) in enumerate(zip(X0, GAMMA)):
        assert grid["num_steps"].sel(x0_1_1=x0, gamma_1_1=g).item() == ds["num_steps"].values[i]


def test_padding_means_one_trace(base_run, counted_chunk_function):
    """5 runs in chunks of 2: the last chunk is padded, so the chunk function is traced exactly
    once (counted_chunk_function raises on a second trace, in this test or any later sweep)."""
    ds, _, traces = base_run
    assert traces == 1
    # padded rows are dropped: exactly the 5 runs, in order
    np.testing.assert_array_equal(ds["run"].values, np.arange(5))


def test_failed_run_marked_and_others_unaffected(base_run, tmp_path):
    ds, _, _ = base_run
    status = list(ds["status_name"].values)
    assert status == ["ok", "ok", "infeasible_start", "ok", "ok"]
    assert ds["failure_time"].values[2] == 0.0 and np.isnan(ds["failure_time"].values[[0, 1, 3, 4]]).all()
    assert np.isnan(ds["e"].values[2, 1:]).all() and ds["max_funnel_ratio"].values[2, 0] == pytest.approx(1.8)
    # the same feasible runs without the infeasible one (so with other chunk partners)
    keep = [0, 1, 3, 4]
    doc = copy.deepcopy(BASE)
    doc["axes"]["x0[1,1]"]["values"] = [X0[i] for i in keep]
    doc["axes"]["gamma[1,1]"]["values"] = [GAMMA[i] for i in keep]
    other = sw.run_sweep(doc, tmp_path / "o", progress=False, _print=False, plots=False)
    assert (other["status"].values == 0).all()
    assert_runs_close(other, ds.isel(run=keep))


def test_vmapped_equals_one_by_one(base_run):
    """The batching: each row of the vmapped, padded chunks is the run simulate() solves alone.
    (Both read the metrics from ctrljax.metrics.run_metrics, pinned by test_metrics.py.)"""
    ds, _, _ = base_run
    for i in (1, 2, 4):
        r = ctrljax.simulate("ex1-feasible", overrides=[f"x0[1,1]={X0[i]}", f"gamma[1,1]={GAMMA[i]}", f"rtol={RTOL}", f"atol={ATOL}",
                                                      "c_hat_law=fixed", "c_hat0=5"], t1=T1, n_save=31)
        assert r.status == ds["status_name"].values[i]
        row = ds.isel(run=i)
        iae = row["IAE"].values
        for o, out in enumerate(r.metrics["outputs"]):
            for name in sw.METRIC_NAMES:
                assert_close(name, row[name].values[o], out[name], iae[o])
            n = len(out["observer_error_rms"])
            assert_close("observer_error_rms", row["observer_error_rms"].values[o, :n], out["observer_error_rms"], iae[o])
        idx = np.searchsorted(r.t, ds["time"].values)
        assert_close("e", row["e"].values, r.e[idx], iae)
        assert_close("y", row["y"].values, r.y[idx], iae)
        if r.status != "ok":
            assert row["failure_time"].values == 0.0


def test_runs_over_the_first_pass_budget_continue_rebatched_to_the_same_results(base_run, tmp_path, monkeypatch):
    """first_pass_steps below the runs' step counts: every feasible run stops in its chunk's first
    pass and continues, pooled with the unfinished runs of other chunks, in full chunks. The results
    are other solutions of the same runs at the same tolerances (the step size restarts at dt0), so
    they get the module's two-solution tolerances against the one-pass sweep."""
    ds, _, _ = base_run
    budget = int(np.min(ds["num_steps"].values[ds["status_name"].values == "ok"])) // 2
    monkeypatch.setattr(sw, "_solve_chunk", eqx.filter_jit(sw._chunk))   # a second budget: a second trace
    batches = []
    real = sw._continue_runs

    def counted(loop, spec, rows, *rest):
        batches.append(list(rows))
        return real(loop, spec, rows, *rest)

    monkeypatch.setattr(sw, "_continue_runs", counted)
    got = sw.run_sweep(cfg(sweep__first_pass_steps=budget), tmp_path / "out", progress=False, _print=False, plots=False)
    feasible = [i for i in range(len(X0)) if ds["status_name"].values[i] != "infeasible_start"]
    # chunks of 2 hold runs (0, 1), (2, 3), (4, pad): the 4 continued runs fill two batches of 2,
    # one of them mixing runs of two chunks
    assert sorted(r for b in batches for r in b) == feasible and all(len(b) == 2 for b in batches), batches
    assert any(len({r // 2 for r in b}) == 2 for b in batches), batches
    assert (got["num_steps"].values[feasible] > budget).all()
    np.testing.assert_array_equal(got["status_name"].values, ds["status_name"].values)
    assert_runs_close(got, ds)


def test_rerun_same_seed_identical_and_trajectory_switch(base_run, tmp_path):
    ds, _, _ = base_run
    again = sw.run_sweep(cfg(), tmp_path / "again", progress=False, _print=False, plots=False)
    assert_same_dataset(again, ds)
    rand = {"sweep": {"example": "ex1-feasible", "seed": 5, "samples": 3, "chunk": 2},
            "set": {"t1": T1, "n_save": 31, "rtol": RTOL, "atol": ATOL, **ORACLE},  # the module's one compiled chunk
            "axes": {"gamma[2,1]": {"kind": "uniform", "low": 2.0, "high": 3.0},
                     "x0[1,1]": {"kind": "normal", "mean": 0.1, "std": 0.05, "low": 0.0, "high": 0.2}}}
    r1 = sw.run_sweep(rand, tmp_path / "r1", progress=False, _print=False, plots=False)
    r2 = sw.run_sweep(rand, tmp_path / "r2", progress=False, _print=False, plots=False)
    assert_same_dataset(r1, r2)
    assert len(np.unique(r1["gamma_2_1"].values)) == 3 and (r1["status"].values == 0).all()
    no_traj = sw.run_sweep(cfg(sweep__trajectories=False), tmp_path / "nt", progress=False, _print=False, plots=False)
    assert "e" not in no_traj and "y" not in no_traj
    np.testing.assert_array_equal(no_traj["ISE"].values, ds["ISE"].values)


def test_zarr_store_written_chunk_by_chunk_equals_netcdf(base_run, tmp_path):
    """--format zarr: results.zarr appended one chunk at a time holds the netCDF dataset's values (issue 14)."""
    pytest.importorskip("zarr")
    ds, _, _ = base_run
    out = tmp_path / "z"
    sw.run_sweep(cfg(), out, progress=False, plots=False, _print=False, format="zarr")
    assert (out / "results.zarr").is_dir() and not (out / "results.nc").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    z = sw.load_results(out).load()
    assert sorted(z.data_vars) == sorted(ds.data_vars) and set(z.coords) == set(ds.coords)
    for v in list(ds.data_vars) + list(ds.coords):
        x, y = ds[v].values, z[v].values
        if x.dtype.kind in "fc":
            np.testing.assert_array_equal(y, x, err_msg=v)
        else:
            assert [str(a) for a in x.ravel()] == [str(b) for b in y.ravel()], v
    assert z.attrs["funnel_mu0"] == ds.attrs["funnel_mu0"]
    with pytest.raises(ParameterError, match="--format 'hdf'"):
        sw.run_sweep(cfg(), tmp_path / "bad", format="hdf")


def test_resume_after_interrupt_equals_uninterrupted(base_run, tmp_path, capsys):
    ds, _, _ = base_run
    out = tmp_path / "out"
    with pytest.raises(sw.SweepInterrupted):
        sw.run_sweep(cfg(), out, progress=False, _stop_after=1)
    assert [p.name for p in (out / "chunks").iterdir()] == ["chunk_000000.npz"]
    assert not (out / "results.nc").exists()
    first = (out / "chunks" / "chunk_000000.npz").stat().st_mtime_ns
    # a torn write (what a kill during the write would leave without the rename) is ignored
    (out / "chunks" / ".chunk_000001.npz.abc.tmp").write_bytes(b"partial")
    resumed = sw.run_sweep(cfg(), out, resume=True, progress=True, _print=True, plots=False)
    assert (out / "chunks" / "chunk_000000.npz").stat().st_mtime_ns == first  # skipped, not redone
    assert_same_dataset(resumed, ds)
    printed = capsys.readouterr()
    assert "success rate 80.0%" in printed.out and "worst runs" in printed.out
    assert "failures=1" in printed.err  # the progress bar
    # a full disk while writing a chunk: clear error, finished chunks intact
    out2 = tmp_path / "full"
    real = sw.atomic_write_bytes
    calls = []

    def full_disk(path, data):
        calls.append(path)
        if "chunk_000001" in str(path):
            raise OSError(28, "No space left on device")
        return real(path, data)

    sw.atomic_write_bytes = full_disk
    try:
        with pytest.raises(ParameterError, match="could not write chunk 1.*No space left.*intact.*--resume"):
            sw.run_sweep(cfg(), out2, progress=False, plots=False)
    finally:
        sw.atomic_write_bytes = real
    assert [p.name for p in (out2 / "chunks").iterdir()] == ["chunk_000000.npz"]
    assert_same_dataset(sw.run_sweep(cfg(), out2, resume=True, progress=False, _print=False, plots=False), ds)


def test_sharded_equals_unsharded(base_run, sharded_proc):
    ds, _, _ = base_run
    proc, out = sharded_proc
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-3000:]
    assert "sharded ok 5" in stdout
    sharded = sw.load_results(out)
    assert list(sharded["status"].values) == list(ds["status"].values)
    assert_runs_close(sharded, ds)
    meta = json.loads((out / "summary.json").read_text())
    assert len(meta["timing"]["devices"]) == 2
