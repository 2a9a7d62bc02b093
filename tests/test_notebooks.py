"""Every notebook executes in smoke mode (CTRLJAX_SMOKE=1) and is committed without outputs."""

import json
import subprocess
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
# per cell: the slowest smoke cells compile a vmapped solve or a forward-mode gradient (~1 min on 2 cores)
CELL_TIMEOUT_S = 900


def test_the_four_notebooks_exist():
    assert [p.stem for p in NOTEBOOKS] == ["01_paper_reproduction", "02_monte_carlo", "03_gain_tuning", "04_your_own_plant"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path):
    # outputs of a smoke run would be stale next to the code; the notebooks are kept clean instead
    book = json.loads(path.read_text())
    for i, cell in enumerate(book["cells"]):
        if cell["cell_type"] == "code":
            assert cell.get("outputs") == [] and cell.get("execution_count") is None, f"{path.name} cell {i} has outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_in_smoke_mode(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    from nbclient import NotebookClient

    monkeypatch.setenv("CTRLJAX_SMOKE", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    book = nbformat.read(path, as_version=4)
    # runs in a scratch folder: whatever the notebook writes (out/notebooks/...) lands there. The
    # kernel's own stdout/stderr go to a file there, not into the pytest-xdist worker's stdio
    # (the worker's channel to the controller).
    client = NotebookClient(book, timeout=CELL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    with open(tmp_path / "kernel.log", "wb") as log:
        client.execute(stdin=subprocess.DEVNULL, stdout=log, stderr=log)
    outputs = [o for c in book.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    # the figures were rendered as images, not as "<Figure size ...>" text
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure was displayed"
