"""Stance vector field and leg mechanics of ONE SLIP robot (Eq. 3 in Cartesian form, Eq. 10).

The stance state is ``s = (x, y, vx, vy, W_comp, W_damp)``: the COM position [m] and
velocity [m/s], plus two work integrals carried alongside for energy bookkeeping, the
work done by the compensation force ``W_comp = int F_comp rdot dt`` [J] and the energy
dissipated by the damper ``W_damp = int c rdot^2 dt`` [J]. The foot ``(px, py)`` is fixed.

The compensation force of every strategy (Section 3.4) has the form
``F_comp = a + b (r0 - r)``: VSC is ``a = 0, b = dk`` (Eq. 15), CFC and RIC are ``b = 0``
with ``a`` the constant force (Eqs. 13, 12), none is zero. So the vector field has no
branches: ``(a, b)`` is data that the events set.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Leg(NamedTuple):
    """Constants of one stance: the robot and its foothold."""

    m: jnp.ndarray
    k: jnp.ndarray
    c: jnp.ndarray
    r0: jnp.ndarray
    g: jnp.ndarray
    px: jnp.ndarray
    py: jnp.ndarray


class Comp(NamedTuple):
    """Compensation force ``F_comp = a + b (r0 - r)`` along the leg [N, N/m]."""

    a: jnp.ndarray
    b: jnp.ndarray


def leg_geometry(s, leg: Leg):
    """Leg vector ``(dx, dy)`` foot to COM [m], length ``r`` [m] and rate ``rdot`` [m/s]."""
    dx = s[0] - leg.px
    dy = s[1] - leg.py
    r = jnp.sqrt(dx * dx + dy * dy)
    rdot = (dx * s[2] + dy * s[3]) / r
    return dx, dy, r, rdot


def comp_force(r, leg: Leg, comp: Comp):
    """Compensation force along the leg [N] (Eqs. 12-15 in the common form a + b (r0 - r))."""
    return comp.a + comp.b * (leg.r0 - r)


def leg_force(r, rdot, leg: Leg, comp: Comp):
    """Total axial leg force ``F = k (r0 - r) - c rdot + F_comp`` [N] at leg length ``r``
    [m] and rate ``rdot`` [m/s] (Eq. 3), positive pushing the COM out: the one place of the law."""
    return leg.k * (leg.r0 - r) - leg.c * rdot + comp_force(r, leg, comp)


FIELD_COMPONENTS = 4
"""The stance field reads the state's first four components (position and velocity):
the work integrals ``W_comp``, ``W_damp`` are integrated alongside and read by nothing, so
reverse mode records only these four, every other step
(:func:`slipjax.model.stance._recorded_while`)."""


def stance_rate_rows(s, leg: Leg, comp: Comp) -> tuple:
    """The six components of :func:`stance_rates`, as a tuple (``s`` an array or a tuple
    of its components). Eq. 3 in Cartesian form: the one place of the stance field."""
    dx, dy, r, rdot = leg_geometry(s, leg)
    fc = comp_force(r, leg, comp)
    f = leg_force(r, rdot, leg, comp)
    fm = f / (leg.m * r)
    return (s[2], s[3], fm * dx, fm * dy - leg.g, fc * rdot, leg.c * rdot * rdot)


def stance_rates(s, leg: Leg, comp: Comp):
    """Time derivative of the stance state (Eq. 3 in Cartesian form), shape (6,)."""
    return jnp.stack(stance_rate_rows(s, leg, comp))


def rk4(s, f0, h, rates):
    """One classic RK4 step of length ``h`` [s] from ``s`` (an array, or a tuple of its
    components) with ``f0 = rates(s)``, the stages combined leaf by leaf: the one place of
    the scheme. Returns the new state (of ``s``'s structure)."""
    def ahead(c, k):
        return jax.tree_util.tree_map(lambda x, y: x + c * y, s, k)

    k2 = rates(ahead(0.5 * h, f0))
    k3 = rates(ahead(0.5 * h, k2))
    k4 = rates(ahead(h, k3))
    return jax.tree_util.tree_map(lambda x, a, b, c, d: x + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d),
                                  s, f0, k2, k3, k4)


def rk4_step(s, f0, h, leg: Leg, comp: Comp):
    """One classic RK4 step of length ``h`` [s] from ``s`` with ``f0 = stance_rates(s)``.

    Returns the new state and the rates there (the next step's first stage), so a step
    costs four vector-field evaluations.
    """
    s1 = rk4(s, f0, h, lambda x: stance_rates(x, leg, comp))
    return s1, stance_rates(s1, leg, comp)


def leg_energy(x, y, vx, vy, leg: Leg):
    """Total mechanical energy relative to the foothold, Eq. 10 [J] (nominal k).

    ``E = m (vx^2 + vy^2)/2 + m g r cos(theta) + k (r - r0)^2 / 2`` with
    ``r cos(theta) = y - py``.
    """
    r = jnp.sqrt((x - leg.px) ** 2 + (y - leg.py) ** 2)
    return 0.5 * leg.m * (vx * vx + vy * vy) + leg.m * leg.g * (y - leg.py) + 0.5 * leg.k * (r - leg.r0) ** 2


def leg_angle(x, y, leg: Leg):
    """Leg angle from the vertical [rad], positive with the foot ahead: sin(theta) = (px - x)/r."""
    return jnp.arctan2(leg.px - x, y - leg.py)
