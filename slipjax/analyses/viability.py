"""Viability of the SLIP runner: transition maps, viability kernels and their measure.

The conventions are those of vibly (Heim & Sproewitz, "Beyond basins of attraction",
IEEE T-RO 2019), as docs/model.md#viability fixes them:

- A grid of apex **states** times a grid of **actions**. One apex-to-apex stride from every
  state-action pair is the *transition map*: where it lands (``Q_map``, the bin of the
  next state in the state grid) or that it fails (``Q_F``).
- State coordinates: ``s``, the normalised apex height ``s = m g y / (m g y + m vx^2/2)``
  on the energy level ``E = m g y0 + m vx0^2 / 2`` of the parameters' initial apex (flat
  ground at height 0: ``y = E s / (m g)``, ``vx = sqrt(2 E (1 - s) / m)``); or the apex
  height ``y0`` [m] and/or speed ``vx0`` [m/s] directly. The next state is measured the
  same way at the next apex (``s`` with the next apex's own energy, as vibly's ``xp2s``).
- Actions: any float leaf of :class:`~slipjax.model.params.Params` held for the stride
  (``theta_td`` [rad] for the passive SLIP, ``controller='fixed'``; ``k``, ``mu``... for
  HFC as a gain chosen per stride), or none at all for a closed loop. A start whose foot
  would be below the ground at the touchdown angle fails (``stubbed``, docs/model.md#events), as in
  vibly; so does every failure of docs/model.md#failure (a fall, a bounce-back, no apex...).
- ``Q_map = numpy.digitize(next state, state grid)``: bin ``b`` lies between grid points
  ``b - 1`` and ``b``, bins ``0`` and ``n`` are off the grid's ends; several state axes
  are raveled (``numpy.ravel_multi_index`` over the shape ``n_i + 1``). Failed pairs
  hold ``-1``.
- :func:`kernel`: the viable pairs ``Q_V`` by vibly's fixed-point iteration: start from the
  non-failing pairs; drop a pair whose landing bin has an enclosing grid point outside the
  kernel ``S_V = any(Q_V over actions)`` (a bin off an end has the one point beside it;
  with several axes the enclosing points are the corners of the bin's cell); repeat until
  ``S_V`` stops changing. The measure ``S_M = mean(Q_V over actions)`` and
  ``Q_M`` = the mean of ``S_M`` over the points enclosing a viable pair's landing bin
  (0 elsewhere). Vectorised: each iteration is one gather over all pairs.

The strides run through the sweep machinery (:func:`slipjax.analyses.sweep.run_sweep`: chunks
spread over the local devices, a progress bar, and with ``out`` a resumable partial
result), each at its own automatic step with the Richardson check of docs/model.md#accuracy: ``dt`` and
``err_est`` are in the dataset.

For the closed loop (no action axes) the controller's memory at the start is the one of a
first stride (``xbar = vx0``, ``dE_plus = 0``): the state grid then samples apex states of a
runner that has just started, not the full Markov state of HFC.
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import Mapping, Sequence

import numpy as np

from ..model.params import FLOAT_FIELDS, Params, SimConfig, validate, validate_field
from ..model.records import OK, STATUSES

STATE_COORDS = ("s", "y0", "vx0")
"""The state coordinates a transition map can have (see the module docstring)."""
ACTION_NAMES = tuple(f for f in FLOAT_FIELDS if f not in ("x0", "y0", "vx0"))
"""The parameters an action axis can hold: every float leaf but the initial apex."""
STATE_UNITS = {"s": "1", "y0": "m", "vx0": "m/s"}


class ViabilityError(ValueError):
    """A transition map that cannot be computed as asked (names the argument and range)."""


# ------------------------------------------------------------------ the energy level (docs/model.md#viability)


CHUNK = 32768
"""Default state-action pairs per chunk of a transition map (the unit of resuming). Each
chunk is run, read back and refined on its own: vibly's demo grid (21,397 simulated
pairs) in one chunk took 0.16 s against 0.20 s in two of 16384 and 0.22-0.25 s at 4096."""


def total_energy(p: Params):
    """``E = m g y0 + m vx0^2 / 2`` [J]: the energy level of ``s`` (apex on flat ground at 0)."""
    return p.m * p.g * np.asarray(p.y0, float) + 0.5 * p.m * np.asarray(p.vx0, float) ** 2


def apex_of_s(p: Params, s):
    """The apex ``(y [m], vx [m/s])`` of normalised height ``s`` on ``p``'s energy level."""
    e = total_energy(p)
    s = np.asarray(s, float)
    return e * s / (p.m * p.g), np.sqrt(np.maximum(2.0 * e * (1.0 - s) / p.m, 0.0))


