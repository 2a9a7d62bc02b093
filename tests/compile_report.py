"""Where the test suite's time goes: a pytest plugin that adds up, per test, JAX's own compile-time
events (tracing to a jaxpr, lowering to StableHLO, XLA's backend compile, persistent-cache hits)
next to the test's wall time.

Loaded on request only: ``python -m pytest -p tests.compile_report`` with ``CTRLJAX_COMPILE_REPORT``
naming a folder; each pytest process (each xdist worker) writes ``<folder>/<worker>.json`` there
(``scripts/ci_timing.py`` does this and pools the files into ``benchmarks/results/ci-timing.json``).
Work in other processes (notebook kernels, CLI subprocesses) shows as wall time only.
"""

import collections
import json
import os
import time
from pathlib import Path

import pytest

#: JAX's duration events (``jax.monitoring``) and the short names they are recorded under
EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/core/compile/backend_compile_duration": "backend_compile_s",
    "/jax/compilation_cache/compile_time_saved_sec": "cache_saved_s",
}

_current = {"test": None}
_per_test = collections.defaultdict(collections.Counter)


def _listener(event, duration, **kwargs):
    name = EVENTS.get(event)
    if name is not None and _current["test"] is not None:
        _per_test[_current["test"]][name] += duration
        _per_test[_current["test"]][name[: -len("_s")] + "_n"] += 1


def pytest_configure(config):
    if os.environ.get("CTRLJAX_COMPILE_REPORT"):
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(_listener)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    start = time.perf_counter()
    yield
    _per_test[item.nodeid]["wall_s"] += time.perf_counter() - start
    _current["test"] = None


def pytest_sessionfinish(session):
    folder = os.environ.get("CTRLJAX_COMPILE_REPORT")
    if not folder or not _per_test:
        return
    from ctrljax.io import atomic_write_text

    path = Path(folder) / f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.json"
    atomic_write_text(path, json.dumps({test: dict(c) for test, c in _per_test.items()}, indent=1))


def pooled(folder) -> dict:
    """The per-worker files of ``folder`` added up: totals, and per test file (notebook smoke runs
    are a unit each, as in tests/conftest.py), sorted by wall time."""
    per_file = collections.defaultdict(collections.Counter)
    for path in sorted(Path(folder).glob("*.json")):
        for test, counts in json.loads(path.read_text()).items():
            unit = test if "test_notebook_executes_in_smoke_mode" in test else test.split("::")[0]
            per_file[unit].update(counts)
    total = collections.Counter()
    for counts in per_file.values():
        total.update(counts)
    rnd = lambda c: {k: (round(v, 1) if k.endswith("_s") else int(v)) for k, v in sorted(c.items())}
    return {
        "total": rnd(total),
        "per_file": {unit: rnd(c) for unit, c in sorted(per_file.items(), key=lambda kv: -kv[1]["wall_s"])},
    }
