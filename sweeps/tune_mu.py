"""Does gradient tuning find the best foot-placement gain? mu on rough ground, held out.

Tunes ``mu`` (Eq. 7) with :func:`slipjax.analyses.tune.tune` (Adam in the bounded ``z`` of
mu = 0.5 sigmoid(z), forward-mode gradients) on a training set of rough terrains (seeds
0:8, rough-smooth, amplitude 0.02 m, 20 strides, the paper preset otherwise, VSC), from
a poor start (mu = 0.02 s) and, as a check, from a start near the cliff where the robot
starts to fall (mu = 0.25 s). It then reports the objective on held-out terrains (seeds
100:108) before and after, against the paper's mu = 0.1 s and against a fine grid of
61 values of mu in [0, 0.3] s evaluated on the same held-out set (one batched call of
61 x 8 runs), and says where the tuned value lands: its held-out loss relative to the
grid minimum (criterion A: within 5 %) and its rank among the grid points (criterion
B: in the best 5 %, i.e. at most 3 of 61 grid points better).

Then it tunes mu together with the leg stiffness ``k`` (log-bounded 1000..40000 N/m),
from three starts of k (the objective is multimodal in k), keeping the lowest training
loss.
Why k: it is a design parameter of the leg, and it enters the controller too, through
the nominal stance time Ts = pi sqrt(m/k) of the foot placement S0 = xbar Ts / 2 (Eq. 6):
so k and mu together set where the foot goes, and k sets how the leg responds. The
other candidates are worse choices: y_des and xd_des are the targets of the objective
(tuning them redefines the errors); c is a physical loss that VSC compensates; m, r0 and
g are the body and the world; theta_td acts only in the fixed (passive) controller. The
two-parameter result is checked against a held-out grid over (k, mu) (18 x 33 points).

Prints the numbers and writes them to ``OUT/tune_mu.json`` (and the tuning figures
``OUT/tune_mu-mu.png``, ``OUT/tune_mu-mu_k.png``).

    python sweeps/tune_mu.py             # about two minutes on 2 shared cores
    python sweeps/tune_mu.py --no-grid2  # skip the (k, mu) grid check
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import slipjax  # noqa: E402

slipjax.setup(sweep_flags=False)  # float64, compile cache, a device per core (slipjax.setup)

import numpy as np  # noqa: E402

from slipjax import Params, SimConfig, plot  # noqa: E402
from slipjax.analyses import tune as TU  # noqa: E402

PROG = "tune_mu.py"
TERRAIN, AMPLITUDE = "rough-smooth", 0.02
PAPER_MU = 0.1
K_STARTS = (6000.0, 12000.0, 24000.0)  # [N/m] starts of the (mu, k) tuning


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--train-seeds", default="0:8")
    ap.add_argument("--test-seeds", default="100:108")
    ap.add_argument("--strides", type=int, default=20)
    ap.add_argument("--steps", type=int, default=60, help="steps of the mu-only tuning")
    ap.add_argument("--steps2", type=int, default=150, help="steps of the (mu, k) tuning")
    ap.add_argument("--start", type=float, default=0.02, help="start mu [s] (default 0.02)")
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--grid", type=int, default=61, help="grid points of mu in [0, 0.3]")
    ap.add_argument("--no-grid2", action="store_true", help="skip the (k, mu) grid check")
    ap.add_argument("--out", default="sweeps-out", help="output folder (default: sweeps-out/)")
    a = ap.parse_args(argv)
    try:
        train_seeds, test_seeds = TU.parse_seeds(a.train_seeds), TU.parse_seeds(a.test_seeds)
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    os.makedirs(a.out, exist_ok=True)
    t_all = time.perf_counter()
    wall = {}
    cfg = SimConfig(n_strides=a.strides)
    base = Params.paper(mu=a.start)

    def problems(names, p):
        kw = dict(amplitude=AMPLITUDE, cfg=cfg)
        return (TU.make_problem(names, p, TERRAIN, train_seeds, a.strides, **kw),
                TU.make_problem(names, p, TERRAIN, test_seeds, a.strides, **kw))

    # ---------------------------------------------------------------- mu alone
    train, test = problems(("mu",), base)
    t = time.perf_counter()
    res = TU.tune(train, steps=a.steps, lr=a.lr, patience=15, progress=False)
    wall["tune_mu (incl. compile)"] = time.perf_counter() - t
    t = time.perf_counter()
    res_hi = TU.tune(problems(("mu",), Params.paper(mu=0.25))[0], steps=a.steps, lr=a.lr,
                     patience=15, progress=False)
    wall["tune_mu from 0.25 (compiled)"] = time.perf_counter() - t
    mu_t = float(res.theta_final[0])
    t = time.perf_counter()
    held = {"start": TU.evaluate(test, [a.start]), "tuned": TU.evaluate(test, [mu_t]),
            "paper_mu_0.1": TU.evaluate(test, [PAPER_MU]),
            "tuned_from_0.25": TU.evaluate(test, res_hi.theta_final)}
    wall["held-out evaluations (incl. compile)"] = time.perf_counter() - t

    # ------------------------------------------------------- the grid, batched
    grid = np.linspace(0.0, 0.3, a.grid)
    t = time.perf_counter()
    g_test, st_test = TU.grid_loss("mu", grid, base, test.terrain, cfg)
    wall[f"grid {a.grid} x {len(test_seeds)} held-out (one call, incl. compile)"] = (
        time.perf_counter() - t)
    t = time.perf_counter()
    g_train, _ = TU.grid_loss("mu", grid, base, train.terrain, cfg)
    wall[f"grid {a.grid} x {len(train_seeds)} training"] = time.perf_counter() - t
    i_best = int(np.argmin(g_test))
    g_min = float(g_test[i_best])
    excess = held["tuned"] / g_min - 1.0
    better = int(np.sum(g_test < held["tuned"]))
    top = better / grid.size
    i_paper = int(np.argmin(np.abs(grid - PAPER_MU)))
    check = abs(float(g_test[i_paper]) - held["paper_mu_0.1"]) / held["paper_mu_0.1"]
    within = [float(v) for v in grid[g_test <= 1.05 * g_min]]

    mu_summary = {
        "train_seeds": a.train_seeds, "test_seeds": a.test_seeds, "terrain": TERRAIN,
        "amplitude_m": AMPLITUDE, "strides": a.strides, "lr": a.lr,
        "start_mu": a.start, "tuned_mu": mu_t, "steps_done": res.steps_done,
        "best_step": res.best_step, "stopped_early": res.stopped_early,
        "train_loss_start": res.train_loss_initial, "train_loss_tuned": res.train_loss_final,
        "heldout_loss_start": held["start"], "heldout_loss_tuned": held["tuned"],
        "heldout_loss_paper_mu_0.1": held["paper_mu_0.1"],
        "grid": {"mu": grid.tolist(), "heldout_loss": g_test.tolist(),
                 "train_loss": g_train.tolist(),
                 "heldout_failed": (st_test != 0).sum(axis=1).tolist()},
        "grid_best_mu": float(grid[i_best]), "grid_best_heldout_loss": g_min,
        "grid_best_mu_train": float(grid[int(np.argmin(g_train))]),
        "tuned_excess_over_grid_min": excess,
        "grid_points_better_than_tuned": better, "tuned_rank_fraction": top,
        "criterion_within_5pct_of_grid_min": bool(excess <= 0.05),
        "criterion_top_5pct_of_grid_points": bool(top <= 0.05),
        "grid_mu_within_5pct_of_min": [min(within), max(within)],
        "from_0.25": {"tuned_mu": float(res_hi.theta_final[0]),
                      "steps_done": res_hi.steps_done,
                      "heldout_loss_tuned": held["tuned_from_0.25"]},
        "grid_vs_evaluate_rel_diff_at_0.1": check,
    }
    plot.tuning_figure(res.history, os.path.join(a.out, "tune_mu-mu.png"),
                       title=f"Tuning mu on {len(train_seeds)} rough terrains "
                             f"({a.strides} strides)")

    # ------------------------------------------------------------- mu and k
    # The objective is multimodal in k (stride length against the terrain cells: measured
    # on this training set, local minima near 13000, 18000 and at the 40000 bound, the same
    # at dt/4), so tune from a few starts of k and keep the lowest training loss.
    runs2 = []
    for k0 in K_STARTS:
        train2, test2 = problems(("mu", "k"), base._replace(k=k0))
        t = time.perf_counter()
        r = TU.tune(train2, steps=a.steps2, lr=a.lr, patience=20, progress=False)
        wall[f"tune (mu, k) from k {k0:g}" + (" (incl. compile)" if not runs2 else "")] = (
            time.perf_counter() - t)
        runs2.append(r)
    res2 = min(runs2, key=lambda r: r.train_loss_final)
    t = time.perf_counter()
    h2 = {"start": TU.evaluate(test2, [a.start, 6000.0]),
          "tuned": TU.evaluate(test2, res2.theta_final),
          "mu_only_tuned_k_6000": TU.evaluate(test2, [mu_t, 6000.0])}
    starts = [{"k_start": float(r.theta_initial[1]), "mu": float(r.theta_final[0]),
               "k": float(r.theta_final[1]), "steps_done": r.steps_done,
               "best_step": r.best_step, "train_loss": r.train_loss_final,
               "heldout_loss": TU.evaluate(test2, r.theta_final)} for r in runs2]
    wall["held-out evaluations (mu, k) (incl. compile)"] = time.perf_counter() - t
    mk_summary = {
        "start": {"mu": a.start, "k": list(K_STARTS)}, "bounds_k": list(res2.bounds[1][:2]),
        "tuned": {"mu": float(res2.theta_final[0]), "k": float(res2.theta_final[1])},
        "chosen_k_start": float(res2.theta_initial[1]), "starts": starts,
        "steps_done": res2.steps_done, "best_step": res2.best_step,
        "stopped_early": res2.stopped_early,
        "train_loss_start_k_6000": runs2[0].train_loss_initial,
        "train_loss_tuned": res2.train_loss_final,
        "heldout_loss_start_k_6000": h2["start"], "heldout_loss_tuned": h2["tuned"],
        "heldout_loss_mu_only": h2["mu_only_tuned_k_6000"],
        "heldout_improvement_over_mu_only": 1.0 - h2["tuned"] / h2["mu_only_tuned_k_6000"],
    }
    if not a.no_grid2:
        ks = np.arange(6000.0, 40001.0, 2000.0)
        mus = np.linspace(0.0, 0.4, 33)
        pts = np.array([(m, k) for k in ks for m in mus])
        t = time.perf_counter()
        g2, _ = TU.grid_loss(("mu", "k"), pts, base, test2.terrain, cfg, chunk=1200)
        wall[f"grid (k, mu) {ks.size} x {mus.size} x {len(test_seeds)} held-out"] = (
            time.perf_counter() - t)
        j = int(np.argmin(g2))
        mk_summary["grid2"] = {"k": ks.tolist(), "mu": mus.tolist(),
                               "heldout_loss": g2.reshape(ks.size, mus.size).tolist(),
                               "best": {"mu": float(pts[j, 0]), "k": float(pts[j, 1]),
                                        "heldout_loss": float(g2[j])},
                               "tuned_excess_over_grid_min": h2["tuned"] / float(g2[j]) - 1.0,
                               "grid_points_better_than_tuned": int(np.sum(g2 < h2["tuned"])),
                               "n_points": int(g2.size)}
    plot.tuning_figure(res2.history, os.path.join(a.out, "tune_mu-mu_k.png"),
                       title=f"Tuning mu and k on {len(train_seeds)} rough terrains "
                             f"({a.strides} strides)")
    wall["total"] = time.perf_counter() - t_all

    out = {"objective": "mean over 20 apexes and the terrains of e_h^2 + e_v^2 (fractions);"
                        " 1 per apex a failed run did not reach",
           "mu": mu_summary, "mu_k": mk_summary, "wall_s": wall}
    path = os.path.join(a.out, "tune_mu.json")
    with open(path, "w") as fh:
        json.dump(out, fh, indent=1, allow_nan=False)
        fh.write("\n")

    # ----------------------------------------------------------------- print
    rms = lambda v: 100 * np.sqrt(v / 2)  # noqa: E731  rms of e_h and e_v, in %
    m = mu_summary
    print(f"tune mu: {TERRAIN} A = {AMPLITUDE} m, train seeds {a.train_seeds}, held-out "
          f"{a.test_seeds}, {a.strides} strides; Adam lr {a.lr}")
    print(f"  start mu = {a.start:g} s -> tuned mu = {mu_t:.4f} s ({res.steps_done} steps, best "
          f"at {res.best_step}{', early stop' if res.stopped_early else ''}); from 0.25: "
          f"{m['from_0.25']['tuned_mu']:.4f} s ({res_hi.steps_done} steps)")
    print(f"  {'held-out objective':<34} {'loss':>10} {'rms err %':>9}")
    for label, v in ((f"start mu = {a.start:g}", held["start"]),
                     ("paper mu = 0.1", held["paper_mu_0.1"]),
                     (f"tuned mu = {mu_t:.4f}", held["tuned"]),
                     (f"grid best mu = {grid[i_best]:.4f} (of {grid.size})", g_min)):
        print(f"  {label:<34} {v:>10.4e} {rms(v):>9.3f}")
    print(f"  tuned vs grid minimum: {100 * excess:+.3f} % "
          f"({'within' if excess <= 0.05 else 'NOT within'} 5 %); {better} of {grid.size} grid "
          f"points better ({100 * top:.1f} %: {'in' if top <= 0.05 else 'NOT in'} the best 5 %)")
    print(f"  grid mu within 5 % of the minimum: {min(within):.3f}..{max(within):.3f} s; "
          f"training-grid best mu {m['grid_best_mu_train']:.3f} s; grid vs evaluate at 0.1: "
          f"{check:.1e} relative")
    k = mk_summary
    print(f"tune (mu, k) from mu {a.start:g} s and k in {', '.join(f'{v:g}' for v in K_STARTS)} "
          f"N/m (bounds {k['bounds_k'][0]:g}..{k['bounds_k'][1]:g}):")
    for r in starts:
        print(f"  from k {r['k_start']:>6.0f}: mu = {r['mu']:.4f} s, k = {r['k']:>6.0f} N/m "
              f"({r['steps_done']} steps), train {r['train_loss']:.4e}, held-out "
              f"{r['heldout_loss']:.4e}")
    print(f"  chosen (lowest training loss): mu = {k['tuned']['mu']:.4f} s, "
          f"k = {k['tuned']['k']:.0f} N/m")
    for label, v in (("held-out, start (k 6000)", h2["start"]), ("held-out, mu only (k 6000)",
                                                                 h2["mu_only_tuned_k_6000"]),
                     ("held-out, mu and k tuned", h2["tuned"])):
        print(f"  {label:<34} {v:>10.4e} {rms(v):>9.3f}")
    print(f"  improvement over tuning mu alone: {100 * k['heldout_improvement_over_mu_only']:.1f} %"
          f" of the held-out loss")
    if "grid2" in k:
        b, g = k["grid2"]["best"], k["grid2"]
        print(f"  held-out grid (k 6000..40000 step 2000, mu 0..0.4 step 0.0125): best mu = "
              f"{b['mu']:.4f}, k = {b['k']:.0f}, loss {b['heldout_loss']:.4e}; tuned "
              f"{100 * g['tuned_excess_over_grid_min']:+.1f} % vs it, "
              f"{g['grid_points_better_than_tuned']} of {g['n_points']} points better")
    print("wall times [s]: " + "; ".join(f"{n} {v:.1f}" for n, v in wall.items()))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
