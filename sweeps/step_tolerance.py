"""The largest single step down and up the HFC runner survives and recovers from, over mu x k.

For every (mu, k) on an N x N grid (flat ground, VSC, the paper's preset otherwise): 15
strides of steady running, one step of ground just after apex 15, 10 strides more; a step is
tolerated when every stride survives and the last 5 apexes are back within 1 % of the
targets (slipjax.analyses.robustness.step_tolerance, bisection to 1 mm, every configuration and both
directions in one batched round per bisection step, split over every core). Writes
``step_tolerance.nc`` (variables ``down``, ``up`` [m], ``down_refused``, ``up_refused``,
``steady``) and ``step_tolerance.png`` (both maps as a fraction of the leg length r0, the
paper's point marked) to ``--out``.

The warm-up and each finished bisection round are saved in ``step_tolerance.nc.partial/``
beside the result: an interrupted run resumes there when started again with the same
arguments. A result or partial result of other arguments is refused unless ``--overwrite``;
a finished result of the same arguments is loaded (and its figure drawn again).

    python sweeps/step_tolerance.py            # 32 x 32
    python sweeps/step_tolerance.py --n 64     # 64 x 64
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
from slipjax.engine import store  # noqa: E402
from slipjax.analyses.robustness import fingerprint, step_tolerance  # noqa: E402

WARMUP, RECOVER, RESOLUTION = 15, 10, 1e-3


def parse(argv=None):
    ap = argparse.ArgumentParser(prog="step_tolerance.py", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=32, help="grid points per axis (default: 32)")
    ap.add_argument("--mu", type=float, nargs=2, default=(0.0, 0.3), metavar=("LO", "HI"))
    ap.add_argument("--k", type=float, nargs=2, default=(2000.0, 20000.0), metavar=("LO", "HI"))
    ap.add_argument("--out", default="sweeps-out", help="output folder (default: sweeps-out/)")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace a result or partial result of other arguments")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    if a.n < 2:
        ap.error("--n must be at least 2")
    return a


def figure(ds, path: str):
    from slipjax.plot.common import inch_grid, save_figure  # first: selects the Agg backend

    import matplotlib.pyplot as plt

    r0 = float(ds.attrs["param_r0"])
    size = (11, 4.4)
    fig, axes = plt.subplots(1, 2, figsize=size, gridspec_kw=inch_grid(
        size, 1, 2, left=0.7, right=0.65, bottom=0.55, top=0.65, wgap=1.3))
    cmap = plt.get_cmap("viridis").with_extremes(bad="lightgrey")
    for ax, name, title in zip(axes, ("down", "up"), ("largest step down", "largest step up")):
        v = np.ma.masked_invalid(np.where(ds.steady.values, ds[name].values / r0, np.nan))
        im = ax.pcolormesh(ds.k.values, ds.mu.values, v, shading="nearest", cmap=cmap)
        ax.set_facecolor("lightgrey")
        ax.xaxis.set_major_locator(plt.MaxNLocator(5))
        ax.plot([6000.0], [0.1], marker="*", ms=15, mfc="white", mec="black", ls="none",
                label="paper (mu 0.1 s, k 6000 N/m)")
        ax.set_xlabel("leg stiffness k [N/m]")
        ax.set_ylabel("foot-placement gain mu [s]")
        ax.set_title(f"{title} / r0 (r0 = {r0:g} m)")
        fig.colorbar(im, ax=ax, label="step / r0")
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("HFC runner, VSC: the largest step survived and recovered from (within 1 % in 10 "
                 "strides) after 15 strides of steady running; grey: no steady running", fontsize=10)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _finished(nc: str, fp: str):
    """The result at ``nc`` if it is this search's (its fingerprint), None if there is none;
    raises ``ValueError`` if it is another's or unreadable."""
    import xarray as xr

    if not os.path.exists(nc):
        return None
    try:
        with xr.open_dataset(nc, engine="h5netcdf") as ds:
            ds = ds.load()
    except Exception as e:  # noqa: BLE001 - any unreadable file is refused the same way
        raise ValueError(f"{nc} exists but is not a readable result ({type(e).__name__}); "
                         "use --overwrite to replace it") from None
    if ds.attrs.get("fingerprint") != fp:
        raise ValueError(f"{nc} holds the result of other arguments; use --overwrite to replace it")
    return ds


