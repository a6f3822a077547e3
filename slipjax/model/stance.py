"""One stance of the hybrid integrator: the RK4 loop from touchdown to liftoff.

Three segments (compression until BOTTOM; for RIC the impulse; decompression until
LIFTOFF), each a loop of uniform RK4 steps with the events located inside the step
(:mod:`slipjax.model.events`), the resets between them done once a stance. Every iteration of
the loop is one RK4 step (a normal step, or the redo of a step with the located event
length), so under ``vmap`` a batch pays once a step for one step. :func:`run_stance` is
what :func:`slipjax.model.integrate.stride` calls; :func:`like` and :func:`select` are the
helpers both use.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import control, flight
from .dynamics import (FIELD_COMPONENTS, Comp, Leg, comp_force, leg_geometry, rk4, rk4_step,
                       stance_rate_rows, stance_rates)
from .events import BOTTOM, LO_F, LO_R, guards, left_out, safe_div, same, tolerances, tracing_values_only
from .params import RIC, Params, SimConfig
from .records import BOUNCE_BACK, COLLAPSE, FALL, NO_LIFTOFF, NON_FINITE, OK, PENDING, TRIP_LIMIT, fail
from .terrain import Terrain, Window, window, window_height


def _pick(v, i, among=(BOTTOM, LO_F, LO_R)):
    """``v[i]`` for an index known to be one of ``among`` (a select, not a gather)."""
    out = v[among[0]]
    for a in among[1:]:
        out = jnp.where(i == a, v[a], out)
    return out


def like(ref, value, dtype):
    """``value`` as an array of ``dtype`` that depends on ``ref`` (so that under ``vmap``
    it is batched like ``ref`` from the start).

    Loop carries that start as constants and become batched in the body make ``vmap``
    re-trace every loop body until the carry's batching settles, nested loops
    multiplicatively; starting them batched halves the tracing of a sweep chunk.
    """
    return jnp.asarray(value, dtype) + (ref * 0).astype(dtype)


def batched_like(x, ref):
    """``x`` (an array, or a pytree of them: a loop's whole initial carry) in value,
    batched under ``vmap`` (and carrying a tangent) like ``ref`` too.

    A select on a constant ``False``: exact whatever ``ref`` holds, and removed by XLA. For
    a loop carry that would otherwise start unbatched, or with a zero tangent, and become
    batched or nonzero after one pass: JAX then batches or linearizes the whole loop body
    again (tracing the forward-mode gradient took 8.6 s of its 16 s that way; the Floquet
    program's Newton and warm-up scans were batched twice, docs/performance.md, "Scan
    bodies batched once")."""
    ref = jnp.asarray(ref)
    return jax.tree_util.tree_map(lambda v: jnp.where(False, ref.astype(jnp.result_type(v)), v), x)


def select(pred, a, b):
    """``a`` where ``pred`` else ``b``, leaf by leaf over two pytrees of one structure."""
    return jax.tree_util.tree_map(lambda u, v: jnp.where(pred, u, v), a, b)


def _comp_rates(s, leg: Leg, comp: Comp):
    """The part of :func:`stance_rates` that depends on the compensation force."""
    dx, dy, r, rdot = leg_geometry(s, leg)
    fc = comp_force(r, leg, comp)
    z = jnp.zeros_like(fc)
    return jnp.stack([z, z, fc * dx / (leg.m * r), fc * dy / (leg.m * r), fc * rdot, z])


def _once(*flags):
    """The boolean ``flags``, each computed once per lane and trip.

    XLA fuses a cheap elementwise producer into every consumer, so a decision such as
    "the step is accepted" (a few dozen compares and selects over the guards) was
    recomputed in each of the carry's selects, about 40 rows per lane-trip. A square
    root is an op XLA computes once and stores; of 0 or 1 it is exact. Measured 128-152 ns
    -> 83-117 ns per lane-trip (docs/performance.md, "Where the stance loop's time goes").
    """
    return tuple(jnp.sqrt(lax.stop_gradient(jnp.where(b, 1.0, 0.0))) > 0.5 for b in flags)


RECORD_EVERY = 2
"""Reverse mode records the start state of one trip in this many (:func:`_recorded_while`;
the replay steps to the others). Measured (one device, batch 256, 30 strides): every trip
48.3 MB of temporaries, 2 36.1 MB, 4 30.1 MB at the same time (190-200 ms), but the
replay's loop body holds that many step pullbacks, and 4 compiled in 36 s against 28 s."""

CAP = 3  # "event" index of a segment that ended at its time cap (the end of the RIC impulse)


class Segment(NamedTuple):
    """Carry of the RK4 loop over one stance segment (fixed compensation force)."""

    t: jnp.ndarray  # time [s]
    s: jnp.ndarray  # (6,) stance state (x, y, vx, vy, W_comp, W_damp)
    f: jnp.ndarray  # (6,) its rates, the next step's first RK4 stage
    g: jnp.ndarray  # (3,) guards at s
    done: jnp.ndarray  # the segment has ended (event located, cap reached, or failure)
    redo: jnp.ndarray  # the next iteration redoes the last step with length tau
    tau: jnp.ndarray
    ev: jnp.ndarray  # guard being located / that ended the segment (BOTTOM, LO_F, LO_R, CAP)
    newton: jnp.ndarray  # Newton refinements done on it
    residual: jnp.ndarray  # |guard| at the located event
    located: jnp.ndarray  # the segment ended at a located event (see :func:`_on_event`)
    s_prev: jnp.ndarray  # (6,) start state of the last accepted step
    h_last: jnp.ndarray  # its length [s]
    status: jnp.ndarray
    trips: jnp.ndarray  # loop iterations used in this stance so far
    f_peak: jnp.ndarray  # peak axial leg force [N]
    fr_num: jnp.ndarray  # peak friction ratio |Fx / Fy| while the leg pushes, kept as
    fr_den: jnp.ndarray  # the fraction |dx| / dy (compared cross-multiplied: no division)
    dense: jnp.ndarray  # (save_stance, 5) saved (t, x, y, vx, vy)
    n_dense: jnp.ndarray


def _peaks(c: Segment, g, s, leg: Leg, where=True):
    """Update the peak axial leg force and friction ratio with one accepted state.

    The friction ratio of a massless leg is ``|Fx / Fy| = |dx| / dy`` while it pushes
    (``F > 0``, the located liftoff included); the peak compensation force is affine in ``r`` within a segment and is
    taken at the segment ends instead (:func:`_stance`).
    """
    force = g[LO_F]
    s, px, py, mg = lax.stop_gradient((s, leg.px, leg.py, leg.m * leg.g))  # records only
    dx, dy = jnp.abs(s[0] - px), s[1] - py
    # the located LIFTOFF state (|F| within its tolerance, 1e-12 m g) counts whatever the
    # sign of its residual, so that rounding cannot decide whether it is included
    better, = _once(where & (force > -1e-9 * mg) & (dy > 0) & (dx * c.fr_den > c.fr_num * dy))
    return c._replace(f_peak=jnp.where(where, jnp.maximum(c.f_peak, force), c.f_peak),
                      fr_num=jnp.where(better, dx, c.fr_num), fr_den=jnp.where(better, dy, c.fr_den))


def _save(c: Segment, s, cfg: SimConfig, where=True):
    """Append the accepted state ``(t, x, y, vx, vy)`` to the stance buffer (plots only)."""
    if cfg.save_stance == 0:
        return c
    i = jnp.minimum(c.n_dense, cfg.save_stance - 1)
    row = jnp.concatenate([jnp.reshape(c.t, (1,)), s[:4]])
    return c._replace(dense=jnp.where(where, c.dense.at[i].set(row), c.dense),
                      n_dense=c.n_dense + jnp.where(where, 1, 0))


def _begin(c: Segment, leg: Leg, comp: Comp, done) -> Segment:
    """Start a segment at ``c``'s state under compensation ``comp``."""
    g, _ = lax.stop_gradient(guards(c.s, c.f, leg, comp))  # loop steering only (see _on_event)
    no = like(c.t, False, bool)
    return c._replace(g=g, done=done, redo=no, newton=like(c.t, 0, jnp.int32), located=no)


class _Env(NamedTuple):
    """What a segment's trips read but never change: the robot, its compensation force, the
    ground under it, the time cap (ignored by a segment without one) and the guards'
    tolerances."""

    p: Params
    leg: Leg
    comp: Comp
    ground: Window
    t_cap: jnp.ndarray
    tol: jnp.ndarray
    h: jnp.ndarray  # the sample's stance step [s] (slipjax.model.accuracy.stance_step)
    trip_cap: jnp.ndarray  # the sample's bound on trips per stance


def _broken(s, r, p: Params, ground: Window):
    """The stance failure guards of docs/model.md#failure at state ``s`` with leg length ``r``:
    ``(bounce_back, fall, collapse)``, booleans (the one place of their definition)."""
    bounce = (p.xd_des > 0) & (s[2] < 0)
    fall = s[1] - window_height(ground, s[0]) < 0.2 * p.r0
    return bounce, fall, r < 0.2 * p.r0


def _violated(s, r, env: _Env):
    """Whether an accepted state breaks a failure guard (docs/model.md#failure); the reason is told apart
    once, after the loop (:func:`_failure_code`), not at every step."""
    bounce, fall, collapse = _broken(s, r, env.p, env.ground)
    return bounce | fall | collapse


def _trip(c: Segment, env: _Env, armed: tuple, capped_segment: bool, cfg: SimConfig, active=None):
    """One iteration of a segment loop: one RK4 step (a normal step of ``min(dt, t_cap - t)``
    or the redo of the last one with the located event length). Returns ``(carry, h, adv)``:
    the new carry, the step length and whether the step was accepted.

    Written lane-wise with components on the leading axes (``s[0]`` is ``x``), so the same
    code runs for one robot (``s`` of shape (6,)) and for a batch stored lanes-last
    (``(6, B)``; see :func:`_lanes_while`).

    ``active``: lanes that trip (``None``: all). An inactive lane's carry comes back
    unchanged: the state-sized leaves already follow ``adv``, so only the scalar leaves
    need their own select (one select per leaf, not a second pass over the carry).
    """
    leg, comp, t_cap = env.leg, env.comp, env.t_cap
    dtype = c.s.dtype
    dt = env.h.astype(dtype)

    def pick(v, i):
        return _pick(v, i, armed)

    if not capped_segment:  # no time cap: every normal step is dt
        to_cap = jnp.asarray(jnp.inf, dtype)
        h = jnp.where(c.redo, c.tau, dt)
    else:
        to_cap = t_cap - lax.stop_gradient(c.t)
        h = jnp.where(c.redo, c.tau, jnp.minimum(dt, to_cap))
    h = lax.stop_gradient(h)
    s1, f1 = rk4_step(c.s, c.f, h, leg, comp)
    # Guards steer the loop (where to step, when to stop) but carry no derivatives:
    # the event-time sensitivity is put in once, at the located event (_on_event).
    g1, gd1 = lax.stop_gradient(guards(s1, f1, leg, comp))
    # The armed guard that a normal step crossed first, and where: the secant root
    # u = g0 / (g0 - g1) of the guard over the step (docs/numerics.md#events),
    # guards compared cross-multiplied (g0 > 0 >= g1: positive denominators), one division
    j = jnp.int32(armed[0])
    crossed = g1[armed[0]] <= 0
    num = jnp.where(crossed, c.g[armed[0]], 2.0)  # a guard that did not cross: u = 2
    den = jnp.where(crossed, c.g[armed[0]] - g1[armed[0]], 1.0)
    for a in armed[1:]:
        ca = g1[a] <= 0
        na, da = jnp.where(ca, c.g[a], 2.0), jnp.where(ca, c.g[a] - g1[a], 1.0)
        first = na * den < num * da
        j = jnp.where(first, a, j).astype(jnp.int32)
        num, den = jnp.where(first, na, num), jnp.where(first, da, den)
        crossed = crossed | ca
    # (where no guard crossed u is unused)
    u = jnp.clip(safe_div(num, den), 0.0, 1.0)
    start = ~c.redo & crossed
    if not cfg.locate:  # snap the event to the end of the crossing step (demonstration only)
        start = jnp.asarray(False)
    # A redo step: the event is located when its guard is small enough, else Newton.
    gj, gdj = pick(g1, c.ev), pick(gd1, c.ev)
    hit = c.redo & ((jnp.abs(gj) <= pick(env.tol, c.ev)) | (c.newton >= cfg.newton_max))
    if not cfg.locate:
        hit, gj = crossed, pick(g1, j)
    capped = ~c.redo & ~start & (to_cap <= dt)
    accept = (~c.redo & ~start) | hit
    t1 = c.t + h
    finite = jnp.isfinite(s1[0])
    for i in range(1, s1.shape[0]):
        finite = finite & jnp.isfinite(s1[i])
    if active is None:
        on = lambda new, old: new  # noqa: E731
    else:
        accept = accept & active
        on = lambda new, old: jnp.where(active, new, old)  # noqa: E731
    accept, finite, hit, capped = _once(accept, finite, hit, capped)
    broke, = _once(accept & finite & _violated(s1, leg.r0 - g1[LO_R], env))
    fail = broke | (accept & ~finite)
    adv = accept & finite  # a state past a failure guard is kept; a non-finite one never
    w = lambda new, old: jnp.where(adv, new, old)  # noqa: E731
    n = c._replace(
        t=w(t1, c.t), s=w(s1, c.s), f=w(f1, c.f), g=w(g1, c.g),
        done=on(hit | capped | fail, c.done), redo=on(~accept & finite, c.redo),
        tau=lax.stop_gradient(on(jnp.where(c.redo, jnp.clip(c.tau - safe_div(gj, gdj), 0.0, dt), u * h), c.tau)),
        ev=on(jnp.where(c.redo, jnp.where(adv & capped, CAP, c.ev), jnp.where(adv & capped, CAP, j)), c.ev).astype(jnp.int32),  # noqa: E501
        newton=on(jnp.where(c.redo & ~accept, c.newton + 1, 0), c.newton).astype(jnp.int32),
        residual=jnp.where(adv & hit, jnp.abs(gj), c.residual),
        located=c.located | (adv & hit & cfg.locate),
        status=jnp.where(broke, PENDING, jnp.where(fail, NON_FINITE, c.status)).astype(jnp.int32),
        trips=on(c.trips + 1, c.trips), s_prev=lax.stop_gradient(w(c.s, c.s_prev)), h_last=jnp.where(adv, h, c.h_last))
    n = _save(_peaks(n, g1, s1, leg, adv), s1, cfg, adv)
    return n, h, adv


def _lanes_last(axis_size, in_batched, *trees):
    """``trees`` with every leaf batched and its batch axis moved to the end (a
    ``custom_vmap`` rule's inputs, so that lane-wise code runs on contiguous rows)."""
    def last(x, b):
        x = x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))
        return jnp.moveaxis(x, 0, -1)

    return tuple(jax.tree_util.tree_map(last, t, b) for t, b in zip(trees, in_batched))


