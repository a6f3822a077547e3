"""Stance event guards and their location inside an RK4 step (docs/model.md#events).

Each guard is positive before its event and crosses zero at it:

=========  ===================  =====================================================
index      guard ``g``          event
=========  ===================  =====================================================
``BOTTOM`` ``-rdot`` [m/s]      maximum compression: ``rdot`` from - to +
``LO_F``   ``F`` [N]            liftoff: the axial leg force reaches 0 from above
``LO_R``   ``r0 - r`` [m]       liftoff: the leg reaches its rest length from below
=========  ===================  =====================================================

Location: when a step of length ``h`` ends past a guard, the crossing is estimated by the
secant of the guard over the step, ``u = g0 / (g0 - g1)`` of its length (no extra
vector-field evaluation; :func:`slipjax.model.stance._trip`), the step is redone from its
start with exactly that length, and the length is refined by Newton's method on the guard
of the actual RK4 solution (with the guard's time derivative from :func:`guards`) until
the guard is below tolerance. The event state is then the RK4 solution at the event
time. The search itself carries no derivatives; the event-time sensitivity (the
saltation term) is put in once at the located event by a zero-valued shift along the flow
whose derivative is the implicit-function one, ``dt_e = -(dg/dp) / (dg/dt)``
(:func:`slipjax.model.stance._on_event`, with :func:`same` making it free when nothing is
differentiated; a program that is never differentiated leaves it out of its trace,
:func:`values_only`).
"""

from __future__ import annotations

import contextlib
import contextvars

import jax
import jax.numpy as jnp

from .dynamics import Comp, Leg, leg_force, leg_geometry

BOTTOM, LO_F, LO_R = 0, 1, 2


_VALUES_ONLY = contextvars.ContextVar("slipjax_values_only", default=False)


@contextlib.contextmanager
def values_only():
    """Trace within the block for values only: the derivative-only code of the model
    (the event-time sensitivity of :func:`slipjax.model.stance._on_event`) is left out.

    For programs that are compiled and called, never differentiated (the dispatched runs
    of :func:`slipjax.engine.edge.spread` with ``values=True``). Their results are the
    same bit for bit: XLA drops that code from them anyway (:func:`same`), but it was
    over a third of the equations they traced and about a quarter of the module they
    lowered (docs/performance.md, "Values-only traces"). A function differentiated inside
    the block (``jax.grad`` of it), or a jitted one traced in it and differentiated later,
    would miss the event-time derivatives, so what is left out is marked
    (:func:`left_out`): differentiating it raises instead."""
    token = _VALUES_ONLY.set(True)
    try:
        yield
    finally:
        _VALUES_ONLY.reset(token)


def tracing_values_only() -> bool:
    """Whether the current trace is for values only (:func:`values_only`)."""
    return _VALUES_ONLY.get()


@jax.custom_jvp
def same(x, y):
    """``x`` in value, with the derivative of ``y`` (which equals ``x`` in value).

    For derivative-only corrections: ``y`` is a recomputation of ``x`` that carries the
    right derivatives (for example the state moved by a zero-valued event-time shift).
    Without differentiation ``y`` is dead code and XLA drops it, so the plain simulation
    pays nothing for it. Works on pytrees.
    """
    return x


@same.defjvp
def _same_jvp(primals, tangents):
    return primals[0], tangents[1]


@jax.custom_jvp
def left_out(x):
    """``x`` (a pytree), from a values-only trace that left out its derivative-only code
    (:func:`values_only`): differentiating it raises, instead of giving derivatives without
    the event-time sensitivity."""
    return x


@left_out.defjvp
def _left_out_jvp(primals, tangents):
    raise TypeError("a function traced under slipjax.model.events.values_only() is being differentiated: "
                    "its trace left out the event-time sensitivities, so its derivatives would be wrong; "
                    "trace it outside values_only() (e.g. edge.spread(..., values=False))")


def safe_div(a, b, tiny=1e-300):
    """``a / b`` with ``0`` where ``|b|`` is below ``tiny``; NaN-free in value and gradient."""
    ok = jnp.abs(b) > tiny
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def guards(s, f, leg: Leg, comp: Comp):
    """Guard values ``(3,)`` and their time derivatives ``(3,)`` at state ``s`` with rates ``f``.

    ``rddot = (|v|^2 + d . a - rdot^2) / r``; ``dF/dt = -(k + b) rdot - c rddot``.
    """
    dx, dy, r, rdot = leg_geometry(s, leg)
    ax, ay = f[2], f[3]
    rddot = (s[2] * s[2] + s[3] * s[3] + dx * ax + dy * ay - rdot * rdot) / r
    force = leg_force(r, rdot, leg, comp)
    g = jnp.stack([-rdot, force, leg.r0 - r])
    gdot = jnp.stack([-rddot, -(leg.k + comp.b) * rdot - leg.c * rddot, -rdot])
    return g, gdot


def tolerances(leg: Leg, dtype):
    """Acceptance tolerance of each guard in its own units, scaled to the robot.

    float64: 1e-12 of ``sqrt(g r0)``, ``m g`` and ``r0`` (about 3e-12 m/s, 2e-10 N and
    7e-13 m for the paper robot); float32: 1e-5 of the same scales.
    """
    factor = 1e-12 if jnp.dtype(dtype) == jnp.float64 else 1e-5
    return factor * jnp.stack([jnp.sqrt(leg.g * leg.r0), leg.m * leg.g, leg.r0])
