"""Peer implementation: the HFC closed loop written the way a JAX user would with diffrax.

This is the benchmark's "peer", not part of slipjax: the same closed loop as slipjax's
flat-ground ``vsc``/``hfc``/``ts_mode="paper"`` run (docs/model.md: equations, events, control), written with diffrax
instead of slipjax's fixed-step RK4 with in-step event location.

Per stride (apex n-1 -> apex n), inside a ``lax.scan`` over strides:

1. decide ``theta_TD`` (Eqs. 5-8; ``xbar`` of the previous stance, ``vx0`` for stride 1;
   ``|arg| >= 1`` -> ``arg = 0.99 sign(arg)``) and ``dE_plus`` (Eq. 11, ``dE_plus_1 = 0``);
2. ``diffeqsolve`` of the ballistic descent, event TOUCHDOWN ``y - r0 cos(theta)``
   crossing + -> - (flat ground, ``h = 0``);
3. ``diffeqsolve`` of compression (Cartesian stance ODE, foot fixed,
   ``F = k (r0 - r) - c rdot``), event BOTTOM ``rdot`` crossing - -> +;
4. at BOTTOM: ``dk = 2 dE_plus / (r0 - r_B)^2`` (0 if ``r0 - r_B <= 1e-9``), ``k + dk >= 0.1 k``;
5. ``diffeqsolve`` of decompression with ``F = (k + dk)(r0 - r) - c rdot``, event LIFTOFF:
   a tuple of two cond_fns, ``F / (k + dk)`` crossing + -> - (scaled to metres so that
   Newton's ``atol`` has the same meaning as for the other guards) or ``r0 - r``
   crossing + -> -, whichever is first;
6. energies (Eq. 10, relative to the foothold, nominal ``k``), ``dE_minus``, next ``dE_plus``;
7. ``diffeqsolve`` of the ascent, event APEX ``vy`` crossing + -> -.

Every solve: ``diffrax.Tsit5()``, ``diffrax.PIDController(rtol, atol)`` (diffrax's
defaults for the P/I/D coefficients), ``diffrax.Event(..., root_finder=optimistix.Newton(rtol,
atol))``, ``SaveAt(t1=True)``, bounded ``max_steps``, ``throw=False``; each phase starts
at its own t = 0 and may last at most ``T_MAX`` = 2 s (the default of docs/model.md#failure).

Status (per configuration; the state freezes at the last apex and later apexes are NaN):
0 ok, 1 no_touchdown (descent solve ended without its event: t1 reached, max_steps, ...),
2 no_bottom, 3 no_liftoff, 4 no_apex (vy <= 0 at liftoff), 5 ascent solve failed,
6 stubbed (touchdown guard <= 0 at apex), 7 non_finite.  The fall / collapse /
bounce-back checks of slipjax are not modelled here (not needed on the benchmark's
configurations).  Once a sample has failed, its later solves are given a tiny time span
so that a dead lane does not keep the vmapped while-loops running.

API
---
``peer_simulate(mu, k, n_strides=30, rtol=1e-8, atol=1e-8)`` -> dict(apex_y (n+1,),
apex_vx (n+1,), status, fail_stride) for one configuration (traceable in mu, k).
``peer_batch_fn(rtol, atol, n_strides)`` -> the jitted ``vmap`` over (mu, k) arrays.
``peer_batch`` is that function at the default tolerance.
``run_peer(mu_array, k_array, rtol, atol, n_strides=30)`` -> (apex_y (B, n+1) np array,
status (B,), compile_s, run_s): compile = first call, run = best of 3 further calls.

Usage: python benchmarks/peer_diffrax.py [--batch 4096] [--strides 30] [--tols 1e-6,...]
"""

from __future__ import annotations

import argparse
import functools
import pathlib
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

