"""Cost of gradients of the closed-loop objective, against the forward objective, in one run.

A 30-stride objective over a batch of 256 (continuous rough ground, one seed per sample):
the forward value (while loops), one forward-mode gradient (per sample: one ``jax.jvp`` at
1 parameter, ``jax.jacfwd`` at 4) and one reverse-mode gradient (``jax.grad`` with the per-stance
adjoint rule, ``loop="adjoint"``; at one parameter also with the strides checkpointed,
``checkpoint_strides``), and for comparison reverse mode by plain ``jax.grad``
through bounded, checkpointed scans (``loop="scan"``, no custom rule); wall time (best
of 7 rounds in which each program runs once in turn), its ratio to the forward value, compile time, and the compiled program's memory
(XLA's ``memory_analysis``: arguments + outputs + temporaries). Then the reverse-mode
memory at 10, 20 and 30 strides and where reverse-mode time goes.

The batch is split over one JAX device per core as the CLI does (``slipjax.engine.devices``;
``SLIPJAX_DEVICES=1`` runs it on one device), value and gradients alike.

Usage: python benchmarks/gradients.py [--batch 256] [--strides 30]
"""

from __future__ import annotations

import argparse
import time

import jax
import slipjax.engine.edge

# float64 and one device per core, as the CLI does (SLIPJAX_DEVICES=1: one); XLA's default
# process options (gradients do not use the sweep flags; their programs take
# edge.gradient_options) and no compilation cache (compiles are timed)
slipjax.engine.edge.setup(cache=False, sweep_flags=False)
import numpy as np  # noqa: E402

from slipjax import Params, SimConfig, terrain as T  # noqa: E402
from slipjax.analyses import gradients as G  # noqa: E402
from _timing import timed  # noqa: E402  (best-of-N wall time; this folder is on sys.path)

ROUNDS = 7


def compiled(names, cfg, mode, prob, theta):
    """The compiled program, its arguments, its compile time [s] and memory [bytes]
    (arguments + outputs + temporaries, and the temporaries)."""
    fn = G._jitted(names, cfg, prob.weights, prob.batched_terrain, mode, G.devices_for(G.batch_size_of(prob)))
    args = (theta, prob.base, prob.terrain, G._steps(prob))
    t0 = time.perf_counter()
    comp = fn.lower(*args).compile()
    c = time.perf_counter() - t0
    mem = comp.memory_analysis()
    total = mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
    return comp, args, c, total, mem.temp_size_in_bytes


