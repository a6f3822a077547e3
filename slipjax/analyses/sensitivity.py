"""The gait sensitivity norm (Hobbelen & Wisse, IEEE T-RO 2007) of the controlled gait: the
H2 norm of the apex errors' response to a step in the ground, from the linearised
return map at the period-1 fixed point of :mod:`slipjax.analyses.stability` (its Floquet
analysis). :func:`gait_sensitivity` for one robot (traceable, vmappable),
:func:`gait_sensitivity_batch` for a batch; both stay importable from
:mod:`slipjax.analyses.stability`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..model.params import Params, SimConfig
from .stability import cast_robot, floquet, layout, over_batch, return_map


class GaitSensitivity(NamedTuple):
    """The gait sensitivity norm of one robot (Hobbelen & Wisse, IEEE T-RO 2007) and the
    linearised return map it is built from (see :func:`gait_sensitivity`)."""

    norm: jnp.ndarray  # the H2 norm [1/m] (0 where it does not exist)
    exists: jnp.ndarray  # a stable period-1 fixed point was found (rho < 1), not conservative
    A: jnp.ndarray  # (n, n) dP/dz at the fixed point
    B: jnp.ndarray  # (n,) dP/d(dh) [state units per m]
    C: jnp.ndarray  # (2, n) d(e_h, e_v)/dz of the apex after a stride [1 / state units]
    D: jnp.ndarray  # (2,) d(e_h, e_v)/d(dh) of the disturbed stride's own apex [1/m]
    rho: jnp.ndarray  # spectral radius of A (of the reduced map for a conservative runner)
    z: jnp.ndarray  # the fixed point (Floquet.z; 0 where none was found)
    has_fixed_point: jnp.ndarray  # Floquet.exists: a fixed point was found (stable or not)
    energy_multiplier: jnp.ndarray  # Floquet.energy_multiplier (conservative runners; else 0)


def gait_sensitivity(p: Params, cfg: SimConfig = SimConfig(), tol: float | None = None,
                     max_iter: int = 16, *, warmup: int = 20,
                     measured: bool | None = None) -> GaitSensitivity:
    """The gait sensitivity norm at the period-1 fixed point of one robot (traceable,
    vmappable; :func:`gait_sensitivity_batch` for a batch).

    The disturbance ``d_k`` is the height [m] of the foothold of stride ``k + 1`` above
    that of stride ``k``; the gait indicators ``y_k = (e_h, e_v)`` are the apex-height and
    speed errors (docs/model.md#metrics, fractions) of the apex that stride ends. Linearised at the fixed
    point ``z*``, ``z_{k+1} = z* + A (z_k - z*) + B d_k`` and ``y_k = C (z_k - z*) + D d_k``
    with ``A = dP/dz``, ``B = dP/d(dh)`` (forward mode through :func:`slipjax.analyses.stability.return_map`),
    ``C = de/dz' A`` and ``D = de/dz' B`` (``de/dz'``: the errors' scales, ``1 / y_des``
    and ``1 / xd_des``). The norm is the H2 norm of that system,
    ``sqrt(sum_k ||C A^k B||^2 + ||D||^2)``, in closed form through the discrete Lyapunov
    equation ``W = A W A^T + B B^T``: ``sqrt(C W C^T + D D^T)`` (trace). It exists when
    the fixed point does and ``rho(A) < 1``.

    A conservative sample (:func:`slipjax.analyses.stability.conservative`) has no gait sensitivity norm: ``exists``
    is False (``norm`` 0), whatever its ``rho``. A foothold ``dh`` higher changes the apex
    energy above the new ground by ``-m g dh`` for good (the energy multiplier is 1), so
    the runner settles on the fixed point of another energy level and the indicators'
    response never decays: the sum diverges. ``rho`` is then the reduced map's
    (:class:`slipjax.analyses.stability.Floquet`).
    """
    p = cast_robot(p)
    measured = layout(p, measured)
    fq = floquet(p, None, cfg, tol, max_iter, warmup=warmup, measured=measured)
    z = fq.z

    def step(z, dh):
        return return_map(p, z, cfg, measured=measured, dh=dh)

    A = fq.jacobian
    # dP/d(dh) by one jvp (jacfwd in the scalar dh would vmap the stride over a basis of one)
    B = jax.jvp(lambda dh: step(z, dh), (jnp.zeros((), z.dtype),), (jnp.ones((), z.dtype),))[1]
    running = p.xd_des > 0
    v_scale = jnp.where(running, p.xd_des, jnp.sqrt(p.g * p.r0))
    n = z.shape[0]
    E = jnp.zeros((2, n), z.dtype).at[0, 0].set(1.0 / p.y_des).at[1, 1].set(1.0 / v_scale)
    C, D = E @ A, E @ B
    ok = fq.exists & ~fq.conservative & (fq.rho < 1.0) & jnp.all(jnp.isfinite(B))
    A_ = jnp.where(ok, A, 0.0)
    B_ = jnp.where(ok, B, 0.0)
    eye = jnp.eye(n * n, dtype=z.dtype)
    w = jnp.linalg.solve(eye - jnp.kron(A_, A_), jnp.outer(B_, B_).reshape(-1)).reshape(n, n)
    sq = jnp.trace(C @ w @ C.T) + jnp.sum(D * D)
    norm = jnp.where(ok, jnp.sqrt(jnp.maximum(jnp.where(ok, sq, 0.0), 0.0)), 0.0)
    return GaitSensitivity(norm=norm, exists=ok, A=A_, B=B_, C=jnp.where(ok, C, 0.0),
                           D=jnp.where(ok, D, 0.0), rho=fq.rho, z=fq.z, has_fixed_point=fq.exists,
                           energy_multiplier=fq.energy_multiplier)


def _gait_one(p: Params, cfg: SimConfig, tol: float, max_iter: int, warmup: int, measured: bool):
    return gait_sensitivity(p, cfg, tol, max_iter, warmup=warmup, measured=measured)


def gait_sensitivity_batch(params: Params, cfg: SimConfig = SimConfig(), tol: float | None = None,
                           max_iter: int = 16, *, warmup: int = 20, measured: bool | None = None,
                           chunk: int | None = None) -> GaitSensitivity:
    """:func:`gait_sensitivity` for a batch of parameters, jitted and vmapped (as
    :func:`slipjax.analyses.stability.floquet_batch`). Returns NumPy arrays."""
    return GaitSensitivity(*over_batch(_gait_one, params, cfg, tol, max_iter, warmup, measured, chunk))
