"""Sweeps on a Dask cluster: ``ctrljax sweep CONFIG --out DIR --dask local:N | tcp://HOST:PORT``.

Each chunk is one Dask task: the worker solves it with the same jitted, vmapped function as an
in-process sweep (compiled once per worker process, reused by every later chunk it gets) and
sends back the host arrays; the client writes ``DIR/chunks/`` exactly as in process, so
``--resume``, the dataset and the summary are unchanged, and the workers need no shared file
system. A worker that dies mid-chunk loses that chunk only: the scheduler runs it again on
another worker (``distributed.scheduler.allowed-failures``, 3 by default).

On SLURM / PBS / SGE, start the cluster with ``dask-jobqueue`` and pass its scheduler address::

    from dask_jobqueue import SLURMCluster
    cluster = SLURMCluster(cores=1, processes=1, memory="4GB", walltime="02:00:00"); cluster.scale(jobs=100)
    print(cluster.scheduler_address)   # ctrljax sweep CONFIG --out DIR --dask tcp://...

(or ``run_sweep(config, out, client=distributed.Client(cluster))`` from Python).
"""

from __future__ import annotations

import time
from contextlib import contextmanager

from ._optional import require
from .params import ParameterError

__all__ = ["connect", "solve_chunk_task"]

#: how long to wait for a scheduler at tcp://... before giving up
CONNECT_TIMEOUT_S = 30


@contextmanager
def connect(spec: str):
    """A ``distributed.Client`` for ``local:N`` (a LocalCluster of N one-thread worker processes on
    this machine, closed afterwards) or a scheduler address ``tcp://HOST:PORT``."""
    distributed = require("distributed", "dask", "--dask")
    if spec.startswith("local:"):
        n = spec.split(":", 1)[1]
        if not n.isdigit() or int(n) < 1:
            raise ParameterError(f"--dask {spec!r}: give local:N with N >= 1 worker processes, e.g. --dask local:2")
        with distributed.LocalCluster(n_workers=int(n), threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            with distributed.Client(cluster) as client:
                yield client
    elif "://" in spec:
        try:
            client = distributed.Client(spec, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, TimeoutError) as err:
            raise ParameterError(f"--dask {spec!r}: cannot reach the scheduler ({err}); check the address and that it runs") from None
        with client:
            yield client
    else:
        raise ParameterError(f"--dask {spec!r}: give local:N or a scheduler address such as tcp://10.0.0.1:8786")


def solve_chunk_task(spec, rows, ts_np, n_devices: int):
    """Run on a worker: solve ``rows`` of ``spec`` on its first ``n_devices`` local devices."""
    import jax

    from . import sweep
    from ._float64 import float64

    devs = jax.local_devices()[:n_devices]
    if len(devs) < n_devices:
        raise RuntimeError(f"this worker has {len(devs)} local device(s), the sweep uses {n_devices} per chunk")

    @float64
    def solve():
        start = time.perf_counter()
        # one pass per task: a task's chunk cannot share a continuation batch with another task's
        res, _ = sweep._run_chunk(sweep._canonical_loop(spec.base), spec, rows, ts_np, devs)
        return res, time.perf_counter() - start

    return solve()