def _batch_first(tree):
    """``tree``'s leaves with their last (lane) axis moved back to the front, and the
    ``custom_vmap`` out-batched flags (all batched) that go with it."""
    tree = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), tree)
    return tree, jax.tree_util.tree_map(lambda _: True, tree)


def _lanes_while(c: Segment, env: _Env, armed: tuple, capped_segment: bool, n_trips: int,
                 cfg: SimConfig) -> Segment:
    """``while`` the segment goes on: trip. Under ``vmap`` the batch runs lanes-last.

    ``vmap`` of a loop over ``(6,)`` states stores the batch as ``(B, 6)``: every
    component read is a strided gather and the fused RK4 stages do not vectorise. The
    batching rule here moves the batch axis of every carry and input leaf to the end,
    runs the same lane-wise :func:`_trip` on ``(6, B)`` arrays (contiguous rows) and moves
    it back, once per segment. Same arithmetic lane by lane. Forward mode runs the loop
    with its tangents the same way.
    """

    def go(c, env):
        return ~c.done & (c.trips < jnp.minimum(n_trips, env.trip_cap))

    def loop(c, env, lanes: bool):
        # the same loop for one sample and lanes-last (lanes: the lanes trip while any goes on)
        more = (lambda c: jnp.any(go(c, env))) if lanes else (lambda c: go(c, env))
        return lax.while_loop(more, lambda c: _trip(c, env, armed, capped_segment, cfg,
                                                    go(c, env) if lanes else None)[0], c)

    def plain(c, env):
        return loop(c, env, False)

    def lanes_loop(c, env):  # the loop on lanes-last leaves (the rules' below)
        return loop(c, env, True)

    lanes = jax.custom_batching.custom_vmap(plain)

    @lanes.def_vmap
    def _rule(axis_size, in_batched, c, env):
        return _batch_first(lanes_loop(*_lanes_last(axis_size, in_batched, c, env)))

    # Forward mode: the loop with its tangents, lanes-last too when the samples are
    # batched (JAX's JVP of a custom_vmap rule cannot mix batched primals with unbatched
    # tangents, so the JVP is taken inside a rule of its own). Only the float leaves carry
    # tangents through the rule (the others' are float0), and of those only the ones the
    # loop's arithmetic differentiates (:func:`_carried`).
    carried = _carried(c, env, cfg)

    def jvp_plain(c, env, t_float):
        return _jvp_floats(plain, (c, env), t_float, carried)

    tangent_lanes = jax.custom_batching.custom_vmap(jvp_plain)

    @tangent_lanes.def_vmap
    def _tangent_rule(axis_size, in_batched, c, env, t_float):
        if not any(jax.tree_util.tree_leaves(in_batched[:2])):
            # only the tangents are batched (a basis of directions, jax.jacfwd): the primal
            # is computed once, as vmap batches the plain loop
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, in_batched)
            out, t_out = jax.vmap(jvp_plain, in_axes=axes, out_axes=(None, 0))(c, env, t_float)
            return (out, t_out), (jax.tree_util.tree_map(lambda _: False, out),
                                  jax.tree_util.tree_map(lambda _: True, t_out))
        c, env, t_float = _lanes_last(axis_size, in_batched, c, env, t_float)
        out, t_out = _jvp_floats(lanes_loop, (c, env), t_float, carried)
        (out, t_out), _ = _batch_first((out, t_out))
        return (out, t_out), jax.tree_util.tree_map(lambda _: True, (out, t_out))

    def jvp_rule(primals, tangents):
        t_float = [t for t, m in zip(jax.tree_util.tree_leaves(_batched_like(tangents, primals)), carried) if m]
        out, t_out = tangent_lanes(*primals, t_float)
        return out, _with_float0(out, t_out)

    run = jax.custom_jvp(lanes)
    run.defjvp(jvp_rule)
    return run(c, env)


