"""slipjax.analyses.mfpt: the chain on its reachable mesh against direct Monte Carlo, its refinement,
and its speed.

1. ``--table`` (default): for configurations and grounds from MFPT 20 to 1e5 (Gaussian and
   uniform; ``--case I`` runs one), the chain's MFPT from the flat-ground fixed point at
   the default mesh settings beside the Monte Carlo estimate (each case's runs x strides
   from the fixed point; censored-exponential estimate and 95 % interval), their ratio,
   the mesh's nodes and one-stride maps, and the seconds of each.
2. ``--refine``: the MFPT as the threshold is doubled and halved around its default,
   including grounds far beyond Monte Carlo's reach; the defaults are justified where
   halving changes the MFPT by less than 10 %. Also the quadrature of ``dh`` at twice its
   order (:data:`slipjax.analyses.mesh.DEFAULT_ORDERS`) and the spreading ('nearest' against
   'simplex'), each at the default threshold (``--refine-case I`` runs one row).
3. ``--map``: a 16 x 16 mu x k map at sigma 20 mm as a user runs it, ``slipjax mfpt`` in a
   fresh process without the compilation cache, timed; and its one-stride maps per
   configuration against the box grid's 4131 states x 26 maps.
4. ``--rates``: one-stride maps per second (the chain's work) against the sweep's strides
   per second (the main 64 x 64 sweep), measured in the same process.

5. ``--policy``: the MFPT-optimal per-stride action (:mod:`slipjax.analyses.policy`) at
   configurations, grounds and action sets (``--policy-case I`` runs one): the policy's
   chain beside Monte Carlo that runs the policy, the best constant action's chain and its
   Monte Carlo (from the same start), the fixed gain's chain, and the mesh's size; one
   case again at half the threshold.

Usage: python benchmarks/mfpt.py [--table [--case I]] [--refine [--refine-case I]] [--map] [--rates] [--policy [--policy-case I]]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from slipjax.engine.edge import setup

def scaled(m: float, r0: float) -> dict:
    """Params.paper() overrides for the paper's robot at mass ``m`` [kg] and leg length ``r0``
    [m], dynamically alike: the same relative stiffness k r0 / (m g), damping ratio
    c / (2 sqrt(k m)) and Froude number xd^2 / (g r0); heights in proportion to r0 and the
    gain mu to sqrt(r0 / g). A different robot, not the paper's moved by a symmetry (k, c
    and m scaled together leave the motion as it is)."""
    import math

    from slipjax.model.params import Params

    b = {k: float(v) for k, v in Params.paper()._asdict().items()}
    f = r0 / b["r0"]
    k = b["k"] * (m / b["m"]) / f
    c = b["c"] * math.sqrt(k * m / (b["k"] * b["m"]))
    v = b["xd_des"] * math.sqrt(f)
    return dict(m=m, r0=r0, k=k, c=c, mu=b["mu"] * math.sqrt(f), y_des=b["y_des"] * f, y0=b["y0"] * f, xd_des=v,
                vx0=b["vx0"] * math.sqrt(f))


CASES = [
    # name, Params.paper() overrides, ground (dist, scale), Monte Carlo runs x strides
    ("paper point", {}, ("gauss", 0.05), (2048, 1000)),
    ("paper point", {}, ("gauss", 0.04), (2048, 2000)),
    ("paper point", {}, ("gauss", 0.03), (4096, 4000)),
    ("paper point", {}, ("gauss", 0.027), (8192, 2500)),
    ("mu 0.2, k 12000", {"mu": 0.2, "k": 12000.0}, ("gauss", 0.05), (2048, 1000)),
    ("mu 0.05, k 6000", {"mu": 0.05}, ("gauss", 0.04), (2048, 2000)),
    ("m 40 kg, k 4000", {"m": 40.0, "k": 4000.0}, ("gauss", 0.04), (2048, 1000)),
    ("Ts measured", {"ts_mode": "measured"}, ("gauss", 0.045), (2048, 1000)),
    ("paper point", {}, ("uniform", 0.1), (2048, 1000)),
    ("paper point", {}, ("uniform", 0.08), (4096, 2000)),
    ("paper point", {}, ("uniform", 0.077), (4096, 2000)),
    ("paper point", {}, ("gauss", 0.026), (8192, 3000)),
    # near the noise below which the runner never fails: MFPTs of 2e5 and 2e6 strides
    ("paper point", {}, ("uniform", 0.076), (4096, 8000)),
    ("paper point", {}, ("uniform", 0.075), (4096, 24000)),
    # other robots and legs (2026-12-24): a 2 kg robot with a 0.25 m leg and an 80 kg one
    # with a 1 m leg (scaled), heavy damping, a stiff and a soft leg
    ("2 kg, r0 0.25", scaled(2.0, 0.25), ("gauss", 0.015), (2048, 1000)),
    ("2 kg, r0 0.25", scaled(2.0, 0.25), ("gauss", 0.01), (4096, 4000)),
    ("80 kg, r0 1", scaled(80.0, 1.0), ("gauss", 0.05), (2048, 2000)),
    ("c 60 N s/m", {"c": 60.0}, ("gauss", 0.05), (2048, 2000)),
    ("k 20000", {"k": 20000.0}, ("gauss", 0.03), (2048, 2000)),
    ("k 4500", {"k": 4500.0}, ("gauss", 0.05), (2048, 1000)),
    # unstable fixed points (spectral radius 1.74, 1.32, 1.2; meshed at half the threshold)
    ("mu 0.3, k 5000", {"mu": 0.3, "k": 5000.0}, ("gauss", 0.02), (2048, 1000)),
    ("mu 0.25, k 4000", {"mu": 0.25, "k": 4000.0}, ("gauss", 0.01), (2048, 1000)),
    ("40 kg, mu 0.3, k 12000", {"m": 40.0, "mu": 0.3, "k": 12000.0}, ("gauss", 0.01), (2048, 1000)),
    ("40 kg, mu 0.3, k 12000", {"m": 40.0, "mu": 0.3, "k": 12000.0}, ("gauss", 0.02), (2048, 1000)),
    # uniform ground on other robots and legs (2026-12-25)
    ("2 kg, r0 0.25", scaled(2.0, 0.25), ("uniform", 0.027), (4096, 2000)),
    ("80 kg, r0 1", scaled(80.0, 1.0), ("uniform", 0.106), (4096, 8000)),
    ("k 20000", {"k": 20000.0}, ("uniform", 0.064), (2048, 2000)),
    ("c 60 N s/m", {"c": 60.0}, ("uniform", 0.1), (4096, 6000)),
]


def _ground(dist, scale):
    return f"{'sigma' if dist == 'gauss' else 'a'} {1000 * scale:g} mm"


def table(cases=CASES):
    from slipjax.analyses import mfpt as M
    from slipjax.model.params import Params

    print(f"{'configuration':<17} {'ground':<13} {'chain':>10} {'MC':>10} {'MC 95 %':>21} {'chain/MC':>8} "
          f"{'MC hazard':>10} {'its 95 %':>21} {'chain/it':>8} {'nodes':>6} {'maps':>7} {'t chain':>8} {'t MC':>7}")
    for name, over, (dist, scale), (runs, strides) in cases:
        p = Params.paper(**over)
        g = M.Ground(dist, scale)
        t = time.perf_counter()
        mesh = M.markov_chain(p, g)
        r = M.solve(mesh)
        tc = time.perf_counter() - t
        t = time.perf_counter()
        mc = M.monte_carlo(p, g, runs, strides, seed=1)
        tm = time.perf_counter() - t
        flag = "" if r.resolved else " (bound)"
        print(f"{name:<17} {_ground(dist, scale):<13} {r.mfpt:10.4g} {mc.mfpt:10.4g} "
              f"{mc.ci[0]:10.4g}-{mc.ci[1]:<10.4g} {r.mfpt / mc.mfpt:8.3f} {mc.mfpt_hazard:10.4g} "
              f"{mc.ci_hazard[0]:10.4g}-{mc.ci_hazard[1]:<10.4g} {r.mfpt / mc.mfpt_hazard:8.3f} {r.nodes:6d} {mesh.maps:7d} "
              f"{tc:7.1f}s {tm:6.1f}s  {runs}x{strides}, {mc.failures} failures{flag}", flush=True)


REFINE = [
    ("paper point", {}, ("gauss", 0.05)),
    ("paper point", {}, ("gauss", 0.03)),
    ("paper point", {}, ("gauss", 0.02)),
    ("paper point", {}, ("gauss", 0.01)),
    ("mu 0.2, k 12000", {"mu": 0.2, "k": 12000.0}, ("gauss", 0.02)),
    ("mu 0.12, k 16400", {"mu": 0.12, "k": 16400.0}, ("gauss", 0.01)),
    ("paper point", {}, ("uniform", 0.08)),
    ("paper point", {}, ("uniform", 0.077)),
    ("paper point", {}, ("uniform", 0.075)),
    ("paper point", {}, ("uniform", 0.076)),
]


REFINE_MAX_NODES = 200_000
"""The refinement table's meshes may grow to this size (the default, 20000, holds the
default threshold's meshes, not all of the halved ones)."""


