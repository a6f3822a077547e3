"""Three robustness measures of the HFC runner over mu x k, side by side, and how they rank.

For every (mu, k) on an N x N grid (flat ground, VSC, the paper's preset otherwise):

- the gait sensitivity norm (Hobbelen & Wisse 2007; ``slipjax.analyses.stability.gait_sensitivity_batch``):
  the H2 norm [1/m] from a ground-height disturbance to the apex-height and speed errors,
  at the period-1 fixed point (smaller: less sensitive);
- the largest single step down and up survived and recovered from after steady running
  (``slipjax.analyses.robustness.step_tolerance``, to 1 mm) [m];
- survival on rough ground (docs/model.md#terrain ``rough``, amplitude ``--amplitude``, ``--seeds``
  profiles, 30 strides): the fraction of seeds that survive (a ``slipjax.analyses.sweep`` run).

It prints the Spearman rank correlation of every pair of measures over the cells where
all exist (Hobbelen & Wisse report the norm predicting disturbance rejection with 93 %
correlation: here a good predictor has a strongly negative correlation with the step
tolerance and the survival), and the paper's point (mu 0.1 s, k 6000 N/m) against the
grid. Writes ``robustness.nc`` (variables ``gsn``, ``gsn_exists``, ``step_down``,
``step_up``, ``steady``, ``p_survive``) and ``robustness.png`` (the maps) to ``--out``.

    python sweeps/robustness.py              # 16 x 16, A = 80 mm, 16 seeds
    python sweeps/robustness.py --n 24 --amplitude 0.06
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import slipjax  # noqa: E402

slipjax.setup()  # float64, compile cache, a device per core, sweep flags (slipjax.setup)

import numpy as np  # noqa: E402

from slipjax import Params, SimConfig  # noqa: E402
from slipjax.engine import store  # noqa: E402
from slipjax.analyses.robustness import step_tolerance  # noqa: E402
from slipjax.results.stats import spearman  # noqa: E402
from slipjax.analyses.stability import gait_sensitivity_batch  # noqa: E402
from slipjax.analyses.sweep import SweepSpec, run_sweep  # noqa: E402

MEASURES = {  # name: (label, unit, better when larger)
    "gsn": ("gait sensitivity norm", "1/m", False),
    "step_down": ("largest step down", "m", True),
    "step_up": ("largest step up", "m", True),
    "p_survive": ("P(survive) on rough ground", "1", True),
}
PAPER = (0.1, 6000.0)


def parse(argv=None):
    ap = argparse.ArgumentParser(prog="robustness.py", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=16, help="grid points per axis (default: 16)")
    ap.add_argument("--mu", type=float, nargs=2, default=(0.0, 0.3), metavar=("LO", "HI"))
    ap.add_argument("--k", type=float, nargs=2, default=(2000.0, 20000.0), metavar=("LO", "HI"))
    ap.add_argument("--amplitude", type=float, default=0.08, help="rough-ground amplitude [m] (0.08)")
    ap.add_argument("--seeds", type=int, default=16, help="rough-ground profiles per cell (16)")
    ap.add_argument("--out", default="sweeps-out", help="output folder (default: sweeps-out/)")
    ap.add_argument("--overwrite", action="store_true", help="recompute a finished result")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    a = ap.parse_args(argv)
    if a.n < 2 or a.seeds < 1 or not 0 < a.amplitude <= 1:
        ap.error("need --n >= 2, --seeds >= 1 and 0 < --amplitude <= 1 m")
    return a


def correlations(ds) -> tuple[list[str], np.ndarray]:
    """Spearman rank correlations of every pair of measures over the cells where all exist."""
    names = list(MEASURES)
    valid = ds.gsn_exists.values & ds.steady.values
    cols = {n: ds[n].values[valid] for n in names}
    rho = np.array([[spearman(cols[a], cols[b]) for b in names] for a in names])
    lines = [f"Spearman rank correlations over the {int(valid.sum())} cells with a stable gait "
             "(fixed point and steady running):",
             "  " + " " * 28 + "".join(f"{n:>11}" for n in names)]
    for a, row in zip(names, rho):
        lines.append(f"  {MEASURES[a][0]:<28}" + "".join(f"{v:>11.2f}" for v in row))
    return lines, rho


def _u(unit: str) -> str:
    return "" if unit == "1" else " " + unit


def summary(ds) -> list[str]:
    lines, _ = correlations(ds)
    mu, k = ds.mu.values, ds.k.values
    i, j = int(np.argmin(abs(mu - PAPER[0]))), int(np.argmin(abs(k - PAPER[1])))
    valid = ds.gsn_exists.values & ds.steady.values
    lines.append(f"at the grid point nearest the paper's (mu {mu[i]:.3g} s, k {k[j]:.0f} N/m):")
    for n, (label, unit, larger) in MEASURES.items():
        v = ds[n].values
        here = v[i, j]
        pool = v[valid]
        better = np.mean(pool > here) if larger else np.mean(pool < here)
        lines.append(f"  {label}: {here:.3g}{_u(unit)}; {100 * better:.0f} % of the stable cells do better")
    for n, (label, unit, larger) in MEASURES.items():
        v = np.where(valid, ds[n].values, -np.inf if larger else np.inf)
        a, b = np.unravel_index(np.argmax(v) if larger else np.argmin(v), v.shape)
        lines.append(f"best {label}: {v[a, b]:.3g}{_u(unit)} at mu {mu[a]:.3g} s, k {k[b]:.0f} N/m")
    return lines


def figure(ds, path: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(19, 4.4), constrained_layout=True)
    valid = ds.gsn_exists.values & ds.steady.values
    for ax, (n, (label, unit, larger)) in zip(axes, MEASURES.items()):
        v = np.ma.masked_where(~valid if n != "p_survive" else np.zeros_like(valid), ds[n].values)
        cmap = plt.get_cmap("viridis" if larger else "viridis_r").copy()
        cmap.set_bad("lightgrey")
        im = ax.pcolormesh(ds.k.values, ds.mu.values, v, shading="nearest", cmap=cmap)
        ax.plot([PAPER[1]], [PAPER[0]], marker="*", ms=15, mfc="white", mec="black", ls="none",
                label="paper (mu 0.1 s, k 6000 N/m)")
        ax.set_xlabel("leg stiffness k [N/m]")
        ax.set_ylabel("foot-placement gain mu [s]")
        ax.xaxis.set_major_locator(plt.MaxNLocator(5))
        ax.set_title(label + ("" if larger else " (smaller is better)"), fontsize=10)
        fig.colorbar(im, ax=ax, label=unit)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(f"HFC runner, VSC: robustness measures over mu x k (rough ground A = "
                 f"{1000 * float(ds.attrs['amplitude']):.0f} mm, {int(ds.attrs['seeds'])} seeds, "
                 "30 strides); grey: no stable gait", fontsize=10)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def compute(a, mu, k):
    import xarray as xr

    M, K = np.meshgrid(mu, k, indexing="ij")
    params = Params.paper()._replace(mu=M.ravel(), k=K.ravel())
    shape = M.shape
    t = {}
    t0 = time.perf_counter()
    g = gait_sensitivity_batch(params)
    t["gait sensitivity"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    st = step_tolerance(params, progress=not a.no_progress)
    t["step tolerance"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    rough = run_sweep(SweepSpec(grid={"mu": mu, "k": k, "seed": np.arange(a.seeds)},
                                base=Params.paper(), terrain="rough", amplitude=a.amplitude,
                                config=SimConfig(n_strides=30), chunk=1024),
                      progress=not a.no_progress)
    t["rough ground"] = time.perf_counter() - t0
    dims = ("mu", "k")
    ds = xr.Dataset(
        {"gsn": (dims, np.asarray(g.norm).reshape(shape), {"units": "1/m", "long_name": MEASURES["gsn"][0]}),
         "gsn_exists": (dims, np.asarray(g.exists).reshape(shape)),
         "rho": (dims, np.asarray(g.rho).reshape(shape), {"long_name": "spectral radius of the return map"}),
         "step_down": (dims, np.asarray(st.down).reshape(shape), {"units": "m"}),
         "step_up": (dims, np.asarray(st.up).reshape(shape), {"units": "m"}),
         "steady": (dims, np.asarray(st.steady).reshape(shape)),
         "p_survive": (dims, rough.survived.mean("seed").transpose("mu", "k").values, {"units": "1"})},
        coords={"mu": ("mu", mu, {"units": "s"}), "k": ("k", k, {"units": "N/m"})},
        attrs={"title": "slipjax robustness measures", "amplitude": a.amplitude, "seeds": a.seeds})
    return ds, t


def main(argv=None) -> int:
    import xarray as xr

    a = parse(argv)
    mu, k = np.linspace(*a.mu, a.n), np.linspace(*a.k, a.n)
    os.makedirs(a.out, exist_ok=True)
    stem = "robustness" + ("" if a.n == 16 else f"-n{a.n}")
    nc, png = os.path.join(a.out, stem + ".nc"), os.path.join(a.out, stem + ".png")
    fp = store.digest(dict(mu=mu.tolist(), k=k.tolist(), amplitude=a.amplitude, seeds=a.seeds))
    ds = None
    if os.path.exists(nc) and not a.overwrite:
        with xr.open_dataset(nc, engine="h5netcdf") as old:
            if old.attrs.get("fingerprint") == fp:
                ds = old.load()
    if ds is None:
        ds, t = compute(a, mu, k)
        ds.attrs["fingerprint"] = fp
        store.atomic_write(nc, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"), suffix=".nc")
        print(f"robustness.py: mu x k = {a.n} x {a.n}: " + ", ".join(f"{n} {s:.1f} s" for n, s in t.items()))
    else:
        print(f"robustness.py: mu x k = {a.n} x {a.n}: loaded the finished result")
    figure(ds, png)
    for line in summary(ds):
        print("  " + line)
    print(f"wrote: {nc}, {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
