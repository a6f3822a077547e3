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

:func:`return_map` builds an :class:`~slipjax.model.integrate.ApexState` from ``z`` on flat
ground (``x = t = t_lo = 0``: the flight-time limit then measures the descent only, which
changes nothing for a stride that succeeds), calls :func:`~slipjax.model.integrate.stride`
and reads ``z'`` back. A failed stride freezes the state (``P(z) = z`` there!), so every
function here carries the stride's status and never counts a failed stride as a fixed
point.

:func:`fixed_point` solves ``P(z) - z = 0`` by damped Newton with the Jacobian from
``jax.jacfwd`` (forward mode runs through the stance ``while`` loops and the located event
times, so it includes the saltation terms), with a fixed number of iterations and no
Python control flow on values: it is ``jit``-able and ``vmap``-able over parameters. The
start is the warm-up state: the apex, among ``warmup`` strides simulated from the paper's
initial apex (``x0, y0, vx0``; restarted with a smaller first-stride ``xbar`` where a
stride fails, see :func:`warmup_state` for the fixed controller), that moved least in one stride (the last one for a run that converges,
and a point near the fixed point for one that drifts away slowly). "No fixed point"
therefore means none found from that start: e.g. at ``mu = 0``, ``k = 3565`` N/m Newton
heads for the vertical-hopping fixed point ``vx = 0`` of an unregulated speed, and stops
at the bounce-back boundary. :func:`floquet` adds the Jacobian ``DP(z*)``, its eigenvalues (the Floquet
multipliers) and the spectral radius; :func:`floquet_batch` runs it jitted and vmapped
over a batch of parameters (for heatmaps). Where no fixed point is found (Newton did
not converge, or the stride from ``z*`` fails) ``exists`` is False and the other
outputs hold finite fill values (0), never NaN.

Conservative samples (the passive SLIP)
---------------------------------------
A sample is *conservative* (:func:`conservative`, a traced boolean per sample, so a batch
may mix them with others) when ``c == 0`` and nothing compensates energy
(:func:`slipjax.model.control.compensates` is false: the ``fixed`` controller, or HFC with
strategy ``none``). It conserves the apex energy ``H(z) = m g h + m vx^2 / 2``, so its
fixed points form a family, one per energy, and one multiplier of ``DP`` is exactly 1
(up to the integrator's rounding): ``DP - I`` is singular along the family and plain
Newton fails (the classic passive-SLIP check, Seyfarth et al. 2002, Geyer et al. 2006).
For such a sample the map is reduced to the energy level ``E = m g y0 + m vx0^2 / 2`` of
its initial apex (:func:`level_energy`, flat ground at 0): on it the apex speed is a
function of the height, ``vx = sqrt(2 (E - m g h) / m)`` (as vibly's normalised height
does; where ``|vx|`` is so small that the height is the better-conditioned dependent
coordinate, ``h = (E - m vx^2 / 2) / (m g)`` instead: in-place hopping). Newton then
solves the reduced fixed point: the equation of the dependent coordinate is replaced by
the energy constraint, every iterate is put back on the level, and the residual is
measured on the other components (height, ``xbar``, ``dE_plus``, ``ts_prev``: for the
fixed controller the memory components do not influence the next stride and are solved
trivially) plus the scaled distance from the level. The dependent coordinate's image
(``vx'``, or ``h'``) is not part of that residual: it differs from its start by the
integrator's energy drift (about 2e-8 of ``E`` per stride for Seyfarth's runner at
``tol = 1e-6``), which no Newton step can remove. The warm-up (:func:`warmup_state`)
treats the fixed controller's failed first strides by restarting higher on the level.

