"""The hybrid integrator: a scan over strides around one loop over each stance.

One stride runs APEX -> descent -> TOUCHDOWN -> compression -> BOTTOM -> decompression
-> LIFTOFF -> ascent -> APEX (docs/model.md#events). Flight is closed form (:mod:`slipjax.model.flight`);
stance is fixed-step RK4 with events located inside the step (:mod:`slipjax.model.events`).
Everything that happens once a stride (control, flight, recording) sits in the outer
``lax.scan`` and not in the per-step loop, so under ``vmap`` a batch pays for it once a
stride, not once a step; every iteration of the stance loop is one uniform RK4 step
(a normal step, or the redo of a step with the located event length).

:func:`simulate` is written for ONE robot; ``jit`` and ``vmap`` are applied at the edge
(:mod:`slipjax.run`, :mod:`slipjax.analyses.sweep`). A sample that fails freezes at its last good
state with a status code; nothing it computes afterwards can reach another sample.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from . import accuracy, control, flight, records
from .dynamics import Leg, leg_angle, leg_energy, leg_geometry
from .events import safe_div
from .params import FLOAT_FIELDS, RIC, Params, SimConfig
from .records import (FALL, NO_APEX, NO_TOUCHDOWN, OK, REACHED_APEX, REACHED_BOTTOM, REACHED_LO, REACHED_NONE,
                      REACHED_TD, STEP_TOO_COARSE, STUBBED, Records, fail)
from .stance import batched_like, like, run_stance, select
from .terrain import StrideGround, Terrain, height, level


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


def initial_apex(p: Params, terrain: Terrain) -> ApexState:
    """Apex 0 (docs/model.md#events): ``x = x0, y = h(x0) + y0, vx = vx0, vy = 0``, empty controller memory."""
    h0 = height(terrain, p.x0)
    z = like(h0, 0.0, h0.dtype)
    return ApexState(t=z, x=p.x0 + z, y=h0 + p.y0, vx=p.vx0 + z, href=h0, xbar=p.vx0 + z,
                     ts_prev=control.paper_stance_time(p) + z, dE_plus=z, t_lo=z,
                     status=like(h0, OK, jnp.int32), fail_stride=like(h0, 0, jnp.int32))


def stride_parts(p: Params, terrain: Terrain, a: ApexState, n, cfg: SimConfig, h=None):
    """:func:`stride`, its records before the fill: ``(next apex, {name: (value, flag)})``,
    ``flag`` the condition under which the record is defined (``None``: always)."""
    if h is None:
        h = accuracy.stance_step(p, cfg)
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
    status = fail(status, code, ~td_ok)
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
    st = run_stance(p, leg, terrain, t_td, s_td, dE_plus, td_ok, cfg, lax.stop_gradient(h))
    lo_ok = td_ok & st["lifted"]
    status = fail(status, st["status"], ~lo_ok)
    x_lo, y_lo, vx_lo, vy_lo, w_comp, w_damp = st["s"]
    t_lo = st["t"]
    r_lo = leg_geometry(st["s"], leg)[2]
    e_lo = leg_energy(x_lo, y_lo, vx_lo, vy_lo, leg)
    dE_minus, dE_next = control.energy_update(p, e_td, e_lo, dE_plus)
    t_stance = t_lo - t_td
    xbar = safe_div(x_lo - x_td, t_stance)
    # --- ascent: closed-form apex ----------------------------------------------------------
    up = vy_lo > 0
    t_up = jnp.where(up, vy_lo, 0.0) / p.g
    clear_up = flight.min_clearance(x_lo, y_lo, vx_lo, vy_lo, t_up, p.g, terrain)
    code = jnp.where(clear_up < 0.2 * p.r0, FALL, OK)
    code = jnp.where(up, code, NO_APEX)
    apex_ok = lo_ok & (code == OK)
    status = fail(status, code, ~apex_ok)
    nxt = ApexState(
        t=t_lo + t_up, x=x_lo + vx_lo * t_up, y=y_lo + 0.5 * vy_lo * t_up, vx=vx_lo,
        href=leg.py, xbar=xbar, ts_prev=t_stance, dE_plus=dE_next, t_lo=t_lo,
        status=status.astype(jnp.int32),
        fail_stride=jnp.where(alive & ~apex_ok, n, a.fail_stride).astype(jnp.int32))
    frozen = a._replace(status=nxt.status, fail_stride=nxt.fail_stride)
    nxt = select(apex_ok, nxt, frozen)
    reached = jnp.where(apex_ok, REACHED_APEX, jnp.where(lo_ok, REACHED_LO, jnp.where(
        st["reached_bottom"], REACHED_BOTTOM, jnp.where(td_ok, REACHED_TD, REACHED_NONE))))
    bottom = reached >= REACHED_BOTTOM
    ric = lo_ok & (p.strategy == RIC) & control.compensates(p)
    # each record and the flag that says it is defined (None: always); past a failure it
    # holds the fill value 0 (:func:`filled`)
    parts = dict(
        apex_t=(nxt.t, apex_ok), apex_x=(nxt.x, apex_ok), apex_y=(nxt.y, apex_ok),
        apex_href=(nxt.href, apex_ok), apex_vx=(nxt.vx, apex_ok),
        apex_E=(0.5 * p.m * nxt.vx**2 + p.m * p.g * (nxt.y - nxt.href), apex_ok),
        reached=(reached.astype(jnp.int32), None), theta_td=(theta, alive), dE_plus=(dE_plus, alive),
        angle_saturated=(ang_sat, alive), stiffness_saturated=(st["stiff_sat"], td_ok),
        td_t=(t_td, td_ok), td_x=(x_td, td_ok), td_y=(y_td, td_ok), td_vx=(a.vx, td_ok),
        td_vy=(vy_td, td_ok), td_theta=(leg_angle(x_td, y_td, leg), td_ok),
        td_r=(jnp.sqrt((x_td - px) ** 2 + (y_td - leg.py) ** 2), td_ok),
        foot_x=(px, td_ok), foot_y=(leg.py, td_ok), E_td=(e_td, td_ok),
        bottom_t=(st["t_b"], bottom), bottom_r=(st["r_b"], bottom),
        ric_end_t=(jnp.minimum(st["t_end"], t_lo), ric),
        lo_t=(t_lo, lo_ok), lo_x=(x_lo, lo_ok), lo_y=(y_lo, lo_ok), lo_vx=(vx_lo, lo_ok),
        lo_vy=(vy_lo, lo_ok), lo_r=(r_lo, lo_ok), lo_theta=(leg_angle(x_lo, y_lo, leg), lo_ok),
        lo_kind=(st["lo_kind"].astype(jnp.int32), lo_ok), E_lo=(e_lo, lo_ok),
        dE_minus=(dE_minus, lo_ok), W_comp=(w_comp, lo_ok), W_damp=(w_damp, lo_ok),
        peak_force=(st["f_peak"], td_ok), peak_comp_force=(st["fc_peak"], td_ok),
        peak_friction=(st["fr_peak"], td_ok), stance_steps=(st["trips"], None),
        guard_residual=(st["residual"], lo_ok), stance_t=(st["dense"][:, 0], None),
        stance_xy=(st["dense"][:, 1:3], None), stance_v=(st["dense"][:, 3:5], None),
        stance_n=(st["n_dense"], td_ok))
    return nxt, parts


def filled(parts: dict) -> dict:
    """The records of one stride from :func:`stride_parts`: each value where its flag holds,
    else the fill value (0, ``False``)."""
    out = {}
    for k, (v, ok) in parts.items():
        v = jnp.asarray(v)
        out[k] = v if ok is None else (v & ok if v.dtype == jnp.bool_ else jnp.where(ok, v, jnp.zeros((), v.dtype)))
    return out


def stride(p: Params, terrain: Terrain, a: ApexState, n, cfg: SimConfig, h=None):
    """One stride from apex ``a`` (stride number ``n``, 1-based). Returns ``(next apex, record)``.

    ``h`` is the stance RK4 step [s]; ``None`` takes :func:`slipjax.model.accuracy.stance_step`.
    """
    nxt, parts = stride_parts(p, terrain, a, n, cfg, h)
    return nxt, filled(parts)


def simulate(p: Params, terrain: Terrain, cfg: SimConfig = SimConfig(), h=None,
             start: ApexState | None = None) -> Records:
    """Simulate one robot for ``cfg.n_strides`` strides from its initial apex (docs/model.md: events, control, failure).

    ``p`` and ``terrain`` are pytrees of scalars / 1-D arrays for ONE robot (``vmap`` this
    function for a batch); ``cfg`` is static. Not jitted here: see :func:`slipjax.run.run`.

    ``terrain``: a :class:`~slipjax.model.terrain.Terrain` (ground along ``x``), or a
    :class:`~slipjax.model.terrain.StrideGround` (ground per stride, docs/model.md#stochastic-ground: stride
    ``first + i`` runs on flat ground at ``heights[i]``, ``cfg.n_strides`` of them; apex 0
    is above ground at 0). The choice is made when tracing: a ``Terrain`` run is the same
    computation as without the option.

    ``h`` is the stance RK4 step [s] of this sample; ``None`` takes
    :func:`slipjax.model.accuracy.stance_step` (the step that meets ``cfg.tol``, or the forced
    ``cfg.dt``). The step carries no derivative: it is a choice of the algorithm, held
    constant under differentiation (docs/model.md#accuracy). A forced step too coarse for the sample's
    time scales (:func:`slipjax.model.accuracy.too_coarse`) ends the run before stride 1 with
    status ``step_too_coarse``. ``err_est`` is filled by the edges that run the companion
    step (:func:`slipjax.model.accuracy.run_with_estimate`); here it is -1 (not estimated).

    ``start``: an :class:`ApexState` to start from instead of the initial apex (the robot
    and the controller's memory, e.g. the last apex of an earlier run, to continue it;
    :mod:`slipjax.analyses.robustness`, :func:`simulate_carry`). It becomes apex 0 of the records and
    the strides are numbered from 1 after it (from ``first`` on a ``StrideGround``).
    ``None`` (the default) starts from :func:`initial_apex`.
    """
    return simulate_carry(p, terrain, cfg, h, start)[0]


def simulate_carry(p: Params, terrain, cfg: SimConfig = SimConfig(), h=None,
                   start: ApexState | None = None) -> tuple[Records, ApexState]:
    """:func:`simulate`, also returning the last apex state (the robot and the controller's
    memory: frozen at the last good apex if the run failed), to continue the run from it
    (``start=``): a long run in blocks of strides (:mod:`slipjax.engine.blocks`) carries it from
    block to block and gives the records of one run."""
    a0, h, last, rec = _strides(p, terrain, cfg, h, start, None)
    cat = lambda first, rest: jnp.concatenate([jnp.reshape(first, (1,)), rest])  # noqa: E731
    for k, v in _apex0(a0, p).items():
        rec[k] = cat(v, rec[k])
    return _records(a0, h, last, rec), last


class RecordBlock(NamedTuple):
    """The per-stride and apex records of a run as two arrays, as the stride ``scan`` wrote
    them (:func:`simulate_block`): ``floats`` ``(n_strides + 1, F)`` and ``ints``
    ``(n_strides + 1, I)`` (booleans as 0 / 1), row ``n`` written by stride ``n``, row 0
    apex 0 (zeros in the per-stride columns). ``columns``: ``(name, kind, shape, dtype,
    column, first_row)`` per record (static), ``kind`` ``'f'`` or ``'i'``; record
    ``name`` is ``block[first_row:, column:column + size]`` reshaped to
    ``(rows,) + shape`` (``first_row`` 0 for the apex fields, 1 for the per-stride ones)."""

    floats: jnp.ndarray
    ints: jnp.ndarray
    columns: tuple


def simulate_block(p: Params, terrain, cfg: SimConfig = SimConfig(), h=None,
                   start: ApexState | None = None) -> tuple[Records, ApexState, RecordBlock]:
    """:func:`simulate_carry`, with the records also as one :class:`RecordBlock`: each
    stride writes its records into the ``scan``'s output as two rows instead of one array
    per record. The :class:`Records` returned are views of the block (the same values).

    For a program that returns every record (:func:`slipjax.engine.runner.run_one`): XLA
    writes each of the ~45 records of a stride, and packs each into the program's output,
    as a kernel of its own; written as a block, the 128-lane run program has about 50
    kernels fewer and compiles in about 0.5 s less (docs/performance.md). A program that
    reads only some records should use :func:`simulate`: a block keeps every record
    alive (nothing of it is removed as unused)."""
    columns: list = []
    a0, h, last, (bf, bi) = _strides(p, terrain, cfg, h, start, columns)
    apex0 = _apex0(a0, p)
    fcols = [(c[4], apex0[c[0]]) for c in columns if c[1] == "f" and c[0] in apex0]
    row0 = jnp.zeros(bf.shape[-1:], bf.dtype).at[jnp.asarray([j for j, _ in fcols], jnp.int32)].set(
        jnp.stack([v for _, v in fcols]).astype(bf.dtype))
    bf = jnp.concatenate([row0[None], bf])
    bi = jnp.concatenate([jnp.zeros((1,) + bi.shape[-1:], bi.dtype), bi])
    columns = tuple(c + (0 if c[0] in apex0 else 1,) for c in columns)
    rec = {}
    for name, kind, shape, dtype, col, first in columns:
        src = bf if kind == "f" else bi
        v = src[first:, col:col + math.prod(shape)].reshape((src.shape[0] - first,) + shape)
        rec[name] = v if kind == "f" else v.astype(dtype)
    return _records(a0, h, last, rec), last, RecordBlock(bf, bi, columns)


def _stride_rows(parts: dict, columns: list):
    """One stride's records (:func:`stride_parts`) as a float row and an int row (booleans
    as 0 / 1, in name order), the fill applied to each row at once (one select instead of
    one per record); ``columns`` is set to their ``(name, kind, shape, dtype, column)``."""
    vals = {k: jnp.asarray(parts[k][0]) for k in sorted(parts)}
    flags: list = []  # the distinct flags, by identity (a handful: alive, td_ok, lo_ok, ...)
    which = {}
    for k in vals:
        ok = parts[k][1]
        if ok is not None and not any(ok is f for f in flags):
            flags.append(ok)
        which[k] = 0 if ok is None else 1 + next(i for i, f in enumerate(flags) if ok is f)
    flag_row = jnp.stack([jnp.asarray(True)] + [jnp.asarray(f, bool) for f in flags])
    fdt = jnp.result_type(*[v for v in vals.values() if jnp.issubdtype(v.dtype, jnp.floating)])
    rows, cols, _ = records.split_by_kind(vals, fdt)
    columns[:] = cols
    out = []
    for kind in ("f", "i"):
        row = jnp.concatenate(rows[kind])
        sel = [which[k] for k, kd, shape, _, _ in cols if kd == kind for _ in range(math.prod(shape))]
        mask = flag_row[jnp.asarray(sel, jnp.int32)]
        out.append(jnp.where(mask, row, jnp.zeros((), row.dtype)))
    return tuple(out)


def _records(a0: ApexState, h, last: ApexState, rec: dict) -> Records:
    """The :class:`Records` of a run from its per-stride and apex records ``rec``: the
    status and failure stride of its last apex, its step ``h``, ``err_est`` -1."""
    return Records(status=last.status, fail_stride=last.fail_stride, dt=h + 0.0 * a0.t,
                   err_est=like(a0.t, -1.0, a0.t.dtype), **rec)


def _apex0(a0: ApexState, p: Params) -> dict:
    """The apex records of apex 0."""
    return dict(apex_t=a0.t, apex_x=a0.x, apex_y=a0.y, apex_href=a0.href, apex_vx=a0.vx,
                apex_E=0.5 * p.m * a0.vx**2 + p.m * p.g * (a0.y - a0.href))


def _strides(p: Params, terrain, cfg: SimConfig, h, start, columns):
    """The stride ``scan`` of :func:`simulate_carry`: ``(apex 0, step, last apex, records)``,
    the records one array per record, or with ``columns`` (a list) as the two row arrays
    of :func:`_stride_rows`."""
    per_stride = isinstance(terrain, StrideGround)
    h = lax.stop_gradient(accuracy.stance_step(p, cfg) if h is None else jnp.asarray(h))
    if start is not None:
        a0 = start
    else:
        a0 = initial_apex(p, level(jnp.zeros_like(p.m)) if per_stride else terrain)
    a0 = depends_on_params(a0, p)
    if cfg.dt is not None:
        coarse = accuracy.too_coarse(p, jnp.asarray(cfg.dt))
        a0 = a0._replace(status=fail(a0.status, STEP_TOO_COARSE, coarse),
                         fail_stride=jnp.where(coarse, 1, a0.fail_stride).astype(jnp.int32))

    if per_stride:
        if jnp.shape(terrain.heights) != (cfg.n_strides,):
            raise ValueError(f"a StrideGround needs one height per stride: shape ({cfg.n_strides},), "
                             f"got {jnp.shape(terrain.heights)}")

        def one(a, x, stride=stride):  # stride n on flat ground at its own height (docs/model.md#stochastic-ground)
            n, ground = x
            return stride(p, level(ground), a, n, cfg, h)

        xs = (jnp.asarray(terrain.first, jnp.int32) + jnp.arange(cfg.n_strides, dtype=jnp.int32),
              jnp.asarray(terrain.heights))
    else:
        def one(a, n, stride=stride):
            return stride(p, terrain, a, n, cfg, h)

        xs = jnp.arange(1, cfg.n_strides + 1, dtype=jnp.int32)

    if columns is None:
        step = one
    else:
        def step(a, x):
            nxt, parts = one(a, x, stride_parts)
            return nxt, _stride_rows(parts, columns)

    last, rec = lax.scan(checkpointed(step, cfg), a0, xs)
    return a0, h, last, rec


def checkpointed(step, cfg: SimConfig):
    """``step``, the body of a stride ``scan``, under ``jax.checkpoint`` where ``cfg`` asks
    for it: reverse mode with ``loop="scan"``, or ``"adjoint"`` with
    ``checkpoint_strides``. Only the apex states between strides are then kept, and each
    stride's loops run again in the backward pass, so memory grows with strides, not with
    their steps."""
    if cfg.loop == "scan" or (cfg.loop == "adjoint" and cfg.checkpoint_strides):
        return jax.checkpoint(step)
    return step


def depends_on_params(a: ApexState, p: Params) -> ApexState:
    """``a`` with each float leaf made to depend on every float parameter (values unchanged,
    :func:`~slipjax.model.stance.batched_like`): differentiated, the stride ``scan``'s carry
    then has its tangents from the start (the initial apex does not depend on ``mu`` or
    ``k``), batched like the samples through the product with the leaf; ``tanh`` keeps
    every factor finite, so a reverse pass gets exact zeros."""
    scale = jnp.tanh(sum(jnp.asarray(getattr(p, f)) for f in FLOAT_FIELDS))
    return a._replace(**{f: batched_like(getattr(a, f), scale * getattr(a, f)) for f in a._fields
                         if jnp.issubdtype(jnp.asarray(getattr(a, f)).dtype, jnp.floating)})
