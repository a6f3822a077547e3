"""slipjax: batched, differentiable SLIP runners under Hybrid Feedback Control, in JAX.

The model and controller are those of Han et al., "Hybrid control for SLIP-based robots
running on unknown rough terrain", Robotica 2014, as resolved in docs/model.md.

Public API::

    import slipjax
    slipjax.setup()  # float64, one device per core, the XLA:CPU options of sweeps
    from slipjax import Params, SimConfig, run, run_sweep, SweepSpec, terrain
    rec = run(Params.paper(), terrain.flat(), SimConfig(n_strides=30))

The package has four layers, imported one way (docs/architecture.md):
:mod:`slipjax.model` (one robot: parameters, terrain, physics, the simulator),
:mod:`slipjax.results` (metrics and writers), :mod:`slipjax.engine` (the one dispatch,
``run``, files) and :mod:`slipjax.analyses`, with :mod:`slipjax.cli` and
:mod:`slipjax.plot` on top. ``run_sweep``, ``SweepSpec`` and the analyses as modules
(``slipjax.stability``, ``slipjax.mfpt``, ...) are loaded on first use, so that
``import slipjax`` stays light.
"""

from .model import accuracy, scenarios, terrain
from .model.integrate import ApexState, simulate
from .model.records import STATUSES, Records
from .model.params import CONTROLLERS, STRATEGIES, TS_MODES, Params, SimConfig, validate
from .engine.edge import setup
from .engine.runner import run

__version__ = "0.1.0"

# loaded on first use (PEP 562): the analyses as modules, and the sweep's entry points
_ANALYSES = ("sweep", "gradients", "tune", "stability", "sensitivity", "robustness",
             "viability", "mfpt", "mesh", "policy", "survival")
_LAZY = {"run_sweep": "sweep", "SweepSpec": "sweep"}

__all__ = [
    "ApexState", "CONTROLLERS", "Params", "Records", "STATUSES", "STRATEGIES", "SimConfig",
    "TS_MODES", "accuracy", "run", "scenarios", "setup", "simulate", "terrain", "validate", "__version__",
    "run_sweep", "SweepSpec", *sorted(_ANALYSES),
]

def __getattr__(name):
    """``run_sweep``, ``SweepSpec`` and the analyses' modules on first use (PEP 562)."""
    import importlib

    if name in _ANALYSES:
        return importlib.import_module(f".analyses.{name}", __name__)
    if name in _LAZY:
        return getattr(importlib.import_module(f".analyses.{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
