"""The hybrid integrator: a scan over strides around one loop over each stance.

One stride runs APEX -> descent -> TOUCHDOWN -> compression -> BOTTOM -> decompression
-> LIFTOFF -> ascent -> APEX (SPEC §2). Flight is closed form (:mod:`slipjax.flight`);
stance is fixed-step RK4 with events located inside the step (:mod:`slipjax.events`).
Everything that happens once a stride (control, flight, recording) sits in the outer
``lax.scan`` and not in the per-step loop, so under ``vmap`` a batch pays for it once a
stride, not once a step; every iteration of the stance loop is one uniform RK4 step
(a normal step, or the redo of a step with the located event length).

:func:`simulate` is written for ONE robot; ``jit`` and ``vmap`` are applied at the edge
(:mod:`slipjax.run`, :mod:`slipjax.sweep`). A sample that fails freezes at its last good
state with a status code; nothing it computes afterwards can reach another sample.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from . import control, flight
from .dynamics import Comp, Leg, leg_angle, leg_energy, leg_force, leg_geometry, rk4_step, stance_rates
from .events import BOTTOM, LO_F, LO_R, guards, hermite_root, safe_div, tolerances
from .params import RIC, Params, SimConfig
from .terrain import Terrain, height

# Status codes (SPEC §4).
STATUSES = ("ok", "fall", "collapse", "no_touchdown", "no_apex", "no_liftoff", "bounce_back",
            "stubbed", "non_finite", "trip_limit")
OK, FALL, COLLAPSE, NO_TOUCHDOWN, NO_APEX, NO_LIFTOFF, BOUNCE_BACK, STUBBED, NON_FINITE, TRIP_LIMIT = range(10)

# Stance sub-phases.
COMPRESSION, DECOMPRESSION, COASTING, LIFTED, FAILED = range(5)

# How far each stride got (the ``reached`` record).
REACHED_NONE, REACHED_TD, REACHED_BOTTOM, REACHED_LO, REACHED_APEX = range(5)


def _select(pred, a, b):
    """``a`` where ``pred`` else ``b``, leaf by leaf over two pytrees of one structure."""
    return jax.tree_util.tree_map(lambda u, v: jnp.where(pred, u, v), a, b)


class StanceCarry(NamedTuple):
    t: jnp.ndarray  # time [s]
    s: jnp.ndarray  # (6,) stance state (x, y, vx, vy, W_comp, W_damp)
    f: jnp.ndarray  # (6,) its rates, the next step's first RK4 stage
    phase: jnp.ndarray  # COMPRESSION, DECOMPRESSION, COASTING (RIC impulse over), LIFTED, FAILED
    comp: Comp
    t_end: jnp.ndarray  # end of the RIC impulse [s]
    redo: jnp.ndarray  # the next iteration redoes the last step with length tau
    tau: jnp.ndarray
    ev: jnp.ndarray  # guard being located
    newton: jnp.ndarray  # Newton refinements done on it
    t_b: jnp.ndarray  # BOTTOM time [s]
    r_b: jnp.ndarray  # BOTTOM leg length [m]
    stiff_sat: jnp.ndarray
    lo_kind: jnp.ndarray  # which liftoff guard fired (LO_F or LO_R)
    ev_res: jnp.ndarray  # (3,) guard residual at its located event (BOTTOM, LIFTOFF, RIC end)
    f_peak: jnp.ndarray  # peak axial leg force [N]
    fc_peak: jnp.ndarray  # peak |F_comp| [N]
    fr_peak: jnp.ndarray  # peak friction ratio |Fx / Fy| while the leg pushes
    status: jnp.ndarray
    trips: jnp.ndarray  # loop iterations used
    dense: jnp.ndarray  # (save_stance, 2) saved COM positions
    n_dense: jnp.ndarray


class ApexState(NamedTuple):
    """State at an apex: the robot, and the controller's memory (a Markov state of HFC)."""

    t: jnp.ndarray
    x: jnp.ndarray
    y: jnp.ndarray  # absolute COM height [m]
    vx: jnp.ndarray
    href: jnp.ndarray  # foothold height the apex is measured above [m]
    xbar: jnp.ndarray  # average forward speed of the previous stance [m/s] (vx0 at first)
    ts_prev: jnp.ndarray  # duration of the previous stance [s] (pi sqrt(m/k) at first)
    dE_plus: jnp.ndarray  # compensation planned for the next stance [J] (0 at first)
    t_lo: jnp.ndarray  # time of the last liftoff (start of the current flight) [s]
    status: jnp.ndarray
    fail_stride: jnp.ndarray