def main(argv=None):
    from slipjax.engine.edge import import_while_compiling

    a = parse(argv)
    mu = np.linspace(a.mu[0], a.mu[1], a.n)
    k = np.linspace(a.k[0], a.k[1], a.n)
    M, K = np.meshgrid(mu, k, indexing="ij")
    base = Params.paper()
    params = base._replace(mu=M.ravel(), k=K.ravel())
    settings = dict(warmup=WARMUP, recover=RECOVER, resolution=RESOLUTION)
    fp = fingerprint(params, **settings)
    os.makedirs(a.out, exist_ok=True)
    stem = "step_tolerance" + ("" if a.n == 32 else f"-n{a.n}")
    nc = os.path.join(a.out, stem + ".nc")
    shape = M.shape
    t0 = time.perf_counter()
    try:
        ds = None if a.overwrite else _finished(nc, fp)
        loaded = ds is not None
        if ds is None:  # the dataset's, the writer's and the figure's imports beside XLA's compile
            with import_while_compiling("xarray"), import_while_compiling("h5netcdf"), \
                    import_while_compiling("slipjax.plot.common"):
                r = step_tolerance(params, **settings, checkpoint=store.partial_dir(nc), overwrite=a.overwrite,
                                   progress=not a.no_progress)
    except ValueError as e:
        print(f"step_tolerance.py: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"step_tolerance.py: {e or 'interrupted'}", file=sys.stderr)
        return 130
    wall = time.perf_counter() - t0
    if not loaded:
        import xarray as xr

        ds = xr.Dataset(
            {name: (("mu", "k"), np.asarray(getattr(r, name)).reshape(shape),
                    {"units": "m" if name != "steady" else "1"}) for name in r._fields},
            coords={"mu": ("mu", mu, {"units": "s"}), "k": ("k", k, {"units": "N/m"})},
            attrs={"title": "slipjax step tolerance", "warmup": WARMUP, "recover": RECOVER,
                   "resolution_m": RESOLUTION, "fingerprint": fp,
                   **{f"param_{n}": float(getattr(base, n)) for n in ("m", "c", "r0", "y_des", "xd_des")}})
        store.atomic_write(nc, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"), suffix=".nc")
    png = figure(ds, os.path.join(a.out, stem + ".png"))
    st = ds.steady.values
    d, u = ds.down.values, ds.up.values
    i, j = np.unravel_index(np.argmax(np.where(st, d, -1)), shape) if st.any() else (0, 0)
    iu, ju = np.unravel_index(np.argmax(np.where(st, u, -1)), shape) if st.any() else (0, 0)
    pi, pj = int(np.argmin(abs(mu - 0.1))), int(np.argmin(abs(k - 6000.0)))
    timing = "loaded the finished result" if loaded else f"{wall:.1f} s ({M.size / wall:.0f} configs/s)"
    print(f"step_tolerance.py: mu x k = {a.n} x {a.n}, {timing}")
    print(f"  steady running: {int(st.sum())} of {M.size}")
    print(f"  largest step down {d[i, j]:.3f} m at mu {mu[i]:.3g} s, k {k[j]:.0f} N/m; "
          f"largest step up {u[iu, ju]:.3f} m at mu {mu[iu]:.3g} s, k {k[ju]:.0f} N/m")
    print(f"  at the grid point nearest the paper's (mu {mu[pi]:.3g} s, k {k[pj]:.0f} N/m): "
          f"down {d[pi, pj]:.3f} m, up {u[pi, pj]:.3f} m")
    print(f"wrote: {nc}, {png}" if not loaded else f"wrote: {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
