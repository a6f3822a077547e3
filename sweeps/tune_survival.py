"""Tune the gain mu for survival on stochastic ground, and compare the tuned mu with the
optimum of the MFPT map at the same leg stiffness (issue 14, part 5).

1. ``slipjax.analyses.tune`` with the survival objective (``slipjax.analyses.survival``: log10 of the escape
   rate per stride, estimated smoothly from 64 runs x 200 stochastic strides) moves mu
   from its start by Adam with forward-mode gradients;
2. Byl & Tedrake's chain (``slipjax.analyses.mfpt``, default grid) gives the MFPT along mu at the
   same k: a line of the mu x k MFPT map, whose largest value is the map's optimum there;
3. prints both, with the smooth estimate and the chain's MFPT at the start and at the tuned
   mu, and writes ``tune-survival-<ground>.json`` and ``.png`` to ``--out``.

    python sweeps/tune_survival.py                   # sigma 40 mm, k 6000 N/m, mu from 0.2 s
    python sweeps/tune_survival.py --sigma 0.05 --k 12000 --mu0 0.25
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import slipjax  # noqa: E402

slipjax.setup()  # float64, compile cache, a device per core, sweep flags (slipjax.setup)

import numpy as np  # noqa: E402

from slipjax import Params  # noqa: E402
from slipjax.analyses import mfpt as M  # noqa: E402
from slipjax.analyses import survival as S  # noqa: E402
from slipjax.analyses import tune as TU  # noqa: E402


def parse(argv=None):
    ap = argparse.ArgumentParser(prog="tune_survival.py", description=__doc__.splitlines()[0])
    ap.add_argument("--sigma", type=float, default=0.04, help="Gaussian ground, sigma [m] (default 0.04)")
    ap.add_argument("--k", type=float, default=6000.0, help="leg stiffness [N/m] (default 6000)")
    ap.add_argument("--mu0", type=float, default=0.2, help="start of mu [s] (default 0.2)")
    ap.add_argument("--steps", type=int, default=25, help="Adam steps (default 25)")
    ap.add_argument("--lr", type=float, default=0.3, help="learning rate in z (default 0.3)")
    ap.add_argument("--runs", type=int, default=64, help="runs of the objective (default 64)")
    ap.add_argument("--strides", type=int, default=200, help="stochastic strides per run (default 200)")
    ap.add_argument("--line", type=int, default=13, help="mu values of the chain's line (default 13)")
    ap.add_argument("--out", default="sweeps-out", help="output folder (default: sweeps-out/)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    a = ap.parse_args(argv)
    if a.runs < 1 or a.strides < 1 or a.line < 2 or a.steps < 0:
        ap.error("--runs, --strides >= 1, --line >= 2, --steps >= 0")
    return a


def main(argv=None):
    a = parse(argv)
    try:
        ground = M.Ground("gauss", a.sigma).check()
        obj = S.Objective("gauss", a.sigma).check()
        base = Params.paper(k=a.k, mu=a.mu0)
        lo, hi = TU.DEFAULT_BOUNDS["mu"].lo, TU.DEFAULT_BOUNDS["mu"].hi
        mus = np.linspace(0.0, 0.3, a.line)
    except ValueError as e:
        print(f"tune_survival.py: error: {e}", file=sys.stderr)
        return 2
    os.makedirs(a.out, exist_ok=True)
    stem = os.path.join(a.out, f"tune-survival-sigma{1000 * a.sigma:g}mm-k{a.k:g}")

    t0 = time.perf_counter()
    prob = S.problem(("mu",), base, obj, range(a.runs), a.strides)
    res = TU.tune(prob, steps=a.steps, lr=a.lr, progress=not a.no_progress,
                  checkpoint=stem + ".checkpoint.json")
    t_tune = time.perf_counter() - t0
    mu_tuned = float(res.theta_final[0])

    t0 = time.perf_counter()
    line_mu = np.concatenate([mus, [a.mu0, mu_tuned]])
    line = M.mfpt_map(Params.paper(mu=line_mu, k=np.full(line_mu.shape, a.k)), ground,
                      progress=not a.no_progress)
    t_chain = time.perf_counter() - t0
    chain = np.asarray(line["mfpt"], float)
    best = int(np.argmax(chain[:a.line]))

    out = {
        "ground": f"Gaussian sigma {a.sigma:g} m", "k": a.k, "mu_start": a.mu0,
        "mu_tuned": mu_tuned, "steps": res.steps_done, "stopped_early": bool(res.stopped_early),
        "smooth_mfpt_start": 10 ** -res.train_loss_initial,
        "smooth_mfpt_tuned": 10 ** -res.train_loss_final,
        "chain_mfpt_start": float(chain[a.line]), "chain_mfpt_tuned": float(chain[a.line + 1]),
        "chain_line_mu": mus.tolist(), "chain_line_mfpt": chain[:a.line].tolist(),
        "chain_best_mu": float(mus[best]), "chain_best_mfpt": float(chain[best]),
        "mu_bounds": [lo, hi], "seconds_tune": t_tune, "seconds_chain": t_chain,
    }
    with open(stem + ".json", "w", encoding="utf-8") as fh:
        json.dump(out, fh, indent=1)
        fh.write("\n")
    print(f"stochastic ground sigma {1000 * a.sigma:g} mm, k {a.k:g} N/m")
    print(f"  tuned: mu {a.mu0:g} -> {mu_tuned:.4f} s in {res.steps_done} steps ({t_tune:.0f} s); "
          f"smooth MFPT {out['smooth_mfpt_start']:.4g} -> {out['smooth_mfpt_tuned']:.4g} strides")
    print(f"  chain: MFPT {out['chain_mfpt_start']:.4g} at the start, {out['chain_mfpt_tuned']:.4g} "
          f"at the tuned mu; its largest on mu 0..0.3 (step {mus[1] - mus[0]:.3g}): "
          f"{out['chain_best_mfpt']:.4g} at mu {out['chain_best_mu']:.3g} s ({t_chain:.0f} s)")
    _figure(out, res.history, stem + ".png")
    print(f"wrote {stem}.json, {stem}.png")
    return 0


def _figure(out, history, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.semilogy(out["chain_line_mu"], out["chain_line_mfpt"], "o-", label="Markov chain")
    ax1.axvline(out["mu_tuned"], color="C3", ls="--", label=f"tuned mu {out['mu_tuned']:.3f} s")
    ax1.axvline(out["mu_start"], color="0.5", ls=":", label=f"start {out['mu_start']:g} s")
    ax1.set(xlabel="mu [s]", ylabel="MFPT [strides]", title=f"{out['ground']}, k {out['k']:g} N/m")
    ax1.legend()
    ax2.plot(history["step"], [10 ** -v for v in history["loss"]], "o-")
    ax2.set(xlabel="Adam step", ylabel="smooth MFPT estimate [strides]", yscale="log",
            title="survival objective")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
