"""The differentiable closed loop: a many-stride objective and its exact gradients.

The objective (:func:`objective`) is, over a batch of terrains and initial apex states,
the mean over ``N`` strides of the squared relative apex-height and speed errors
(docs/model.md#metrics), ``w_h e_h^2 + w_v e_v^2``, where every apex that a failed sample did not
reach costs ``fail_penalty`` instead. So the objective stays finite when samples fail
and falls smoothly as they survive longer; its gradient through the survivors is exact.

Gradients go through the hybrid events. The stance loops choose their steps and locate
events without derivatives; at each located event (and at the end of the RIC impulse)
the state is shifted by a zero-valued time ``delta`` whose derivative is the
implicit-function one, ``-(dg/dp) / (dg/dt)`` (:func:`slipjax.model.stance._on_event`), so
derivatives include the event-time sensitivity (the saltation term) while the per-step
derivatives cover only the RK4 state. Two modes:

- forward (``jax.jacfwd``, per sample inside the ``vmap``), best for a handful of
  parameters; it runs the ``while`` loops as the forward simulation does (lanes-last,
  with their tangents), with no wasted trips;
- reverse (``jax.grad``) with an adjoint rule per stance segment (``loop="adjoint"``):
  the same ``while`` loops run without derivatives and record each trip (accepted or
  not, and every other trip's start state; every accepted step is of the sample's ``dt``
  but a segment's last, whose length the loop keeps), and the backward pass walks them
  in reverse with the VJP of one RK4 step at each accepted one
  (:func:`slipjax.model.stance._replay`, a ``jax.custom_vjp``). The record buffers have a
  length derived from the parameters (:func:`scan_config`; stance time grows as
  ``k`` falls), so memory grows with strides x steps per stance; a sample that would
  need more steps fails with ``trip_limit`` (flagged, never truncated).
  ``loop="scan"`` (plain ``jax.grad`` through bounded, checkpointed scans) is kept for
  comparison: ``benchmarks/gradients.py`` measures both.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..model import accuracy
from ..model.control import paper_stance_time
from ..engine.devices import batch_mesh
from ..engine.edge import gradient_options
from ..model.integrate import simulate
from ..model.records import TRIP_LIMIT, count_status
from ..results.metrics import apex_errors
from ..model.params import FLOAT_FIELDS, RIC, Params, SimConfig, impulse_for, validate
from ..engine.runner import as_arrays, batch_size, float_dtype, terrain_arrays
from ..model.terrain import Terrain

TUNABLE = tuple(FLOAT_FIELDS)


class Weights(NamedTuple):
    """Weights of the objective: height error, speed error, and the cost of a missing apex."""

    w_h: float = 1.0
    w_v: float = 1.0
    fail_penalty: float = 1.0


def sample_loss(rec, p: Params, weights: Weights = Weights()):
    """Loss of one run: mean over apexes 1..N of ``w_h e_h^2 + w_v e_v^2``, or
    ``fail_penalty`` for each apex not reached."""
    e_h, e_v, valid = apex_errors(rec, p)
    per = weights.w_h * e_h[1:] ** 2 + weights.w_v * e_v[1:] ** 2
    return jnp.mean(jnp.where(valid[1:], per, weights.fail_penalty))


def scan_config(params: Params, cfg: SimConfig = SimConfig(), *, k_min: float | None = None,
                m_max: float | None = None, dt_imp_max: float | None = None,
                margin: float = 0.75, loop: str = "adjoint") -> SimConfig:
    """``cfg`` for reverse mode: ``loop`` (``"adjoint"``, or ``"scan"``) and stance trip
    bounds derived from the parameters.

    Each of compression and decompression gets ``margin * Ts / h`` trips (``h`` the
    samples' stance steps, :func:`slipjax.model.accuracy.stance_step`) plus room for
    event location (``newton_max + 4``), with ``Ts = pi sqrt(m_max / k_min)`` the paper's
    stance time at the softest, heaviest setting (concrete values of ``params``, or the
    bounds given). Measured on the paper robot at 2.8 m/s (k = 4000-8000 N/m), each half
    of the stance takes 0.46-0.53 Ts, so the default margin 0.75 leaves 40 % headroom;
    a sample that needs more is flagged ``trip_limit`` (raise ``margin`` then). The RIC impulse
    segment gets ``dt_imp_max / h`` plus the same room (one trip if no sample uses RIC).
    """
    h = np.asarray(accuracy.stance_step(params, cfg), dtype=float)

    def ts_over_h(k, m):  # the stance time in steps, Ts / h, of the samples at (k, m)
        q = params._replace(k=np.asarray(k, float), m=np.asarray(m, float))
        return np.max(np.asarray(paper_stance_time(q)) / np.asarray(accuracy.stance_step(q, cfg), float))

    ratio = ts_over_h(params.k, params.m)
    if k_min is not None or m_max is not None:  # the bounds' corner too (Ts / h grows as k falls)
        k = float(np.min(params.k)) if k_min is None else float(k_min)
        m = float(np.max(params.m)) if m_max is None else float(m_max)
        ratio = max(ratio, ts_over_h(k, m), ts_over_h(k, params.m), ts_over_h(params.k, m))
    imp = float(np.max(params.dt_imp)) if dt_imp_max is None else float(dt_imp_max)
    room = cfg.newton_max + 4
    half = int(math.ceil(margin * ratio)) + room
    uses_ric = bool(np.any(np.asarray(params.strategy) == RIC))
    impulse = int(math.ceil(imp / float(np.min(h)))) + room if uses_ric else 1
    return cfg._replace(loop=loop, scan_trips=(half, impulse, half))


def _with(base: Params, names: Sequence[str], theta):
    """``base`` with the leaves ``names`` replaced by ``theta`` (broadcast over the batch)."""
    kw = {}
    for i, n in enumerate(names):
        leaf = jnp.asarray(getattr(base, n))
        kw[n] = theta[i] + jnp.zeros_like(leaf)
    return base._replace(**kw)


class Problem(NamedTuple):
    """A closed-loop objective over a batch, ready for :func:`value_and_grad`."""

    names: tuple
    base: Params  # batched JAX arrays
    terrain: Terrain
    cfg: SimConfig
    weights: Weights
    batched_terrain: bool
    h: jnp.ndarray = None  # per-sample stance steps [s] held fixed; 0: chosen from the parameters
    objective: object = None  # None: tracking (sample_loss); or e.g. slipjax.analyses.survival.Objective


def problem(names: Sequence[str], params: Params, terrain: Terrain, cfg: SimConfig = SimConfig(),
            weights: Weights = Weights(), fix_step: bool = False, objective=None) -> Problem:
    """Validate and stage an objective over ``params`` (a batch) and ``terrain`` (one or a batch).

    ``objective``: ``None`` for the tracking objective of this module (:func:`sample_loss`,
    averaged over the batch), or an object with ``sample(p, terrain, cfg, weights, h) ->
    (parts, status, per)`` for one sample (``parts`` a vector) and ``finish(mean parts)``,
    the objective from the batch means of the parts (:class:`slipjax.analyses.survival.Objective`,
    whose "terrain" is an array of draws, one row per sample).

    The stance step of each sample is chosen from its parameters' values
    (:func:`slipjax.model.accuracy.stance_step`) and carries no derivative. By default it is
    chosen anew at every ``theta`` (tuning: the step follows ``k``, ``m``, ``c``);
    ``fix_step=True`` holds the steps chosen at the initial parameters, so that finite
    differences compare the same discrete function (:func:`finite_difference`).
    """
    names = tuple(names)
    for n in names:
        if n not in TUNABLE:
            raise ValueError(f"cannot differentiate with respect to {n!r}; tunable: {', '.join(TUNABLE)}")
    if not names:
        raise ValueError("give at least one parameter to differentiate")
    validate(params)
    cfg = impulse_for(params, cfg.check())
    n = batch_size(params)
    if objective is None:
        t_batched = np.ndim(terrain.edges) == 2
        n_t = np.shape(terrain.edges)[0] if t_batched else 1
    else:  # draws, one row per sample
        terrain = jnp.asarray(terrain, float_dtype())
        t_batched, n_t = True, int(terrain.shape[0])
    if n is None:
        n = n_t
    base = as_arrays(params, n)
    h = jnp.asarray(accuracy.stance_step(base, cfg)) if fix_step else jnp.zeros_like(base.m)
    ter = terrain_arrays(terrain, n) if objective is None else jnp.broadcast_to(
        terrain, (n,) + terrain.shape[1:])
    return Problem(names, base, ter, cfg, weights, t_batched, h, objective)


def batch_size_of(prob: Problem) -> int:
    """Number of samples in the problem's batch."""
    return int(np.shape(prob.base.m)[0])


def theta_of(prob: Problem) -> jnp.ndarray:
    """The current values of the problem's parameters (taken from sample 0)."""
    return jnp.stack([jnp.asarray(getattr(prob.base, n))[0] for n in prob.names])


def devices_for(batch: int) -> int:
    """How many local devices a batch of ``batch`` samples is split over (all of them if
    they divide it, else one)."""
    n = len(jax.local_devices())
    return n if n > 1 and batch % n == 0 else 1


class _Tracking(NamedTuple):
    """The tracking objective (:func:`sample_loss`, the mean over the batch)."""

    def sample(self, p, t, cfg, weights, h):
        rec = simulate(p, t, cfg, h)
        per = sample_loss(rec, p, weights)
        return per[None], rec.status, per

    @staticmethod
    def finish(mean_parts):
        return mean_parts[0]


TRACKING = _Tracking()


@functools.lru_cache(maxsize=None)
def _jitted(names, cfg, weights, batched_terrain, mode, n_dev=1, objective=None):
    """The jitted objective (``mode`` ``"value"``), or it with its gradient (``"forward"``,
    ``"reverse"``), called as ``fn(theta, base, terrain, h)`` (``h``: per-sample steps,
    0 to choose them from the parameters). Returns ``(value, (status, per))`` and, with a
    gradient, ``((value, (status, per)), gradient)``.

    ``objective`` (:func:`problem`): each sample gives a vector of parts; the objective is
    ``objective.finish`` of their batch mean (the mean itself for tracking), and its
    gradient the chain rule through that mean.

    With ``n_dev > 1`` the batch is ``shard_map``-ped over the local devices: each device
    sums its samples' parts (and their derivatives), and one ``psum`` adds them. On
    this 2-core machine (one device per core, batch 256, 4 parameters) value 0.048 ->
    0.032 s and forward mode 0.233 -> 0.128 s.
    """
    obj = TRACKING if objective is None else objective
    t_axis = 0 if batched_terrain else None
    total = (lambda x: jax.lax.psum(x, "batch")) if n_dev > 1 else (lambda x: x)  # noqa: E731

    def sample(theta, q, t, h):  # one sample's parts, status and per-sample output
        q = _with(q, names, theta)
        h = jnp.where(h > 0, h, accuracy.stance_step(q, cfg))  # no derivative (simulate)
        return obj.sample(q, t, cfg, weights, h)

    def part(theta, base, terrain, h):  # this device's share of the mean parts, and aux
        parts, status, per = jax.vmap(sample, in_axes=(None, 0, t_axis, 0))(theta, base, terrain, h)
        return jnp.sum(parts, axis=0) / (parts.shape[0] * n_dev), (status, per)

    if mode == "value":
        def run(theta, base, terrain, h):
            m, aux = part(theta, base, terrain, h)
            return obj.finish(total(m)), aux
    elif mode == "reverse":
        def run(theta, base, terrain, h):
            m, vjp, aux = jax.vjp(lambda th: part(th, base, terrain, h), theta, has_aux=True)
            v, ct = jax.value_and_grad(obj.finish)(total(m))
            return (v, aux), total(vjp(ct)[0])
    elif mode == "forward":
        # The objective is a function of the batch means of the parts, so its derivative
        # goes through the mean of the samples' derivatives: push the tangents through each
        # sample (jacfwd, or one jvp, inside the vmap) rather than vmap the whole batch over tangent
        # directions. The tangents then share the samples' memory layout (batch first),
        # which XLA compiles to loops without transposes (measured 1.7x faster at 4
        # parameters).
        def one(theta, q, t, h):
            parts, status, per = sample(theta, q, t, h)
            return parts, (parts, status, per)

        def jac_one(theta, q, t, h):
            if len(names) > 1:
                return jax.jacfwd(one, has_aux=True)(theta, q, t, h)
            # one parameter: one jvp, not jacfwd's vmap over a basis of one, which JAX's
            # batching rules trace through (the stride scan, the stance loops) once more
            # (docs/performance.md, "Forward mode at one parameter")
            (_, aux), (d_parts, _) = jax.jvp(lambda th: one(th, q, t, h), (theta,), (jnp.ones_like(theta),))
            return d_parts[:, None], aux

        def run(theta, base, terrain, h):
            jac, (parts, status, per) = jax.vmap(jac_one, in_axes=(None, 0, t_axis, 0))(theta, base, terrain, h)
            n = parts.shape[0] * n_dev
            m = total(jnp.sum(parts, axis=0) / n)
            dm = total(jnp.sum(jac, axis=0) / n)  # (parts, names)
            v, ct = jax.value_and_grad(obj.finish)(m)
            return (v, (status, per)), ct @ dm
    else:
        raise ValueError(mode)
    if n_dev > 1:
        from jax.sharding import PartitionSpec as P

        mesh = batch_mesh(n_dev)
        t_spec = P("batch") if batched_terrain else P()
        aux = (P("batch"), P("batch"))
        out = (P(), aux) if mode == "value" else ((P(), aux), P())
        run = jax.shard_map(run, mesh=mesh, in_specs=(P(), P("batch"), t_spec, P("batch")),
                            out_specs=out,
                            check_vma=False)
    return jax.jit(run, compiler_options=gradient_options(mode))


def value(prob: Problem, theta=None):
    """Objective value and ``(status, per-sample loss)`` at ``theta``."""
    theta = theta_of(prob) if theta is None else jnp.asarray(theta, prob.base.m.dtype)
    return _jitted(prob.names, prob.cfg._replace(loop="while"), prob.weights, prob.batched_terrain,
                   "value", devices_for(batch_size_of(prob)), prob.objective)(
        theta, prob.base, prob.terrain, _steps(prob))


def value_and_grad(prob: Problem, theta=None, mode: str = "forward"):
    """``((value, (status, losses)), gradient)`` at ``theta`` by ``mode``.

    ``"forward"``: ``jax.jacfwd`` through the ``while`` loops. ``"reverse"``: ``jax.grad``
    with the per-segment adjoint rule (:func:`scan_config` from the problem's values; a
    problem whose ``cfg`` already has ``loop="adjoint"`` or ``"scan"`` and trip bounds
    keeps them).
    """
    theta = theta_of(prob) if theta is None else jnp.asarray(theta, prob.base.m.dtype)
    if mode == "forward":
        cfg = prob.cfg._replace(loop="while")
    elif mode == "reverse":
        cfg = prob.cfg if prob.cfg.loop != "while" and prob.cfg.scan_trips else scan_config(
            jax.tree_util.tree_map(np.asarray, _with(prob.base, prob.names, theta)), prob.cfg)
    else:
        raise ValueError(f"mode must be forward or reverse; got {mode!r}")
    return _jitted(prob.names, cfg, prob.weights, prob.batched_terrain, mode,
                   devices_for(batch_size_of(prob)), prob.objective)(
        theta, prob.base, prob.terrain, _steps(prob))


def _steps(prob: Problem):
    """The problem's per-sample steps (0: chosen from the parameters at each theta)."""
    return jnp.zeros_like(prob.base.m) if prob.h is None else prob.h


def finite_difference(prob: Problem, theta=None, rel_step: float = 1e-6):
    """Central finite differences of the objective, one parameter at a time.

    The step of parameter ``i`` is ``rel_step * max(|theta_i|, 1e-3)``. Returns
    ``(gradient, steps)``.
    """
    theta = np.asarray(theta_of(prob) if theta is None else theta, float)
    grad, steps = np.zeros_like(theta), np.zeros_like(theta)
    for i in range(theta.size):
        h = rel_step * max(abs(theta[i]), 1e-3)
        up, dn = theta.copy(), theta.copy()
        up[i] += h
        dn[i] -= h
        grad[i] = (float(value(prob, up)[0]) - float(value(prob, dn)[0])) / (2 * h)
        steps[i] = h
    return grad, steps


def trip_limited(status) -> int:
    """How many samples hit the reverse-mode trip bound (they count as failed)."""
    return int(np.sum(np.asarray(status) == TRIP_LIMIT))


status_counts = count_status  # {status name: count} (slipjax.model.records)
