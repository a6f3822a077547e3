"""The accuracy contract (docs/model.md#accuracy): a stance step per sample, and its error estimate.

Stance is fixed-step RK4, whose global error over a stance scales as ``(omega h)^4``
with ``omega`` the fastest time scale of the stance. So each sample gets its own step

    h = H_REF * (tol / 1e-6)^(1/4) / omega,
    omega^2 = k/m + 2 pi (c/m) sqrt(k/m) + (c/m)^2 + g/r0

(``sqrt(k/m)`` the leg spring; ``c/m`` the damper; ``2 pi (c/m) sqrt(k/m)`` the extra
stiffness VSC adds after BOTTOM to return what the damper took, ``dk/m ~ pi (c/m)
sqrt(k/m)`` per stance; ``sqrt(g/r0)`` gravity and the leg's rotation; the constant ``H_REF`` was calibrated against a DOP853 oracle over a spread of
robots, see README "Numerics"), at most ``H_MAX``. The step is a choice of the
algorithm made from the parameters' values, not a function to differentiate: it is held
constant under differentiation (``stop_gradient``), so gradients are exact derivatives of
what is computed at that step.

The estimate is a posteriori: every sample also runs with twice its step (a companion run
of half the cost), and since RK4's error is 16 times smaller at ``h`` than at ``2 h``, the
error of the run at ``h`` is about ``|apex(2h) - apex(h)| / 15``; ``err_est`` is that
times :data:`SAFETY` (the larger of the apex-height error in m and the apex-speed error in
m/s, over the whole run). A sample whose estimate misses ``tol`` is run again with a
smaller step (:func:`run_with_estimate`), so the contract is checked, not assumed.
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp
import numpy as np

from .records import array_module

H_REF = 0.065
"""Step [s] times ``omega`` [rad/s] for ``tol = 1e-6``. Calibrated against runs at a
16-fold finer step over 24 configurations (k 2000-1e6 N/m, c 0-300 N s/m, m 2-80 kg,
stairs up and down, VSC, CFC, RIC, none, hopping, the passive SLIP; 20 strides): the
``omega h`` at which the largest apex error reaches 1e-6 had median 0.091 and minimum
0.052; 0.065 keeps the median sample's estimate (:data:`SAFETY` times its error) at half
the tolerance, and the few that miss it are refined (:func:`run_with_estimate`)."""
H_MAX = 0.02
"""Largest automatic step [s]."""
COARSE = 0.6
"""A forced step with ``omega h`` above this is too coarse for the sample (``step_too_coarse``):
there RK4 is outside its asymptotic range (errors of 1e-3 and more, events missed)."""
SAFETY = 2.0
"""Factor on the Richardson estimate ``|apex(2h) - apex(h)| / 15`` (the leading-order error)."""
UNRESOLVED = 1.0
"""``err_est`` [m, m/s] of a sample whose run at ``2 h`` got to a different stride than at
``h`` (the outcome itself is not resolved by the step)."""
REFINE_ROUNDS = 3


def omega(p):
    """The fastest time scale of a stance, as a frequency [rad/s] (see the module doc);
    NumPy on host values (:func:`slipjax.model.records.array_module`)."""
    xp = array_module(p.m, p.k, p.c, p.r0, p.g)
    m, k, c, r0, g = (xp.asarray(v, float) if xp is np else v for v in (p.m, p.k, p.c, p.r0, p.g))
    wk2, wc = k / m, c / m
    return xp.sqrt(wk2 + 2.0 * np.pi * wc * xp.sqrt(wk2) + wc * wc + g / r0)


def auto_step(p, tol: float):
    """The step [s] that meets ``tol`` [m, m/s] for a sample with parameters ``p``."""
    w = omega(p)
    return array_module(w).minimum(H_REF * (tol / 1e-6) ** 0.25 / w, H_MAX)


def stance_step(p, cfg):
    """The sample's stance RK4 step [s]: the forced ``cfg.dt``, or :func:`auto_step` at ``cfg.tol``."""
    if cfg.dt is not None:
        m = np.asarray(p.m, float) if array_module(p.m) is np else p.m
        return 0.0 * m + cfg.dt
    return auto_step(p, cfg.tol)


def too_coarse(p, h):
    """Whether step ``h`` [s] is too coarse for the sample's own time scales (``omega h > COARSE``)."""
    return omega(p) * h > COARSE


def estimate_inputs(rec) -> dict:
    """What :func:`apex_error` reads of a run (Records, one or a batch; NumPy or traced):
    apex heights above the foothold [m], apex speeds [m/s], apexes reached, status."""
    xp = np if isinstance(rec.apex_y, np.ndarray) else jnp
    return dict(est_height=rec.apex_y - rec.apex_href, est_vx=rec.apex_vx,
                est_apexes=xp.sum(rec.reached == 4, axis=-1).astype(np.int32),
                est_status=xp.asarray(rec.status).astype(np.int32))


