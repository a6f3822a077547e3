"""Animation of one run on its terrain (GIF, or MP4 with ffmpeg)."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

from ..model import records
from ..model.params import Params
from ..model.terrain import Terrain, height_np
from .common import COM_COLOR, FAIL_COLOR, STANCE_COLOR, draw_ground, spring_xy, run_title
from .runs import apex_piece, trajectory


def animate(rec, params: Params, terrain: Terrain, path: str, *, fps: int = 20,
            speed: float = 1.0, max_seconds: float = 10.0, window: float = 5.0, dpi: int = 100,
            scenario: str | None = None) -> str:
    """Animation of one run on its terrain, written to ``path`` (GIF, or MP4 with ffmpeg).

    Draws the body (a circle at the COM), the leg as a zig-zag spring between the hip
    (the COM) and the foot, the foot, the ground ``h(x)`` and the trail of the COM. The
    motion is that of :func:`slipjax.plot.trajectory` (ballistic flight arcs, recorded
    stance states, linearly interpolated between them): in stance the foot is the
    recorded foothold (``foot_x``, ``foot_y``) and the spring compresses with the leg
    length ``r < r0``; in flight the massless leg is drawn at rest length ``r0``, at the
    touchdown angle ``theta_td`` of the coming stance during the descent, and at the
    liftoff angle ``lo_theta`` during the ascent (the model sets the leg to the next
    ``theta_td`` at apex); after a failure it hangs at the last angle.

    Args:
        rec: NumPy :class:`slipjax.Records` of one run, with ``SimConfig(save_stance >= 2)``.
        params: the run's parameters.
        terrain: the run's terrain.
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
    from matplotlib import animation  # only when animating

    if fps <= 0 or speed <= 0 or max_seconds <= 0:
        raise ValueError("fps, speed and max_seconds must be > 0")
    tr = trajectory(rec, params, terrain=terrain)
    r0 = float(params.r0)
    pieces = tr.pieces or [apex_piece(rec)]
    t_lo = float(pieces[0]["t"][0])
    t_hi = min(float(pieces[-1]["t"][-1]), t_lo + max_seconds * speed)
    n_frames = max(2, int(round((t_hi - t_lo) / speed * fps)) + 1)
    times = np.linspace(t_lo, t_hi, n_frames)
    # the COM path as one time series (for the trail and the camera)
    T_all, X_all, Y_all = (np.concatenate([p[k] for p in pieces]) for k in ("t", "x", "y"))
    state = _state_at(rec, r0, pieces)
    xs_lo = float(X_all.min()) - window
    xs_hi = float(X_all.max()) + window
    seen = (T_all >= t_lo) & (T_all <= t_hi)
    y_floor = float(min(height_np(terrain, np.linspace(xs_lo, xs_hi, 800)).min(),
                        Y_all[seen].min() - r0)) - 1.0

    fig = plt.figure(figsize=(8, 3), dpi=dpi)
    ax = fig.add_axes([0.07, 0.15, 0.9, 0.72])
    aspect = (0.72 * 3.0) / (0.9 * 8.0)  # axes height / width [in / in]
    draw_ground(ax, terrain, xs_lo, xs_hi, y_floor)
    trail, leg, foot_dot, body, label = _artists(ax, r0)
    ax.set_title(run_title(params, scenario), fontsize=8)
    status = records.status_name(rec.status)
    t_fail = tr.end[0] if tr.failed else np.inf

    def draw(k):
        t = float(times[k])
        x, y, foot, phase = state(t)
        m = T_all <= t
        trail.set_data(np.append(X_all[m], x), np.append(Y_all[m], y))
        pts = spring_xy((x, y), foot)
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


def _state_at(rec, r0, pieces):
    """A function of time ``t`` [s] giving ``(x, y, foot, phase)``: the COM (interpolated
    in its piece), the foot (the foothold in stance, else at rest length ``r0`` at the leg
    angle of the coming touchdown or of the last liftoff) and the phase."""
    starts = np.asarray([float(p["t"][0]) for p in pieces])
    theta_td = np.asarray(rec.theta_td, float)
    lo_theta = np.asarray(rec.lo_theta, float)
    foot_x, foot_y = np.asarray(rec.foot_x, float), np.asarray(rec.foot_y, float)
    td_t = np.asarray(rec.td_t, float)

    def state(t):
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

    return state


def _artists(ax, r0):
    """The animated artists on ``ax``: COM trail, leg, foot, body and the time label."""
    trail, = ax.plot([], [], color=COM_COLOR, lw=1.0, alpha=0.7, zorder=3)
    leg, = ax.plot([], [], color="k", lw=1.5, solid_joinstyle="round", zorder=4)
    foot_dot, = ax.plot([], [], "o", color="k", ms=4, zorder=4)
    body = plt.Circle((0.0, 0.0), 0.07 * r0, color=STANCE_COLOR, zorder=5)
    ax.add_patch(body)
    label = ax.text(0.01, 0.96, "", transform=ax.transAxes, va="top", fontsize=8)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    return trail, leg, foot_dot, body, label
