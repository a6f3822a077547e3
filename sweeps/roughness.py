"""Survival probability on rough ground: amplitude x foot-placement gain mu, over seeds.

Rough ground of docs/model.md#terrain (piecewise constant, 0.25 m cells from x = 2 m, heights uniform
in [-A, A]) with ``--seeds`` random profiles (default 32) per cell of an ``N x N`` grid
of amplitude A in [0, 0.15] m and mu in [0, 0.3] s (default 16 x 16, so that the default
A = 0.02 m and the paper's mu = 0.1 s are on the grid; k = 6000 N/m, VSC and the rest of
the paper preset, 30 strides). The survival probability of a cell is the fraction of its
seeds that survive all strides. Writes ``roughness.nc`` and ``roughness.png`` (the
stability map, fractions over the seeds) to ``--out`` and prints the survival probability
against amplitude. Resumable like every sweep.

    python sweeps/roughness.py               # 16 x 16 x 32 = 8192 runs
    python sweeps/roughness.py --n 31        # finer (roughness-n31.*)
"""

from __future__ import annotations

import os
import sys

import slipjax  # noqa: E402

slipjax.setup()  # float64, compile cache, a device per core, sweep flags (slipjax.setup)

import numpy as np  # noqa: E402

from slipjax import Params, SimConfig  # noqa: E402
from slipjax.analyses.sweep import SweepSpec  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common  # noqa: E402  (sweeps/_common.py, next to this script)

PROG = "roughness.py"
AMP, MU = (0.0, 0.15), (0.0, 0.3)
PAPER_MU, SPEC_AMP = 0.1, 0.02
DEFAULT_N, DEFAULT_SEEDS = 16, 32


runs = _common.runs  # contiguous runs of values where a mask holds, (first, last)


def first_below(amps, p, level):
    """The smallest amplitude at which ``p`` drops below ``level`` (None if never)."""
    idx = np.nonzero(p < level)[0]
    return None if idx.size == 0 else float(amps[idx[0]])


def summary(ds) -> list[str]:
    amps, mu = ds.amplitude.values, ds.mu.values
    p = ds.survived.mean("seed").transpose("amplitude", "mu").values
    pc = ds.converged.mean("seed").transpose("amplitude", "mu").values
    i0 = int(np.argmin(abs(mu - PAPER_MU)))
    a0 = int(np.argmin(abs(amps - SPEC_AMP)))
    n_seeds = ds.sizes["seed"]
    lines = [f"P(survive) over {n_seeds} seeds at mu = {mu[i0]:.3g} s, by amplitude [mm]: "
             + ", ".join(f"{1000 * a:.0f}: {v:.2f}" for a, v in zip(amps, p[:, i0]))]
    best = p.max(axis=1)
    sure = amps[best == 1]
    parts = []
    for a, b, row in zip(amps, best, p):
        if b < 1:
            widest = max(runs(mu, row == b), key=lambda r: r[1] - r[0])
            where = f"{widest[0]:.2g}" + (f"..{widest[1]:.2g}" if widest[1] > widest[0] else "")
            parts.append(f"{1000 * a:.0f}: {b:.2f} (mu {where})")
    lines.append((f"some mu survives every seed at A up to {1000 * sure.max():.0f} mm"
                  if sure.size else "no mu survives every seed")
                 + ("; where none does, the best [mm: P (mu s)]: " + ", ".join(parts)
                    if parts else ""))
    for level in (0.99, 0.5):
        at_paper = first_below(amps, p[:, i0], level)
        anywhere = first_below(amps, best, level)
        lines.append(f"P(survive) < {level:g}: from A = "
                     + (f"{1000 * at_paper:.0f} mm" if at_paper is not None else "never")
                     + f" at mu = {mu[i0]:.3g} s; from A = "
                     + (f"{1000 * anywhere:.0f} mm" if anywhere is not None else "never")
                     + " for the best mu")
    sure = runs(mu, p[a0] == 1)
    lines.append(f"at A = {1000 * amps[a0]:.0f} mm (the default): P(survive) = {p[a0, i0]:.2f} "
                 f"at mu = {mu[i0]:.3g} s; P(survive) = 1 for mu in "
                 + (", ".join(f"{a:.3g}..{b:.3g}" for a, b in sure) + " s" if sure else "none")
                 + f"; P(converge within 1 %) = {pc[a0, i0]:.2f}")
    reasons, counts = np.unique(ds.fail_reason.values, return_counts=True)
    fails = sorted(((int(c), str(r)) for r, c in zip(reasons, counts) if r != "ok"), reverse=True)
    lines.append("failures over the whole sweep: " + (", ".join(f"{r} {c}" for c, r in fails)
                                                     if fails else "none"))
    return lines


def main(argv=None) -> int:
    ap = _common.parser(PROG, __doc__, n=DEFAULT_N, strides=30, seeds=DEFAULT_SEEDS,
                        seeds_help="rough-ground seeds per cell")
    args = _common.parse(ap, argv)
    name = _common.output_name("roughness", args, n=DEFAULT_N, seeds=DEFAULT_SEEDS, strides=30)
    spec = SweepSpec(grid={"amplitude": np.linspace(*AMP, args.n), "mu": np.linspace(*MU, args.n),
                           "seed": np.arange(args.seeds)},
                     base=Params.paper(strategy="vsc"), terrain="rough",
                     config=SimConfig(n_strides=args.strides), chunk=args.chunk)
    return _common.run(PROG, args, name, spec, ("mu", "amplitude"),
                       lambda ds: f"amplitude x mu = {args.n} x {args.n}, {args.seeds} seeds "
                                  f"each ({ds.survived.size} runs, {args.strides} strides, "
                                  "k = 6000 N/m, VSC)",
                       summary, facet=False)


if __name__ == "__main__":
    sys.exit(main())