# Paper preset (docs/model.md#paper-preset); mu and k are the per-configuration parameters.
M, C, R0, G = 23.6, 10.0, 0.74, 9.81
Y_DES, XD_DES = 0.84, 2.8
X0, Y0, VX0 = 0.0, 0.84, 2.8
E_DES = 0.5 * M * XD_DES**2 + M * G * Y_DES
T_MAX = 2.0          # maximum duration of each phase solve [s]
T_DEAD = 1e-9        # time span given to the solves of an already failed sample [s]
MAX_STEPS = 4096     # per diffeqsolve

OK, NO_TOUCHDOWN, NO_BOTTOM, NO_LIFTOFF, NO_APEX, ASCENT_FAIL, STUBBED, NON_FINITE = range(8)


# ---------------------------------------------------------------- vector fields
def _flight_vf(t, y, args):
    return jnp.stack([y[2], y[3], jnp.zeros_like(y[2]), -G * jnp.ones_like(y[3])])


def _leg(y, px, py):
    dx, dy = y[0] - px, y[1] - py
    r = jnp.sqrt(dx * dx + dy * dy)
    rd = (dx * y[2] + dy * y[3]) / r
    return dx, dy, r, rd


def _stance_vf(t, y, args):
    kk, px, py = args
    dx, dy, r, rd = _leg(y, px, py)
    F = kk * (R0 - r) - C * rd
    return jnp.stack([y[2], y[3], F * dx / (M * r), F * dy / (M * r) - G])


# ---------------------------------------------------------------- guards (cond_fns)
def _touchdown_cond(t, y, args, **kw):
    cos_th = args
    return y[1] - R0 * cos_th


def _bottom_cond(t, y, args, **kw):
    _, px, py = args
    return _leg(y, px, py)[3]


def _force_cond(t, y, args, **kw):
    kk, px, py = args
    _, _, r, rd = _leg(y, px, py)
    return (kk * (R0 - r) - C * rd) / kk


def _length_cond(t, y, args, **kw):
    _, px, py = args
    return R0 - _leg(y, px, py)[2]


def _apex_cond(t, y, args, **kw):
    return y[3]


# ---------------------------------------------------------------- one phase
def _solve(vf, cond, direction, y0, args, t1, rtol, atol):
    """One diffeqsolve from t = 0 to the event (or t1); returns (t_end, y_end, event_ok)."""
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vf),
        diffrax.Tsit5(),
        t0=0.0,
        t1=t1,
        dt0=None,
        y0=y0,
        args=args,
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        event=diffrax.Event(cond, root_finder=optx.Newton(rtol=rtol, atol=atol),
                            direction=direction),
        max_steps=MAX_STEPS,
        throw=False,
    )
    ok = sol.result == diffrax.RESULTS.event_occurred
    return sol.ts[-1], sol.ys[-1], ok


def _energy(y, r, py, k):
    """Eq. 10 relative to the foothold, nominal k."""
    return 0.5 * M * (y[2] ** 2 + y[3] ** 2) + M * G * (y[1] - py) + 0.5 * k * (r - R0) ** 2


