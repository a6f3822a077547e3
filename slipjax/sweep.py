"""Parameter sweeps: chunked, vmapped, sharded over devices, resumable, labeled results.

A sweep is a Cartesian grid over named axes (any :class:`~slipjax.Params` field, the
categorical ``strategy`` / ``controller`` / ``ts_mode``, and the terrain's ``terrain``
kind, ``seed``, ``amplitude``, ``step``, ``sigma`` and ``a``), optionally times one zipped
axis ``case``
of explicit lists. Configurations are evaluated in chunks of a fixed size: one compiled
function per chunk shape (the last chunk is padded), sharded over every local device with a
1-D :class:`jax.sharding.Mesh` on the batch axis, each device running :data:`slipjax.edge.LANES`
configurations at a time (``vmap``-ped).
Only the stability metrics (:mod:`slipjax.metrics`) leave the devices.

Configurations on stochastic ground (docs/model.md#stochastic-ground, kind ``stochastic``) run in blocks of strides
that carry the apex state (:mod:`slipjax.blocks`): their metrics are accumulated block by
block on the devices (:class:`slipjax.blocks.Tally`), their ground drawn block by block on
the host, so runs of thousands of strides hold a block of records at a time.

Each finished chunk is saved at once under ``OUT.partial/``; a sweep that is stopped and
started again with the same arguments resumes there, and the final NetCDF file appears
in one step (write to a temporary name, then rename) when all chunks are in. A result or
partial result made by a different sweep is refused unless ``overwrite=True``.

With several processes (``jax.distributed.initialize`` called first; see README), each
process computes the chunks ``i`` with ``i % process_count == process_index`` on its own
devices and writes them to the shared partial directory; process 0 waits for them all and
writes the dataset.

Results are an :class:`xarray.Dataset` with one dimension per axis, saved as NetCDF-4 via
h5netcdf: self-describing labeled arrays (dims, coords, units and the full configuration as
attributes) that xarray, netCDF4, MATLAB and ParaView all read; zarr would add nothing for
results of this size, which fit in memory.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
import time
from typing import Any, Mapping, Sequence

import numpy as np

import jax

from . import terrain as T
from . import accuracy, edge
from .control import paper_stance_time
from . import store as files
from . import blocks
from .integrate import simulate, simulate_carry
from .records import PARAM_UNITS, STATUSES
from .metrics import Tolerance
from .params import (CHOICES, FLOAT_FIELDS, Params,
                     SimConfig, impulse_for, validate, validate_field)
from .runner import REC, bucket, float_dtype, program
from .scenarios import reach

CATEGORICAL = {**CHOICES, "terrain": T.KINDS}  # the named axes, names by code
RESULT_VARIABLES = ("survived", "converged", "fail_reason", "strides_to_converge", "final_err_h",
                    "final_err_v")
"""Variables every sweep result has (what ``slipjax plot`` and the stability map read)."""
TERRAIN_AXES = ("terrain",) + tuple(T.SETTINGS)
AXES = tuple(FLOAT_FIELDS) + tuple(CHOICES) + TERRAIN_AXES

UNITS = {**PARAM_UNITS, **{k: v[0] for k, v in T.SETTINGS.items()}}  # of the axes

RECORD_FIELDS = ("apex_y", "apex_vx", "apex_href", "theta_td", "dE_plus", "dE_minus", "reached")


class SweepError(ValueError):
    """A sweep that cannot run as asked (bad axis, mismatched result file...)."""


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What to sweep. All checks run in :meth:`check`, before anything compiles.

    Attributes:
        grid: axis name -> values (a Cartesian product, in this order).
        zip: optional name -> equal-length values, swept together as one axis ``case``.
        base: parameters of every configuration not on an axis.
        terrain, seed, amplitude, step: terrain of every configuration not on an axis
            (a kind of :data:`slipjax.terrain.KINDS`, ``stochastic`` included; ``step``:
            stair height or pit depth [m], ``None`` for the kind's default).
        sigma, a: the scale [m] of stochastic ground (docs/model.md#stochastic-ground): Gaussian changes of
            standard deviation ``sigma``, or uniform on ``[-a, a]`` (mutually exclusive;
            neither: sigma 0.02 m), unless on an axis.
        config: static simulation settings (``n_strides``, ``dt``, ...).
        tol: metric settings.
        chunk: configurations per chunk, the unit of progress and of resuming (run as
            compiled calls of :data:`slipjax.edge.LANES` configurations per device, the last one padded;
            the chunk layout does not depend on the devices).
        records: also keep per-stride apex records (``apex`` / ``stride`` dimensions).
        devices: local devices to split each chunk over (``None``: all of them; see
            :mod:`slipjax.devices` for one device per CPU core). The result does not
            depend on it.
        metrics: compute the stability metrics (what :func:`run_sweep`'s dataset holds);
            ``False`` keeps each configuration's status and last apex only, for callers of
            :func:`evaluate` such as transition maps (a lighter compiled call).
        block: on stochastic ground, the longest block of strides run as one scan
            (``None``: :data:`slipjax.blocks.BLOCK`).
    """

    grid: Mapping[str, Sequence[Any]]
    zip: Mapping[str, Sequence[Any]] | None = None
    base: Params = Params()
    terrain: str = "flat"
    seed: int = 0
    amplitude: float = 0.02
    step: float | None = None
    sigma: float | None = None
    a: float | None = None
    config: SimConfig = SimConfig()
    tol: Tolerance = Tolerance()
    chunk: int = 1024
    records: bool = False
    devices: int | None = None
    metrics: bool = True
    block: int | None = None

    # -- structure ---------------------------------------------------------------------
    def dims(self) -> list[tuple[str, int]]:
        """The result's dimensions ``[(name, length), ...]``: the grid axes in order, then
        ``case`` (the zipped axes) if any."""
        d = [(k, len(v)) for k, v in self.grid.items()]
        if self.zip:
            d.append(("case", len(next(iter(self.zip.values())))))
        return d

    def size(self) -> int:
        """The number of configurations (the product of the dimension lengths)."""
        return int(np.prod([n for _, n in self.dims()], dtype=np.int64))

    def axis_values(self) -> dict[str, np.ndarray]:
        """Every axis (grid and zipped) as a NumPy array of its values, by name (SI units)."""
        out = {k: _as_axis(k, v) for k, v in self.grid.items()}
        for k, v in (self.zip or {}).items():
            out[k] = _as_axis(k, v)
        return out

    def check(self) -> "SweepSpec":
        """Raise :class:`SweepError` naming the axis and the problem."""
        names = list(self.grid) + list(self.zip or {})
        if not self.grid and not self.zip:
            raise SweepError("the sweep has no axes: give at least one grid axis")
        seen = set()
        for name in names:
            if name not in AXES:
                raise SweepError(f"unknown axis {name!r}; valid names: {', '.join(AXES)}")
            if name in seen:
                raise SweepError(f"axis {name!r} is given twice")
            seen.add(name)
        for name, values in self.grid.items():
            if len(values) == 0:
                raise SweepError(f"axis {name!r} is empty")
        if self.zip:
            lengths = {k: len(v) for k, v in self.zip.items()}
            if len(set(lengths.values())) != 1 or 0 in lengths.values():
                raise SweepError(f"zipped axes need one common, non-zero length; got {lengths}")
        vals = self.axis_values()
        for name, v in vals.items():
            if name in FLOAT_FIELDS or name in ("strategy", "controller", "ts_mode"):
                if name in CATEGORICAL:
                    v = np.asarray([CATEGORICAL[name].index(x) for x in v], np.int32)
                try:
                    validate_field(name, v)
                except ValueError as e:
                    raise SweepError(f"axis {name}: {e}") from None
            elif name == "seed" and np.any(v < 0):
                raise SweepError("axis seed: seeds must be >= 0")
            elif name == "amplitude" and np.any(v < 0):
                raise SweepError("axis amplitude: amplitudes must be >= 0 m")
            elif name in T.SCALE_SETTINGS:
                try:
                    for x in v:
                        T.check_scale(name, x)
                except ValueError as e:
                    raise SweepError(f"axis {name}: {e}") from None
        for name in T.SCALE_SETTINGS:
            if getattr(self, name) is not None:
                try:
                    T.check_scale(name, getattr(self, name))
                except ValueError as e:
                    raise SweepError(str(e)) from None
        scales = [s for s in T.SCALE_SETTINGS if s in vals or getattr(self, s) is not None]
        if len(scales) > 1:
            raise SweepError("sigma and a are mutually exclusive: sigma [m] for Gaussian ground, a [m] "
                             "for uniform ground on [-a, a]; give one of them")
        if self.block is not None and not (isinstance(self.block, (int, np.integer)) and self.block >= 1):
            raise SweepError(f"block={self.block!r} is out of range: need None or an integer >= 1")
        try:
            validate(self.base)
            self.config.check()
        except ValueError as e:
            raise SweepError(str(e)) from None
        if self.terrain not in T.KINDS:
            raise SweepError(f"terrain must be one of {', '.join(T.KINDS)}; got {self.terrain!r}")
        if not (1 <= int(self.chunk) <= 1 << 20):
            raise SweepError(f"chunk={self.chunk} is out of range: need 1 <= chunk <= 1048576")
        if self.devices is not None and not (isinstance(self.devices, (int, np.integer)) and self.devices >= 1):
            raise SweepError(f"devices={self.devices!r} is out of range: need None or an integer >= 1")
        if self.size() > 1 << 31:
            raise SweepError(f"the grid has {self.size()} configurations, more than 2^31")
        return self

    def fingerprint(self) -> str:
        """A hash of everything that determines the result (and the chunk layout)."""
        from . import __version__

        return files.digest(dict(
            grid={k: _jsonable(v) for k, v in self.axis_values().items() if k in self.grid},
            order=list(self.grid), zip={k: _zip_key(_as_axis(k, v)) for k, v in (self.zip or {}).items()},
            base=_jsonable_params(self.base), terrain=self.terrain, seed=int(self.seed),
            amplitude=float(self.amplitude), step=None if self.step is None else float(self.step),
            config=self.config._asdict(), tol=self.tol._asdict(), chunk=int(self.chunk),
            records=bool(self.records), version=__version__, x64=float_dtype().__name__,
            **({} if self.metrics else {"metrics": False}),
            **{k: float(getattr(self, k)) for k in T.SCALE_SETTINGS if getattr(self, k) is not None},
            **({} if self.block is None else {"block": int(self.block)}),
        ))


