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
from .params import CONTROLLERS, STRATEGIES, Params, SimConfig  # noqa: E402
from .terrain import Terrain, height_np  # noqa: E402

DEFAULT_DT = SimConfig._field_defaults["dt"]  # the stance step [s] when none is given
FAIL_COLOR = "#d62728"
COM_COLOR = "#1f4e9c"
STANCE_COLOR = "#e07b00"
GROUND_COLOR = "#8c7a5b"
BAND_COLOR = "#2ca02c"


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


def _flight(t0, x0, y0, vx, vy0, t1, g, n=30):
    t = np.linspace(t0, t1, max(2, n))
    s = t - t0
    return dict(t=t, x=x0 + vx * s, y=y0 + vy0 * s - 0.5 * g * s * s, vx=np.full_like(t, vx),
                vy=vy0 - g * s)


def stance_times(rec, i: int, n: int, dt: float) -> np.ndarray:
    """Times [s] of the ``n`` saved COM positions of stance ``i`` (0-based stride index).

    ``n`` is ``min(stance_n[i], save_stance)``; when the buffer overflowed, its first
    ``save_stance - 1`` slots hold the first states and the last slot the newest.

    The integrator saves the touchdown state, every accepted RK4 step of ``dt``, and the
    states at the located events (BOTTOM, the end of a RIC impulse, LIFTOFF), restarting
    the step grid at each event. If the rebuilt count does not match ``n`` the samples
    are spread uniformly between touchdown and liftoff instead.
    """
    reached = int(rec.reached[i])
    t_td = float(rec.td_t[i])
    events = [(t_td, False)]  # (time, ends a time-capped segment)
    if reached >= report.REACHED_BOTTOM:
        events.append((float(rec.bottom_t[i]), False))
    t_lo = float(rec.lo_t[i]) if reached >= report.REACHED_LO else None
    ric = float(rec.ric_end_t[i])
    if t_lo is not None and events[-1][0] < ric < t_lo:
        events.append((ric, True))
    if t_lo is not None:
        events.append((t_lo, False))
    times = [t_td]
    for (a, _), (b, capped) in zip(events[:-1], events[1:]):
        # as the integrator steps: t accumulates dt; a capped segment takes a full step
        # while more than dt remains, a guard-located event ends the step it falls in
        t = a
        while (b - t > dt) if capped else (t + dt < b):
            t = t + dt
            times.append(t)
        times.append(b)
    if t_lo is None:  # an unfinished stance: the grid continues after the last event
        t = events[-1][0]
        while len(times) < n:
            t = t + dt
            times.append(t)
    times = np.asarray(times)
    cap = int(np.shape(rec.stance_xy)[1])
    total = int(rec.stance_n[i])
    if total > cap and n == cap and len(times) == total:
        # the buffer was full: its last slot holds the newest state
        return np.concatenate([times[: cap - 1], times[-1:]])
    if len(times) == n:
        return times
    t_end = t_lo if t_lo is not None else t_td + dt * (n - 1)
    return np.linspace(t_td, t_end, n)


def _fall_arc(t0, x0, y0, vx, vy0, g, terrain: Terrain, r0: float, t_max: float = 2.0):
    """The ballistic arc after a failure in flight, up to where the fall guard trips
    (COM less than ``0.2 r0`` above the ground under it) or ``t_max`` seconds."""
    p = _flight(t0, x0, y0, vx, vy0, t0 + t_max, g, 800)
    clear = p["y"] - height_np(terrain, p["x"])
    low = np.nonzero(clear < 0.2 * r0)[0]
    stop = int(low[0]) + 1 if low.size else p["t"].size
    stop = max(stop, 2)
    return {k: v[:stop] for k, v in p.items()}


