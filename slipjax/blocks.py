"""Long runs in blocks of strides: the block rule, the host loop that carries the apex
state from block to block, and the metrics (docs/model.md#metrics) accumulated block by block.

Ground that changes per stride (docs/model.md#stochastic-ground, :class:`slipjax.terrain.Stochastic`) is an input
per stride, drawn on the host. A run of ``N`` strides on it runs as blocks
(:func:`block_lengths`): each block is one compiled ``lax.scan`` of its strides
(:func:`slipjax.integrate.simulate_carry`) that starts from the last apex state of the
block before it (the robot and the controller's memory, :class:`~slipjax.integrate.ApexState`),
so the device never holds more than a block of per-stride records, the heights are drawn
a block at a time (:class:`slipjax.terrain.Draws`), and one compiled block serves runs of
any length. The strides' arithmetic is the same as in one scan: the records of a run in
blocks equal those of one scan to the bit (``tests/test_stochastic.py``).

A sweep does not keep the records: :class:`Tally` accumulates, block by block, what
:func:`slipjax.metrics.run_metrics` computes from the records of the whole run, and
:func:`finish` turns it into the same metrics (equal to the bit except
``comp_energy_per_stride``, a sum taken in another order: equal to rounding).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .metrics import Tolerance, apex_errors
from .params import Params
from .records import OK, REACHED_LO, REACHED_TD
from .terrain import StrideGround

BLOCK = 250
"""The longest block [strides]. A run of at most this many strides is one block (one
scan); a longer one is ``ceil(N / BLOCK)`` blocks of equal length, the last one shorter by
the remainder (so at most two compiled block lengths per run length). 250 strides of the
records of a 128-lane call are about 13 MB, and the per-block cost of the host loop (one
dispatch per call and a read of the error-estimate rows) is small against 250 strides."""


def block_lengths(n_strides: int, block: int | None = None) -> list[int]:
    """The lengths of the blocks of a run of ``n_strides`` (at most ``block`` each,
    :data:`BLOCK` by default): ``ceil(N / block)`` blocks of ``ceil(N / blocks)`` strides,
    the last one taking what is left."""
    n = int(n_strides)
    block = BLOCK if block is None else int(block)
    if n < 1 or block < 1:
        raise ValueError(f"need n_strides >= 1 and block >= 1; got {n}, {block}")
    k = math.ceil(n / block)
    size = math.ceil(n / k)
    out = [size] * (n // size)
    if n % size:
        out.append(n % size)
    return out


def run_in_blocks(step_for: Callable[[int], Callable], start: Callable, inputs: Sequence,
                  heights: Callable[[int], np.ndarray], n: int, n_strides: int, size: int, *,
                  block: int | None = None, put: Callable | None = None,
                  consume: Callable | None = None, dtype=np.float64):
    """Run ``n`` samples for ``n_strides`` strides in blocks, as calls of ``size`` samples.

    - ``inputs``: pytrees with a leading sample axis (what every block reads: parameters,
      steps), split into calls of exactly ``size`` (the last padded with a repeat of its
      first sample: one compiled shape);
    - ``start(*inputs_c)``: the carry of a call before stride 1 (compiled);
    - ``step_for(length)``: the compiled block ``fn(*inputs_c, ground_c, carry_c) ->
      (carry_c, out_c)`` for blocks of ``length`` strides, with ``ground_c`` a
      :class:`~slipjax.terrain.StrideGround` of the call's samples;
    - ``heights(length)``: the heights ``(n, length)`` [m] of the next ``length`` strides
      of every sample (host, e.g. :meth:`slipjax.terrain.Draws.next`);
    - ``put``: places a list of per-call pytrees on the devices (one transfer);
    - ``consume(first, out)``: called with each block's outputs, a pytree of NumPy arrays
      ``(n, ...)`` (padding dropped), and the number of the block's first stride; block
      ``b + 1`` is dispatched before block ``b`` is read back.

    Returns the per-call carries and inputs (as placed on the devices), for a last call
    on the final carries.
    """
    size = max(1, int(size))
    calls = []
    for lo in range(0, n, size):
        hi = min(lo + size, n)
        calls.append(np.concatenate([np.arange(lo, hi), np.full(size - (hi - lo), lo)]))
    chunks = [jax.tree_util.tree_map(lambda v: np.asarray(v)[idx], tuple(inputs)) for idx in calls]
    if put is not None:
        chunks = put(chunks)
    carries = [start(*c) for c in chunks]
    pending = None
    first = 1
    for length in block_lengths(n_strides, block):
        fn = step_for(length)
        hb = np.asarray(heights(length), dtype)
        grounds = [StrideGround(hb[idx], np.full(size, first, np.int32)) for idx in calls]
        if put is not None:
            grounds = put(grounds)
        outs = []
        for c, (chunk, ground) in enumerate(zip(chunks, grounds)):
            carries[c], o = fn(*chunk, ground, carries[c])
            outs.append(o)
        if pending is not None and consume is not None:
            consume(pending[0], gather(pending[1], n))
        pending = (first, outs)
        first += length
    if consume is not None:
        consume(pending[0], gather(pending[1], n))
    return carries, chunks


def gather(outs: list, n: int):
    """Per-call outputs (pytrees with a leading axis of the call size) as one pytree of
    NumPy arrays ``(n, ...)``, the padding of the last call dropped."""
    return jax.tree_util.tree_map(lambda *v: np.concatenate([np.asarray(a) for a in v])[:n], *outs)


# ----------------------------------------------------------- the metrics, block by block


class Tally(NamedTuple):
    """What :func:`slipjax.metrics.run_metrics` needs of a run, accumulated block by block
    (one run; a pytree). Apex ``j`` is the apex after stride ``j`` (apex 0 the initial one);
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