def s_of_apex(p: Params, y, vx):
    """Normalised apex height ``m g y / (m g y + m vx^2 / 2)`` of an apex (its own energy)."""
    pe = p.m * p.g * np.asarray(y, float)
    ke = 0.5 * p.m * np.asarray(vx, float) ** 2
    return pe / np.where(pe + ke > 0, pe + ke, 1.0)


# ------------------------------------------------------------------ checks


def _grid(kind: str, name: str, values) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ViabilityError(f"{kind} {name}: values must be numbers") from None
    if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
        raise ViabilityError(f"{kind} {name}: need a non-empty 1-D grid of finite numbers")
    if kind == "state" and a.size > 1 and not np.all(np.diff(a) > 0):
        raise ViabilityError(f"state {name}: the grid must be strictly increasing (it bins the next state)")
    return a


def check_inputs(states, actions, params: Params):
    """Check a transition map's inputs before anything compiles (what
    :func:`transition_map` and ``slipjax viability`` refuse alike); returns the state and
    action grids as 1-D float arrays, ``(states, actions)``."""
    if not isinstance(states, Mapping) or not states:
        raise ViabilityError(f"states: need a dict from a state coordinate ({', '.join(STATE_COORDS)}) "
                             "to its 1-D grid")
    actions = dict(actions or {})
    bad = [k for k in states if k not in STATE_COORDS]
    if bad:
        raise ViabilityError(f"unknown state coordinate {bad[0]!r}; valid: {', '.join(STATE_COORDS)}")
    if "s" in states and len(states) > 1:
        raise ViabilityError("state s fixes both y0 and vx0 on the energy level: give s alone, or y0 "
                             "and/or vx0")
    bad = [k for k in actions if k not in ACTION_NAMES]
    if bad:
        raise ViabilityError(f"unknown action {bad[0]!r}; an action is a float parameter: "
                             f"{', '.join(ACTION_NAMES)}")
    sg = {k: _grid("state", k, v) for k, v in states.items()}
    ag = {k: _grid("action", k, v) for k, v in actions.items()}
    if "s" in sg and (np.any(sg["s"] <= 0) or np.any(sg["s"] > 1)):
        raise ViabilityError("state s is out of range: need 0 < s <= 1")
    validate(params)
    for k, v in {**sg, **ag}.items():
        if k != "s":
            try:
                validate_field(k, v)
            except ValueError as e:
                raise ViabilityError(f"{'state' if k in sg else 'action'} {k}: {e}") from None
    for f in Params._fields:
        if np.ndim(getattr(params, f)) != 0:
            raise ViabilityError(f"params.{f} must be one value (the grid sets the batch)")
    if "s" in sg and not total_energy(params) > 0:
        raise ViabilityError("state s needs a positive energy level m g y0 + m vx0^2 / 2")
    return sg, ag


# ------------------------------------------------------------------ the transition map


def z_order(shape: Sequence[int]) -> np.ndarray:
    """See :func:`_z_order` (read-only, computed once per shape)."""
    return _z_order(tuple(int(n) for n in shape))


@functools.lru_cache(maxsize=16)
def _z_order(shape: tuple) -> np.ndarray:
    """The cells of a grid of ``shape`` (raveled C-order indices) along the Z-order (Morton)
    curve: consecutive cells are neighbours in every dimension, so a compiled call's lanes
    get neighbouring state-action pairs, whose strides take similar numbers of RK4 steps (a
    call's stance loop runs until its slowest lane lifts off). 1.6x less time than C order
    on vibly's SLIP grid, where a 128-lane call in C order spans a whole row of angles."""
    idx = np.indices(tuple(shape)).reshape(len(shape), -1)
    bits = max(1, int(np.ceil(np.log2(max(shape)))))
    code = np.zeros(idx.shape[1], np.int64)
    for b in range(bits):
        for d in range(len(shape)):
            code |= ((idx[d] >> b) & 1) << (b * len(shape) + d)
    order = np.argsort(code, kind="stable")
    order.flags.writeable = False
    return order


