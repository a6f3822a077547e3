"""Figures of one run: the rebuilt COM motion, the paper-style results figure and the
motion sequence.

Functions take the NumPy :class:`slipjax.Records` of ONE run (as returned by
:func:`slipjax.run` with ``SimConfig(save_stance=K)``, ``K > 0``, so that stance COM
positions are available), its :class:`slipjax.Params` and its terrain, and write a PNG.

The continuous COM motion is rebuilt from the records: flight arcs are ballistic and
exact (from apex 0 to the first touchdown, and from each liftoff to the next
touchdown); stance is the saved stance states (``stance_t``, ``stance_xy``,
``stance_v``: the integrator's accepted RK4 states and located events, as they
were computed). A run that failed is drawn up to its last recorded state, with the
failure marked.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.gridspec import GridSpec

from ..model import records
from ..results import report
from ..results.metrics import apex_errors
from ..model.params import Params
from ..model.terrain import Terrain, height_np
from .common import (BAND_COLOR, COM_COLOR, FAIL_COLOR, GROUND_COLOR, STANCE_COLOR, draw_ground, inch_grid,
                      legend_above, mark_failure, run_title, save_figure, spring_xy)


class Trajectory(NamedTuple):
    """The rebuilt COM motion of one run, as pieces (one array per piece).

    ``pieces`` is a list of dicts with arrays ``t, x, y, vx, vy`` [s, m, m/s], the ``phase``
    (``'flight'``, ``'stance'``, or ``'failed'`` for the ballistic arc after a failure),
    the ``cycle`` (stride number n: descent from apex n-1, stance n, ascent to apex n)
    and ``href``, the foothold height of stance n (the phase portrait plots
    ``y - href``, the height that apex n is measured by). ``end`` is the last recorded
    state ``(t, x, y)`` and ``failed`` whether the run failed.
    """

    pieces: list
    end: tuple
    failed: bool


# ------------------------------------------------------------------ the rebuilt motion

def _flight(t0, x0, y0, vx, vy0, t1, g, n=30):
    """The ballistic arc from ``(t0, x0, y0)`` with velocity ``(vx, vy0)`` to ``t1``, at
    ``n`` times, as a piece (arrays ``t, x, y, vx, vy``)."""
    t = np.linspace(t0, t1, max(2, n))
    s = t - t0
    return dict(t=t, x=x0 + vx * s, y=y0 + vy0 * s - 0.5 * g * s * s, vx=np.full_like(t, vx),
                vy=vy0 - g * s)


def _fall_arc(t0, x0, y0, vx, vy0, g, terrain: Terrain, r0: float, t_max: float = 2.0):
    """The ballistic arc after a failure in flight, up to where the fall guard trips
    (COM less than ``0.2 r0`` above the ground under it) or ``t_max`` seconds."""
    p = _flight(t0, x0, y0, vx, vy0, t0 + t_max, g, 800)
    clear = p["y"] - height_np(terrain, p["x"])
    low = np.nonzero(clear < 0.2 * r0)[0]
    stop = int(low[0]) + 1 if low.size else p["t"].size
    stop = max(stop, 2)
    return {k: v[:stop] for k, v in p.items()}


def _last(p) -> tuple:
    """The last state ``(t, x, y)`` of a piece."""
    return float(p["t"][-1]), float(p["x"][-1]), float(p["y"][-1])


def _stance_states(rec, i: int, cap: int):
    """The saved stance states ``(t, xy, v)`` of stance ``i + 1`` (the touchdown state
    alone when none was saved; an event state saved twice is kept once)."""
    m = min(int(rec.stance_n[i]), cap)
    t = np.asarray(rec.stance_t[i, :m], dtype=float)
    xy = np.asarray(rec.stance_xy[i, :m], dtype=float)
    v = np.asarray(rec.stance_v[i, :m], dtype=float)
    if m == 0:  # touchdown reached but nothing saved: the touchdown state alone
        t = np.asarray([float(rec.td_t[i])])
        xy = np.asarray([[float(rec.td_x[i]), float(rec.td_y[i])]])
        v = np.asarray([[float(rec.td_vx[i]), float(rec.td_vy[i])]])
    keep = np.concatenate([[True], np.diff(t) > 1e-12])  # an event state saved twice
    return t[keep], xy[keep], v[keep]


def trajectory(rec, params: Params, *, terrain: Terrain | None = None) -> Trajectory:
    """Rebuild the COM motion of one run from its records (see the module docstring).

    Pieces follow the strides: stride n is its descent from apex n-1, stance n and its
    ascent to apex n, all with ``href`` the foothold of stance n and ``cycle = n``. If the
    run failed in flight (``fall``, ``no_touchdown`` before touchdown; ``fall``,
    ``no_apex`` after liftoff) and ``terrain`` is given, the ballistic arc after the last
    recorded state is added as a piece of phase ``'failed'``, up to where the fall guard
    (COM less than 0.2 r0 above the ground) trips.

    Stance is the recorded states ``stance_t``, ``stance_xy``, ``stance_v`` (when the
    buffer overflowed, its last slot holds the newest state, so the piece ends at the
    true last state).
    """
    if not hasattr(rec, "stance_t") or np.shape(rec.stance_xy)[1] < 2 or np.ndim(rec.status):
        raise ValueError("plots need the records of one run with SimConfig(save_stance >= 2)")
    g, r0 = float(params.g), float(params.r0)
    reached = np.asarray(rec.reached)
    failed = int(rec.status) != 0
    status = records.status_name(rec.status)
    cap = int(np.shape(rec.stance_xy)[1])
    pieces = []
    end = (float(rec.apex_t[0]), float(rec.apex_x[0]), float(rec.apex_y[0]))
    for i in range(reached.shape[0]):
        n, r = i + 1, int(reached[i])
        a = dict(t0=float(rec.apex_t[i]), x0=float(rec.apex_x[i]), y0=float(rec.apex_y[i]),
                 vx=float(rec.apex_vx[i]), vy0=0.0)
        if r < records.REACHED_TD:  # failed in the descent (or stubbed at the apex)
            if terrain is not None and status in ("fall", "no_touchdown"):
                p = _fall_arc(**a, g=g, terrain=terrain, r0=r0)
                pieces.append(dict(p, phase="failed", cycle=n, href=float(rec.apex_href[i])))
                end = _last(p)
            break
        href = float(rec.foot_y[i])
        p = _flight(**a, t1=float(rec.td_t[i]), g=g)
        pieces.append(dict(p, phase="flight", cycle=n, href=href))
        t, xy, v = _stance_states(rec, i, cap)
        pieces.append(dict(t=t, x=xy[:, 0], y=xy[:, 1], vx=v[:, 0], vy=v[:, 1], phase="stance",
                           cycle=n, href=href))
        end = (float(t[-1]), float(xy[-1, 0]), float(xy[-1, 1]))
        if r < records.REACHED_LO:
            break
        lo = dict(t0=float(rec.lo_t[i]), x0=float(rec.lo_x[i]), y0=float(rec.lo_y[i]),
                  vx=float(rec.lo_vx[i]), vy0=float(rec.lo_vy[i]))
        if r < records.REACHED_APEX:
            if terrain is not None and status in ("fall", "no_apex"):
                p = _fall_arc(**lo, g=g, terrain=terrain, r0=r0)
                pieces.append(dict(p, phase="failed", cycle=n, href=href))
                end = _last(p)
            else:
                end = (lo["t0"], lo["x0"], lo["y0"])
            break
        p = _flight(**lo, t1=float(rec.apex_t[n]), g=g, n=25)
        pieces.append(dict(p, phase="flight", cycle=n, href=href))
        end = (float(rec.apex_t[n]), float(rec.apex_x[n]), float(rec.apex_y[n]))
    return Trajectory(pieces, end, failed)


def apex_piece(rec) -> dict:
    """A one-point flight piece at apex 0 (drawn for a run without any piece)."""
    piece = {k: np.asarray([float(getattr(rec, "apex_" + k)[0])]) for k in ("t", "x", "y", "vx")}
    return dict(piece, vy=np.zeros(1), phase="flight", cycle=1, href=float(rec.apex_href[0]))


def _style(phase: str):
    """Line style of a piece of the COM path: flight blue, stance orange, failed dashed red."""
    if phase == "stance":
        return dict(color=STANCE_COLOR, lw=1.6)
    if phase == "failed":
        return dict(color=FAIL_COLOR, lw=1.3, ls="--")
    return dict(color=COM_COLOR, lw=1.2)


def _paths(ax, pieces, fx, fy, labels=None, **kw):
    """The ``pieces`` of a COM path on ``ax``: one line per phase, in the order the phases
    first appear (NaN between a phase's pieces; a line per piece took a good part of a
    figure's time), styled by :func:`_style` and ``kw``; ``fx(p)``, ``fy(p)`` give a
    piece's coordinates, ``labels`` a phase's label."""
    for phase in dict.fromkeys(p["phase"] for p in pieces):
        mine = [p for p in pieces if p["phase"] == phase]
        x = np.concatenate([np.append(np.asarray(fx(p), float), np.nan) for p in mine])
        y = np.concatenate([np.append(np.asarray(fy(p), float), np.nan) for p in mine])
        ax.plot(x, y, label=(labels or {}).get(phase), **dict(_style(phase), **kw))


# ------------------------------------------------------------------ the results figure

def paper_figure(rec, params: Params, terrain: Terrain, path: str, *,
                 scenario: str | None = None, tol: float = report.TOL) -> str:
    """The results figure of the paper (as Figs. 11, 13, 15), written to ``path`` (PNG).

    (a) COM trajectory over the terrain, with the desired apex height ``y_des`` above
    the ground, and the horizontal speed with ``xd_des``; abscissa ``x`` [m], or time
    [s] when the robot hops in place (``xd_des = 0``). (b) Phase portrait: COM height
    above the foothold of each stride against ``vy``, coloured by stride. (c) Apex-height
    error and (d) speed error [%] per apex, with the +-``tol`` band. Returns ``path``.
    """
    tr = trajectory(rec, params, terrain=terrain)
    pieces = tr.pieces or [apex_piece(rec)]
    xs = np.concatenate([p["x"] for p in pieces])
    by_time = float(params.xd_des) == 0.0 and float(np.ptp(xs)) < 1.0  # hopping in place
    key = "t" if by_time else "x"
    a_lo = min(float(p[key].min()) for p in pieces)
    a_hi = max(float(p[key].max()) for p in pieces)
    pad = 0.02 * max(a_hi - a_lo, 0.05)
    span = (a_lo - pad, a_hi + pad)

    size = (14, 9.5)
    fig = plt.figure(figsize=size)
    gs = GridSpec(3, 3, figure=fig, height_ratios=[1.35, 0.9, 1.25],
                  **inch_grid(size, 3, 3, left=0.75, right=0.15, bottom=0.55, top=0.62, hgap=0.7, wgap=1.2))
    ax_y = fig.add_subplot(gs[0, :])
    ax_v = fig.add_subplot(gs[1, :], sharex=ax_y)
    ax_p, ax_h, ax_e = [fig.add_subplot(gs[2, j]) for j in range(3)]
    fig.suptitle(run_title(params, scenario), fontsize=12)
    _height_panel(ax_y, rec, params, terrain, tr, pieces, by_time, span)
    _speed_panel(ax_v, rec, params, pieces, by_time, span)
    _phase_portrait(fig, ax_p, params, pieces)
    _error_panels(ax_h, ax_e, rec, params, tol)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _height_panel(ax, rec, params, terrain, tr, pieces, by_time, span):
    """(a), top: the COM height over the ground and the desired apex height, the apexes
    and the failure, against ``x`` or (``by_time``) ``t`` over ``span``."""
    key = "t" if by_time else "x"
    ys = np.concatenate([p["y"] for p in pieces])
    floor, top = _ground_and_target(ax, terrain, params, span, float(ys.min()), by_time)
    _paths(ax, pieces, lambda p: p[key], lambda p: p["y"], zorder=3,
           labels=dict(flight="flight", stance="stance", failed="ballistic after failure"))
    valid = records.apex_valid(rec)
    apex_k = np.asarray(rec.apex_t if by_time else rec.apex_x)
    ax.plot(apex_k[valid], np.asarray(rec.apex_y)[valid], "v", color="k", ms=4, label="apex",
            zorder=4)
    if tr.failed:
        te, xe, ye = tr.end
        mark_failure(ax, te if by_time else xe, ye,
                      f"{records.status_name(rec.status)} (stride {int(rec.fail_stride)})")
    ax.set_ylim(floor, max(float(ys.max()), top) + 0.06)
    ax.set_ylabel("COM height y [m]")
    ax.set_title("(a) COM trajectory and horizontal velocity", fontsize=10, loc="left")
    legend_above(ax)
    ax.grid(alpha=0.3)


def _ground_and_target(ax, terrain, params, span, y_min, by_time):
    """The ground under panel (a) and the desired apex height ``y_des`` above it (one level
    above the ground at ``x0`` when hopping in place); returns ``(floor, top)``: the lower
    limit of the axes and the highest desired apex [m]."""
    y_des = float(params.y_des)
    if by_time:
        h0 = float(height_np(terrain, np.asarray(float(params.x0))))
        floor = min(h0, y_min) - 0.06
        ax.axhspan(floor, h0, color=GROUND_COLOR, alpha=0.35, lw=0)
        ax.axhline(h0, color=GROUND_COLOR, lw=1.5, label="terrain h(x0)")
        ax.axhline(h0 + y_des, color="k", ls="--", lw=1,
                   label=f"y_des = {y_des:.2f} m above ground")
        return floor, h0 + y_des
    tx = np.linspace(span[0], span[1], 1200)
    th = height_np(terrain, tx)
    floor = min(float(th.min()), y_min) - 0.12
    draw_ground(ax, terrain, span[0], span[1], floor)
    ax.plot(tx, th + y_des, color="k", ls="--", lw=1, label=f"terrain + y_des ({y_des:.2f} m)")
    return floor, float(np.max(th + y_des))


def _speed_panel(ax, rec, params, pieces, by_time, span):
    """(a), bottom: the horizontal velocity with ``xd_des`` and the apex speeds."""
    key = "t" if by_time else "x"
    xd_des = float(params.xd_des)
    _paths(ax, pieces, lambda p: p[key], lambda p: p["vx"], zorder=3)
    valid = records.apex_valid(rec)
    apex_k = np.asarray(rec.apex_t if by_time else rec.apex_x)
    ax.axhline(xd_des, color="k", ls="--", lw=1, label=f"xd_des = {xd_des:.2f} m/s")
    ax.plot(apex_k[valid], np.asarray(rec.apex_vx)[valid], "v", color="k", ms=4, zorder=4,
            label="apex speed")
    vxs = np.concatenate([p["vx"] for p in pieces])
    v_lo, v_hi = min(float(vxs.min()), xd_des), max(float(vxs.max()), xd_des)
    width = max(v_hi - v_lo, 0.2)
    mid = 0.5 * (v_lo + v_hi)
    ax.set_ylim(mid - 0.6 * width, mid + 0.6 * width)
    ax.set_ylabel("horizontal velocity vx [m/s]")
    ax.set_xlabel("time t [s]" if by_time else "horizontal position x [m]")
    ax.set_xlim(*span)
    legend_above(ax)
    ax.grid(alpha=0.3)


def _phase_portrait(fig, ax, params, pieces):
    """(b): COM height above the foothold of each stride against ``vy``, coloured by stride."""
    y_des = float(params.y_des)
    n_cyc = max(int(p["cycle"]) for p in pieces)
    cmap = plt.get_cmap("viridis")
    norm = plt.Normalize(1, max(n_cyc, 2))
    lines = [p for p in pieces if p["phase"] != "failed"]  # coloured by stride: one collection
    ax.add_collection(LineCollection([np.column_stack((p["vy"], p["y"] - p["href"])) for p in lines],
                                     colors=[cmap(norm(p["cycle"])) for p in lines], linewidths=1.1))
    _paths(ax, [p for p in pieces if p["phase"] == "failed"], lambda p: p["vy"], lambda p: p["y"] - p["href"],
           lw=1.1)
    ax.autoscale_view()
    ax.axhline(y_des, color="k", ls="--", lw=1, label=f"y_des = {y_des:.2f} m")
    ax.axhline(float(params.r0), color="grey", ls=":", lw=1,
               label=f"r0 = {float(params.r0):.2f} m")
    ax.axvline(0.0, color="k", lw=0.6)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=norm)
    fig.colorbar(sm, ax=ax, label="stride n", fraction=0.05, pad=0.02)
    ax.set_xlabel("vertical velocity vy [m/s]")
    ax.set_ylabel("COM height above foothold [m]")
    ax.set_title("(b) phase portrait", fontsize=10, loc="left")
    ax.legend(fontsize=8, loc="center")
    ax.grid(alpha=0.3)


def _error_panels(ax_h, ax_e, rec, params, tol):
    """(c) apex-height error and (d) speed error (or speed / sqrt(g r0) when hopping)."""
    valid = records.apex_valid(rec)
    e_h, e_v = (np.asarray(e) for e in apex_errors(rec, params)[:2])
    n = np.arange(valid.shape[-1])
    fail = int(rec.fail_stride)
    status = records.status_name(rec.status)
    _error_panel(ax_h, n, e_h, valid, tol, "e_h",
                 "(c) apex height error (y - href - y_des) / y_des", fail, status)
    if float(params.xd_des) > 0:
        what = "(d) horizontal velocity error (vx - xd_des) / xd_des"
    else:
        what = "(d) horizontal velocity vx / sqrt(g r0) (xd_des = 0)"
    _error_panel(ax_e, n, e_v, valid, tol, "e_v", what, fail, status)


def _error_panel(ax, n, err, valid, tol, label, title, fail_stride, status):
    """One error panel: ``err`` [fraction] in % per apex ``n``, the +-``tol`` band and the
    stride of a failure."""
    ax.axhspan(-100 * tol, 100 * tol, color=BAND_COLOR, alpha=0.15, lw=0,
               label=f"\u00b1{100 * tol:g} % band")
    ax.axhline(0.0, color="k", lw=0.8)
    for s in (-1, 1):
        ax.axhline(s * 100 * tol, color=BAND_COLOR, lw=0.8, ls="--")
    ms = 3.5 if n[-1] <= 40 else 2.0
    ax.plot(n[valid], 100 * err[valid], "o-", color=COM_COLOR, ms=ms, lw=1.2, label=label)
    if fail_stride:
        ax.axvline(fail_stride, color=FAIL_COLOR, ls=":", lw=1.2)
        ax.text(fail_stride, 0.97, f" {status}\n stride {fail_stride}", color=FAIL_COLOR,
                transform=ax.get_xaxis_transform(), va="top", fontsize=8)
    ax.set_xlabel("apex n (after stride n)")
    ax.set_ylabel("error [%]")
    ax.set_title(title, fontsize=10, loc="left")
    ax.set_xlim(-0.5, max(n[-1], 1) + 0.5)
    lim = max(3 * 100 * tol, 1.15 * np.max(np.abs(100 * err[valid]), initial=0.0))
    ax.set_ylim(-lim, lim)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")


# ------------------------------------------------------------------ the motion sequence

#: Colours of the key frames of the motion sequence.
_FRAME_COLORS = {"apex": "#444444", "td": "#1f77b4", "bottom": "#d62728", "lo": "#2ca02c"}


def _snapshots(rec):
    """Key frames per stride: (t, x, y, foot or None, theta, kind). Flight legs hang at
    rest length: after liftoff at the liftoff angle, after an apex at the next angle."""
    frames = []
    reached = np.asarray(rec.reached)
    n = reached.shape[0]
    th0 = float(rec.theta_td[0]) if n else 0.0
    frames.append((float(rec.apex_t[0]), float(rec.apex_x[0]), float(rec.apex_y[0]), None, th0,
                   "apex"))
    for i in range(n):
        r = int(reached[i])
        if r >= records.REACHED_TD:
            foot = (float(rec.foot_x[i]), float(rec.foot_y[i]))
            frames.append((float(rec.td_t[i]), float(rec.td_x[i]), float(rec.td_y[i]), foot, 0.0,
                           "td"))
            if r >= records.REACHED_BOTTOM:
                cap = np.shape(rec.stance_xy)[1]
                xy = np.asarray(rec.stance_xy[i, : min(int(rec.stance_n[i]), cap)])
                rr = np.hypot(xy[:, 0] - foot[0], xy[:, 1] - foot[1])
                j = int(np.argmin(rr))
                frames.append((float(rec.bottom_t[i]), float(xy[j, 0]), float(xy[j, 1]), foot, 0.0,
                               "bottom"))
            if r >= records.REACHED_LO:
                frames.append((float(rec.lo_t[i]), float(rec.lo_x[i]), float(rec.lo_y[i]), foot,
                               0.0, "lo"))
        if r >= records.REACHED_APEX:
            nxt = i + 1 < n and bool(records.stride_alive(rec)[i + 1])
            th = float(rec.theta_td[i + 1]) if nxt else float(rec.lo_theta[i])
            frames.append((float(rec.apex_t[i + 1]), float(rec.apex_x[i + 1]),
                           float(rec.apex_y[i + 1]), None, th, "apex"))
        else:
            break
    return frames


def motion_sequence(rec, params: Params, terrain: Terrain, path: str, *,
                    scenario: str | None = None, max_rows: int = 6, row_length: float = 9.0,
                    hop_strides: int = 8) -> str:
    """Stick-figure motion sequence (as Figs. 10, 12, 14), written to ``path`` (PNG).

    Body, leg (link + spring + toe) and ground at every touchdown, bottom, liftoff and
    apex (in flight the massless leg is drawn at rest length: at the liftoff angle until
    the apex, then at the next touchdown angle), over the COM path (flight blue, stance
    orange, the arc after a failure dashed red). Equal scales on both axes. The run is cut
    into rows of about ``row_length`` metres (at most ``max_rows`` rows; longer runs get
    longer rows, and only the first ``1.5 max_rows row_length`` metres are shown). When
    the robot hops in place (``xd_des = 0``), the frames of the first
    ``hop_strides`` strides are instead spread out in time as a film strip. Returns ``path``.
    """
    tr = trajectory(rec, params, terrain=terrain)
    frames, pieces, r0 = _snapshots(rec), tr.pieces, float(params.r0)
    x0 = float(rec.apex_x[0])
    xs = np.concatenate([p["x"] for p in pieces]) if pieces else np.array([x0])
    hop = float(params.xd_des) == 0.0 and float(np.ptp(xs)) < 1.0
    if hop:
        frames, pieces, shift, rows = _film_strip(rec, tr, frames, r0, hop_strides)
        xlabel = (f"frames of the first {hop_strides} hops, spread out in time "
                  "(the robot stays in place)")
    else:
        shift = _no_shift
        rows, xlabel = _rows_along_x(xs, r0, max_rows, row_length)
    drawn = [dict(p, x=p["x"] + shift(p["t"])) for p in pieces]  # where each piece is drawn
    path_x = np.concatenate([p["x"] for p in drawn]) if drawn else np.array([x0])
    path_y = np.concatenate([p["y"] for p in pieces]) if pieces else \
        np.array([float(rec.apex_y[0])])
    ground_x = np.array([x0]) if hop else None
    windows = [_row_window(a, b, path_x, path_y, terrain, r0, ground_x) for a, b in rows]
    width = rows[0][1] - rows[0][0]
    heights = [hi - lo for lo, hi in windows]
    fig_w = 15.0
    scale = fig_w * 0.9 / width  # inches per metre: equal aspect
    # room for the title, each row's x ticks, the x label and the legend (inches)
    top, gap, bottom = 0.4, 0.4, 0.8
    fig_h = sum(heights) * scale + top + gap * (len(rows) - 1) + bottom
    fig, axes = plt.subplots(len(rows), 1, figsize=(fig_w, fig_h), squeeze=False, gridspec_kw=dict(
        height_ratios=heights, **inch_grid((fig_w, fig_h), len(rows), 1, left=0.6, right=0.15, bottom=bottom,
                                           top=top, hgap=gap)))
    axes = axes[:, 0]
    failure = None
    if tr.failed:
        failure = (*tr.end, f"{records.status_name(rec.status)} (stride {int(rec.fail_stride)})")

    for ax, (a, b), (lo, hi) in zip(axes, rows, windows):
        _row_ground(ax, terrain, a, b, lo, x0 if hop else None)
        near = [p for p in drawn  # those that reach into the row (the others are clipped away)
                if p["x"].size and p["x"].max() >= a - r0 and p["x"].min() <= b + r0]
        _paths(ax, near, lambda p: p["x"], lambda p: p["y"], alpha=0.75, zorder=3, lw=0.9)
        _row_frames(ax, frames, shift, a, b, r0, failure)
        ax.set_xlim(a, a + width)
        ax.set_ylim(lo, hi)
        ax.set_aspect("equal")
        ax.set_ylabel("y [m]")
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.2)
    axes[-1].set_xlabel(xlabel)
    if hop:
        axes[-1].set_xticks([])
    axes[0].set_title("Motion sequence. " + run_title(params, scenario), fontsize=10, loc="left")
    handles = _sequence_handles(any(p["phase"] == "failed" for p in pieces))
    fig.legend(handles=handles, fontsize=8, loc="lower center", ncol=len(handles), frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _no_shift(t):
    """No sideways shift (a run along x)."""
    return 0.0 * np.asarray(t, float)


def _film_strip(rec, tr, frames, r0, hop_strides):
    """Hopping in place: the frames and pieces of the first ``hop_strides`` strides, the
    sideways shift [m] as a function of time that spreads them out (about 0.4 ``r0``
    between successive frames), and the one row that holds them."""
    t_end = float(rec.apex_t[min(hop_strides, int(records.last_apex(rec)))])
    t_end = t_end if t_end > 0 else tr.end[0]
    frames = [f for f in frames if f[0] <= t_end + 1e-9]
    pieces = [dict(p, **{k: p[k][p["t"] <= t_end + 1e-9] for k in ("t", "x", "y", "vx", "vy")})
              for p in tr.pieces if p["t"][0] <= t_end + 1e-9]
    t0 = float(rec.apex_t[0])
    step = float(np.median(np.diff([f[0] for f in frames]))) if len(frames) > 1 else 1.0
    shift_v = 0.4 * r0 / max(step, 1e-3)

    def shift(t):
        return shift_v * (np.asarray(t, float) - t0)

    x0 = float(rec.apex_x[0])
    rows = [(x0 - 0.7 * r0, x0 + shift_v * max(t_end - t0, 0.0) + 0.7 * r0)]
    return frames, pieces, shift, rows


def _rows_along_x(xs, r0, max_rows, row_length):
    """The rows ``(x_lo, x_hi)`` [m] of a run whose COM path covers ``xs``: about
    ``row_length`` metres each, at most ``max_rows``, over at most the first
    ``1.5 max_rows row_length`` metres; and the label of the x axis."""
    x_lo, x_hi = float(xs.min()) - 0.6 * r0, float(xs.max()) + 0.6 * r0
    longest = 1.5 * max_rows * row_length  # beyond this the figures get too small
    clipped = x_hi - x_lo > longest
    x_hi = min(x_hi, x_lo + longest)
    n_rows = int(min(max_rows, max(1, round((x_hi - x_lo) / row_length))))
    length = max((x_hi - x_lo) / n_rows, 4.0 * r0)
    rows = [(x_lo + k * length, x_lo + (k + 1) * length) for k in range(n_rows)]
    note = f" (the first {x_hi - x_lo:.0f} m of the run)" if clipped else ""
    return rows, "x [m]" + note


def _row_window(a, b, path_x, path_y, terrain, r0, ground_x=None):
    """The vertical limits ``(lo, hi)`` [m] of the row from ``a`` to ``b``: the drawn COM
    path in it, the ground under it (at ``ground_x`` if given) and a leg length above."""
    m = (path_x >= a) & (path_x <= b)
    gx = np.linspace(a, b, 300) if ground_x is None else ground_x
    g_lo = float(np.min(height_np(terrain, gx)))
    y_top = float(path_y[m].max()) if m.any() else float(np.max(path_y))
    y_bot = float(path_y[m].min()) if m.any() else float(np.min(path_y))
    return min(g_lo, y_bot) - 0.12, max(y_top, g_lo + r0) + 0.1


def _row_ground(ax, terrain, a, b, lo, x_hop=None):
    """The ground of a row: the terrain profile, or the level at ``x_hop`` for a film strip."""
    if x_hop is None:
        draw_ground(ax, terrain, a, b, lo)
        return
    h0 = float(height_np(terrain, np.asarray(x_hop)))
    ax.axhspan(lo, h0, color=GROUND_COLOR, alpha=0.35, lw=0)
    ax.axhline(h0, color=GROUND_COLOR, lw=1.5)


def _row_frames(ax, frames, shift, a, b, r0, failure=None):
    """The body and leg of each key frame within a leg length of the row from ``a`` to
    ``b``, and the ``failure`` mark ``(t, x, y, text)`` if there. The legs, toes and bodies
    of a row are one artist each (one per frame took about half the figure's time)."""
    legs, toes, bodies, colors, widths = [], [], [], [], []
    for (t, x, y, foot, th, kind) in frames:
        xd = x + float(shift(t))
        if not (a - r0 <= xd <= b + r0):
            continue
        if foot is None:
            toe = (xd + r0 * math.sin(th), y - r0 * math.cos(th))
        else:
            toe = (foot[0] + float(shift(t)), foot[1])
        legs.append(spring_xy((xd, y), toe))
        toes.append(legs[-1][-1])
        bodies.append((xd, y))
        colors.append(_FRAME_COLORS[kind])
        widths.append(1.2 if foot is None else 1.6)
    if legs:
        ax.add_collection(LineCollection(legs, colors=colors, linewidths=widths, zorder=4,
                                         joinstyle="round"), autolim=False)
        toes = np.asarray(toes)
        ax.scatter(toes[:, 0], toes[:, 1], s=9, c=colors, zorder=4, linewidths=0)
        ax.add_collection(PatchCollection([plt.Circle(c, 0.07 * r0) for c in bodies],
                                          facecolors=colors, edgecolors=colors, zorder=5),
                          autolim=False)
    if failure is not None:
        te, xe, ye, text = failure
        xd = xe + float(shift(te))
        if a - r0 <= xd <= b + r0:
            mark_failure(ax, xd, ye, text)


def _sequence_handles(failed: bool):
    """Legend entries of the motion sequence (with the arc after a failure if ``failed``)."""
    handles = [plt.Line2D([], [], marker="o", ls="-", color=_FRAME_COLORS[k], label=lab)
               for k, lab in (("apex", "apex"), ("td", "touchdown"), ("bottom", "bottom"),
                              ("lo", "liftoff"))]
    handles += [plt.Line2D([], [], color=COM_COLOR, label="COM path: flight"),
                plt.Line2D([], [], color=STANCE_COLOR, label="stance")]
    if failed:
        handles.append(plt.Line2D([], [], color=FAIL_COLOR, ls="--", label="after failure"))
    return handles
