"""Energy-compensation strategies compared: VSC vs CFC vs RIC vs none over k and damping c.

Section 3.4 of the paper offers three ways to put back the energy a stance loses: a
variable stiffness (VSC, Eqs. 14-15), a constant force (CFC, Eq. 13) and a rated impulse
(RIC, Eq. 12); ``none`` is the uncompensated baseline. This sweep runs each over an
``N x N`` grid of leg stiffness k in [2000, 20000] N/m and damping c in [0, 90] N s/m
(default 19 x 19, which puts the paper's k = 6000 N/m, c = 10 N s/m on the grid;
mu = 0.1 s and the rest of the paper preset, flat ground, 30 strides). Writes
``strategies.nc`` and ``strategies.png`` (one row of the stability map per strategy) to
``--out`` and prints, per strategy, where it converges and what it costs (compensation
energy per stride, peak leg force) at the paper's point. Resumable like every sweep.

    python sweeps/strategies.py             # 4 x 19 x 19 = 1444 runs
    python sweeps/strategies.py --n 64      # finer (strategies-n64.*)
"""

from __future__ import annotations

import os
import sys

import slipjax  # noqa: E402

slipjax.setup()  # float64, compile cache, a device per core, sweep flags (slipjax.setup)

import numpy as np  # noqa: E402

from slipjax import Params, SimConfig  # noqa: E402
from slipjax.model.params import STRATEGIES  # noqa: E402
from slipjax.analyses.sweep import SweepSpec  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common  # noqa: E402  (sweeps/_common.py, next to this script)

PROG = "strategies.py"
K, C = (2000.0, 20000.0), (0.0, 90.0)
PAPER = dict(k=6000.0, c=10.0)
DEFAULT_N = 19


runs = _common.runs  # contiguous runs of values where a mask holds, (first, last)


def fmt(r, unit, f="{:.0f}"):
    return (", ".join(f"{f.format(a)}..{f.format(b)}" if a != b else f.format(a) for a, b in r)
            + f" {unit}") if r else "none"


def summary(ds) -> list[str]:
    k, c = ds.k.values, ds.c.values
    j0, l0 = int(np.argmin(abs(k - PAPER["k"]))), int(np.argmin(abs(c - PAPER["c"])))
    lines = [f"per strategy: survived / converged % of the grid; at the paper point "
             f"(k = {k[j0]:.0f} N/m, c = {c[l0]:.0f} N s/m, mu = 0.1 s): outcome, strides to "
             "converge, compensation work per stride, peak leg force; the converging damping"]
    for s in ds.strategy.values:
        sub = ds.sel(strategy=s).transpose("k", "c", ...)
        conv = sub.converged.values.astype(bool)
        surv = sub.survived.values.astype(bool)
        cell = sub.isel(k=j0, c=l0)
        if bool(cell.converged):
            out = f"converged in {int(cell.strides_to_converge)} strides"
        elif bool(cell.survived):
            err = max(abs(float(cell.final_err_h)), abs(float(cell.final_err_v)))
            out = f"survived, final error {100 * err:.1f} %"
        else:
            out = f"failed ({str(cell.fail_reason.values)}, stride {int(cell.fail_stride)})"
        cost = (f"{float(cell.comp_energy_per_stride):.1f} J/stride, peak force "
                f"{float(cell.peak_force) / 1000:.2f} kN" if bool(cell.survived) else "")
        lines.append(f"  {s.upper():4s}: {100 * surv.mean():5.1f} / {100 * conv.mean():5.1f} %; "
                     f"paper point {out}" + (f", {cost}" if cost else ""))
        lines.append(f"        converges for c in {fmt(runs(c, conv.any(0)), 'N s/m')} (some k), "
                     f"at k = {k[j0]:.0f}: c in {fmt(runs(c, conv[j0]), 'N s/m')}; "
                     f"k in {fmt(runs(k, conv.any(1)), 'N/m')} (some c)")
    best = {str(s): float(ds.sel(strategy=s).converged.mean()) for s in ds.strategy.values}
    order = sorted(best, key=lambda s: -best[s])
    lines.append("largest converging area: " + " > ".join(f"{s.upper()} ({100 * best[s]:.0f} %)"
                                                         for s in order))
    return lines


def main(argv=None) -> int:
    args = _common.parse(_common.parser(PROG, __doc__, n=DEFAULT_N, strides=30), argv)
    name = _common.output_name("strategies", args, n=DEFAULT_N, strides=30)
    spec = SweepSpec(grid={"strategy": list(STRATEGIES), "k": np.linspace(*K, args.n),
                           "c": np.linspace(*C, args.n)},
                     base=Params.paper(), config=SimConfig(n_strides=args.strides),
                     chunk=args.chunk)
    return _common.run(PROG, args, name, spec, ("k", "c"),
                       lambda ds: f"{len(STRATEGIES)} strategies x k x c = {args.n} x {args.n} "
                                  f"({ds.survived.size} runs, {args.strides} strides, flat)",
                       summary, facet="strategy")


if __name__ == "__main__":
    sys.exit(main())
