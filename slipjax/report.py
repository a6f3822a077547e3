"""Metrics of a run (SPEC §7), its summary table, and its JSON / CSV records.

Pure NumPy on :class:`slipjax.Records` (as returned by :func:`slipjax.run`) and
:class:`slipjax.Params`; nothing here traces or compiles. The metric functions work on
one run or on a batch: every record array may carry leading batch axes (``status`` of
shape ``(...)``, apex arrays ``(..., N + 1)``, per-stride arrays ``(..., N)``), and the
parameters broadcast against them (scalars, or arrays of shape ``(...)``). They only read
the record fields they need, so any object with those attributes will do.

Validity. Entries of a run past its failure hold the fill value 0 in the records; they
are *missing*, never zero. :func:`apex_valid` and :func:`stride_valid` give the masks:
apex 0 is always valid and apex ``n`` is valid when stride ``n`` reached its apex; a
per-stride field is valid when its stride got far enough to define it (see
:data:`STRIDE_LEVEL`). Metric arrays hold 0 where they are not valid (the fill value,
no NaN); the JSON writer writes ``null`` there and the CSV writer an empty cell.

Errors are signed fractions in data (``units`` says so) and printed in %:
``e_h = (y_n - href_n - y_des) / y_des``; ``e_v = (vx_n - xd_des) / xd_des`` if
``xd_des > 0``, else ``vx_n / sqrt(g r0)`` (in-place hopping).
"""

from __future__ import annotations

import csv
import json
import math
import sys
from typing import Any, TextIO

import numpy as np

from .integrate import STATUSES
from .params import CONTROLLERS, FLOAT_FIELDS, STRATEGIES, TS_MODES, Params

TOL = 0.01  # convergence tolerance on |e_h| and |e_v| (SPEC §7)
K_LAST = 5  # number of final apexes that must be within TOL for ``converged``

# How far a stride must have got for a per-stride field to be defined (``reached`` codes:
# 0 none, 1 touchdown, 2 bottom, 3 liftoff, 4 apex). ``ALIVE``: the stride was started
# (its control was decided at the apex before it). Fields not listed here count as ALIVE.
ALIVE = 0
REACHED_TD, REACHED_BOTTOM, REACHED_LO, REACHED_APEX = 1, 2, 3, 4
STRIDE_LEVEL = {
    "theta_td": ALIVE, "dE_plus": ALIVE, "angle_saturated": ALIVE, "reached": ALIVE,
    "td_t": REACHED_TD, "td_x": REACHED_TD, "td_y": REACHED_TD, "td_vx": REACHED_TD,
    "td_vy": REACHED_TD, "td_theta": REACHED_TD, "td_r": REACHED_TD, "foot_x": REACHED_TD,
    "foot_y": REACHED_TD, "E_td": REACHED_TD, "peak_force": REACHED_TD,
    "peak_comp_force": REACHED_TD, "peak_friction": REACHED_TD, "stance_steps": REACHED_TD,
    "stance_n": REACHED_TD,
    "bottom_t": REACHED_BOTTOM, "bottom_r": REACHED_BOTTOM, "stiffness_saturated": REACHED_BOTTOM,
    "lo_t": REACHED_LO, "lo_x": REACHED_LO, "lo_y": REACHED_LO, "lo_vx": REACHED_LO,
    "lo_vy": REACHED_LO, "lo_r": REACHED_LO, "lo_theta": REACHED_LO, "lo_kind": REACHED_LO,
    "E_lo": REACHED_LO, "dE_minus": REACHED_LO, "W_comp": REACHED_LO, "W_damp": REACHED_LO,
    "guard_residual": REACHED_LO, "ric_end_t": REACHED_LO,
}
APEX_FIELDS = ("apex_t", "apex_x", "apex_y", "apex_href", "apex_vx", "apex_E")
SKIP_FIELDS = ("status", "fail_stride", "stance_xy", "dt", "err_est")  # written separately (or not at all)

