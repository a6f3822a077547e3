"""Independent reference ("oracle") simulator for slipjax tests.

A plain numpy/scipy implementation of the model of docs/model.md (SLIP running with
Han et al.'s Hybrid Feedback Control).  It shares no code with slipjax and
exists only so the tests can compare against it.  Clarity beats speed.

Method
------
Every phase is integrated with ``scipy.integrate.solve_ivp(method="DOP853")``
and terminal events (guards), so event times are root-found on the dense
output, never snapped to a grid.  Every guard ``g`` is written so that it
fires when it crosses zero from + to - (``direction=-1``); it also fires at
the very start of a (sub)segment if ``g <= 0`` there (this implements the
docs/model.md#events "at once" rules: BOTTOM if rdot >= 0 at touchdown, LIFTOFF if F <= 0
at BOTTOM, the touchdown on a riser, a failure already true at an event).

Terrain discontinuities: the terrain is evaluated with the *tracked cell* of
a point (the COM, and in descent also the foot), i.e. with that cell's
linear formula, so every guard is smooth inside a segment.  Each tracked point
crossing a cell edge is itself a terminal event; integration is restarted
there with the new cell, and the guards are re-checked at the restart (a
touchdown guard that jumped from + to - at a riser fires at that instant).

Choices where docs/model.md is silent (documented here):
- Flight time (for ``no_touchdown``) is counted from liftoff (from apex 0 in
  stride 1), ascent included; stance time from touchdown.
- ``td_theta``/``lo_theta`` are the geometric leg angles atan2(px - x, y - py);
  ``theta_td`` is the angle decided at the apex (they differ only on a riser).
- RIC: ``ric_end_t = t_B + dt_imp``, or the liftoff time if liftoff comes
  first.  With controller "fixed" or strategy "none" no compensation is
  applied at all and ``ric_end_t`` stays nan.
- The angle clip follows the brief: if |arg| >= 1, arg = 0.99 * sign(arg).
- Unreached entries are nan (floats), False (flags) or "" (``lo_kind``).
"""
import numpy as np
from scipy.integrate import solve_ivp

STRIDE_KEYS = ("td_t td_x td_y td_vx td_vy td_theta foot_x foot_y bottom_t bottom_r "
               "lo_t lo_x lo_y lo_vx lo_vy lo_r lo_theta theta_td dE_plus dE_minus "
               "E_td E_lo W_comp W_damp ric_end_t").split()
APEX_KEYS = "apex_t apex_x apex_y apex_href apex_vx apex_E".split()
# A point leaves its cell backward once it is EDGE_EPS metres left of the edge.
# The offset keeps a point resting exactly on an edge (in-place hopping at x0 =
# an edge) from re-triggering the edge event forever; cells are right-continuous
# so the point at x == edge belongs to the cell after it.
EDGE_EPS = 1e-10


class Terrain:
    """h(x) = heights[i] + slopes[i] * (x - edges[max(i-1, 0)]), i = cell of x."""

    def __init__(self, terrain):
        e, h, s = (np.asarray(a, dtype=float) for a in terrain)
        assert h.shape == s.shape == (e.size + 1,)
        self.edges, self.heights, self.slopes = e, h, s

    def cell(self, x):
        """Cell index of x (right-continuous: an edge belongs to the cell after it)."""
        return int(np.searchsorted(self.edges, x, side="right"))

    def h_cell(self, x, c):
        """Height from cell c's linear formula (smooth, extended beyond the cell)."""
        return self.heights[c] + self.slopes[c] * (x - self.edges[max(c - 1, 0)])

    def h(self, x):
        return self.h_cell(x, self.cell(x))