EST_KEYS = ("est_height", "est_vx", "est_apexes", "est_status")


def apex_error(fine: dict, coarse: dict):
    """Richardson estimate [m, m/s] of the largest apex error of the run ``fine`` (step
    ``h``) from the same run ``coarse`` at step ``2 h`` (dicts of :func:`estimate_inputs`,
    NumPy, leading batch axis): ``SAFETY |coarse - fine| / 15`` over every apex (height above
    the foothold and speed; unreached apexes hold 0 in both); :data:`UNRESOLVED` if the
    two did not reach the same apexes or end with the same status."""
    dy = np.abs(fine["est_height"] - coarse["est_height"]).max(axis=-1)
    dv = np.abs(fine["est_vx"] - coarse["est_vx"]).max(axis=-1)
    err = SAFETY / 15.0 * np.maximum(dy, dv)
    same_fate = (fine["est_apexes"] == coarse["est_apexes"]) & (fine["est_status"] == coarse["est_status"])
    return np.where(same_fate, err, UNRESOLVED)


def refined_step(h, err, tol):
    """A smaller step for a sample whose estimate ``err`` missed ``tol``: ``h`` times
    ``0.8 (tol / err)^(1/4)`` (RK4: err ~ h^4), kept within 0.25-0.8 and rounded down to a
    power of ``2^(1/4)``, so that rounding differences in ``err`` (a batch against the same
    sample alone) do not change the step."""
    ratio = np.where(err > 0, tol / np.maximum(err, 1e-300), 1.0)
    factor = np.clip(0.8 * ratio**0.25, 0.25, 0.8)
    return h * 2.0 ** (-np.ceil(-4.0 * np.log2(factor) - 1e-9) / 4.0)


def run_with_estimate(call: Callable, h: np.ndarray, tol: float, forced: bool,
                      rounds: int = REFINE_ROUNDS) -> dict:
    """Run a batch at its steps ``h`` and at ``2 h``, estimate each sample's error, and
    (unless the step is ``forced``) run the samples that miss ``tol`` again with smaller
    steps, up to ``rounds`` times (each round multiplies the step by 0.25-0.8, from the
    estimate and RK4's fourth order). A refinement is kept only if it at least halves the
    estimate; otherwise the sample keeps its previous result and is not refined further
    (in float32, rounding, about 1e-4 m over 30 strides, stops it there).

    ``call(h, idx)`` runs the samples ``idx`` (an index array into the batch, a sample
    may appear twice) at steps ``h`` (same length) and returns a dict of NumPy arrays with
    leading axis ``len(idx)``
    that holds at least :data:`EST_KEYS`; asked for a pair (the samples at ``h``, then
    the same at ``2 h``), the names other than :data:`EST_KEYS` may hold the first half
    only (:func:`slipjax.engine.edge.ordered_runs`). Returns the dict of the whole batch (the run
    at the step used), with ``dt`` the step and ``err_est`` the estimate added and the
    estimator's own keys removed.
    """
    h = np.asarray(h, dtype=float)
    out = _estimated(call, h, np.arange(len(h)))
    trying = np.ones(len(h), bool)
    for _ in range(0 if forced else rounds):
        bad = np.flatnonzero(trying & (out["err_est"] > tol))
        if bad.size == 0:
            break
        redo = _estimated(call, refined_step(out["dt"][bad], out["err_est"][bad], tol), bad)
        # keep the better of the two: where a smaller step did not halve the estimate, the
        # error is no longer RK4's truncation error (float32 rounding, an outcome that
        # depends on the step) and smaller steps do not help; that sample stops there
        better = redo["err_est"] < 0.5 * out["err_est"][bad]
        trying[bad[~better]] = False
        take = bad[better]
        for key, v in redo.items():
            out[key] = np.array(out[key], copy=True)
            out[key][take] = v[better]
    for key in EST_KEYS:
        out.pop(key)
    return out


def _estimated(call, h, idx):
    """The samples ``idx`` at steps ``h`` and ``2 h``, asked for in one call (so that a
    caller can dispatch both before it reads either back), with their estimate."""
    both = call(np.concatenate([h, 2.0 * h]), np.concatenate([idx, idx]))
    n = len(idx)
    fine = {k: v[:n] for k, v in both.items()}
    coarse = {k: both[k][n:] for k in EST_KEYS}
    fine["err_est"] = apex_error(fine, coarse)
    fine["dt"] = h
    return fine
