"""Float64 (README, "Float64"): by default ctrljax switches JAX's x64 mode on when its numerics
load; with CTRLJAX_GLOBAL_X64=0 it leaves the global setting alone, its entry points still compute
in float64, and the pure core refuses float32. Each case runs in a fresh interpreter."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

RUN = """
import sys
import ctrljax
assert "jax" not in sys.modules, "import ctrljax loaded JAX"
import jax, jax.numpy as jnp
res = ctrljax.simulate("ex1-feasible", t1=0.02, n_save=5)
print("STATUS", res.status, "GLOBAL_X64", jax.config.jax_enable_x64, "USER", jnp.ones(1).dtype)
print("ISE", repr(res.metrics["outputs"][0]["ISE"]), repr(res.metrics["outputs"][1]["control_energy"]))
cfg = ctrljax.load_config("ex1-feasible")
loop = ctrljax.make_loop(cfg)
try:
    ctrljax.solve_closed_loop(loop, {k: jnp.asarray(v) for k, v in cfg.params.items()}, jnp.linspace(0.0, 0.02, 5))
    print("CORE ran")
except RuntimeError as err:
    print("CORE refused:", err)
"""


def _run(env_value):
    env = dict(os.environ)
    env.pop("CTRLJAX_GLOBAL_X64", None)
    if env_value is not None:
        env["CTRLJAX_GLOBAL_X64"] = env_value
    out = subprocess.run([sys.executable, "-c", RUN], capture_output=True, text=True, cwd=ROOT, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def _line(out, key):
    return next(line for line in out.splitlines() if line.startswith(key))


def test_default_switch_and_opt_out():
    default, opted_out = _run(None), _run("0")
    assert "STATUS ok GLOBAL_X64 True USER float64" in default, default
    assert "CORE ran" in default
    # opted out: the user's JAX stays float32, ctrljax's entry point computes what it computes by
    # default (float32 would differ from 1e-7 relative on), the pure core says what to do
    assert "STATUS ok GLOBAL_X64 False USER float32" in opted_out, opted_out
    assert _line(opted_out, "ISE") == _line(default, "ISE")
    assert "CORE refused: solve_closed_loop needs float64" in opted_out and "jax.enable_x64(True)" in opted_out, opted_out
