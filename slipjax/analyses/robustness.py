"""Robustness to a single change of ground: the largest step down and up a runner survives
from steady running and recovers from.

:func:`step_tolerance` runs each configuration of a batch ``warmup`` strides on flat
ground (steady running), then meets one step of height ``s`` [m] (negative: down) placed
just after apex ``warmup``, so that stride ``warmup + 1`` lands on the new level, and runs
``recover`` strides more. The step is tolerated when the run survives every stride and
its last ``tol.last`` apexes are back within ``tol.tol`` (docs/model.md#metrics, measured above the new
foothold). The largest tolerated step, in each direction, is found by bisection to
``resolution`` (1 mm by default), all configurations and both directions in one batched
round per bisection step, at the accuracy of ``config.tol``.

How it is computed (the same runs as :func:`step_runs`, without repeating their common part):

- **The warm-up is simulated once.** The flat run's last apex state (the robot and the
  controller's memory, :class:`slipjax.model.integrate.ApexState`) is kept, and every trial of
  the bisection starts there (:func:`slipjax.model.integrate.simulate` with ``start``) and runs
  only the ``recover`` strides from the step on: over flat ground up to the step the two
  runs are the same, so a trial is the run of :func:`step_runs` from its apex ``warmup``
  on.
- **Runs go in segments** of ``gcd(warmup, recover)`` strides (5 by default), each
  continuing from the last apex of the one before; after each segment the runs that failed
  are dropped, so a trial that falls at the step costs one segment, not all of them.
  The warm-up and the trials share the one compiled segment, dispatched as every batch
  is (:func:`slipjax.engine.edge.spread`: calls of :func:`slipjax.engine.edge.lanes_for` lanes on the
  local devices in turn).
- **The accuracy contract is kept** (docs/model.md#accuracy, :func:`slipjax.model.accuracy.run_with_estimate`,
  as :func:`slipjax.run` does): the warm-up and every trial run at the configuration's step
  for ``config.tol`` and again at twice it, and a run whose estimate misses ``config.tol``
  is refined. A trial's estimate covers the strides from the step on; it starts from the
  warm-up's state, whose own estimate met ``config.tol``, and at the warm-up's step (a
  configuration whose warm-up needed a smaller step starts its trials there).
- **The bracket is narrowed first at the bound**: the first round tries the bound itself
  (``max_down``, ``max_up``); a configuration that tolerates it is done (it is reported at
  the bound, a lower bound of what it takes), the others bisect ``[0, bound]``. A
  configuration stops as soon as its own bracket is within ``resolution``, and only
  configurations that run steadily are tried at all.

With ``checkpoint`` a folder, the warm-up and every finished round are saved there
(:mod:`slipjax.engine.store`, keyed by a fingerprint of the arguments), and a call with the same
arguments resumes from the last finished round.
"""

from __future__ import annotations

import math
import shutil
from typing import NamedTuple

import numpy as np

from ..model import accuracy
from ..engine import edge
from ..engine import store as files
from ..model import terrain as T
from ..model.control import energy_update, paper_stance_time
from ..model.events import safe_div
from ..results.metrics import Tolerance, apex_errors, summary
from ..model.params import FLOAT_FIELDS, INT_FIELDS, Params, SimConfig, impulse_for, validate
from ..engine.progress import bar as progress_bar
from ..model.records import OK
from ..engine.runner import batch_size, bucket, float_dtype, run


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


_UNIT = T.pad(T.profile([0.0], [0.0, 1.0]), bucket(1))
"""A unit step at x = 0, padded to the simulator's size (the padding edges lie far beyond
it and carry the last height on): the step of height ``s`` at ``x`` is ``x + edges``,
``s * heights``."""


