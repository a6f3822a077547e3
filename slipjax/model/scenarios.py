"""The paper's named experiments (docs/model.md: terrain, paper results) as parameters plus terrain."""

from __future__ import annotations

from typing import NamedTuple

from . import terrain as T
from .params import Params

# the hopping experiments on flat ground, then one scenario per terrain kind (its description)
HOPPING = {
    "hop": ("in-place hopping with HFC (Section 4.2, Fig. 9(b))", dict()),
    "hop-open": ("in-place hopping without compensation (Fig. 9(a))", dict(strategy="none")),
}
DESCRIPTIONS = {"flat": T.REGISTRY["flat"].description, **{k: v[0] for k, v in HOPPING.items()},
                **{k: v.description for k, v in T.REGISTRY.items() if k != "flat"}}
NAMES = tuple(DESCRIPTIONS)
RANDOM = T.RANDOM_KINDS  # the scenarios that take a seed (and an amplitude, or sigma or a)


class Scenario(NamedTuple):
    """A named experiment, ready for :func:`slipjax.run`: its ``name`` (one of
    :data:`NAMES`), its :class:`slipjax.Params` (preset and initial apex state) and its
    :class:`slipjax.model.terrain.Terrain` (long enough for the strides asked of :func:`get`), or
    for ``stochastic`` its :class:`slipjax.model.terrain.Stochastic` ground per stride."""

    name: str
    params: Params
    terrain: T.Terrain


def reach(params: Params, n_strides: int) -> float:
    """A generous bound on how far [m] a run of ``n_strides`` strides can travel."""
    v = max(abs(float(params.vx0)), abs(float(params.xd_des)), 0.5)
    return float(params.x0) + 1.5 * v * n_strides + 10.0


def get(name: str, n_strides: int = 30, *, seed: int | None = None, amplitude: float | None = None,
        sigma: float | None = None, a: float | None = None, **overrides) -> Scenario:
    """The scenario ``name`` with the paper preset, its terrain long enough for ``n_strides``.

    ``seed``, ``amplitude`` [m] (rough kinds), ``sigma`` or ``a`` [m] (stochastic ground,
    mutually exclusive): the terrain's settings (:data:`slipjax.model.terrain.SETTINGS`); one
    the scenario's terrain does not read is a ``ValueError``. ``overrides``: parameters.
    """
    if name not in NAMES:
        raise ValueError(f"scenario must be one of {', '.join(NAMES)}; got {name!r}")
    p = Params.hopping(**HOPPING[name][1]) if name in HOPPING else Params.paper()
    p = p.replace(**overrides) if overrides else p
    kind = "flat" if name in HOPPING else name
    given = {k: v for k, v in dict(seed=seed, amplitude=amplitude, sigma=sigma, a=a).items() if v is not None}
    for k in given:
        if k not in T.REGISTRY[kind].settings:
            takers = ", ".join(T.takers(k))
            raise ValueError(f"{k}: scenario {name} does not take it (terrains that do: {takers})")
    kw = dict(seed=0, amplitude=0.02)
    kw.update(given)
    terrain = T.build(kind, **kw, x_max=reach(p, n_strides))
    return Scenario(name, p, terrain)
