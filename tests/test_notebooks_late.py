"""Notebooks 03 onwards run top to bottom in quick mode (see test_notebooks.py; a file of
their own so that xdist's per-file scheduling runs them beside 01-02, not after)."""

import pytest
from notebook_run import NOTEBOOKS, run_quick

LATE = [p for p in NOTEBOOKS if p.name >= "03"]


@pytest.mark.parametrize("path", LATE, ids=lambda p: p.name)
def test_runs_in_quick_mode(path, tmp_path, monkeypatch):
    run_quick(path, tmp_path, monkeypatch)