def _integrate(rhs, t0, s0, t_end, guards, tracks, terrain, rtol, atol):
    """Integrate ``rhs`` from (t0, s0) until a guard fires or t_end is reached.

    guards: dict name -> g(t, s, cells); fires on a + to - crossing, or at the
            start of any sub-segment if g <= 0 there.
    tracks: list of functions s -> x-coordinate whose terrain cell is tracked;
            ``cells[j]`` is passed to the guards.  Edge crossings split the
            integration.
    Returns (name or None if t_end was reached, t, s, cells).
    """
    edges = terrain.edges
    cells = [terrain.cell(f(s0)) for f in tracks]
    t, s = float(t0), np.array(s0, dtype=float)
    while True:
        if not np.all(np.isfinite(s)):
            return "non_finite", t, s, cells
        for name, g in guards.items():
            if g(t, s, cells) <= 0:
                return name, t, s, cells
        if t >= t_end:
            return None, t, s, cells
        events, labels = [], []
        for name, g in guards.items():
            events.append(lambda tt, ss, g=g: g(tt, ss, cells))
            labels.append(name)
        for j, f in enumerate(tracks):
            c = cells[j]
            if c < edges.size:    # right edge of the cell, crossed moving forward
                events.append(lambda tt, ss, f=f, e=edges[c]: e - f(ss))
                labels.append((j, +1))
            if c > 0:             # left edge, crossed moving backward (see EDGE_EPS)
                events.append(lambda tt, ss, f=f, e=edges[c - 1]: f(ss) - e + EDGE_EPS)
                labels.append((j, -1))
        for ev in events:
            ev.terminal, ev.direction = True, -1
        sol = solve_ivp(rhs, (t, t_end), s, method="DOP853", rtol=rtol, atol=atol,
                        events=events)
        if sol.status == 0:
            t, s = float(t_end), sol.y[:, -1]
            continue                      # re-check guards at t_end, then return None
        if sol.status != 1:
            return "non_finite", t, s, cells
        k = min((i for i, te in enumerate(sol.t_events) if te.size),
                key=lambda i: sol.t_events[i][0])
        t, s = float(sol.t_events[k][0]), sol.y_events[k][0]
        if isinstance(labels[k], str):
            return labels[k], t, s, cells
        j, step = labels[k]
        cells[j] += step                  # loop: guards re-checked in the new cell