class Records(NamedTuple):
    """Results of a run (fixed shapes). Per-stride arrays are indexed by stride - 1.

    ``apex_*`` have ``n_strides + 1`` entries, index 0 the initial apex. Entries past a
    failure hold 0 (the fill value); ``reached`` says how far each stride got (0 none,
    1 touchdown, 2 bottom, 3 liftoff, 4 apex), ``status`` and ``fail_stride`` (1-based,
    0 if the run did not fail) say why.
    """

    status: jnp.ndarray
    fail_stride: jnp.ndarray
    apex_t: jnp.ndarray
    apex_x: jnp.ndarray
    apex_y: jnp.ndarray
    apex_href: jnp.ndarray
    apex_vx: jnp.ndarray
    apex_E: jnp.ndarray
    reached: jnp.ndarray
    theta_td: jnp.ndarray  # decided touchdown angle [rad]
    dE_plus: jnp.ndarray  # compensation planned for the stance [J]
    angle_saturated: jnp.ndarray
    stiffness_saturated: jnp.ndarray
    td_t: jnp.ndarray
    td_x: jnp.ndarray
    td_y: jnp.ndarray
    td_vx: jnp.ndarray
    td_vy: jnp.ndarray
    td_theta: jnp.ndarray  # actual leg angle at touchdown (differs from theta_td on a riser)
    td_r: jnp.ndarray
    foot_x: jnp.ndarray
    foot_y: jnp.ndarray
    E_td: jnp.ndarray
    bottom_t: jnp.ndarray
    bottom_r: jnp.ndarray
    ric_end_t: jnp.ndarray
    lo_t: jnp.ndarray
    lo_x: jnp.ndarray
    lo_y: jnp.ndarray
    lo_vx: jnp.ndarray
    lo_vy: jnp.ndarray
    lo_r: jnp.ndarray
    lo_theta: jnp.ndarray
    lo_kind: jnp.ndarray  # 1: force reached zero, 2: rest length reached
    E_lo: jnp.ndarray
    dE_minus: jnp.ndarray
    W_comp: jnp.ndarray  # compensation work over the stance [J]
    W_damp: jnp.ndarray  # damper dissipation over the stance [J]
    peak_force: jnp.ndarray  # [N]
    peak_comp_force: jnp.ndarray  # [N]
    peak_friction: jnp.ndarray  # |Fx/Fy|
    stance_steps: jnp.ndarray  # RK4 iterations the stance used (event redos included)
    guard_residual: jnp.ndarray  # (n, 3) |guard| at BOTTOM, LIFTOFF, RIC end
    stance_xy: jnp.ndarray  # (n, save_stance, 2) COM positions in stance, if saved
    stance_n: jnp.ndarray  # how many of them are filled


def _comp_rates(s, leg: Leg, comp: Comp):
    """The part of :func:`stance_rates` that depends on the compensation force."""
    dx, dy, r, rdot = leg_geometry(s, leg)
    fc = comp.a + comp.b * (leg.r0 - r)
    z = jnp.zeros_like(fc)
    return jnp.stack([z, z, fc * dx / (leg.m * r), fc * dy / (leg.m * r), fc * rdot, z])


