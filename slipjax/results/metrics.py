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

from ..model.params import Params
from ..model.records import OK, REACHED_LO, REACHED_TD, Records, apex_valid, array_module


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


def within_tol(e_h, e_v, valid, tol: Tolerance):
    """``within`` (docs/model.md#metrics): apexes recorded (``valid``) with ``|e_h|`` and
    ``|e_v|`` both below ``tol.tol``."""
    xp = array_module(e_h, e_v, valid)
    return valid & (xp.abs(e_h) < tol.tol) & (xp.abs(e_v) < tol.tol)


def converged_rule(within, survived, n: int, tol: Tolerance):
    """``converged`` (docs/model.md#metrics) of a run of ``n`` strides: it survived and its
    last ``tol.last`` apexes are within (``within``: the flags of at least those apexes,
    the last one last); never for a run with fewer apexes than that."""
    xp = array_module(within, survived)
    if n + 1 >= tol.last and tol.last >= 1:
        return survived & xp.all(within[-tol.last:])
    return xp.asarray(False)


def strides_to_converge(last_bad, survived, n: int):
    """``strides_to_converge`` (docs/model.md#metrics) of a run of ``n`` strides from
    ``last_bad``, the last apex not within (-1: none): the apex after it, from which every
    apex is within; -1 if the last apex is not within or the run failed."""
    xp = array_module(last_bad, survived)
    return xp.where(survived & (last_bad < n), last_bad + 1, -1)


