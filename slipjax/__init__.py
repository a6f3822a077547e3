"""slipjax: batched, differentiable SLIP runners under Hybrid Feedback Control, in JAX.

The model and controller are those of Han et al., "Hybrid control for SLIP-based robots
running on unknown rough terrain", Robotica 2014, as resolved in docs/model.md.

Public API::

    from slipjax import Params, SimConfig, run, terrain, scenarios
    rec = run(Params.paper(), terrain.flat(), SimConfig(n_strides=30))
"""

from . import accuracy, scenarios, terrain
from .integrate import ApexState, simulate
from .records import STATUSES, Records
from .params import CONTROLLERS, STRATEGIES, TS_MODES, Params, SimConfig, validate
from .runner import run

__version__ = "0.1.0"

__all__ = [
    "ApexState", "CONTROLLERS", "Params", "Records", "STATUSES", "STRATEGIES", "SimConfig",
    "TS_MODES", "accuracy", "run", "scenarios", "simulate", "terrain", "validate", "__version__",
]
