"""What a run produces: :class:`Records`, the status codes, how far each stride got, which
entries are defined, and the units of everything (the ground floor: imports only NumPy
and ``jax.numpy``).

Status codes follow diffrax's ``RESULTS``: one table of names with one message each
(:data:`STATUS_MESSAGES`, docs/model.md#failure and docs/model.md#accuracy), integer codes in its order, and one rule for
combining them, :func:`fail` ("the first failure wins"). Unreached entries of the records
hold 0 (the fill value); :func:`apex_valid`, :func:`stride_alive` and :func:`stride_valid`
say which entries are defined, for one run or a batch, on NumPy or JAX arrays.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

STATUS_MESSAGES = {
    "ok": "ran every stride",
    "fall": "the COM came closer than 0.2 r0 to the ground under it",
    "collapse": "the leg became shorter than 0.2 r0 in stance",
    "no_touchdown": "no touchdown within the maximum flight time",
    "no_apex": "the body was not rising at liftoff (vy <= 0): no apex",
    "no_liftoff": "no liftoff within the maximum stance time",
    "bounce_back": "the COM moved backwards over the foot (vx < 0 in stance)",
    "stubbed": "the foot was at or below the ground at the apex (touchdown angle)",
    "non_finite": "the state became non-finite",
    "trip_limit": "the stance needed more RK4 iterations than the loop has",
    "step_too_coarse": "the forced step is too coarse for this sample's time scales (docs/model.md#accuracy)",
}
"""Status names (docs/model.md#failure, docs/model.md#accuracy) and what each means; a status code is an index into it."""
STATUSES = tuple(STATUS_MESSAGES)
(OK, FALL, COLLAPSE, NO_TOUCHDOWN, NO_APEX, NO_LIFTOFF, BOUNCE_BACK, STUBBED, NON_FINITE, TRIP_LIMIT,
 STEP_TOO_COARSE) = range(len(STATUSES))
PENDING = -1
"""Inside a stance loop: a failure guard broke; its reason is told apart after the loop."""


def fail(status, code, where):
    """The first failure wins: ``code`` where ``where`` holds and ``status`` is still ok,
    else ``status`` (int32; elementwise)."""
    return jnp.where((status == OK) & where, code, status).astype(jnp.int32)


def status_name(code) -> str:
    """The name of a status code (``'ok'``, ``'fall'``, ...)."""
    code = int(code)
    return STATUSES[code] if 0 <= code < len(STATUSES) else f"unknown({code})"


def count_status(status) -> dict:
    """``{status name: count}`` over the codes present in ``status`` (any shape)."""
    s = np.asarray(status).ravel()
    return {status_name(c): int(np.sum(s == c)) for c in np.unique(s)}


# How far each stride got (the ``reached`` record).
REACHED_NONE, REACHED_TD, REACHED_BOTTOM, REACHED_LO, REACHED_APEX = range(5)
ALIVE = REACHED_NONE  # a per-stride field defined once the stride was started


class Records(NamedTuple):
    """Results of a run (fixed shapes). Per-stride arrays are indexed by stride - 1.

    ``apex_*`` have ``n_strides + 1`` entries, index 0 the initial apex. Entries past a
    failure hold 0 (the fill value); ``reached`` says how far each stride got (0 none,
    1 touchdown, 2 bottom, 3 liftoff, 4 apex), ``status`` and ``fail_stride`` (1-based,
    0 if the run did not fail) say why. Units: :data:`UNITS`.
    """

    status: jnp.ndarray
    fail_stride: jnp.ndarray
    apex_t: jnp.ndarray
    apex_x: jnp.ndarray
    apex_y: jnp.ndarray  # absolute COM height at apex [m]
    apex_href: jnp.ndarray  # foothold height the apex is measured above [m]
    apex_vx: jnp.ndarray
    apex_E: jnp.ndarray  # apex energy relative to apex_href [J]
    reached: jnp.ndarray  # (n,) how far each stride got
    theta_td: jnp.ndarray  # touchdown angle decided at the apex [rad]
    dE_plus: jnp.ndarray
    angle_saturated: jnp.ndarray
    stiffness_saturated: jnp.ndarray
    td_t: jnp.ndarray
    td_x: jnp.ndarray
    td_y: jnp.ndarray
    td_vx: jnp.ndarray
    td_vy: jnp.ndarray
    td_theta: jnp.ndarray  # actual leg angle at touchdown (differs from theta_td on a riser)
    td_r: jnp.ndarray
    foot_x: jnp.ndarray
    foot_y: jnp.ndarray
    E_td: jnp.ndarray
    bottom_t: jnp.ndarray
    bottom_r: jnp.ndarray
    ric_end_t: jnp.ndarray
    lo_t: jnp.ndarray
    lo_x: jnp.ndarray
    lo_y: jnp.ndarray
    lo_vx: jnp.ndarray
    lo_vy: jnp.ndarray
    lo_r: jnp.ndarray
    lo_theta: jnp.ndarray
    lo_kind: jnp.ndarray  # 1: force reached zero, 2: rest length reached
    E_lo: jnp.ndarray
    dE_minus: jnp.ndarray
    W_comp: jnp.ndarray  # compensation work over the stance [J]
    W_damp: jnp.ndarray  # damper dissipation over the stance [J]
    peak_force: jnp.ndarray  # [N]
    peak_comp_force: jnp.ndarray  # [N]
    peak_friction: jnp.ndarray  # |Fx/Fy|
    stance_steps: jnp.ndarray  # RK4 iterations the stance used (event redos included)
    guard_residual: jnp.ndarray  # (n, 2) |guard| at the located BOTTOM and LIFTOFF
    stance_t: jnp.ndarray  # (n, save_stance) times of the saved stance states [s]
    stance_xy: jnp.ndarray  # (n, save_stance, 2) COM positions in stance, if saved
    stance_v: jnp.ndarray  # (n, save_stance, 2) COM velocities in stance, if saved
    stance_n: jnp.ndarray  # how many of them are filled (0 for a stride not started)
    dt: jnp.ndarray = None  # the stance RK4 step the sample used [s]
    err_est: jnp.ndarray = None  # estimated largest apex error [m or m/s] (-1: not estimated)


APEX_FIELDS = ("apex_t", "apex_x", "apex_y", "apex_href", "apex_vx", "apex_E")
RUN_FIELDS = ("status", "fail_stride", "dt", "err_est")  # one value per run
#: How far a stride must have got for a per-stride field to be defined (fields not
#: listed: :data:`ALIVE`, defined for every stride that was started).
STRIDE_LEVEL = {
    **dict.fromkeys(("td_t", "td_x", "td_y", "td_vx", "td_vy", "td_theta", "td_r", "foot_x",
                     "foot_y", "E_td", "peak_force", "peak_comp_force", "peak_friction",
                     "stance_steps", "stance_n"), REACHED_TD),
    **dict.fromkeys(("bottom_t", "bottom_r", "stiffness_saturated"), REACHED_BOTTOM),
    **dict.fromkeys(("lo_t", "lo_x", "lo_y", "lo_vx", "lo_vy", "lo_r", "lo_theta", "lo_kind",
                     "E_lo", "dE_minus", "W_comp", "W_damp", "guard_residual", "ric_end_t"),
                    REACHED_LO),
}


def array_module(*values):
    """``numpy`` if every value is a host value (NumPy array or scalar, Python number),
    else ``jax.numpy``: host-side computations then compile nothing, traced ones trace."""
    return np if all(isinstance(v, (np.ndarray, np.generic, float, int)) for v in values) else jnp


_xp = array_module


def apex_valid(rec):
    """Mask of recorded apexes, ``(..., N + 1)``: apex 0 always, apex n if stride n reached it."""
    xp = _xp(rec.reached)
    reached = xp.asarray(rec.reached)
    return xp.concatenate([xp.ones(reached.shape[:-1] + (1,), bool), reached >= REACHED_APEX], axis=-1)


def stride_alive(rec):
    """Mask of strides that were started, ``(..., N)``: all if the run survived, else
    strides ``1 .. fail_stride``."""
    xp = _xp(rec.reached)
    n = xp.arange(1, xp.shape(rec.reached)[-1] + 1)
    return (xp.asarray(rec.status) == OK)[..., None] | (n <= xp.asarray(rec.fail_stride)[..., None])


def last_apex(rec):
    """Index of the last recorded apex (N if the run survived), shape ``(...)``."""
    valid = apex_valid(rec)
    xp = _xp(rec.reached)
    return valid.shape[-1] - 1 - xp.argmax(xp.flip(valid, -1), axis=-1)


def stride_valid(rec, name: str):
    """Mask of the strides whose per-stride field ``name`` is defined, ``(..., N)``."""
    level = STRIDE_LEVEL.get(name, ALIVE)
    alive = stride_alive(rec)
    return alive if level == ALIVE else alive & (rec.reached >= level)


# ------------------------------------------------------------------------------- units

PARAM_UNITS = {"m": "kg", "k": "N/m", "c": "N s/m", "r0": "m", "g": "m/s^2", "mu": "s",
               "y_des": "m", "xd_des": "m/s", "x0": "m", "y0": "m", "vx0": "m/s",
               "theta_td": "rad", "dt_imp": "s"}
"""SI units of the float leaves of :class:`slipjax.model.params.Params`."""

UNITS = {
    "dt": "s (the stance RK4 step the run used)",
    "err_est": "m or m/s (estimated largest apex error over the run: the larger of the height "
               "error in m and the speed error in m/s, docs/model.md#accuracy; -1 if not estimated)",
    "accuracy_tol": "m or m/s (the accuracy asked for, docs/model.md#accuracy)",
    "status": "'ok' or the failure reason (docs/model.md#failure)",
    "fail_stride": "stride number, 1-based; 0 if the run did not fail",
    "strides_to_converge": "stride number from which every later apex is within tol; -1 if none",
    "converged": "bool: survived and the last K apexes within tol",
    "final_err_h": "1 (signed fraction) at the last apex; null if missing",
    "final_err_v": "1 (signed fraction) at the last apex; null if missing",
    "tol": "1 (fraction)",
    "apex_t": "s", "apex_x": "m", "apex_y": "m (absolute COM height)",
    "apex_href": "m (foothold height the apex is measured above, docs/model.md#events)",
    "apex_vx": "m/s", "apex_E": "J (relative to apex_href)",
    "err_h": "1 (signed fraction: (apex_y - apex_href - y_des) / y_des)",
    "err_v": "1 (signed fraction: (apex_vx - xd_des) / xd_des; apex_vx / sqrt(g r0) if xd_des = 0)",
    "reached": "code: 0 none, 1 touchdown, 2 bottom, 3 liftoff, 4 apex",
    "theta_td": "rad (decided touchdown angle, from the vertical, + foot ahead)",
    "dE_plus": "J (compensation planned for the stance, Eq. 11)",
    "angle_saturated": "bool (arcsin argument clipped, docs/model.md#control)",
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
"""Units and meaning of every record and run-level output (JSON ``units``, CSV, datasets)."""


def split_by_kind(vals: dict, fdt):
    """Traced: values by name, in name order, as the pieces of a float row and an int row,
    each raveled and cast (floating values to ``fdt``, the rest to int32, booleans as
    0 / 1). Returns ``(pieces, columns, lengths)``: ``pieces`` and ``lengths`` by kind
    (``"f"``, ``"i"``), ``columns`` a list of ``(name, kind, shape, dtype, offset)`` with
    the offset into its row. The one layout rule of a stride's record rows
    (:func:`slipjax.model.integrate.simulate_block`) and of a program's packed results
    (:class:`slipjax.engine.edge.OutputLayout`)."""
    pieces, columns, at = {"f": [], "i": []}, [], {"f": 0, "i": 0}
    for k in sorted(vals):
        v = jnp.asarray(vals[k])
        kind = "f" if jnp.issubdtype(v.dtype, jnp.floating) else "i"
        pieces[kind].append(jnp.ravel(v).astype(fdt if kind == "f" else jnp.int32))
        columns.append((k, kind, tuple(v.shape), np.dtype(v.dtype), at[kind]))
        at[kind] += math.prod(v.shape)
    return pieces, columns, at
