"""Stability metrics of a run (docs/model.md#metrics): the one implementation, for ``slipjax run``,
sweeps and tuning alike.

Written with ``jax.numpy`` for ONE run so that a sweep computes them inside its jitted,
vmapped chunk (only the metrics leave the device, not the per-stride records); they
accept NumPy records too, and :func:`summary` evaluates them on the host for one run or a
batch (the report writers). Every output is finite: a value that does not exist (an apex
after a failure, a terrain change that never came) is returned with a validity mask or a
documented sentinel (-1 for counts), never as NaN.

Definitions (apex n ends stride n; apex 0 is the initial apex):

- ``e_h = (y_n - href_n - y_des) / y_des``; ``e_v = (vx_n - xd_des) / xd_des``, or
  ``vx_n / sqrt(g r0)`` for hopping (``xd_des = 0``). Signed fractions.
- ``within``: apex n is recorded and ``|e_h| < tol`` and ``|e_v| < tol``.
- ``converged``: the run survived and its last ``last`` apexes are all within (a run with
  fewer apexes than that has not shown convergence).
- ``strides_to_converge``: the first n from which apex n and every later apex are within;
  0 if all are (apex 0 included); -1 if none or the run failed.
- ``final_err_h``, ``final_err_v``: the errors at apex N, ``final_valid`` whether it
  exists (the run survived); 0 otherwise.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp

import jax
import numpy as np

from .params import Params
from .records import OK, Records, apex_valid, array_module


class Tolerance(NamedTuple):
    """Settings of the metrics (static).

    Attributes:
        tol: convergence tolerance on |e_h| and |e_v| (fractions; 0.01 = 1 %).
        last: ``converged`` needs the last ``last`` apexes within ``tol`` (K of docs/model.md#metrics).
        change: a terrain change is a foothold height step of at least this [m].
        max_changes: how many terrain changes are reported per run.
        period_tol: apex errors repeating to within this (fraction) count as periodic.
    """

    tol: float = 0.01
    last: int = 5
    change: float = 0.03
    max_changes: int = 8
    period_tol: float = 1e-3


def apex_errors(rec: Records, p: Params):
    """Signed apex-height and speed errors (fractions), and which apexes exist.

    ``e_h = (y - href - y_des) / y_des``; ``e_v = (vx - xd_des) / xd_des`` when
    ``xd_des > 0``, else ``vx / sqrt(g r0)`` (hopping). Shapes ``(n_strides + 1,)``.
    NumPy on host values (nothing compiled), ``jax.numpy`` on traced ones.
    """
    xp = array_module(rec.apex_y, rec.apex_href, rec.apex_vx, rec.reached, p.y_des, p.xd_des, p.g, p.r0)
    valid = apex_valid(rec)
    e_h = (rec.apex_y - rec.apex_href - p.y_des) / p.y_des
    running = p.xd_des > 0
    scale = xp.where(running, p.xd_des, xp.sqrt(p.g * p.r0))
    e_v = (rec.apex_vx - xp.where(running, p.xd_des, 0.0)) / scale
    zero = xp.zeros_like(e_h)
    return xp.where(valid, e_h, zero), xp.where(valid, e_v, zero), valid


def _first_true_from(mask):
    """Index of the first element from which ``mask`` stays true to the end; -1 if none."""
    xp = array_module(mask)
    suffix = xp.flip(xp.cumprod(xp.flip(mask.astype(np.int32)))) > 0
    n = mask.shape[0]
    idx = xp.where(suffix, xp.arange(n), n)
    first = xp.min(idx)
    return xp.where(first < n, first, -1)


def convergence(rec: Records, p: Params, tol: Tolerance = Tolerance()) -> dict:
    """The quantities (docs/model.md#metrics) of one run (see the module doc): ``survived``, ``converged``,
    ``strides_to_converge``, ``final_err_h``, ``final_err_v``, ``final_valid``. Reads only
    ``status``, ``reached`` and the apex records."""
    e_h, e_v, valid = apex_errors(rec, p)
    xp = array_module(e_h, rec.status)  # NumPy on host values: nothing compiled
    n = e_h.shape[0] - 1
    survived = xp.asarray(rec.status) == OK
    within = valid & (xp.abs(e_h) < tol.tol) & (xp.abs(e_v) < tol.tol)
    converged = (survived & xp.all(within[-tol.last:])) if (n + 1 >= tol.last and tol.last >= 1) \
        else xp.asarray(False)
    first = _first_true_from(within)
    stc = xp.where(survived & (first >= 0), first, -1)
    return dict(survived=survived, converged=converged, strides_to_converge=stc.astype(np.int32),
                final_err_h=e_h[-1], final_err_v=e_v[-1], final_valid=valid[-1])


def summary(rec, p: Params, tol: Tolerance = Tolerance()) -> dict:
    """:func:`convergence` on the host, for one run or a batch (leading axes of
    ``rec.status``, parameters broadcast against them), as NumPy arrays."""
    lead = np.shape(rec.status)
    fields = ("status", "reached", "apex_y", "apex_href", "apex_vx")
    r = {f: np.asarray(getattr(rec, f)) for f in fields}
    q = Params(*(np.broadcast_to(np.asarray(v), lead) for v in p))
    if not lead:  # one run: NumPy, nothing to compile
        return {k: np.asarray(v) for k, v in convergence(_View(**r), q, tol).items()}
    return {k: np.asarray(v) for k, v in _summary_function(len(lead), tol)(r, q).items()}


@functools.lru_cache(maxsize=None)
def _summary_function(ndim: int, tol: Tolerance):
    """:func:`convergence` vmapped over ``ndim`` leading axes and jitted: one compilation
    (run eagerly, its ~40 operations were compiled one by one, about a second of a
    fresh ``slipjax run``)."""
    def one(r, q):
        return convergence(_View(**r), q, tol)

    for _ in range(ndim):
        one = jax.vmap(one)
    return jax.jit(one)


class _View(NamedTuple):
    """The fields of :class:`Records` that :func:`convergence` reads."""

    status: jnp.ndarray
    reached: jnp.ndarray
    apex_y: jnp.ndarray
    apex_href: jnp.ndarray
    apex_vx: jnp.ndarray


def run_metrics(rec: Records, p: Params, tol: Tolerance = Tolerance()) -> dict:
    """Metrics of one run (docs/model.md#metrics and the sweep issue), a dict of scalars / small arrays.

    :func:`convergence` (``survived``, ``converged``, ``strides_to_converge``,
    ``final_err_h``, ``final_err_v``, ``final_valid``), ``status``,
    ``fail_stride``, ``n_apex``; the largest error after each terrain change and the
    strides to recover within ``tol`` (``change_stride``, ``change_max_err``,
    ``change_recovery``, ``max_changes`` long, -1 / 0 where no change), ``n_changes``;
    ``comp_energy_per_stride`` [J] (mean compensation work), ``peak_force`` [N],
    ``peak_friction`` (|Fx/Fy|); ``period`` (1, 2, or 0 if neither over the last
    ``2 * last`` apexes); ``stance_steps`` (RK4 iterations used).
    """
    e_h, e_v, valid = apex_errors(rec, p)
    n = e_h.shape[0] - 1
    conv = convergence(rec, p, tol)
    survived = conv["survived"]
    within = valid & (jnp.abs(e_h) < tol.tol) & (jnp.abs(e_v) < tol.tol)
    err = jnp.maximum(jnp.abs(e_h), jnp.abs(e_v))
    # terrain changes: the first stride standing on a new foothold level
    done = rec.reached >= 1
    dy = jnp.abs(jnp.diff(rec.foot_y))
    is_change = jnp.concatenate([jnp.zeros((1,), bool), (dy >= tol.change) & done[1:] & done[:-1]])
    strides = jnp.arange(1, n + 1)
    order = jnp.argsort(jnp.where(is_change, strides, n + 1))[: tol.max_changes]
    c_stride = jnp.where(is_change[order], strides[order], -1)
    nxt = jnp.concatenate([c_stride[1:], jnp.full((1,), -1)])
    c_end = jnp.where(nxt > 0, nxt, n + 1)  # apex index range [change, next change)
    apex_idx = jnp.arange(n + 1)

    def per_change(cs, ce):
        seg = (apex_idx >= cs) & (apex_idx < ce) & valid
        worst = jnp.max(jnp.where(seg, err, 0.0))
        ok_here = ~seg | within
        rec_from = _first_true_from(jnp.where(apex_idx >= cs, ok_here, True))
        recovery = jnp.where((cs > 0) & (rec_from >= cs) & jnp.any(seg), rec_from - cs, -1)
        return jnp.where(cs > 0, worst, 0.0), recovery

    c_err, c_rec = jax.vmap(per_change)(c_stride, c_end)
    reached_lo = rec.reached >= 3
    n_lo = jnp.maximum(jnp.sum(reached_lo), 1)
    tail = jnp.arange(n + 1) > n - 2 * tol.last
    settle = tail & valid
    d1 = jnp.max(jnp.where(settle[1:] & settle[:-1], jnp.abs(jnp.diff(e_h)) + jnp.abs(jnp.diff(e_v)), 0.0))
    if n >= 2:
        d2 = jnp.max(jnp.where(settle[2:] & settle[:-2],
                               jnp.abs(e_h[2:] - e_h[:-2]) + jnp.abs(e_v[2:] - e_v[:-2]), 0.0))
    else:  # one stride: no period-2 pattern can be seen
        d2 = jnp.asarray(jnp.inf, e_h.dtype)
    period = jnp.where(~survived, 0, jnp.where(d1 < tol.period_tol, 1, jnp.where(d2 < tol.period_tol, 2, 0)))
    return dict(
        **conv, status=rec.status,
        fail_stride=rec.fail_stride, n_apex=jnp.sum(valid).astype(jnp.int32) - 1,
        change_stride=c_stride.astype(jnp.int32), change_max_err=c_err,
        change_recovery=c_rec.astype(jnp.int32), n_changes=jnp.sum(is_change).astype(jnp.int32),
        comp_energy_per_stride=jnp.sum(jnp.where(reached_lo, rec.W_comp, 0.0)) / n_lo,
        peak_force=jnp.max(rec.peak_force), peak_friction=jnp.max(rec.peak_friction),
        period=period.astype(jnp.int32), stance_steps=jnp.sum(rec.stance_steps).astype(jnp.int32),
    )