UNITS = {
    "dt": "s (the stance RK4 step the run used)",
    "err_est": "m or m/s (estimated largest apex error over the run: the larger of the height "
               "error in m and the speed error in m/s, SPEC §8; -1 if not estimated)",
    "accuracy_tol": "m or m/s (the accuracy asked for, SPEC §8)",
    "status": "'ok' or the failure reason (SPEC §4)",
    "fail_stride": "stride number, 1-based; 0 if the run did not fail",
    "strides_to_converge": "stride number from which every later apex is within tol; -1 if none",
    "converged": "bool: survived and the last K apexes within tol",
    "final_err_h": "1 (signed fraction) at the last apex; null if missing",
    "final_err_v": "1 (signed fraction) at the last apex; null if missing",
    "tol": "1 (fraction)",
    "apex_t": "s", "apex_x": "m", "apex_y": "m (absolute COM height)",
    "apex_href": "m (foothold height the apex is measured above, SPEC §2)",
    "apex_vx": "m/s", "apex_E": "J (relative to apex_href)",
    "err_h": "1 (signed fraction: (apex_y - apex_href - y_des) / y_des)",
    "err_v": "1 (signed fraction: (apex_vx - xd_des) / xd_des; apex_vx / sqrt(g r0) if xd_des = 0)",
    "reached": "code: 0 none, 1 touchdown, 2 bottom, 3 liftoff, 4 apex",
    "theta_td": "rad (decided touchdown angle, from the vertical, + foot ahead)",
    "dE_plus": "J (compensation planned for the stance, Eq. 11)",
    "angle_saturated": "bool (arcsin argument clipped, SPEC §3)",
    "stiffness_saturated": "bool (k + dk held at 0.1 k, VSC)",
    "td_t": "s", "td_x": "m", "td_y": "m", "td_vx": "m/s", "td_vy": "m/s",
    "td_theta": "rad (actual leg angle at touchdown)", "td_r": "m (leg length at touchdown)",
    "foot_x": "m", "foot_y": "m", "E_td": "J (Eq. 10)",
    "bottom_t": "s", "bottom_r": "m (leg length at BOTTOM)",
    "ric_end_t": "s (end of the RIC impulse; null unless strategy ric)",
    "lo_t": "s", "lo_x": "m", "lo_y": "m", "lo_vx": "m/s", "lo_vy": "m/s", "lo_r": "m",
    "lo_theta": "rad", "lo_kind": "code: 1 leg force reached 0, 2 rest length reached",
    "E_lo": "J (Eq. 10, nominal k)", "dE_minus": "J (energy lost in the stance, Eq. 9)",
    "W_comp": "J (compensation work)", "W_damp": "J (damper dissipation)",
    "peak_force": "N", "peak_comp_force": "N", "peak_friction": "1 (|Fx / Fy|)",
    "stance_steps": "count (RK4 iterations, event redos included)",
    "guard_residual": "[|rdot| at BOTTOM in m/s, |guard| at LIFTOFF in N or m (lo_kind)]",
    "stance_n": "count (stance samples taken)",
    "stance_xy": "m (saved COM positions [x, y] in stance)",
}


# ----------------------------------------------------------------------------- metrics


def _f(params: Params, name: str) -> np.ndarray:
    """A parameter as a float array with one trailing axis, to broadcast against apexes."""
    return np.asarray(getattr(params, name), dtype=float)[..., None]


def survived(rec) -> np.ndarray:
    """Whether the run (each run of a batch) ended with status ``ok``. Shape ``(...)``."""
    return np.asarray(rec.status) == 0


def apex_valid(rec) -> np.ndarray:
    """Mask of recorded apexes, ``(..., N + 1)``: apex 0 always, apex n if stride n reached it."""
    reached = np.asarray(rec.reached)
    first = np.ones(reached.shape[:-1] + (1,), dtype=bool)
    return np.concatenate([first, reached >= REACHED_APEX], axis=-1)


def stride_alive(rec) -> np.ndarray:
    """Mask of strides that were started, ``(..., N)``: all if the run survived, else
    strides ``1 .. fail_stride``."""
    reached = np.asarray(rec.reached)
    n = np.arange(1, reached.shape[-1] + 1)
    fail = np.asarray(rec.fail_stride)[..., None]
    return survived(rec)[..., None] | (n <= fail)


def stride_valid(rec, name: str) -> np.ndarray:
    """Mask of the strides whose per-stride field ``name`` is defined, ``(..., N)``."""
    level = STRIDE_LEVEL.get(name, ALIVE)
    alive = stride_alive(rec)
    if level == ALIVE:
        return alive
    return alive & (np.asarray(rec.reached) >= level)