# ---------------------------------------------------------------- closed loop
def peer_simulate(mu, k, n_strides: int = 30, rtol: float = 1e-8, atol: float = 1e-8):
    """HFC/VSC closed loop on flat ground for one (mu, k); see the module docstring."""
    mu = jnp.asarray(mu, jnp.float64)
    k = jnp.asarray(k, jnp.float64)
    Ts = jnp.pi * jnp.sqrt(M / k)           # paper mode
    solve = functools.partial(_solve, rtol=rtol, atol=atol)

    def stride(carry, n):
        s_apex, xbar, dE_plus, status, fail_stride = carry
        alive = status == OK

        # ---- decisions at the apex that starts the stride
        arg = (xbar * Ts / 2.0 + mu * (s_apex[2] - XD_DES)) / R0
        arg = jnp.where(jnp.abs(arg) >= 1.0, 0.99 * jnp.sign(arg), arg)
        theta = jnp.arcsin(arg)
        st, ct = jnp.sin(theta), jnp.cos(theta)
        stubbed = s_apex[1] - R0 * ct <= 0.0
        st_code = jnp.where(alive & stubbed, STUBBED, OK)
        live = alive & ~stubbed

        # ---- descent -> TOUCHDOWN
        t1 = jnp.where(live, T_MAX, T_DEAD)
        _, s_td, ok = solve(_flight_vf, _touchdown_cond, False, s_apex, ct, t1)
        st_code = jnp.where(live & ~ok, NO_TOUCHDOWN, st_code)
        live = live & ok
        px, py = s_td[0] + R0 * st, 0.0
        r_td = _leg(s_td, px, py)[2]
        E_td = _energy(s_td, r_td, py, k)

        # ---- compression -> BOTTOM
        t1 = jnp.where(live, T_MAX, T_DEAD)
        t_c, s_b, ok = solve(_stance_vf, _bottom_cond, True, s_td, (k, px, py), t1)
        st_code = jnp.where(live & ~ok, NO_BOTTOM, st_code)
        live = live & ok

        # ---- VSC plan at BOTTOM
        defl = R0 - _leg(s_b, px, py)[2]
        dk = jnp.where(defl > 1e-9, 2.0 * dE_plus / jnp.where(defl > 1e-9, defl, 1.0) ** 2, 0.0)
        dk = jnp.maximum(dk, -0.9 * k)

        # ---- decompression -> LIFTOFF
        t1 = jnp.where(live, T_MAX - t_c, T_DEAD)
        t_d, s_lo, ok = solve(_stance_vf, (_force_cond, _length_cond), (False, False),
                              s_b, (k + dk, px, py), t1)
        st_code = jnp.where(live & ~ok, NO_LIFTOFF, st_code)
        live = live & ok
        r_lo = _leg(s_lo, px, py)[2]
        E_lo = _energy(s_lo, r_lo, py, k)
        dE_minus = E_td + dE_plus - E_lo
        dE_next = E_DES + dE_minus - E_lo
        xbar_next = (s_lo[0] - s_td[0]) / (t_c + t_d)
        no_apex = s_lo[3] <= 0.0
        st_code = jnp.where(live & no_apex, NO_APEX, st_code)
        live = live & ~no_apex

        # ---- ascent -> APEX
        t1 = jnp.where(live, T_MAX, T_DEAD)
        _, s_new, ok = solve(_flight_vf, _apex_cond, False, s_lo, None, t1)
        st_code = jnp.where(live & ~ok, ASCENT_FAIL, st_code)
        live = live & ok
        finite = jnp.all(jnp.isfinite(s_new)) & jnp.isfinite(dE_next) & jnp.isfinite(xbar_next)
        st_code = jnp.where(live & ~finite, NON_FINITE, st_code)
        live = live & finite

        # ---- freeze on failure
        new_status = jnp.where(alive, st_code, status)
        new_fail = jnp.where(alive & ~live, n, fail_stride)
        carry = (jnp.where(live, s_new, s_apex), jnp.where(live, xbar_next, xbar),
                 jnp.where(live, dE_next, dE_plus), new_status, new_fail)
        out = (jnp.where(live, s_new[1] - py, jnp.nan), jnp.where(live, s_new[2], jnp.nan))
        return carry, out

    s0 = jnp.array([X0, Y0, VX0, 0.0])
    init = (s0, jnp.asarray(VX0), jnp.asarray(0.0), jnp.asarray(OK), jnp.asarray(0))
    (_, _, _, status, fail_stride), (ay, avx) = jax.lax.scan(
        stride, init, jnp.arange(1, n_strides + 1))
    return dict(apex_y=jnp.concatenate([s0[1:2], ay]),
                apex_vx=jnp.concatenate([s0[2:3], avx]),
                status=status, fail_stride=fail_stride)


