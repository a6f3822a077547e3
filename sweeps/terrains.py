"""Stability and recovery on the paper's terrains: mu x k over flat, sunken, stairs, rough.

For every (mu, k) of an ``N x N`` grid (default 19 x 19; mu in [0, 0.3] s, k in
[2000, 20000] N/m; VSC, paper preset otherwise) the runner crosses each terrain of
docs/model.md#terrain: flat, sunken (a 50 mm pit for 16 <= x < 32 m), stairs down (150 mm steps at x = 10,
20, 30, 40 m), stairs up (100 mm steps at the same edges) and rough ground (20 mm, 16
seeds). The terrains form one zipped dimension ``case`` (coordinates ``terrain`` and
``seed``), so the rough ground's 16 seeds do not multiply the other terrains.

Runs have 50 strides: a stride covers 1.0 to 1.6 m at 2.8 m/s (shorter with a stiffer
leg), so the last stair edge, at 40 m, is met by stride 38 at the latest on this grid and
at least 10 strides follow it; the script checks this on the data (``change_stride``).

Printed: survival and convergence per terrain, and the recovery after each terrain
change (``change_max_err``, the largest apex error between that change and the next;
``change_recovery``, the strides until every apex stays within 1 %), at the paper's
operating point (on the grid when ``N - 1`` is divisible by 9) and over the grid.
Writes ``terrains.nc`` and ``terrains.png`` (one row of the stability map per terrain;
rough: fractions over the seeds) to ``--out``. Resumable like every sweep.

    python sweeps/terrains.py               # 19 x 19 x 20 cases = 7220 runs, 50 strides
    python sweeps/terrains.py --n 64        # finer (terrains-n64.*)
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

PROG = "terrains.py"
MU, K = (0.0, 0.3), (2000.0, 20000.0)
PAPER = dict(mu=0.1, k=6000.0)
STEPPED = ("sunken", "stairs-down", "stairs-up")
DEFAULT_N, DEFAULT_SEEDS = 19, 16


def cases(n_seeds: int) -> dict[str, list]:
    terrains = ["flat", *STEPPED] + ["rough"] * n_seeds
    seeds = [0] * (1 + len(STEPPED)) + list(range(n_seeds))
    return {"terrain": terrains, "seed": seeds}


def per_terrain(ds, name):
    """The result restricted to one terrain (its cases; a ``case`` dimension remains)."""
    return ds.isel(case=np.nonzero(ds.terrain.values == name)[0])


def summary(ds, n_strides: int) -> list[str]:
    mu, k = ds.mu.values, ds.k.values
    i0, j0 = int(np.argmin(abs(mu - PAPER["mu"]))), int(np.argmin(abs(k - PAPER["k"])))
    point = f"mu = {mu[i0]:.3g} s, k = {k[j0]:.0f} N/m"
    lines = []
    flat = per_terrain(ds, "flat").isel(case=0)
    flat_conv = flat.converged.transpose("mu", "k").values.astype(bool)
    head = []
    for name in ["flat", *STEPPED, "rough"]:
        sub = per_terrain(ds, name)
        if sub.sizes["case"] == 0:
            continue
        s = sub.survived.values.mean() * 100
        c = sub.converged.values.mean() * 100
        n_s = sub.sizes["case"]
        head.append(f"{name} {s:.0f}/{c:.0f}" + (f" (over {n_s} seeds)" if n_s > 1 else ""))
    lines.append("survived/converged % of the grid: " + ", ".join(head))
    # when does the last terrain change come?
    last = 0
    for name in STEPPED:
        sub = per_terrain(ds, name).isel(case=0)
        cs = np.where(sub.survived.values[..., None], sub.change_stride.values, -1)
        last = max(last, int(cs.max()))
    lines.append(f"last terrain change (over all surviving runs): stride {last} of {n_strides}, "
                 f"{n_strides - last} strides before the end"
                 + ("" if n_strides - last >= 10 else "  ** fewer than 10: use more --strides **"))
    lines.append(f"recovery at the paper operating point ({point}): per change, stride: "
                 "max |error| %, strides to recover within 1 %")
    for name in STEPPED:
        cell = per_terrain(ds, name).isel(case=0, mu=i0, k=j0)
        if not bool(cell.survived):
            lines.append(f"  {name}: failed ({str(cell.fail_reason.values)} at stride "
                         f"{int(cell.fail_stride)})")
            continue
        cs = cell.change_stride.values
        items = [f"{int(s)}: {100 * e:.1f} %, " + (f"{int(r)}" if r >= 0 else "never")
                 for s, e, r in zip(cs, cell.change_max_err.values, cell.change_recovery.values)
                 if s > 0]
        lines.append(f"  {name}: " + ("; ".join(items) if items else "no change met"))
    lines.append("over the grid points that converge on flat ground "
                 f"({flat_conv.sum()} of {flat_conv.size}):")
    for name in STEPPED:
        sub = per_terrain(ds, name).isel(case=0)
        surv = sub.survived.transpose("mu", "k").values.astype(bool) & flat_conv
        conv = sub.converged.transpose("mu", "k").values.astype(bool) & flat_conv
        rec = sub.change_recovery.transpose("mu", "k", "change").values
        err = sub.change_max_err.transpose("mu", "k", "change").values
        met = sub.change_stride.transpose("mu", "k", "change").values > 0
        sel = met & surv[..., None]
        n_ch = int(sel.sum())
        ok = sel & (rec >= 0)
        rec_txt = (f"median {np.median(rec[ok]):.0f}, max {rec[ok].max()} strides"
                   if ok.any() else "none recovered")
        lines.append(f"  {name}: survived {100 * surv.sum() / max(flat_conv.sum(), 1):.0f} %, "
                     f"converged again {100 * conv.sum() / max(flat_conv.sum(), 1):.0f} %; "
                     f"{n_ch} changes met, {100 * ok.sum() / max(n_ch, 1):.0f} % recovered "
                     f"within 1 % ({rec_txt}); max |error| after a change: median "
                     f"{100 * np.median(err[sel]) if n_ch else 0:.1f} %")
    rough = per_terrain(ds, "rough")
    if rough.sizes["case"]:
        p_s = rough.survived.mean("case").transpose("mu", "k").values
        p_c = rough.converged.mean("case").transpose("mu", "k").values
        lines.append(f"rough 20 mm: P(survive) at the paper point {p_s[i0, j0]:.2f}, "
                     f"P(converge) {p_c[i0, j0]:.2f}; P(survive) = 1 on "
                     f"{100 * (p_s == 1).mean():.0f} % of the grid "
                     f"({100 * (p_s[flat_conv] == 1).mean() if flat_conv.any() else 0:.0f} % of "
                     "the flat-converging points)")
    return lines


def main(argv=None) -> int:
    ap = _common.parser(PROG, __doc__, n=DEFAULT_N, strides=50, seeds=DEFAULT_SEEDS,
                        seeds_help="rough-ground seeds")
    args = _common.parse(ap, argv)
    name = _common.output_name("terrains", args, n=DEFAULT_N, seeds=DEFAULT_SEEDS, strides=50)
    spec = SweepSpec(grid={"mu": np.linspace(*MU, args.n), "k": np.linspace(*K, args.n)},
                     zip=cases(args.seeds), base=Params.paper(strategy="vsc"),
                     config=SimConfig(n_strides=args.strides), chunk=args.chunk)
    return _common.run(PROG, args, name, spec, ("mu", "k"),
                       lambda ds: f"mu x k = {args.n} x {args.n} over {ds.sizes['case']} "
                                  f"terrain cases ({ds.survived.size} runs, {args.strides} "
                                  "strides, VSC)",
                       lambda ds: summary(ds, args.strides), facet="terrain")


if __name__ == "__main__":
    sys.exit(main())