def _stance(p: Params, leg: Leg, terrain: Terrain, t_td, s_td, dE_plus, alive, cfg: SimConfig):
    """Integrate one stance from touchdown to liftoff (or failure). Returns the final carry."""
    dt = jnp.asarray(cfg.dt, s_td.dtype)
    tol = tolerances(leg, s_td.dtype)
    has_end = (p.strategy == RIC) & control.compensates(p)
    zero = jnp.zeros_like(t_td)
    i32 = lambda v: jnp.asarray(v, jnp.int32)  # noqa: E731

    def at_bottom(c: StanceCarry, s, f, t):
        """BOTTOM reset: switch the compensation on; LIFTOFF at once if F <= 0 (SPEC §2)."""
        _, _, r, _ = leg_geometry(s, leg)
        comp, ssat = control.compensation(p, dE_plus, r)
        f_new = f - _comp_rates(s, leg, c.comp) + _comp_rates(s, leg, comp)
        lift = leg_force(s, leg, comp) <= 0
        return c._replace(
            phase=jnp.where(lift, LIFTED, DECOMPRESSION).astype(jnp.int32), comp=comp, f=f_new,
            t_b=t, r_b=r, t_end=t + p.dt_imp, stiff_sat=ssat,
            lo_kind=jnp.where(lift, LO_F, c.lo_kind).astype(jnp.int32))

    def at_ric_end(c: StanceCarry, s, f):
        comp = Comp(zero, zero)
        f_new = f - _comp_rates(s, leg, c.comp) + _comp_rates(s, leg, comp)
        lift = leg_force(s, leg, comp) <= 0
        return c._replace(phase=jnp.where(lift, LIFTED, COASTING).astype(jnp.int32), comp=comp,
                          f=f_new, lo_kind=jnp.where(lift, LO_F, c.lo_kind).astype(jnp.int32))

    def peaks(c: StanceCarry, s, comps):
        dx, dy, r, rdot = leg_geometry(s, leg)
        fp, fcp, frp = c.f_peak, c.fc_peak, c.fr_peak
        for comp in comps:
            fc = comp.a + comp.b * (leg.r0 - r)
            force = leg.k * (leg.r0 - r) - leg.c * rdot + fc
            fp = jnp.maximum(fp, force)
            fcp = jnp.maximum(fcp, jnp.abs(fc))
            frp = jnp.maximum(frp, jnp.where(force > 0, safe_div(jnp.abs(dx), jnp.maximum(dy, 0.0)), 0.0))
        return c._replace(f_peak=fp, fc_peak=fcp, fr_peak=frp)

    def save(c: StanceCarry, s):
        if cfg.save_stance == 0:
            return c
        i = jnp.minimum(c.n_dense, cfg.save_stance - 1)
        return c._replace(dense=c.dense.at[i].set(s[:2]), n_dense=c.n_dense + 1)

    def failure(s, t):
        """Status code of a failure guard violated at an accepted state, or OK (SPEC §4)."""
        _, _, r, _ = leg_geometry(s, leg)
        code = jnp.where(t - t_td > cfg.max_stance, NO_LIFTOFF, OK)
        code = jnp.where((p.xd_des > 0) & (s[2] < 0), BOUNCE_BACK, code)
        code = jnp.where(s[1] - height(terrain, s[0]) < 0.2 * p.r0, FALL, code)
        code = jnp.where(r < 0.2 * p.r0, COLLAPSE, code)
        code = jnp.where(jnp.all(jnp.isfinite(s)), code, NON_FINITE)
        return code.astype(jnp.int32)

    def body(c: StanceCarry) -> StanceCarry:
        running = c.phase < LIFTED
        ric_on = (c.phase == DECOMPRESSION) & has_end
        h_cap = jnp.where(ric_on, c.t_end - c.t, dt)
        h = jnp.where(c.redo, c.tau, jnp.minimum(dt, h_cap))
        s1, f1 = rk4_step(c.s, c.f, h, leg, c.comp)
        g0, gd0 = guards(c.s, c.f, leg, c.comp)
        g1, gd1 = guards(s1, f1, leg, c.comp)
        armed = jnp.stack([c.phase == COMPRESSION, c.phase >= DECOMPRESSION, c.phase >= DECOMPRESSION])
        # A normal step that crosses an armed guard: estimate the crossing, redo the step.
        crossed = armed & (g1 <= 0) & ~c.redo
        u = jnp.where(crossed, hermite_root(g0, g1, h * gd0, h * gd1), 2.0)
        j = jnp.argmin(u).astype(jnp.int32)
        start_redo = jnp.any(crossed)
        # A redo step: accept the event if its guard is small enough, else one Newton update.
        gj, gdj = g1[c.ev], gd1[c.ev]
        done = c.redo & ((jnp.abs(gj) <= tol[c.ev]) | (c.newton >= cfg.newton_max))
        tau_newton = jnp.clip(c.tau - safe_div(gj, gdj), 0.0, dt)
        accept = (~c.redo & ~start_redo) | done
        t1 = c.t + h
        # Candidate carry after accepting s1 (with the event resets where one was located).
        acc = c._replace(t=t1, s=s1, f=f1, redo=jnp.asarray(False), newton=i32(0))
        ev_bottom = done & (c.ev == BOTTOM)
        ev_lift = done & (c.ev != BOTTOM)
        ev_ric = ~c.redo & ~start_redo & ric_on & (h >= h_cap)
        acc = _select(ev_bottom, at_bottom(acc, s1, f1, t1), acc)
        acc = _select(ev_ric, at_ric_end(acc, s1, f1), acc)
        acc = acc._replace(
            phase=jnp.where(ev_lift, LIFTED, acc.phase).astype(jnp.int32),
            lo_kind=jnp.where(ev_lift, c.ev, acc.lo_kind).astype(jnp.int32),
            ev_res=jnp.where(jnp.stack([ev_bottom, ev_lift, False]), jnp.abs(gj), acc.ev_res))
        acc = peaks(acc, s1, (c.comp, acc.comp))
        acc = save(acc, s1)
        code = failure(s1, t1)
        failed = code != OK
        acc = _select(failed, c._replace(phase=i32(FAILED), status=code), acc)
        # Candidate carry for a (re)located event: same state, new step length.
        loc = c._replace(redo=jnp.asarray(True), tau=jnp.where(c.redo, tau_newton, u[j] * h),
                         ev=jnp.where(c.redo, c.ev, j).astype(jnp.int32),
                         newton=jnp.where(c.redo, c.newton + 1, 0).astype(jnp.int32))
        new = _select(accept, acc, loc)
        new = new._replace(trips=c.trips + 1)
        return _select(running, new, c)

    s0 = s_td
    f0 = stance_rates(s0, leg, Comp(zero, zero))
    c = StanceCarry(
        t=t_td, s=s0, f=f0, phase=jnp.where(alive, COMPRESSION, FAILED).astype(jnp.int32),
        comp=Comp(zero, zero), t_end=zero, redo=jnp.asarray(False), tau=zero, ev=i32(0),
        newton=i32(0), t_b=t_td, r_b=zero, stiff_sat=jnp.asarray(False), lo_kind=i32(LO_F),
        ev_res=jnp.zeros(3, s0.dtype), f_peak=zero, fc_peak=zero, fr_peak=zero, status=i32(OK),
        trips=i32(0), dense=jnp.zeros((max(cfg.save_stance, 1), 2), s0.dtype), n_dense=i32(0))
    # BOTTOM at once if rdot >= 0 at touchdown (SPEC §2).
    _, _, r_td, rdot_td = leg_geometry(s0, leg)
    c = _select(alive & (rdot_td >= 0), at_bottom(c, s0, f0, t_td), c)
    c = peaks(c, s0, (c.comp,))
    c = save(c, s0)
    n_max = cfg.stance_steps()
    if cfg.loop == "scan":
        c, _ = lax.scan(lambda c, _: (body(c), None), c, None, length=n_max)
    else:
        c = lax.while_loop(lambda c: (c.phase < LIFTED) & (c.trips < n_max), body, c)
    out_of_trips = c.phase < LIFTED
    return c._replace(phase=jnp.where(out_of_trips, FAILED, c.phase).astype(jnp.int32),
                      status=jnp.where(out_of_trips, TRIP_LIMIT, c.status).astype(jnp.int32))


