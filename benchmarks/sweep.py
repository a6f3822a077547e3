"""slipjax.analyses.sweep against the tools a user would otherwise use, measured side by side.

1. 64 configurations (mu x k, flat ground, 30 strides) through the scipy oracle of the
   tests (DOP853, rtol 1e-10, events), one after the other, and through slipjax.analyses.sweep
   with its compilation done: seconds per trajectory, ratio, largest apex difference; and
   the same 64 through batched calls (a small batch runs one configuration per call by
   default, ``edge.ONE_SAMPLE_MAX``).
2. The diffrax peer (benchmarks/peer_diffrax.py: adaptive Tsit5 + PID controller,
   diffrax.Event with an optimistix root finder, one diffeqsolve per phase in a lax
   loop, vmapped) on 4096 configurations against slipjax.analyses.sweep on the same 4096, at
   matched accuracy: trajectories per second, compile time, ratio.
3. The same question as a 64 x 64 grid over mu 0.05-0.2, k 4000-8000 from a fresh
   process each: wall time including imports and compilation.
4. The main sweep (sweeps/gain_stiffness.py's grid: 64 x 64, mu 0-0.3, k 2000-20000)
   from a fresh process: wall time with imports and compilation, configurations/s,
   element-steps/s, peak memory (max RSS); and at 1, 2 and 4 forced host devices.

Usage: python benchmarks/sweep.py [--skip-peer] [--parts 1,2,3,4]
(needs the bench extra: pip install -e ".[bench]")
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import time
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

# Peak resident memory of this process. Linux keeps ru_maxrss across exec, so a child
# forked from a big parent would report the parent's size; VmHWM is the child's own.
PEAK_RSS = r"""
def peak_rss_mb():
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
"""

FRESH_SLIPJAX = PEAK_RSS + r"""
import time, json, resource, sys
t0 = time.perf_counter()
import jax
import slipjax.engine.edge
slipjax.engine.edge.setup(cache=False)  # as the CLI and the sweeps/ scripts do, no compile cache
import numpy as np
from slipjax.model.params import SimConfig
from slipjax.analyses.sweep import SweepSpec, run_sweep
mu0, mu1, k0, k1, n = {grid}
ds = run_sweep(SweepSpec(grid={{"mu": np.linspace(mu0, mu1, n), "k": np.linspace(k0, k1, n)}},
                         chunk={chunk}, config=SimConfig(dt={dt})), progress=False)
wall = time.perf_counter() - t0
steps = int(ds.stance_steps.sum())
per = (ds.stance_steps / np.maximum(ds.n_apex, 1)).values[ds.n_apex.values > 0]
print(json.dumps(dict(wall=wall, n=int(ds.survived.size), steps=steps,
                      per_stance_median=float(np.median(per)), per_stance_max=float(per.max()),
                      err_est_max=float(ds.err_est.max()), dt_min=float(ds.dt.min()),
                      dt_max=float(ds.dt.max()),
                      converged=float(ds.converged.mean()), survived=float(ds.survived.mean()),
                      devices=len(jax.devices()),
                      rss_mb=peak_rss_mb())))
