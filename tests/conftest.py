"""Shared test setup: float64 physics, the scipy oracle on the path, shared compiled runs."""

import os
import sys

import jax

jax.config.update("jax_enable_x64", True)
os.environ["SLIPJAX_CACHE"] = "0"  # tests measure compiles; no persistent cache, no files in ~
# in-process CLI calls must not switch XLA's code generation for the whole test session (it
# changes values by ~1e-12 relative; tests/test_devices.py checks the sweep flags on their own)
os.environ["SLIPJAX_SWEEP_FLAGS"] = "0"

sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import oracle  # noqa: E402
from slipjax import Params, SimConfig, run, scenarios  # noqa: E402

N30 = SimConfig(n_strides=30)


def oracle_params(p: Params) -> dict:
    """The oracle's parameter dict for a slipjax Params (floats only)."""
    return {k: float(getattr(p, k)) for k in oracle.PAPER}


def oracle_run(p: Params, terrain, n_strides, **kw):
    from slipjax.params import CONTROLLERS, STRATEGIES, TS_MODES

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
