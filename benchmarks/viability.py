"""slipjax.analyses.viability on vibly's SLIP demo grid, against vibly's anchor and the scipy oracle.

vibly (Heim & Sproewitz 2019) computes its SLIP demo transition map (180 normalised apex
heights s in linspace(0.1, 1, 181)[:-1] x 161 angles of attack from -10 to 70 degrees =
28,980 strides; m 80 kg, k 8200 N/m, r0 1 m, apex 0.85 m at 5.5 m/s) with scipy
solve_ivp per cell, numba and a process pool in 88.5 s on this machine's 2 cores (the
issue's anchor: vibly is not installable here).

1. The compiled transition map (a warm process: the second and later calls of
   ``slipjax.analyses.viability.transition_map``), best and median of ``--repeat`` calls, and the
   kernel iteration: seconds and the ratio to the 88.5 s anchor (floor 1/1000, 0.089 s; aim 1/2000).
2. The whole ``slipjax viability`` command on that grid in a fresh process, with the
   compilation cache off (cold) and on (warm cache): wall seconds (floor 5 s).
3. ``--oracle``: the same transition map from the test oracle (tests/oracle.py, DOP853 at
   rtol 1e-12 with events; in a process pool over the cores), then the kernel and measure
   from it: pairs whose failure or landing bin differ, and whether S_V, S_M and Q_V equal
   slipjax's. The oracle's map is cached in ``--cache`` (an .npz).

Usage: python benchmarks/viability.py [--repeat 5] [--parts 1,2] [--oracle]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

VIBLY_SECONDS = 88.5
N_S, N_A = 180, 161
A_LO, A_HI = -10.0, 70.0  # degrees
SETS = dict(m=80.0, k=8200.0, r0=1.0, c=0.0, y0=0.85, vx0=5.5)


def grids():
    import numpy as np

    return np.linspace(0.1, 1, N_S + 1)[:-1], np.deg2rad(np.linspace(A_LO, A_HI, N_A))


def passive():
    from slipjax import Params

    return Params.paper(controller="fixed", strategy="none", **SETS)


def command(out: str) -> list[str]:
    import numpy as np

    a = np.deg2rad([A_LO, A_HI])
    cmd = [sys.executable, "-m", "slipjax.cli", "viability", "--state", f"s=0.1:0.995:{N_S}",
           "--action", f"theta_td={float(a[0])!r}:{float(a[1])!r}:{N_A}", "--controller", "fixed",
           "--out", out, "--overwrite", "--no-progress"]
    for k, v in SETS.items():
        cmd += ["--set", f"{k}={v:g}"]
    return cmd


def part_compiled(repeat: int):
    import numpy as np

    from slipjax.analyses.viability import kernel, transition_map

    s, a = grids()
    p = passive()
    t0 = time.perf_counter()
    ds = transition_map({"s": s}, {"theta_td": a}, p)
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        ds = transition_map({"s": s}, {"theta_td": a}, p)
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    k = kernel(ds)
    t_kernel = time.perf_counter() - t0
    best, med = min(times), float(np.median(times))
    print(f"1. compiled transition map, {N_S} x {N_A} = {N_S * N_A} strides: best {best:.3f} s, "
          f"median {med:.3f} s of {repeat} (first call with compile {first:.1f} s); "
          f"{N_S * N_A / best:.0f} strides/s")
    print(f"   vs vibly's {VIBLY_SECONDS} s: 1/{VIBLY_SECONDS / best:.0f} (best), "
          f"1/{VIBLY_SECONDS / med:.0f} (median); floor 1/1000 = {VIBLY_SECONDS / 1000:.3f} s")
    print(f"RESULT vibly.best_s={best:.6g}")  # machine-readable (benchmarks/performance.py)
    print(f"RESULT vibly.ratio_best={VIBLY_SECONDS / best:.6g}")
    print(f"RESULT vibly.ratio_median={VIBLY_SECONDS / med:.6g}")
    print(f"   kernel iteration: {t_kernel * 1e3:.1f} ms ({k.attrs['kernel_iterations']} iterations); "
          f"kernel {100 * float(k.S_V.mean()):.1f} % of the states, viable pairs "
          f"{100 * float(k.Q_V.mean()):.1f} %; largest estimated apex error "
          f"{float(k.err_est.max()):.2g}")
    return k


def part_fresh():
    import tempfile

    for label, env_cache in (("cold (no compilation cache)", "0"), ("warm compilation cache", None)):
        with tempfile.TemporaryDirectory() as d:
            env = dict(os.environ)
            if env_cache is not None:
                env["SLIPJAX_CACHE"] = env_cache
            else:  # fill the cache first, then time the second run
                env.pop("SLIPJAX_CACHE", None)
                subprocess.run(command(d), env=env, check=True, capture_output=True)
            t0 = time.perf_counter()
            r = subprocess.run(command(d), env=env, capture_output=True, text=True)
            dt = time.perf_counter() - t0
            if r.returncode != 0:
                print(r.stdout, r.stderr)
                raise SystemExit("the command failed")
        print(f"2. 'slipjax viability' on vibly's grid, fresh process, {label}: {dt:.1f} s "
              f"(floor 5 s)")
        print(f"RESULT viability.fresh_{'cold' if env_cache else 'warm'}_s={dt:.6g}")  # performance.py


def _oracle_cell(args):
    from conftest import oracle_run
    from slipjax import terrain
    from slipjax.analyses.viability import apex_of_s

    p, s, a = args
    y, vx = apex_of_s(p, s)
    o = oracle_run(p._replace(y0=float(y), vx0=float(vx), theta_td=float(a)), terrain.flat(), 1)
    return o["status"], o["apex_y"][1] - o["apex_href"][1], o["apex_vx"][1]


def part_oracle(k, cache: str):
    import itertools
    from multiprocessing import Pool

    import numpy as np

    from slipjax.analyses import viability as V

    s, a = grids()
    p = passive()
    if os.path.exists(cache):
        z = np.load(cache, allow_pickle=False)
        status, y, vx = z["status"], z["y"], z["vx"]
    else:
        t0 = time.perf_counter()
        cells = [(p, si, ai) for si, ai in itertools.product(s, a)]
        with Pool(os.cpu_count()) as pool:
            res = pool.map(_oracle_cell, cells, chunksize=64)
        status = np.asarray([r[0] for r in res]).reshape(N_S, N_A)
        y = np.asarray([r[1] for r in res]).reshape(N_S, N_A)
        vx = np.asarray([r[2] for r in res]).reshape(N_S, N_A)
        np.savez(cache, status=status, y=y, vx=vx)
        print(f"   (oracle: {len(cells)} strides in {time.perf_counter() - t0:.0f} s)")
    failed = status != "ok"
    s_next = V.s_of_apex(p, np.where(failed, 1.0, y), np.where(failed, 1.0, vx))
    q_map = np.where(failed, -1, np.digitize(s_next, s))
    q_v, s_v, _ = V.viable_pairs(q_map, failed, 1)
    s_m, q_m = V.measure(q_v, q_map, 1)
    ok = ~failed
    same_fate = (failed == k.Q_F.values) & (status == k.fail_reason.values)
    both = ok & ~k.Q_F.values
    dy = np.abs(y - k.y_next.values)[both].max()
    dv = np.abs(vx - k.vx_next.values)[both].max()
    print(f"3. oracle map: {int((~same_fate).sum())} of {N_S * N_A} pairs differ in failure or "
          f"reason; {int((q_map != k.Q_map.values).sum())} in their landing bin; next apex "
          f"within {max(dy, dv):.2g} (m, m/s)")
    print(f"   kernel from the oracle's map: S_V {'equal' if np.array_equal(s_v, k.S_V.values) else 'DIFFERS'}"
          f", Q_V {'equal' if np.array_equal(q_v, k.Q_V.values) else 'DIFFERS'} "
          f"({int((q_v != k.Q_V.values).sum())} pairs), S_M largest difference "
          f"{np.abs(s_m - k.S_M.values).max():.3g}, Q_M {np.abs(q_m - k.Q_M.values).max():.3g}")
    lo, hi = s[s_v].min(), s[s_v].max()
    print(f"   kernel bounds: oracle s {lo:.4g}-{hi:.4g}; slipjax {V.kernel_bounds(k)['s']}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--parts", default="1,2")
    ap.add_argument("--oracle", action="store_true", help="also compare with the scipy oracle (part 3)")
    ap.add_argument("--cache", default=str(ROOT / "benchmarks" / ".vibly_grid_oracle.npz"))
    a = ap.parse_args(argv)
    parts = {int(x) for x in a.parts.split(",") if x}
    import slipjax.engine.edge

    slipjax.engine.edge.setup()
    k = part_compiled(a.repeat) if (1 in parts or a.oracle) else None
    if 2 in parts:
        part_fresh()
    if a.oracle:
        part_oracle(k, a.cache)


if __name__ == "__main__":
    main()