def _is_float(x) -> bool:
    return jnp.issubdtype(jnp.result_type(x), jnp.floating)


def _with_float0(primals, t_float):
    """Tangents of ``primals``: ``t_float`` (a list) for its float leaves in order, float0
    zeros for the others."""
    leaves, tree = jax.tree_util.tree_flatten(primals)
    it = iter(t_float)
    return jax.tree_util.tree_unflatten(tree, [next(it) if _is_float(x) else
                                               np.zeros(np.shape(x), jax.dtypes.float0) for x in leaves])


TANGENT_FIELDS = ("t", "s", "f")
"""The :class:`Segment` leaves whose derivatives a segment loop carries in forward mode (and
``dense`` when the stance is saved). The others steer the loop or are records, each
``stop_gradient``-ed where it is computed (guards, event lengths and residuals, the last
step, the peaks), so their tangents are zero: carried, each was one more select and
carry row per lane and trip. Of the loop's inputs only the leg and the compensation force
enter its arithmetic; the robot and the ground enter its guards' comparisons only, and
the time cap, tolerances and step are ``stop_gradient``-ed (:class:`_Env`)."""


def _carried(c: Segment, env: _Env, cfg: SimConfig) -> list:
    """Per leaf of ``(c, env)``: whether forward mode carries its tangent through the loop
    (:data:`TANGENT_FIELDS`, the leg and the compensation force)."""
    seg = TANGENT_FIELDS + (("dense",) if cfg.save_stance else ())

    def marks(tree, names):
        return tree._replace(**{k: jax.tree_util.tree_map(lambda _, on=k in names: on, getattr(tree, k))
                                for k in tree._fields})

    flags = jax.tree_util.tree_leaves((marks(c, seg), marks(env, ("leg", "comp"))))
    leaves = jax.tree_util.tree_leaves((c, env))
    assert len(flags) == len(leaves)
    return [f and _is_float(x) for f, x in zip(flags, leaves)]


