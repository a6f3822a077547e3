"""The notebooks are stored without outputs and run top to bottom (quick mode, as in CI).

Stored as plain .ipynb without outputs (this test fails if any output or execution count
is committed): they open directly in Jupyter, VS Code and GitHub with no extra tool, and
diffs stay readable. Executed with nbclient in a temporary folder with SLIPJAX_QUICK=1,
which shrinks grids and stride counts but runs the same code. Notebooks 01-02 run here,
03-04 in test_notebooks_late.py, 05 onwards in test_notebooks_latest.py (three files:
xdist schedules by file).
"""

import pytest
from notebook_run import EARLY, NOTEBOOKS, run_and_check

nbformat = pytest.importorskip("nbformat")


def test_there_are_notebooks():
    assert {p.name for p in NOTEBOOKS} >= {"01_reproduce_paper.ipynb", "02_stability_maps.ipynb",
                                          "03_gradient_tuning.ipynb", "04_robustness.ipynb"}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: strip outputs"


@pytest.mark.parametrize("path", EARLY, ids=lambda p: p.name)
def test_runs_in_quick_mode(path, tmp_path, monkeypatch):
    run_and_check(path, tmp_path, monkeypatch)
