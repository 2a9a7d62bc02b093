"""Sweeps on Dask (issue 14): chunks as tasks on a LocalCluster give the in-process dataset, also
when a worker is killed in the middle of the sweep or the cluster loses the scattered spec.

Each worker process compiles the vmapped chunk once (and a restarted one again), so this file
costs a few compilations; the sweep itself is tiny (ex1-feasible, 0.3 s, 6 runs in chunks of 1).
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from ctrljax.sweep import run_sweep  # noqa: E402

DOC = {
    "sweep": {"example": "ex1-feasible", "seed": 3, "chunk": 1, "trajectory_points": 11},
    "set": {"t1": 0.3, "n_save": 31, "rtol": 1e-6, "atol": 1e-8, "c_hat_law": "fixed", "c_hat0": 5.0},
    "axes": {"x0[1,1]": {"kind": "list", "values": [0.1, 0.25, 0.9, 0.0, 0.15, 0.05]},
             "gamma[1,1]": {"kind": "list", "values": [1.5, 1.0, 1.5, 2.0, 1.2, 1.8]}},
}


def _kill_a_busy_worker(client, chunks_dir, pids, killed):
    """After the first chunk is written, SIGKILL a worker that is solving one."""
    while not (chunks_dir.exists() and any(chunks_dir.iterdir())):
        time.sleep(0.05)
    for _ in range(400):
        busy = [w for w, keys in client.processing().items() if keys and w in pids]
        if busy:
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append(busy[0])
            return
        time.sleep(0.05)


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """The sweep in process: what every Dask run must reproduce exactly."""
    return run_sweep(DOC, tmp_path_factory.mktemp("ref") / "ref", progress=False, plots=False, _print=False)


def _assert_same(ds, ref):
    # the same single-device arithmetic in every process: the datasets agree exactly
    assert list(ds.data_vars) == list(ref.data_vars)
    for v in ref.data_vars:
        np.testing.assert_array_equal(ds[v].values, ref[v].values, err_msg=v)


def test_local_cluster_equals_in_process_and_survives_a_killed_worker(tmp_path, ref):
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            pids = client.run(os.getpid)
            killed = []
            killer = threading.Thread(target=_kill_a_busy_worker, args=(client, out / "chunks", pids, killed), daemon=True)
            killer.start()
            ds = run_sweep(DOC, out, client=client, progress=False, plots=False, _print=False)
            killer.join(timeout=60)
    assert killed, "no worker was busy after the first chunk: nothing was killed"
    assert sorted(p.name for p in (out / "chunks").iterdir()) == [f"chunk_{k:06d}.npz" for k in range(6)]
    _assert_same(ds, ref)


def test_chunks_are_submitted_again_when_the_cluster_loses_the_spec(tmp_path, ref, capfd):
    """The chunks' tasks depend on the scattered spec; if the cluster loses it (seen once on a loaded
    machine: the killed worker of the test above held the only copy, and every chunk after it was
    cancelled, "lost scattered data"), the sweep scatters it anew and submits the unfinished chunks
    again. Forced here by cancelling the first scatter before any chunk runs (in-process cluster)."""
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            real, calls = client.scatter, []

            def scatter(data, **kw):
                fut = real(data, **kw)
                calls.append(fut)
                if len(calls) == 1:
                    client.cancel(fut)
                return fut

            client.scatter = scatter
            ds = run_sweep(DOC, tmp_path / "dask", client=client, progress=False, plots=False, _print=False)
    assert len(calls) == 2
    assert "submitting the 6 unfinished chunk(s) again with the spec scattered anew (try 2 of 3)" in capfd.readouterr().err
    _assert_same(ds, ref)


@pytest.mark.parametrize("spec", ["local:0", "local:x", "nowhere", "tcp://127.0.0.1:1"])
def test_bad_dask_address_is_one_line(tmp_path, capsys, monkeypatch, spec):
    import tomli_w

    import ctrljax.cluster
    from ctrljax.cli import main

    monkeypatch.setattr(ctrljax.cluster, "CONNECT_TIMEOUT_S", 2)

    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(DOC))
    with pytest.raises(SystemExit) as exc:
        main(["sweep", str(path), "--out", str(tmp_path / "out"), "--dask", spec, "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "--dask" in err[0], err
    assert not (tmp_path / "out").exists()
