"""The writers of a run's results: its summary table, its JSON and its CSV records.

Pure NumPy on :class:`slipjax.Records` (as returned by :func:`slipjax.run`) and
:class:`slipjax.Params`; nothing here traces or compiles. The metrics are
:mod:`slipjax.results.metrics`' (the sweep's own), the validity masks and units
:mod:`slipjax.model.records`': entries of a run past its failure are *missing*, never zero; the
JSON writer writes ``null`` there and the CSV writer an empty cell. Errors are signed
fractions in data (``units`` says so) and printed in %.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from typing import Any, TextIO

import numpy as np

from .metrics import Tolerance, apex_errors, summary
from ..model.params import CONTROLLERS, FLOAT_FIELDS, STRATEGIES, TS_MODES, Params
from ..model.records import (APEX_FIELDS, RUN_FIELDS, UNITS, apex_valid, last_apex, status_name,
                      stride_alive, stride_valid)

TOL = Tolerance().tol  # convergence tolerance on |e_h| and |e_v| (docs/model.md#metrics)
K_LAST = Tolerance().last  # number of final apexes that must be within TOL for ``converged``
SKIP_FIELDS = RUN_FIELDS + ("stance_xy",)  # written separately (or not at all)


def metrics(rec, params: Params, k: int = K_LAST, tol: float = TOL) -> dict[str, np.ndarray]:
    """The metrics (docs/model.md#metrics) of a run (or a batch): :func:`slipjax.results.metrics.summary`."""
    return summary(rec, params, Tolerance(tol=tol, last=k))


# ------------------------------------------------------------------------ serialisation


def _json_value(v: Any) -> Any:
    """Plain JSON scalar: numpy scalars unwrapped, non-finite floats to None."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if math.isfinite(v) else None
    return v


def _masked_list(values: np.ndarray, valid: np.ndarray) -> list:
    """``values`` (first axis masked by ``valid``) as nested lists with None where missing."""
    out = []
    for v, ok in zip(values, valid):
        if not ok:
            out.append(None)
        elif np.ndim(v):
            out.append([_json_value(u) for u in np.asarray(v).tolist()])
        else:
            out.append(_json_value(v.item() if hasattr(v, "item") else v))
    return out


def params_dict(params: Params) -> dict[str, Any]:
    """Parameters of one run as plain values, categorical codes as their names."""
    d = {name: float(getattr(params, name)) for name in FLOAT_FIELDS}
    d["strategy"] = STRATEGIES[int(params.strategy)]
    d["controller"] = CONTROLLERS[int(params.controller)]
    d["ts_mode"] = TS_MODES[int(params.ts_mode)]
    return d


def _ric(params: Params) -> bool:
    """Whether the run applied the RIC impulse (so that ``ric_end_t`` is defined)."""
    return (STRATEGIES[int(params.strategy)] == "ric"
            and CONTROLLERS[int(params.controller)] == "hfc")


def _single(rec) -> None:
    if np.ndim(rec.status) != 0:
        raise ValueError("this writer takes the records of one run, not a batch")


def _apex_columns(rec, params: Params) -> dict[str, list]:
    """The apex arrays (``apex_*``, ``err_h``, ``err_v``), ``None`` where missing."""
    valid_apex = apex_valid(rec)
    e_h, e_v = (np.asarray(e) for e in apex_errors(rec, params)[:2])
    cols = {name: _masked_list(np.asarray(getattr(rec, name)), valid_apex) for name in APEX_FIELDS}
    cols["err_h"] = _masked_list(e_h, valid_apex)
    cols["err_v"] = _masked_list(e_v, valid_apex)
    return cols


def _stride_fields(rec, params: Params):
    """``(name, values, valid)`` for each per-stride record field that is reported."""
    for name in rec._fields:
        if name in APEX_FIELDS or name in SKIP_FIELDS:
            continue
        valid = stride_valid(rec, name)
        if name == "ric_end_t" and not _ric(params):
            valid = np.zeros_like(valid)
        yield name, np.asarray(getattr(rec, name)), valid


def records_dict(rec, params: Params, *, scenario: str = "custom", dt: float | None = None,
                 extra: dict[str, Any] | None = None, k: int = K_LAST, tol: float = TOL,
                 stance_xy: bool = False) -> dict[str, Any]:
    """The records of one run, its metrics and its settings as a JSON-ready dict.

    Keys: ``scenario``, ``strategy``, ``controller``, ``ts_mode``, ``dt`` (the step the run
    used, unless ``dt`` is given), ``err_est``, ``n_strides``,
    ``status`` (``'ok'`` or the failure reason), ``fail_stride``, ``survived``, the metrics
    (``converged``, ``strides_to_converge``, ``final_err_h``, ``final_err_v``, ``tol``,
    ``k_last``), ``params``, the apex arrays (``apex_*``, ``err_h``, ``err_v``; index 0 the
    initial apex, index n the apex after stride n) and every per-stride record field
    (index n - 1 for stride n), ``None`` where missing; ``units`` documents them all.
    ``extra`` entries are merged at the top level. ``stance_xy=True`` adds the saved stance
    COM positions (a list of ``[x, y]`` per stride).
    """
    _single(rec)
    m = metrics(rec, params, k, tol)
    n_strides = int(np.shape(rec.reached)[-1])
    out: dict[str, Any] = {
        "scenario": scenario,
        "strategy": STRATEGIES[int(params.strategy)],
        "controller": CONTROLLERS[int(params.controller)],
        "ts_mode": TS_MODES[int(params.ts_mode)],
        "dt": float(rec.dt) if dt is None and getattr(rec, "dt", None) is not None else
              (None if dt is None else float(dt)),
        "err_est": None if getattr(rec, "err_est", None) is None else float(rec.err_est),
        "n_strides": n_strides,
        "status": status_name(rec.status),
        "fail_stride": int(rec.fail_stride),
        "survived": bool(m["survived"]),
        "converged": bool(m["converged"]),
        "strides_to_converge": int(m["strides_to_converge"]),
        "final_err_h": _json_value(m["final_err_h"]) if m["final_valid"] else None,
        "final_err_v": _json_value(m["final_err_v"]) if m["final_valid"] else None,
        "tol": float(tol),
        "k_last": int(k),
        "params": params_dict(params),
    }
    if extra:
        out.update(extra)
    out.update(_apex_columns(rec, params))
    for name, values, valid in _stride_fields(rec, params):
        out[name] = _masked_list(values, valid)
    if stance_xy and hasattr(rec, "stance_xy"):
        xy, n = np.asarray(rec.stance_xy), np.asarray(rec.stance_n)
        valid = stride_valid(rec, "stance_n")
        out["stance_xy"] = [
            [[float(a), float(b)] for a, b in xy[i, : min(int(n[i]), xy.shape[1])]]
            if valid[i] else None
            for i in range(n_strides)]
    units = {key: UNITS[key] for key in out if key in UNITS}
    units["params"] = {
        "m": "kg", "k": "N/m", "c": "N s/m", "r0": "m", "g": "m/s^2", "mu": "s", "y_des": "m",
        "xd_des": "m/s", "x0": "m", "y0": "m (above the terrain under x0)", "vx0": "m/s",
        "theta_td": "rad", "dt_imp": "s"}
    out["units"] = units
    return out


def write_json(path: str | TextIO, data: dict[str, Any]) -> None:
    """Write ``data`` as strictly valid JSON (no NaN or Infinity: those become null)."""
    text = json.dumps(_strict(data), indent=1, allow_nan=False)
    if hasattr(path, "write"):
        path.write(text + "\n")
        return
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text + "\n")


def _strict(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _strict(obj.tolist())
    return _json_value(obj)


def csv_columns(rec, params: Params) -> tuple[list[str], list[list[Any]]]:
    """The records of one run as a table: one row per apex index ``n = 0 .. N``.

    Row ``n`` holds apex ``n`` (``apex_*``, ``err_h``, ``err_v``) and the per-stride fields
    of stride ``n`` (the stride that ends at apex n; empty in row 0). Missing entries are
    ``None`` (an empty cell). ``guard_residual`` is split into ``guard_residual_bottom``
    and ``guard_residual_lo``; booleans are 0/1; ``stance_xy`` is not included.
    """
    _single(rec)
    n_apex = apex_valid(rec).shape[-1]
    cols: dict[str, list[Any]] = {"stride": list(range(n_apex))}
    cols.update(_apex_columns(rec, params))
    for name, values, valid in _stride_fields(rec, params):
        if values.dtype == bool:
            values = values.astype(int)
        if name == "guard_residual":
            for j, suffix in enumerate(("bottom", "lo")):
                cols[f"{name}_{suffix}"] = [None] + _masked_list(values[:, j], valid)
            continue
        if values.ndim != 1:
            continue
        cols[name] = [None] + _masked_list(values, valid)
    header = list(cols)
    rows = [[cols[h][i] for h in header] for i in range(n_apex)]
    return header, rows


def write_csv(path: str, rec, params: Params) -> None:
    """Write :func:`csv_columns` to ``path`` (empty cell = missing; floats in full precision)."""
    header, rows = csv_columns(rec, params)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow(["" if v is None else (repr(float(v)) if isinstance(v, float) else v)
                        for v in row])


# ------------------------------------------------------------------------------- table


def _fmt(v, spec: str, width: int, ok: bool = True) -> str:
    sign = "+" if spec.startswith("+") else ""
    return f"{v:{sign}{width}{spec.lstrip('+')}}" if ok else f"{'-':>{width}}"


def summary_table(rec, params: Params, *, title: str | None = None, k: int = K_LAST,
                  tol: float = TOL) -> str:
    """The human-readable summary of one run (per stride and overall), as a string.

    Per stride n (row 0 is the initial apex): apex height above its foothold and the
    foothold height [m], apex speed [m/s], errors [%], the touchdown angle decided for the
    stride [deg], the planned compensation dE_plus [J] and notes (saturation flags, the
    failure). Then strides to converge within ``tol``, whether the run converged, the
    final errors and the outcome. Missing entries are printed as ``-``.
    """
    _single(rec)
    va = apex_valid(rec)
    alive = stride_alive(rec)
    stiff_ok = stride_valid(rec, "stiffness_saturated")
    e_h, e_v = (np.asarray(e) for e in apex_errors(rec, params)[:2])
    h = np.asarray(rec.apex_y) - np.asarray(rec.apex_href)
    status = status_name(rec.status)
    fail = int(rec.fail_stride)
    lines = []
    if title:
        lines.append(title)
    lines.append(f"{'stride':>6} {'apex_h[m]':>9} {'href[m]':>8} {'vx[m/s]':>8} {'e_h[%]':>8} "
                 f"{'e_v[%]':>8} {'theta_TD[deg]':>13} {'dE+[J]':>8}  note")
    for n in range(va.shape[-1]):
        ok = bool(va[n])
        st = n - 1
        started = n > 0 and bool(alive[st])
        notes = []
        if started and bool(rec.angle_saturated[st]):
            notes.append("angle saturated")
        if started and stiff_ok[st] and bool(rec.stiffness_saturated[st]):
            notes.append("stiffness saturated")
        if n == 0:
            notes.append("initial apex")
        if n > 0 and n == fail:
            stage = ("before touchdown", "after touchdown", "after bottom", "after liftoff",
                     "at apex")[int(rec.reached[st])]
            notes.append(f"FAILED: {status} ({stage})")
        if fail and n > fail:
            continue
        th = float(rec.theta_td[st]) * 180.0 / math.pi if started else 0.0
        row = (f"{n:>6} {_fmt(h[n], '.4f', 9, ok)} {_fmt(float(rec.apex_href[n]), '.3f', 8, ok)} "
               f"{_fmt(float(rec.apex_vx[n]), '.4f', 8, ok)} {_fmt(100 * e_h[n], '+.2f', 8, ok)} "
               f"{_fmt(100 * e_v[n], '+.2f', 8, ok)} {_fmt(th, '.2f', 13, started)} "
               f"{_fmt(float(rec.dE_plus[st]) if started else 0.0, '.2f', 8, started)}  "
               + "; ".join(notes))
        lines.append(row.rstrip())
    if fail and va.shape[-1] - 1 > fail:
        lines.append(f"{'':>6} (strides {fail + 1}..{va.shape[-1] - 1} not run)")
    m = metrics(rec, params, k, tol)
    stc = int(m["strides_to_converge"])
    pct = f"{100 * tol:g} %"
    lines.append("")
    lines.append(f"strides to converge within {pct}: "
                 + (str(stc) if stc >= 0 else "never" + (" (run failed)" if fail else "")))
    lines.append(f"converged (last {k} apexes within {pct}): {'yes' if m['converged'] else 'no'}")
    if m["final_valid"]:
        fh, fv = 100 * float(m["final_err_h"]), 100 * float(m["final_err_v"])
        lines.append(f"final errors (apex {va.shape[-1] - 1}): e_h {fh:+.2f} %, e_v {fv:+.2f} %")
    else:
        last = int(last_apex(rec))
        lines.append(f"final errors: missing (last recorded apex {last}: "
                     f"e_h {100 * e_h[last]:+.2f} %, e_v {100 * e_v[last]:+.2f} %)")
    lines.append("failure: none" if not fail else f"failure: {status} in stride {fail}")
    return "\n".join(lines)


def print_summary(rec, params: Params, *, title: str | None = None, file: TextIO | None = None,
                  k: int = K_LAST, tol: float = TOL) -> None:
    """Print :func:`summary_table` to ``file`` (stdout by default)."""
    print(summary_table(rec, params, title=title, k=k, tol=tol), file=file or sys.stdout)