def _as_axis(name: str, values) -> np.ndarray:
    if name in CATEGORICAL:
        vals = [str(v) if not isinstance(v, (int, np.integer)) else CATEGORICAL[name][int(v)] for v in values]
        bad = [v for v in vals if v not in CATEGORICAL[name]]
        if bad:
            raise SweepError(f"axis {name}: {bad[0]!r} is not one of {', '.join(CATEGORICAL[name])}")
        return np.asarray(vals)
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise SweepError(f"axis {name}: values must be numbers; got {list(values)[:3]}") from None
    if arr.ndim != 1 or not np.all(np.isfinite(arr)):
        raise SweepError(f"axis {name}: values must be a 1-D list of finite numbers")
    if name == "seed":
        if np.any(arr != np.round(arr)):
            raise SweepError("axis seed: seeds must be integers")
        return arr.astype(np.int64)
    return arr


def _jsonable(v):
    a = np.asarray(v)
    return a.tolist()


def _zip_key(v):
    """A zipped axis in the fingerprint: its values, or for a long one (more than 256; a
    transition map zips tens of thousands) the SHA-256 of their bytes, which costs 1/50 of
    their JSON."""
    a = np.asarray(v)
    return _jsonable(a) if a.size <= 256 else {"sha256": files.array_digest(a), "dtype": a.dtype.str}


