"""Pieces shared by the figures: the matplotlib backend, colours, the ground, titles,
legends, the failure mark and the zig-zag spring leg.

Importing this module selects matplotlib's non-interactive Agg backend before pyplot is
imported; :mod:`slipjax.plot` imports it first, so every figure module finds the backend
set.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from ..model.params import CONTROLLERS, STRATEGIES, Params  # noqa: E402
from ..model.terrain import Terrain, height_np  # noqa: E402

FAIL_COLOR = "#d62728"
COM_COLOR = "#1f4e9c"
STANCE_COLOR = "#e07b00"
GROUND_COLOR = "#8c7a5b"
BAND_COLOR = "#2ca02c"


def draw_ground(ax, terrain: Terrain, x_lo: float, x_hi: float, y_floor: float):
    """Draw the terrain between ``x_lo`` and ``x_hi`` as a filled profile (jumps vertical)."""
    e = np.asarray(terrain.edges, float)
    inner = e[(e > x_lo) & (e < x_hi)]
    xs = [x_lo]
    for xe in inner:
        xs += [xe - 1e-9 * max(1.0, abs(xe)), xe]
    xs.append(x_hi)
    xs = np.asarray(xs)
    # dense sampling inside linear cells too
    xs = np.unique(np.concatenate([xs, np.linspace(x_lo, x_hi, 400)]))
    hs = height_np(terrain, xs)
    ax.fill_between(xs, y_floor, hs, color=GROUND_COLOR, alpha=0.35, lw=0, zorder=1)
    ax.plot(xs, hs, color=GROUND_COLOR, lw=1.5, zorder=2, label="terrain h(x)")
    return xs, hs


def run_title(params: Params, scenario: str | None) -> str:
    """The title of a run's figures: scenario, controller, compensation and targets."""
    ctrl = CONTROLLERS[int(params.controller)]
    strategy = STRATEGIES[int(params.strategy)]
    if ctrl == "fixed":
        how = (f"passive SLIP, fixed touchdown angle {float(params.theta_td):.3g} rad, "
               "no compensation")
    elif strategy == "none":
        how = "HFC angle control, no energy compensation (strategy none)"
    else:
        how = f"HFC, compensation {strategy.upper()}"
    head = f"{scenario}: " if scenario else ""
    return (f"{head}{how}; y_des = {1000 * float(params.y_des):.0f} mm, "
            f"xd_des = {float(params.xd_des):.2f} m/s")


def mark_failure(ax, x, y, text):
    """A red cross at ``(x, y)`` with ``text`` above it to the left (a run fails at its
    end, the right of its axes: the text stays inside them)."""
    ax.plot([x], [y], marker="X", color=FAIL_COLOR, ms=11, mec="white", zorder=6)
    ax.annotate(text, (x, y), xytext=(-8, 8), textcoords="offset points", ha="right", color=FAIL_COLOR,
                fontsize=9, fontweight="bold", zorder=6)


def legend_above(ax, **kw):
    """A legend in one row above the top right corner of ``ax`` (clear of the data)."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0),
                  ncol=len(handles), frameon=False, borderaxespad=0.2, **kw)


def spring_xy(hip, foot, coils: int = 6, width: float = 0.035) -> np.ndarray:
    """Vertices of a leg from ``hip`` to ``foot`` [m]: a rigid link, a zig-zag spring of
    ``coils`` coils and half-width ``width``, a link to the toe; shape (n, 2).

    The spring occupies 30 % to 85 % of the hip-to-foot distance, so its coils close up
    as the leg compresses."""
    hip, foot = np.asarray(hip, float), np.asarray(foot, float)
    d = foot - hip
    L = float(np.hypot(*d))
    if L < 1e-9:
        return np.stack([hip, foot])
    u = d / L
    nrm = np.array([-u[1], u[0]])
    a, b = 0.30 * L, 0.85 * L
    m = 2 * coils
    pts = [hip, hip + a * u]
    pts += [hip + (a + (b - a) * j / m) * u + (width if j % 2 else -width) * nrm
            for j in range(1, m)]
    pts += [hip + b * u, foot]
    return np.asarray(pts)


PNG_OPTIONS = {"compress_level": 3}
"""Pillow's PNG options for every figure this package writes: zlib level 3 instead of
Pillow's 6 encodes the two figures of ``slipjax run`` in 0.16 s instead of 0.23 s, and
the files are 5 % larger (docs/performance.md, "Figures")."""


def save_figure(fig, path: str, dpi: float) -> None:
    """``fig.savefig(path, dpi=dpi)``, with :data:`PNG_OPTIONS` for a ``.png`` path."""
    import os

    png = os.path.splitext(os.fspath(path))[1].lower() == ".png"
    fig.savefig(path, dpi=dpi, **({"pil_kwargs": dict(PNG_OPTIONS)} if png else {}))


def inch_grid(figsize, nrows: int, ncols: int, *, left: float, right: float, bottom: float,
              top: float, hgap: float = 0.0, wgap: float = 0.0) -> dict:
    """``GridSpec`` keywords for margins and gaps given in inches, for a figure of
    ``figsize`` (inches) with an ``nrows`` x ``ncols`` grid.

    A fixed layout instead of matplotlib's layout engines: ``constrained_layout`` and
    ``tight_layout`` measure every label's extent before the figure is drawn (about
    0.4 s of the two figures of ``slipjax run``, docs/performance.md, "Figures"); each
    figure here knows its own labels, so its margins are given once in inches, and they
    stay the same at every figure size (``hspace`` and ``wspace`` are fractions of the
    mean axes height and width, worked out here)."""
    w, h = (float(v) for v in figsize)
    mean_h = (h - top - bottom - (nrows - 1) * hgap) / nrows
    mean_w = (w - left - right - (ncols - 1) * wgap) / ncols
    if mean_h <= 0 or mean_w <= 0:
        raise ValueError(f"margins and gaps ({left}, {right}, {bottom}, {top}, {hgap}, {wgap} in) leave no room "
                         f"for {nrows} x {ncols} axes in a {w:g} x {h:g} in figure")
    return dict(left=left / w, right=1.0 - right / w, bottom=bottom / h, top=1.0 - top / h,
                hspace=hgap / mean_h, wspace=wgap / mean_w)
