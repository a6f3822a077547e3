"""The mean first-passage time of the HFC runner on stochastic ground, over mu x k, for
Gaussian ground changes of sigma = 10, 20 and 40 mm (docs/model.md#stochastic-ground; the chain on a
mesh grown by reachability, slipjax.analyses.mfpt at its default mesh settings).

For every (mu, k) on an N x N grid (VSC, the paper's preset otherwise) and every sigma:
the MFPT in strides from the flat-ground steady state, its log10, the metastable escape
rate, the tail mass, whether the runner never fails and whether the MFPT is resolved (not
a bound), the mesh's nodes, whether the steady state exists and is stable. Writes ``mfpt-sigma<MM>mm.nc`` and ``.png`` per sigma to
``--out`` and prints where the MFPT is largest at each sigma.

Each sigma's finished groups of configurations are kept in ``<name>.nc.partial/``: an
interrupted run resumes there; a finished result of the same arguments is loaded.

    python sweeps/mfpt.py              # 16 x 16, sigma 10, 20, 40 mm
    python sweeps/mfpt.py --n 8 --sigma 0.02
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import slipjax  # noqa: E402

slipjax.setup()  # float64, compile cache, a device per core, sweep flags (slipjax.setup)

import numpy as np  # noqa: E402

from slipjax import Params  # noqa: E402
from slipjax.analyses import mfpt as M  # noqa: E402
from slipjax.engine.store import partial_dir, write_netcdf  # noqa: E402


def parse(argv=None):
    ap = argparse.ArgumentParser(prog="mfpt.py", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=16, help="grid points per axis (default: 16)")
    ap.add_argument("--sigma", type=float, nargs="+", default=[0.01, 0.02, 0.04], metavar="M",
                    help="standard deviations of the ground change [m] (default: 0.01 0.02 0.04)")
    ap.add_argument("--mu", type=float, nargs=2, default=(0.0, 0.3), metavar=("LO", "HI"))
    ap.add_argument("--k", type=float, nargs=2, default=(2000.0, 20000.0), metavar=("LO", "HI"))
    ap.add_argument("--out", default="sweeps-out", help="output folder (default: sweeps-out/)")
    ap.add_argument("--overwrite", action="store_true", help="replace results of other arguments")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    if a.n < 2:
        ap.error("--n must be at least 2")
    return a


def main(argv=None):
    import xarray as xr

    from slipjax.plot import mfpt_figure

    a = parse(argv)
    axes = {"mu": np.linspace(a.mu[0], a.mu[1], a.n), "k": np.linspace(a.k[0], a.k[1], a.n)}
    mesh = np.meshgrid(*axes.values(), indexing="ij")
    params = Params.paper(mu=mesh[0].ravel(), k=mesh[1].ravel())
    os.makedirs(a.out, exist_ok=True)
    prev = None
    for sigma in sorted(a.sigma):
        try:
            ground = M.Ground("gauss", sigma).check()
        except ValueError as e:
            print(f"mfpt.py: error: --sigma: {e}", file=sys.stderr)
            return 2
        fp = M.map_fingerprint(params, ground, M.MeshSettings().check(ground), M.SimConfig())
        stem = f"mfpt-sigma{1000 * sigma:g}mm" + ("" if a.n == 16 else f"-n{a.n}")
        nc = os.path.join(a.out, stem + ".nc")
        t0 = time.perf_counter()
        ds = None
        if os.path.exists(nc) and not a.overwrite:
            ds = xr.load_dataset(nc)
            if ds.attrs.get("fingerprint") != fp:
                print(f"mfpt.py: error: {nc} holds the result of other arguments; use --overwrite",
                      file=sys.stderr)
                return 2
        loaded = ds is not None
        if ds is None:
            try:
                ds = M.mfpt_dataset(axes, params, ground, checkpoint=partial_dir(nc),
                                    overwrite=a.overwrite, progress=not a.no_progress)
            except ValueError as e:
                print(f"mfpt.py: error: {e}", file=sys.stderr)
                return 2
            except KeyboardInterrupt:
                print(f"mfpt.py: interrupted; finished groups are kept in {nc}.partial/", file=sys.stderr)
                return 130
            write_netcdf(ds, nc)
        wall = time.perf_counter() - t0
        png = mfpt_figure(ds, os.path.join(a.out, stem + ".png"))
        ok = ds.has_fixed_point.values
        fin = ok & np.isfinite(ds.mfpt.values) & ds.stable.values  # unstable: not validated
        lm = np.where(fin, ds.log10_mfpt.values, -np.inf)
        i, j = np.unravel_index(int(np.argmax(lm)), lm.shape)
        pi, pj = int(np.argmin(abs(axes["mu"] - 0.1))), int(np.argmin(abs(axes["k"] - 6000.0)))
        timing = "loaded" if loaded else f"{wall:.1f} s"
        res = ds.resolved.values
        print(f"mfpt.py: sigma {1000 * sigma:g} mm, {a.n} x {a.n} ({timing}): largest MFPT (stable) "
              f"{float(ds.mfpt.values[i, j]):.4g} strides{'' if res[i, j] else ' (a bound)'} at mu "
              f"{axes['mu'][i]:.3g} s, k {axes['k'][j]:.0f} N/m; nearest the paper's point (mu "
              f"{axes['mu'][pi]:.3g}, k {axes['k'][pj]:.0f}): {float(ds.mfpt.values[pi, pj]):.4g}; "
              f"{int(ok.sum())} of {ok.size} with a gait, {int(ds.stable.values.sum())} stable")
        nodes = ds.nodes.values[ok]
        print(f"  never fail: {int((ok & ds.never_fails.values).sum())}; not resolved (a lower bound): "
              f"{int((ok & ~res).sum())}; mesh nodes {int(nodes.min())}-{int(nodes.max())}, median "
              f"{int(np.median(nodes))}; largest tail mass {float(ds.tail_mass.values[ok].max()):.2g}")
        # the MFPT should fall as the ground gets rougher (compared with the previous sigma)
        if prev is not None and prev[0] < sigma:
            both = ok & prev[1].has_fixed_point.values & res & prev[1].resolved.values
            rises = int((both & (ds.log10_mfpt.values > prev[1].log10_mfpt.values)).sum())
            print(f"  MFPT above its value at sigma {1000 * prev[0]:g} mm at {rises} of {int(both.sum())} "
                  "configurations resolved at both")
        prev = (sigma, ds)
        print(f"wrote: {nc}, {png}" if not loaded else f"wrote: {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