def refine(cases=REFINE):
    from slipjax.analyses import mesh as MS
    from slipjax.analyses import mfpt as M
    from slipjax.model.params import Params

    print("threshold x (2, 1, 1/2) of the default: MFPT [nodes]; change on halving; at the default "
          "threshold: the quadrature's order x 2 (of mesh.DEFAULT_ORDERS) [nodes] and its change, "
          "spreading 'simplex'")
    for name, over, (dist, scale) in cases:
        p = Params.paper(**over)
        g = M.Ground(dist, scale)
        t0 = MS.DEFAULT_THRESHOLDS[dist]
        out = []
        t = time.perf_counter()
        for f in (2.0, 1.0, 0.5):
            r = M.mfpt(p, g, M.MeshSettings(threshold=t0 * f, max_nodes=REFINE_MAX_NODES))
            out.append(r)
        o2 = M.mfpt(p, g, M.MeshSettings(order=2 * MS.DEFAULT_ORDERS[dist], max_nodes=REFINE_MAX_NODES))
        sx = M.mfpt(p, g, M.MeshSettings(spread="simplex", max_nodes=REFINE_MAX_NODES))
        cells = "  ".join(f"{r.mfpt:9.4g}{'' if r.resolved else '*'} [{r.nodes:5d}]" for r in out)
        change = out[2].mfpt / out[1].mfpt - 1 if np.isfinite(out[1].mfpt) else 0.0
        c_order = o2.mfpt / out[1].mfpt - 1 if np.isfinite(out[1].mfpt) else 0.0
        print(f"{name:<17} {_ground(dist, scale):<13} {t0:g}: {cells}  halving {100 * change:+6.1f} %  "
              f"order x 2 {o2.mfpt:9.4g}{'' if o2.resolved else '*'} [{o2.nodes:5d}] {100 * c_order:+6.1f} %  "
              f"simplex {sx.mfpt:9.4g}  ({time.perf_counter() - t:.0f} s)", flush=True)
    print("(* not resolved: a lower bound)")