def trajectory(rec, params: Params, dt: float = DEFAULT_DT, terrain: Terrain | None = None
               ) -> Trajectory:
    """Rebuild the COM motion of one run from its records (see the module docstring).

    Pieces follow the strides: stride n is its descent from apex n-1, stance n and its
    ascent to apex n, all with ``href`` the foothold of stance n and ``cycle = n``. If the
    run failed in flight (``fall``, ``no_touchdown`` before touchdown; ``fall``,
    ``no_apex`` after liftoff) and ``terrain`` is given, the ballistic arc after the last
    recorded state is added as a piece of phase ``'failed'``, up to where the fall guard
    (COM less than 0.2 r0 above the ground) trips.
    """
    if not hasattr(rec, "stance_xy") or np.shape(rec.stance_xy)[1] < 2 or np.ndim(rec.status):
        raise ValueError("plots need the records of one run with SimConfig(save_stance >= 2)")
    g, r0 = float(params.g), float(params.r0)
    reached = np.asarray(rec.reached)
    failed = int(rec.status) != 0
    status = report.status_name(rec.status)
    cap = int(np.shape(rec.stance_xy)[1])
    pieces = []
    end = (float(rec.apex_t[0]), float(rec.apex_x[0]), float(rec.apex_y[0]))
    for i in range(reached.shape[0]):
        n, r = i + 1, int(reached[i])
        a = dict(t0=float(rec.apex_t[i]), x0=float(rec.apex_x[i]), y0=float(rec.apex_y[i]),
                 vx=float(rec.apex_vx[i]), vy0=0.0)
        if r < report.REACHED_TD:  # failed in the descent (or stubbed at the apex)
            if terrain is not None and status in ("fall", "no_touchdown"):
                p = _fall_arc(**a, g=g, terrain=terrain, r0=r0)
                pieces.append(dict(p, phase="failed", cycle=n, href=float(rec.apex_href[i])))
                end = (float(p["t"][-1]), float(p["x"][-1]), float(p["y"][-1]))
            break
        href = float(rec.foot_y[i])
        p = _flight(**a, t1=float(rec.td_t[i]), g=g)
        pieces.append(dict(p, phase="flight", cycle=n, href=href))
        xy = np.asarray(rec.stance_xy[i, : min(int(rec.stance_n[i]), cap)], dtype=float)
        t = stance_times(rec, i, xy.shape[0], dt)
        keep = np.concatenate([[True], np.diff(t) > 1e-12])
        t, xy = t[keep], xy[keep]
        if t.size >= 2:
            vx = np.gradient(xy[:, 0], t)
            vy = np.gradient(xy[:, 1], t)
        else:
            vx, vy = np.zeros(t.size), np.zeros(t.size)
        vx[0], vy[0] = float(rec.td_vx[i]), float(rec.td_vy[i])
        if r >= report.REACHED_LO:
            vx[-1], vy[-1] = float(rec.lo_vx[i]), float(rec.lo_vy[i])
        pieces.append(dict(t=t, x=xy[:, 0], y=xy[:, 1], vx=vx, vy=vy, phase="stance", cycle=n,
                           href=href))
        end = (float(t[-1]), float(xy[-1, 0]), float(xy[-1, 1]))
        if r < report.REACHED_LO:
            break
        lo = dict(t0=float(rec.lo_t[i]), x0=float(rec.lo_x[i]), y0=float(rec.lo_y[i]),
                  vx=float(rec.lo_vx[i]), vy0=float(rec.lo_vy[i]))
        if r < report.REACHED_APEX:
            if terrain is not None and status in ("fall", "no_apex"):
                p = _fall_arc(**lo, g=g, terrain=terrain, r0=r0)
                pieces.append(dict(p, phase="failed", cycle=n, href=href))
                end = (float(p["t"][-1]), float(p["x"][-1]), float(p["y"][-1]))
            else:
                end = (lo["t0"], lo["x0"], lo["y0"])
            break
        p = _flight(**lo, t1=float(rec.apex_t[n]), g=g, n=25)
        pieces.append(dict(p, phase="flight", cycle=n, href=href))
        end = (float(rec.apex_t[n]), float(rec.apex_x[n]), float(rec.apex_y[n]))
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


