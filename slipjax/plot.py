"""Figures of a run: the paper-style results figure and the motion sequence.

The only module of slipjax that imports matplotlib (with the non-interactive Agg
backend). Functions take the NumPy :class:`slipjax.Records` of ONE run (as returned by
:func:`slipjax.run` with ``SimConfig(save_stance=K)``, ``K > 0``, so that stance COM
positions are available), its :class:`slipjax.Params` and its terrain, and write a PNG.

The continuous COM motion is rebuilt from the records: flight arcs are ballistic and
exact (from apex 0 to the first touchdown, and from each liftoff to the next
touchdown); stance is the saved stance states (``stance_t``, ``stance_xy``,
``stance_v``: the integrator's accepted RK4 states and located events, as they
were computed). A run that failed is drawn up to its last recorded state, with the
failure marked.

:func:`stability_map` draws the heatmaps of a sweep result (an :class:`xarray.Dataset`
from :func:`slipjax.sweep.run_sweep`).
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
from .integrate import STATUSES  # noqa: E402
from .params import CONTROLLERS, STRATEGIES, TS_MODES, Params, SimConfig  # noqa: E402
from .terrain import Terrain, height_np  # noqa: E402

DEFAULT_DT = SimConfig._field_defaults["dt"]  # default of the (unused) ``dt`` arguments [s]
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

    Stance is the recorded states ``stance_t``, ``stance_xy``, ``stance_v`` (when the
    buffer overflowed, its last slot holds the newest state, so the piece ends at the
    true last state). ``dt`` is not used (the times are recorded) and is accepted for
    compatibility.
    """
    if not hasattr(rec, "stance_t") or np.shape(rec.stance_xy)[1] < 2 or np.ndim(rec.status):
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
        m = min(int(rec.stance_n[i]), cap)
        t = np.asarray(rec.stance_t[i, :m], dtype=float)
        xy = np.asarray(rec.stance_xy[i, :m], dtype=float)
        v = np.asarray(rec.stance_v[i, :m], dtype=float)
        if m == 0:  # touchdown reached but nothing saved: the touchdown state alone
            t = np.asarray([float(rec.td_t[i])])
            xy = np.asarray([[float(rec.td_x[i]), float(rec.td_y[i])]])
            v = np.asarray([[float(rec.td_vx[i]), float(rec.td_vy[i])]])
        keep = np.concatenate([[True], np.diff(t) > 1e-12])  # an event state saved twice
        t, xy, v = t[keep], xy[keep], v[keep]
        vx, vy = v[:, 0], v[:, 1]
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
    error and (d) speed error [%] per apex, with the +-``tol`` band. ``dt`` is not used
    (the stance times are recorded; accepted for compatibility). Returns ``path``.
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


# ----------------------------------------------------------------------- sweep heatmaps

#: Outcome categories of a sweep cell, in code order, with their colours: converged, survived
#: without converging, then each failure reason of SPEC §4 (and ``other`` for an unknown one).
OUTCOMES = ("converged", "survived") + tuple(STATUSES[1:]) + ("other",)
OUTCOME_LABELS = {"converged": "converged", "survived": "survived, not converged"}
OUTCOME_COLORS = {
    "converged": "#2ca02c", "survived": "#f5d547", "fall": "#d62728", "collapse": "#9467bd",
    "no_touchdown": "#8c564b", "no_apex": "#ff7f0e", "no_liftoff": "#e377c2",
    "bounce_back": "#1f77b4", "stubbed": "#7f7f7f", "non_finite": "#111111",
    "trip_limit": "#bcbd22", "step_too_coarse": "#aec7e8", "other": "#17becf",
}
MISSING_COLOR = "#d9d9d9"  # cells without a value (failed / never converged)
MARK_STYLE = dict(marker="*", ms=15, mfc="white", mec="black", mew=1.3, ls="none", zorder=6)

#: Axis labels of the swept quantities (SI units, as in the dataset).
AXIS_LABELS = {
    "m": "body mass m [kg]", "k": "leg stiffness k [N/m]", "c": "leg damping c [N s/m]",
    "r0": "leg rest length r0 [m]", "g": "gravity g [m/s$^2$]",
    "mu": "foot-placement gain mu [s] (Eq. 7)", "y_des": "desired apex height y_des [m]",
    "xd_des": "desired speed xd_des [m/s]", "x0": "initial x0 [m]",
    "y0": "initial apex height y0 [m]", "vx0": "initial speed vx0 [m/s]",
    "theta_td": "fixed touchdown angle theta_td [rad]", "dt_imp": "RIC impulse duration [s]",
    "amplitude": "rough-ground amplitude A [m]", "step": "step height / pit depth [m]",
    "seed": "terrain seed", "strategy": "compensation strategy", "controller": "controller",
    "ts_mode": "Ts model (Eq. 6)", "terrain": "terrain", "case": "case",
}
_SWEEP_CATEGORICAL = {"strategy": STRATEGIES, "controller": CONTROLLERS, "ts_mode": TS_MODES}
_FACET_FIRST = ("terrain", "strategy", "controller", "ts_mode")
_PAPER_POINT = {k: v for k, v in Params._field_defaults.items()}
_NEEDED = ("survived", "converged", "fail_reason", "strides_to_converge", "final_err_h",
           "final_err_v")


