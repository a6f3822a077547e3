"""Shared test setup: float64 physics, the scipy oracle on the path, shared compiled runs."""

import atexit
import os
import shutil
import sys
import tempfile

import jax

jax.config.update("jax_enable_x64", True)
# One persistent compilation cache for the whole session, in a temporary folder (never in ~):
# the xdist workers, the subprocesses (CLI, sweep workers) and the notebook kernels compile
# many of the same programs, and a later one loads what an earlier one compiled. The
# controller makes the folder and removes it at exit; the workers inherit its name. Tests
# that count compilations count the in-memory jit caches, which this does not change.
if "SLIPJAX_TEST_CACHE_DIR" not in os.environ:
    _cache_dir = tempfile.mkdtemp(prefix="slipjax-test-xla-")
    os.environ["SLIPJAX_TEST_CACHE_DIR"] = _cache_dir
    atexit.register(shutil.rmtree, _cache_dir, ignore_errors=True)
os.environ["SLIPJAX_CACHE_DIR"] = os.environ["SLIPJAX_TEST_CACHE_DIR"]
os.environ["SLIPJAX_CACHE"] = "1"
# in-process CLI calls must not switch XLA's code generation for the whole test session (it
# changes values by ~1e-12 relative; tests/engine/test_devices.py checks the sweep flags on their own)
os.environ["SLIPJAX_SWEEP_FLAGS"] = "0"

sys.path.insert(0, os.path.dirname(__file__))

import slipjax.engine.cache  # noqa: E402

slipjax.engine.cache.enable()

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import oracle  # noqa: E402
from slipjax import Params, SimConfig, run, scenarios  # noqa: E402

N30 = SimConfig(n_strides=30)


def oracle_params(p: Params) -> dict:
    """The oracle's parameter dict for a slipjax Params (floats only)."""
    return {k: float(getattr(p, k)) for k in oracle.PAPER}


def oracle_run(p: Params, terrain, n_strides, **kw):
    from slipjax.model.params import CONTROLLERS, STRATEGIES, TS_MODES

    kw.setdefault("strategy", STRATEGIES[int(p.strategy)])
    kw.setdefault("controller", CONTROLLERS[int(p.controller)])
    kw.setdefault("ts_mode", TS_MODES[int(p.ts_mode)])
    return oracle.simulate(oracle_params(p), tuple(np.asarray(a, float) for a in terrain), n_strides, **kw)


@pytest.fixture(scope="session")
def paper_runs():
    """30-stride runs of the paper scenarios (slipjax, default dt) and the oracle's."""
    out = {}
    for name in ("flat", "sunken", "stairs-down"):
        sc = scenarios.get(name, 30)
        out[name] = (sc, run(sc.params, sc.terrain, N30), oracle_run(sc.params, sc.terrain, 30))
    return out
