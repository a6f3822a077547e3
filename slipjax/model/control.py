"""Hybrid Feedback Control (Section 3): touchdown angle, energy bookkeeping, compensation.

All functions are for one robot and pure; the controller's memory (previous stance's
average speed and duration, the planned compensation) is explicit state carried by the
integrator (:class:`slipjax.model.integrate.ApexState`). The controller never reads the terrain.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .dynamics import Comp
from .events import safe_div
from .params import CFC, FIXED, HFC, NONE, RIC, TS_MEASURED, VSC, Params
from .records import array_module


def paper_stance_time(p: Params):
    """``Ts = pi sqrt(m / k)`` [s], the approximate stance time of Eq. 6 (NumPy on host
    values, ``jax.numpy`` on traced ones)."""
    if array_module(p.m, p.k) is np:
        return np.pi * np.sqrt(np.asarray(p.m, float) / np.asarray(p.k, float))
    return jnp.pi * jnp.sqrt(p.m / p.k)


def touchdown_angle(p: Params, apex_vx, xbar, ts_prev):
    """Touchdown angle for the next stride, decided at apex (Eqs. 5-8) [rad].

    ``S0 = xbar Ts / 2`` (Eq. 6) with ``xbar`` the previous stance's average forward speed
    [m/s] (``vx0`` in the first stride); ``Ts`` is ``pi sqrt(m/k)`` (``ts_mode='paper'``)
    or ``ts_prev``, the previous stance's measured duration [s] (``'measured'``).
    ``dS = mu (apex_vx - xd_des)`` (Eq. 7), ``theta = arcsin((S0 + dS) / r0)`` (Eq. 5).
    An argument with ``|arg| >= 1`` is replaced by ``+-0.99`` and flagged (docs/model.md#control; the
    input of ``arcsin`` is made safe before the call so that no NaN reaches a gradient).
    The fixed controller returns ``theta_td``.

    Returns ``(theta, angle_saturated)``.
    """
    ts = jnp.where(p.ts_mode == TS_MEASURED, ts_prev, paper_stance_time(p))
    arg = (0.5 * xbar * ts + p.mu * (apex_vx - p.xd_des)) / p.r0
    saturated = jnp.abs(arg) >= 1.0
    arg_safe = jnp.where(saturated, 0.99 * jnp.sign(arg), arg)
    theta = jnp.arcsin(arg_safe)
    fixed = p.controller == FIXED
    return jnp.where(fixed, p.theta_td, theta), saturated & ~fixed


def compensates(p: Params):
    """Whether energy is compensated at all: HFC with a strategy other than none."""
    return (p.controller == HFC) & (p.strategy != NONE)


def compensation(p: Params, dE_plus, r_bottom):
    """Compensation force after BOTTOM, as ``Comp(a, b)`` with ``F_comp = a + b (r0 - r)``.

    VSC (Eqs. 14-15): ``b = dk = 2 dE_plus / (r0 - r_B)^2``, kept at ``k + dk >= 0.1 k``.
    CFC (Eq. 13): ``a = dE_plus / (r0 - r_B)`` (negative removes energy).
    RIC (Eq. 12): ``a = sqrt(2 m dE_plus) / dt_imp`` while the impulse lasts, 0 if
    ``dE_plus <= 0``. VSC and CFC apply nothing when ``r0 - r_B <= 1e-9`` m.

    Returns ``(comp, stiffness_saturated)``.
    """
    depth = p.r0 - r_bottom
    deep = depth > 1e-9
    dk_raw = jnp.where(deep, safe_div(2.0 * dE_plus, depth * depth), 0.0)
    stiff_sat = (p.strategy == VSC) & (dk_raw < -0.9 * p.k)
    dk = jnp.maximum(dk_raw, -0.9 * p.k)
    f_cfc = jnp.where(deep, safe_div(dE_plus, depth), 0.0)
    pos = dE_plus > 0
    f_ric = jnp.where(pos, jnp.sqrt(jnp.where(pos, 2.0 * p.m * dE_plus, 1.0)), 0.0) / p.dt_imp
    on = compensates(p)
    a = jnp.where(p.strategy == CFC, f_cfc, jnp.where(p.strategy == RIC, f_ric, 0.0))
    b = jnp.where(p.strategy == VSC, dk, 0.0)
    zero = jnp.zeros_like(a)
    return Comp(jnp.where(on, a, zero), jnp.where(on, b, zero)), stiff_sat & on


def desired_energy(p: Params):
    """``E_des = m xd_des^2 / 2 + m g y_des`` [J] (Eq. 4)."""
    return 0.5 * p.m * p.xd_des**2 + p.m * p.g * p.y_des


def energy_update(p: Params, e_td, e_lo, dE_plus):
    """Energy loss of the stance just ended (Eq. 9) and the plan for the next (Eq. 11) [J].

    ``dE_minus = E_TD + dE_plus - E_LO``; ``dE_plus_next = E_des + dE_minus - E_LO``
    (zero when nothing is compensated). Returns ``(dE_minus, dE_plus_next)``.
    """
    dE_minus = e_td + dE_plus - e_lo
    nxt = desired_energy(p) + dE_minus - e_lo
    return dE_minus, jnp.where(compensates(p), nxt, 0.0)
