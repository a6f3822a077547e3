"""Figures of a run: the paper-style results figure and the motion sequence.

The only module of slipjax that imports matplotlib (with the non-interactive Agg
backend). Functions take the NumPy :class:`slipjax.Records` of ONE run (as returned by
:func:`slipjax.run` with ``SimConfig(save_stance=K)``, ``K > 0``, so that stance COM
positions are available), its :class:`slipjax.Params` and its terrain, and write a PNG.

The continuous COM motion is rebuilt from the records: flight arcs are ballistic and
exact (from apex 0 to the first touchdown, and from each liftoff to the next
touchdown); stance is the saved COM positions, whose times are rebuilt from the event
times and the step ``dt`` (RK4 steps of ``dt`` between located events), and whose
velocities are their (second-order, non-uniform) time differences with the exact
touchdown and liftoff velocities at the ends. A run that failed is drawn up to its last
recorded state, with the failure marked.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.gridspec import GridSpec  # noqa: E402

from . import report  # noqa: E402
from .params import CONTROLLERS, STRATEGIES, Params  # noqa: E402
from .terrain import Terrain, height_np  # noqa: E402

DEFAULT_DT = 5e-3  # SimConfig's default stance step [s]
FAIL_COLOR = "#d62728"
COM_COLOR = "#1f4e9c"
STANCE_COLOR = "#e07b00"
GROUND_COLOR = "#8c7a5b"
BAND_COLOR = "#2ca02c"


class Trajectory(NamedTuple):
    """The rebuilt COM motion of one run, as pieces (one array per piece).

    ``pieces`` is a list of dicts with arrays ``t, x, y, vx, vy`` [s, m, m/s], the ``phase``
    (``'flight'`` or ``'stance'``), the ``cycle`` number (0 for the first descent, ``n``
    for stance n and the flight after it) and ``href``, the foothold height the piece
    belongs to (the phase portrait plots ``y - href``). ``end`` is the last recorded
    state ``(t, x, y)`` and ``failed`` whether the run failed.
    """

    pieces: list
    end: tuple
    failed: bool


def _flight(t0, x0, y0, vx, vy0, t1, g, n=40):
    t = np.linspace(t0, t1, max(2, n))
    s = t - t0
    return dict(t=t, x=x0 + vx * s, y=y0 + vy0 * s - 0.5 * g * s * s, vx=np.full_like(t, vx),
                vy=vy0 - g * s)


def stance_times(rec, i: int, n: int, dt: float) -> np.ndarray:
    """Times [s] of the ``n`` saved COM positions of stance ``i`` (0-based stride index).

    The integrator saves the touchdown state, every accepted RK4 step of ``dt``, and the
    states at the located events (BOTTOM, the end of a RIC impulse, LIFTOFF), restarting
    the step grid at each event. If the rebuilt count does not match ``n`` the samples
    are spread uniformly between touchdown and liftoff instead.
    """
    reached = int(rec.reached[i])
    t_td = float(rec.td_t[i])
    events = [t_td]
    if reached >= report.REACHED_BOTTOM:
        events.append(float(rec.bottom_t[i]))
    t_lo = float(rec.lo_t[i]) if reached >= report.REACHED_LO else None
    ric = float(rec.ric_end_t[i])
    if t_lo is not None and events[-1] + 1e-12 < ric < t_lo - 1e-12:
        events.append(ric)
    if t_lo is not None:
        events.append(t_lo)
    times = [events[0]]
    for a, b in zip(events[:-1], events[1:]):
        j = 1
        while a + j * dt < b - 1e-12 * max(1.0, abs(b)):
            times.append(a + j * dt)
            j += 1
        times.append(b)
    if t_lo is None:  # an unfinished stance: the grid continues after the last event
        j = 1
        while len(times) < n:
            times.append(events[-1] + j * dt)
            j += 1
    times = np.asarray(times)
    cap = int(np.shape(rec.stance_xy)[1])
    if len(times) == n or (n > cap and len(times) == int(rec.stance_n[i])):
        if n > cap:  # the buffer was full: its last slot holds the newest state
            times = np.concatenate([times[: cap - 1], times[-1:]])
        return times[:n]
    t_end = t_lo if t_lo is not None else t_td + dt * (n - 1)
    return np.linspace(t_td, t_end, n)


def trajectory(rec, params: Params, dt: float = DEFAULT_DT) -> Trajectory:
    """Rebuild the COM motion of one run from its records (see the module docstring)."""
    if not hasattr(rec, "stance_xy") or np.shape(rec.stance_xy)[1] < 2 or np.ndim(rec.status):
        raise ValueError("plots need the records of one run with SimConfig(save_stance >= 2)")
    g = float(params.g)
    reached = np.asarray(rec.reached)
    n_strides = reached.shape[0]
    failed = int(rec.status) != 0
    pieces = []
    a_t, a_x, a_y, a_vx = (float(rec.apex_t[0]), float(rec.apex_x[0]), float(rec.apex_y[0]),
                           float(rec.apex_vx[0]))
    end = (a_t, a_x, a_y)
    # flight from the previous liftoff (or apex 0) to the next touchdown
    fl = dict(t0=a_t, x0=a_x, y0=a_y, vx=a_vx, vy0=0.0)
    href = float(rec.apex_href[0])
    for i in range(n_strides):
        r = int(reached[i])
        if r >= report.REACHED_TD:
            p = _flight(fl["t0"], fl["x0"], fl["y0"], fl["vx"], fl["vy0"], float(rec.td_t[i]), g)
            pieces.append(dict(p, phase="flight", cycle=i, href=href))
            n = int(rec.stance_n[i])
            cap = int(np.shape(rec.stance_xy)[1])
            xy = np.asarray(rec.stance_xy[i, : min(n, cap)], dtype=float)
            t = stance_times(rec, i, xy.shape[0], dt)
            keep = np.concatenate([[True], np.diff(t) > 1e-12])
            t, xy = t[keep], xy[keep]
            if t.size >= 2:
                vx = np.gradient(xy[:, 0], t, edge_order=1)
                vy = np.gradient(xy[:, 1], t, edge_order=1)
            else:
                vx, vy = np.zeros(t.size), np.zeros(t.size)
            vx[0], vy[0] = float(rec.td_vx[i]), float(rec.td_vy[i])
            if r >= report.REACHED_LO:
                vx[-1], vy[-1] = float(rec.lo_vx[i]), float(rec.lo_vy[i])
            href = float(rec.foot_y[i])
            pieces.append(dict(t=t, x=xy[:, 0], y=xy[:, 1], vx=vx, vy=vy, phase="stance",
                               cycle=i + 1, href=href))
            end = (float(t[-1]), float(xy[-1, 0]), float(xy[-1, 1]))
        if r >= report.REACHED_LO:
            fl = dict(t0=float(rec.lo_t[i]), x0=float(rec.lo_x[i]), y0=float(rec.lo_y[i]),
                      vx=float(rec.lo_vx[i]), vy0=float(rec.lo_vy[i]))
            end = (fl["t0"], fl["x0"], fl["y0"])
        if r >= report.REACHED_APEX:
            end = (float(rec.apex_t[i + 1]), float(rec.apex_x[i + 1]), float(rec.apex_y[i + 1]))
        if r < report.REACHED_APEX:
            break
    last_apex = int(report.last_recorded_apex(rec))
    if not failed and n_strides > 0:  # the final ascent, liftoff N -> apex N
        p = _flight(fl["t0"], fl["x0"], fl["y0"], fl["vx"], fl["vy0"], float(rec.apex_t[-1]), g, 20)
        pieces.append(dict(p, phase="flight", cycle=n_strides, href=href))
    elif failed and last_apex >= 1 and reached[last_apex - 1] >= report.REACHED_APEX \
            and (last_apex >= n_strides or reached[last_apex] < report.REACHED_TD):
        # failed in the flight after apex `last_apex`: draw the ascent up to it
        p = _flight(fl["t0"], fl["x0"], fl["y0"], fl["vx"], fl["vy0"],
                    float(rec.apex_t[last_apex]), g, 20)
        pieces.append(dict(p, phase="flight", cycle=last_apex, href=href))
    return Trajectory(pieces, end, failed)


def _ground(ax, terrain: Terrain, x_lo: float, x_hi: float, y_floor: float):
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


def _title(params: Params, scenario: str | None) -> str:
    ctrl = CONTROLLERS[int(params.controller)]
    if ctrl == "fixed":
        how = f"fixed touchdown angle {float(params.theta_td):.3g} rad, no compensation"
    else:
        how = f"HFC, strategy {STRATEGIES[int(params.strategy)].upper()}"
    head = f"{scenario}: " if scenario else ""
    return (f"{head}{how}; y_des = {1000 * float(params.y_des):.0f} mm, "
            f"xd_des = {float(params.xd_des):.2f} m/s")


def _mark_failure(ax, x, y, text):
    ax.plot([x], [y], marker="X", color=FAIL_COLOR, ms=11, mec="white", zorder=6)
    ax.annotate(text, (x, y), xytext=(8, 8), textcoords="offset points", color=FAIL_COLOR,
                fontsize=9, fontweight="bold", zorder=6)


def _error_panel(ax, n, err, valid, tol, label, target, fail_stride, status):
    ax.axhspan(-100 * tol, 100 * tol, color=BAND_COLOR, alpha=0.15, lw=0,
               label=f"$\\pm${100 * tol:g} % band")
    ax.axhline(0.0, color="k", lw=0.8)
    for s in (-1, 1):
        ax.axhline(s * 100 * tol, color=BAND_COLOR, lw=0.8, ls="--")
    ax.plot(n[valid], 100 * err[valid], "o-", color=COM_COLOR, ms=3.5, lw=1.2, label=label)
    if fail_stride:
        ax.axvline(fail_stride, color=FAIL_COLOR, ls=":", lw=1.2)
        ax.text(fail_stride, 0.97, f" {status}\n stride {fail_stride}", color=FAIL_COLOR,
                transform=ax.get_xaxis_transform(), va="top", fontsize=8)
    ax.set_xlabel("apex n (after stride n)")
    ax.set_ylabel("error [%]")
    ax.set_title(target, fontsize=10)
    ax.set_xlim(-0.5, max(n[-1], 1) + 0.5)
    lim = max(3 * 100 * tol, 1.15 * np.max(np.abs(100 * err[valid]), initial=0.0))
    ax.set_ylim(-lim, lim)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")


def paper_figure(rec, params: Params, terrain: Terrain, path: str, *, dt: float = DEFAULT_DT,
                 scenario: str | None = None, tol: float = report.TOL) -> str:
    """The results figure of the paper (as Figs. 11, 13, 15), written to ``path`` (PNG).

    (a) COM trajectory over the terrain with the desired apex height above the ground,
    and the horizontal speed with ``xd_des``; abscissa ``x`` [m], or time [s] when the
    robot hops in place. (b) Phase portrait: COM height above the current foothold
    against ``vy``, coloured by cycle. (c) Apex-height error [%] and (d) speed error [%]
    per apex, with the +-``tol`` band. ``dt`` is the stance step of the run (to time the
    saved stance positions). Returns ``path``.
    """
    tr = trajectory(rec, params, dt)
    valid = report.apex_valid(rec)
    e_h, e_v = report.apex_errors(rec, params)
    n = np.arange(valid.shape[-1])
    fail = int(rec.fail_stride)
    status = report.status_name(rec.status)
    y_des, xd_des = float(params.y_des), float(params.xd_des)
    xs_all = np.concatenate([p["x"] for p in tr.pieces]) if tr.pieces else np.array([0.0])
    by_time = float(np.ptp(xs_all)) < 1.0  # hopping in place: plot against time
    key = "t" if by_time else "x"

    fig = plt.figure(figsize=(14, 9.5), constrained_layout=True)
    gs = GridSpec(3, 3, figure=fig, height_ratios=[1.35, 0.9, 1.25])
    ax_y = fig.add_subplot(gs[0, :])
    ax_v = fig.add_subplot(gs[1, :], sharex=ax_y)
    ax_p = fig.add_subplot(gs[2, 0])
    ax_h = fig.add_subplot(gs[2, 1])
    ax_e = fig.add_subplot(gs[2, 2])
    fig.suptitle(_title(params, scenario), fontsize=12)

    # (a) trajectory and speed
    a_lo = min(p[key].min() for p in tr.pieces) if tr.pieces else 0.0
    a_hi = max(p[key].max() for p in tr.pieces) if tr.pieces else 1.0
    pad = 0.02 * max(a_hi - a_lo, 1e-3)
    ys = np.concatenate([p["y"] for p in tr.pieces]) if tr.pieces else np.array([y_des])
    if by_time:
        h0 = float(height_np(terrain, np.asarray(float(params.x0))))
        ax_y.axhspan(min(h0, ys.min()) - 0.1, h0, color=GROUND_COLOR, alpha=0.35, lw=0)
        ax_y.axhline(h0, color=GROUND_COLOR, lw=1.5, label="terrain h(x0)")
        ax_y.axhline(h0 + y_des, color="k", ls="--", lw=1, label=f"y_des = {y_des:.2f} m above ground")
        floor = min(h0, ys.min()) - 0.05
    else:
        tx = np.linspace(a_lo - pad, a_hi + pad, 800)
        th = height_np(terrain, tx)
        floor = min(th.min(), ys.min()) - 0.12
        _ground(ax_y, terrain, a_lo - pad, a_hi + pad, floor)
        ax_y.plot(tx, th + y_des, color="k", ls="--", lw=1,
                  label=f"terrain + y_des ({y_des:.2f} m)")
    for i, p in enumerate(tr.pieces):
        st = p["phase"] == "stance"
        ax_y.plot(p[key], p["y"], color=STANCE_COLOR if st else COM_COLOR, lw=1.6 if st else 1.2,
                  label=("stance" if st else "flight") if i < 2 else None, zorder=3)
        ax_v.plot(p[key], p["vx"], color=STANCE_COLOR if st else COM_COLOR, lw=1.4, zorder=3)
    apex_k = np.asarray(rec.apex_t if by_time else rec.apex_x)
    ax_y.plot(apex_k[valid], np.asarray(rec.apex_y)[valid], "v", color="k", ms=4, label="apex",
              zorder=4)
    ax_v.axhline(xd_des, color="k", ls="--", lw=1, label=f"xd_des = {xd_des:.2f} m/s")
    ax_v.plot(apex_k[valid], np.asarray(rec.apex_vx)[valid], "v", color="k", ms=4, zorder=4,
              label="apex speed")
    if tr.failed:
        te, xe, ye = tr.end
        _mark_failure(ax_y, te if by_time else xe, ye, f"{status} (stride {fail})")
    ax_y.set_ylim(floor, max(ys.max(), float(np.max(height_np(terrain, xs_all))) + y_des) + 0.08)
    ax_y.set_ylabel("COM height y [m]")
    ax_y.set_title("(a) COM trajectory and horizontal velocity", fontsize=10, loc="left")
    ax_y.legend(fontsize=8, loc="upper right", ncol=5)
    ax_y.grid(alpha=0.3)
    ax_v.set_ylabel("horizontal velocity vx [m/s]")
    ax_v.set_xlabel("time t [s]" if by_time else "horizontal position x [m]")
    ax_v.set_xlim(a_lo - pad, a_hi + pad)
    ax_v.legend(fontsize=8, loc="upper right", ncol=2)
    ax_v.grid(alpha=0.3)

    # (b) phase portrait
    n_cyc = max((p["cycle"] for p in tr.pieces), default=0) + 1
    cmap = plt.get_cmap("viridis")
    for p in tr.pieces:
        c = cmap(p["cycle"] / max(n_cyc - 1, 1))
        ax_p.plot(p["vy"], p["y"] - p["href"], color=c, lw=1.1)
    ax_p.axhline(y_des, color="k", ls="--", lw=1, label=f"y_des = {y_des:.2f} m")
    ax_p.axhline(float(params.r0), color="grey", ls=":", lw=1, label=f"r0 = {float(params.r0):.2f} m")
    ax_p.axvline(0.0, color="k", lw=0.6)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, max(n_cyc - 1, 1)))
    fig.colorbar(sm, ax=ax_p, label="cycle (stride)", fraction=0.05, pad=0.02)
    ax_p.set_xlabel("vertical velocity vy [m/s]")
    ax_p.set_ylabel("COM height above foothold [m]")
    ax_p.set_title("(b) phase portrait", fontsize=10, loc="left")
    ax_p.legend(fontsize=8, loc="lower center")
    ax_p.grid(alpha=0.3)

    # (c), (d) errors
    _error_panel(ax_h, n, e_h, valid, tol, "e_h", "(c) apex height error "
                 f"(y - href - y_des) / y_des", fail, status)
    if xd_des > 0:
        what = "(d) horizontal velocity error (vx - xd_des) / xd_des"
    else:
        what = "(d) horizontal velocity vx / sqrt(g r0)"
    _error_panel(ax_e, n, e_v, valid, tol, "e_v", what, fail, status)
    for ax in (ax_h, ax_e):
        ax.title.set_horizontalalignment("left")
        ax.title.set_position((0.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _spring(ax, hip, foot, r0, color, lw=1.6, coils=6, width=0.035):
    """Draw a leg from ``hip`` to ``foot``: a rigid link, a zigzag spring, a toe."""
    hip, foot = np.asarray(hip, float), np.asarray(foot, float)
    d = foot - hip
    L = float(np.hypot(*d))
    if L < 1e-9:
        return
    u = d / L
    nrm = np.array([-u[1], u[0]])
    a, b = 0.30 * L, 0.85 * L  # the spring occupies this span along the leg
    pts = [hip, hip + a * u]
    m = 2 * coils
    for j in range(1, m):
        s = a + (b - a) * j / m
        pts.append(hip + s * u + (width if j % 2 else -width) * nrm)
    pts += [hip + b * u, foot]
    pts = np.asarray(pts)
    ax.plot(pts[:, 0], pts[:, 1], color=color, lw=lw, solid_joinstyle="round", zorder=4)
    ax.plot([foot[0]], [foot[1]], "o", color=color, ms=3, zorder=4)


def _snapshots(rec, params: Params):
    """Key frames per stride: (t, x, y, foot or None, theta, kind). Flight legs hang at
    rest length: after liftoff at the liftoff angle, after an apex at the next angle."""
    r0 = float(params.r0)
    frames = []
    reached = np.asarray(rec.reached)
    n = reached.shape[0]
    th0 = float(rec.theta_td[0]) if n else 0.0
    frames.append((float(rec.apex_t[0]), float(rec.apex_x[0]), float(rec.apex_y[0]), None, th0, "apex"))
    for i in range(n):
        r = int(reached[i])
        if r >= report.REACHED_TD:
            foot = (float(rec.foot_x[i]), float(rec.foot_y[i]))
            frames.append((float(rec.td_t[i]), float(rec.td_x[i]), float(rec.td_y[i]), foot, 0.0, "td"))
            if r >= report.REACHED_BOTTOM:
                xy = np.asarray(rec.stance_xy[i, : min(int(rec.stance_n[i]), rec.stance_xy.shape[1])])
                rr = np.hypot(xy[:, 0] - foot[0], xy[:, 1] - foot[1])
                j = int(np.argmin(rr))
                frames.append((float(rec.bottom_t[i]), float(xy[j, 0]), float(xy[j, 1]), foot, 0.0, "bottom"))
            if r >= report.REACHED_LO:
                frames.append((float(rec.lo_t[i]), float(rec.lo_x[i]), float(rec.lo_y[i]), foot, 0.0, "lo"))
        if r >= report.REACHED_APEX:
            th = float(rec.theta_td[i + 1]) if i + 1 < n and report.stride_alive(rec)[i + 1] else \
                float(rec.lo_theta[i])
            frames.append((float(rec.apex_t[i + 1]), float(rec.apex_x[i + 1]), float(rec.apex_y[i + 1]),
                           None, th, "apex"))
        else:
            break
    return frames, r0


def motion_sequence(rec, params: Params, terrain: Terrain, path: str, *, dt: float = DEFAULT_DT,
                    scenario: str | None = None, max_rows: int = 6, row_length: float = 9.0) -> str:
    """Stick-figure motion sequence (as Figs. 10, 12, 14), written to ``path`` (PNG).

    Body, leg (link + spring + toe) and ground at every touchdown, bottom, liftoff and
    apex, over the COM path (flight blue, stance orange). The run is cut into rows of
    about ``row_length`` metres (at most ``max_rows`` rows; longer runs get longer rows).
    When the robot hops in place, the frames are instead spread out in time as a film
    strip. Returns ``path``.
    """
    tr = trajectory(rec, params, dt)
    frames, r0 = _snapshots(rec, params)
    status = report.status_name(rec.status)
    xs = np.concatenate([p["x"] for p in tr.pieces]) if tr.pieces else np.array([float(params.x0)])
    ys = np.concatenate([p["y"] for p in tr.pieces]) if tr.pieces else np.array([float(params.y0)])
    hop = float(np.ptp(xs)) < 1.0
    if hop:
        # film strip: shift each frame (and the path) by a constant speed in time
        frames = frames[: 4 * 8 + 1]
        t_max = frames[-1][0] if frames else 1.0
        shift_v = 6.0 / max(t_max, 1e-3) if t_max > 0 else 1.0
        shift = lambda t: shift_v * (np.asarray(t) - float(rec.apex_t[0]))  # noqa: E731
        rows = [(float(params.x0) - 0.6, float(params.x0) + shift_v * t_max + 0.6)]
    else:
        shift = lambda t: 0.0 * np.asarray(t)  # noqa: E731
        x_lo, x_hi = float(xs.min()) - 0.5, float(xs.max()) + 0.5
        length = max(row_length, (x_hi - x_lo) / max_rows)
        n_rows = max(1, int(math.ceil((x_hi - x_lo) / length)))
        rows = [(x_lo + k * length, min(x_lo + (k + 1) * length, x_hi)) for k in range(n_rows)]
    width = rows[0][1] - rows[0][0]
    y_lo = float(min(ys.min(), np.min(height_np(terrain, xs)))) - 0.15
    y_hi = float(ys.max()) + 0.15
    # rows share one vertical window per row, sized to the row's own ground and path
    fig_w = 15.0
    heights = []
    windows = []
    for a, b in rows:
        if hop:
            sel = np.ones_like(xs, bool)
            g_lo = float(height_np(terrain, np.asarray(float(params.x0))))
        else:
            sel = (xs >= a) & (xs <= b)
            g_lo = float(np.min(height_np(terrain, np.linspace(a, b, 200))))
        lo = min(g_lo, float(ys[sel].min()) if sel.any() else y_lo) - 0.12
        hi = (float(ys[sel].max()) if sel.any() else y_hi) + 0.1
        windows.append((lo, hi))
        heights.append(hi - lo)
    scale = fig_w * 0.92 / width  # inches per metre, equal aspect
    fig_h = sum(heights) * scale + 0.9 + 0.35 * len(rows)
    fig, axes = plt.subplots(len(rows), 1, figsize=(fig_w, fig_h), squeeze=False,
                             gridspec_kw=dict(height_ratios=heights))
    axes = axes[:, 0]
    cmap = {"apex": "#444444", "td": "#1f77b4", "bottom": "#d62728", "lo": "#2ca02c"}
    for ax, (a, b), (lo, hi) in zip(axes, rows, windows):
        if hop:
            ax.axhspan(lo, float(height_np(terrain, np.asarray(float(params.x0)))),
                       color=GROUND_COLOR, alpha=0.35, lw=0)
            ax.axhline(float(height_np(terrain, np.asarray(float(params.x0)))), color=GROUND_COLOR, lw=1.5)
        else:
            _ground(ax, terrain, a, b, lo)
        for p in tr.pieces:
            st = p["phase"] == "stance"
            ax.plot(p["x"] + shift(p["t"]), p["y"], color=STANCE_COLOR if st else COM_COLOR,
                    lw=0.9, alpha=0.7, zorder=3)
        for (t, x, y, foot, th, kind) in frames:
            xd = x + float(shift(t))
            if not (a - 0.5 <= xd <= b + 0.5):
                continue
            col = cmap[kind]
            if foot is None:
                toe = (xd + r0 * math.sin(th), y - r0 * math.cos(th))
                _spring(ax, (xd, y), toe, r0, col, lw=1.2)
            else:
                _spring(ax, (xd, y), (foot[0] + float(shift(t)), foot[1]), r0, col)
            ax.add_patch(plt.Circle((xd, y), 0.055, color=col, zorder=5))
        if tr.failed:
            te, xe, ye = tr.end
            xd = xe + float(shift(te))
            if a - 0.5 <= xd <= b + 0.5:
                _mark_failure(ax, xd, ye, f"{status} (stride {int(rec.fail_stride)})")
        ax.set_xlim(a, a + width)
        ax.set_ylim(lo, hi)
        ax.set_aspect("equal")
        ax.set_ylabel("y [m]")
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.2)
    axes[-1].set_xlabel("film strip (frames spread out in time)" if hop else "x [m]")
    if hop:
        axes[-1].set_xticks([])
    handles = [plt.Line2D([], [], marker="o", ls="-", color=c, label=lab) for lab, c in
               (("apex", cmap["apex"]), ("touchdown", cmap["td"]), ("bottom", cmap["bottom"]),
                ("liftoff", cmap["lo"]))]
    handles += [plt.Line2D([], [], color=COM_COLOR, label="COM path, flight"),
                plt.Line2D([], [], color=STANCE_COLOR, label="COM path, stance")]
    axes[0].legend(handles=handles, fontsize=8, loc="upper center", ncol=6,
                   bbox_to_anchor=(0.5, 1.0 + 0.45 / max(heights[0] * scale, 0.5)), frameon=False)
    fig.suptitle("Motion sequence: " + _title(params, scenario), fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