def _cells(sg: dict, ag: dict, p: Params, order: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The parameters of every state-action pair, raveled in C order over (states, actions),
    or taken in ``order`` (indices into that raveling)."""
    axes = list(sg.values()) + list(ag.values())
    mesh = np.meshgrid(*axes, indexing="ij") if axes else []
    flat = {k: m.ravel() if order is None else m.ravel()[order] for k, m in zip(list(sg) + list(ag), mesh)}
    out = {}
    if "s" in sg:
        out["y0"], out["vx0"] = apex_of_s(p, flat["s"])
    else:
        n = flat[next(iter(sg))].size
        out["y0"] = flat.get("y0", np.full(n, float(p.y0)))
        out["vx0"] = flat.get("vx0", np.full(n, float(p.vx0)))
    out.update({k: flat[k] for k in ag})
    return out


def transition_map(states: Mapping[str, Sequence[float]],
                   actions: Mapping[str, Sequence[float]] | None = None,
                   params: Params | None = None, terrain: str | None = None,
                   config: SimConfig | None = None, *, out: str | None = None,
                   progress: bool = False, chunk: int | None = None, devices: int | None = None,
                   overwrite: bool = False, finish=None):
    """One stride from every state-action pair of a grid (docs/model.md#viability): an ``xarray.Dataset``.

    Args:
        states: state coordinate -> its strictly increasing 1-D grid: ``{"s": ...}``, or
            ``{"y0": ..., "vx0": ...}`` (either or both; the other from ``params``).
        actions: parameter name -> 1-D grid (``{"theta_td": ...}`` [rad]); ``None`` or
            ``{}`` for a closed loop.
        params: every other parameter (default: the paper preset); its ``y0``, ``vx0`` set
            the energy level of ``s``. ``Params(controller='fixed', c=0, ...)`` is the
            passive SLIP.
        terrain: a terrain kind of :data:`slipjax.model.terrain.KINDS` (default ``'flat'``);
            the conventions assume flat ground at 0.
        config: :class:`SimConfig` (its accuracy settings; one stride is run).
        out: a NetCDF path: finished chunks are saved under ``out + '.partial/'`` and a
            rerun resumes there; the map is written to ``out`` at the end (a rerun of a
            finished map reads it back; a different map there is refused unless
            ``overwrite``).
        progress: show a progress bar. ``chunk``: pairs per saved chunk (the unit of
            resuming; default :data:`CHUNK`).
        devices: local devices to spread the calls over (``None``: all).
        finish: a function of the map's Dataset (e.g. :func:`kernel`) applied before the
            map is returned and written to ``out`` (also to a finished map read back), so
            that a caller who adds to the map writes the file once.

    Returns a Dataset with dimensions the state coordinates then the action names, and
    variables ``<state>_next`` for each state coordinate (missing where failed), ``Q_map``
    (landing bin, raveled; -1 where failed), ``Q_F`` (failed), ``status`` and
    ``fail_reason``, the next apex ``y_next`` [m, above its foothold], ``vx_next`` [m/s],
    and ``dt`` [s], ``err_est`` [m, m/s] of docs/model.md#accuracy. Attributes ``state_dims`` and
    ``action_dims`` (space-separated names) tell :func:`kernel` which is which.
    Raises :class:`ViabilityError` (a ``ValueError``) naming a bad argument before
    anything compiles.
    """
    import os
    import shutil

    from . import sweep
    from ..engine.edge import import_while_compiling

    p = Params.paper() if params is None else params
    sg, ag = check_inputs(states, actions, p)
    cfg = (config or SimConfig())._replace(n_strides=1)
    order = z_order([len(v) for v in list(sg.values()) + list(ag.values())])
    cells = _cells(sg, ag, p, order)
    kind = terrain or "flat"
    # every pair goes to the simulator, those whose foot starts below the ground (a quarter
    # of vibly's grid) too: they end at their first touchdown test, in the lanes of their
    # neighbours in Z order. A separate stub test (one vmapped call of flight.touchdown)
    # saved 0-4 ms of the compiled map's 72-83 ms and cost its own trace and compile in a
    # fresh process, 0.3 s of 'slipjax viability' (docs/performance.md)
    spec = sweep.SweepSpec(grid={}, zip=cells, base=p,
                           terrain=kind, config=cfg, chunk=int(CHUNK if chunk is None else chunk), devices=devices,
                           metrics=False)
    try:
        spec.check()
        fp = spec.fingerprint()
        if out is not None:
            out = os.fspath(out)
            if os.path.exists(out) and not overwrite:
                old = sweep.open_result(out)
                if old.attrs.get("fingerprint") == fp:
                    return old if finish is None else finish(old)
                raise ViabilityError(f"{out} holds a different result; use --overwrite to replace it")
        # the dataset's and the writer's imports beside XLA's compile (edge.while_compiling)
        with import_while_compiling("xarray"), import_while_compiling("h5netcdf", out is not None):
            got = sweep.evaluate(spec, out, overwrite=overwrite, progress=progress, fp=fp,
                                 desc="transition map")
    except sweep.SweepError as e:
        raise ViabilityError(str(e)) from None
    if got is None:  # a non-lead process
        return None
    res = got[1]
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    ds = _dataset({k: v[inv] for k, v in res.items()}, sg, ag, p)
    ds.attrs["fingerprint"] = fp
    if finish is not None:
        ds = finish(ds)
    if out is not None:
        from ..engine.store import partial_dir, write_netcdf

        write_netcdf(ds, out)
        shutil.rmtree(partial_dir(out), ignore_errors=True)
    return ds


def _dataset(raw: dict, sg: dict, ag: dict, p: Params):
    """The transition map's Dataset from the raw one-stride results ``raw`` (by name,
    leading axis the pairs in C order)."""
    import xarray as xr

    from ..model.records import PARAM_UNITS

    shape = tuple(len(v) for v in sg.values()) + tuple(len(v) for v in ag.values())
    dims = list(sg) + list(ag)
    status = raw["status"].astype(np.int32)
    failed = status != OK
    y = np.where(failed, np.nan, raw["last_height"])
    vx = np.where(failed, np.nan, raw["last_vx"])
    nxt = {"s": s_of_apex(p, y, vx), "y0": y, "vx0": vx}
    bins = [np.where(failed, 0, np.digitize(np.where(failed, g[0], nxt[k]), g)) for k, g in sg.items()]
    q_map = np.ravel_multi_index(tuple(bins), tuple(len(g) + 1 for g in sg.values()))
    q_map = np.where(failed, -1, q_map).astype(np.int64)

    def var(a, attrs):
        return (dims, np.asarray(a).reshape(shape), attrs)

    data = {f"{k}_next": var(nxt[k], {"units": STATE_UNITS[k],
                                     "long_name": f"{k} at the next apex (missing where failed)"})
            for k in sg}
    data.update(
        Q_map=var(q_map, {"long_name": "landing bin: numpy.digitize of the next state into the state "
                          "grid, raveled over the bin shape (n_i + 1); -1 where failed"}),
        Q_F=var(failed, {"long_name": "the stride failed (docs/model.md#failure; a start with the foot "
                         "below ground included)"}),
        status=var(status, {"flag_values": np.arange(len(STATUSES), dtype=np.int32),
                            "flag_meanings": " ".join(STATUSES)}),
        fail_reason=var(np.asarray(STATUSES)[status].astype(str), {"long_name": "ok, or the failure reason"}),
        y_next=var(y, {"units": "m", "long_name": "next apex height above its foothold"}),
        vx_next=var(vx, {"units": "m/s", "long_name": "next apex forward speed"}),
        dt=var(raw["dt"], {"units": "s", "long_name": "stance RK4 step used"}),
        err_est=var(raw["err_est"], {"units": "m or m/s",
                                     "long_name": "estimated apex error (docs/model.md#accuracy)"}),
    )
    coords = {k: (k, v, {"units": STATE_UNITS[k]}) for k, v in sg.items()}
    coords.update({k: (k, v, {"units": PARAM_UNITS.get(k, "")}) for k, v in ag.items()})
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(title="slipjax transition map", state_dims=" ".join(sg), action_dims=" ".join(ag))
    if "s" in sg:
        ds.attrs["energy"] = float(total_energy(p))
    for k in Params._fields:
        ds.attrs[f"param_{k}"] = np.asarray(getattr(p, k)).item()
    return ds


# ------------------------------------------------------------------ the kernel (vectorised)


def enclosing(q_map: np.ndarray, state_shape: Sequence[int]) -> np.ndarray:
    """The grid points enclosing each landing bin: ``(..., 2^d)`` raveled indices into the
    state grid (``d`` state axes; repeats where a bin is off an end). ``q_map`` holds raveled
    bins over the shape ``n_i + 1``; entries < 0 (failed) give point 0 (never read)."""
    state_shape = tuple(int(n) for n in state_shape)
    q = np.where(q_map < 0, 0, q_map)
    b = np.unravel_index(q, tuple(n + 1 for n in state_shape))
    ends = [(np.clip(bi - 1, 0, n - 1), np.clip(bi, 0, n - 1)) for bi, n in zip(b, state_shape)]
    corners = [np.ravel_multi_index(tuple(e[c] for e, c in zip(ends, pick)), state_shape)
               for pick in itertools.product((0, 1), repeat=len(state_shape))]
    return np.stack(corners, axis=-1)


def viable_pairs(q_map: np.ndarray, q_f: np.ndarray, n_state_axes: int, max_iter: int = 100000):
    """``(Q_V, S_V, iterations)`` of the fixed-point iteration of docs/model.md#viability.

    ``q_map``, ``q_f``: arrays of shape ``states + actions`` (the first ``n_state_axes``
    axes are states). Each iteration keeps the pairs whose landing bin's enclosing points are
    all in the current kernel, in one gather over all pairs; ``S_V`` shrinks monotonically,
    so it stops after at most as many iterations as there are states."""
    state_shape = q_map.shape[:n_state_axes]
    act_axes = tuple(range(n_state_axes, q_map.ndim))
    enc = enclosing(q_map, state_shape)
    q_v = ~np.asarray(q_f, bool)
    s_v = q_v.any(axis=act_axes) if act_axes else q_v.copy()
    it = 0
    for it in range(1, max_iter + 1):
        q_v = q_v & s_v.ravel()[enc].all(axis=-1)
        s_new = q_v.any(axis=act_axes) if act_axes else q_v.copy()
        if np.array_equal(s_new, s_v):
            break
        s_v = s_new
    return q_v, s_v, it


def measure(q_v: np.ndarray, q_map: np.ndarray, n_state_axes: int):
    """``(S_M, Q_M)``: the fraction of actions that are viable from each state, and for each
    viable pair the mean of ``S_M`` over the grid points enclosing its landing bin (0
    elsewhere)."""
    act_axes = tuple(range(n_state_axes, q_v.ndim))
    s_m = q_v.mean(axis=act_axes) if act_axes else q_v.astype(float)
    enc = enclosing(q_map, q_v.shape[:n_state_axes])
    q_m = np.where(q_v, s_m.ravel()[enc].mean(axis=-1), 0.0)
    return s_m, q_m


def kernel(ds):
    """The transition map ``ds`` (:func:`transition_map`) with the viable pairs ``Q_V``, the
    viability kernel ``S_V``, its measure ``S_M`` and ``Q_M`` added (docs/model.md#viability; see the module
    docstring). Works on any Dataset with ``Q_map``, ``Q_F`` and the ``state_dims`` /
    ``action_dims`` attributes."""
    sdims = ds.attrs["state_dims"].split()
    adims = ds.attrs.get("action_dims", "").split()
    qm = ds.Q_map.transpose(*sdims, *adims).values
    qf = ds.Q_F.transpose(*sdims, *adims).values
    q_v, s_v, its = viable_pairs(qm, qf, len(sdims))
    s_m, q_m = measure(q_v, qm, len(sdims))
    out = ds.copy()
    out["Q_V"] = (sdims + adims, q_v, {"long_name": "viable state-action pairs"})
    out["S_V"] = (sdims, s_v, {"long_name": "viability kernel: some action keeps the runner viable"})
    out["S_M"] = (sdims, s_m, {"units": "1", "long_name": "measure: fraction of actions that are viable"})
    out["Q_M"] = (sdims + adims, q_m, {"units": "1", "long_name": "measure of the landing state "
                                       "(mean of S_M over its enclosing grid points; 0 if not viable)"})
    out.attrs["kernel_iterations"] = int(its)
    out.attrs["kernel_fraction"] = float(s_v.mean())
    return out


def kernel_bounds(ds) -> dict[str, tuple[float, float]]:
    """The smallest and largest grid value of each state coordinate in the kernel ``S_V``
    (NaN, NaN if the kernel is empty)."""
    out = {}
    sdims = ds.attrs["state_dims"].split()
    sv = ds.S_V.transpose(*sdims).values
    for i, d in enumerate(sdims):
        on = sv.any(axis=tuple(j for j in range(sv.ndim) if j != i))
        g = ds[d].values
        out[d] = (float(g[on].min()), float(g[on].max())) if on.any() else (math.nan, math.nan)
    return out
