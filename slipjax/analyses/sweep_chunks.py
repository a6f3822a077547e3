"""How a sweep's configurations run: :class:`Plan` (the index arithmetic and terrain
table of a checked :class:`~slipjax.analyses.sweep_spec.SweepSpec`), the compiled call of a chunk
(:func:`chunk_function`) and :func:`evaluate_chunk`, which runs one chunk with the error
estimate; configurations on ground per stride run in blocks of strides
(:mod:`slipjax.engine.blocks`)."""

from __future__ import annotations

import numpy as np

import jax

from ..model import terrain as T
from ..model import accuracy
from ..engine import edge
from ..model.control import paper_stance_time
from ..engine import blocks
from ..model.integrate import simulate, simulate_carry
from ..results.metrics import Tolerance, tally_finish, tally_start, tally_update
from ..model.params import CHOICES, Params, SimConfig, impulse_for
from ..engine.runner import REC, bucket, program
from ..model.scenarios import reach
from .sweep_spec import CATEGORICAL, RECORD_FIELDS, TERRAIN_AXES, SweepSpec


class Plan:
    """Index arithmetic and terrain table of a checked sweep."""

    def __init__(self, spec: SweepSpec):
        self.spec = spec
        self.dims = spec.dims()
        self.shape = tuple(n for _, n in self.dims)
        self.values = spec.axis_values()
        self.n = spec.size()
        n_local = len(jax.local_devices())
        self.n_dev = n_local if spec.devices is None else max(1, min(int(spec.devices), n_local))
        # the chunk layout depends on the sweep alone (so a sweep resumes on another device
        # count); a chunk runs as compiled calls of `lanes` configurations, each on one
        # device in turn, padded to a whole round of `batch` (one call per device)
        self.chunk = min(int(spec.chunk), self.n)
        self._terrain_table()
        # a small sweep with its metrics runs one configuration per call, through the
        # program of one robot (edge.one_sample_batch); ground per stride runs in blocks
        self.one_sample = bool(spec.metrics and not self.per_stride.any() and edge.one_sample_batch(self.n))
        self.lanes = 1 if self.one_sample else edge.lanes_for(max(2, self.chunk), self.n_dev,
                                                              spec.config.n_strides)
        self.batch = self.lanes * self.n_dev
        self.padded = -(-self.chunk // self.batch) * self.batch
        self.n_chunks = -(-self.n // self.chunk)
        # the compiled calls' config: without the RIC impulse segment if no configuration
        # uses RIC (not part of the fingerprint: the results are the same)
        strategies = np.asarray([CHOICES["strategy"].index(v) for v in self.values["strategy"]]
                                if "strategy" in self.values else np.ravel(spec.base.strategy))
        self.config = impulse_for(spec.base._replace(strategy=strategies), spec.config)

    def dim_of(self, name: str) -> int:
        """The dimension of the axis ``name``: its place in the grid, or the zipped one."""
        return len(self.spec.grid) if name in (self.spec.zip or {}) else list(self.spec.grid).index(name)

    def _value(self, name, idx_per_dim, default):
        if name in self.values:
            return self.values[name][idx_per_dim[self.dim_of(name)]]
        return np.broadcast_to(np.asarray(default), idx_per_dim[0].shape)

    def _terrain_table(self):
        spec = self.spec
        axes = [a for a in TERRAIN_AXES if a in self.values]
        combos = [()]
        for a in axes:
            combos = [c + (v,) for c in combos for v in self.values[a]]
        vx_names = ("vx0", "xd_des", "x0")
        tmp = {k: (self.values[k] if k in self.values else [getattr(spec.base, k)]) for k in vx_names}
        far = reach(spec.base._replace(vx0=max(np.abs(tmp["vx0"])), xd_des=max(np.abs(tmp["xd_des"])),
                                       x0=max(tmp["x0"])), spec.config.n_strides)
        built = []
        for combo in combos:
            kw = dict(zip(axes, combo))
            kind = str(kw.get("terrain", spec.terrain))
            step = kw.get("step", spec.step)
            scales = {s: (None if kw.get(s, getattr(spec, s)) is None else float(kw.get(s, getattr(spec, s))))
                      for s in T.SCALE_SETTINGS}
            built.append(T.build(kind, seed=int(kw.get("seed", spec.seed)),
                                 amplitude=float(kw.get("amplitude", spec.amplitude)),
                                 step=None if step is None else float(step), x_max=far, **scales))
        # ground per stride (docs/model.md#stochastic-ground): a seed and a scale per combination; the profile
        # table holds flat ground in its place (never read)
        sto = [isinstance(b, T.Stochastic) for b in built]
        self.per_stride = np.asarray(sto, bool)
        self.sto_seed = np.asarray([b.seed if s else 0 for b, s in zip(built, sto)], np.int64)
        self.sto_scale = np.asarray([b.scale if s else 0.0 for b, s in zip(built, sto)], float)
        dists = {b.dist for b, s in zip(built, sto) if s}
        self.sto_dist = dists.pop() if dists else None
        profiles = [T.flat() if s else b for b, s in zip(built, sto)]
        size = bucket(max(t.n_edges for t in profiles))
        self.terrains = T.stack(profiles, n_edges=size)
        self.terrain_axes = axes
        self.terrain_keys = {c: i for i, c in enumerate(combos)}

    def _chunk_index(self, i: int):
        """Grid indices (per dimension) of chunk ``i``'s ``padded`` configurations (padded
        with configuration 0) and how many are real."""
        flat = np.arange(i * self.chunk, i * self.chunk + self.padded)
        n_real = int(np.clip(self.n - i * self.chunk, 0, self.chunk))
        flat[n_real:] = 0
        return np.unravel_index(flat, self.shape), n_real

    def _terrain_ids(self, idx) -> np.ndarray:
        """The terrain table row of each configuration of grid indices ``idx``."""
        if not self.terrain_axes:
            return np.zeros(self.padded, int)
        cols = [self._value(a, idx, None) for a in self.terrain_axes]
        return np.asarray([self.terrain_keys[tuple(col[j] for col in cols)] for j in range(self.padded)])

    def chunk_ground(self, i: int):
        """Chunk ``i``'s ground per stride: ``(per_stride, seeds, scales)`` per configuration
        (``padded`` long; seeds and scales are read where ``per_stride``), or ``None`` if no
        configuration of the chunk is on stochastic ground."""
        if not self.per_stride.any():
            return None
        tid = self._terrain_ids(self._chunk_index(i)[0])
        mask = self.per_stride[tid]
        if not mask.any():
            return None
        return mask, self.sto_seed[tid], self.sto_scale[tid]

    def chunk_inputs(self, i: int):
        """(Params, Terrain) NumPy batches of chunk ``i`` (padded with configuration 0)."""
        idx, n_real = self._chunk_index(i)
        base = self.spec.base
        leaves = {}
        for name in Params._fields:
            v = self._value(name, idx, getattr(base, name))
            if name in CATEGORICAL:
                v = np.asarray([CATEGORICAL[name].index(s) for s in v]) if v.dtype.kind in "US" else v
            leaves[name] = np.asarray(v)
        p = base._replace(**leaves)
        tid = self._terrain_ids(idx)
        t = T.Terrain(*(np.asarray(a)[tid] for a in self.terrains))
        return p, t, n_real





def _outcome_one(pf, pi, ground, h, config: SimConfig, records: bool, layout: edge.OutputLayout):
    """One configuration of a sweep without metrics (``SweepSpec(metrics=False)``;
    transition maps: one stride per pair): its status, ``fail_stride``, ``stance_steps``
    and last apex (``last_height`` above its foothold [m], ``last_vx`` [m/s]) and what the
    error estimate reads, packed in two rows."""
    import jax.numpy as jnp

    rec = simulate(edge.unpack_params(pf, pi), edge.unpack_ground(ground), config, h)
    m = dict(status=rec.status, fail_stride=rec.fail_stride,
             last_height=rec.apex_y[-1] - rec.apex_href[-1], last_vx=rec.apex_vx[-1],
             stance_steps=jnp.sum(rec.stance_steps).astype(jnp.int32))
    m.update(accuracy.estimate_inputs(rec))
    if records:
        m.update({k: getattr(rec, k) for k in RECORD_FIELDS})
    return layout.pack(m)


def chunk_function(config: SimConfig, tol: Tolerance, n_dev: int, metrics: bool = True, records: bool = False,
                   batched: bool = True):
    """The compiled call of a sweep's chunks, its calls spread over the local devices in
    turn (:class:`slipjax.engine.edge.Spread`: each call runs on one device): with ``metrics``
    the program of :func:`slipjax.run` (:func:`slipjax.engine.runner.program`: the records,
    the metrics and what the error estimate reads, so a sweep and ``run`` share one
    compilation), else the lighter :func:`_outcome_one` (with ``records``, the records of
    :data:`RECORD_FIELDS` too).

    Returns ``(fn, layout)``. ``fn(floats, ints, ground, h)`` takes the arrays of
    :func:`slipjax.engine.edge.pack_chunk` (one device's lanes) and the stance step of each
    configuration, and returns two arrays, the results packed as the
    :class:`slipjax.engine.edge.OutputLayout` ``layout`` says. ``batched=False`` (with
    ``metrics``): the one-sample program, a call per configuration (a small sweep,
    :func:`slipjax.engine.edge.one_sample_batch`).
    """
    if metrics:
        return program(config, batched, int(n_dev), tol)
    return _outcome_function(config, bool(records), int(n_dev))


@edge.shared
def _outcome_function(config: SimConfig, records: bool, n_dev: int):
    layout = edge.OutputLayout()
    return edge.spread(_outcome_one, (config, records, layout), n_dev, values=True), layout


def _kept(records: bool):
    """What a sweep keeps of the rows of :func:`chunk_function`'s program: the metrics and
    the error estimate's inputs, and with ``records`` the records of :data:`RECORD_FIELDS`."""
    wanted = {REC + k: k for k in RECORD_FIELDS} if records else {}

    def keep(name):
        if name.startswith(REC):
            return wanted.get(name)
        return name

    return keep


def evaluate_chunk(plan: Plan, i: int) -> dict[str, np.ndarray]:
    """Run chunk ``i``; return its metrics as NumPy arrays trimmed to the real configs.

    Each configuration runs at its own step and at twice it, and again with a smaller step
    if it misses the tolerance (:func:`slipjax.model.accuracy.run_with_estimate`). The runs of a
    round go to calls of ``lanes`` configurations, each on one device in turn
    (:class:`slipjax.engine.edge.Spread`), in the order of their expected work (``call``
    below), each half dispatched whole before its results are read: a call's stance loops
    run until its slowest lane lifts off, so lanes of similar work waste fewer trips.
    Results do not depend on the order (each lane's arithmetic is its own); they come
    back in the order asked."""
    spec = plan.spec
    p, t, n_real = plan.chunk_inputs(i)
    fn, layout = chunk_function(plan.config, spec.tol, plan.n_dev, spec.metrics, spec.records,
                                batched=not plan.one_sample)
    packed = edge.pack_chunk(p, t, plan.padded)
    cfg = spec.config
    h0 = np.broadcast_to(np.asarray(accuracy.stance_step(p, cfg), float), (plan.padded,))
    m, k = (np.broadcast_to(np.asarray(getattr(p, f), float), (plan.padded,)) for f in ("m", "k"))
    ts = np.asarray(paper_stance_time(p._replace(m=m, k=k)))  # Eq. 6, to group similar lanes

    call = edge.ordered_runs(fn, layout, packed, plan.lanes, ts, lambda rows: rows["stance_steps"],
                             _kept(spec.records))

    ground = plan.chunk_ground(i)
    if ground is not None:  # some configurations on ground per stride: those run in blocks
        per_stride = ground[0]

        def mixed(h, idx):
            out = {}
            for on in (False, True):
                sel = np.flatnonzero(per_stride[idx] == on)
                if sel.size == 0:
                    continue
                if on:
                    res = _call_blocks(plan, packed, ground, ts, h[sel], idx[sel])
                else:  # the error estimate's rows in the form of the block runs
                    res = _worst_apex_rows(call(h[sel], idx[sel]), h[sel], idx[sel])
                for k, v in res.items():
                    if k not in out:
                        out[k] = np.empty((len(idx),) + v.shape[1:], v.dtype)
                    out[k][sel] = v
            return out

        return accuracy.run_with_estimate(mixed, h0[:n_real], cfg.tol, forced=cfg.dt is not None)
    return accuracy.run_with_estimate(call, h0[:n_real], cfg.tol, forced=cfg.dt is not None)


# --- configurations on ground per stride (docs/model.md#stochastic-ground), in blocks of strides --------------------
class _WorstApex:
    """The error estimate's rows, kept at the worst apex only.

    :func:`slipjax.model.accuracy.apex_error` reads of a run at step ``h`` and its companion at
    ``2 h`` the largest difference of their apex heights (and of their speeds) over the
    run. Keeping, per pair, the two runs' values at the apex where they differ most so far
    gives the same estimate, to the bit, from two numbers per run instead of two per apex.
    """

    def __init__(self, m: int):
        self.m = m
        self.best = {k: np.full(m, -1.0) for k in ("est_height", "est_vx")}
        self.vals: dict = {}

    def add(self, rows: dict):
        """Rows ``(2 m, apexes)`` of a stretch of apexes (fine runs, then coarse)."""
        for k in ("est_height", "est_vx"):
            if k not in self.vals:  # (in the rows' own dtype, as the full rows would be)
                self.vals[k] = np.zeros((2 * self.m, 1), rows[k].dtype)
            fine, coarse = rows[k][:self.m], rows[k][self.m:]
            d = np.abs(fine - coarse)
            j = np.argmax(d, axis=1)
            r = np.arange(self.m)
            better = d[r, j] > self.best[k]
            self.best[k] = np.where(better, d[r, j], self.best[k])
            self.vals[k][:self.m, 0] = np.where(better, fine[r, j], self.vals[k][:self.m, 0])
            self.vals[k][self.m:, 0] = np.where(better, coarse[r, j], self.vals[k][self.m:, 0])

    def rows(self) -> dict:
        return {k: v.copy() for k, v in self.vals.items()}


def _worst_apex_rows(res: dict, h, idx) -> dict:
    """``res`` (results of runs ``(h, idx)`` with full error-estimate rows) with the rows
    kept at the worst apex (:class:`_WorstApex`) when the runs are the estimate's pairs."""
    if not edge.paired(h, idx):
        return res
    w = _WorstApex(len(idx) // 2)
    w.add(res)
    return {**res, **w.rows()}


def _sweep_start(pf, pi, h, tol: Tolerance):
    """A run's carry before stride 1: apex 0 above ground at 0 and its empty tally."""
    import jax.numpy as jnp

    from ..model.integrate import initial_apex

    p = edge.unpack_params(pf, pi)
    a0 = initial_apex(p, T.level(jnp.zeros_like(p.m)))
    return a0, tally_start(a0, p, tol)


def _sweep_block(pf, pi, h, ground, carry, config: SimConfig, tol: Tolerance, records: bool):
    """One block of strides of one configuration: the carry (last apex state, tally) after
    it, and the block's error-estimate rows (and records) with its apex 0."""
    p = edge.unpack_params(pf, pi)
    rec, last = simulate_carry(p, ground, config, h, carry[0])
    out = dict(est_height=rec.apex_y - rec.apex_href, est_vx=rec.apex_vx)
    if records:
        out.update({k: getattr(rec, k) for k in RECORD_FIELDS})
    return (last, tally_update(carry[1], rec, ground.first, p, tol)), out


def _sweep_finish(pf, pi, h, carry, n_strides: int, tol: Tolerance, metrics: bool, layout):
    """The results of a run from its final carry, packed as :class:`OutputLayout` says."""
    import jax.numpy as jnp

    p = edge.unpack_params(pf, pi)
    last, tally = carry
    m = tally_finish(tally, last, p, n_strides, tol) if metrics else blocks.outcome(tally, last)
    m.update(est_apexes=blocks.apexes_reached(tally), est_status=last.status.astype(jnp.int32))
    return layout.pack(m)


@edge.shared
def _block_functions(config: SimConfig, tol: Tolerance, records: bool, n_dev: int, metrics: bool):
    """The compiled calls of runs in blocks: ``(start, step_for(length), finish, layout)``."""
    layout = edge.OutputLayout()
    start = edge.spread(_sweep_start, (tol,), n_dev)
    finish = edge.spread(_sweep_finish, (config.n_strides, tol, metrics, layout), n_dev)

    def step_for(length: int):
        return edge.spread(_sweep_block, (config._replace(n_strides=int(length)), tol, records), n_dev,
                           values=True)

    return start, step_for, finish, layout


def _call_blocks(plan: Plan, packed, ground, ts, h, idx) -> dict:
    """Configurations ``idx`` of a chunk (all on stochastic ground) at steps ``h``, run in
    blocks of strides as calls of ``lanes`` lanes, each call's blocks on one device (in the order of their approximate steps
    per stance, as :func:`evaluate_chunk`); results in the order asked. The error
    estimate's rows are kept at the worst apex (:class:`_WorstApex`) when the runs are its
    pairs, else whole."""
    spec = plan.spec
    _, seeds, scales = ground
    start, step_for, finish, layout = _block_functions(plan.config, spec.tol, spec.records, plan.n_dev,
                                                       spec.metrics)
    order = np.argsort(ts[idx] / h, kind="stable")
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    lanes, hs = idx[order], h[order]
    rows, which = np.unique(lanes, return_inverse=True)
    draws = T.Draws(T.Stochastic(seeds[rows], plan.sto_dist, scales[rows]))
    paired = edge.paired(h, idx)
    worst = _WorstApex(len(idx) // 2) if paired else None
    kept: list[dict] = []

    def consume(first, out):
        out = {k: v[inv] for k, v in out.items()}  # the order asked
        if first > 1:  # apex 0 of a later block is the last apex of the block before
            out = {k: (v[:, 1:] if k.startswith("est_") or k.startswith("apex") else v) for k, v in out.items()}
        if paired:
            worst.add(out)
        if not paired or spec.records:
            kept.append(out)

    dtype = packed[0].dtype
    carries, chunks = blocks.run_in_blocks(
        step_for, start, (packed[0][lanes], packed[1][lanes], hs.astype(dtype)),
        lambda length: draws.next(length)[which], len(lanes), spec.config.n_strides, plan.lanes,
        block=spec.block, consume=consume, dtype=dtype)
    calls = [finish(*chunk, carry) for chunk, carry in zip(chunks, carries)]
    fl, it = blocks.gather(calls, len(lanes))
    res = layout.unpack(fl[inv], it[inv])
    if paired:
        res.update(worst.rows())
    else:
        for k in ("est_height", "est_vx"):
            res[k] = np.concatenate([o[k] for o in kept], axis=1)
    if spec.records:
        for k in RECORD_FIELDS:
            res[k] = np.concatenate([o[k] for o in kept], axis=1)
    return res
