import jax

jax.config.update("jax_enable_x64", True)

#: the longest test files, longest first (measured: `pytest -n 2 --durations=45`, summed per file, stop 27).
#: pytest-xdist's --dist loadfile hands out the files sorted by their number of tests (its default
#: --loadscope-reorder; the sort is stable, so this order breaks its ties). Handing them out in this
#: order instead (--no-loadscope-reorder) was measured on fresh clones in stop 27 and is slower:
#: `.ci/run` 1,221 s against 974 s with the default, so the Makefile keeps the default
LONGEST_FIRST = ("test_tune.py", "test_notebooks.py", "test_closed_loop.py", "test_fuzz_cli.py", "test_benchmarks.py",
                 "test_sweep.py", "test_sweep_dask.py", "test_convergence.py", "test_numba_peer.py", "test_float64.py",
                 "test_hysteresis.py", "test_vectorised.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: the order inside a file is kept