def initial_apex(p: Params, terrain: Terrain) -> ApexState:
    """Apex 0 (SPEC §2): ``x = x0, y = h(x0) + y0, vx = vx0, vy = 0``, empty controller memory."""
    h0 = height(terrain, p.x0)
    z = jnp.zeros_like(h0)
    return ApexState(t=z, x=p.x0 + z, y=h0 + p.y0, vx=p.vx0 + z, href=h0, xbar=p.vx0 + z,
                     ts_prev=control.paper_stance_time(p) + z, dE_plus=z, t_lo=z,
                     status=jnp.asarray(OK, jnp.int32), fail_stride=jnp.asarray(0, jnp.int32))


def stride(p: Params, terrain: Terrain, a: ApexState, n, cfg: SimConfig):
    """One stride from apex ``a`` (stride number ``n``, 1-based). Returns ``(next apex, record)``."""
    alive = a.status == OK
    status = a.status
    # --- control at apex (Eqs. 5-8, 11) -------------------------------------------------
    theta, ang_sat = control.touchdown_angle(p, a.vx, a.xbar, a.ts_prev)
    dE_plus = jnp.where(control.compensates(p), a.dE_plus, 0.0)
    # --- descent: closed-form touchdown ----------------------------------------------------
    t_fall, stubbed, found = flight.touchdown(a.x, a.y, a.vx, theta, p.r0, p.g, terrain)
    t_fall = jnp.where(found, t_fall, 0.0)
    clear = flight.min_clearance(a.x, a.y, a.vx, 0.0 * a.vx, t_fall, p.g, terrain)
    code = jnp.where((a.t + t_fall - a.t_lo > cfg.max_flight) | ~found, NO_TOUCHDOWN, OK)
    code = jnp.where(clear < 0.2 * p.r0, FALL, code)
    code = jnp.where(stubbed, STUBBED, code)
    td_ok = alive & (code == OK)
    status = jnp.where(alive & ~td_ok, code, status)
    t_fall = jnp.where(td_ok, t_fall, 0.0)
    t_td = a.t + t_fall
    x_td = a.x + a.vx * t_fall
    y_td = a.y - 0.5 * p.g * t_fall * t_fall
    vy_td = -p.g * t_fall
    px = x_td + p.r0 * jnp.sin(theta)
    leg = Leg(p.m, p.k, p.c, p.r0, p.g, px, height(terrain, px))
    e_td = leg_energy(x_td, y_td, a.vx, vy_td, leg)
    s_td = jnp.stack([x_td, y_td, a.vx + 0.0 * x_td, vy_td, 0.0 * x_td, 0.0 * x_td])
    # --- stance ----------------------------------------------------------------------------
    c = _stance(p, leg, terrain, t_td, s_td, dE_plus, td_ok, cfg)
    lo_ok = td_ok & (c.phase == LIFTED)
    status = jnp.where(td_ok & ~lo_ok, c.status, status)
    x_lo, y_lo, vx_lo, vy_lo, w_comp, w_damp = c.s
    _, _, r_lo, _ = leg_geometry(c.s, leg)
    e_lo = leg_energy(x_lo, y_lo, vx_lo, vy_lo, leg)
    dE_minus, dE_next = control.energy_update(p, e_td, e_lo, dE_plus)
    t_stance = c.t - t_td
    xbar = safe_div(x_lo - x_td, t_stance)
    # --- ascent: closed-form apex ----------------------------------------------------------
    up = vy_lo > 0
    t_up = jnp.where(up, vy_lo, 0.0) / p.g
    clear_up = flight.min_clearance(x_lo, y_lo, vx_lo, vy_lo, t_up, p.g, terrain)
    code = jnp.where(clear_up < 0.2 * p.r0, FALL, OK)
    code = jnp.where(up, code, NO_APEX)
    apex_ok = lo_ok & (code == OK)
    status = jnp.where(lo_ok & ~apex_ok, code, status)
    nxt = ApexState(
        t=c.t + t_up, x=x_lo + vx_lo * t_up, y=y_lo + 0.5 * vy_lo * t_up, vx=vx_lo,
        href=leg.py, xbar=xbar, ts_prev=t_stance, dE_plus=dE_next, t_lo=c.t,
        status=status.astype(jnp.int32),
        fail_stride=jnp.where(alive & ~apex_ok, n, a.fail_stride).astype(jnp.int32))
    frozen = a._replace(status=nxt.status, fail_stride=nxt.fail_stride)
    nxt = _select(apex_ok, nxt, frozen)
    reached = jnp.where(apex_ok, REACHED_APEX, jnp.where(lo_ok, REACHED_LO, jnp.where(
        td_ok & (c.phase != COMPRESSION) & (c.r_b > 0), REACHED_BOTTOM,
        jnp.where(td_ok, REACHED_TD, REACHED_NONE))))
    f = lambda v, ok: jnp.where(ok, v, 0.0)  # noqa: E731  (fill value past a failure)
    rec = dict(
        apex_t=f(nxt.t, apex_ok), apex_x=f(nxt.x, apex_ok), apex_y=f(nxt.y, apex_ok),
        apex_href=f(nxt.href, apex_ok), apex_vx=f(nxt.vx, apex_ok),
        apex_E=f(0.5 * p.m * nxt.vx**2 + p.m * p.g * (nxt.y - nxt.href), apex_ok),
        reached=reached.astype(jnp.int32), theta_td=f(theta, alive), dE_plus=f(dE_plus, alive),
        angle_saturated=ang_sat & alive, stiffness_saturated=c.stiff_sat & td_ok,
        td_t=f(t_td, td_ok), td_x=f(x_td, td_ok), td_y=f(y_td, td_ok), td_vx=f(a.vx, td_ok),
        td_vy=f(vy_td, td_ok), td_theta=f(leg_angle(x_td, y_td, leg), td_ok),
        td_r=f(jnp.sqrt((x_td - px) ** 2 + (y_td - leg.py) ** 2), td_ok),
        foot_x=f(px, td_ok), foot_y=f(leg.py, td_ok), E_td=f(e_td, td_ok),
        bottom_t=f(c.t_b, reached >= REACHED_BOTTOM), bottom_r=f(c.r_b, reached >= REACHED_BOTTOM),
        ric_end_t=f(c.t_end, lo_ok & (p.strategy == RIC)),
        lo_t=f(c.t, lo_ok), lo_x=f(x_lo, lo_ok), lo_y=f(y_lo, lo_ok), lo_vx=f(vx_lo, lo_ok),
        lo_vy=f(vy_lo, lo_ok), lo_r=f(r_lo, lo_ok), lo_theta=f(leg_angle(x_lo, y_lo, leg), lo_ok),
        lo_kind=jnp.where(lo_ok, c.lo_kind, 0).astype(jnp.int32), E_lo=f(e_lo, lo_ok),
        dE_minus=f(dE_minus, lo_ok), W_comp=f(w_comp, lo_ok), W_damp=f(w_damp, lo_ok),
        peak_force=f(c.f_peak, td_ok), peak_comp_force=f(c.fc_peak, td_ok),
        peak_friction=f(c.fr_peak, td_ok), stance_steps=c.trips,
        guard_residual=jnp.where(lo_ok, c.ev_res, 0.0), stance_xy=c.dense, stance_n=c.n_dense)
    return nxt, rec


def simulate(p: Params, terrain: Terrain, cfg: SimConfig = SimConfig()) -> Records:
    """Simulate one robot for ``cfg.n_strides`` strides from its initial apex (SPEC §2-§4).

    ``p`` and ``terrain`` are pytrees of scalars / 1-D arrays for ONE robot (``vmap`` this
    function for a batch); ``cfg`` is static. Not jitted here: see :func:`slipjax.run.run`.
    """
    a0 = initial_apex(p, terrain)

    def step(a, n):
        return stride(p, terrain, a, n, cfg)

    last, rec = lax.scan(step, a0, jnp.arange(1, cfg.n_strides + 1, dtype=jnp.int32))
    cat = lambda first, rest: jnp.concatenate([jnp.reshape(first, (1,)), rest])  # noqa: E731
    apex0 = dict(apex_t=a0.t, apex_x=a0.x, apex_y=a0.y, apex_href=a0.href, apex_vx=a0.vx,
                 apex_E=0.5 * p.m * a0.vx**2 + p.m * p.g * (a0.y - a0.href))
    for k, v in apex0.items():
        rec[k] = cat(v, rec[k])
    return Records(status=last.status, fail_stride=last.fail_stride, **rec)