def _is_categorical(values) -> bool:
    return np.asarray(values).dtype.kind in "USO"


def pick_axes(ds) -> tuple[str, str | None]:
    """Default heatmap axes of a sweep result: ``mu`` and ``k`` when both are dimensions,
    else its first two numeric dimensions other than ``seed`` (then any dimensions); the
    second is ``None`` for a one-dimensional sweep."""
    dims = list(ds["survived"].dims)
    if "mu" in dims and "k" in dims:
        return "mu", "k"
    numeric = [d for d in dims if d not in ("seed", "case") and d in ds.coords
               and not _is_categorical(ds[d].values)]
    order = numeric + [d for d in dims if d not in numeric and d != "seed"] + \
        [d for d in dims if d == "seed"]
    return order[0], (order[1] if len(order) > 1 else None)


def _auto_facet(ds, x, y):
    """The facet of :func:`stability_map` when none is given (see there)."""
    extra = [d for d in ds["survived"].dims if d not in (x, y)]
    cands = []
    for d in extra:
        cands.append(d)
        cands += [c for c, v in ds.coords.items() if v.dims == (d,) and c != d]
    for name in _FACET_FIRST:
        if name in cands:
            return name
    for name in cands:
        if name in ds.coords and _is_categorical(ds[name].values) and name not in (x, y):
            return name
    for d in extra:
        if d not in ("seed", "case"):
            return d
    return None


def _axis_geometry(values):
    """(edges, centres, tick labels or None, order) of one heatmap axis."""
    v = np.asarray(values)
    if _is_categorical(v):
        n = v.shape[0]
        return np.arange(n + 1) - 0.5, np.arange(n, dtype=float), [str(s) for s in v], np.arange(n)
    order = np.argsort(v, kind="stable")
    c = np.asarray(v[order], float)
    if c.size == 1:
        half = 0.5 * abs(c[0]) if c[0] != 0 else 0.5
        return np.array([c[0] - half, c[0] + half]), c, None, order
    mid = 0.5 * (c[1:] + c[:-1])
    edges = np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])
    return edges, c, None, order


def _axis_values(ds, name):
    """(values, label) of a heatmap axis: its coordinate, or for a dimension without one
    (the zipped ``case``) the values of the coordinates along it, as text."""
    if name in ds.coords and ds[name].dims == (name,):
        return ds[name].values, AXIS_LABELS.get(name, name)
    along = [c for c, v in ds.coords.items() if v.dims == (name,)]
    n = ds.sizes[name]
    if along:
        labels = [", ".join(str(ds[c].values[i]) for c in along) for i in range(n)]
        return np.asarray(labels), f"{name} ({', '.join(along)})"
    return np.asarray([str(i) for i in range(n)]), AXIS_LABELS.get(name, name)


def _base_value(ds, name):
    """The dataset's base value on axis ``name`` (attrs ``param_<name>``, or the terrain
    settings ``amplitude`` / ``step``), or None."""
    if f"param_{name}" in ds.attrs:
        v = ds.attrs[f"param_{name}"]
        if name in _SWEEP_CATEGORICAL:
            return _SWEEP_CATEGORICAL[name][int(v)]
        return float(v)
    if name in ("amplitude", "step") and name in ds.attrs:
        return float(ds.attrs[name])
    return None


def _fmt_value(name, v):
    if isinstance(v, str):
        return f"{name} = {v}"
    unit = AXIS_LABELS.get(name, "").rsplit("[", 1)
    unit = unit[1].split("]")[0] if len(unit) == 2 else ""
    return f"{name} = {v:g}{' ' + unit if unit else ''}"