def _jvp_floats(fn, primals: tuple, t_float: list, carried: list):
    """``jax.jvp(fn, primals, ...)`` with tangents ``t_float`` (a list) for the leaves of
    ``primals`` marked ``carried`` and symbolic zeros for the others (so that the loop
    carries no tangent for them), and the output's float tangents as a list."""
    leaves, tree = jax.tree_util.tree_flatten(primals)
    idx = [i for i, m in enumerate(carried) if m]

    def part(*vals):
        full = list(leaves)
        for i, v in zip(idx, vals):
            full[i] = v
        return fn(*jax.tree_util.tree_unflatten(tree, full))

    out, t_out = jax.jvp(part, tuple(leaves[i] for i in idx), tuple(t_float))
    return out, [t for t, o in zip(jax.tree_util.tree_leaves(t_out), jax.tree_util.tree_leaves(out)) if _is_float(o)]


def _batched_like(tangents, primals):
    """``tangents``, each float leaf batched like its primal (:func:`batched_like`): a leaf
    whose tangent is zero (a ``stop_gradient``-ed guard, say) comes into the loop as an
    unbatched zero and leaves it batched (the trip's selects have batched predicates)."""
    def one(t, p):
        return batched_like(t, p) if _is_float(t) else t

    return jax.tree_util.tree_map(one, tangents, primals)


