import jax

jax.config.update("jax_enable_x64", True)

#: the longest test files (measured: `pytest --durations`), started first so that `make test`'s two
#: workers (pytest-xdist, --dist loadfile, which hands out files in collection order) finish together
LONGEST_FIRST = ("test_notebooks.py", "test_tune.py", "test_closed_loop.py", "test_benchmarks.py", "test_numba_peer.py",
                 "test_sweep_dask.py", "test_vectorised.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: the order inside a file is kept
