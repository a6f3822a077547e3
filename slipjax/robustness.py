"""Robustness to a single change of ground: the largest step down and up a runner survives
from steady running and recovers from.

:func:`step_tolerance` runs each configuration of a batch ``warmup`` strides on flat
ground (steady running), then meets one step of height ``s`` [m] (negative: down) placed
just after apex ``warmup``, so that stride ``warmup + 1`` lands on the new level, and runs
``recover`` strides more. The step is tolerated when the run survives every stride and
its last ``tol.last`` apexes are back within ``tol.tol`` (SPEC §7, measured above the new
foothold). The largest tolerated step, in each direction, is found by bisection to
``resolution`` (1 mm by default), all configurations and both directions in one batched
:func:`slipjax.run` per bisection step, at the accuracy of ``config.tol``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import terrain as T
from .metrics import Tolerance, summary
from .params import Params, SimConfig, validate
from .runner import batch_size, bucket, run


class StepTolerance(NamedTuple):
    """Per configuration: the largest step down and up tolerated [m] (0 if none, or if the
    runner does not run steadily on flat ground to begin with), and ``steady``."""

    down: np.ndarray  # [m], >= 0: the depth of the largest step down tolerated
    up: np.ndarray  # [m], >= 0: the height of the largest step up tolerated
    down_refused: np.ndarray  # [m]: the smallest step down found not tolerated (or the bound)
    up_refused: np.ndarray  # [m]: the same up
    steady: np.ndarray  # the flat run converged (within tol) by apex ``warmup``


def _batch(params: Params, n: int) -> Params:
    return Params(*(np.broadcast_to(np.asarray(v), (n,)) for v in params))


def step_runs(params: Params, x_edge: np.ndarray, steps: np.ndarray, n_strides: int,
              config: SimConfig):
    """Runs of a batch (``params`` broadcast to ``len(steps)``) over flat ground with one step
    of height ``steps[i]`` [m] at ``x_edge[i]`` [m]."""
    n = len(steps)
    # T.profile([x], [0, s]) padded to the simulator's size, for every sample at once: the
    # padding edges lie far beyond x and carry the last height on
    unit = T.pad(T.profile([0.0], [0.0, 1.0]), bucket(1))
    x, s = np.asarray(x_edge, float)[:, None], np.asarray(steps, float)[:, None]
    grounds = T.Terrain(x + unit.edges, s * unit.heights, np.zeros((n, unit.slopes.size)))
    return run(_batch(params, n), grounds, config._replace(n_strides=n_strides))


def tolerated(rec, params: Params, tol: Tolerance) -> np.ndarray:
    """Whether each run survived and ended with its last ``tol.last`` apexes within ``tol.tol``."""
    return summary(rec, params, tol)["converged"]


def step_tolerance(params: Params, *, warmup: int = 15, recover: int = 10,
                   max_down: float | None = None, max_up: float | None = None,
                   resolution: float = 1e-3, tol: Tolerance = Tolerance(),
                   config: SimConfig = SimConfig()) -> StepTolerance:
    """The largest single step down and up [m] each configuration of ``params`` (one robot
    or a batch) survives from steady running and recovers from (see the module doc).

    ``max_down`` / ``max_up`` bound the search (default ``2 r0`` and ``r0``; a result at the
    bound means "at least");
    ``resolution`` [m] is the bisection's final bracket. Bisection assumes the tolerated
    steps form an interval from 0: a configuration that tolerates a step ``s`` is reported
    with a step it tolerates, and one ``resolution`` more was not tolerated when last tried.
    """
    validate(params)
    config.check()
    if not (warmup >= 1 and recover >= tol.last):
        raise ValueError(f"need warmup >= 1 and recover >= tol.last ({tol.last}); got {warmup}, {recover}")
    if not (0 < resolution):
        raise ValueError(f"resolution={resolution!r} is out of range: need resolution > 0 m")
    n = batch_size(params) or 1
    p = _batch(params, n)
    r0 = np.asarray(p.r0, float)
    hi = {"down": np.full(n, 2.0 * r0 if max_down is None else max_down, float),
          "up": np.full(n, r0 if max_up is None else max_up, float)}
    # steady running on flat ground, and where apex `warmup` is
    flat = run(p, T.flat(), config._replace(n_strides=warmup))
    steady = tolerated(flat, p, tol)
    x_edge = np.asarray(flat.apex_x)[:, warmup] + 1e-3  # the step comes right after that apex
    lo = {d: np.zeros(n) for d in hi}
    p2 = Params(*(np.concatenate([v, v]) for v in p))
    x2 = np.concatenate([x_edge, x_edge])
    while np.any(np.concatenate([hi[d] - lo[d] for d in hi])[np.concatenate([steady, steady])] > resolution):
        mid = {d: 0.5 * (lo[d] + hi[d]) for d in hi}
        rec = step_runs(p2, x2, np.concatenate([-mid["down"], mid["up"]]), warmup + recover, config)
        ok = tolerated(rec, p2, tol)
        for j, d in enumerate(("down", "up")):
            good = ok[j * n:(j + 1) * n]
            lo[d] = np.where(good, mid[d], lo[d])
            hi[d] = np.where(good, hi[d], mid[d])
    return StepTolerance(down=np.where(steady, lo["down"], 0.0), up=np.where(steady, lo["up"], 0.0),
                         down_refused=np.where(steady, hi["down"], 0.0),
                         up_refused=np.where(steady, hi["up"], 0.0), steady=steady)