def _segment(c: Segment, p: Params, leg: Leg, comp: Comp, ground: Window, t_td, t_cap,
             armed: tuple, n_trips: int, cfg: SimConfig, h, trip_cap) -> Segment:
    """RK4 from ``c`` with a fixed compensation force until an ``armed`` guard fires.

    Every iteration is one RK4 step (:func:`_trip`): a normal step of ``min(dt, t_cap - t)``,
    or the redo of the last step with the located event length ``tau`` (the secant
    estimate, then Newton on the guard of the RK4 solution). Ends at the event (``ev``), at
    ``t_cap`` (``ev = CAP``) or at a failure guard (``status``), whichever comes first.
    ``c.f`` and ``c.g`` must hold the rates and guards at ``c.s`` under ``comp`` (see
    :func:`_begin`).
    """
    dtype = c.s.dtype
    # Step lengths carry no derivatives: the loop only decides where to step. The
    # sensitivity of the end time (event or cap) is put in once, after it (_on_event).
    adjoint = cfg.loop == "adjoint"
    c_in, leg_in, comp_in = c, leg, comp
    if adjoint:  # the loop runs on values; _replay gives the end state its derivatives
        c, leg, comp, p, ground = lax.stop_gradient((c, leg, comp, p, ground))
    capped_segment = t_cap is not None
    t_cap_v = lax.stop_gradient(t_cap if capped_segment else c.t)  # (a dummy if none)
    env = _Env(p, leg, comp, ground, t_cap_v, lax.stop_gradient(tolerances(leg, dtype)),
               lax.stop_gradient(h), trip_cap)

    def step(c: Segment):
        return _trip(c, env, armed, capped_segment, cfg)

    # the while loop's bound counts the trips of the whole stance; the adjoint loop's
    # counts this segment's (its buffers hold n_trips steps), as the scan's trips do
    trips0 = c.trips if adjoint else 0

    def go(c: Segment):
        return ~c.done & (c.trips - trips0 < jnp.minimum(n_trips, trip_cap))

    if cfg.loop == "scan":
        # bounded loop (reverse mode through lax.scan): save only the carry of each trip
        # and recompute the step in the backward pass
        body = jax.checkpoint(lambda c: select(c.done, c, step(c)[0]))
        c, _ = lax.scan(lambda c, _: (body(c), None), c, None, length=n_trips)
    elif adjoint:
        # the trips' acceptance and every RECORD_EVERY-th one's start state, for the
        # adjoint replay; every accepted step but the segment's last is a normal step of
        # the sample's dt, and the last one's length is the carry's h_last (an event's, or
        # the cap's)
        c, hist, acc = _recorded_while(c, env, armed, capped_segment, n_trips, trips0, cfg)
        s = _replay(c_in.s, (leg_in, comp_in), hist, (env.h.astype(dtype), c.h_last), acc, c.s)
        t = c.t + (c_in.t - lax.stop_gradient(c_in.t))  # the derivative of the start time
        c = c._replace(s=s, t=t)  # f and g get their derivatives in _on_event
        leg, comp = leg_in, comp_in
    elif cfg.save_stance == 0:
        c = _lanes_while(c, env, armed, capped_segment, n_trips, cfg)
    else:  # saving stance states writes each lane's buffer at its own index (_save): not lane-wise
        c = lax.while_loop(go, lambda c: step(c)[0], c)
    return _on_event(c, leg, comp, t_cap)