def simulate(p, terrain, n_strides, *, strategy="vsc", controller="hfc", ts_mode="paper",
             rtol=1e-12, atol=1e-12, max_flight=2.0, max_stance=2.0):
    """Simulate ``n_strides`` strides (apex to apex) of the HFC-controlled SLIP.

    p: dict with m, k, c, r0, g, mu, y_des, xd_des, x0, y0, vx0, theta_td, dt_imp.
    terrain: (edges, heights, slopes), see ``Terrain``.
    strategy: "vsc" | "cfc" | "ric" | "none";  controller: "hfc" | "fixed";
    ts_mode: "paper" (Ts = pi sqrt(m/k)) | "measured" (previous stance duration).
    Returns a dict: status, fail_stride, apex arrays (n_strides+1), stride arrays
    (n_strides), angle_saturated, stiffness_saturated, lo_kind.
    """
    assert strategy in ("vsc", "cfc", "ric", "none") and controller in ("hfc", "fixed")
    assert ts_mode in ("paper", "measured")
    m, k, c, r0, g = (float(p[key]) for key in ("m", "k", "c", "r0", "g"))
    mu, y_des, xd_des = float(p["mu"]), float(p["y_des"]), float(p["xd_des"])
    dt_imp = float(p["dt_imp"])
    ter = Terrain(terrain)
    comp = "none" if controller == "fixed" else strategy
    E_des = 0.5 * m * xd_des ** 2 + m * g * y_des
    Ts_paper = np.pi * np.sqrt(m / k)
    N = int(n_strides)

    out = {key: np.full(N + 1, np.nan) for key in APEX_KEYS}
    out.update({key: np.full(N, np.nan) for key in STRIDE_KEYS})
    out["angle_saturated"] = np.zeros(N, bool)
    out["stiffness_saturated"] = np.zeros(N, bool)
    out["lo_kind"] = np.array([""] * N, dtype=object)
    out["status"], out["fail_stride"] = "ok", 0

    com_x = lambda s: s[0]
    g_fall = lambda t, s, cl: s[1] - ter.h_cell(s[0], cl[0]) - 0.2 * r0
    flight_rhs = lambda t, s: [s[2], s[3], 0.0, -g]

    def record_apex(i, t, s, href):
        for key, v in zip(APEX_KEYS, (t, s[0], s[1], href, s[2],
                                      0.5 * m * s[2] ** 2 + m * g * (s[1] - href))):
            out[key][i] = v

    # apex 0
    t = 0.0
    x0 = float(p["x0"])
    s = np.array([x0, ter.h(x0) + float(p["y0"]), float(p["vx0"]), 0.0])
    href = ter.h(x0)
    record_apex(0, t, s, href)
    t_flight0 = t
    xbar, Ts = float(p["vx0"]), Ts_paper       # first-stride rule
    dE_next = 0.0                               # dE_plus_1 = 0

    for n in range(1, N + 1):
        i = n - 1

        def fail(reason):
            out["status"], out["fail_stride"] = reason, n

        # ---- decisions at apex n-1 --------------------------------------
        if controller == "fixed":
            theta = float(p["theta_td"])
        else:
            arg = (xbar * Ts / 2.0 + mu * (s[2] - xd_des)) / r0
            if abs(arg) >= 1.0:
                arg = 0.99 * np.sign(arg)
                out["angle_saturated"][i] = True
            theta = float(np.arcsin(arg))
        dE_plus = dE_next if comp != "none" else 0.0
        out["theta_td"][i], out["dE_plus"][i] = theta, dE_plus
        st, ct = np.sin(theta), np.cos(theta)

        # ---- descent -> TOUCHDOWN ---------------------------------------
        foot_x = lambda s: s[0] + r0 * st
        g_td = lambda t, s, cl: s[1] - r0 * ct - ter.h_cell(s[0] + r0 * st, cl[1])
        if s[1] - r0 * ct - ter.h(foot_x(s)) <= 0:
            fail("stubbed")
            break
        name, t, s, cells = _integrate(flight_rhs, t, s, t_flight0 + max_flight,
                                       {"touchdown": g_td, "fall": g_fall},
                                       [com_x, foot_x], ter, rtol, atol)
        if name != "touchdown":
            fail(name or "no_touchdown")
            break
        px = s[0] + r0 * st
        py = ter.h_cell(px, cells[1])
        t_td = t

        def leg(s):
            """Leg vector, length and rate for the current foothold."""
            dx, dy = s[0] - px, s[1] - py
            r = np.hypot(dx, dy)
            return dx, dy, r, (dx * s[2] + dy * s[3]) / r

        def energy(s):
            """Eq. 10 relative to the foothold, nominal k."""
            r = leg(s)[2]
            return 0.5 * m * (s[2] ** 2 + s[3] ** 2) + m * g * (s[1] - py) + 0.5 * k * (r - r0) ** 2

        def stance_rhs(fcomp):
            def rhs(t, s):
                dx, dy, r, rd = leg(s)
                fc = fcomp(r)
                F = k * (r0 - r) - c * rd + fc
                return [s[2], s[3], F * dx / (m * r), F * dy / (m * r) - g, fc * rd, c * rd * rd]
            return rhs

        def force(s, fcomp):
            _, _, r, rd = leg(s)
            return k * (r0 - r) - c * rd + fcomp(r)

        _, _, r, _ = leg(s)
        for key, v in zip(("td_t", "td_x", "td_y", "td_vx", "td_vy", "td_theta", "foot_x", "foot_y",
                           "E_td"), (t, s[0], s[1], s[2], s[3], np.arctan2(px - s[0], s[1] - py),
                                     px, py, energy(s))):
            out[key][i] = v

        fail_guards = {"collapse": lambda t, s, cl: leg(s)[2] - 0.2 * r0, "fall": g_fall}
        if xd_des > 0:
            fail_guards["bounce_back"] = lambda t, s, cl: s[2]
        t_stance_end = t_td + max_stance

        # ---- compression -> BOTTOM --------------------------------------
        zero = lambda r: 0.0
        S = np.concatenate([s, [0.0, 0.0]])
        name, t, S, _ = _integrate(stance_rhs(zero), t, S, t_stance_end,
                                   {"bottom": lambda t, s, cl: -leg(s)[3], **fail_guards},
                                   [com_x], ter, rtol, atol)
        if name != "bottom":
            fail(name or "no_liftoff")
            break
        t_B, r_B = t, leg(S)[2]
        out["bottom_t"][i], out["bottom_r"][i] = t_B, r_B

        # ---- compensation force plan (acts after BOTTOM) ----------------
        segments = []            # list of (F_comp(r), end time)
        defl = r0 - r_B
        if comp == "vsc":
            dk = 2.0 * dE_plus / defl ** 2 if defl > 1e-9 else 0.0
            if k + dk < 0.1 * k:
                dk = -0.9 * k
                out["stiffness_saturated"][i] = True
            segments.append((lambda r, dk=dk: dk * (r0 - r), t_stance_end))
        elif comp == "cfc":
            fc = dE_plus / defl if defl > 1e-9 else 0.0
            segments.append((lambda r, fc=fc: fc, t_stance_end))
        elif comp == "ric":
            fr = np.sqrt(2.0 * m * dE_plus) / dt_imp if dE_plus > 0 else 0.0
            segments.append((lambda r, fr=fr: fr, min(t_B + dt_imp, t_stance_end)))
            segments.append((zero, t_stance_end))
        else:
            segments.append((zero, t_stance_end))

        # ---- decompression -> LIFTOFF -----------------------------------
        for j, (fcomp, t_end) in enumerate(segments):
            lo_guards = {"force": lambda t, s, cl, f=fcomp: force(s, f),
                         "length": lambda t, s, cl: r0 - leg(s)[2], **fail_guards}
            name, t, S, _ = _integrate(stance_rhs(fcomp), t, S, t_end, lo_guards,
                                       [com_x], ter, rtol, atol)
            if comp == "ric" and j == 0:
                out["ric_end_t"][i] = t
            if name is not None:
                break
        if name not in ("force", "length"):
            fail(name or "no_liftoff")
            break
        s = S[:4]
        _, _, r, _ = leg(S)
        E_lo = energy(S)
        for key, v in zip(("lo_t", "lo_x", "lo_y", "lo_vx", "lo_vy", "lo_r", "lo_theta", "E_lo",
                           "W_comp", "W_damp", "dE_minus"),
                          (t, s[0], s[1], s[2], s[3], r, np.arctan2(px - s[0], s[1] - py), E_lo,
                           S[4], S[5], out["E_td"][i] + dE_plus - E_lo)):
            out[key][i] = v
        out["lo_kind"][i] = name
        xbar = (s[0] - out["td_x"][i]) / (t - t_td)
        Ts = (t - t_td) if ts_mode == "measured" else Ts_paper
        dE_next = E_des + out["dE_minus"][i] - E_lo
        if s[3] <= 0:
            fail("no_apex")
            break

        # ---- ascent -> APEX ---------------------------------------------
        t_flight0 = t
        name, t, s, _ = _integrate(flight_rhs, t, s, t_flight0 + max_flight,
                                   {"apex": lambda t, s, cl: s[3], "fall": g_fall},
                                   [com_x], ter, rtol, atol)
        if name != "apex":
            fail(name or "no_touchdown")
            break
        href = py
        record_apex(n, t, s, href)
    return out


PAPER = dict(m=23.6, k=6000.0, c=10.0, r0=0.74, g=9.81, mu=0.1, y_des=0.84, xd_des=2.8,
             x0=0.0, y0=0.84, vx0=2.8, theta_td=0.3, dt_imp=1e-3)
FLAT = (np.array([0.0]), np.zeros(2), np.zeros(2))