class _View(NamedTuple):
    """The record fields :func:`slipjax.metrics.apex_errors` reads."""

    reached: jnp.ndarray
    apex_y: jnp.ndarray
    apex_href: jnp.ndarray
    apex_vx: jnp.ndarray


def _tail_size(tol: Tolerance) -> int:
    return max(2 * int(tol.last), 2)


def _within(e_h, e_v, valid, tol: Tolerance):
    return valid & (jnp.abs(e_h) < tol.tol) & (jnp.abs(e_v) < tol.tol)


def tally_start(a0, p: Params, tol: Tolerance) -> Tally:
    """The tally of a run before stride 1, from its initial apex ``a0`` (an ApexState)."""
    view = _View(jnp.zeros((0,), jnp.int32), jnp.reshape(a0.y, (1,)), jnp.reshape(a0.href, (1,)),
                 jnp.reshape(a0.vx, (1,)))
    e_h, e_v, valid = apex_errors(view, p)
    T, M = _tail_size(tol), int(tol.max_changes)
    f = e_h.dtype
    pad = lambda v, fill: jnp.concatenate([jnp.full((T - 1,), fill, v.dtype), v])  # noqa: E731
    i32 = lambda v: jnp.asarray(v, jnp.int32) + 0 * a0.status  # noqa: E731  (batched like a0)
    zero = jnp.zeros((), f) + 0.0 * a0.y
    bad0 = jnp.where(_within(e_h, e_v, valid, tol)[0], -1, 0)
    return Tally(last_bad=i32(bad0), n_valid=i32(0), tail_h=pad(e_h, 0.0), tail_v=pad(e_v, 0.0),
                 tail_ok=pad(valid, False), foot=zero, done=jnp.asarray(False) & (a0.status == OK),
                 n_changes=i32(0), c_stride=i32(jnp.full((M,), -1)), c_worst=jnp.zeros((M,), f) + zero,
                 c_any=jnp.zeros((M,), bool) & (a0.status == OK), c_bad=i32(jnp.full((M,), -1)),
                 w_comp=zero, n_lo=i32(0), f_peak=zero, fr_peak=zero, steps=i32(0))


def tally_update(t: Tally, rec, first, p: Params, tol: Tolerance) -> Tally:
    """``t`` after one block's records ``rec`` (strides ``first .. first + B - 1``; its
    apex 0 is the last apex of the block before, already counted)."""
    e_h, e_v, valid = apex_errors(_View(rec.reached, rec.apex_y, rec.apex_href, rec.apex_vx), p)
    e_h, e_v, valid = e_h[1:], e_v[1:], valid[1:]
    B = e_h.shape[0]
    T, M = _tail_size(tol), int(tol.max_changes)
    j = jnp.asarray(first, jnp.int32) + jnp.arange(B, dtype=jnp.int32)  # apex = stride number
    within = _within(e_h, e_v, valid, tol)
    last_bad = jnp.maximum(t.last_bad, jnp.max(jnp.where(within, -1, j)))
    # terrain changes (run_metrics): a stride whose foothold differs from the last one's by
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


def finish(t: Tally, last, p: Params, n_strides: int, tol: Tolerance) -> dict:
    """The metrics of :func:`slipjax.metrics.run_metrics` from the tally of a whole run of
    ``n_strides`` and its last apex state ``last`` (same names, shapes and dtypes)."""
    n = int(n_strides)
    survived = last.status == OK
    within = _within(t.tail_h, t.tail_v, t.tail_ok, tol)
    converged = (survived & jnp.all(within[-tol.last:])) if (n + 1 >= tol.last and tol.last >= 1) \
        else jnp.asarray(False)
    stc = jnp.where(survived & (t.last_bad < n), t.last_bad + 1, -1)
    # per change (run_metrics' per_change): the largest error, and the strides until every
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


def outcome(t: Tally, last) -> dict:
    """The light result of a sweep without metrics (``metrics=False``): status,
    ``fail_stride``, the last apex (``last_height`` above its foothold [m], ``last_vx``
    [m/s]; 0 if the run failed, as the records' fill value) and ``stance_steps``."""
    ok = last.status == OK
    f = lambda v: jnp.where(ok, v, 0.0)  # noqa: E731
    return dict(status=last.status, fail_stride=last.fail_stride, last_height=f(last.y) - f(last.href),
                last_vx=f(last.vx), stance_steps=t.steps.astype(jnp.int32))


def apexes_reached(t: Tally):
    """Apexes reached after apex 0 (what :func:`slipjax.accuracy.estimate_inputs` counts)."""
    return t.n_valid.astype(jnp.int32)

