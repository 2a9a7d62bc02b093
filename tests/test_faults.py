"""Faults during a run (issue 15): SIGTERM / SIGINT while ``ctrljax simulate`` works leave its
outputs complete or absent, never torn (the same for ``ctrljax tune``, and ``tune --resume``
continuing after it: tests/test_tune.py, where the resumed run reuses that file's compile).

The signals are sent to real ``ctrljax`` processes while they compile or solve, i.e. while the
main thread is inside XLA and a Python signal handler could not run (ctrljax.io.install_signal_cleanup).
A full disk while writing is tested in tests/test_fuzz_cli.py (an injected ENOSPC).
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def start(argv, cwd) -> subprocess.Popen:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "ctrljax", *map(str, argv)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(predicate, proc, timeout=300.0, what=""):
    t0 = time.monotonic()
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"ctrljax exited ({proc.returncode}) before {what}: {proc.stderr.read()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def snapshot(path: Path) -> dict:
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(path.rglob("*"))}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_signal_during_simulate_leaves_nothing(tmp_path, sig):
    earlier = tmp_path / "earlier"           # a finished result the interrupted run would replace
    earlier.mkdir()
    (earlier / "metrics.json").write_text('{"status": "ok"}\n')
    before = snapshot(tmp_path)
    proc = start(["simulate", "--example", "ex1-feasible", "--out", earlier], tmp_path)
    # the staging folder beside --out exists once every input is checked; then JAX compiles and solves
    wait_for(lambda: any(p.name.startswith(".earlier.") for p in tmp_path.iterdir()), proc, what="the staging folder")
    time.sleep(1.0)
    t0 = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 10, "the signal waited for the solve to finish"
    assert proc.returncode == 128 + sig, err
    assert err.strip().splitlines()[-1].startswith(f"ctrljax: interrupted by {sig.name}")
    assert snapshot(tmp_path) == before      # the earlier result as it was, no staging folder left


def test_code_provenance_outside_a_git_checkout(monkeypatch):
    """Without git (an installed wheel, no git binary) the provenance is the version alone, not an error."""
    import ctrljax
    from ctrljax import io

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(subprocess, "run", no_git)
    assert io.code_provenance() == {"commit": None, "ctrljax_commit": None, "ctrljax_dirty": None,
                                    "version": ctrljax.__version__}
