"""A sweep's result: the labelled :class:`xarray.Dataset` built from its merged results
(:func:`build_dataset`), and :func:`open_result` to read one back."""

from __future__ import annotations

import json
import time

import numpy as np

import jax

from ..model import terrain as T
from ..model.records import STATUSES
from ..model.params import Params
from ..engine.runner import float_dtype
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .sweep_chunks import Plan
from .sweep_spec import RECORD_FIELDS, UNITS, SweepError, jsonable, jsonable_params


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


def make_dataset(data: dict, coords: dict):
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


def build_dataset(plan: Plan, merged: dict[str, np.ndarray], fp: str):
    """The result dataset of a sweep from its results ``merged`` (by name, ``(n, ...)``)."""
    from .. import __version__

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
    ds = make_dataset(data, coords)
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
            grid={k: jsonable(plan.values[k]) for k in spec.grid},
            zip={k: jsonable(plan.values[k]) for k in (spec.zip or {})},
            base=jsonable_params(spec.base), config=cfg, tol=spec.tol._asdict(),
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