def step_runs(params: Params, x_edge: np.ndarray, steps: np.ndarray, n_strides: int,
              config: SimConfig):
    """Runs of a batch (``params`` broadcast to ``len(steps)``) over flat ground with one step
    of height ``steps[i]`` [m] at ``x_edge[i]`` [m], from the initial apex (:func:`slipjax.run`)."""
    n = len(steps)
    x, s = np.asarray(x_edge, float)[:, None], np.asarray(steps, float)[:, None]
    grounds = T.Terrain(x + _UNIT.edges, s * _UNIT.heights, np.zeros((n, _UNIT.slopes.size)))
    return run(_batch(params, n), grounds, config._replace(n_strides=n_strides))


def tolerated(rec, params: Params, tol: Tolerance) -> np.ndarray:
    """Whether each run survived and ended with its last ``tol.last`` apexes within ``tol.tol``."""
    return summary(rec, params, tol)["converged"]


# --- one segment of one run, on the devices ----------------------------------------------
STATE_FIELDS = ("t", "x", "y", "vx", "href", "xbar", "ts_prev", "dE_plus", "t_lo")
"""The float fields of :class:`slipjax.model.integrate.ApexState`, in the packed order."""


def _segment_one(pf, pi, ground, start, h, config: SimConfig, tol: Tolerance):
    """One run of ``config.n_strides`` strides from the apex state ``start`` (packed as
    :data:`STATE_FIELDS`) over flat ground with a step of height ``ground[1]`` at
    ``ground[0]``, at stance step ``h``. Returns two packed rows: floats (apex heights
    above the foothold and apex speeds, for the error estimate; the last apex state) and
    ints (status, apexes reached, which apexes are within ``tol``)."""
    import jax.numpy as jnp

    from ..model.integrate import ApexState, simulate

    p = Params(**{f: pf[j] for j, f in enumerate(FLOAT_FIELDS)},
               **{f: pi[j] for j, f in enumerate(INT_FIELDS)})
    dtype = pf.dtype
    terrain = T.Terrain(ground[0] + jnp.asarray(_UNIT.edges, dtype), ground[1] * jnp.asarray(_UNIT.heights, dtype),
                        jnp.zeros(_UNIT.slopes.shape, dtype))
    ok = (ground[0] * 0).astype(jnp.int32) + OK
    a0 = ApexState(*(start[j] for j in range(len(STATE_FIELDS))), status=ok, fail_stride=ok * 0)
    rec = simulate(p, terrain, config, h, start=a0)
    # the last apex state, as stride() makes it (docs/model.md#control: xbar and Ts of the stance just
    # ended, Eq. 11's plan); only read where the run is alive
    ts = rec.lo_t[-1] - rec.td_t[-1]
    _, plan = energy_update(p, rec.E_td[-1], rec.E_lo[-1], rec.dE_plus[-1])
    last = jnp.stack([rec.apex_t[-1], rec.apex_x[-1], rec.apex_y[-1], rec.apex_vx[-1], rec.apex_href[-1],
                      safe_div(rec.lo_x[-1] - rec.td_x[-1], ts), ts, plan, rec.lo_t[-1]])
    e_h, e_v, valid = apex_errors(rec, p)
    within = valid & (jnp.abs(e_h) < tol.tol) & (jnp.abs(e_v) < tol.tol)
    est = accuracy.estimate_inputs(rec)
    floats = jnp.concatenate([est["est_height"], est["est_vx"], last]).astype(dtype)
    ints = jnp.concatenate([jnp.stack([est["est_status"], est["est_apexes"]]), within.astype(jnp.int32)])
    return floats, ints


