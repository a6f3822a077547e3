"""Long runs in blocks of strides: the block rule, the host loop that carries the apex
state from block to block, and the metrics (docs/model.md#metrics) accumulated block by block.

Ground that changes per stride (docs/model.md#stochastic-ground, :class:`slipjax.model.terrain.Stochastic`) is an input
per stride, drawn on the host. A run of ``N`` strides on it runs as blocks
(:func:`block_lengths`): each block is one compiled ``lax.scan`` of its strides
(:func:`slipjax.model.integrate.simulate_carry`) that starts from the last apex state of the
block before it (the robot and the controller's memory, :class:`~slipjax.model.integrate.ApexState`),
so the device never holds more than a block of per-stride records, the heights are drawn
a block at a time (:class:`slipjax.model.terrain.Draws`), and one compiled block serves runs of
any length. The strides' arithmetic is the same as in one scan: the records of a run in
blocks equal those of one scan to the bit (``tests/model/test_stochastic.py``).

A sweep does not keep the records: its metrics are the fold of :mod:`slipjax.results.metrics`
(:func:`~slipjax.results.metrics.tally_start`, one :func:`~slipjax.results.metrics.tally_update` per
block, :func:`~slipjax.results.metrics.tally_finish`), of which :func:`slipjax.results.metrics.run_metrics`
is the one-block case (equal to the bit except ``comp_energy_per_stride``, a sum taken in
another order: equal to rounding). :func:`outcome` and :func:`apexes_reached` read the
fold's :class:`~slipjax.results.metrics.Tally` for a sweep without metrics.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..results.metrics import Tally
from ..model.records import OK
from ..model.terrain import StrideGround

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
      :class:`~slipjax.model.terrain.StrideGround` of the call's samples;
    - ``heights(length)``: the heights ``(n, length)`` [m] of the next ``length`` strides
      of every sample (host, e.g. :meth:`slipjax.model.terrain.Draws.next`);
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


def outcome(t: Tally, last) -> dict:
    """The light result of a sweep without metrics (``metrics=False``): status,
    ``fail_stride``, the last apex (``last_height`` above its foothold [m], ``last_vx``
    [m/s]; 0 if the run failed, as the records' fill value) and ``stance_steps``."""
    ok = last.status == OK
    f = lambda v: jnp.where(ok, v, 0.0)  # noqa: E731
    return dict(status=last.status, fail_stride=last.fail_stride, last_height=f(last.y) - f(last.href),
                last_vx=f(last.vx), stance_steps=t.steps.astype(jnp.int32))


def apexes_reached(t: Tally):
    """Apexes reached after apex 0 (what :func:`slipjax.model.accuracy.estimate_inputs` counts)."""
    return t.n_valid.astype(jnp.int32)