def _mark_failure(ax, x, y, text):
    ax.plot([x], [y], marker="X", color=FAIL_COLOR, ms=11, mec="white", zorder=6)
    ax.annotate(text, (x, y), xytext=(8, 8), textcoords="offset points", color=FAIL_COLOR,
                fontsize=9, fontweight="bold", zorder=6)


def _legend_above(ax, **kw):
    """A legend in one row above the top right corner of ``ax`` (clear of the data)."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0),
                  ncol=len(handles), frameon=False, borderaxespad=0.2, **kw)


def _error_panel(ax, n, err, valid, tol, label, title, fail_stride, status):
    ax.axhspan(-100 * tol, 100 * tol, color=BAND_COLOR, alpha=0.15, lw=0,
               label=f"$\\pm${100 * tol:g} % band")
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


def _style(phase: str):
    if phase == "stance":
        return dict(color=STANCE_COLOR, lw=1.6)
    if phase == "failed":
        return dict(color=FAIL_COLOR, lw=1.3, ls="--")
    return dict(color=COM_COLOR, lw=1.2)


def paper_figure(rec, params: Params, terrain: Terrain, path: str, *, dt: float = DEFAULT_DT,
                 scenario: str | None = None, tol: float = report.TOL) -> str:
    """The results figure of the paper (as Figs. 11, 13, 15), written to ``path`` (PNG).

    (a) COM trajectory over the terrain, with the desired apex height ``y_des`` above
    the ground, and the horizontal speed with ``xd_des``; abscissa ``x`` [m], or time
    [s] when the robot hops in place (``xd_des = 0``). (b) Phase portrait: COM height
    above the foothold of each stride against ``vy``, coloured by stride. (c) Apex-height
    error and (d) speed error [%] per apex, with the +-``tol`` band. ``dt`` is the stance
    step of the run (to time the saved stance positions). Returns ``path``.
    """
    tr = trajectory(rec, params, dt, terrain)
    valid = report.apex_valid(rec)
    e_h, e_v = report.apex_errors(rec, params)
    n = np.arange(valid.shape[-1])
    fail = int(rec.fail_stride)
    status = report.status_name(rec.status)
    y_des, xd_des = float(params.y_des), float(params.xd_des)
    apex0 = {k: np.asarray([float(getattr(rec, "apex_" + k)[0])]) for k in ("t", "x", "y", "vx")}
    pieces = tr.pieces or [dict(apex0, vy=np.zeros(1), phase="flight", cycle=1,
                                href=float(rec.apex_href[0]))]
    xs_all = np.concatenate([p["x"] for p in pieces])
    ys = np.concatenate([p["y"] for p in pieces])
    vxs = np.concatenate([p["vx"] for p in pieces])
    by_time = xd_des == 0.0 and float(np.ptp(xs_all)) < 1.0  # hopping in place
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
    a_lo = min(float(p[key].min()) for p in pieces)
    a_hi = max(float(p[key].max()) for p in pieces)
    pad = 0.02 * max(a_hi - a_lo, 0.05)
    if by_time:
        h0 = float(height_np(terrain, np.asarray(float(params.x0))))
        floor = min(h0, float(ys.min())) - 0.06
        ax_y.axhspan(floor, h0, color=GROUND_COLOR, alpha=0.35, lw=0)
        ax_y.axhline(h0, color=GROUND_COLOR, lw=1.5, label="terrain h(x0)")
        ax_y.axhline(h0 + y_des, color="k", ls="--", lw=1,
                     label=f"y_des = {y_des:.2f} m above ground")
        top = h0 + y_des
    else:
        tx = np.linspace(a_lo - pad, a_hi + pad, 1200)
        th = height_np(terrain, tx)
        floor = min(float(th.min()), float(ys.min())) - 0.12
        _ground(ax_y, terrain, a_lo - pad, a_hi + pad, floor)
        ax_y.plot(tx, th + y_des, color="k", ls="--", lw=1,
                  label=f"terrain + y_des ({y_des:.2f} m)")
        top = float(np.max(th + y_des))
    seen = set()
    for p in pieces:
        st = _style(p["phase"])
        lab = {"flight": "flight", "stance": "stance",
               "failed": "ballistic after failure"}[p["phase"]]
        ax_y.plot(p[key], p["y"], label=None if lab in seen else lab, zorder=3, **st)
        seen.add(lab)
        ax_v.plot(p[key], p["vx"], zorder=3, **st)
    apex_k = np.asarray(rec.apex_t if by_time else rec.apex_x)
    ax_y.plot(apex_k[valid], np.asarray(rec.apex_y)[valid], "v", color="k", ms=4, label="apex",
              zorder=4)
    ax_v.axhline(xd_des, color="k", ls="--", lw=1, label=f"xd_des = {xd_des:.2f} m/s")
    ax_v.plot(apex_k[valid], np.asarray(rec.apex_vx)[valid], "v", color="k", ms=4, zorder=4,
              label="apex speed")
    if tr.failed:
        te, xe, ye = tr.end
        _mark_failure(ax_y, te if by_time else xe, ye, f"{status} (stride {fail})")
    ax_y.set_ylim(floor, max(float(ys.max()), top) + 0.06)
    ax_y.set_ylabel("COM height y [m]")
    ax_y.set_title("(a) COM trajectory and horizontal velocity", fontsize=10, loc="left")
    _legend_above(ax_y)
    ax_y.grid(alpha=0.3)
    v_lo, v_hi = min(float(vxs.min()), xd_des), max(float(vxs.max()), xd_des)
    span = max(v_hi - v_lo, 0.2)
    mid = 0.5 * (v_lo + v_hi)
    ax_v.set_ylim(mid - 0.6 * span, mid + 0.6 * span)
    ax_v.set_ylabel("horizontal velocity vx [m/s]")
    ax_v.set_xlabel("time t [s]" if by_time else "horizontal position x [m]")
    ax_v.set_xlim(a_lo - pad, a_hi + pad)
    _legend_above(ax_v)
    ax_v.grid(alpha=0.3)

    # (b) phase portrait
    n_cyc = max(int(p["cycle"]) for p in pieces)
    cmap = plt.get_cmap("viridis")
    norm = plt.Normalize(1, max(n_cyc, 2))
    for p in pieces:
        st = _style(p["phase"])
        if p["phase"] != "failed":
            st["color"] = cmap(norm(p["cycle"]))
        st["lw"] = 1.1
        ax_p.plot(p["vy"], p["y"] - p["href"], **st)
    ax_p.axhline(y_des, color="k", ls="--", lw=1, label=f"y_des = {y_des:.2f} m")
    ax_p.axhline(float(params.r0), color="grey", ls=":", lw=1,
                 label=f"r0 = {float(params.r0):.2f} m")
    ax_p.axvline(0.0, color="k", lw=0.6)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=norm)
    fig.colorbar(sm, ax=ax_p, label="stride n", fraction=0.05, pad=0.02)
    ax_p.set_xlabel("vertical velocity vy [m/s]")
    ax_p.set_ylabel("COM height above foothold [m]")
    ax_p.set_title("(b) phase portrait", fontsize=10, loc="left")
    ax_p.legend(fontsize=8, loc="center")
    ax_p.grid(alpha=0.3)

    # (c), (d) errors
    _error_panel(ax_h, n, e_h, valid, tol, "e_h",
                 "(c) apex height error (y - href - y_des) / y_des", fail, status)
    if xd_des > 0:
        what = "(d) horizontal velocity error (vx - xd_des) / xd_des"
    else:
        what = "(d) horizontal velocity vx / sqrt(g r0) (xd_des = 0)"
    _error_panel(ax_e, n, e_v, valid, tol, "e_v", what, fail, status)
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
    frames.append((float(rec.apex_t[0]), float(rec.apex_x[0]), float(rec.apex_y[0]), None, th0,
                   "apex"))
    for i in range(n):
        r = int(reached[i])
        if r >= report.REACHED_TD:
            foot = (float(rec.foot_x[i]), float(rec.foot_y[i]))
            frames.append((float(rec.td_t[i]), float(rec.td_x[i]), float(rec.td_y[i]), foot, 0.0,
                           "td"))
            if r >= report.REACHED_BOTTOM:
                cap = np.shape(rec.stance_xy)[1]
                xy = np.asarray(rec.stance_xy[i, : min(int(rec.stance_n[i]), cap)])
                rr = np.hypot(xy[:, 0] - foot[0], xy[:, 1] - foot[1])
                j = int(np.argmin(rr))
                frames.append((float(rec.bottom_t[i]), float(xy[j, 0]), float(xy[j, 1]), foot, 0.0,
                               "bottom"))
            if r >= report.REACHED_LO:
                frames.append((float(rec.lo_t[i]), float(rec.lo_x[i]), float(rec.lo_y[i]), foot,
                               0.0, "lo"))
        if r >= report.REACHED_APEX:
            nxt = i + 1 < n and bool(report.stride_alive(rec)[i + 1])
            th = float(rec.theta_td[i + 1]) if nxt else float(rec.lo_theta[i])
            frames.append((float(rec.apex_t[i + 1]), float(rec.apex_x[i + 1]),
                           float(rec.apex_y[i + 1]), None, th, "apex"))
        else:
            break
    return frames, r0


def motion_sequence(rec, params: Params, terrain: Terrain, path: str, *, dt: float = DEFAULT_DT,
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
    tr = trajectory(rec, params, dt, terrain)
    frames, r0 = _snapshots(rec, params)
    status = report.status_name(rec.status)
    pieces = tr.pieces
    x0 = float(rec.apex_x[0])
    xs = np.concatenate([p["x"] for p in pieces]) if pieces else np.array([x0])
    hop = float(params.xd_des) == 0.0 and float(np.ptp(xs)) < 1.0
    if hop:
        # film strip: shift each frame (and the path) sideways in proportion to time
        t_end = float(rec.apex_t[min(hop_strides, int(report.last_recorded_apex(rec)))])
        t_end = t_end if t_end > 0 else tr.end[0]
        frames = [f for f in frames if f[0] <= t_end + 1e-9]
        pieces = [dict(p, **{k: p[k][p["t"] <= t_end + 1e-9] for k in ("t", "x", "y", "vx", "vy")})
                  for p in pieces if p["t"][0] <= t_end + 1e-9]
        t0 = float(rec.apex_t[0])
        # about 0.4 r0 between successive frames
        step = float(np.median(np.diff([f[0] for f in frames]))) if len(frames) > 1 else 1.0
        shift_v = 0.4 * r0 / max(step, 1e-3)
        shift = lambda t: shift_v * (np.asarray(t, float) - t0)  # noqa: E731
        rows = [(x0 - 0.7 * r0, x0 + shift_v * max(t_end - t0, 0.0) + 0.7 * r0)]
    else:
        shift = lambda t: 0.0 * np.asarray(t, float)  # noqa: E731
        x_lo, x_hi = float(xs.min()) - 0.6 * r0, float(xs.max()) + 0.6 * r0
        longest = 1.5 * max_rows * row_length  # beyond this the figures get too small
        clipped = x_hi - x_lo > longest
        x_hi = min(x_hi, x_lo + longest)
        n_rows = int(min(max_rows, max(1, round((x_hi - x_lo) / row_length))))
        length = max((x_hi - x_lo) / n_rows, 4.0 * r0)
        rows = [(x_lo + k * length, x_lo + (k + 1) * length) for k in range(n_rows)]
    width = rows[0][1] - rows[0][0]
    ground_x = np.array([x0]) if hop else None
    heights, windows = [], []
    for a, b in rows:
        sel_x = [p["x"] + shift(p["t"]) for p in pieces]
        sel_y = [p["y"] for p in pieces]
        xs_d = np.concatenate(sel_x) if sel_x else np.array([x0])
        ys_d = np.concatenate(sel_y) if sel_y else np.array([float(rec.apex_y[0])])
        m = (xs_d >= a) & (xs_d <= b)
        gx = ground_x if hop else np.linspace(a, b, 300)
        g_lo = float(np.min(height_np(terrain, gx)))
        y_top = float(ys_d[m].max()) if m.any() else float(np.max(ys_d))
        y_bot = float(ys_d[m].min()) if m.any() else float(np.min(ys_d))
        lo, hi = min(g_lo, y_bot) - 0.12, max(y_top, g_lo + r0) + 0.1
        windows.append((lo, hi))
        heights.append(hi - lo)
    fig_w = 15.0
    scale = fig_w * 0.9 / width  # inches per metre: equal aspect
    fig_h = sum(heights) * scale + 0.8 + 0.4 * len(rows)
    fig, axes = plt.subplots(len(rows), 1, figsize=(fig_w, fig_h), squeeze=False,
                             gridspec_kw=dict(height_ratios=heights))
    axes = axes[:, 0]
    colors = {"apex": "#444444", "td": "#1f77b4", "bottom": "#d62728", "lo": "#2ca02c"}
    for ax, (a, b), (lo, hi) in zip(axes, rows, windows):
        if hop:
            h0 = float(height_np(terrain, np.asarray(x0)))
            ax.axhspan(lo, h0, color=GROUND_COLOR, alpha=0.35, lw=0)
            ax.axhline(h0, color=GROUND_COLOR, lw=1.5)
        else:
            _ground(ax, terrain, a, b, lo)
        for p in pieces:
            st = _style(p["phase"])
            st["lw"] = 0.9
            ax.plot(p["x"] + shift(p["t"]), p["y"], alpha=0.75, zorder=3, **st)
        for (t, x, y, foot, th, kind) in frames:
            xd = x + float(shift(t))
            if not (a - r0 <= xd <= b + r0):
                continue
            col = colors[kind]
            if foot is None:
                toe = (xd + r0 * math.sin(th), y - r0 * math.cos(th))
                _spring(ax, (xd, y), toe, r0, col, lw=1.2)
            else:
                _spring(ax, (xd, y), (foot[0] + float(shift(t)), foot[1]), r0, col)
            ax.add_patch(plt.Circle((xd, y), 0.07 * r0, color=col, zorder=5))
        if tr.failed:
            te, xe, ye = tr.end
            xd = xe + float(shift(te))
            if a - r0 <= xd <= b + r0:
                _mark_failure(ax, xd, ye, f"{status} (stride {int(rec.fail_stride)})")
        ax.set_xlim(a, a + width)
        ax.set_ylim(lo, hi)
        ax.set_aspect("equal")
        ax.set_ylabel("y [m]")
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.2)
    if hop:
        axes[-1].set_xlabel(f"frames of the first {hop_strides} hops, spread out in time "
                            "(the robot stays in place)")
        axes[-1].set_xticks([])
    else:
        note = f" (the first {x_hi - x_lo:.0f} m of the run)" if clipped else ""
        axes[-1].set_xlabel("x [m]" + note)
    handles = [plt.Line2D([], [], marker="o", ls="-", color=c, label=lab) for lab, c in
               (("apex", colors["apex"]), ("touchdown", colors["td"]),
                ("bottom", colors["bottom"]), ("liftoff", colors["lo"]))]
    handles += [plt.Line2D([], [], color=COM_COLOR, label="COM path: flight"),
                plt.Line2D([], [], color=STANCE_COLOR, label="stance")]
    if any(p["phase"] == "failed" for p in pieces):
        handles.append(plt.Line2D([], [], color=FAIL_COLOR, ls="--", label="after failure"))
    axes[0].set_title("Motion sequence. " + _title(params, scenario), fontsize=10, loc="left")
    fig.legend(handles=handles, fontsize=8, loc="lower center", ncol=len(handles), frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    fig.tight_layout(rect=(0.0, 0.35 / fig_h, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