class _Runs:
    """Runs of a batch of configurations in segments on the devices (see the module doc)."""

    def __init__(self, p: Params, config: SimConfig, tol: Tolerance, seg: int, n_max: int,
                 devices: int | None):
        import jax

        n_local = len(jax.local_devices())
        self.n_dev = n_local if devices is None else max(1, min(int(devices), n_local))
        dt = float_dtype()
        n = len(np.asarray(p.m))
        self.pf = np.stack([np.broadcast_to(np.asarray(getattr(p, f), dt), (n,)) for f in FLOAT_FIELDS], 1)
        self.pi = np.stack([np.broadcast_to(np.asarray(getattr(p, f), np.int32), (n,)) for f in INT_FIELDS], 1)
        self.ts = np.asarray(paper_stance_time(_batch(p, n)), float)  # Eq. 6, to group lanes
        self.seg, self.tol, self.config = seg, tol, config
        self.fn = edge.spread(_segment_one, (config._replace(n_strides=seg), tol), self.n_dev, values=True)
        # one call shape for the whole search (the one lane rule: calls of one device's
        # lanes, on the devices in turn)
        self.size = edge.lanes_for(max(2, int(n_max)), self.n_dev, seg)
        self.dtype = dt
        self.strides = 0  # run-strides simulated (alive at the start of a segment), for reports

    def chain(self, cfg, ground, start, h, n_seg: int) -> dict:
        """Runs of configurations ``cfg`` (indices) over ``ground`` (``(n, 2)``: step position
        and height) from the states ``start`` (``(n, 9)``) at steps ``h``, ``n_seg``
        segments each; a run that fails is not continued. The runs of a call are sorted by
        their approximate steps per stance (``pi sqrt(m / k)`` over the step), as
        :func:`slipjax.analyses.sweep.evaluate_chunk` does: a call's stance loops run until its
        slowest lane is done. Results do not depend on the order."""
        n, L = len(cfg), self.seg
        n_ap = n_seg * L + 1
        out = dict(est_height=np.zeros((n, n_ap)), est_vx=np.zeros((n, n_ap)),
                   est_apexes=np.zeros(n, np.int32), est_status=np.full(n, OK, np.int32),
                   within=np.zeros((n, n_ap), bool))
        state = np.array(start, self.dtype, copy=True)
        ground = np.asarray(ground, self.dtype)
        h = np.asarray(h, self.dtype)
        key = self.ts[cfg] / h
        alive = np.ones(n, bool)
        for j in range(n_seg):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            idx = idx[np.argsort(key[idx], kind="stable")]
            self.strides += idx.size * L
            inputs = (self.pf[cfg[idx]], self.pi[cfg[idx]], ground[idx], state[idx], h[idx])
            fl, it = edge.map_chunks(self.fn, inputs, idx.size, self.size)
            first = 0 if j == 0 else 1  # apex 0 of a later segment is the last of the one before
            cols = slice(j * L + first, (j + 1) * L + 1)
            out["est_height"][idx, cols] = fl[:, first:L + 1]
            out["est_vx"][idx, cols] = fl[:, L + 1 + first:2 * L + 2]
            state[idx] = fl[:, 2 * L + 2:]
            out["est_status"][idx] = it[:, 0]
            out["est_apexes"][idx] += it[:, 1]
            out["within"][idx, cols] = it[:, 2 + first:] != 0
            alive[idx] = it[:, 0] == OK
        out["state"] = state
        out["status"] = out["est_status"].copy()  # (run_with_estimate drops its own keys)
        return out

    def estimated(self, cfg, ground, start, h, n_seg: int) -> dict:
        """:meth:`chain` at steps ``h`` with the error estimate and the refinement of docs/model.md#accuracy
        (:func:`slipjax.model.accuracy.run_with_estimate`)."""
        cfg, ground, start = np.asarray(cfg), np.asarray(ground), np.asarray(start)

        def call(hh, idx):
            return self.chain(cfg[idx], ground[idx], start[idx], hh, n_seg)

        return accuracy.run_with_estimate(call, np.asarray(h, float), self.config.tol,
                                          forced=self.config.dt is not None)

    def good(self, res: dict) -> np.ndarray:
        """Runs that survived with their last ``tol.last`` apexes within ``tol.tol`` (none if
        a run has fewer apexes than that, as :func:`slipjax.results.metrics.convergence` says)."""
        last, within = self.tol.last, res["within"]
        if not 1 <= last <= within.shape[1]:
            return np.zeros(len(within), bool)
        return (res["status"] == OK) & np.all(within[:, -last:], axis=1)