"""

FRESH_PEER = PEAK_RSS + r"""
import time, json, resource, sys
t0 = time.perf_counter()
sys.path.insert(0, {bench!r}); sys.path.insert(0, {tests!r})
import numpy as np
import peer_diffrax
mu0, mu1, k0, k1, n = {grid}
M, K = np.meshgrid(np.linspace(mu0, mu1, n), np.linspace(k0, k1, n), indexing="ij")
y, status, c, r = peer_diffrax.run_peer(M.ravel(), K.ravel(), {tol}, {tol}, repeat=0)
print(json.dumps(dict(wall=time.perf_counter() - t0, n=int(M.size), rss_mb=peak_rss_mb())))
"""


def fresh(code: str, env=None) -> dict:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=env or dict(os.environ), cwd=str(ROOT), timeout=3600)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-3000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def part1():
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import oracle

    from slipjax.analyses.sweep import SweepSpec, run_sweep

    mu = np.linspace(0.05, 0.2, 8)
    k = np.linspace(4000, 8000, 8)
    spec = SweepSpec(grid={"mu": mu, "k": k}, chunk=64, records=True)
    t0 = time.perf_counter()
    run_sweep(spec, progress=False)
    first = time.perf_counter() - t0
    walls = []
    for _ in range(20):  # a 64-configuration sweep takes milliseconds: time it several times
        t0 = time.perf_counter()
        ds = run_sweep(spec, progress=False)
        walls.append(time.perf_counter() - t0)
    w_sj, w_med = min(walls), float(np.median(walls))
    t0 = time.perf_counter()
    diff = 0.0
    for i, m in enumerate(mu):
        for j, kk in enumerate(k):
            o = oracle.simulate(dict(oracle.PAPER, mu=float(m), k=float(kk)), oracle.FLAT, 30,
                                rtol=1e-10, atol=1e-10)
            diff = max(diff, float(np.max(np.abs(o["apex_y"] - ds.apex_y.values[i, j]))))
    w_or = time.perf_counter() - t0
    print("1. 64 configurations, flat, 30 strides")
    print(f"   scipy oracle (DOP853, rtol 1e-10, one by one): {w_or / 64 * 1e3:9.2f} ms/trajectory")
    print(f"   slipjax.analyses.sweep (compiled; first call {first:.1f} s): {w_sj / 64 * 1e3:9.3f} ms/trajectory "
          f"(best of 20 calls of run_sweep; median {w_med / 64 * 1e3:.3f}) on {len(jax.devices())} device(s)")
    print(f"   ratio {w_or / w_sj:,.0f}x at the best, {w_or / w_med:,.0f}x at the median (floor 1000x, "
          f"aim 3000x); largest apex-height difference {diff:.2e} m (floor 1e-6 m)")
    # the same 64 through batched calls (a process whose small batches ran that program;
    # by default a batch of at most edge.ONE_SAMPLE_MAX configurations runs one per call)
    from _timing import timed  # best-of-N wall time (this folder is on sys.path)
    from slipjax.engine import edge

    saved, edge.ONE_SAMPLE_MAX = edge.ONE_SAMPLE_MAX, 0
    try:
        run_sweep(spec, progress=False)
        _, w_b = timed(lambda: run_sweep(spec, progress=False), repeat=20)
    finally:
        edge.ONE_SAMPLE_MAX = saved
    print(f"   through batched calls instead (compiled): {w_b / 64 * 1e3:9.3f} ms/trajectory, "
          f"ratio {w_or / w_b:,.0f}x")
    print(f"RESULT oracle.ratio_best={w_or / w_sj:.6g}")  # machine-readable (benchmarks/performance.py)
    print(f"RESULT oracle.ratio_batched={w_or / w_b:.6g}")
    print(f"RESULT oracle.ratio_median={w_or / w_med:.6g}")
    print(f"RESULT oracle.ms_per_trajectory={w_sj / 64 * 1e3:.6g}")


def part2(peer_tol: float):
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import peer_diffrax
    from _timing import timed  # best-of-N wall time (this folder is on sys.path)

    from slipjax.analyses.sweep import SweepSpec, run_sweep

    rng = np.random.default_rng(0)
    n = 4096
    mu, k = rng.uniform(0.05, 0.2, n), rng.uniform(4000, 8000, n)
    y_peer, status, c_peer, r_peer = peer_diffrax.run_peer(mu, k, peer_tol, peer_tol)
    spec = SweepSpec(grid={}, zip={"mu": mu, "k": k}, chunk=4096, records=True)
    t0 = time.perf_counter()
    run_sweep(spec, progress=False)
    c_sj = time.perf_counter() - t0
    ds, best = timed(lambda: run_sweep(spec, progress=False), repeat=3)
    y_sj = ds.apex_y.values
    ok = (np.asarray(status) == 0) & ds.survived.values
    diff = float(np.max(np.abs(y_sj[ok] - y_peer[ok])))
    print(f"2. 4096 configurations (mu 0.05-0.2, k 4000-8000), 30 strides; peer rtol = atol = {peer_tol:g}")
    print(f"   diffrax peer:  {n / r_peer:9,.0f} trajectories/s, compile {c_peer:.1f} s")
    print(f"   slipjax.analyses.sweep: {n / best:9,.0f} trajectories/s on {len(jax.devices())} device(s) (one per core), "
          f"first call (compile + run) {c_sj:.1f} s")
    one = SweepSpec(grid={}, zip={"mu": mu, "k": k}, chunk=4096, records=True, devices=1)
    run_sweep(one, progress=False)
    _, best1 = timed(lambda: run_sweep(one, progress=False), repeat=3)
    print(f"   slipjax.analyses.sweep on 1 device: {n / best1:9,.0f} trajectories/s")
    print(f"   ratio {r_peer / best:.1f}x (1 device: {r_peer / best1:.1f}x; floor 10x one device each, aim 20x); largest apex "
          f"difference between them {diff:.2e} m")
    print(f"RESULT peer.peer_traj_s={n / r_peer:.6g}")  # machine-readable (benchmarks/performance.py)
    print(f"RESULT peer.slipjax_traj_s={n / best:.6g}")
    print(f"RESULT peer.devices={len(jax.devices())}")
    print(f"RESULT peer.slipjax_1device_traj_s={n / best1:.6g}")
    print(f"RESULT peer.ratio={r_peer / best:.6g}")
    print(f"RESULT peer.ratio_1device={r_peer / best1:.6g}")


def part3(peer_tol: float):
    grid = "0.05, 0.2, 4000.0, 8000.0, 64"
    sj = fresh(FRESH_SLIPJAX.format(grid=grid, chunk=4096, dt=None))
    pr = fresh(FRESH_PEER.format(grid=grid, tol=peer_tol, bench=str(ROOT / "benchmarks"),
                                 tests=str(ROOT / "tests")))
    from slipjax.engine.devices import SWEEP_FLAGS

    prk = fresh(FRESH_PEER.format(grid=grid, tol=peer_tol, bench=str(ROOT / "benchmarks"),
                                  tests=str(ROOT / "tests")), env=dict(os.environ, XLA_FLAGS=" ".join(SWEEP_FLAGS)))
    one = fresh(FRESH_SLIPJAX.format(grid=grid, chunk=4096, dt=None),
                env=dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1"))
    # the command a user runs (its imports, the dataset written to disk included)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(pathlib.Path(sys.executable).with_name("slipjax")), "sweep", "--grid", "mu=0.05:0.2:64",
               "--grid", "k=4000:8000:64", "--no-plot", "--no-progress", "--out", os.path.join(tmp, "r.nc")]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, timeout=3600,
                           env=dict(os.environ, SLIPJAX_CACHE="0"))
        cli = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-3000:])
    print("3. 64 x 64 grid, mu 0.05-0.2, k 4000-8000, fresh process each (imports + compile + run)")
    print(f"   SLIPJAX_CACHE=0 slipjax sweep --grid mu=0.05:0.2:64 --grid k=4000:8000:64 --no-plot: "
          f"{cli:.1f} s, ratio to the peer {pr['wall'] / cli:.1f}x (floor 3x)")
    print(f"   slipjax {sj['wall']:.1f} s ({sj['devices']} devices; {one['wall']:.1f} s on 1), diffrax peer "
          f"{pr['wall']:.1f} s: ratio {pr['wall'] / sj['wall']:.1f}x (1 device: {pr['wall'] / one['wall']:.1f}x; "
          "floor 3x)")
    print(f"   the peer with slipjax's sweep flags ({' '.join(SWEEP_FLAGS)}): {prk['wall']:.1f} s, "
          f"ratio {prk['wall'] / sj['wall']:.1f}x")
    print(f"RESULT fresh_sweep.cli_s={cli:.6g}")  # machine-readable (benchmarks/performance.py)
    print(f"RESULT fresh_sweep.peer_s={pr['wall']:.6g}")
    print(f"RESULT fresh_sweep.ratio_cli={pr['wall'] / cli:.6g}")


def part4():
    grid = "0.0, 0.3, 2000.0, 20000.0, 64"
    print("4. main sweep, 64 x 64 (mu 0-0.3, k 2000-20000), fresh process (imports + compile + run)")
    for ndev in (1, 2, 4):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={ndev}")
        for dt in (None, 5e-3):
            r = fresh(FRESH_SLIPJAX.format(grid=grid, chunk=4096, dt=dt), env=env)
            what = "tol 1e-6" if dt is None else "forced dt 5e-3 (the old default)"
            print(f"   {r['devices']} device(s), {what}: wall {r['wall']:.2f} s, {r['n'] / r['wall']:,.0f} "
                  f"configs/s, {r['steps'] / r['wall']:.3e} element-steps/s, peak RSS {r['rss_mb']:.0f} MB, "
                  f"converged {r['converged']:.1%}, survived {r['survived']:.1%}; steps per stance median "
                  f"{r['per_stance_median']:.0f}, max {r['per_stance_max']:.0f} (the companion run adds half); "
                  f"dt {r['dt_min']:.2e}-{r['dt_max']:.2e} s, largest err_est {r['err_est_max']:.2e}")
    print("   forced host devices share this machine's 2 cores")


def main():
    import slipjax.engine.edge

    # as the CLI and the sweeps/ scripts do (parts 1, 2; the diffrax peer of part 2 runs with
    # the sweep flags as well), without the compilation cache: compiles are timed
    slipjax.engine.edge.setup(cache=False)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="1,2,3,4")
    ap.add_argument("--peer-tol", type=float, default=1e-8,
                    help="peer rtol = atol; 1e-8 gives 1.8e-7 m against the oracle (peer_diffrax.py)")
    a = ap.parse_args()
    parts = {int(x) for x in a.parts.split(",")}
    if 1 in parts:
        part1()
    if 2 in parts:
        part2(a.peer_tol)
    if 3 in parts:
        part3(a.peer_tol)
    if 4 in parts:
        part4()


if __name__ == "__main__":
    main()