:func:`floquet` still reports the Jacobian and multipliers of the FULL map at the fixed
point; ``energy_index`` says which multiplier belongs to the energy direction and
``energy_multiplier`` is ``dH'/dH`` there (1 up to rounding), while ``rho`` is the
spectral radius of the reduced map: the transverse multipliers, stability within the
energy level (the eigenvalues of ``DP`` restricted to the level's tangent space, computed
as those of ``Q DP Q`` with ``Q`` the projection onto it along the dependent coordinate).
A stable passive gait has ``rho < 1`` while its energy multiplier is 1. A conservative
runner has no gait sensitivity norm (:func:`slipjax.analyses.sensitivity.gait_sensitivity`: ``exists`` False): a step
in the ground moves it onto another energy level for good. Other samples are computed
exactly as before (every branch is a ``jnp.where`` on the flag).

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

from ..model import control
from ..engine import edge
from ..model.integrate import ApexState, initial_apex, stride
from ..model.records import OK
from ..model.params import FIXED, INT_FIELDS, TS_MEASURED, Params, SimConfig, impulse_for, validate, validate_field
from ..engine.runner import as_arrays, as_host, batch_size, float_dtype, terrain_arrays
from ..model.stance import batched_like, select
from ..model.terrain import flat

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


def conservative(p: Params):
    """Whether a sample conserves its apex energy (traced boolean, vmappable): no damping
    (``c == 0``) and no energy compensation (:func:`slipjax.model.control.compensates` false:
    the ``fixed`` controller, or HFC with strategy ``none``)."""
    return (p.c == 0) & ~control.compensates(p)


def level_energy(p: Params):
    """``E = m g y0 + m vx0^2 / 2`` [J]: the apex energy of the initial apex on flat ground
    at 0, the level a conservative sample's map is reduced to."""
    return p.m * p.g * p.y0 + 0.5 * p.m * p.vx0 ** 2


def apex_energy(p: Params, z):
    """``H(z) = m g h + m vx^2 / 2`` [J] of the apex state ``z`` (above its foothold)."""
    return p.m * p.g * z[0] + 0.5 * p.m * z[1] ** 2


def _energy_grad(p: Params, z):
    """``dH/dz``: ``(m g, m vx, 0, ...)``."""
    zero = jnp.zeros_like(z)
    return zero.at[0].set(p.m * p.g + 0.0 * z[0]).at[1].set(p.m * z[1])


def _speed_dependent(p: Params, z, s):
    """Whether ``vx`` (rather than ``h``) is the dependent coordinate on the energy level
    at ``z``: the one with the larger scaled energy gradient, ``m |vx| s_vx >= m g s_h``
    (``vx`` while running; ``h`` when hopping in place, where ``dvx/dh`` is infinite)."""
    return jnp.abs(z[1]) * s[1] >= p.g * s[0]


def _dependent_mask(z, speed_dep):
    """One-hot mask of the dependent coordinate (index 1 for ``vx``, 0 for ``h``)."""
    return jnp.arange(z.shape[0]) == jnp.where(speed_dep, 1, 0)


def _sqrt0(v):
    """``sqrt(max(v, 0))`` with finite derivatives everywhere (0 where ``v <= 0``)."""
    pos = v > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, v, 1.0)), 0.0)