# --- the search ----------------------------------------------------------------------------
DIRECTIONS = ("down", "up")


def fingerprint(params: Params, *, warmup: int = 15, recover: int = 10,
                max_down: float | None = None, max_up: float | None = None,
                resolution: float = 1e-3, tol: Tolerance = Tolerance(),
                config: SimConfig = SimConfig()) -> str:
    """A hash of everything that determines :func:`step_tolerance`'s result for these
    arguments (the same defaults): the parameters (their bytes, broadcast to the batch),
    the settings, the version and the float dtype (what its ``checkpoint`` is keyed by)."""
    from .. import __version__

    n = batch_size(params) or 1
    opt = lambda v: None if v is None else np.asarray(v, float).tolist()  # noqa: E731
    settings = dict(warmup=int(warmup), recover=int(recover), max_down=opt(max_down), max_up=opt(max_up),
                    resolution=float(resolution), tol=tol._asdict(),
                    config=config._replace(n_strides=1)._asdict())
    leaves = tuple(np.ascontiguousarray(v) for v in _batch(params, n))
    return files.digest(dict(params=files.array_digest(leaves), settings=settings, version=__version__,
                             dtype=float_dtype().__name__, method="step_tolerance/2"))


def step_tolerance(params: Params, *, warmup: int = 15, recover: int = 10,
                   max_down: float | None = None, max_up: float | None = None,
                   resolution: float = 1e-3, tol: Tolerance = Tolerance(),
                   config: SimConfig = SimConfig(), checkpoint: str | None = None,
                   overwrite: bool = False, progress: bool = False,
                   devices: int | None = None) -> StepTolerance:
    """The largest single step down and up [m] each configuration of ``params`` (one robot
    or a batch) survives from steady running and recovers from (see the module doc).

    ``max_down`` / ``max_up`` bound the search (default ``2 r0`` and ``r0``; a result at the
    bound means "at least"); ``resolution`` [m] is the bisection's final bracket.
    Bisection assumes the tolerated steps form an interval from 0: a configuration that
    tolerates a step ``s`` is reported with a step it tolerates, and one ``resolution``
    more was not tolerated when last tried (or it is at the bound, which it tolerated).
    ``config.tol`` is the accuracy of every run (``config.n_strides`` is not used). Each
    configuration's result depends on its own runs alone, not on the rest of the batch.

    ``checkpoint``: a folder that keeps the warm-up and each finished round, so that a call
    with the same arguments resumes there after an interruption; it is refused if it holds
    another search's rounds, unless ``overwrite``, and removed when the search ends.
    ``progress``: show a progress bar (``tqdm``), one step per round. ``devices``: local
    devices to split the runs over (``None``: all; the result does not depend on it).
    """
    validate(params)
    config = impulse_for(params, config.check())
    if not (warmup >= 1 and recover >= tol.last):
        raise ValueError(f"need warmup >= 1 and recover >= tol.last ({tol.last}); got {warmup}, {recover}")
    if not (0 < resolution):
        raise ValueError(f"resolution={resolution!r} is out of range: need resolution > 0 m")
    n = batch_size(params) or 1
    p = _batch(params, n)
    r0 = np.asarray(p.r0, float)
    bound = {"down": np.full(n, 2.0 * r0 if max_down is None else max_down, float),
             "up": np.full(n, r0 if max_up is None else max_up, float)}
    if not all(np.all(b > 0) for b in bound.values()):
        raise ValueError("max_down and max_up must be > 0 m")
    fp = fingerprint(params, warmup=warmup, recover=recover, max_down=max_down, max_up=max_up,
                     resolution=resolution, tol=tol, config=config)
    ckpt = files.Checkpoint(checkpoint, fp, overwrite, "slipjax.analyses.robustness.step_tolerance",
                            "step-tolerance search")
    seg = math.gcd(int(warmup), int(recover))
    runs = _Runs(p, config, tol, seg, 2 * n, devices)
    h0 = np.broadcast_to(np.asarray(accuracy.stance_step(p, config), float), (n,))
    rounds = 1 + max(int(np.ceil(np.log2(max(np.max(b) / resolution, 1.0)))) for b in bound.values())
    bar = progress_bar(progress, 1 + rounds, "step tolerance", "round")
    try:
        # --- steady running on flat ground, and the state at apex `warmup` -----------------
        w = ckpt.load("warmup")
        if w is None:
            z = np.zeros(n)  # apex 0 (docs/model.md#events, slipjax.model.integrate.initial_apex) on flat ground
            start0 = np.stack([z, p.x0 + z, p.y0 + z, p.vx0 + z, z, p.vx0 + z, runs.ts, z, z], 1)
            res = runs.estimated(np.arange(n), np.zeros((n, 2)), start0, h0, warmup // seg)
            w = dict(steady=runs.good(res), state=res["state"], dt=np.asarray(res["dt"], float))
            ckpt.save("warmup", w)
        steady, state, dt_w = np.asarray(w["steady"], bool), w["state"], w["dt"]
        bar.update(1)
        # --- the search: round 0 at the bound, then bisection ------------------------------
        r_done, saved = ckpt.last_round()
        if saved is None:
            lo = {d: np.zeros(n) for d in DIRECTIONS}
            hi = {d: bound[d].copy() for d in DIRECTIONS}
        else:
            lo = {d: saved[f"lo_{d}"] for d in DIRECTIONS}
            hi = {d: saved[f"hi_{d}"] for d in DIRECTIONS}
        bar.update(r_done + 1)
        x_edge = state[:, STATE_FIELDS.index("x")] + 1e-3  # the step comes right after that apex
        r = r_done + 1
        while True:
            trials = []  # (direction, configurations, steps)
            for d in DIRECTIONS:
                if r == 0:
                    idx = np.flatnonzero(steady)
                    trials.append((d, idx, hi[d][idx]))
                else:
                    idx = np.flatnonzero(steady & (hi[d] - lo[d] > resolution))
                    trials.append((d, idx, 0.5 * (lo[d][idx] + hi[d][idx])))
            if sum(len(t[1]) for t in trials) == 0:
                break
            cfg = np.concatenate([t[1] for t in trials])
            sign = np.concatenate([np.full(len(t[1]), -1.0 if t[0] == "down" else 1.0) for t in trials])
            steps = sign * np.concatenate([t[2] for t in trials])
            ground = np.stack([x_edge[cfg], steps], 1)
            res = runs.estimated(cfg, ground, state[cfg], dt_w[cfg], recover // seg)
            ok = runs.good(res)
            at = 0
            for d, idx, s in trials:
                good = ok[at:at + len(idx)]
                at += len(idx)
                lo[d][idx] = np.where(good, s, lo[d][idx])  # round 0: the bound tolerated, done
                if r > 0:
                    hi[d][idx] = np.where(good, hi[d][idx], s)
            ckpt.save(f"round_{r:04d}", {**{f"lo_{d}": lo[d] for d in DIRECTIONS},
                                         **{f"hi_{d}": hi[d] for d in DIRECTIONS}})
            bar.update(1)
            r += 1
    except KeyboardInterrupt:
        bar.close()
        if ckpt.folder is not None:
            raise KeyboardInterrupt(f"interrupted: the finished rounds are saved in {ckpt.saved()}; "
                                    "run the same search again to resume") from None
        raise
    bar.close()
    if ckpt.folder is not None:
        shutil.rmtree(ckpt.folder, ignore_errors=True)
    zero = lambda v: np.where(steady, v, 0.0)  # noqa: E731
    return StepTolerance(down=zero(lo["down"]), up=zero(lo["up"]), down_refused=zero(hi["down"]),
                         up_refused=zero(hi["up"]), steady=steady)