def _jsonable_params(p: Params) -> dict:
    return {k: np.asarray(getattr(p, k)).tolist() for k in Params._fields}


# --- building the configurations of a chunk ----------------------------------------------
class _Plan:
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
        self.lanes = edge.lanes_for(max(2, self.chunk), self.n_dev, spec.config.n_strides)
        self.batch = self.lanes * self.n_dev
        self.padded = -(-self.chunk // self.batch) * self.batch
        self.n_chunks = -(-self.n // self.chunk)
        # the compiled calls' config: without the RIC impulse segment if no configuration
        # uses RIC (not part of the fingerprint: the results are the same)
        strategies = np.asarray([CHOICES["strategy"].index(v) for v in self.values["strategy"]]
                                if "strategy" in self.values else np.ravel(spec.base.strategy))
        self.config = impulse_for(spec.base._replace(strategy=strategies), spec.config)
        self._terrain_table()

    def dim_of(self, name: str) -> int:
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


def chunk_function(config: SimConfig, tol: Tolerance, n_dev: int, metrics: bool = True, records: bool = False):
    """The compiled call of a sweep's chunks, its calls spread over the local devices in
    turn (:class:`slipjax.edge.Spread`: each call runs on one device): with ``metrics``
    the program of :func:`slipjax.run` (:func:`slipjax.runner.program`: the records,
    the metrics and what the error estimate reads, so a sweep and ``run`` share one
    compilation), else the lighter :func:`_outcome_one` (with ``records``, the records of
    :data:`RECORD_FIELDS` too).

    Returns ``(fn, layout)``. ``fn(floats, ints, ground, h)`` takes the arrays of
    :func:`slipjax.edge.pack_chunk` (one device's lanes) and the stance step of each
    configuration, and returns two arrays, the results packed as the
    :class:`slipjax.edge.OutputLayout` ``layout`` says.
    """
    if metrics:
        return program(config, True, int(n_dev), tol)
    return _outcome_function(config, bool(records), int(n_dev))


@functools.lru_cache(maxsize=None)
def _outcome_function(config: SimConfig, records: bool, n_dev: int):
    layout = edge.OutputLayout()
    return edge.spread(_outcome_one, (config, records, layout), n_dev), layout


def _kept(records: bool):
    """What a sweep keeps of the rows of :func:`chunk_function`'s program: the metrics and
    the error estimate's inputs, and with ``records`` the records of :data:`RECORD_FIELDS`."""
    wanted = {REC + k: k for k in RECORD_FIELDS} if records else {}

    def keep(name):
        if name.startswith(REC):
            return wanted.get(name)
        return name

    return keep


def evaluate_chunk(plan: _Plan, i: int) -> dict[str, np.ndarray]:
    """Run chunk ``i``; return its metrics as NumPy arrays trimmed to the real configs.

    Each configuration runs at its own step and at twice it, and again with a smaller step
    if it misses the tolerance (:func:`slipjax.accuracy.run_with_estimate`). The runs of a
    round go to calls of ``lanes`` configurations, each on one device in turn
    (:class:`slipjax.edge.Spread`), in the order of their expected work (``call``
    below), each half dispatched whole before its results are read: a call's stance loops
    run until its slowest lane lifts off, so lanes of similar work waste fewer trips.
    Results do not depend on the order (each lane's arithmetic is its own); they come
    back in the order asked."""
    spec = plan.spec
    p, t, n_real = plan.chunk_inputs(i)
    fn, layout = chunk_function(plan.config, spec.tol, plan.n_dev, spec.metrics, spec.records)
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

    :func:`slipjax.accuracy.apex_error` reads of a run at step ``h`` and its companion at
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

    from .integrate import initial_apex

    p = edge.unpack_params(pf, pi)
    a0 = initial_apex(p, T.level(jnp.zeros_like(p.m)))
    return a0, blocks.tally_start(a0, p, tol)


def _sweep_block(pf, pi, h, ground, carry, config: SimConfig, tol: Tolerance, records: bool):
    """One block of strides of one configuration: the carry (last apex state, tally) after
    it, and the block's error-estimate rows (and records) with its apex 0."""
    p = edge.unpack_params(pf, pi)
    rec, last = simulate_carry(p, ground, config, h, carry[0])
    out = dict(est_height=rec.apex_y - rec.apex_href, est_vx=rec.apex_vx)
    if records:
        out.update({k: getattr(rec, k) for k in RECORD_FIELDS})
    return (last, blocks.tally_update(carry[1], rec, ground.first, p, tol)), out


def _sweep_finish(pf, pi, h, carry, n_strides: int, tol: Tolerance, metrics: bool, layout):
    """The results of a run from its final carry, packed as :class:`OutputLayout` says."""
    import jax.numpy as jnp

    p = edge.unpack_params(pf, pi)
    last, tally = carry
    m = blocks.finish(tally, last, p, n_strides, tol) if metrics else blocks.outcome(tally, last)
    m.update(est_apexes=blocks.apexes_reached(tally), est_status=last.status.astype(jnp.int32))
    return layout.pack(m)


@functools.lru_cache(maxsize=None)
def _block_functions(config: SimConfig, tol: Tolerance, records: bool, n_dev: int, metrics: bool):
    """The compiled calls of runs in blocks: ``(start, step_for(length), finish, layout)``."""
    layout = edge.OutputLayout()
    start = edge.spread(_sweep_start, (tol,), n_dev)
    finish = edge.spread(_sweep_finish, (config.n_strides, tol, metrics, layout), n_dev)

    def step_for(length: int):
        return edge.spread(_sweep_block, (config._replace(n_strides=int(length)), tol, records), n_dev)

    return start, step_for, finish, layout


def _call_blocks(plan: _Plan, packed, ground, ts, h, idx) -> dict:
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


# --- files ----------------------------------------------------------------------------------
def _partial_dir(out: str) -> str:
    return out + ".partial"


def _chunk_path(out: str, i: int) -> str:
    return os.path.join(_partial_dir(out), f"chunk_{i:06d}.npz")


def _read_fingerprint(out: str) -> str | None:
    import xarray as xr

    try:
        with xr.open_dataset(out, engine="h5netcdf") as ds:
            return str(ds.attrs.get("fingerprint", ""))
    except Exception as e:  # noqa: BLE001 - any unreadable file is refused the same way
        raise SweepError(f"{out} exists but is not a readable slipjax result ({type(e).__name__}); "
                         "use --overwrite to replace it") from None


def _prepare_files(spec: SweepSpec, out: str, overwrite: bool, fp: str, n_chunks: int, lead: bool):
    part = _partial_dir(out)
    if overwrite and lead:
        if os.path.exists(out):
            os.remove(out)
        shutil.rmtree(part, ignore_errors=True)
    manifest = os.path.join(part, "manifest.json")
    if not lead:
        # the lead makes the folder and then writes the manifest: wait for the manifest
        # of this sweep (a folder seen before its manifest is no mismatch)
        try:
            _wait_for(lambda: os.path.exists(manifest) and files.manifest_fingerprint(part) == fp,
                      MANIFEST_WAIT)
        except SweepError:
            raise SweepError(f"{part}/ holds no manifest of this sweep after {MANIFEST_WAIT:g} s: "
                             "the lead process (process 0) failed, or the folder holds a "
                             "different sweep") from None
        return
    if os.path.isdir(part):
        if files.manifest_fingerprint(part) != fp:
            raise SweepError(f"{part}/ holds a partial result of a different sweep; "
                             "use --overwrite to discard it")
    else:
        os.makedirs(part, exist_ok=True)
        files.write_json(manifest, {"fingerprint": fp, "n_chunks": n_chunks, "chunk": spec.chunk})


# --- the dataset ------------------------------------------------------------------------
_DIRECT_OK: bool | None = None  # whether _direct_dataset builds what xarray's constructor does


def _direct_dataset(data: dict, coords: dict):
    """``xarray.Dataset(data, coords=coords)`` without its alignment and merge machinery,
    for data that is aligned by construction (a sweep's results): 0.13 ms instead of 0.68 ms
    for a small sweep's 25 variables. Uses xarray's private ``Dataset._construct_direct``."""
    import xarray as xr
    from xarray.core.indexes import PandasIndex

    variables = {k: xr.Variable(d, a, dict(at)) for k, (d, a, at) in data.items()}
    indexes, sizes = {}, {}
    for k, v in variables.items():
        sizes.update(zip(v.dims, v.shape))
    for name, (dim, values, attrs) in coords.items():
        if name == dim:  # an axis of the grid: an indexed coordinate
            index = PandasIndex(np.asarray(values), dim)
            var = index.create_variables()[name]
            var.attrs.update(attrs)
            indexes[name] = index
        else:  # a zipped axis, along "case"
            var = xr.Variable(dim, np.asarray(values), dict(attrs))
        variables[name] = var
        sizes[dim] = len(values)
    return xr.Dataset._construct_direct(variables, set(coords), sizes, indexes=indexes)


def _make_dataset(data: dict, coords: dict):
    """``xarray.Dataset(data, coords=coords)``, built directly (:func:`_direct_dataset`) once
    the first build in this process has shown that it gives an identical dataset."""
    global _DIRECT_OK
    import xarray as xr

    if _DIRECT_OK is None:
        ref = xr.Dataset(data, coords=coords)
        try:
            _DIRECT_OK = bool(_direct_dataset(data, coords).identical(ref))
        except Exception:  # noqa: BLE001 - another xarray: keep its public constructor
            _DIRECT_OK = False
        return ref
    return _direct_dataset(data, coords) if _DIRECT_OK else xr.Dataset(data, coords=coords)


def _dataset(plan: _Plan, merged: dict[str, np.ndarray], fp: str):
    """The result dataset of a sweep from its results ``merged`` (by name, ``(n, ...)``)."""
    from . import __version__

    spec = plan.spec
    dims = [d for d, _ in plan.dims]
    shape = plan.shape
    coords = {}
    for name in spec.grid:
        coords[name] = (name, plan.values[name], {"units": UNITS.get(name, "")} if name in UNITS else {})
    for name in spec.zip or {}:
        coords[name] = ("case", plan.values[name], {"units": UNITS.get(name, "")} if name in UNITS else {})
    data = {}
    surv = merged["survived"].reshape(shape)

    def put(name, arr, extra_dims=(), attrs=None, mask=False):
        a = arr.reshape(shape + arr.shape[1:])
        if mask:
            a = np.where(surv.reshape(shape + (1,) * (a.ndim - len(shape))), a, np.nan)
        data[name] = (dims + list(extra_dims), a, attrs or {})

    put("survived", merged["survived"], attrs={"long_name": "run survived all strides"})
    put("converged", merged["converged"], attrs={
        "long_name": f"last {spec.tol.last} apexes within {spec.tol.tol:g} in height and speed"})
    put("fail_reason", np.asarray(STATUSES)[merged["status"]].astype(str), attrs={
        "long_name": "ok, or the failure reason of docs/model.md#failure"})
    put("status", merged["status"], attrs={"flag_values": np.arange(len(STATUSES), dtype=np.int32),
                                           "flag_meanings": " ".join(STATUSES)})
    put("fail_stride", merged["fail_stride"], attrs={"long_name": "stride that failed (1-based), 0 if none"})
    put("strides_to_converge", merged["strides_to_converge"], attrs={
        "long_name": "first stride from which every apex stays within tolerance; -1 if none"})
    for k, ln in (("final_err_h", "apex-height error of the last apex"),
                  ("final_err_v", "speed error of the last apex")):
        put(k, merged[k], attrs={"units": "1", "long_name": ln + " (signed fraction; missing if failed)"},
            mask=True)
    put("n_apex", merged["n_apex"], attrs={"long_name": "apexes reached after apex 0"})
    put("period", merged["period"], attrs={"long_name": "settled gait period: 1, 2, or 0 (neither)"})
    put("comp_energy_per_stride", merged["comp_energy_per_stride"], attrs={"units": "J"})
    put("peak_force", merged["peak_force"], attrs={"units": "N", "long_name": "peak axial leg force"})
    put("peak_friction", merged["peak_friction"], attrs={"units": "1", "long_name": "peak |Fx/Fy|"})
    put("stance_steps", merged["stance_steps"], attrs={"long_name": "RK4 iterations used"})
    put("dt", merged["dt"], attrs={"units": "s", "long_name": "stance RK4 step the configuration used"})
    put("err_est", merged["err_est"], attrs={
        "units": "m or m/s", "long_name": "estimated largest apex error over the run (the larger of "
        "the height error in m and the speed error in m/s; docs/model.md#accuracy)"})
    put("n_changes", merged["n_changes"], attrs={"long_name": "terrain changes met"})
    put("change_stride", merged["change_stride"], ("change",), {"long_name": "stride of a terrain change; -1 none"})
    put("change_max_err", merged["change_max_err"], ("change",),
        {"units": "1", "long_name": "largest |error| from that change to the next"})
    put("change_recovery", merged["change_recovery"], ("change",),
        {"long_name": "strides from the change until all apexes stay within tolerance; -1 never"})
    if spec.records:
        for k in RECORD_FIELDS:
            extra = ("apex",) if k.startswith("apex") else ("stride",)
            # a record named like an axis (theta_td swept for the fixed controller) is
            # stored as stride_<name>: a variable cannot share a coordinate's name
            put(f"stride_{k}" if k in coords else k, merged[k], extra)
    ds = _make_dataset(data, coords)
    cfg = dict(spec.config._asdict())
    ds.attrs.update(
        title="slipjax sweep", slipjax_version=__version__, jax_version=jax.__version__,
        fingerprint=fp, dt=float(spec.config.dt) if spec.config.dt is not None else "auto",
        accuracy_tol=float(spec.config.tol), n_strides=int(spec.config.n_strides),
        terrain=spec.terrain, seed=int(spec.seed), amplitude=float(spec.amplitude),
        **{k: float(getattr(spec, k)) for k in T.SCALE_SETTINGS if getattr(spec, k) is not None},
        tol=float(spec.tol.tol), tol_last=int(spec.tol.last),
        axes=" ".join(dims),
        config_json=json.dumps(dict(
            grid={k: _jsonable(plan.values[k]) for k in spec.grid},
            zip={k: _jsonable(plan.values[k]) for k in (spec.zip or {})},
            base=_jsonable_params(spec.base), config=cfg, tol=spec.tol._asdict(),
            terrain=spec.terrain, seed=spec.seed, amplitude=spec.amplitude, step=spec.step,
            **{k: getattr(spec, k) for k in ("sigma", "a", "block") if getattr(spec, k) is not None},
            chunk=spec.chunk, dtype=float_dtype().__name__)),
        created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    )
    for k in Params._fields:
        v = np.asarray(getattr(spec.base, k))
        ds.attrs[f"param_{k}"] = v.item() if v.ndim == 0 else v
    return ds


def open_result(path: str):
    """Open a sweep result file as an :class:`xarray.Dataset` (loaded into memory)."""
    import xarray as xr

    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return ds.load()
    except FileNotFoundError:
        raise SweepError(f"{path}: no such file") from None
    except Exception as e:  # noqa: BLE001
        raise SweepError(f"{path} is not a readable slipjax result ({type(e).__name__}: {e})") from None


# --- the driver ------------------------------------------------------------------------
def run_sweep(spec: SweepSpec, out: str | None = None, *, overwrite: bool = False,
              progress: bool = True, max_chunks: int | None = None):
    """Evaluate a sweep; return its :class:`xarray.Dataset` (``None`` on non-lead processes).

    ``out``: NetCDF path; finished chunks go to ``out + '.partial/'`` as they complete
    and a rerun resumes there; without ``out`` nothing is written (and nothing resumes).
    ``max_chunks``: stop after computing this many new chunks (for tests of resuming),
    returning ``None``.
    """
    spec.check()
    if not spec.metrics:
        raise SweepError("run_sweep builds a dataset of the stability metrics: it needs metrics=True "
                         "(sweep.evaluate returns the raw results of metrics=False)")
    fp = spec.fingerprint()
    if out is not None:
        out = os.fspath(out)
        _check_out(out)
        if os.path.exists(out) and not overwrite:
            if _read_fingerprint(out) == fp:
                return open_result(out) if jax.process_index() == 0 else None
            raise SweepError(f"{out} holds the result of a different sweep; use --overwrite to replace it")
    got = evaluate(spec, out, overwrite=overwrite, progress=progress, max_chunks=max_chunks, fp=fp)
    if got is None:
        return None
    plan, merged = got
    ds = _dataset(plan, merged, fp)
    if out is not None:
        files.write_netcdf(ds, out)
        shutil.rmtree(_partial_dir(out), ignore_errors=True)
    return ds


def _check_out(out: str):
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK):
        raise SweepError(f"cannot write {out}: {parent} is not a writable directory")


def evaluate(spec: SweepSpec, out: str | None = None, *, overwrite: bool = False,
             progress: bool = True, max_chunks: int | None = None, fp: str | None = None,
             desc: str = "sweep"):
    """The chunks of a sweep, computed or (with ``out``) resumed from ``out + '.partial/'``:
    ``(plan, merged)``, every result by name with leading axis the configurations (C order
    over the dimensions), or ``None`` on non-lead processes and when stopped by
    ``max_chunks``. What :func:`run_sweep` does before it builds the dataset; callers that
    build their own result from the raw arrays (:mod:`slipjax.viability`) call it directly
    and remove the partial directory once their result is written."""
    spec.check()
    plan = _Plan(spec)
    fp = spec.fingerprint() if fp is None else fp
    pid, nproc = jax.process_index(), jax.process_count()
    lead = pid == 0
    if out is not None:
        out = os.fspath(out)
        _check_out(out)
        _prepare_files(spec, out, overwrite, fp, plan.n_chunks, lead)
    mine = [i for i in range(plan.n_chunks) if i % nproc == pid]
    merged: dict[str, np.ndarray] = {}  # every result, (n, ...) by name, filled chunk by chunk
    have = set()

    def put(i, res):
        if not merged:
            merged.update({k: np.empty((plan.n,) + v.shape[1:], v.dtype) for k, v in res.items()})
        for k, v in res.items():
            merged[k][i * plan.chunk:i * plan.chunk + len(v)] = v
        have.add(i)

    def load(i):
        """Chunk ``i`` from its file; a damaged file is computed again (with a warning)."""
        res = files.load_npz(_chunk_path(out, i))
        put(i, evaluate_chunk(plan, i) if res is None else res)

    todo = []
    for i in mine:
        path = None if out is None else _chunk_path(out, i)
        if path is not None and os.path.exists(path):
            if lead or nproc == 1:
                res = files.load_npz(path)
                if res is None:
                    todo.append(i)
                else:
                    put(i, res)
        else:
            todo.append(i)
    bar = _progress(progress and lead, plan.n, sum(min(plan.chunk, plan.n - i * plan.chunk) for i in have),
                    desc)
    try:
        for n_new, i in enumerate(todo):
            if max_chunks is not None and n_new >= max_chunks:
                return None
            res = evaluate_chunk(plan, i)
            if out is not None:
                files.save_npz(_chunk_path(out, i), res)
            put(i, res)
            bar.update(len(res["status"]))
    except KeyboardInterrupt:
        bar.close()
        if out is not None:
            saved = len(os.listdir(_partial_dir(out))) - 1
            raise KeyboardInterrupt(f"interrupted: {saved} of {plan.n_chunks} chunks are saved in "
                                    f"{_partial_dir(out)}/; run the same sweep again to resume") from None
        raise
    bar.close()
    if not lead:
        return None
    if nproc > 1 and out is not None:  # gather the other processes' chunks
        for i in range(plan.n_chunks):
            if i not in have:
                path = _chunk_path(out, i)
                _wait_for(lambda: os.path.exists(path), 24 * 3600)
                load(i)
    return plan, merged


MANIFEST_WAIT = 600.0  # [s] how long a non-lead process waits for the lead's manifest


def _wait_for(cond, timeout: float):
    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout:
            raise SweepError("timed out waiting for the other processes' chunks")
        time.sleep(0.2)


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def _progress(show: bool, total: int, initial: int, desc: str = "sweep"):
    if not show:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="cfg", desc=desc, smoothing=0.1,
                dynamic_ncols=True)


def linspace_axis(text: str) -> np.ndarray:
    """Parse ``START:STOP:NUM`` (an inclusive linspace), ``A:B`` (a half-open integer
    range) or ``a,b,c`` (a list; strings allowed for categorical axes)."""
    parts = text.split(":")
    try:
        if len(parts) == 3:
            a, b, n = float(parts[0]), float(parts[1]), int(parts[2])
            if n < 1:
                raise ValueError
            return np.linspace(a, b, n)
        if len(parts) == 2:
            a, b = int(parts[0]), int(parts[1])
            if b <= a:
                raise ValueError
            return np.arange(a, b)
    except ValueError:
        raise SweepError(f"malformed range {text!r}: need START:STOP:NUM (NUM >= 1) or A:B (integers, B > A)") from None
    if len(parts) != 1 or not text:
        raise SweepError(f"malformed axis values {text!r}")
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items:
        raise SweepError(f"malformed axis values {text!r}")
    try:
        return np.asarray([float(s) for s in items])
    except ValueError:
        return np.asarray(items)
