"""slipjax: batched, differentiable SLIP runners under Hybrid Feedback Control, in JAX.

The model and controller are those of Han et al., "Hybrid control for SLIP-based robots
running on unknown rough terrain", Robotica 2014, as resolved in docs/model.md.

Public API::

    import slipjax
    slipjax.setup()  # float64, one device per core, the XLA:CPU options of sweeps
    from slipjax import Params, SimConfig, run, run_sweep, SweepSpec, terrain
    rec = run(Params.paper(), terrain.flat(), SimConfig(n_strides=30))

``run_sweep`` and ``SweepSpec`` (:mod:`slipjax.sweep`) are loaded on first use, so that
``import slipjax`` stays light.
"""

from . import accuracy, scenarios, terrain
from .integrate import ApexState, simulate
from .records import STATUSES, Records
from .params import CONTROLLERS, STRATEGIES, TS_MODES, Params, SimConfig, validate
from .edge import setup
from .runner import run

__version__ = "0.1.0"

__all__ = [
    "ApexState", "CONTROLLERS", "Params", "Records", "STATUSES", "STRATEGIES", "SimConfig",
    "TS_MODES", "accuracy", "run", "scenarios", "setup", "simulate", "terrain", "validate", "__version__",
    "run_sweep", "SweepSpec",
]

_LAZY = {"run_sweep": "sweep", "SweepSpec": "sweep"}


def __getattr__(name):
    """``run_sweep`` and ``SweepSpec`` on first use (PEP 562)."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