def map16():
    env = dict(os.environ, SLIPJAX_CACHE="0")
    with tempfile.TemporaryDirectory() as out:
        argv = [sys.executable, "-m", "slipjax.cli", "mfpt", "--grid", "mu=0:0.3:16", "--grid",
                "k=2000:20000:16", "--sigma", "0.02", "--out", out, "--no-plot", "--no-progress"]
        t = time.perf_counter()
        done = subprocess.run(argv, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t
        print(done.stdout.strip() or done.stderr.strip())
        import xarray as xr

        ds = xr.load_dataset(os.path.join(out, "mfpt.nc"))
    nodes = ds.nodes.values[ds.has_fixed_point.values]
    per = (nodes * (ds.attrs["order"] + 1)).mean()
    print(f"16 x 16 at sigma 20 mm, fresh process, no compile cache: {wall:.1f} s (floor 240 s); "
          f"nodes per configuration {int(nodes.min())}-{int(nodes.max())} (median {int(np.median(nodes))}); "
          f"about {per:,.0f} one-stride maps per configuration against the box grid's 4131 x 26 = 107,406 "
          f"({107406 / per:.0f}x fewer)")


def rates(n_robots: int = 4096):
    from slipjax.analyses import mfpt as M
    from slipjax.model.params import Params
    from slipjax.analyses.sweep import SweepSpec, run_sweep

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
    spec = SweepSpec(grid={"mu": np.linspace(0, 0.3, 64), "k": np.linspace(2000, 20000, n_robots // 64)})
    run_sweep(spec)
    t = time.perf_counter()
    run_sweep(spec)
    t_sw = time.perf_counter() - t
    strides = n_robots * 30
    print(f"one-stride maps: {n / t_map:,.0f} /s ({n} in {t_map:.2f} s); sweep: {strides / t_sw:,.0f} "
          f"strides/s ({n_robots} configurations x 30 strides in {t_sw:.2f} s); ratio "
          f"{(n / t_map) / (strides / t_sw):.2f}")


POLICY_CASES = [
    # name, Params.paper() overrides, ground, (field, values), threshold (None: default), MC runs x strides
    ("paper point", {}, ("gauss", 0.05), ("mu", np.linspace(0, 0.3, 7)), None, (2048, 2000)),
    ("paper point", {}, ("gauss", 0.05), ("mu", np.linspace(0, 0.3, 7)), 0.25, (2048, 2000)),
    ("paper point", {}, ("gauss", 0.05), ("mu", np.linspace(0.05, 0.3, 6)), None, (2048, 2000)),
    ("paper point", {}, ("gauss", 0.04), ("mu", np.linspace(0, 0.3, 7)), None, (2048, 5000)),
    ("mu 0.2, k 12000", {"mu": 0.2, "k": 12000.0}, ("gauss", 0.05), ("mu", np.linspace(0, 0.3, 7)), None,
     (2048, 2000)),
    ("m 40 kg, k 4000", {"m": 40.0, "k": 4000.0}, ("gauss", 0.04), ("mu", np.linspace(0, 0.3, 7)), None,
     (2048, 2000)),
    ("paper point", {}, ("uniform", 0.1), ("mu", np.linspace(0, 0.3, 7)), None, (2048, 2000)),
    ("paper point", {}, ("gauss", 0.05), ("k", np.linspace(4000, 8000, 5)), None, (2048, 2000)),
]


def policy_table(cases=POLICY_CASES):
    from slipjax.analyses import mfpt as M
    from slipjax.analyses import policy as P
    from slipjax.model.params import Params

    print(f"{'configuration':<17} {'ground':<13} {'actions':<22} {'thr':>5} {'policy':>9} {'MC':>9} "
          f"{'MC 95 %':>19} {'ratio':>6} {'best const':>16} {'its MC':>8} {'fixed':>8} {'nodes':>6} "
          f"{'maps':>8} {'t':>6}")
    for name, over, (dist, scale), (field, values), thr, (runs, strides) in cases:
        p = Params.paper(**over)
        g = M.Ground(dist, scale)
        t = time.perf_counter()
        r = P.optimal_policy(p, g, P.Actions(field, values), M.MeshSettings(threshold=thr))
        tc = time.perf_counter() - t
        mc = P.monte_carlo(p, g, r, runs, strides, seed=1)
        b = r.best_constant
        mc_b = P.monte_carlo(p, g, r._replace(action=np.full(len(r.action), b)), runs, strides, seed=2)
        acts = f"{field} {values[0]:g}:{values[-1]:g}:{len(values)}"
        flag = "" if r.result.resolved else " (bound)"
        print(f"{name:<17} {_ground(dist, scale):<13} {acts:<22} {thr or 'dflt':>5} {r.result.mfpt:9.4g} "
              f"{mc.mfpt:9.4g} {mc.ci[0]:9.4g}-{mc.ci[1]:<9.4g} {r.result.mfpt / mc.mfpt:6.3f} "
              f"{values[b]:6.3g}: {r.constant[b]:8.4g} {mc_b.mfpt:8.4g} {r.fixed.mfpt:8.4g} {len(r.nodes):6d} "
              f"{r.maps:8d} {tc:5.0f}s  {runs}x{strides}{flag}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--case", type=int, nargs="+", default=None, help="rows of the table to run")
    ap.add_argument("--refine", action="store_true")
    ap.add_argument("--refine-case", type=int, nargs="+", default=None, dest="refine_case",
                    help="rows of the refinement table to run")
    ap.add_argument("--map", action="store_true")
    ap.add_argument("--rates", action="store_true")
    ap.add_argument("--policy", action="store_true")
    ap.add_argument("--policy-case", type=int, nargs="+", default=None, dest="policy_case",
                    help="rows of the policy table to run")
    a = ap.parse_args()
    if not (a.table or a.refine or a.refine_case is not None or a.map or a.rates or a.policy):
        a.table = True
    if a.map:  # first: its own fresh process
        map16()
    setup()
    if a.table:
        table(CASES if a.case is None else [CASES[i] for i in a.case])
    if a.refine or a.refine_case is not None:
        refine(REFINE if a.refine_case is None else [REFINE[i] for i in a.refine_case])
    if a.rates:
        rates()
    if a.policy:
        policy_table(POLICY_CASES if a.policy_case is None else [POLICY_CASES[i] for i in a.policy_case])


if __name__ == "__main__":
    main()
