"""Running a notebook top to bottom in quick mode (shared by the notebook test files,
which are split so that xdist's per-file scheduling puts the long runs on both workers)."""

import os
import pathlib

import pytest

NOTEBOOK_DIR = pathlib.Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EARLY = [p for p in NOTEBOOKS if p.name < "03"]  # run by test_notebooks.py
LATE = [p for p in NOTEBOOKS if p.name >= "03"]  # run by test_notebooks_late.py


def run_quick(path, tmp_path, monkeypatch):
    """Execute the notebook at ``path`` with SLIPJAX_QUICK=1 in ``tmp_path``; assert that no
    cell raised and that it wrote its figures there."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("SLIPJAX_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    # the session's compilation cache (tests/conftest.py): programs the tests or another
    # notebook compiled are loaded, not compiled again
    nb.cells.insert(0, nbformat.v4.new_code_cell("import slipjax.cache\nslipjax.cache.enable()"))
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    assert os.listdir(tmp_path)  # it wrote its figures where it ran