def convergence(rec: Records, p: Params, tol: Tolerance = Tolerance()) -> dict:
    """The quantities (docs/model.md#metrics) of one run (see the module doc): ``survived``, ``converged``,
    ``strides_to_converge``, ``final_err_h``, ``final_err_v``, ``final_valid``. Reads only
    ``status``, ``reached`` and the apex records."""
    e_h, e_v, valid = apex_errors(rec, p)
    xp = array_module(e_h, rec.status)  # NumPy on host values: nothing compiled
    n = e_h.shape[0] - 1
    survived = xp.asarray(rec.status) == OK
    within = within_tol(e_h, e_v, valid, tol)
    last_bad = xp.max(xp.where(within, -1, xp.arange(n + 1)))
    stc = strides_to_converge(last_bad, survived, n)
    return dict(survived=survived, converged=converged_rule(within, survived, n, tol),
                strides_to_converge=stc.astype(np.int32),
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


# ------------------------------------------ the metrics as one streaming fold over strides


class Tally(NamedTuple):
    """The carry of the metrics' fold: what the metrics need of a run, accumulated stride
    by stride over blocks of strides (one run; a pytree). Apex ``j`` is the apex after stride ``j`` (apex 0 the initial one);
    ``T = max(2 tol.last, 2)`` and ``M = tol.max_changes``."""

    last_bad: jnp.ndarray  # last apex not within tolerance (-1: none)
    n_valid: jnp.ndarray  # apexes reached after apex 0
    tail_h: jnp.ndarray  # (T,) e_h of the last T apexes (0 where missing or before apex 0)
    tail_v: jnp.ndarray  # (T,) e_v of them
    tail_ok: jnp.ndarray  # (T,) which of them are recorded apexes
    foot: jnp.ndarray  # foothold height of the last stride [m] (0 if it did not touch down)
    done: jnp.ndarray  # whether the last stride touched down
    n_changes: jnp.ndarray  # terrain changes met
    c_stride: jnp.ndarray  # (M,) strides of the first M changes (-1: none)
    c_worst: jnp.ndarray  # (M,) largest apex error from each change to the next
    c_any: jnp.ndarray  # (M,) whether that segment holds a recorded apex
    c_bad: jnp.ndarray  # (M,) its last apex not within tolerance (-1: none)
    w_comp: jnp.ndarray  # sum of W_comp over the strides that lifted off [J]
    n_lo: jnp.ndarray  # strides that lifted off
    f_peak: jnp.ndarray  # largest peak_force so far [N]
    fr_peak: jnp.ndarray  # largest peak_friction so far
    steps: jnp.ndarray  # RK4 iterations so far


class _ApexView(NamedTuple):
    """The record fields :func:`apex_errors` reads."""

    reached: jnp.ndarray
    apex_y: jnp.ndarray
    apex_href: jnp.ndarray
    apex_vx: jnp.ndarray


def _tail_size(tol: Tolerance) -> int:
    return max(2 * int(tol.last), 2)


def tally_start(a0, p: Params, tol: Tolerance) -> Tally:
    """The fold's start: the tally of a run before stride 1, from its initial apex ``a0``
    (an :class:`~slipjax.model.integrate.ApexState`, or anything with its ``y``, ``href``, ``vx``
    and ``status``; the status only shapes the tally like the run's)."""
    view = _ApexView(jnp.zeros((0,), jnp.int32), jnp.reshape(a0.y, (1,)), jnp.reshape(a0.href, (1,)),
                 jnp.reshape(a0.vx, (1,)))
    e_h, e_v, valid = apex_errors(view, p)
    T, M = _tail_size(tol), int(tol.max_changes)
    f = e_h.dtype
    pad = lambda v, fill: jnp.concatenate([jnp.full((T - 1,), fill, v.dtype), v])  # noqa: E731
    i32 = lambda v: jnp.asarray(v, jnp.int32) + 0 * a0.status  # noqa: E731  (batched like a0)
    zero = jnp.zeros((), f) + 0.0 * a0.y
    bad0 = jnp.where(within_tol(e_h, e_v, valid, tol)[0], -1, 0)
    return Tally(last_bad=i32(bad0), n_valid=i32(0), tail_h=pad(e_h, 0.0), tail_v=pad(e_v, 0.0),
                 tail_ok=pad(valid, False), foot=zero, done=jnp.asarray(False) & (a0.status == OK),
                 n_changes=i32(0), c_stride=i32(jnp.full((M,), -1)), c_worst=jnp.zeros((M,), f) + zero,
                 c_any=jnp.zeros((M,), bool) & (a0.status == OK), c_bad=i32(jnp.full((M,), -1)),
                 w_comp=zero, n_lo=i32(0), f_peak=zero, fr_peak=zero, steps=i32(0))


def tally_update(t: Tally, rec, first, p: Params, tol: Tolerance) -> Tally:
    """The fold's step: ``t`` after one block's records ``rec`` (strides ``first .. first
    + B - 1``; its apex 0 is the last apex of the block before, already counted). A whole
    run is one block with ``first = 1``."""
    e_h, e_v, valid = apex_errors(_ApexView(rec.reached, rec.apex_y, rec.apex_href, rec.apex_vx), p)
    e_h, e_v, valid = e_h[1:], e_v[1:], valid[1:]
    B = e_h.shape[0]
    T, M = _tail_size(tol), int(tol.max_changes)
    j = jnp.asarray(first, jnp.int32) + jnp.arange(B, dtype=jnp.int32)  # apex = stride number
    within = within_tol(e_h, e_v, valid, tol)
    last_bad = jnp.maximum(t.last_bad, jnp.max(jnp.where(within, -1, j)))
    # terrain changes: a stride whose foothold differs from the last one's by
    # at least tol.change, both having touched down
    done = rec.reached >= REACHED_TD
    prev_foot = jnp.concatenate([jnp.reshape(t.foot, (1,)), rec.foot_y[:-1]])
    prev_done = jnp.concatenate([jnp.reshape(t.done, (1,)), done[:-1]])
    is_change = (jnp.abs(rec.foot_y - prev_foot) >= tol.change) & done & prev_done
    count = t.n_changes + jnp.cumsum(is_change.astype(jnp.int32))  # changes at strides <= j
    slots = jnp.arange(M, dtype=jnp.int32)[:, None]
    found = jnp.max(jnp.where(is_change[None] & (count[None] - 1 == slots), j[None], -1), axis=1)
    c_stride = jnp.where(found > 0, found, t.c_stride)
    # apex j lies between the change of its slot and the next one (the last slot runs on)
    seg = valid[None] & (jnp.minimum(count, M)[None] - 1 == slots)
    err = jnp.maximum(jnp.abs(e_h), jnp.abs(e_v))
    reached_lo = rec.reached >= REACHED_LO
    return Tally(
        last_bad=last_bad.astype(jnp.int32),
        n_valid=(t.n_valid + jnp.sum(valid)).astype(jnp.int32),
        tail_h=jnp.concatenate([t.tail_h, e_h])[-T:], tail_v=jnp.concatenate([t.tail_v, e_v])[-T:],
        tail_ok=jnp.concatenate([t.tail_ok, valid])[-T:],
        foot=rec.foot_y[-1], done=done[-1],
        n_changes=count[-1].astype(jnp.int32), c_stride=c_stride.astype(jnp.int32),
        c_worst=jnp.maximum(t.c_worst, jnp.max(jnp.where(seg, err[None], 0.0), axis=1)),
        c_any=t.c_any | jnp.any(seg, axis=1),
        c_bad=jnp.maximum(t.c_bad, jnp.max(jnp.where(seg & ~within[None], j[None], -1), axis=1)).astype(jnp.int32),
        w_comp=t.w_comp + jnp.sum(jnp.where(reached_lo, rec.W_comp, 0.0)),
        n_lo=(t.n_lo + jnp.sum(reached_lo)).astype(jnp.int32),
        f_peak=jnp.maximum(t.f_peak, jnp.max(rec.peak_force)),
        fr_peak=jnp.maximum(t.fr_peak, jnp.max(rec.peak_friction)),
        steps=(t.steps + jnp.sum(rec.stance_steps)).astype(jnp.int32))


def tally_finish(t: Tally, last, p: Params, n_strides: int, tol: Tolerance) -> dict:
    """The fold's end: the metrics of :func:`run_metrics` from the tally of a whole run of
    ``n_strides`` and its last apex state ``last`` (anything with its ``status`` and
    ``fail_stride``)."""
    n = int(n_strides)
    survived = last.status == OK
    converged = converged_rule(within_tol(t.tail_h, t.tail_v, t.tail_ok, tol), survived, n, tol)
    stc = strides_to_converge(t.last_bad, survived, n)
    # per change: the largest error, and the strides until every
    # apex of its segment stays within (-1 if the last apex is outside, or none was)
    cs = t.c_stride
    rec_from = jnp.where(t.c_bad == n, -1, jnp.where(t.c_bad >= 0, t.c_bad + 1, 0))
    recovery = jnp.where((cs > 0) & (rec_from >= cs) & t.c_any, rec_from - cs, -1)
    c_err = jnp.where(cs > 0, t.c_worst, 0.0)
    # period: the last 2 K apexes (the tail)
    settle = t.tail_ok[-2 * tol.last:] if tol.last >= 1 else t.tail_ok[:0]
    eh, ev = t.tail_h[-settle.shape[0]:], t.tail_v[-settle.shape[0]:]
    d1 = jnp.max(jnp.where(settle[1:] & settle[:-1], jnp.abs(jnp.diff(eh)) + jnp.abs(jnp.diff(ev)), 0.0),
                 initial=0.0)
    if n >= 2:
        d2 = jnp.max(jnp.where(settle[2:] & settle[:-2], jnp.abs(eh[2:] - eh[:-2]) + jnp.abs(ev[2:] - ev[:-2]),
                               0.0), initial=0.0)
    else:
        d2 = jnp.asarray(jnp.inf, eh.dtype)
    period = jnp.where(~survived, 0, jnp.where(d1 < tol.period_tol, 1, jnp.where(d2 < tol.period_tol, 2, 0)))
    return dict(
        survived=survived, converged=converged, strides_to_converge=stc.astype(jnp.int32),
        final_err_h=t.tail_h[-1], final_err_v=t.tail_v[-1], final_valid=t.tail_ok[-1],
        status=last.status, fail_stride=last.fail_stride, n_apex=t.n_valid.astype(jnp.int32),
        change_stride=cs.astype(jnp.int32), change_max_err=c_err, change_recovery=recovery.astype(jnp.int32),
        n_changes=t.n_changes.astype(jnp.int32), comp_energy_per_stride=t.w_comp / jnp.maximum(t.n_lo, 1),
        peak_force=t.f_peak, peak_friction=t.fr_peak, period=period.astype(jnp.int32),
        stance_steps=t.steps.astype(jnp.int32))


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

    The metrics' fold over the whole run as one block: :func:`tally_start` at apex 0,
    one :func:`tally_update` with every stride, :func:`tally_finish` (a run on ground
    per stride folds block by block, :mod:`slipjax.engine.blocks`: the same rules).
    """
    a0 = _Apex0(y=rec.apex_y[0], href=rec.apex_href[0], vx=rec.apex_vx[0], status=rec.status)
    n = rec.apex_y.shape[0] - 1
    t = tally_update(tally_start(a0, p, tol), rec, 1, p, tol)
    return tally_finish(t, rec, p, n, tol)


class _Apex0(NamedTuple):
    """Apex 0 of a run's records, as :func:`tally_start` reads it."""

    y: jnp.ndarray
    href: jnp.ndarray
    vx: jnp.ndarray
    status: jnp.ndarray
