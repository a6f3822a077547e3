"""Floquet analysis of the controlled gait: the apex-to-apex return map and its fixed point.

On flat ground a stride of the HFC-controlled SLIP runner is a map ``P: z_n -> z_{n+1}``
of the Markov state at apex ``n``: the robot's apex state and the controller's memory.
The apex ``x`` and ``t`` drop out (translation invariance in space and time), and so does
``vy = 0``. The state is

=========  ======================================================  ======
component  meaning                                                 unit
=========  ======================================================  ======
h          apex height above the foothold, ``y - href``            m
vx         apex forward speed                                      m/s
xbar       average forward speed of the stance just completed     m/s
dE_plus    compensation planned for the next stance (Eq. 11)       J
ts_prev    duration of the stance just completed (``measured``)    s
=========  ======================================================  ======

With ``ts_mode="paper"`` the stance time of Eq. 6 is ``pi sqrt(m/k)`` and ``ts_prev`` is
not part of the state (``z`` has 4 components); with ``ts_mode="measured"`` it is (5).
The layout is static (``measured``); a batch mixing both modes uses the 5-component
layout, whose extra multiplier is then exactly 0 for the paper-mode samples.

:func:`return_map` builds an :class:`~slipjax.integrate.ApexState` from ``z`` on flat
ground (``x = t = t_lo = 0``: the flight-time limit then measures the descent only, which
changes nothing for a stride that succeeds), calls :func:`~slipjax.integrate.stride`
and reads ``z'`` back. A failed stride freezes the state (``P(z) = z`` there!), so every
function here carries the stride's status and never counts a failed stride as a fixed
point.

:func:`fixed_point` solves ``P(z) - z = 0`` by damped Newton with the Jacobian from
``jax.jacfwd`` (forward mode runs through the stance ``while`` loops and the located event
times, so it includes the saltation terms), with a fixed number of iterations and no
Python control flow on values: it is ``jit``-able and ``vmap``-able over parameters. The
start is the warm-up state: the apex, among ``warmup`` strides simulated from the paper's
initial apex (``x0, y0, vx0``; restarted with a smaller first-stride ``xbar`` where a
stride fails), that moved least in one stride (the last one for a run that converges,
and a point near the fixed point for one that drifts away slowly). "No fixed point"
therefore means none found from that start: e.g. at ``mu = 0``, ``k = 3565`` N/m Newton
heads for the vertical-hopping fixed point ``vx = 0`` of an unregulated speed, and stops
at the bounce-back boundary. :func:`floquet` adds the Jacobian ``DP(z*)``, its eigenvalues (the Floquet
multipliers) and the spectral radius; :func:`floquet_batch` runs it jitted and vmapped
over a batch of parameters (for heatmaps). Where no fixed point is found (Newton did
not converge, or the stride from ``z*`` fails) ``exists`` is False and the other
outputs hold finite fill values (0), never NaN.

Residuals and tolerances are measured in scaled units: ``h / y_des``, speeds over
``max(xd_des, sqrt(g r0))``, energy over ``m g y_des``, time over ``pi sqrt(m/k)``.
Multipliers do not depend on this scaling (it is a similarity transform of ``DP``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import control
from . import edge
from .integrate import ApexState, _select, initial_apex, stride
from .records import OK
from .params import TS_MEASURED, Params, SimConfig, validate
from .runner import as_arrays, batch_size, float_dtype, terrain_arrays
from .terrain import flat

STATE_NAMES = ("h", "vx", "xbar", "dE_plus", "ts_prev")
STATE_UNITS = ("m", "m/s", "m/s", "J", "s")


def state_size(measured: bool) -> int:
    """Number of components of ``z``: 4 (``ts_mode='paper'``) or 5 (``'measured'``)."""
    return 5 if measured else 4


def layout(p: Params, measured: bool | None = None) -> bool:
    """The static state layout: ``measured`` if given, else whether any sample of ``p``
    (concrete) uses ``ts_mode='measured'``. Pass ``measured`` explicitly under a trace."""
    if measured is not None:
        return bool(measured)
    try:
        return bool(np.any(np.asarray(p.ts_mode) == TS_MEASURED))
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        raise ValueError("cannot tell the state layout of traced parameters: "
                         "pass measured=True/False explicitly") from None


def scales(p: Params, measured: bool):
    """Scale of each component of ``z`` (the residual and step norms are in these units)."""
    v = jnp.maximum(p.xd_des, jnp.sqrt(p.g * p.r0))
    s = [p.y_des + 0.0 * v, v, v, p.m * p.g * p.y_des]
    if measured:
        s.append(control.paper_stance_time(p))
    return jnp.stack(s)


def _flat():
    return terrain_arrays(flat())


def apex_of(p: Params, z, measured: bool) -> ApexState:
    """The apex state on flat ground (x = t = 0) whose Markov part is ``z``."""
    zero = jnp.zeros_like(z[0])
    ts = z[4] if measured else control.paper_stance_time(p) + zero
    return ApexState(t=zero, x=zero, y=z[0], vx=z[1], href=zero, xbar=z[2], ts_prev=ts,
                     dE_plus=z[3], t_lo=zero, status=jnp.asarray(OK, jnp.int32),
                     fail_stride=jnp.asarray(0, jnp.int32))


def state_of(a: ApexState, measured: bool):
    """The Markov part ``z`` of an apex state."""
    parts = [a.y - a.href, a.vx, a.xbar, a.dE_plus]
    if measured:
        parts.append(a.ts_prev)
    return jnp.stack(parts)


def return_map(p: Params, z, cfg: SimConfig = SimConfig(), *, measured: bool | None = None,
               with_status: bool = False, dh=0.0):
    """One controlled stride on flat ground: ``z_{n+1} = P(z_n)``.

    ``p``: parameters of one robot; ``z``: the state (see the module docstring).
    ``dh`` [m]: the ground ahead is that much higher (lower if negative) than the ground
    under the apex: the stride lands, stands and lifts off on flat ground at ``dh``, and
    ``z'`` is measured above that new foothold (a ground-height disturbance, for
    :func:`gait_sensitivity`). Returns ``z'``, or ``(z', ok)`` with ``with_status``:
    ``ok`` is False if the stride failed (then ``z'`` is ``z``, frozen, and is no image
    of the map). Traceable and differentiable (``jax.jacfwd``, in ``z`` and ``dh``);
    not jitted here.
    """
    measured = layout(p, measured)
    z = jnp.asarray(z)
    g = _flat()
    ground = g._replace(heights=g.heights + jnp.asarray(dh, g.heights.dtype))
    # the apex is z[0] above the ground at 0 it leaves (href = 0); it lands on the ground at dh
    nxt, _ = stride(p, ground, apex_of(p, z, measured), jnp.int32(1), cfg)
    z1 = state_of(nxt, measured)
    return (z1, nxt.status == OK) if with_status else z1


def _map_and_jacobian(p, z, cfg, measured):
    """``(P(z), DP(z), ok)`` in one forward-mode pass (no NaN: non-finite entries -> 0)."""

    def f(z):
        z1, ok = return_map(p, z, cfg, measured=measured, with_status=True)
        return z1, (z1, ok)

    jac, (z1, ok) = jax.jacfwd(f, has_aux=True)(z)
    finite = jnp.all(jnp.isfinite(jac)) & jnp.all(jnp.isfinite(z1))
    ok = ok & finite
    return jnp.where(finite, z1, z), jnp.where(finite, jac, 0.0), ok


FALLBACK_XBAR = (0.85, 0.7, 0.55)  # restarts of the warm-up: xbar as fractions of vx0


def warmup_state(p: Params, n: int = 20, cfg: SimConfig = SimConfig(), *,
                 measured: bool | None = None, fallback: tuple = FALLBACK_XBAR):
    """Start for Newton: the apex with the smallest scaled one-stride change
    ``|z_{i+1} - z_i|`` among ``n`` strides simulated on flat ground.

    The strides start from the initial apex (``x0, y0, vx0``, empty controller memory).
    Where a stride fails, the next one restarts from the initial apex with the memory
    ``xbar`` set to the next fraction in ``fallback`` of ``vx0`` (the paper's first-stride
    ``xbar = vx0`` places the foot too far ahead for soft legs, whose first stance then
    bounces back, although a gait exists; a stance's mean speed is some 0.85 of the apex
    speed). Returns ``(z, ok)``; ``ok`` is False if no stride succeeded.
    """
    measured = layout(p, measured)
    terrain = _flat()
    a0 = initial_apex(p, terrain)
    s = scales(p, measured)
    fracs = jnp.asarray((1.0,) + tuple(fallback) + (fallback[-1] if fallback else 1.0,),
                        a0.xbar.dtype)

    def step(c, i):
        a, j = c
        nxt, _ = stride(p, terrain, a, i, cfg)
        za, zb = state_of(a, measured), state_of(nxt, measured)
        ok = nxt.status == OK
        move = jnp.where(ok, jnp.linalg.norm((zb - za) / s), jnp.inf)
        j = jnp.where(ok, j, jnp.minimum(j + 1, fracs.shape[0] - 1))
        restart = a0._replace(xbar=fracs[j] * a0.xbar)
        return (_select(ok, nxt, restart), j), (za, move)

    _, (zs, moves) = lax.scan(step, (a0, jnp.int32(0)), jnp.arange(1, n + 1, dtype=jnp.int32))
    i = jnp.argmin(moves)
    return zs[i], jnp.isfinite(moves[i])


def default_tol(dtype=None) -> float:
    """Scaled residual tolerance of Newton: 1e-9 in float64, 1e-4 in float32."""
    dtype = float_dtype() if dtype is None else dtype
    return 1e-9 if jnp.dtype(dtype) == jnp.float64 else 1e-4


class FixedPoint(NamedTuple):
    """Result of :func:`fixed_point` (one sample; leaves gain a batch axis under vmap).

    ``z``: the last accepted iterate (the fixed point if ``converged``); ``z_next``:
    ``P(z)``; ``jacobian``: ``DP(z)``; ``residual``: scaled ``|P(z) - z|``; ``ok``: the
    stride from ``z`` succeeds; ``converged``: ``ok`` and ``residual <= tol``;
    ``iterations``: map evaluations (trials) until the residual was first ``<= tol``
    (``max_iter + 1`` if never; the first one evaluates the start);
    ``start_ok``: the warm-up gave a start whose stride succeeds.
    """

    z: jnp.ndarray
    z_next: jnp.ndarray
    jacobian: jnp.ndarray
    residual: jnp.ndarray
    ok: jnp.ndarray
    converged: jnp.ndarray
    iterations: jnp.ndarray
    start_ok: jnp.ndarray


def _cast(p: Params) -> Params:
    """Validate and cast a robot given as plain values (Python or NumPy scalars), as
    :func:`slipjax.run` does; traced parameters (under ``jit`` / ``vmap``) pass as they are."""
    if any(isinstance(v, jax.core.Tracer) for v in p):
        return p
    return as_arrays(validate(p))


def fixed_point(p: Params, z0=None, cfg: SimConfig = SimConfig(), tol: float | None = None,
                max_iter: int = 16, *, warmup: int = 20, max_step: float = 0.25,
                measured: bool | None = None) -> FixedPoint:
    """Newton's method on ``P(z) - z = 0``, for one robot (traceable, vmappable).

    ``z0``: start (default: :func:`warmup_state` with ``warmup`` strides). Each of the
    ``max_iter`` iterations (a fixed count) evaluates ``P`` and ``DP`` once at a trial point
    ``z_a + lam d``: ``d = -(DP(z_a) - I)^{-1} (P(z_a) - z_a)`` from the last accepted point
    ``z_a``, its scaled length capped at ``max_step``. The trial is accepted if its stride
    succeeds and its scaled residual is smaller than ``z_a``'s (then ``lam = 1`` again),
    else ``lam`` is halved (backtracking: a trial that fails or overshoots never becomes
    the iterate). A converged iterate is kept (further trials are only accepted if better).
    Plain-valued parameters are validated and cast first (``ValueError`` naming a bad one).
    """
    p = _cast(p)
    measured = layout(p, measured)
    tol = default_tol() if tol is None else float(tol)
    if z0 is None:
        z0, start_ok = warmup_state(p, warmup, cfg, measured=measured)
    else:
        z0 = jnp.asarray(z0, float_dtype())
        start_ok = jnp.asarray(True)
    s = scales(p, measured)
    n = z0.shape[0]
    eye = jnp.eye(n, dtype=z0.dtype)

    def newton_dir(z, z1, jac):
        # in scaled units u = z / s: (S^-1 J S - I) du = -(z1 - z) / s
        a = jac * s[None, :] / s[:, None] - eye
        r = (z1 - z) / s
        du = jnp.linalg.solve(a, -r)
        good = jnp.all(jnp.isfinite(du))
        du = jnp.where(good, du, 0.0)
        norm = jnp.linalg.norm(du)
        du = du * jnp.minimum(1.0, max_step / jnp.maximum(norm, 1e-300))
        return du * s

    big = jnp.asarray(jnp.finfo(z0.dtype).max, z0.dtype)

    def body(c, _):
        za, z1a, ja, ra, oka, d, lam, its = c
        zt = za + lam * d
        z1, jac, ok = _map_and_jacobian(p, zt, cfg, measured)
        r = jnp.linalg.norm((z1 - zt) / s)
        accept = ok & (r < ra)
        za, z1a, ja = (jnp.where(accept, u, v) for u, v in ((zt, za), (z1, z1a), (jac, ja)))
        ra = jnp.where(accept, r, ra)
        oka = oka | accept
        d = jnp.where(accept, newton_dir(za, z1a, ja), d)
        lam = jnp.where(accept, 1.0, 0.5 * lam)
        its = its + (ra > tol).astype(jnp.int32)  # trials until the first converged one
        return (za, z1a, ja, ra, oka, d, lam, its), None

    zero_j = jnp.zeros((n, n), z0.dtype)
    c0 = (z0, z0, zero_j, big, jnp.asarray(False), jnp.zeros_like(z0), jnp.asarray(0.0, z0.dtype),
          jnp.int32(0))
    (z, z1, jac, r, ok, _, _, its), _ = lax.scan(body, c0, None, length=max_iter + 1)
    r = jnp.where(ok, r, 0.0)  # no float max leaks out: ok says whether r means anything
    return FixedPoint(z=z, z_next=z1, jacobian=jac, residual=r, ok=ok,
                      converged=ok & (r <= tol), iterations=its,
                      start_ok=start_ok)


class Floquet(NamedTuple):
    """Result of :func:`floquet` (one sample; leaves gain a batch axis under vmap).

    ``z``: fixed point ``z*``; ``jacobian``: ``DP(z*)``; ``multipliers``: its eigenvalues
    (complex, sorted by decreasing modulus); ``rho``: spectral radius ``max |lambda|``;
    ``exists``: Newton converged, the stride from ``z*`` survives and the scaled residual
    is ``<= tol``; ``residual``, ``iterations``: Newton's; ``e_h``, ``e_v``: the apex-height
    and speed errors of ``z*`` (SPEC §7 fractions); ``angle_saturated``: the touchdown angle
    at ``z*`` was clipped (the map is then not smooth in ``vx``, ``xbar``).
    Where ``exists`` is False every float output is 0 (masked), not NaN.
    """

    z: jnp.ndarray
    jacobian: jnp.ndarray
    multipliers: jnp.ndarray
    rho: jnp.ndarray
    exists: jnp.ndarray
    residual: jnp.ndarray
    iterations: jnp.ndarray
    e_h: jnp.ndarray
    e_v: jnp.ndarray
    angle_saturated: jnp.ndarray


def floquet(p: Params, z0=None, cfg: SimConfig = SimConfig(), tol: float | None = None,
            max_iter: int = 16, *, warmup: int = 20, measured: bool | None = None) -> Floquet:
    """Fixed point of the return map, its Jacobian and Floquet multipliers (one robot).

    Traceable and vmappable (see :func:`floquet_batch` for the jitted batch). Arguments as
    for :func:`fixed_point`; ``floquet(Params.paper())`` works on plain values too.
    """
    p = _cast(p)
    measured = layout(p, measured)
    fp = fixed_point(p, z0, cfg, tol, max_iter, warmup=warmup, measured=measured)
    ex = fp.converged
    jac = jnp.where(ex, fp.jacobian, 0.0)
    lam = jnp.linalg.eigvals(jac)
    lam = jnp.where(jnp.all(jnp.isfinite(lam)), lam, 0.0)
    lam = lam[jnp.argsort(-jnp.abs(lam))]
    rho = jnp.where(ex, jnp.abs(lam[0]), 0.0)
    z = jnp.where(ex, fp.z, 0.0)
    running = p.xd_des > 0
    v_scale = jnp.where(running, p.xd_des, jnp.sqrt(p.g * p.r0))
    e_h = jnp.where(ex, (z[0] - p.y_des) / p.y_des, 0.0)
    e_v = jnp.where(ex, (z[1] - jnp.where(running, p.xd_des, 0.0)) / v_scale, 0.0)
    ts = z[4] if measured else control.paper_stance_time(p)
    _, sat = control.touchdown_angle(p, z[1], z[2], ts)
    return Floquet(z=z, jacobian=jac, multipliers=lam, rho=rho, exists=ex,
                   residual=jnp.where(ex, fp.residual, 0.0), iterations=fp.iterations,
                   e_h=e_h, e_v=e_v, angle_saturated=sat & ex)


def _floquet_one(p: Params, cfg: SimConfig, tol: float, max_iter: int, warmup: int, measured: bool):
    return floquet(p, cfg=cfg, tol=tol, max_iter=max_iter, warmup=warmup, measured=measured)


def floquet_batch(params: Params, cfg: SimConfig = SimConfig(), tol: float | None = None,
                  max_iter: int = 16, *, warmup: int = 20, measured: bool | None = None,
                  chunk: int | None = None) -> Floquet:
    """:func:`floquet` for a batch of parameters (1-D leaves of one length; scalars are
    broadcast), jitted and vmapped: one fixed-count Newton per sample, no Python loop
    per sample. Validates ``params`` first. ``chunk``: evaluate in chunks of this size
    (the last one padded), bounding memory. Returns NumPy arrays."""
    return Floquet(*_over_batch(_floquet_one, params, cfg, tol, max_iter, warmup, measured, chunk))


def _over_batch(one, params: Params, cfg: SimConfig, tol, max_iter, warmup, measured, chunk):
    """``one(p, cfg, tol, max_iter, warmup, measured)`` over a validated batch of
    parameters, jitted and vmapped in chunks (:mod:`slipjax.edge`); NumPy outputs."""
    params = validate(params)
    cfg.check()
    measured = layout(params, measured)
    n = batch_size(params) or 1
    p = as_arrays(params, n)
    tol = default_tol() if tol is None else float(tol)
    fn = edge.compiled(one, (cfg, tol, int(max_iter), int(warmup), measured))
    return edge.map_chunks(fn, (p,), n, n if chunk is None else min(int(chunk), n))


# ----------------------------------------------------------------- gait sensitivity norm


class GaitSensitivity(NamedTuple):
    """The gait sensitivity norm of one robot (Hobbelen & Wisse, IEEE T-RO 2007) and the
    linearised return map it is built from (see :func:`gait_sensitivity`)."""

    norm: jnp.ndarray  # the H2 norm [1/m] (0 where it does not exist)
    exists: jnp.ndarray  # a stable period-1 fixed point was found (rho < 1)
    A: jnp.ndarray  # (n, n) dP/dz at the fixed point
    B: jnp.ndarray  # (n,) dP/d(dh) [state units per m]
    C: jnp.ndarray  # (2, n) d(e_h, e_v)/dz of the apex after a stride [1 / state units]
    D: jnp.ndarray  # (2,) d(e_h, e_v)/d(dh) of the disturbed stride's own apex [1/m]
    rho: jnp.ndarray  # spectral radius of A


def gait_sensitivity(p: Params, cfg: SimConfig = SimConfig(), tol: float | None = None,
                     max_iter: int = 16, *, warmup: int = 20,
                     measured: bool | None = None) -> GaitSensitivity:
    """The gait sensitivity norm at the period-1 fixed point of one robot (traceable,
    vmappable; :func:`gait_sensitivity_batch` for a batch).

    The disturbance ``d_k`` is the height [m] of the foothold of stride ``k + 1`` above
    that of stride ``k``; the gait indicators ``y_k = (e_h, e_v)`` are the apex-height and
    speed errors (SPEC §7, fractions) of the apex that stride ends. Linearised at the fixed
    point ``z*``, ``z_{k+1} = z* + A (z_k - z*) + B d_k`` and ``y_k = C (z_k - z*) + D d_k``
    with ``A = dP/dz``, ``B = dP/d(dh)`` (both by ``jax.jacfwd`` of :func:`return_map`),
    ``C = de/dz' A`` and ``D = de/dz' B`` (``de/dz'``: the errors' scales, ``1 / y_des``
    and ``1 / xd_des``). The norm is the H2 norm of that system,
    ``sqrt(sum_k ||C A^k B||^2 + ||D||^2)``, in closed form through the discrete Lyapunov
    equation ``W = A W A^T + B B^T``: ``sqrt(C W C^T + D D^T)`` (trace). It exists when
    the fixed point does and ``rho(A) < 1``.
    """
    p = _cast(p)
    measured = layout(p, measured)
    fq = floquet(p, None, cfg, tol, max_iter, warmup=warmup, measured=measured)
    z = fq.z

    def step(z, dh):
        return return_map(p, z, cfg, measured=measured, dh=dh)

    A = fq.jacobian
    B = jax.jacfwd(step, argnums=1)(z, jnp.zeros((), z.dtype))
    running = p.xd_des > 0
    v_scale = jnp.where(running, p.xd_des, jnp.sqrt(p.g * p.r0))
    n = z.shape[0]
    E = jnp.zeros((2, n), z.dtype).at[0, 0].set(1.0 / p.y_des).at[1, 1].set(1.0 / v_scale)
    C, D = E @ A, E @ B
    ok = fq.exists & (fq.rho < 1.0) & jnp.all(jnp.isfinite(B))
    A_ = jnp.where(ok, A, 0.0)
    B_ = jnp.where(ok, B, 0.0)
    eye = jnp.eye(n * n, dtype=z.dtype)
    w = jnp.linalg.solve(eye - jnp.kron(A_, A_), jnp.outer(B_, B_).reshape(-1)).reshape(n, n)
    sq = jnp.trace(C @ w @ C.T) + jnp.sum(D * D)
    norm = jnp.where(ok, jnp.sqrt(jnp.maximum(jnp.where(ok, sq, 0.0), 0.0)), 0.0)
    return GaitSensitivity(norm=norm, exists=ok, A=A_, B=B_, C=jnp.where(ok, C, 0.0),
                           D=jnp.where(ok, D, 0.0), rho=fq.rho)


def _gait_one(p: Params, cfg: SimConfig, tol: float, max_iter: int, warmup: int, measured: bool):
    return gait_sensitivity(p, cfg, tol, max_iter, warmup=warmup, measured=measured)


def gait_sensitivity_batch(params: Params, cfg: SimConfig = SimConfig(), tol: float | None = None,
                           max_iter: int = 16, *, warmup: int = 20, measured: bool | None = None,
                           chunk: int | None = None) -> GaitSensitivity:
    """:func:`gait_sensitivity` for a batch of parameters, jitted and vmapped (as
    :func:`floquet_batch`). Returns NumPy arrays."""
    return GaitSensitivity(*_over_batch(_gait_one, params, cfg, tol, max_iter, warmup, measured, chunk))
