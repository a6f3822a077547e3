"""slipjax.mfpt: Byl & Tedrake's Markov chain against direct Monte Carlo, and its speed.

1. ``--table`` (default): for a few configurations and grounds, the chain's MFPT from the
   flat-ground fixed point (default grid and quadrature) beside the Monte Carlo estimate
   (``--runs`` runs x ``--strides`` strides from the fixed point; censored-exponential
   estimate and 95 % interval), their ratio, and the seconds of each. This is README's
   agreement table.
2. ``--convergence``: the chain's MFPT at the paper's point as the grid, the quadrature
   and the box margin are refined (README's convergence table).
3. ``--rates``: one-stride maps per second (the chain's work) against the sweep's strides
   per second (a 30-stride sweep of the same robots), measured in the same process.

Usage: python benchmarks/mfpt.py [--table] [--convergence] [--rates] [--runs 4096] [--strides 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from slipjax.edge import setup

CASES = [
    # name, Params.paper() overrides, ground (dist, scale)
    ("paper point", {}, ("gauss", 0.05)),
    ("paper point", {}, ("gauss", 0.04)),
    ("paper point", {}, ("uniform", 0.08)),
    ("mu 0.2, k 12000", {"mu": 0.2, "k": 12000.0}, ("gauss", 0.05)),
    ("mu 0.05, k 6000", {"mu": 0.05}, ("gauss", 0.04)),
    ("m 40 kg, k 4000", {"m": 40.0, "k": 4000.0}, ("gauss", 0.04)),
    ("Ts measured", {"ts_mode": "measured"}, ("gauss", 0.045)),
]


def table(runs: int, strides: int, cases=CASES):
    from slipjax import mfpt as M
    from slipjax.params import Params

    print(f"{'configuration':<18} {'ground':<15} {'chain':>9} {'MC':>9} {'MC 95 %':>17} "
          f"{'chain/MC':>8} {'t chain':>8} {'t MC':>7}")
    rows = []
    for name, over, (dist, scale) in cases:
        p = Params.paper(**over)
        g = M.Ground(dist, scale)
        t = time.perf_counter()
        r = M.mfpt(p, g)
        tc = time.perf_counter() - t
        t = time.perf_counter()
        mc = M.monte_carlo(p, g, runs, strides, seed=1)
        tm = time.perf_counter() - t
        gtxt = f"{'sigma' if dist == 'gauss' else 'a'} {1000 * scale:.0f} mm"
        print(f"{name:<18} {gtxt:<15} {r.mfpt:9.1f} {mc.mfpt:9.1f} {mc.ci[0]:8.1f}-{mc.ci[1]:<8.1f} "
              f"{r.mfpt / mc.mfpt:8.3f} {tc:7.1f}s {tm:6.1f}s", flush=True)
        rows.append((name, gtxt, r.mfpt, mc.mfpt, mc.ci))
    return rows


def convergence():
    from slipjax import mfpt as M
    from slipjax.params import Params

    p = Params.paper()
    for scale in (0.05, 0.04):
        g = M.Ground("gauss", scale)
        print(f"sigma {1000 * scale:.0f} mm: grid, order, margin -> MFPT (N states, seconds)")
        for grid, order, margin in [((15, 11, 7, 1), 12, 0.1), ((25, 15, 9, 1), 6, 0.1),
                                    ((25, 15, 9, 1), 12, 0.1), ((25, 15, 9, 1), 24, 0.1),
                                    ((25, 15, 9, 1), 12, 0.25), ((25, 15, 9, 3), 12, 0.1),
                                    ((35, 21, 13, 1), 12, 0.1), ((49, 25, 15, 1), 12, 0.1)]:
            t = time.perf_counter()
            ch = M.markov_chain(p, g, grid, order, margin=margin)
            r = M.solve(ch)
            print(f"  {str(grid):<16} {order:3d} {margin:5.2f} -> {r.mfpt:8.1f}  "
                  f"({ch.Q.shape[0]} states, escaped {r.escaped:.1e}, {time.perf_counter() - t:.1f} s)",
                  flush=True)


def rates(n_robots: int = 4096):
    from slipjax import mfpt as M
    from slipjax.params import Params
    from slipjax.sweep import SweepSpec, run_sweep

    p = Params.paper()
    z = M.fixed_point(p, M.SimConfig(), False)
    rng = np.random.default_rng(0)
    n = 1 << 17
    zz = np.broadcast_to(z, (n, len(z))) * (1 + 0.02 * rng.standard_normal((n, len(z))))
    dh = 0.03 * rng.standard_normal(n)
    M.one_stride(p, zz[:4096], dh[:4096])
    t = time.perf_counter()
    M.one_stride(p, zz, dh)
    t_map = time.perf_counter() - t
    # the main sweep's 64 x 64 (a small sweep would time its per-call overheads)
    spec = SweepSpec(grid={"mu": np.linspace(0, 0.3, 64), "k": np.linspace(2000, 20000, n_robots // 64)})
    run_sweep(spec)
    t = time.perf_counter()
    run_sweep(spec)
    t_sw = time.perf_counter() - t
    strides = n_robots * 30
    print(f"one-stride maps: {n / t_map:,.0f} /s ({n} in {t_map:.2f} s); sweep: {strides / t_sw:,.0f} "
          f"strides/s ({n_robots} configurations x 30 strides in {t_sw:.2f} s); ratio "
          f"{(n / t_map) / (strides / t_sw):.2f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--convergence", action="store_true")
    ap.add_argument("--rates", action="store_true")
    ap.add_argument("--runs", type=int, default=4096)
    ap.add_argument("--strides", type=int, default=2000)
    a = ap.parse_args()
    setup()
    if not (a.table or a.convergence or a.rates):
        a.table = True
    if a.table:
        table(a.runs, a.strides)
    if a.convergence:
        convergence()
    if a.rates:
        rates()


if __name__ == "__main__":
    main()
