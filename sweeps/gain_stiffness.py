"""Where does HFC converge? Foot-placement gain mu x leg stiffness k on flat ground, VSC.

The project's main sweep: ``N x N`` configurations (default 64 x 64 = 4096) with mu in
[0, 0.3] s and k in [2000, 20000] N/m, every other parameter at the paper preset
(docs/model.md#paper-preset: m = 23.6 kg, c = 10 N s/m, r0 = 0.74 m, 2.8 m/s, apex 0.84 m), 30 strides each.
Writes ``gain_stiffness.nc`` (NetCDF, see slipjax.analyses.sweep) and ``gain_stiffness.png`` (the
stability map) to ``--out`` and prints the stability region in numbers.

    python sweeps/gain_stiffness.py            # 64 x 64, a minute or so on 2 cores
    python sweeps/gain_stiffness.py --n 127    # finer (written as gain_stiffness-n127.*)

Resumable: stopped and started again with the same arguments, it continues from the
chunks already saved in ``OUT/<name>.nc.partial/``. With ``N - 1`` divisible by 9
(N = 19, 28, ..., 64, ..., 127) the paper's operating point (mu = 0.1 s, k = 6000 N/m)
lies on the grid; otherwise the nearest grid point is reported.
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

PROG = "gain_stiffness.py"
MU, K = (0.0, 0.3), (2000.0, 20000.0)
PAPER = dict(mu=0.1, k=6000.0)


runs = _common.runs  # contiguous runs of values where a mask holds, (first, last)


def fmt_runs(r, unit: str, fmt: str = "{:.3g}") -> str:
    if not r:
        return "none"
    return ", ".join(f"{fmt.format(a)}..{fmt.format(b)}" if a != b else fmt.format(a)
                     for a, b in r) + f" {unit}"


def largest_rectangle(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """The largest all-true axis-aligned block of a 2-D mask: (i0, i1, j0, j1), inclusive."""
    n_i, n_j = mask.shape
    heights = np.zeros(n_j, int)
    best, where = 0, None
    for i in range(n_i):
        heights = np.where(mask[i], heights + 1, 0)
        stack: list[int] = []
        for j in range(n_j + 1):
            h = heights[j] if j < n_j else 0
            while stack and heights[stack[-1]] >= h:
                top = stack.pop()
                left = stack[-1] + 1 if stack else 0
                area = heights[top] * (j - left)
                if area > best:
                    best, where = area, (i - heights[top] + 1, i, left, j - 1)
            stack.append(j)
    return where


def describe(ds) -> list[str]:
    """The stability region of a mu x k result, in a few lines of words and numbers."""
    mu, k = ds.mu.values, ds.k.values
    conv = ds.converged.transpose("mu", "k").values.astype(bool)
    surv = ds.survived.transpose("mu", "k").values.astype(bool)
    n = conv.size
    lines = [f"converged: {conv.sum()} of {n} configurations ({100 * conv.mean():.1f} %); "
             f"survived: {surv.sum()} ({100 * surv.mean():.1f} %)"]
    if not conv.any():
        return lines + ["no configuration converges"]
    lines.append(f"mu that converges for some k: {fmt_runs(runs(mu, conv.any(1)), 's')}; "
                 f"k that converges for some mu: {fmt_runs(runs(k, conv.any(0)), 'N/m', '{:.0f}')}")
    i0, j0 = int(np.argmin(abs(mu - PAPER["mu"]))), int(np.argmin(abs(k - PAPER["k"])))
    k_at = fmt_runs(runs(k, conv[i0]), "N/m", "{:.0f}")
    mu_at = fmt_runs(runs(mu, conv[:, j0]), "s")
    lines.append(f"at mu = {mu[i0]:.3g} s (paper 0.1): k converging {k_at}")
    lines.append(f"at k = {k[j0]:.0f} N/m (paper 6000): mu converging {mu_at}")
    # the smallest and largest mu that converge, per k, for a few k values
    picks = np.unique(np.linspace(0, len(k) - 1, 6).round().astype(int))
    parts = []
    for j in picks:
        r = runs(mu, conv[:, j])
        parts.append(f"k={k[j]:.0f}: " + (fmt_runs(r, "s") if r else "none"))
    lines.append("mu range by k: " + "; ".join(parts))
    rect = largest_rectangle(conv)
    if rect:
        a, b, c, d = rect
        lines.append("largest block where every configuration converges: "
                     f"mu {mu[a]:.3g}..{mu[b]:.3g} s "
                     f"x k {k[c]:.0f}..{k[d]:.0f} N/m ({(b - a + 1) * (d - c + 1)} configurations)")
    stc = ds.strides_to_converge.transpose("mu", "k").values
    lines.append(f"strides to converge where converged: median {np.median(stc[conv]):.0f}, "
                 f"range {stc[conv].min()}..{stc[conv].max()}"
                 + (f"; at the paper point {stc[i0, j0]}" if conv[i0, j0] else ""))
    reasons = ds.fail_reason.transpose("mu", "k").values
    fails = []  # where each failure reason, and survival without convergence, occur
    for r in sorted(set(reasons.ravel()) - {"ok"}, key=lambda r: -(reasons == r).sum()):
        m = reasons == r
        ii, jj = np.nonzero(m)
        fails.append(f"{r} {m.sum()} (mu {mu[ii].min():.3g}..{mu[ii].max():.3g} s, "
                     f"k {k[jj].min():.0f}..{k[jj].max():.0f} N/m)")
    nc = surv & ~conv
    if nc.any():
        ii, jj = np.nonzero(nc)
        lines.append(f"survived without converging: {nc.sum()} "
                     f"(mu {mu[ii].min():.3g}..{mu[ii].max():.3g} s, "
                     f"k {k[jj].min():.0f}..{k[jj].max():.0f} N/m)")
    if fails:
        lines.append("failed: " + "; ".join(fails))
    return lines


def main(argv=None) -> int:
    args = _common.parse(_common.parser(PROG, __doc__, n=64, strides=30), argv)
    name = _common.output_name("gain_stiffness", args, n=64)  # no suffix for --strides
    spec = SweepSpec(grid={"mu": np.linspace(*MU, args.n), "k": np.linspace(*K, args.n)},
                     base=Params.paper(strategy="vsc"), terrain="flat",
                     config=SimConfig(n_strides=args.strides), chunk=args.chunk)
    return _common.run(PROG, args, name, spec, ("mu", "k"),
                       lambda ds: f"mu x k = {args.n} x {args.n} on flat ground, VSC, "
                                  f"{args.strides} strides",
                       describe)


if __name__ == "__main__":
    sys.exit(main())