def _cell_stats(sub, x, y):
    """Per-cell statistics of one facet: arrays of shape (ny, nx) (sorted as the axes)."""
    rest = [d for d in sub["survived"].dims if d not in (x, y)]
    order = ([y] if y else []) + [x] + rest
    ny = sub.sizes[y] if y else 1
    nx = sub.sizes[x]

    def arr(name):
        a = sub[name].transpose(*order).values
        return a.reshape(ny, nx, -1)

    surv = arr("survived").astype(bool)
    conv = arr("converged").astype(bool) & surv
    reason = arr("fail_reason").astype(str)
    code = np.full(surv.shape, OUTCOMES.index("other"), np.int32)
    for j, name in enumerate(OUTCOMES[2:-1], start=2):
        code[reason == name] = j
    code[surv & ~conv] = 1
    code[conv] = 0
    counts = (code[..., None] == np.arange(len(OUTCOMES))).sum(axis=2)
    stc = arr("strides_to_converge").astype(float)
    stc = np.where(conv & (stc >= 0), stc, np.nan)
    eh, ev = arr("final_err_h").astype(float), arr("final_err_v").astype(float)
    err = np.where(surv, 100.0 * np.maximum(np.abs(eh), np.abs(ev)), np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med_stc = np.nanmedian(stc, axis=2)
            med_err = np.nanmedian(err, axis=2)
    return dict(outcome=np.argmax(counts, axis=2), counts=counts, survived=surv.mean(axis=2),
                converged=conv.mean(axis=2), strides=med_stc, error=med_err,
                n_samples=surv.shape[2])


def _boundary(ax, ex, ey, frac, level=0.5, upsample=8):
    """Outline the cells with ``frac > level`` along the cell edges (a staircase)."""
    if not (np.nanmin(frac) < level < np.nanmax(frac)):
        return
    fine = np.kron(np.nan_to_num(frac, nan=0.0), np.ones((upsample, upsample)))

    def centres(e):
        out = []
        for a, b in zip(e[:-1], e[1:]):
            w = (b - a) / upsample
            out.append(a + w * (np.arange(upsample) + 0.5))
        return np.concatenate(out)

    fx, fy = centres(ex), centres(ey)
    # pad with an outside ring so that regions touching the border are closed at the edge
    fine = np.pad(fine, 1, constant_values=0.0)
    fx = np.concatenate([[ex[0]], fx, [ex[-1]]])
    fy = np.concatenate([[ey[0]], fy, [ey[-1]]])
    ax.contour(fx, fy, fine, levels=[level], colors="black", linewidths=1.2)


def _reorder(a, ox, oy):
    a = a[:, ox] if a.ndim == 2 else a
    return a[oy] if oy is not None else a


def stability_map(ds, x: str = "mu", y: str | None = "k", *, facet=None, path: str | None = None,
                  title: str | None = None, dpi: int = 120):
    """Heatmaps of a sweep result: outcome (with the failure reason), survival and
    convergence, strides to converge and final error, over axes ``x`` and ``y``.

    Args:
        ds: an :class:`xarray.Dataset` from :func:`slipjax.sweep.run_sweep` /
            :func:`slipjax.sweep.open_result` (needs ``survived``, ``converged``,
            ``fail_reason``, ``strides_to_converge``, ``final_err_h``, ``final_err_v``).
        x, y: dimensions on the horizontal and vertical axes (numeric axes at their
            values, categorical ones such as ``strategy`` as labelled columns); ``y=None``
            draws a one-dimensional sweep as a strip.
        facet: a further dimension, or a coordinate of one (``terrain`` of a zipped
            ``case`` dimension), drawn as one row of panels per value. ``None`` picks one:
            the first of ``terrain``, ``strategy``, ``controller``, ``ts_mode`` among the
            remaining dimensions and their coordinates, else another categorical
            coordinate, else the first remaining dimension other than ``seed`` and
            ``case``. ``False``: no facets.
        path: also save the figure there (PNG).
        title: replaces the generated title.

    Every other dimension (``seed``, the rest of a zipped ``case`` inside a facet, ...)
    is reduced per cell by this rule: survival and convergence become the fraction of
    the reduced samples (``P(survive)``, ``P(converge)`` columns, drawn only when some
    cell holds more than one sample), the outcome becomes the most frequent one (ties go
    to the earlier of :data:`OUTCOMES`), strides to converge the median over the samples
    that converged, and the final error the median over the samples that survived.

    Panels: (1) outcome: converged, survived without converging, or the failure reason
    (one legend entry per reason present, with its count of configurations); (2, 3)
    survival and convergence fractions when reduced; (4) strides to converge (SPEC §7);
    (5) final error ``max(|e_h|, |e_v|)`` of the last apex [%], logarithmic, with the
    tolerance marked on its colourbar. Grey cells have no value (failed, or never
    converged). Colour scales are shared by all facets. The dataset's base point
    (attributes ``param_<name>``; for the paper preset mu = 0.1 s and k = 6000 N/m) is
    marked with a white star on every panel when both axes have one (a dashed line when
    only one has), and the boundary of the converged region (``P(converge) = 0.5``) is
    drawn on the quantitative panels. Every heatmap axes is labelled
    ``"stability_map:<panel>:<facet value>"`` (see ``Axes.get_label``).

    Returns the :class:`matplotlib.figure.Figure` (not registered with pyplot).
    """
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm, Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    missing = [v for v in _NEEDED if v not in ds.variables]
    if missing:
        raise ValueError(f"not a slipjax sweep result: no variable {missing[0]!r}")
    dims = list(ds["survived"].dims)
    for name, what in ((x, "x"), (y, "y")):
        if name is not None and name not in dims:
            raise ValueError(f"{what} axis {name!r} is not a dimension of the result "
                             f"(dimensions: {', '.join(dims)})")
    if x == y:
        raise ValueError(f"x and y are the same dimension {x!r}")
    if facet is None:
        facet = _auto_facet(ds, x, y)
    elif facet is False:
        facet = None
    if facet is not None:
        if facet in (x, y):
            raise ValueError(f"facet {facet!r} is already the x or y axis")
        if facet not in ds.coords and facet not in dims:
            raise ValueError(f"facet {facet!r} is not a dimension or coordinate of the result "
                             f"(dimensions: {', '.join(dims)})")
        fdim = facet if facet in dims else ds[facet].dims[0]
        if fdim in (x, y) or ds[facet].ndim != 1:
            raise ValueError(f"facet {facet!r} must vary along a dimension other than x and y")
        fvals = ds[facet].values
        if facet in dims:
            rows = [(str(v) if _is_categorical(fvals) else v, ds.isel({fdim: [i]}))
                    for i, v in enumerate(fvals)]
        else:
            uniq = list(dict.fromkeys(fvals.tolist()))
            rows = [(u, ds.isel({fdim: np.nonzero(fvals == u)[0]})) for u in uniq]
    else:
        rows = [(None, ds)]
    stats = [(v, _cell_stats(sub, x, y)) for v, sub in rows]
    reduced = max(s["n_samples"] for _, s in stats) > 1
    reduced_over = [d for d in dims if d not in (x, y) and d != (facet if facet in dims else None)]
    if facet is not None and facet not in dims:
        # name the zipped dimension by its coordinates that vary inside a facet (e.g. seed)
        varying = [c for c, v in ds.coords.items() if v.dims == (fdim,) and c not in (facet, fdim)
                   and any(len(set(sub[c].values.tolist())) > 1 for _, sub in rows)]
        reduced_over = [d if d != fdim else (", ".join(varying) or f"{d} within {facet}")
                        for d in reduced_over]

    xv, xlab = _axis_values(ds, x)
    ex, cx, tx, ox = _axis_geometry(xv)
    if y is not None:
        yv, ylab0 = _axis_values(ds, y)
        ey, cy, ty, oy = _axis_geometry(yv)
    else:
        ey, cy, ty, oy, ylab0 = np.array([-0.5, 0.5]), np.array([0.0]), None, None, ""

    panels = ["outcome"] + (["survived", "converged"] if reduced else []) + ["strides", "error"]
    nrow, ncol = len(stats), len(panels)
    height = 2.9 if y is not None else 1.3
    fig = Figure(figsize=(3.9 * ncol + 2.4, height * nrow + 2.3), layout="constrained", dpi=dpi)
    axes = fig.subplots(nrow, ncol, squeeze=False, sharex=True, sharey=True)

    cmap_out = ListedColormap([OUTCOME_COLORS[o] for o in OUTCOMES])
    norm_out = BoundaryNorm(np.arange(len(OUTCOMES) + 1) - 0.5, len(OUTCOMES))
    all_stc = np.concatenate([s["strides"].ravel() for _, s in stats])
    all_err = np.concatenate([s["error"].ravel() for _, s in stats])
    stc_hi = np.nanmax(all_stc) if np.any(np.isfinite(all_stc)) else 2.0
    norm_stc = Normalize(vmin=min(1.0, stc_hi - 1), vmax=max(stc_hi, 2.0))
    tol = 100.0 * float(ds.attrs.get("tol", report.TOL))
    pos = all_err[np.isfinite(all_err) & (all_err > 0)]
    e_lo = max(float(pos.min()), 1e-4) if pos.size else tol / 10
    e_hi = float(pos.max()) if pos.size else tol * 10
    e_lo, e_hi = min(e_lo, tol / 3), max(e_hi, tol * 3)
    norm_err = LogNorm(vmin=e_lo, vmax=e_hi)
    med = " (median)" if reduced else ""
    spec = {  # panel: (column title, colour map, norm, colourbar label)
        "outcome": ("outcome" + (" (most frequent)" if reduced else ""), cmap_out, norm_out, None),
        "survived": ("P(survive)", plt.get_cmap("RdYlGn"), Normalize(0, 1),
                     "P(survive): fraction survived"),
        "converged": ("P(converge)", plt.get_cmap("RdYlGn"), Normalize(0, 1),
                      "P(converge): fraction converged"),
        "strides": ("strides to converge" + med, plt.get_cmap("viridis"), norm_stc,
                    "strides to converge" + med + "; grey: not converged"),
        "error": ("final error" + med, plt.get_cmap("plasma"), norm_err,
                  "final error max(|e_h|, |e_v|) of the last apex [%]; grey: failed"),
    }
    nsamp = " or ".join(sorted({str(s["n_samples"]) for _, s in stats}, key=int))
    bx, by = _base_value(ds, x), (_base_value(ds, y) if y is not None else None)

    def _coord(v, edges, ticks, centres):
        if v is None:
            return None
        if ticks is not None:
            return float(ticks.index(v)) if isinstance(v, str) and v in ticks else None
        if isinstance(v, str) or not (edges[0] <= v <= edges[-1]):
            return None
        return float(v)

    mx, my = _coord(bx, ex, tx, cx), _coord(by, ey, ty, cy)
    is_paper = all(v is None or isinstance(v, str) or
                   (n in _PAPER_POINT and np.isclose(v, _PAPER_POINT[n]))
                   for n, v in ((x, bx), (y, by)))
    parts = [_fmt_value(n, v) for n, v in ((x, bx), (y, by)) if v is not None]
    mark_label = ("paper operating point" if is_paper else "base point") + (
        f": {', '.join(parts)}" if parts else "")
    contour_ok = tx is None and ty is None and cx.size > 1 and cy.size > 1
    images = {}
    for r, (fv, s) in enumerate(stats):
        for c, name in enumerate(panels):
            ax = axes[r, c]
            label, cmap, norm, _ = spec[name]
            data = _reorder(np.asarray(s[name], float), ox, oy)
            cm = cmap.with_extremes(bad=MISSING_COLOR)
            images[name] = ax.pcolormesh(ex, ey, np.ma.masked_invalid(data), cmap=cm, norm=norm,
                                         shading="flat", rasterized=True)
            ax.set_facecolor(MISSING_COLOR)
            if contour_ok and name != "outcome":
                _boundary(ax, ex, ey, _reorder(np.asarray(s["converged"], float), ox, oy))
            if mx is not None and my is not None:
                ax.plot([mx], [my], label=mark_label, **MARK_STYLE)
            elif mx is not None:
                ax.axvline(mx, color="white", ls="--", lw=1.5, label=mark_label)
            elif my is not None and y is not None:
                ax.axhline(my, color="white", ls="--", lw=1.5, label=mark_label)
            where = "" if fv is None else f"{facet}={fv}"
            ax.set_label(f"stability_map:{name}:{where}")
            if r == 0:
                ax.set_title(label, fontsize=10, loc="left")
            if r == nrow - 1:
                ax.set_xlabel(xlab)
            if c == 0:
                ylab = ylab0
                if fv is not None:
                    ylab = f"{_fmt_value(facet, fv)}\n{ylab}" if ylab else _fmt_value(facet, fv)
                ax.set_ylabel(ylab)
            ax.tick_params(labelsize=8)
            ax.set_xlim(ex[0], ex[-1])
            ax.set_ylim(ey[0], ey[-1])
    for ax in axes.ravel():  # few values: label them all; many: the usual ticks
        if tx is not None:
            ax.set_xticks(cx, tx)
        elif cx.size <= 10:
            ax.set_xticks(cx, [f"{v:g}" for v in cx])
        if y is None:
            ax.set_yticks([])
        elif ty is not None:
            ax.set_yticks(cy, ty)
        elif cy.size <= 10:
            ax.set_yticks(cy, [f"{v:g}" for v in cy])
    # colourbars: one per quantitative column, shared by its facets
    for c, name in enumerate(panels):
        if name == "outcome":
            continue
        cb = fig.colorbar(images[name], ax=axes[:, c], location="bottom", shrink=0.9,
                          aspect=28, pad=0.02)
        cb.set_label(spec[name][3], fontsize=8.5)
        cb.ax.tick_params(labelsize=8)
        if name == "strides":
            from matplotlib.ticker import MaxNLocator

            cb.ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if name == "error":
            from matplotlib.ticker import FuncFormatter, LogLocator

            cb.ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 3.0)))
            cb.ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            cb.ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
            cb.ax.axvline(tol, color="black", lw=2)
            cb.ax.text(tol, 1.05, f"tol {tol:g} %", transform=cb.ax.get_xaxis_transform(),
                       ha="center", va="bottom", fontsize=8)
    # legend of the outcomes (and the marks)
    total = sum(s["counts"].sum(axis=(0, 1)) for _, s in stats)
    present = [i for i, o in enumerate(OUTCOMES) if total[i] > 0 or o in ("converged", "survived")]
    handles = [Patch(facecolor=OUTCOME_COLORS[OUTCOMES[i]], edgecolor="black", lw=0.5,
                     label=f"{OUTCOME_LABELS.get(OUTCOMES[i], 'failed: ' + OUTCOMES[i])} "
                           f"({int(total[i])})") for i in present]
    if mx is not None or my is not None:
        handles.append(axes[0, 0].get_legend_handles_labels()[0][0])
    if contour_ok:
        handles.append(plt.Line2D([], [], color="black", lw=1.1,
                                  label="converged-region boundary"))
    handles.append(Patch(facecolor=MISSING_COLOR, edgecolor="black", lw=0.5,
                         label="grey: no value"))
    fig.legend(handles=handles, loc="outside right upper", fontsize=8.5, frameon=False,
               title="outcome (configurations)", title_fontsize=9)
    if title is None:
        attrs = ds.attrs
        fixed = []
        if "strategy" not in ds.coords and "param_strategy" in attrs:
            fixed.append(f"strategy {STRATEGIES[int(attrs['param_strategy'])].upper()}")
        if "controller" not in ds.coords and "param_controller" in attrs:
            fixed.append(f"controller {CONTROLLERS[int(attrs['param_controller'])]}")
        if "terrain" not in ds.coords and "terrain" in attrs:
            fixed.append(f"terrain {attrs['terrain']}")
        n_cfg = int(np.prod([ds.sizes[d] for d in dims]))
        line1 = (f"Stability map over {x}" + (f" and {y}" if y else "") +
                 f": {n_cfg} configurations, {int(attrs.get('n_strides', 0))} strides"
                 + (", " + ", ".join(fixed) if fixed else ""))
        line2 = (f"converged = survived and the last {int(attrs.get('tol_last', report.K_LAST))} "
                 f"apexes within {tol:g} % in height and speed")
        if reduced:
            line2 += (f"\neach cell: {nsamp} samples over {', '.join(reduced_over)} (fractions, "
                      "most frequent outcome, medians)")
        title = line1 + "\n" + line2
    fig.suptitle(title, fontsize=11)
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig


def tuning_figure(history, path: str, *, title: str | None = None, dpi: int = 120) -> str:
    """Loss and tuned parameters against optimiser step (a :func:`slipjax.tune.tune` history).

    ``history`` is a dict with lists ``step`` and ``loss`` (the training objective) and
    ``params``, a dict name -> values per step (as :attr:`slipjax.tune.TuneResult.history`
    or the ``history`` of ``checkpoint.json``). Top panel: the loss on a log axis with the
    lowest point marked; below it one panel per parameter. Writes a PNG to ``path``.
    """
    step = np.asarray(history["step"], float)
    loss = np.asarray(history["loss"], float)
    params = dict(history["params"])
    n = len(params)
    fig, axes = plt.subplots(1 + n, 1, figsize=(7.5, 2.6 + 1.9 * n), sharex=True, squeeze=False,
                             constrained_layout=True)
    axes = axes[:, 0]
    best = int(np.argmin(loss)) if loss.size else 0
    ax = axes[0]
    ax.plot(step, loss, "-o", color=COM_COLOR, ms=3, lw=1.4, label="training objective")
    if loss.size:
        ax.plot(step[best], loss[best], "*", color=FAIL_COLOR, ms=12,
                label=f"lowest: {loss[best]:.4g} at step {int(step[best])}")
    if loss.size and np.all(loss > 0):
        ax.set_yscale("log")
    ax.set_ylabel("loss")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8.5, frameon=False)
    for ax, (name, values) in zip(axes[1:], params.items()):
        v = np.asarray(values, float)
        ax.plot(step, v, "-o", color=STANCE_COLOR, ms=3, lw=1.4)
        if v.size:
            ax.axhline(v[best], color=FAIL_COLOR, lw=0.8, ls="--")
            ax.annotate(f"{v[0]:.4g} -> {v[best]:.4g}", xy=(0.01, 0.93), xycoords="axes fraction",
                        va="top", fontsize=8.5)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("optimiser step")
    axes[-1].xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    fig.suptitle(title or f"Tuning {', '.join(params)}: training objective and parameters",
                 fontsize=11)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def floquet_map(ds, path: str, *, x: str = "mu", y: str = "k", title: str | None = None):
    """Spectral radius of the return map beside the sweep's convergence region (a PNG).

    ``ds``: the :class:`xarray.Dataset` of ``sweeps/floquet.py`` over two axes ``x`` and
    ``y`` with ``rho`` (spectral radius of ``DP`` at the fixed point, NaN where none),
    ``exists``, ``converged`` and ``survived`` (the sweep's). Left: ``rho`` (blue below 1,
    red above, on a scale centred at 1); right: converged / survived but not converged /
    failed. Both panels share their axes, draw the contour ``rho = 1`` and mark with ``x``
    the cells where no fixed point was found; dots on the right mark the cells where
    ``rho < 1`` and ``converged`` disagree, and, if ``ds`` has the fixed point's errors
    ``e_h_star`` and ``e_v_star``, a dashed contour where the larger of them is ``tol``
    (attribute ``tol``, default 0.01): a stable fixed point outside that band is never
    "converged" by the sweep's definition.
    """
    from matplotlib.colors import ListedColormap, TwoSlopeNorm

    da = ds["rho"].transpose(y, x)
    xs, ys = np.asarray(ds[x], float), np.asarray(ds[y], float)

    def edges(v):
        if v.size == 1:
            return np.array([v[0] - 0.5, v[0] + 0.5])
        mid = 0.5 * (v[1:] + v[:-1])
        return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])

    xe, ye = edges(xs), edges(ys)
    exists = np.asarray(ds["exists"].transpose(y, x), bool)
    rho = np.ma.masked_where(~exists, np.nan_to_num(np.asarray(da, float), nan=1.0))
    conv = np.asarray(ds["converged"].transpose(y, x), bool)
    surv = np.asarray(ds["survived"].transpose(y, x), bool)
    vmax = float(max(2.0, min(3.0, rho.max() if rho.count() else 2.0)))
    norm = TwoSlopeNorm(vmin=0.0, vcenter=1.0, vmax=vmax)
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 5.2), sharex=True, sharey=True)
    X, Y = np.meshgrid(xs, ys)
    a0, a1 = axes
    mesh = a0.pcolormesh(xe, ye, rho, cmap="RdBu_r", norm=norm, shading="flat")
    cb = fig.colorbar(mesh, ax=a0, extend="max" if rho.count() and rho.max() > vmax else "neither")
    cb.set_label(r"spectral radius $\rho(DP(z^*))$")
    cats = np.where(conv, 2, np.where(surv, 1, 0))
    cmap = ListedColormap(["#d9d9d9", "#f2c14e", BAND_COLOR])
    a1.pcolormesh(xe, ye, cats, cmap=cmap, vmin=-0.5, vmax=2.5, shading="flat")
    contour = rho.count() and (rho < 1).any() and (rho > 1).any()
    for ax in axes:
        if contour:
            ax.contour(X, Y, rho, levels=[1.0], colors="k", linewidths=1.6)
        if (~exists).any():
            ax.plot(X[~exists], Y[~exists], "x", color="k", ms=5, mew=1.0)
        ax.set_xlabel(f"{x} [{ds[x].attrs.get('units', '')}]")
    a0.set_ylabel(f"{y} [{ds[y].attrs.get('units', '')}]")
    stable = exists & (np.asarray(ds["rho"].transpose(y, x).fillna(0.0)) < 1.0)
    wrong = stable != conv
    if wrong.any():
        a1.plot(X[wrong], Y[wrong], "o", color="k", ms=3)
    band = False
    if "e_h_star" in ds and "e_v_star" in ds:
        tol = float(ds.attrs.get("tol", 0.01))
        err = np.maximum(np.abs(ds["e_h_star"].transpose(y, x).values),
                         np.abs(ds["e_v_star"].transpose(y, x).values))
        err = np.ma.masked_where(~exists, np.nan_to_num(err, nan=0.0))
        band = bool(err.count() and (err < tol).any() and (err > tol).any())
        if band:
            a1.contour(X, Y, err, levels=[tol], colors="#5a2d82", linewidths=1.4,
                       linestyles="--")
    agree = 1.0 - wrong.mean()
    a0.set_title(r"Floquet: $\rho$ at the fixed point (x: none found)", fontsize=10)
    a1.set_title(f"sweep: converged (agreement with rho < 1: {100 * agree:.1f} %)", fontsize=10)
    handles = [plt.Line2D([], [], color="k", lw=1.6, label=r"$\rho = 1$")]
    if band:
        handles.append(plt.Line2D([], [], color="#5a2d82", lw=1.4, ls="--",
                                  label=r"fixed point's $\max(|e_h^*|, |e_v^*|)$ = tol"))
    handles += [
               plt.Line2D([], [], ls="", marker="x", color="k", label="no fixed point found"),
               plt.Line2D([], [], ls="", marker="o", ms=3, color="k",
                          label=r"($\rho<1$) $\neq$ converged"),
               plt.Rectangle((0, 0), 1, 1, color=BAND_COLOR, label="converged"),
               plt.Rectangle((0, 0), 1, 1, color="#f2c14e", label="survived, not converged"),
               plt.Rectangle((0, 0), 1, 1, color="#d9d9d9", label="failed")]
    a1.legend(handles=handles, fontsize=7.5, loc="upper left", bbox_to_anchor=(1.02, 1.0),
              frameon=False)
    if title is None:
        title = "Floquet multipliers of the apex return map vs. empirical convergence"
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _spring_xy(hip, foot, coils: int = 6, width: float = 0.035) -> np.ndarray:
    """Vertices of the leg drawn by :func:`_spring` (link, zig-zag spring, link), shape (n, 2).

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


def animate(rec, params: Params, terrain: Terrain, path: str, *, fps: int = 20,
            speed: float = 1.0, max_seconds: float = 10.0, window: float = 5.0, dpi: int = 100,
            scenario: str | None = None) -> str:
    """Animation of one run on its terrain, written to ``path`` (GIF, or MP4 with ffmpeg).

    Draws the body (a circle at the COM), the leg as a zig-zag spring between the hip
    (the COM) and the foot, the foot, the ground ``h(x)`` and the trail of the COM. The
    motion is that of :func:`trajectory` (ballistic flight arcs, recorded stance states,
    linearly interpolated between them): in stance the foot is the recorded foothold
    (``foot_x``, ``foot_y``) and the spring compresses with the leg length ``r < r0``; in
    flight the massless leg is drawn at rest length ``r0``, at the touchdown angle
    ``theta_td`` of the coming stance during the descent, and at the liftoff angle
    ``lo_theta`` during the ascent (the model sets the leg to the next ``theta_td`` at
    apex); after a failure it hangs at the last angle.

    Args:
        rec: NumPy :class:`slipjax.Records` of one run, with ``SimConfig(save_stance >= 2)``.
        params, terrain: the run's parameters and terrain.
        path: output file; ``.mp4`` uses ``matplotlib.animation.FFMpegWriter`` (needs
            ffmpeg), anything else ``PillowWriter`` (GIF).
        fps: frames per second of the animation.
        speed: simulated seconds per second of animation (1: real time).
        max_seconds: longest animation [s]; a longer run is shown from its start only.
        window: width of the view that follows the runner [m] (its height is 0.3 of
            that: equal scales).
        dpi: resolution (the figure is 8 x 3 inches).
        scenario: shown in the title.

    Returns ``path``.
    """
    from matplotlib import animation

    if fps <= 0 or speed <= 0 or max_seconds <= 0:
        raise ValueError("fps, speed and max_seconds must be > 0")
    tr = trajectory(rec, params, terrain=terrain)
    r0 = float(params.r0)
    pieces = tr.pieces or [dict(t=np.asarray([float(rec.apex_t[0])]),
                                x=np.asarray([float(rec.apex_x[0])]),
                                y=np.asarray([float(rec.apex_y[0])]), phase="flight", cycle=1,
                                href=float(rec.apex_href[0]))]
    t_lo = float(pieces[0]["t"][0])
    t_hi = float(pieces[-1]["t"][-1])
    t_hi = min(t_hi, t_lo + max_seconds * speed)
    n_frames = max(2, int(round((t_hi - t_lo) / speed * fps)) + 1)
    times = np.linspace(t_lo, t_hi, n_frames)
    # the COM path as one time series (for the trail and the camera)
    T_all = np.concatenate([p["t"] for p in pieces])
    X_all = np.concatenate([p["x"] for p in pieces])
    Y_all = np.concatenate([p["y"] for p in pieces])
    starts = np.asarray([float(p["t"][0]) for p in pieces])
    theta_td = np.asarray(rec.theta_td, float)
    lo_theta = np.asarray(rec.lo_theta, float)
    foot_x, foot_y = np.asarray(rec.foot_x, float), np.asarray(rec.foot_y, float)
    td_t = np.asarray(rec.td_t, float)

    def state(t):
        """(x, y, foot, phase) at time ``t``."""
        j = int(np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(pieces) - 1))
        p = pieces[j]
        x = float(np.interp(t, p["t"], p["x"]))
        y = float(np.interp(t, p["t"], p["y"]))
        i = int(p["cycle"]) - 1
        if p["phase"] == "stance":
            return x, y, (foot_x[i], foot_y[i]), "stance"
        if p["phase"] == "flight" and t <= td_t[i] + 1e-12 and float(p["t"][0]) < td_t[i]:
            th = theta_td[i]  # descent to the touchdown of stride i + 1
        else:
            th = lo_theta[i] if np.isfinite(lo_theta[i]) else theta_td[i]
        return x, y, (x + r0 * math.sin(th), y - r0 * math.cos(th)), p["phase"]

    xs_lo = float(X_all.min()) - window
    xs_hi = float(X_all.max()) + window
    seen = (T_all >= t_lo) & (T_all <= t_hi)
    y_floor = float(min(height_np(terrain, np.linspace(xs_lo, xs_hi, 800)).min(),
                        Y_all[seen].min() - r0)) - 1.0

    fig = plt.figure(figsize=(8, 3), dpi=dpi)
    ax = fig.add_axes([0.07, 0.15, 0.9, 0.72])
    aspect = (0.72 * 3.0) / (0.9 * 8.0)  # axes height / width [in / in]
    _ground(ax, terrain, xs_lo, xs_hi, y_floor)
    trail, = ax.plot([], [], color=COM_COLOR, lw=1.0, alpha=0.7, zorder=3)
    leg, = ax.plot([], [], color="k", lw=1.5, solid_joinstyle="round", zorder=4)
    foot_dot, = ax.plot([], [], "o", color="k", ms=4, zorder=4)
    body = plt.Circle((0.0, 0.0), 0.07 * r0, color=STANCE_COLOR, zorder=5)
    ax.add_patch(body)
    label = ax.text(0.01, 0.96, "", transform=ax.transAxes, va="top", fontsize=8)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title(_title(params, scenario), fontsize=8)
    status = report.status_name(rec.status)
    t_fail = tr.end[0] if tr.failed else np.inf

    def draw(k):
        t = float(times[k])
        x, y, foot, phase = state(t)
        m = T_all <= t
        trail.set_data(np.append(X_all[m], x), np.append(Y_all[m], y))
        pts = _spring_xy((x, y), foot)
        leg.set_data(pts[:, 0], pts[:, 1])
        foot_dot.set_data([foot[0]], [foot[1]])
        body.center = (x, y)
        body.set_color(FAIL_COLOR if t >= t_fail else (STANCE_COLOR if phase == "stance"
                                                      else COM_COLOR))
        x_lo = x - 0.35 * window
        ax.set_xlim(x_lo, x_lo + window)
        g_lo = float(height_np(terrain, np.linspace(x_lo, x_lo + window, 50)).min()) - 0.1
        ax.set_ylim(g_lo, g_lo + window * aspect)  # equal scales on both axes
        label.set_text(f"t = {t:5.2f} s   {phase}" + (f"   {status}" if t >= t_fail else ""))
        return trail, leg, foot_dot, body, label

    ani = animation.FuncAnimation(fig, draw, frames=n_frames, blit=False)
    if str(path).lower().endswith(".mp4"):
        writer = animation.FFMpegWriter(fps=fps, bitrate=800)
    else:
        writer = animation.PillowWriter(fps=fps)
    try:
        ani.save(path, writer=writer, dpi=dpi)
    finally:
        plt.close(fig)
    return path