@functools.lru_cache(maxsize=None)
def peer_batch_fn(rtol: float = 1e-8, atol: float = 1e-8, n_strides: int = 30):
    """jit(vmap(peer_simulate)) over (mu, k) arrays at the given tolerances."""
    def peer_simulate_mu_k(mu, k):
        return peer_simulate(mu, k, n_strides, rtol, atol)
    return jax.jit(jax.vmap(peer_simulate_mu_k))


peer_batch = peer_batch_fn()


def run_peer(mu_array, k_array, rtol, atol, n_strides: int = 30, repeat: int = 3):
    """Run the peer batch; returns (apex_y (B, n+1), status (B,), compile_s, run_s).

    compile_s: wall time of the first call (trace + compile + one run);
    run_s: best of ``repeat`` further calls.
    """
    fn = peer_batch_fn(float(rtol), float(atol), int(n_strides))
    mu = jnp.asarray(mu_array, jnp.float64)
    k = jnp.asarray(k_array, jnp.float64)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(mu, k))
    compile_s = time.perf_counter() - t0
    run_s = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(mu, k))
        run_s = min(run_s, time.perf_counter() - t0)
    return np.asarray(out["apex_y"]), np.asarray(out["status"]), compile_s, run_s


# ---------------------------------------------------------------- benchmark
def _oracle_reference(mus, ks, n_strides):
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
    import oracle

    ys, sts = [], []
    for mu, k in zip(mus, ks):
        p = dict(oracle.PAPER, mu=float(mu), k=float(k))
        o = oracle.simulate(p, (np.array([0.0]), np.zeros(2), np.zeros(2)), n_strides)
        ys.append(o["apex_y"])
        sts.append(o["status"])
    return np.array(ys), sts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--strides", type=int, default=30)
    ap.add_argument("--tols", default="1e-6,1e-7,1e-8,1e-9,1e-10",
                    help="comma-separated rtol = atol values for the accuracy table")
    a = ap.parse_args(argv)
    n = a.strides
    tols = [float(s) for s in a.tols.split(",")]

    # (1) accuracy against the oracle on an 8 x 8 grid
    mg, kg = np.meshgrid(np.linspace(0.05, 0.2, 8), np.linspace(4000.0, 8000.0, 8),
                         indexing="ij")
    mus, ks = mg.ravel(), kg.ravel()
    t0 = time.perf_counter()
    ref, ref_status = _oracle_reference(mus, ks, n)
    print(f"oracle (DOP853, rtol=atol=1e-12): {len(mus)} configs in "
          f"{time.perf_counter() - t0:.1f} s, all ok: {all(s == 'ok' for s in ref_status)}")
    print(f"{'rtol=atol':>10} {'max |dy_apex| [m]':>18} {'failed':>7} {'compile [s]':>12} "
          f"{'run [s]':>8}")
    chosen = None
    for tol in tols:
        ay, st, cs, rs = run_peer(mus, ks, tol, tol, n, repeat=1)
        err = float(np.nanmax(np.abs(ay - ref))) if np.all(st == 0) else float("nan")
        print(f"{tol:>10.0e} {err:>18.3e} {int(np.sum(st != 0)):>7d} {cs:>12.1f} {rs:>8.3f}")
        if chosen is None and err < 1e-6:
            chosen = tol
    if chosen is None:
        chosen = min(tols)
        print(f"no tolerance reached 1e-6 m; timing at the tightest, {chosen:.0e}")

    # (2) throughput at the loosest tolerance meeting 1e-6 m
    rng = np.random.default_rng(0)
    mu_b = rng.uniform(0.05, 0.2, a.batch)
    k_b = rng.uniform(4000.0, 8000.0, a.batch)
    ay, st, cs, rs = run_peer(mu_b, k_b, chosen, chosen, n, repeat=3)
    print(f"batch {a.batch}, {n} strides, rtol=atol={chosen:.0e}: compile (first call) "
          f"{cs:.1f} s, run (best of 3) {rs:.3f} s = {a.batch / rs:.0f} trajectories/s, "
          f"failed {int(np.sum(st != 0))}")


if __name__ == "__main__":
    main()
