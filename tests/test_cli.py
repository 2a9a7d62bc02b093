"""CLI: outputs of a short run, and every bad input exits 2 with one line and writes nothing."""

import json

import numpy as np
import pytest

from ctrljax.cli import main


def _run(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err.strip()
    return exc.value.code, err


BAD = [
    (["simulate", "--example", "nope"], "example"),
    (["simulate", "--example", "ex1-feasible", "--controller", "pid"], "controller"),
    (["simulate", "--example", "ex1-feasible", "--set", "gama=1"], "gama"),
    (["simulate", "--example", "ex1-feasible", "--set", "gamma[1,1]=-1"], "gamma"),
    (["simulate", "--example", "ex1-feasible", "--set", "l=[[-1.0, 5.0], [20.0, 20.0]]"], "Hurwitz"),
    (["simulate", "--example", "ex1-feasible", "--set", "x0[1,1]=0.9"], "mu0"),
    (["simulate", "--example", "ex1-feasible", "--set", "rbf_centres=[0.0, 1.0]"], "W0"),
    (["simulate", "--example", "ex1-feasible", "--set", "k=1.5"], "k="),
    (["simulate", "--example", "ex1-feasible", "--set", "c_hat_law=magic"], "c_hat_law"),
    (["simulate", "--example", "ex1-feasible", "--set", "gain_joint=round"], "gain_joint"),
    (["simulate", "--example", "ex1-feasible", "--set", "joint_width=0"], "joint_width"),
]


@pytest.mark.parametrize("argv,needle", BAD)
def test_bad_input_exit_2_one_line_nothing_written(argv, needle, tmp_path, capsys):
    out = tmp_path / "run"
    code, err = _run(argv + ["--out", str(out)], capsys)
    assert code == 2
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_malformed_toml(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[controller]\ngamma = [1.0, \n")
    out = tmp_path / "run"
    code, err = _run(["simulate", "--example", "ex1-feasible", "--config", str(cfg), "--out", str(out)], capsys)
    assert code == 2 and "malformed TOML" in err
    assert not out.exists()


def test_simulate_writes_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--example", "ex1-feasible", "--t1", "0.05", "--set", "n_save=11", "--out", str(out)]) == 0
    data = np.load(out / "trajectory.npz")
    for key in ("t", "y", "y_ref", "bound_upper", "bound_lower", "x", "x_hat", "v", "u", "c_hat", "W_norm2"):
        assert key in data and data[key].shape[0] == 11
    assert data["x"].shape == (11, 2, 2)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "ok"
    for key in ("max_funnel_ratio", "ISE", "IAE", "final_abs_e", "max_abs_v", "max_abs_u", "observer_error_rms"):
        assert key in metrics["outputs"][0]
    assert (out / "fig01_gain_function.png").exists() and (out / "fig03_tracking.png").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_params_lists_every_name(capsys):
    assert main(["params", "--example", "ex2"]) == 0
    text = capsys.readouterr().out
    for name in ("gamma", "delta", "varpi", "mu0", "m_bar", "rho", "sigma0", "c_hat_law"):
        assert f"  {name} " in text
