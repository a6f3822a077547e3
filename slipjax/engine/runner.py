"""The edge: validate, cast, ``jit`` and ``vmap`` :func:`slipjax.model.integrate.simulate`.

:func:`run` takes one robot (scalar leaves) or a batch (leaves with a leading axis, or
scalars broadcast against it) and one terrain or a batch of terrains, validates
everything in NumPy before anything is traced, and calls a compiled function cached per
static configuration, so a second call with the same shapes does not recompile.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..model import accuracy
from . import blocks, edge
from ..model.control import paper_stance_time
from .edge import float_dtype
from ..model.integrate import initial_apex, simulate_block, simulate_carry
from ..results.metrics import Tolerance, run_metrics
from ..model.records import APEX_FIELDS, RUN_FIELDS, Records
from ..model.params import INT_FIELDS, Params, SimConfig, impulse_for, validate
from ..model.terrain import Draws, Stochastic, Terrain, flat, level, pad


def bucket(n_edges: int) -> int:
    """Terrain size used for ``n_edges`` edges: the next power of two, at least 8.

    Padding terrains to a few fixed sizes means runs on different terrains share one
    compiled function; padding edges lie far away and change nothing.
    """
    return max(8, 1 << (int(n_edges) - 1).bit_length())


def as_host(params: Params, batch: int | None = None) -> Params:
    """Cast leaves to NumPy arrays (floats in :func:`float_dtype`, codes int32), broadcast
    to ``batch``: the one cast of parameters (a dispatched call places them itself)."""
    dt = float_dtype()
    out = {}
    for name in Params._fields:
        v = np.asarray(getattr(params, name))
        v = v.astype(np.int32) if name in INT_FIELDS else v.astype(dt)
        if batch is not None:
            v = np.broadcast_to(v, (batch,))
        out[name] = v
    return Params(**out)


def as_arrays(params: Params, batch: int | None = None) -> Params:
    """:func:`as_host` as JAX arrays (on the default device)."""
    return Params(*(jnp.asarray(v) for v in as_host(params, batch)))


def terrain_host(terrain: Terrain, batch: int | None = None) -> Terrain:
    """A terrain (or stacked batch) as NumPy float arrays padded to :func:`bucket` edges,
    checked against a parameter batch of ``batch``: the one host-side cast of a terrain
    (:func:`terrain_arrays` and :func:`run`'s dispatch both use it)."""
    if not isinstance(terrain, Terrain):
        raise ValueError(f"{type(terrain).__name__} ground is not a profile of x (a Terrain): "
                         "stochastic ground changes per stride (docs/model.md#stochastic-ground) and runs through "
                         "slipjax.run or a sweep; gradients and tuning take a Terrain")
    arrs = [np.asarray(a, dtype=float) for a in terrain]
    size = bucket(arrs[0].shape[-1])
    if arrs[0].ndim == 1:
        t = pad(Terrain(*arrs), size)
    elif arrs[0].shape[-1] != size:
        from ..model.terrain import stack

        t = stack([Terrain(*(a[i] for a in arrs)) for i in range(arrs[0].shape[0])], n_edges=size)
    else:
        t = Terrain(*arrs)
    if batch is not None and t.edges.ndim == 2 and t.edges.shape[0] != batch:
        raise ValueError(f"terrain batch has {t.edges.shape[0]} profiles but the parameter batch has {batch}")
    return t


def terrain_arrays(terrain: Terrain, batch: int | None = None) -> Terrain:
    """:func:`terrain_host` as JAX arrays of the float dtype in use (on the default device)."""
    dt = float_dtype()
    return Terrain(*(jnp.asarray(a, dtype=dt) for a in terrain_host(terrain, batch)))


def batch_size(params: Params) -> int | None:
    """Leading size of the batched leaves of ``params``; None if every leaf is a scalar."""
    sizes = {np.shape(getattr(params, f))[0] for f in Params._fields if np.ndim(getattr(params, f)) > 0}
    if not sizes:
        return None
    if len(sizes) > 1 or any(np.ndim(getattr(params, f)) > 1 for f in Params._fields):
        raise ValueError(f"batched parameters must be 1-D arrays of one length; got lengths {sorted(sizes)}")
    return sizes.pop()


def _with_estimate_inputs(rec: Records, f) -> dict:
    """The records as a dict (each leaf through ``f``), with what the error estimate reads."""
    d = {k: f(v) for k, v in rec._asdict().items()}
    d.update({k: f(v) for k, v in accuracy.estimate_inputs(rec).items()})
    return d


def run(params: Params | None = None, terrain: Terrain | Stochastic | None = None,
        config: SimConfig = SimConfig(), *, block: int | None = None) -> Records:
    """Simulate one robot or a batch; returns :class:`~slipjax.model.integrate.Records` of NumPy arrays.

    Each sample runs at its own stance step (``Records.dt``) and again at twice that step;
    ``Records.err_est`` is the resulting estimate of its largest apex error, and a sample
    whose estimate misses ``config.tol`` is run again with a smaller step (docs/model.md#accuracy,
    :func:`slipjax.model.accuracy.run_with_estimate`). With a forced ``config.dt`` nothing is
    refined.

    Args:
        params: :class:`Params` (scalars for one robot; 1-D arrays of a common length for a
            batch, scalars broadcast). Defaults to the paper preset.
        terrain: one :class:`Terrain`, or a stacked batch (``slipjax.model.terrain.stack``) with
            one profile per sample; or stochastic ground per stride (a
            :class:`~slipjax.model.terrain.Stochastic`, docs/model.md#stochastic-ground: one seed, or one per sample).
            Defaults to flat ground.
        config: static :class:`SimConfig`.
        block: on stochastic ground, the longest block of strides run as one scan
            (:func:`slipjax.engine.blocks.block_lengths`; default :data:`slipjax.engine.blocks.BLOCK`).
            A long run is simulated block by block, carrying the apex state (the
            controller's memory included); its records are those of one scan.

    Raises ``ValueError`` naming the first bad parameter before anything compiles.
    """
    params = validate(Params.paper() if params is None else params)
    config = impulse_for(params, config.check())  # (no RIC sample: its segment is not compiled)
    terrain = flat() if terrain is None else terrain
    if isinstance(terrain, Stochastic):
        return _run_per_stride(params, terrain, config, block)
    n = batch_size(params)
    t_batched = np.ndim(terrain.edges) == 2
    if t_batched and n is None:
        n = np.shape(terrain.edges)[0]
    terrain = terrain_host(terrain, n)  # (checked against the parameter batch)
    count = 1 if n is None else n
    ts = np.broadcast_to(np.asarray(paper_stance_time(params), float), (count,))  # Eq. 6
    h0 = np.broadcast_to(np.asarray(accuracy.stance_step(params, config), dtype=float), (count,)).copy()
    call = _dispatch(params, terrain, config, count, ts)
    out = accuracy.run_with_estimate(call, h0, config.tol, forced=config.dt is not None)
    if n is None:
        out = {k: v[0] for k, v in out.items()}
    dtype = np.dtype(float_dtype())
    out["dt"] = np.asarray(out["dt"], dtype=dtype)
    out["err_est"] = np.asarray(out["err_est"], dtype=dtype)
    return Records(**out)


REC = "rec/"
"""Prefix of the records' names in the rows of :func:`run_one` (the metrics of
:func:`slipjax.results.metrics.run_metrics` share some of their names)."""


def run_one(pf, pi, ground, h, config: SimConfig, tol: Tolerance, layout):
    """One run of a batch call, as :func:`run` and the sweeps (:mod:`slipjax.analyses.sweep`) run
    it: its records (names prefixed :data:`REC`), its metrics (docs/model.md#metrics) and
    what the error estimate reads, packed in two rows (:class:`slipjax.engine.edge.OutputLayout`).
    One program for both: a sweep keeps the metrics, :func:`run` the records (the host
    unpacks only what it keeps)."""
    p = edge.unpack_params(pf, pi)
    rec, _, block = simulate_block(p, edge.unpack_ground(ground), config, h)
    m = {REC + k: getattr(rec, k) for k in RUN_FIELDS}  # the others are in the block
    m.update(run_metrics(rec, p, tol))
    m.update(accuracy.estimate_inputs(rec))
    return layout.pack(m, block, REC)


def program(config: SimConfig, batched: bool, n_dev: int, tol: Tolerance = Tolerance()):
    """The compiled call of :func:`run_one` and its layout (one per process and argument
    set): calls of one sample (the one-sample program) or (``batched``) of one device's
    lanes, on the local devices in turn (:class:`slipjax.engine.edge.Spread`, one program
    per call shape)."""
    return _program(config, bool(batched), int(n_dev), tol)


@edge.shared
def _program(config: SimConfig, batched: bool, n_dev: int, tol: Tolerance):
    layout = edge.OutputLayout()
    return edge.spread(run_one, (config, tol, layout), n_dev, batched, values=True), layout


def _dispatch(params: Params, terrain: Terrain, config: SimConfig, n: int, ts):
    """``call(h, idx)`` for :func:`slipjax.model.accuracy.run_with_estimate` (``terrain`` from
    :func:`terrain_host`): runs of the ``n``
    configurations through the one dispatch of batches (:func:`slipjax.engine.edge.ordered_runs`,
    the lane rule :func:`slipjax.engine.edge.lanes_for`)."""
    import jax

    n_dev = len(jax.local_devices())
    packed = edge.pack_chunk(params, terrain, n)
    lanes = 1 if edge.one_sample_batch(n) else edge.lanes_for(2 * n, n_dev, config.n_strides)
    fn, layout = program(config, lanes > 1, n_dev)
    est = set(accuracy.EST_KEYS)

    def keep(name):  # the records, and what the error estimate and the work order read
        if name.startswith(REC):
            return name[len(REC):]
        return "trips" if name == "stance_steps" else (name if name in est else None)

    call = edge.ordered_runs(fn, layout, packed, lanes, ts, lambda rows: rows["trips"], keep,
                             coarse_keep=est | {"trips"})

    def records(h, idx):
        out = call(h, idx)
        out.pop("trips")
        return out

    return records


# --- ground per stride (docs/model.md#stochastic-ground): runs in blocks of strides ----------------------------------
def _start(p, h):
    """Apex 0 above ground at 0 (docs/model.md#stochastic-ground: ``h_0 = 0``)."""
    return initial_apex(p, level(jnp.zeros_like(p.m)))


def _block(p, h, ground, start, config):
    """One block of strides on ground per stride: ``(last apex state, records)``."""
    rec, last = simulate_carry(p, ground, config, h, start)
    return last, rec


def join_blocks(parts: list) -> dict:
    """The records of a run from those of its blocks (dicts or Records of NumPy arrays with
    a leading batch axis, in order): apex fields without each later block's apex 0 (the
    last apex of the block before), per-stride fields end to end, run-level fields of the
    last block."""
    first = parts[0]._asdict() if hasattr(parts[0], "_asdict") else dict(parts[0])
    rest = [p._asdict() if hasattr(p, "_asdict") else dict(p) for p in parts[1:]]
    out = {}
    for k, v in first.items():
        if k in RUN_FIELDS:
            out[k] = rest[-1][k] if rest else v
        elif k in APEX_FIELDS:
            out[k] = np.concatenate([v] + [r[k][:, 1:] for r in rest], axis=1)
        else:
            out[k] = np.concatenate([v] + [r[k] for r in rest], axis=1)
    return out


def _run_per_stride(params: Params, ground: Stochastic, config: SimConfig, block) -> Records:
    """:func:`run` on stochastic ground: the samples in calls of :func:`slipjax.engine.edge.lanes_for` runs,
    each run in blocks (:func:`slipjax.engine.blocks.run_in_blocks`), with the error estimate."""
    n = batch_size(params)
    g = ground.size
    if n is not None and g is not None and n != g:
        raise ValueError(f"stochastic ground has {g} seeds but the parameter batch has {n}")
    single = n is None and g is None
    n = 1 if single else (n if n is not None else g)
    blocks.block_lengths(config.n_strides, block)  # checks block
    p = as_host(params, n)
    h0 = np.broadcast_to(np.asarray(accuracy.stance_step(params, config), dtype=float), (n,)).copy()
    n_dev = len(jax.local_devices())
    size = edge.lanes_for(max(2, 2 * n), n_dev, config.n_strides)
    start = edge.spread(_start, (), n_dev)
    dtype = np.dtype(float_dtype())

    def call(h, idx):
        rows, inv = np.unique(idx, return_inverse=True)
        draws = Draws(ground, n, rows)
        parts = []
        blocks.run_in_blocks(
            lambda length: edge.spread(_block, (config._replace(n_strides=length),), n_dev, values=True),
            start, (jax.tree_util.tree_map(lambda v: v[idx], p), np.asarray(h, dtype)),
            lambda length: draws.next(length)[inv], len(idx), config.n_strides, size, block=block,
            consume=lambda first, rec: parts.append(rec), dtype=dtype)
        return _with_estimate_inputs(Records(**join_blocks(parts)), np.asarray)

    out = accuracy.run_with_estimate(call, h0, config.tol, forced=config.dt is not None)
    if single:
        out = {k: v[0] for k, v in out.items()}
    out["dt"] = np.asarray(out["dt"], dtype=dtype)
    out["err_est"] = np.asarray(out["err_est"], dtype=dtype)
    return Records(**out)