def _recorded_while(c: Segment, env: _Env, armed: tuple, capped_segment: bool, n_trips: int,
                    trips0, cfg: SimConfig):
    """The segment loop of reverse mode (``loop="adjoint"``), on values: ``while`` the
    segment goes on, trip, and record whether each trip's step was accepted (at the
    trip's index, buffers of ``n_trips``: the segment's bound) and the start state of every
    :data:`RECORD_EVERY`-th trip (``j`` a multiple of it, at index ``j // RECORD_EVERY``):
    the replay steps from a recorded state to the trips after it, as the pullback of a
    trip's step needs that step's value anyway (:func:`_adjoint_steps`). The step lengths
    are not recorded: every accepted step but a segment's last is a normal step of the
    sample's ``dt`` (a step that crosses a guard is redone, and the redo that locates the
    event, or the step to the cap, ends the segment), and the last one's is the carry's
    ``h_last``.

    Under ``vmap`` it runs lanes-last like :func:`_lanes_while`: the lanes trip together,
    so trip ``j`` of every lane is written at index ``j`` (one block, not a scatter at each
    lane's own index; a lane that has ended records a step that is not accepted). The
    buffers stay batch-first (``(B, n_trips / RECORD_EVERY, 4)``: the state's components
    that the stance field reads, :data:`slipjax.model.dynamics.FIELD_COMPONENTS`), so
    nothing of their size is transposed. Returns ``(carry, states, accepted)``.
    """
    dtype = c.s.dtype

    def go(c, env, trips0):
        return ~c.done & (c.trips - trips0 < jnp.minimum(n_trips, env.trip_cap))

    def recorded(c, env, trips0, lanes: bool):
        # the same loop for one sample and lanes-last (lanes: the lanes trip while any
        # goes on, and trip j's values (..., B) go into row j of (B, n, ...) buffers)
        def block(x):  # trip values laid out as one index of a buffer
            return jnp.moveaxis(x, -1, 0)[:, None] if lanes else x

        def read(buf, j):
            return lax.dynamic_slice_in_dim(buf, j, 1, 1) if lanes else buf[j]

        def put(buf, j, b):
            return lax.dynamic_update_slice_in_dim(buf, b, j, 1) if lanes else buf.at[j].set(b)

        def buffer(x, dt, n):
            shape = (x.shape[-1], n) + x.shape[:-1] if lanes else (n,) + x.shape
            return jnp.zeros(shape, dt)

        def body(carry):
            c, hist, acc, j = carry
            n, _, adv = _trip(c, env, armed, capped_segment, cfg, go(c, env, trips0) if lanes else None)
            # the start state of every RECORD_EVERY-th trip (the replay steps to the ones
            # between), and whether each trip's step was accepted
            i = j // RECORD_EVERY
            hist = put(hist, i, jnp.where(j % RECORD_EVERY == 0, block(c.s[:FIELD_COMPONENTS]), read(hist, i)))
            return n, hist, put(acc, j, block(adv)), j + 1

        groups = -(-n_trips // RECORD_EVERY)
        init = (c, buffer(c.s[:FIELD_COMPONENTS], dtype, groups), buffer(c.t, bool, RECORD_EVERY * groups),
                jnp.int32(0))
        more = (lambda cr: jnp.any(go(cr[0], env, trips0))) if lanes else (lambda cr: go(cr[0], env, trips0))
        c, hist, acc, _ = lax.while_loop(more, body, init)
        return c, hist, acc

    lanes = jax.custom_batching.custom_vmap(lambda c, env, trips0: recorded(c, env, trips0, False))

    @lanes.def_vmap
    def _rule(axis_size, in_batched, c, env, trips0):
        c, hist, acc = recorded(*_lanes_last(axis_size, in_batched, c, env, trips0), True)
        c, c_b = _batch_first(c)
        return (c, hist, acc), (c_b, True, True)

    return lanes(c, env, trips0)


@jax.custom_vjp
def _replay(s0, args, hist, lengths, acc, s_end):
    """``s_end``, the state after the accepted RK4 steps (``acc[j]``) from the recorded
    start states ``hist[j // RECORD_EVERY]`` of every :data:`RECORD_EVERY`-th trip (their
    first :data:`slipjax.model.dynamics.FIELD_COMPONENTS` components) from ``s0`` under
    ``args = (leg, comp)``, with the adjoint of those steps as its derivative (reverse
    mode only). ``lengths = (dt, h_last)``: every accepted step is of length ``dt`` but
    the last, of ``h_last`` (:func:`_recorded_while`).

    The loop that found the steps ran without derivatives; the backward pass walks the
    recorded trips in reverse with the VJP of one RK4 step at each accepted one (the
    discrete adjoint: exact for the fixed step lengths), so it costs about one step's VJP
    per trip and stores four numbers every :data:`RECORD_EVERY` trips and a flag per
    trip, with no recomputed event logic.
    """
    return s_end


def _replay_fwd(s0, args, hist, lengths, acc, s_end):
    return s_end, (args, hist, lengths, acc)


def _replay_bwd(res, ct):
    args, hist, lengths, acc = res
    lam, d_args = _adjoint_steps(hist, lengths, acc, ct, args)
    return lam, d_args, None, None, None, None


def _adjoint_steps(hist, lengths, acc, lam, args):
    """The discrete adjoint of the recorded trips: ``lam`` (the cotangent of the end
    state) pulled back through every accepted RK4 step (``acc``; of length ``dt``, the
    last one of ``h_last``: ``lengths``), last first, and the cotangents of ``args``
    accumulated. The trips go in groups of :data:`RECORD_EVERY`: the first trip's step is
    linearized at its recorded start state, and each step's value (where it was
    accepted) is where the next trip's step starts, so the other trips' states need no
    records and cost nothing more.

    The step is differentiated with the state as six separate components (a tuple of
    rows, :func:`slipjax.model.dynamics.stance_rate_rows`) and the cotangent carried so:
    read as one ``(6,)`` array, the pullback of each component read (``s[0]``, ...) is a pad
    and the stacked rates' a concatenate, and XLA evaluated those fusions' expressions for
    every component of the output, not once. Under ``vmap`` the lanes walk the trips
    together, lanes-last, reading one trip's block of the batch-first buffers at a time.
    Measured against the same walk on ``(6,)`` arrays batched by ``vmap``: reverse mode
    385-388 -> 233-240 ms (docs/performance.md, "Reverse mode's records")."""
    def walk(group, n, lam, args):
        # trips in groups of RECORD_EVERY, last first: a group's first trip starts from its
        # record, each next one from where the one before went (the value of its step's
        # linearization, so nothing is computed that the pullbacks do not need)
        def body(carry):
            i, lam, d = carry
            i = i - 1
            s, hs, takes = group(i)
            # the work integrals were not recorded: nothing reads them, so their values
            # do not enter the pullback (dynamics.FIELD_COMPONENTS)
            s = s + tuple(jnp.zeros_like(s[0]) for _ in range(len(lam) - len(s)))

            def step(h):
                return lambda s, a: rk4(s, stance_rate_rows(s, *a), h, lambda x: stance_rate_rows(x, *a))

            vjps = []
            for h, take in zip(hs, takes):
                s1, vjp = jax.vjp(step(h), s, args)
                vjps.append(vjp)
                s = tuple(jnp.where(take, u, v) for u, v in zip(s1, s))
            for vjp, take in zip(reversed(vjps), reversed(takes)):
                d_s, d_a = vjp(lam)
                lam = tuple(jnp.where(take, u, v) for u, v in zip(d_s, lam))
                d = jax.tree_util.tree_map(lambda u, v: u + jnp.where(take, v, 0.0), d, d_a)
            return i, lam, d

        zero = jax.tree_util.tree_map(jnp.zeros_like, args)
        _, lam, d = lax.while_loop(lambda cr: cr[0] > 0, body, (-(-n // RECORD_EVERY), _rows(lam), zero))
        return jnp.stack(lam), d

    def used(acc):  # 1 + the last trip with an accepted step, per lane (0: none)
        return jnp.max(jnp.where(acc, jnp.arange(1, acc.shape[-1] + 1), 0), axis=-1).astype(jnp.int32)

    def length(j, last, lengths):  # the step of trip j: dt, or h_last for the last accepted one
        dt, h_last = lengths
        return jnp.where(j == last, h_last, dt)

    def plain(hist, lengths, acc, lam, args):
        last = used(acc) - 1

        def group(i):
            trips = [RECORD_EVERY * i + k for k in range(RECORD_EVERY)]
            return _rows(hist[i]), [length(j, last, lengths) for j in trips], [acc[j] for j in trips]

        return walk(group, last + 1, lam, args)

    steps = jax.custom_batching.custom_vmap(plain)

    @steps.def_vmap
    def _rule(axis_size, in_batched, hist, lengths, acc, lam, args):
        hist, acc = (x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))
                     for x, b in zip((hist, acc), (in_batched[0], in_batched[2])))
        lengths, lam, args = _lanes_last(axis_size, (in_batched[1],) + tuple(in_batched[3:]), lengths, lam, args)
        last = used(acc) - 1  # (B,)

        def group(i):  # the group's trips of every lane, lanes-last: four (B,) rows, ...
            block = lax.dynamic_index_in_dim(hist, i, 1, keepdims=False)  # (B, 4)
            trips = [RECORD_EVERY * i + k for k in range(RECORD_EVERY)]
            return (_rows(jnp.moveaxis(block, 0, -1)), [length(j, last, lengths) for j in trips],
                    [lax.dynamic_index_in_dim(acc, j, 1, keepdims=False) for j in trips])

        return _batch_first(walk(group, jnp.max(last) + 1, lam, args))

    return steps(hist, lengths, acc, lam, args)


def _rows(x):
    """The components of a state (its leading axis) as a tuple."""
    return tuple(x[i] for i in range(x.shape[0]))


_replay.defvjp(_replay_fwd, _replay_bwd)


def _on_event(c: Segment, leg: Leg, comp: Comp, t_cap=None) -> Segment:
    """Give the state at a located event its event-time sensitivity (implicit function).

    The loop finds the event step length ``tau`` without derivatives, so the state ``s1``
    it ends at carries the derivative of ``RK4(s_prev, tau)`` at fixed ``tau``. Here it is
    moved by ``v delta``, with ``v = dRK4(s_prev, tau)/dtau`` (exact, a ``jvp`` of the step
    in its length) and ``delta`` 0 in value but with the implicit-function derivative of
    the discrete event condition ``g(RK4(s_prev, tau)) = 0``:
    ``d delta = -(dg at fixed tau) / (g_s . v)``. So derivatives are exactly those of the
    located-event algorithm (the saltation term included), while the per-step derivatives
    in the loop cover only the RK4 state. A segment that ended at its time cap ``t_cap``
    (the end of the RIC impulse) moves by ``delta = dt_cap - dt`` the same way. Values
    are unchanged (:func:`slipjax.model.events.same`); without differentiation this is dead code,
    left out of a values-only trace (:func:`slipjax.model.events.values_only`).
    """
    if tracing_values_only():  # nothing to move: differentiating this trace raises instead
        t, s, f, g = left_out((c.t, c.s, c.f, c.g))
        return c._replace(t=t, s=s, f=f, g=g)
    sg = lax.stop_gradient
    sp, h, leg_v, comp_v = sg((c.s_prev, c.h_last, leg, comp))
    fp = stance_rates(sp, leg_v, comp_v)
    _, v = jax.jvp(lambda h: rk4_step(sp, fp, h, leg_v, comp_v)[0], (h,), (jnp.ones_like(h),))
    v = sg(v)

    def guard_at(s):
        g, _ = guards(s, stance_rates(s, leg, comp), leg, comp)
        return _pick(g, c.ev)  # (CAP picks g[0]; delta ignores it there)

    g_ev, dg_dh = jax.jvp(guard_at, (c.s,), (v,))
    located = c.located & (c.ev != CAP)
    delta = jnp.where(located, -safe_div(g_ev - sg(g_ev), sg(dg_dh)), 0.0)
    if t_cap is not None:
        at_cap = (c.ev == CAP) & (c.status == OK)
        delta = jnp.where(at_cap, (t_cap - sg(t_cap)) - (c.t - sg(c.t)), delta)
    s = c.s + v * delta
    f = stance_rates(s, leg, comp)
    g, _ = guards(s, f, leg, comp)
    return c._replace(t=same(c.t, c.t + delta), s=same(c.s, s), f=same(c.f, f), g=same(c.g, g))


def _failure_code(c: Segment, p: Params, leg: Leg, ground: Window):
    """The reason of a failure found in a segment loop (docs/model.md#failure), from the state it kept."""
    bounce, fall, collapse = _once(*_broken(c.s, leg_geometry(c.s, leg)[2], p, ground))
    code = jnp.where(bounce, BOUNCE_BACK, NON_FINITE)
    code = jnp.where(fall, FALL, code)
    code = jnp.where(collapse, COLLAPSE, code)
    return c._replace(status=jnp.where(c.status == PENDING, code, c.status).astype(jnp.int32))


def run_stance(p: Params, leg: Leg, terrain: Terrain, t_td, s_td, dE_plus, alive, cfg: SimConfig, h):
    """Integrate one stance from touchdown to liftoff (or failure).

    Three segments, each an RK4 loop with a fixed compensation force, and the resets
    between them done once a stance, outside the per-step loops: compression until BOTTOM;
    for RIC the impulse until ``t_B + dt_imp`` (or liftoff); decompression until LIFTOFF.
    Returns a dict of what the stride records.
    """
    dtype = s_td.dtype
    zero = like(t_td, 0.0, t_td.dtype)
    none = Comp(zero, zero)
    bounded = cfg.loop != "while" and cfg.scan_trips is not None
    trips = cfg.scan_trips if bounded else (cfg.trip_bound(),) * 3
    # the while loops' bound per sample: max_stance / h plus room for events
    trip_cap = like(t_td, 2**30, jnp.int32) if bounded else cfg.stance_steps(h)
    never = jnp.asarray(flight.NEVER, dtype)
    f0 = stance_rates(s_td, leg, none)
    g0, _ = lax.stop_gradient(guards(s_td, f0, leg, none))  # loop steering only
    i32 = lambda v: like(t_td, v, jnp.int32)  # noqa: E731
    no = like(t_td, False, bool)
    c = Segment(t=t_td, s=s_td, f=f0, g=g0, done=~alive | (g0[BOTTOM] <= 0), redo=no,
                tau=zero, ev=i32(BOTTOM), newton=i32(0), residual=zero, located=no, s_prev=lax.stop_gradient(s_td), h_last=zero,
                status=i32(OK), trips=i32(0), f_peak=zero, fr_num=zero, fr_den=zero + 1.0,
                dense=like(t_td, jnp.zeros((max(cfg.save_stance, 1), 5)), dtype), n_dense=i32(0))
    c = _save(_peaks(c, g0, s_td, leg), s_td, cfg)
    # the ground under the COM during this stance (the fall guard of docs/model.md#failure), from a little
    # behind the touchdown position on: the COM moves forward in stance (or bounces back)
    ground = window(terrain, s_td[0] - 0.25 * p.r0, cfg.ground_window)
    # --- compression, until BOTTOM (at once if rdot >= 0 at touchdown, docs/model.md#events)
    # (a failure's reason is told apart once, after the last segment: a segment that fails
    # ends the stance, so the state that broke a guard is the one the stance ends with)
    c = _segment(c, p, leg, none, ground, t_td, None, (BOTTOM,), trips[0], cfg, h, trip_cap)
    ok = alive & (c.status == OK) & c.done
    res_bottom = c.residual
    reached_bottom = ok
    t_b, s_b = c.t, c.s
    r_b = leg_geometry(s_b, leg)[2]
    comp, stiff_sat = control.compensation(p, dE_plus, r_b)
    f_b = c.f - _comp_rates(s_b, leg, none) + _comp_rates(s_b, leg, comp)
    c = c._replace(f=f_b)
    c = _begin(c, leg, comp, c.done)
    lifted = ok & (c.g[LO_F] <= 0)  # LIFTOFF at once if F <= 0 at BOTTOM (docs/model.md#events)
    ric = (p.strategy == RIC) & control.compensates(p)
    c = c._replace(done=~ok | lifted | ~ric, ev=i32(LO_F), residual=zero)
    c = _peaks(c, c.g, s_b, leg)
    fc_peak = jnp.abs(comp_force(r_b, leg, comp))  # |F_comp| is affine in r: ends
    # --- RIC impulse, until t_B + dt_imp or LIFTOFF
    t_end = t_b + p.dt_imp
    if cfg.impulse:  # (left out of the program when no sample uses RIC: it ends at once there)
        c = _segment(c, p, leg, comp, ground, t_td, jnp.where(ric, t_end, never), (LO_F, LO_R), trips[1], cfg, h,
                     trip_cap)
    ok = ok & (c.status == OK)
    lifted = lifted | (ok & ric & (c.ev != CAP) & c.done)
    ended = ok & ric & (c.ev == CAP)
    comp2 = Comp(jnp.where(ric, zero, comp.a), comp.b)
    f_e = c.f - _comp_rates(c.s, leg, comp) + _comp_rates(c.s, leg, comp2)
    c = _begin(c._replace(f=f_e), leg, comp2, c.done)
    lifted = lifted | (ended & (c.g[LO_F] <= 0))  # at once if F <= 0 when the impulse ends
    c = c._replace(done=~ok | lifted, ev=jnp.where(lifted, c.ev, LO_F).astype(jnp.int32))
    # --- decompression, until LIFTOFF
    c = _failure_code(_segment(c, p, leg, comp2, ground, t_td, None, (LO_F, LO_R), trips[2], cfg, h,
                                  trip_cap), p, leg, ground)
    ok = ok & (c.status == OK)
    lifted = lifted | (ok & c.done)
    # out of trips: past the maximum stance time it is no_liftoff (the while loop's bound
    # is max_stance / dt plus room for events), before it the loop bound was too small
    status = fail(c.status, jnp.where(c.t - t_td >= cfg.max_stance, NO_LIFTOFF, TRIP_LIMIT), alive & ~lifted)
    return dict(t=c.t, s=c.s, lifted=lifted, status=status.astype(jnp.int32), t_b=t_b, r_b=r_b,
                reached_bottom=reached_bottom, stiff_sat=stiff_sat & alive, t_end=t_end,
                lo_kind=jnp.where(c.ev == LO_R, LO_R, LO_F).astype(jnp.int32),
                residual=jnp.stack([res_bottom, c.residual]),
                f_peak=c.f_peak, fr_peak=c.fr_num / c.fr_den, trips=c.trips,
                fc_peak=jnp.maximum(fc_peak, jnp.abs(comp_force(leg_geometry(c.s, leg)[2], leg, comp2))),
                dense=c.dense, n_dense=c.n_dense)
