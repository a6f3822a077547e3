"""Flight in closed form over terrain data (Eq. 1): ballistic arcs, touchdown and clearance.

Flight is ``x(t) = x0 + vx t``, ``y(t) = y0 + vy t - g t^2 / 2``. On each terrain cell the
ground is linear, so the touchdown guard ``y - r0 cos(theta) - h(x + r0 sin(theta))`` is a
concave quadratic in ``t`` there and its first root has a closed form; the earliest root
over all cells is the touchdown, exact to rounding (an RK4 step would be exact too: the
flow is a polynomial of degree 2). A guard that jumps from + to - where the foot passes a
step edge (the riser of a higher step) is a touchdown at that instant (docs/model.md#events).

The clearance ``y(t) - h(x(t))`` of the COM is concave on each cell too, so its minimum
over a flight is attained at a cell boundary or at an end of the flight.

Both are searched over the cells in the order the foot (the COM) meets them,
:data:`WINDOW` cells at a time, up to the window that holds the answer: the cells' time
windows are disjoint and ordered, so the first window with a root holds the earliest one,
and the same answer, to the bit, as a search of every cell.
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


WINDOW = 8
"""Cells per trip of the touchdown and clearance searches: the cells a flight passes are
searched in windows of this many, in the order the foot (or the COM) meets them, up to the
first window that holds the answer, instead of every cell of the terrain each stride (a
stride passes a few cells; a rough profile has hundreds). A terrain of at most this many
edges (flat ground and the smallest terrains, :func:`slipjax.engine.runner.bucket`) is
searched whole."""


def _cell_rows(terrain: Terrain, idx):
    """:func:`_cells` at cell indices ``idx`` (ints in ``[0, n]``, any shape), gathered
    without building the per-cell arrays."""
    e = terrain.edges
    n = e.shape[0]
    lo = jnp.maximum(idx - 1, 0)
    left = jnp.where(idx == 0, e[0] - _FAR, e[lo])
    right = jnp.where(idx == n, e[-1] + _FAR, e[jnp.minimum(idx, n - 1)])
    return left, right, e[lo], terrain.heights[idx], terrain.slopes[idx]


def _forward(vx):
    """Whether ``x_start + vx t`` is taken to move to larger ``x`` (as :func:`_window` does:
    a speed below 1e-12 in size counts as +1e-12)."""
    return vx > -1e-12


def _window_cells(i0, forward, k, n_cells: int):
    """Window ``k`` of the cells met from cell ``i0`` on: ``(start, more)``, the window
    being the cells ``start + arange(WINDOW)`` and ``more`` whether cells lie beyond it.
    Clipped to the terrain: a clipped window also holds cells met before (or behind the
    start, whose time windows are empty), which change neither search."""
    start = jnp.where(forward, i0 + k * WINDOW, i0 - (k + 1) * WINDOW + 1)
    more = jnp.where(forward, start + WINDOW < n_cells, start > 0)
    return jnp.clip(start, 0, n_cells - WINDOW), more


def _search(window, init, done, combine=lambda old, new: new):
    """Windows ``window(k) -> (more, value)`` from ``k = 0`` on, each ``value`` folded into
    ``init`` and the ones before by ``combine``, until ``done(value)`` or no cells are left
    (``more`` False)."""
    def cond(c):
        return c[1] & ~done(c[2])

    def body(c):
        more, value = window(c[0])
        return c[0] + 1, more, combine(c[2], value)

    return lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), jnp.asarray(True), init))[2]


def _window(x_start, vx, left, right):
    """Time window ``[t_in, t_out)`` in which ``x_start + vx t`` is in ``[left, right)``,
    clipped to ``t >= 0`` (empty if ``t_out <= t_in``). Elementwise."""
    tiny = 1e-12
    v = jnp.where(jnp.abs(vx) < tiny, tiny, vx)
    ta = (left - x_start) / v
    tb = (right - x_start) / v
    return jnp.maximum(jnp.minimum(ta, tb), 0.0), jnp.maximum(ta, tb)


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

    The cell of the touchdown is chosen without derivatives (over the cells the foot
    passes, :data:`WINDOW` at a time), and the time is then the same formula on that one
    cell, so derivatives cost O(1) per stride, not O(cells) (the derivative of a minimum is
    that of the minimising entry anyway).
    """
    sg = lax.stop_gradient
    cut = sg(terrain)
    n_cells = cut.heights.shape[0]
    cells = _cells(cut) if n_cells <= WINDOW + 1 else None

    def foot(x, y, theta, r0):
        return x + r0 * jnp.sin(theta), y - r0 * jnp.cos(theta)  # the foot at t = 0

    px0, yc = foot(sg(x), sg(y), sg(theta), sg(r0))
    vx0, g0 = sg(vx), sg(g)

    def first(cand, t, start=None):
        # the first cell with the earliest time (a plain min over indices: cheaper than argmin)
        hit = cand == t
        idx = jnp.arange(cand.shape[0])
        return jnp.min(jnp.where(hit, idx if start is None else start + idx, n_cells - 1))

    if cells is not None:  # a few cells: all of them at once
        cand, c0 = _touchdown_on(px0, yc, vx0, g0, *cells)
        t_min = jnp.min(cand)
        found = t_min < NEVER
        stubbed = c0[jnp.searchsorted(terrain.edges, px0, side="right")] <= 0
        i = first(cand, t_min)  # 0 where none is found
    else:  # the cells in the order the foot meets them, a window at a time (WINDOW)
        i0 = jnp.searchsorted(cut.edges, px0, side="right")
        forward = _forward(vx0)

        def window(k):
            start, more = _window_cells(i0, forward, k, n_cells)
            cand = _touchdown_on(px0, yc, vx0, g0, *_cell_rows(cut, start + jnp.arange(WINDOW)))[0]
            t = jnp.min(cand)
            return more, (t, first(cand, t, start))

        t_min, i = _search(window, (jnp.asarray(NEVER, px0.dtype), jnp.zeros((), jnp.arange(1).dtype)),
                           lambda v: v[0] < NEVER)
        stubbed = _touchdown_on(px0, yc, vx0, g0, *_cell_rows(cut, i0))[1] <= 0  # c0 of the start's cell
        found = t_min < NEVER
        i = jnp.where(found, i, 0)
    # the derivative: the same formula on the touchdown cell only (dead code, and so
    # free, when nothing is differentiated)
    px0, yc = foot(x, y, theta, r0)
    rows = _cell_rows(terrain, i) if cells is None else (jnp.asarray(leaf)[i] for leaf in _cells(terrain))
    t_td, _ = _touchdown_on(px0, yc, vx, g, *rows)
    return same(t_min, jnp.where(found, t_td, NEVER)), stubbed, found