def interleaved(programs: dict, rounds: int = ROUNDS) -> dict:
    """The best wall time [s] of each compiled program over ``rounds`` rounds in which each
    runs once in turn, so that every ratio compares programs timed in the same minutes
    (timed one after another, 5 calls each, the ratios moved by up to 1.8x between runs
    on the shared machine with nothing changed)."""
    for comp, args, *_ in programs.values():
        timed(comp, *args)  # warm-up
    best = {k: float("inf") for k in programs}
    for _ in range(rounds):
        for k, (comp, args, *_) in programs.items():
            best[k] = min(best[k], timed(comp, *args)[1])
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--strides", type=int, default=30)
    a = ap.parse_args()
    print(f"jax {jax.__version__}, devices {jax.devices()}, batch {a.batch}, {a.strides} strides")
    ground = T.stack([T.rough_smooth(seed=s, x_max=70.0) for s in range(a.batch)])
    cfg = SimConfig(n_strides=a.strides)
    rows = []
    for names in (("mu",), ("mu", "k", "c", "y_des")):
        prob = G.problem(names, Params.paper(), ground, cfg)
        theta = G.theta_of(prob)
        # the problem's own config (G.problem: without the RIC impulse segment when no sample
        # uses RIC), as gradients.value_and_grad compiles it
        rcfg = G.scan_config(jax.tree_util.tree_map(np.asarray, prob.base), prob.cfg)
        progs = {"value": compiled(names, prob.cfg._replace(loop="while"), "value", prob, theta),
                 "forward": compiled(names, prob.cfg._replace(loop="while"), "forward", prob, theta),
                 "reverse": compiled(names, rcfg, "reverse", prob, theta)}
        if len(names) == 1:
            progs["scan"] = compiled(names, rcfg._replace(loop="scan"), "reverse", prob, theta)
            progs["ckpt"] = compiled(names, rcfg._replace(checkpoint_strides=True), "reverse", prob, theta)
        best = interleaved(progs)
        cost = {k: (best[k], progs[k][2], progs[k][3]) for k in progs}  # wall, compile, memory
        (wv, cv, mv), (wf, cf, mf), (wr, cr, mr) = cost["value"], cost["forward"], cost["reverse"]
        del progs
        rows.append((names, wv, cv, mv, wf, cf, mf, wr, cr, mr, rcfg, cost.get("scan"), cost.get("ckpt")))
    print(f"\n{'params':>16} {'mode':>8} {'wall [s]':>9} {'x value':>8} {'compile [s]':>11} {'memory [MB]':>11} {'x value':>8}")
    for names, wv, cv, mv, wf, cf, mf, wr, cr, mr, rcfg, scan, ckpt in rows:
        tag = ",".join(names)
        print(f"{tag:>16} {'value':>8} {wv:9.3f} {1.0:8.2f} {cv:11.2f} {mv / 1e6:11.1f} {1.0:8.2f}")
        print(f"{tag:>16} {'forward':>8} {wf:9.3f} {wf / wv:8.2f} {cf:11.2f} {mf / 1e6:11.1f} {mf / mv:8.2f}")
        print(f"{tag:>16} {'reverse':>8} {wr:9.3f} {wr / wv:8.2f} {cr:11.2f} {mr / 1e6:11.1f} {mr / mv:8.2f}")
        if ckpt is not None:
            wk, ck, mk = ckpt
            print(f"{tag:>16} {'rev-ckpt':>8} {wk:9.3f} {wk / wv:8.2f} {ck:11.2f} {mk / 1e6:11.1f} {mk / mv:8.2f}"
                  "  (SimConfig(checkpoint_strides=True))")
        if scan is not None:
            ws, cs, ms = scan
            print(f"{tag:>16} {'rev-scan':>8} {ws:9.3f} {ws / wv:8.2f} {cs:11.2f} {ms / 1e6:11.1f} {ms / mv:8.2f}"
                  "  (no custom rule, for comparison)")
    for names, wv, cv, mv, wf, cf, mf, wr, cr, mr, rcfg, scan, ckpt in rows:  # benchmarks/performance.py
        tag = names[0] if len(names) == 1 else str(len(names))
        modes = [("forward", wf, mf), ("reverse", wr, mr)]
        if ckpt is not None:
            modes.append(("reverse_checkpointed", ckpt[0], ckpt[2]))
        for mode, w, m in modes:
            print(f"RESULT gradients.{tag}.{mode}.time={w / wv:.6g}")
            print(f"RESULT gradients.{tag}.{mode}.memory={m / mv:.6g}")
    print("floors: forward <= 2x at one parameter, reverse <= 3x the value's time; reverse memory <= 4x")

    # memory against strides (reverse mode)
    print("\nreverse-mode memory against strides (batch %d, 1 parameter):" % a.batch)
    for n in (10, 20, 30):
        c = SimConfig(n_strides=n)
        prob = G.problem(("mu",), Params.paper(), ground, c)
        rc = G.scan_config(jax.tree_util.tree_map(np.asarray, prob.base), prob.cfg)
        fn = G._jitted(("mu",), rc, prob.weights, True, "reverse", G.devices_for(G.batch_size_of(prob)))
        mem = fn.lower(G.theta_of(prob), prob.base, prob.terrain, G._steps(prob)).compile().memory_analysis()
        print(f"  {n:3d} strides: temporaries {mem.temp_size_in_bytes / 1e6:8.1f} MB")

    # where reverse-mode time goes: trips run against trips used
    names, *_, rcfg, _, _ = rows[0]
    prob = G.problem(names, Params.paper(), ground, cfg)
    (_, (status, _)), _ = G.value_and_grad(prob, mode="forward")
    from slipjax import run

    rec = run(Params.paper(), ground, cfg)
    used = np.asarray(rec.stance_steps).mean()
    ran = sum(rcfg.scan_trips)
    print(f"\nwhere reverse-mode time goes: the stance loops take {used:.1f} trips per stance on "
          f"average. The adjoint rule runs exactly those forward (no derivatives, recording each "
          f"trip) and walks them backwards with one RK4 step's VJP at each accepted one: "
          f"no event logic and no checkpoint recomputation in the backward pass. "
          f"Plain jax.grad needs bounded scans of {ran} trips per stance (scan_trips "
          f"{rcfg.scan_trips}): {1 - used / ran:.0%} masked no-ops, each stride and trip "
          "recomputed under jax.checkpoint, and the VJP of the whole step body (event location "
          "included): the rev-scan row.")


if __name__ == "__main__":
    main()