def on_level(p: Params, z, energy, speed_dep):
    """``z`` put on the energy level ``H = energy`` by changing its dependent coordinate:
    ``vx = sign(vx) sqrt(2 (E - m g h) / m)`` (``h`` clipped to ``E / (m g)``, where the
    speed is 0) if ``speed_dep``, else ``h = (E - m vx^2 / 2) / (m g)``. Finite always."""
    mg = p.m * p.g
    h = jnp.minimum(z[0], energy / mg)
    vx = jnp.where(z[1] < 0, -1.0, 1.0) * _sqrt0(2.0 * (energy - mg * h) / p.m)
    by_speed = z.at[0].set(h).at[1].set(vx)
    by_height = z.at[0].set((energy - 0.5 * p.m * z[1] ** 2) / mg)
    return jnp.where(speed_dep, by_speed, by_height)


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
    :func:`slipjax.analyses.sensitivity.gait_sensitivity`). Returns ``z'``, or ``(z', ok)`` with ``with_status``:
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

    The ``fixed`` controller's angle does not depend on ``xbar``: a restart from the
    initial apex repeats the strides before it, so once a stride has succeeded the
    candidates are those before the first failure (the least-moving one wins, as for
    HFC). If no stride has succeeded yet (the initial apex itself fails, e.g. its foot is
    below the ground at ``theta_td``: stubbed), a fixed-controller restart instead starts
    higher on the initial apex's energy level ``E`` (:func:`level_energy`), at
    ``h = hb + (1 - f) (E / (m g) - hb)`` with ``hb = max(y0, r0 cos(theta_td))`` and ``f``
    the next fraction of ``fallback`` (15 %, 30 %, 45 % of the way to the top of the level
    by default), ``vx`` from the energy. HFC samples are restarted as before.
    """
    measured = layout(p, measured)
    terrain = _flat()
    a0 = initial_apex(p, terrain)
    s = scales(p, measured)
    fracs = jnp.asarray((1.0,) + tuple(fallback) + (fallback[-1] if fallback else 1.0,),
                        a0.xbar.dtype)
    fixed = p.controller == FIXED
    energy = level_energy(p)
    top = energy / (p.m * p.g)
    base = jnp.minimum(jnp.maximum(p.y0, p.r0 * jnp.cos(p.theta_td)), top)

    def raised(f):
        """The fixed controller's restart: higher on the initial apex's energy level."""
        y = base + (1.0 - f) * (top - base)
        vx = jnp.where(p.vx0 < 0, -1.0, 1.0) * _sqrt0(2.0 * (energy - p.m * p.g * y) / p.m)
        return a0._replace(y=a0.href + y, vx=vx + 0.0 * a0.vx, xbar=vx + 0.0 * a0.xbar)

    def step(c, i):
        a, j, seen = c
        nxt, _ = stride(p, terrain, a, i, cfg)
        za, zb = state_of(a, measured), state_of(nxt, measured)
        ok = nxt.status == OK
        move = jnp.where(ok, jnp.linalg.norm((zb - za) / s), jnp.inf)
        j = jnp.where(ok, j, jnp.minimum(j + 1, fracs.shape[0] - 1))
        restart = a0._replace(xbar=fracs[j] * a0.xbar)
        restart = select(fixed & ~seen & ~ok, raised(fracs[j]), restart)
        return (select(ok, nxt, restart), j, seen | ok), (za, move)

    c0 = batched_like((a0, jnp.int32(0), jnp.asarray(False)), p.m)  # each body batched once
    _, (zs, moves) = lax.scan(step, c0, jnp.arange(1, n + 1, dtype=jnp.int32))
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
    ``start_ok``: the warm-up gave a start whose stride succeeds; ``conservative``: the
    sample conserves energy (:func:`conservative`) and was solved on the energy level of
    its initial apex: ``z`` lies on that level and ``residual`` is the reduced one (see
    the module docstring: ``vx'`` is left out, the distance from the level put in).
    """

    z: jnp.ndarray
    z_next: jnp.ndarray
    jacobian: jnp.ndarray
    residual: jnp.ndarray
    ok: jnp.ndarray
    converged: jnp.ndarray
    iterations: jnp.ndarray
    start_ok: jnp.ndarray
    conservative: jnp.ndarray


def _is_traced(v) -> bool:
    return isinstance(v, jax.core.Tracer)