def min_clearance(x, y, vx, vy, duration, g, terrain: Terrain):
    """Minimum over ``0 <= t <= duration`` of the COM height above the ground under it [m].

    Used only to test the fall guard (docs/model.md#failure), so it carries no derivatives (which would
    cost O(cells) per stride in forward and reverse mode).
    """
    x, y, vx, vy, duration, g, terrain = lax.stop_gradient((x, y, vx, vy, duration, g, terrain))

    def lowest(left, right, ref, heights, slopes):
        t_in, t_out = _window(x, vx, left, right)
        a = jnp.minimum(t_in, duration)
        b = jnp.minimum(t_out, duration)
        seen = (t_out > t_in) & (t_in <= duration)

        def clearance(t):
            return y + vy * t - 0.5 * g * t * t - heights - slopes * (x + vx * t - ref)

        return jnp.min(jnp.where(seen, jnp.minimum(clearance(a), clearance(b)), _FAR)), t_out

    n_cells = terrain.heights.shape[0]
    if n_cells <= WINDOW + 1:
        return lowest(*_cells(terrain))[0]
    # the cells in the order the COM meets them, a window at a time (WINDOW), until the
    # flight ends in one
    forward = _forward(vx)
    i0 = jnp.searchsorted(terrain.edges, x, side="right")

    def window(k):
        start, more = _window_cells(i0, forward, k, n_cells)
        low, t_out = lowest(*_cell_rows(terrain, start + jnp.arange(WINDOW)))
        return more, (low, jnp.where(forward, t_out[-1], t_out[0]) > duration)  # the flight ends here

    return _search(window, (jnp.asarray(_FAR, x.dtype), jnp.asarray(False)), lambda v: v[1],
                   lambda old, new: (jnp.minimum(old[0], new[0]), new[1]))[0]