def apex_errors(rec, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """Signed apex-height and speed errors ``(e_h, e_v)``, each ``(..., N + 1)`` (SPEC §7).

    Fractions, not %; 0 (the fill value) where the apex is missing (see :func:`apex_valid`).
    """
    valid = apex_valid(rec)
    y_des, xd_des = _f(params, "y_des"), _f(params, "xd_des")
    scale = np.where(xd_des > 0, xd_des, np.sqrt(_f(params, "g") * _f(params, "r0")))
    h = np.asarray(rec.apex_y, float) - np.asarray(rec.apex_href, float)
    vx = np.asarray(rec.apex_vx, float)
    e_h = (h - y_des) / y_des
    e_v = (vx - np.where(xd_des > 0, xd_des, 0.0)) / scale
    return np.where(valid, e_h, 0.0), np.where(valid, e_v, 0.0)


def within(rec, params: Params, tol: float = TOL) -> np.ndarray:
    """Apexes that are recorded and have ``|e_h| < tol`` and ``|e_v| < tol``, ``(..., N + 1)``."""
    e_h, e_v = apex_errors(rec, params)
    return apex_valid(rec) & (np.abs(e_h) < tol) & (np.abs(e_v) < tol)


def converged(rec, params: Params, k: int = K_LAST, tol: float = TOL) -> np.ndarray:
    """SPEC §7 ``converged``: survived, and the last ``k`` apexes are all within ``tol``.

    A run of fewer than ``k - 1`` strides (fewer than ``k`` apexes, apex 0 included) has
    not shown convergence and gives False. Shape ``(...)``.
    """
    ok = within(rec, params, tol)
    if ok.shape[-1] < k or k < 1:
        return np.zeros(ok.shape[:-1], dtype=bool)
    return survived(rec) & np.all(ok[..., -k:], axis=-1)


def strides_to_converge(rec, params: Params, tol: float = TOL) -> np.ndarray:
    """SPEC §7: the first stride ``n`` from which every later apex (apex n included) stays
    within ``tol``; -1 if there is none or the run failed (its later apexes are missing).

    0 means every apex, the initial one included, is within ``tol``. Integer, shape ``(...)``.
    """
    ok = within(rec, params, tol)
    tail = np.flip(np.logical_and.accumulate(np.flip(ok, -1), axis=-1), -1)  # all ok[n:]
    first = np.argmax(tail, axis=-1)
    found = tail[..., -1] & survived(rec)
    return np.where(found, first, -1).astype(int)


def final_errors(rec, params: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors at the last apex (apex N): ``(e_h, e_v, valid)``, valid False if it is missing."""
    e_h, e_v = apex_errors(rec, params)
    return e_h[..., -1], e_v[..., -1], apex_valid(rec)[..., -1]


def last_recorded_apex(rec) -> np.ndarray:
    """Index of the last recorded apex (N if the run survived), shape ``(...)``."""
    valid = apex_valid(rec)
    n = valid.shape[-1]
    return n - 1 - np.argmax(np.flip(valid, -1), axis=-1)


def metrics(rec, params: Params, k: int = K_LAST, tol: float = TOL) -> dict[str, np.ndarray]:
    """All run-level metrics of SPEC §7 as a dict of arrays of shape ``(...)``."""
    fh, fv, fvalid = final_errors(rec, params)
    return dict(survived=survived(rec), converged=converged(rec, params, k, tol),
                strides_to_converge=strides_to_converge(rec, params, tol),
                final_err_h=fh, final_err_v=fv, final_valid=fvalid)


# ------------------------------------------------------------------------ serialisation


def status_name(code) -> str:
    """The reason name of a status code (``'ok'``, ``'fall'``, ...)."""
    code = int(code)
    return STATUSES[code] if 0 <= code < len(STATUSES) else f"unknown({code})"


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
    e_h, e_v = apex_errors(rec, params)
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
    e_h, e_v = apex_errors(rec, params)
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
        last = int(last_recorded_apex(rec))
        lines.append(f"final errors: missing (last recorded apex {last}: "
                     f"e_h {100 * e_h[last]:+.2f} %, e_v {100 * e_v[last]:+.2f} %)")
    lines.append("failure: none" if not fail else f"failure: {status} in stride {fail}")
    return "\n".join(lines)


def print_summary(rec, params: Params, *, title: str | None = None, file: TextIO | None = None,
                  k: int = K_LAST, tol: float = TOL) -> None:
    """Print :func:`summary_table` to ``file`` (stdout by default)."""
    print(summary_table(rec, params, title=title, k=k, tol=tol), file=file or sys.stdout)
