"""Notebooks 05 onwards run top to bottom in quick mode (see test_notebooks.py; a file of
their own so that xdist's per-file scheduling runs them beside 03-04, not after)."""

import pytest
from notebook_run import LATEST, run_and_check


@pytest.mark.parametrize("path", LATEST, ids=lambda p: p.name)
def test_runs_in_quick_mode(path, tmp_path, monkeypatch):
    run_and_check(path, tmp_path, monkeypatch)