def cast_robot(p: Params) -> Params:
    """Validate and cast a robot given as plain values (Python or NumPy scalars, concrete
    arrays), as :func:`slipjax.run` does: ``ValueError`` naming the first bad leaf, before
    anything is traced. Traced leaves (under ``jit`` / ``vmap``) pass as they are; the
    concrete leaves beside them are still checked and cast."""
    leaves = tuple(p)
    if all(_is_traced(v) for v in leaves):
        return p
    if not any(_is_traced(v) for v in leaves):
        return as_arrays(validate(p))
    dt = float_dtype()
    out = {}
    for name, v in zip(Params._fields, leaves):
        if not _is_traced(v):
            validate_field(name, v)
            # NumPy, not jnp: under an outer trace jnp.asarray would make it a tracer too
            v = np.asarray(v).astype(np.int32 if name in INT_FIELDS else dt)
        out[name] = v
    return Params(**out)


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

    A conservative sample (:func:`conservative`) is solved on the energy level of its
    initial apex (the module docstring): the start (the warm-up's, or a given ``z0``) and
    every trial are put on that level (:func:`on_level`), the Newton system has the
    linearised energy constraint in place of the dependent coordinate's equation, and the
    residual leaves that coordinate's ``P(z) - z`` out (it holds the integrator's energy
    drift) and counts the scaled distance from the level instead. To study another energy
    of the family, set ``y0`` / ``vx0``.
    """
    p = cast_robot(p)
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
    cons = conservative(p)
    energy = level_energy(p)
    speed_dep = _speed_dependent(p, z0, s)  # decided once, from the start
    dep = _dependent_mask(z0, speed_dep)
    z0 = jnp.where(cons, on_level(p, z0, energy, speed_dep), z0)

    def level_rows(z):
        """The energy constraint in scaled units: its row (1 at the dependent coordinate)
        and its residual, the distance from the level in units of that coordinate."""
        grad = _energy_grad(p, z) * s
        g_dep = jnp.sum(jnp.where(dep, grad, 0.0))
        g_dep = jnp.where(g_dep != 0, g_dep, 1.0)  # (only where no sample uses it)
        return grad / g_dep, (apex_energy(p, z) - energy) / g_dep

    def residual(z, z1):
        """Scaled residual vector (the reduced one for a conservative sample)."""
        r = (z1 - z) / s
        return jnp.where(cons, jnp.where(dep, level_rows(z)[1], r), r)

    def newton_dir(z, z1, jac):
        # in scaled units u = z / s: (S^-1 J S - I) du = -(z1 - z) / s; for a conservative
        # sample the dependent coordinate's row is the linearised energy constraint
        a = jac * s[None, :] / s[:, None] - eye
        row, _ = level_rows(z)
        a = jnp.where(cons, jnp.where(dep[:, None], row[None, :], a), a)
        r = residual(z, z1)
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
        zt = jnp.where(cons, on_level(p, zt, energy, speed_dep), zt)
        z1, jac, ok = _map_and_jacobian(p, zt, cfg, measured)
        r = jnp.linalg.norm(residual(zt, z1))
        accept = ok & (r < ra)
        za, z1a, ja = (jnp.where(accept, u, v) for u, v in ((zt, za), (z1, z1a), (jac, ja)))
        ra = jnp.where(accept, r, ra)
        oka = oka | accept
        d = jnp.where(accept, newton_dir(za, z1a, ja), d)
        lam = jnp.where(accept, 1.0, 0.5 * lam)
        its = its + (ra > tol).astype(jnp.int32)  # trials until the first converged one
        return (za, z1a, ja, ra, oka, d, lam, its), None

    zero_j = jnp.zeros((n, n), z0.dtype)
    c0 = batched_like((z0, z0, zero_j, big, jnp.asarray(False), jnp.zeros_like(z0), jnp.asarray(0.0, z0.dtype),
                       jnp.int32(0)), z0[0])
    (z, z1, jac, r, ok, _, _, its), _ = lax.scan(body, c0, None, length=max_iter + 1)
    r = jnp.where(ok, r, 0.0)  # no float max leaks out: ok says whether r means anything
    return FixedPoint(z=z, z_next=z1, jacobian=jac, residual=r, ok=ok,
                      converged=ok & (r <= tol), iterations=its,
                      start_ok=start_ok, conservative=cons)


class Floquet(NamedTuple):
    """Result of :func:`floquet` (one sample; leaves gain a batch axis under vmap).

    ``z``: fixed point ``z*``; ``jacobian``: ``DP(z*)``; ``multipliers``: its eigenvalues
    (complex, sorted by decreasing modulus); ``rho``: spectral radius ``max |lambda|``;
    ``exists``: Newton converged, the stride from ``z*`` survives and the scaled residual
    is ``<= tol``; ``residual``, ``iterations``: Newton's; ``e_h``, ``e_v``: the apex-height
    and speed errors of ``z*`` (fractions, docs/model.md#metrics); ``angle_saturated``: the touchdown angle
    at ``z*`` was clipped (the map is then not smooth in ``vx``, ``xbar``).
    Where ``exists`` is False every float output is 0 (masked), not NaN.

    Conservative samples (``conservative`` True: ``c == 0`` and no compensation, see the
    module docstring): ``z*`` is the fixed point on the energy level of the initial apex,
    ``residual`` the reduced one; ``jacobian`` and ``multipliers`` are still those of the
    FULL map, of which ``multipliers[energy_index]`` belongs to the energy direction (1 up
    to rounding) and ``energy_multiplier`` is ``dH'/dH`` at ``z*`` (the factor by which a
    stride scales an energy perturbation: 1 up to the integrator's rounding); ``rho`` is
    the spectral radius of the REDUCED map, i.e. of the other (transverse) multipliers:
    stability within the energy level. Elsewhere ``energy_index`` is -1 and
    ``energy_multiplier`` 0.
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
    conservative: jnp.ndarray
    energy_multiplier: jnp.ndarray
    energy_index: jnp.ndarray


def floquet(p: Params, z0=None, cfg: SimConfig = SimConfig(), tol: float | None = None,
            max_iter: int = 16, *, warmup: int = 20, measured: bool | None = None) -> Floquet:
    """Fixed point of the return map, its Jacobian and Floquet multipliers (one robot).

    Traceable and vmappable (see :func:`floquet_batch` for the jitted batch). Arguments as
    for :func:`fixed_point`; ``floquet(Params.paper())`` works on plain values too.
    """
    p = cast_robot(p)
    measured = layout(p, measured)
    fp = fixed_point(p, z0, cfg, tol, max_iter, warmup=warmup, measured=measured)
    ex = fp.converged
    jac = jnp.where(ex, fp.jacobian, 0.0)
    lam = jnp.linalg.eigvals(jac)
    lam = jnp.where(jnp.all(jnp.isfinite(lam)), lam, 0.0)
    lam = lam[jnp.argsort(-jnp.abs(lam))]
    z = jnp.where(ex, fp.z, 0.0)
    # conservative: the multipliers within the energy level (those of Q DP Q, Q the
    # projection onto the level's tangent space along the dependent coordinate, whose own
    # eigenvalue is 0 there) and the energy's, dH'/dH = (dH/dz DP)_dep / (dH/dz)_dep
    cons = fp.conservative
    s = scales(p, measured)
    dep = _dependent_mask(z, _speed_dependent(p, z, s))
    grad = _energy_grad(p, z)
    g_dep = jnp.sum(jnp.where(dep, grad, 0.0))
    g_dep = jnp.where(g_dep != 0, g_dep, 1.0)
    q = jnp.eye(z.shape[0], dtype=z.dtype) - jnp.outer(dep.astype(z.dtype), grad) / g_dep
    lam_t = jnp.linalg.eigvals(q @ jac @ q)
    rho_t = jnp.max(jnp.where(jnp.isfinite(lam_t), jnp.abs(lam_t), 0.0))
    lam_e = jnp.sum(jnp.where(dep, grad @ jac, 0.0)) / g_dep
    in_level = cons & ex
    rho = jnp.where(ex, jnp.where(cons, rho_t, jnp.abs(lam[0])), 0.0)
    energy_index = jnp.where(in_level, jnp.argmin(jnp.abs(lam - lam_e)), -1).astype(jnp.int32)
    running = p.xd_des > 0
    v_scale = jnp.where(running, p.xd_des, jnp.sqrt(p.g * p.r0))
    e_h = jnp.where(ex, (z[0] - p.y_des) / p.y_des, 0.0)
    e_v = jnp.where(ex, (z[1] - jnp.where(running, p.xd_des, 0.0)) / v_scale, 0.0)
    ts = z[4] if measured else control.paper_stance_time(p)
    _, sat = control.touchdown_angle(p, z[1], z[2], ts)
    return Floquet(z=z, jacobian=jac, multipliers=lam, rho=rho, exists=ex,
                   residual=jnp.where(ex, fp.residual, 0.0), iterations=fp.iterations,
                   e_h=e_h, e_v=e_v, angle_saturated=sat & ex, conservative=cons,
                   energy_multiplier=jnp.where(in_level, lam_e, 0.0), energy_index=energy_index)


def _floquet_one(p: Params, cfg: SimConfig, tol: float, max_iter: int, warmup: int, measured: bool):
    return floquet(p, cfg=cfg, tol=tol, max_iter=max_iter, warmup=warmup, measured=measured)


def floquet_batch(params: Params, cfg: SimConfig = SimConfig(), tol: float | None = None,
                  max_iter: int = 16, *, warmup: int = 20, measured: bool | None = None,
                  chunk: int | None = None) -> Floquet:
    """:func:`floquet` for a batch of parameters (1-D leaves of one length; scalars are
    broadcast), jitted and vmapped: one fixed-count Newton per sample, no Python loop
    per sample. Validates ``params`` first. ``chunk``: evaluate in chunks of this size
    (the last one padded), bounding memory. Returns NumPy arrays."""
    return Floquet(*over_batch(_floquet_one, params, cfg, tol, max_iter, warmup, measured, chunk))


def over_batch(one, params: Params, cfg: SimConfig, tol, max_iter, warmup, measured, chunk):
    """``one(p, cfg, tol, max_iter, warmup, measured)`` (a module-level function of one
    robot, such as :func:`floquet` with those arguments) over a validated batch of
    parameters, jitted and vmapped in calls of :func:`slipjax.engine.edge.lanes_for` samples
    (at most ``chunk``) on the local devices in turn (:func:`slipjax.engine.edge.spread`;
    compiled for a short run if that is at most :data:`slipjax.engine.edge.QUICK_CALLS` calls
    per device, with the options of a forward-mode Jacobian, which ``one`` is); NumPy outputs."""
    params = validate(params)
    cfg = impulse_for(params, cfg.check())
    measured = layout(params, measured)
    n = batch_size(params) or 1
    p = as_host(params, n)
    tol = default_tol() if tol is None else float(tol)
    # the one dispatch: calls of one device's lanes on the local devices in turn, one call
    # shape for batches of similar size (so notebooks and tests share the compilation)
    n_dev = len(jax.local_devices())
    size = edge.lanes_for(max(2, n), n_dev, cfg.n_strides)
    size = size if chunk is None else max(1, min(int(chunk), size))
    # a batch of a few calls per device compiles for a short run (edge.QUICK_CALLS; a
    # forward-mode Jacobian: edge.FORWARD_MODE_OPTIONS too)
    quick = -(-n // (size * n_dev)) <= edge.QUICK_CALLS
    fn = edge.spread(one, (cfg, tol, int(max_iter), int(warmup), measured), n_dev, quick=quick,
                     forward=True)
    return edge.map_chunks(fn, (p,), n, size)


_SENSITIVITY = ("GaitSensitivity", "gait_sensitivity", "gait_sensitivity_batch")


def __getattr__(name):
    """The gait sensitivity norm lives in :mod:`slipjax.analyses.sensitivity` (built on this
    module's Floquet analysis); its names stay importable from here."""
    if name in _SENSITIVITY:
        from . import sensitivity

        return getattr(sensitivity, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
