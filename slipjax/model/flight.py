"""Flight in closed form over terrain data (Eq. 1): ballistic arcs, touchdown and clearance.

Flight is ``x(t) = x0 + vx t``, ``y(t) = y0 + vy t - g t^2 / 2``. On each terrain cell the
ground is linear, so the touchdown guard ``y - r0 cos(theta) - h(x + r0 sin(theta))`` is a
concave quadratic in ``t`` there and its first root has a closed form; the earliest root
over all cells is the touchdown, exact to rounding (an RK4 step would be exact too: the
flow is a polynomial of degree 2). A guard that jumps from + to - where the foot passes a
step edge (the riser of a higher step) is a touchdown at that instant (docs/model.md#events).

The clearance ``y(t) - h(x(t))`` of the COM is concave on each cell too, so its minimum
over a flight is attained at a cell boundary or at an end of the flight.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from .events import safe_div, same
from .terrain import Terrain

_FAR = 1e6  # [m] stand-in for the unbounded ends of the first and last cell
NEVER = 1e9  # [s] "no event": finite, so that no inf or NaN reaches values or gradients


def _cells(terrain: Terrain):
    """Per-cell data ``(left, right, ref, heights, slopes)``, shape (n+1,) each; ``ref`` is
    the reference point of the cell's slope (its left end)."""
    e = terrain.edges
    left = jnp.concatenate([e[:1] - _FAR, e])
    right = jnp.concatenate([e, e[-1:] + _FAR])
    ref = jnp.concatenate([e[:1], e])
    return left, right, ref, terrain.heights, terrain.slopes


def _window(x_start, vx, left, right):
    """Time window ``[t_in, t_out)`` in which ``x_start + vx t`` is in ``[left, right)``,
    clipped to ``t >= 0`` (empty if ``t_out <= t_in``). Elementwise."""
    tiny = 1e-12
    v = jnp.where(jnp.abs(vx) < tiny, tiny, vx)
    ta = (left - x_start) / v
    tb = (right - x_start) / v
    return jnp.maximum(jnp.minimum(ta, tb), 0.0), jnp.maximum(ta, tb)


def cell_windows(x_start, vx, terrain: Terrain):
    """Time windows ``[t_in, t_out)`` (shape (n+1,) each) in which ``x_start + vx t`` is in each cell.

    Windows are clipped to ``t >= 0``; an empty window has ``t_out <= t_in``. Also returns
    the left ends of the cells (the reference point of each cell's slope).
    """
    left, right, ref, _, _ = _cells(terrain)
    t_in, t_out = _window(x_start, vx, left, right)
    return t_in, t_out, ref


def _touchdown_on(px0, yc, vx, g, left, right, ref, H, S):
    """Earliest touchdown time on a cell (``NEVER`` if none there), elementwise over cells.

    The foot starts at ``(px0, yc)`` and moves with ``(vx, -g t)``; on the cell the guard is
    ``c0 - b t - g t^2 / 2`` with ``c0 = yc - H - S (px0 - ref)``, ``b = S vx``.
    """
    t_in, t_out = _window(px0, vx, left, right)
    c0 = yc - H - S * (px0 - ref)
    b = S * vx
    g_in = c0 - b * t_in - 0.5 * g * t_in * t_in
    disc = jnp.maximum(b * b + 2.0 * g * c0, 0.0)
    sq = jnp.sqrt(jnp.where(disc > 0, disc, 1.0)) * (disc > 0)
    # larger root of g/2 t^2 + b t - c0 = 0, in the cancellation-free form for each sign of b
    root = jnp.where(b >= 0, safe_div(2.0 * c0, b + sq), (sq - b) / g)
    cand = jnp.where(g_in <= 0, t_in, jnp.where(root < t_out, jnp.maximum(root, t_in), NEVER))
    return jnp.where(t_out > t_in, cand, NEVER), c0


def touchdown(x, y, vx, theta, r0, g, terrain: Terrain):
    """Time from apex ``(x, y, vx, vy=0)`` to touchdown at leg angle ``theta``.

    Returns ``(t_td, stubbed, found)``: the time [s] (``NEVER`` if no touchdown), whether
    the foot is already at or below the ground at apex (docs/model.md#events, ``stubbed``), and whether
    any touchdown exists. Exact for piecewise-linear ground with jumps.

    The cell of the touchdown is chosen over all cells without derivatives, and the time
    is then the same formula on that one cell, so derivatives cost O(1) per stride, not
    O(cells) (the derivative of a minimum is that of the minimising entry anyway).
    """
    sg = lax.stop_gradient
    cells = _cells(sg(terrain))

    def foot(x, y, theta, r0):
        return x + r0 * jnp.sin(theta), y - r0 * jnp.cos(theta)  # the foot at t = 0

    px0, yc = foot(sg(x), sg(y), sg(theta), sg(r0))
    cand, c0 = _touchdown_on(px0, yc, sg(vx), sg(g), *cells)
    t_min = jnp.min(cand)
    found = t_min < NEVER
    i0 = jnp.searchsorted(terrain.edges, px0, side="right")
    stubbed = c0[i0] <= 0
    # the derivative: the same formula on the touchdown cell only (dead code, and so
    # free, when nothing is differentiated)
    # first cell with the earliest time (a plain min over indices: cheaper than argmin)
    i = jnp.min(jnp.where(cand == t_min, jnp.arange(cand.shape[0]), cand.shape[0] - 1))
    px0, yc = foot(x, y, theta, r0)
    t_td, _ = _touchdown_on(px0, yc, vx, g, *(jnp.asarray(leaf)[i] for leaf in _cells(terrain)))
    return same(t_min, jnp.where(found, t_td, NEVER)), stubbed, found


def min_clearance(x, y, vx, vy, duration, g, terrain: Terrain):
    """Minimum over ``0 <= t <= duration`` of the COM height above the ground under it [m].

    Used only to test the fall guard (docs/model.md#failure), so it carries no derivatives (which would
    cost O(cells) per stride in forward and reverse mode).
    """
    x, y, vx, vy, duration, g, terrain = lax.stop_gradient((x, y, vx, vy, duration, g, terrain))
    t_in, t_out, ref = cell_windows(x, vx, terrain)
    a = jnp.minimum(t_in, duration)
    b = jnp.minimum(t_out, duration)
    seen = (t_out > t_in) & (t_in <= duration)

    def clearance(t):
        return y + vy * t - 0.5 * g * t * t - terrain.heights - terrain.slopes * (x + vx * t - ref)

    lowest = jnp.minimum(clearance(a), clearance(b))
    return jnp.min(jnp.where(seen, lowest, _FAR))
