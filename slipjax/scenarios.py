"""The paper's named experiments (SPEC §5-§6) as parameters plus terrain."""

from __future__ import annotations

from typing import NamedTuple

from . import terrain as T
from .params import Params

NAMES = ("flat", "hop", "hop-open", "sunken", "stairs-down", "stairs-up", "rough", "rough-smooth")

DESCRIPTIONS = {
    "flat": "running at 2.8 m/s on flat ground (Section 4.3, Fig. 11)",
    "hop": "in-place hopping with HFC (Section 4.2, Fig. 9(b))",
    "hop-open": "in-place hopping without compensation (Fig. 9(a))",
    "sunken": "a 50 mm pit for 16 m <= x < 32 m (Section 4.4, Fig. 13)",
    "stairs-down": "150 mm steps down at x = 10, 20, 30, 40 m (Section 4.5, Fig. 15)",
    "stairs-up": "100 mm steps up at x = 10, 20, 30, 40 m",
    "rough": "random piecewise-constant ground, 0.25 m cells, +-amplitude (default 20 mm)",
    "rough-smooth": "the same heights joined linearly (continuous ground)",
}


class Scenario(NamedTuple):
    """A named experiment, ready for :func:`slipjax.run`: its ``name`` (one of
    :data:`NAMES`), its :class:`slipjax.Params` (preset and initial apex state) and its
    :class:`slipjax.terrain.Terrain` (long enough for the strides asked of :func:`get`)."""

    name: str
    params: Params
    terrain: T.Terrain


def reach(params: Params, n_strides: int) -> float:
    """A generous bound on how far [m] a run of ``n_strides`` strides can travel."""
    v = max(abs(float(params.vx0)), abs(float(params.xd_des)), 0.5)
    return float(params.x0) + 1.5 * v * n_strides + 10.0


def get(name: str, n_strides: int = 30, *, seed: int = 0, amplitude: float = 0.02,
        **overrides) -> Scenario:
    """The scenario ``name`` with the paper preset, its terrain long enough for ``n_strides``."""
    if name not in NAMES:
        raise ValueError(f"scenario must be one of {', '.join(NAMES)}; got {name!r}")
    if name == "hop":
        p = Params.hopping()
    elif name == "hop-open":
        p = Params.hopping(strategy="none")
    else:
        p = Params.paper()
    p = p.replace(**overrides) if overrides else p
    kind = {"hop": "flat", "hop-open": "flat"}.get(name, name)
    terrain = T.build(kind, seed=seed, amplitude=amplitude, x_max=reach(p, n_strides))
    return Scenario(name, p, terrain)
