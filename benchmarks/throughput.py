"""Throughput of the closed-loop simulator against a bare vmapped RK4, and error against dt.

Part 1: a vmapped batch of closed-loop runs (mixed mu and k, flat ground, 30 strides,
float64) against a bare vmapped RK4 integration of the same stance vector field with no
events and no control, for the same number of steps per element, in the same process.
Prints element-steps per second of each, their ratio, and compile times.

The closed loop is timed two ways against the same bare kernel: as every batch now runs
(the one dispatch, :func:`slipjax.engine.edge.ordered_runs`: calls of :func:`slipjax.engine.edge.lanes_for`
lanes in the order of their expected work, here on one device like the bare kernel), and
as one ``jit(vmap)`` call over the whole batch (the figure of earlier rounds). The process
is set up as the command line sets it up (:func:`slipjax.setup`: the sweep's XLA:CPU
options; one device, no compile cache), for both kernels.

Part 1 uses each sample's own step for the default tolerance (``slipjax.model.accuracy``).
It also times what the error estimate costs: the pair that ``slipjax.run`` asks for (each
run at its step ``h`` and its companion at ``2 h``) against the pass at ``h`` alone,
through the same dispatch, and a pass alone at ``2 h``, ``4 h`` and ``8 h`` (what a
companion at a coarser step would cost: the work of a stride that does not scale with the
step sets a floor under it); then ``slipjax.run`` itself (the pair, any refinement and
the records on the host). Part 2: for forced steps dt from 5e-4 to 1e-2, the largest apex-height difference from the scipy
oracle (tests/oracle.py, DOP853, rtol = atol = 1e-12) over 30 strides of the flat, sunken
and stairs-down scenarios, and trajectories per second of a 256-sample batch.

The process pins itself to one core first (``--all-cores``: not), so that both kernels run
on one core as one device does in a sweep: unpinned, XLA spreads the bare kernel's
4096-lane fusions over its intra-op threads (0.5 s of CPU in 0.28 s of wall time,
measured 2026-12-24), while the closed loop's 128-lane calls each run on one thread.

Usage: python benchmarks/throughput.py [--batch 4096] [--strides 30] [--rounds 9] [--skip-dt-table] [--all-cores]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

PINNED = None
if "--all-cores" not in sys.argv and hasattr(os, "sched_setaffinity"):  # before JAX starts its threads
    PINNED = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {PINNED})

import slipjax  # noqa: E402

slipjax.setup(cache=False, cores=False)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _timing import timed  # noqa: E402  (this folder is on sys.path)
from slipjax.engine import edge  # noqa: E402
from slipjax import run, scenarios  # noqa: E402
from slipjax.model.control import paper_stance_time  # noqa: E402
from slipjax.model.accuracy import stance_step  # noqa: E402
from slipjax.model.dynamics import Comp, Leg, rk4_step, stance_rates  # noqa: E402
from slipjax.model.params import Params, SimConfig  # noqa: E402
from slipjax.engine.runner import as_arrays, program, terrain_arrays  # noqa: E402
from slipjax.model.integrate import simulate  # noqa: E402
from slipjax.model.terrain import flat  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))


def _simulate(p, t, h, config):
    return simulate(p, t, config, h)


def compiled(config: SimConfig, batched: bool, batched_terrain: bool):
    """The simulator as one ``jit(vmap)`` call over a whole batch (``fn(params, terrain,
    h)``, each leaf batched; the terrain shared unless ``batched_terrain``), or ``jit`` of
    one robot: the one-call figure of earlier rounds, beside the dispatched path."""
    axes = (0, 0 if batched_terrain else None, 0) if batched else None
    return edge.compiled(_simulate, (config,), axes)


def bare_rk4(n_steps: int, dt: float):
    """vmapped RK4 of the stance vector field, no events, no control, ``n_steps`` steps."""

    def one(k, x0):
        leg = Leg(23.6, k, 10.0, 0.74, 9.81, 0.2, 0.0)
        comp = Comp(0.0 * k, 0.0 * k)
        s = jnp.stack([x0, 0.7 + 0 * x0, 2.8 + 0 * x0, -1.0 + 0 * x0, 0 * x0, 0 * x0])

        def body(carry, _):
            s, f = carry
            return rk4_step(s, f, dt, leg, comp), None

        (s, _), _ = jax.lax.scan(body, (s, stance_rates(s, leg, comp)), None, length=n_steps)
        return s

    return jax.jit(jax.vmap(one))


def throughput(batch: int, strides: int, rounds: int = 9):
    rng = np.random.default_rng(0)
    mu = rng.uniform(0.05, 0.2, batch)
    k = rng.uniform(4000.0, 8000.0, batch)
    cfg = SimConfig(n_strides=strides)
    p = as_arrays(Params.paper(mu=mu, k=k), batch)
    t = terrain_arrays(flat(), batch)
    h = jnp.asarray(stance_step(p, cfg))  # each sample's own step for tol = 1e-6
    fn = compiled(cfg, True, False)
    t0 = time.perf_counter()
    fn = fn.lower(p, t, h).compile()
    c_closed = time.perf_counter() - t0
    rec, _ = timed(fn, p, t, h)
    steps = np.asarray(rec.stance_steps).sum(axis=1)  # per element
    ok = np.mean(np.asarray(rec.status) == 0)
    n_steps = int(round(steps.mean()))
    bare = bare_rk4(n_steps, float(np.mean(h)))
    kk = jnp.asarray(k)
    x0 = jnp.zeros(batch)
    t0 = time.perf_counter()
    bare = bare.lower(kk, x0).compile()
    c_bare = time.perf_counter() - t0
    timed(bare, kk, x0)
    # Interleave the two so that load from elsewhere on the machine hits both alike.
    w_closed = w_bare = float("inf")
    for _ in range(rounds):
        w_closed = min(w_closed, timed(fn, p, t, h)[1])
        w_bare = min(w_bare, timed(bare, kk, x0)[1])
    # the same runs through the one dispatch (as slipjax.run and the sweeps run them)
    params = Params.paper(mu=mu, k=k)
    lanes = edge.lanes_for(batch, 1, strides)
    prog, layout = program(cfg, lanes, 1)
    packed = edge.pack_chunk(params, terrain_arrays(flat()), batch)
    hh = np.asarray(h)
    call = edge.ordered_runs(prog, layout, packed, lanes, paper_stance_time(params) + 0 * hh,
                             lambda rows: rows["stance_steps"], {"stance_steps"})
    t0 = time.perf_counter()
    d_steps = call(hh, np.arange(batch))["stance_steps"].sum()
    c_disp = time.perf_counter() - t0
    w_disp = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        call(hh, np.arange(batch))
        w_disp = min(w_disp, time.perf_counter() - t0)
        w_bare = min(w_bare, timed(bare, kk, x0)[1])
    es_closed = steps.sum() / w_closed
    es_disp = d_steps / w_disp
    es_bare = batch * n_steps / w_bare
    print(f"closed loop: {batch} runs x {strides} strides, {steps.mean():.0f} stance steps/run "
          f"(event redos included), survived {ok:.1%}")
    print(f"  wall {w_closed:.3f} s, {batch / w_closed:,.0f} trajectories/s, "
          f"{es_closed:.3e} element-steps/s, compile {c_closed:.2f} s")
    print(f"bare RK4:    {batch} x {n_steps} steps, wall {w_bare:.3f} s, "
          f"{es_bare:.3e} element-steps/s, compile {c_bare:.2f} s")
    print(f"dispatched:  {batch} runs in calls of {lanes} lanes in the order of their work, "
          f"wall {w_disp:.3f} s, {es_disp:.3e} element-steps/s (first call incl. compile {c_disp:.2f} s)")
    print(f"ratio closed/bare element-steps/s, dispatched: {es_disp / es_bare:.3f}  (floor 0.5; "
          f"best of {rounds} interleaved runs each)")
    print(f"ratio closed/bare element-steps/s, one {batch}-lane call: {es_closed / es_bare:.3f}")
    # what the error estimate costs: the pair slipjax.run asks for (each run at h and again
    # at 2 h, accuracy.run_with_estimate) against the pass at h alone, through the same
    # dispatch, and a pass alone at 2 h, 4 h and 8 h (what a companion at a coarser step would cost)
    idx = np.arange(batch)
    pair = (np.concatenate([hh, 2.0 * hh]), np.concatenate([idx, idx]))
    passes, steps_at = {r: float("inf") for r in (1, 2, 4, 8)}, {}
    w_pair = float("inf")
    for _ in range(rounds):
        for r in passes:
            t0 = time.perf_counter()
            steps_at[r] = call(r * hh, idx)["stance_steps"].sum()
            passes[r] = min(passes[r], time.perf_counter() - t0)
        t0 = time.perf_counter()
        call(*pair)
        w_pair = min(w_pair, time.perf_counter() - t0)
    coarser = ", ".join(f"{r} h {passes[r] / passes[1]:.2f} (stance steps {steps_at[r] / steps_at[1]:.2f})"
                        for r in (2, 4, 8))
    print(f"error estimate: the pass at h with its companion at 2 h {w_pair:.3f} s against the pass at h "
          f"{passes[1]:.3f} s alone: {w_pair / passes[1]:.2f}x (floor 1.25x); a pass at {coarser} "
          "of the pass at h")
    print(f"RESULT throughput.estimate_ratio={w_pair / passes[1]:.6g}")
    for r in (2, 4, 8):
        print(f"RESULT throughput.pass_{r}h={passes[r] / passes[1]:.6g}")
    # the user's path: slipjax.run, the run at each sample's step plus its companion at
    # twice the step for the error estimate (and any refinement)
    run(params, flat(), cfg)
    w_run = min(timed(lambda: run(params, flat(), cfg))[1] for _ in range(3))
    r = run(params, flat(), cfg)
    path = ("the one-sample program: a batch of at most edge.ONE_SAMPLE_MAX configurations runs one per call"
            if edge.one_sample_batch(batch) else f"{lanes}-lane calls")
    print(f"slipjax.run with the error estimate: {batch / w_run:,.0f} trajectories/s "
          f"({w_run / w_disp:.2f}x the dispatched single pass; run through {path}); "
          f"step {np.min(r.dt):.2e}-{np.max(r.dt):.2e} s, "
          f"largest err_est {np.max(r.err_est):.2e}, refined {np.sum(r.dt < np.asarray(h) * 0.99)}")


def dt_table(dts, n_batch=256, strides=30):
    import oracle

    names = ("flat", "sunken", "stairs-down")
    ref = {}
    for name in names:
        sc = scenarios.get(name)
        ref[name] = oracle.simulate(sc.params._asdict(), tuple(np.asarray(a) for a in sc.terrain),
                                    strides, strategy="vsc")
    print(f"\n{'dt [s]':>8} " + " ".join(f"{n + ' |dy| [m]':>20}" for n in names)
          + f" {'traj/s (256, flat)':>20}")
    for dt in dts:
        cfg = SimConfig(n_strides=strides, dt=dt)
        errs, verrs = [], []
        for name in names:
            sc = scenarios.get(name)
            fn = compiled(cfg, False, False)
            rec = fn(as_arrays(sc.params), terrain_arrays(sc.terrain), jnp.asarray(dt))
            y = np.asarray(rec.apex_y)
            ok = rec.status == 0
            errs.append(np.max(np.abs(y - ref[name]["apex_y"])) if ok else np.inf)
            verrs.append(np.max(np.abs(np.asarray(rec.apex_vx) - ref[name]["apex_vx"])) if ok else np.inf)
        rng = np.random.default_rng(1)
        p = as_arrays(Params.paper(mu=rng.uniform(0.05, 0.2, n_batch), k=rng.uniform(4000, 8000, n_batch)), n_batch)
        fnb = compiled(cfg, True, False)
        tt = terrain_arrays(flat())
        hb = jnp.full((n_batch,), dt)
        timed(fnb, p, tt, hb)
        _, w = timed(fnb, p, tt, hb, repeat=3)
        print(f"{dt:8.1e} " + " ".join(f"{e:20.2e}" for e in errs) + f" {n_batch / w:20,.0f}"
              + f"   (max |dvx| {max(verrs):.2e} m/s)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--strides", type=int, default=30)
    ap.add_argument("--skip-dt-table", action="store_true")
    ap.add_argument("--rounds", type=int, default=9, help="interleaved timed runs of each kernel (the best counts)")
    ap.add_argument("--all-cores", action="store_true", help="do not pin the process to one core")
    a = ap.parse_args()
    print(f"jax {jax.__version__}, devices {jax.devices()}, "
          + (f"pinned to core {PINNED}" if PINNED is not None else "not pinned"))
    throughput(a.batch, a.strides, a.rounds)
    if not a.skip_dt_table:
        dt_table([5e-4, 1e-3, 2e-3, 3e-3, 4e-3, 5e-3, 5.5e-3, 6e-3, 7e-3, 8e-3, 1e-2], strides=a.strides)


if __name__ == "__main__":
    main()
