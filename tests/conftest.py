import atexit
import os
import shutil
import tempfile

#: One JAX persistent compilation cache per test run, shared by the two xdist workers, the notebook
#: kernels and the CLI subprocesses (they inherit the environment): the same solve is compiled in
#: many test files and every notebook, ~8 s each time on 2 cores. The controller process makes the
#: folder before the workers start and removes it at exit, so every run starts cold, as CI does.
#: JAX does not cache a program with host callbacks, and the only ones in ctrljax's solve are
#: diffrax's three input checks on traced t0/t1/dt0/saveat.ts (``eqx.error_if``: dt0's sign, ts
#: increasing, ts inside [t0, t1]), which ctrljax's Python-side validation already guarantees.
#: ``EQX_ON_ERROR=nan`` compiles them as a select that turns the output into NaN instead of a
#: callback, so these programs can be cached; a check that did fire would give NaN, which every
#: test of a trajectory rejects. Users keep equinox's default (``raise``).
if "PYTEST_XDIST_WORKER" not in os.environ and "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache_dir = tempfile.mkdtemp(prefix="ctrljax-test-jax-cache-")
    atexit.register(shutil.rmtree, _cache_dir, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache_dir
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax
import pytest

jax.config.update("jax_enable_x64", True)

#: The units pytest-xdist hands out (`make test`: ``--dist loadgroup --no-loadscope-reorder``), longest
#: first. A unit is a test file, except that each notebook's smoke run is a unit of its own: the four
#: notebooks together are a third of the suite (675 s of 2,039 s summed over tests, stop 30,
#: `pytest -n 2 --durations=0`), and as one file they kept one worker busy while the other ran out of
#: work. Tests of one file stay on one worker, where they share the file's module fixtures and the
#: compiled solves of its earlier tests. Each worker takes the next unit in this order when it runs
#: short, which is the longest-first rule for two machines. A unit not listed goes after these.
LONGEST_FIRST = ("test_tune.py", "notebook-01_paper_reproduction", "notebook-03_gain_tuning", "notebook-04_your_own_plant",
                 "test_closed_loop.py", "test_sweep_dask.py", "test_fuzz_cli.py", "test_convergence.py", "test_float64.py",
                 "test_benchmarks.py", "test_sweep.py", "test_vectorised.py", "notebook-02_monte_carlo",
                 "test_c_hat_laws.py", "test_numba_peer.py", "test_status.py", "test_faults.py", "test_cli.py")


def _unit(item) -> str:
    if item.path.name == "test_notebooks.py" and item.originalname == "test_notebook_executes_in_smoke_mode":
        return f"notebook-{item.callspec.id}"
    return item.path.name


def pytest_collection_modifyitems(items):
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_unit(item)))
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(_unit(item), len(rank)))   # stable: the order inside a file is kept
