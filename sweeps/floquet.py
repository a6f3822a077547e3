"""Spectral radius of the apex return map over mu x k, against the sweep's convergence.

For every (mu, k) on a grid (flat ground, the paper preset otherwise, VSC by default) this
finds the fixed point of the controlled apex-to-apex map and its Floquet multipliers
(:func:`slipjax.analyses.stability.floquet_batch`, one jitted vmapped Newton), runs the ordinary
sweep on the same grid (:func:`slipjax.analyses.sweep.run_sweep`, ``converged``: the last 5 of 30
apexes within 1 %), and compares the two: the prediction is ``rho < 1`` (a stable fixed
point exists). Disagreements are sorted by cause and printed.

Writes ``OUT/floquet.nc`` (xarray: ``rho``, the fixed point ``z_star``, the multipliers,
``exists``, and the sweep's ``converged``/``survived``/... on the same axes; NaN-masked
where there is no fixed point or the run failed) and ``OUT/floquet.png``
(:func:`slipjax.plot.floquet_map`).

    python sweeps/floquet.py                 # 24 x 24, mu 0-0.3 s, k 2000-20000 N/m
    python sweeps/floquet.py --n 8 --strategy cfc --ts-mode measured
"""

from __future__ import annotations

import argparse
import os
import time

import jax  # noqa: E402
import slipjax  # noqa: E402

slipjax.setup(sweep_flags=False)  # float64, compile cache, a device per core (slipjax.setup)

import numpy as np  # noqa: E402

from slipjax import Params, SimConfig  # noqa: E402
from slipjax import plot  # noqa: E402
from slipjax.analyses import stability  # noqa: E402
from slipjax.results.metrics import Tolerance  # noqa: E402
from slipjax.analyses.sweep import SweepSpec, run_sweep  # noqa: E402


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=None, help="grid points per axis (sets both)")
    ap.add_argument("--n-mu", type=int, default=24)
    ap.add_argument("--n-k", type=int, default=24)
    ap.add_argument("--mu", type=float, nargs=2, default=(0.0, 0.3), metavar=("LO", "HI"))
    ap.add_argument("--k", type=float, nargs=2, default=(2000.0, 20000.0), metavar=("LO", "HI"))
    ap.add_argument("--strategy", default="vsc", choices=("vsc", "cfc", "ric", "none"))
    ap.add_argument("--ts-mode", default="paper", choices=("paper", "measured"))
    ap.add_argument("--strides", type=int, default=30, help="strides of the empirical sweep")
    ap.add_argument("--warmup", type=int, default=20, help="warm-up strides before Newton")
    ap.add_argument("--max-iter", type=int, default=12, help="Newton iterations (fixed)")
    ap.add_argument("--out", default="sweeps-out", help="output directory")
    a = ap.parse_args(argv)
    if a.n is not None:
        a.n_mu = a.n_k = a.n
    return a


def dataset(mu, k, fl, sw, base: Params, args, tol: Tolerance):
    import xarray as xr

    shape = (mu.size, k.size)
    ex = fl.exists.reshape(shape)
    measured = args.ts_mode == "measured"
    names = list(stability.STATE_NAMES[: stability.state_size(measured)])
    nz = len(names)

    def masked(v, extra=()):
        v = np.asarray(v, float).reshape(shape + extra)
        return np.where(ex.reshape(shape + (1,) * len(extra)), v, np.nan)

    data = dict(
        rho=(("mu", "k"), masked(fl.rho), {"long_name": "spectral radius of DP at the fixed point",
                                           "units": "1"}),
        exists=(("mu", "k"), ex, {"long_name": "Newton converged and the stride from z* survives"}),
        z_star=(("mu", "k", "component"), masked(fl.z, (nz,)), {"long_name": "fixed point z*"}),
        multiplier_re=(("mu", "k", "mode"), masked(fl.multipliers.real, (nz,)),
                       {"long_name": "Floquet multipliers (real part), by decreasing modulus"}),
        multiplier_im=(("mu", "k", "mode"), masked(fl.multipliers.imag, (nz,)),
                       {"long_name": "Floquet multipliers (imaginary part)"}),
        jacobian=(("mu", "k", "component", "component_in"), masked(fl.jacobian, (nz, nz)),
                  {"long_name": "DP(z*): d z'_i / d z_j"}),
        residual=(("mu", "k"), masked(fl.residual), {"long_name": "scaled |P(z*) - z*|"}),
        newton_evals=(("mu", "k"), fl.iterations.reshape(shape),
                      {"long_name": "map evaluations until converged (max_iter + 1: never)"}),
        e_h_star=(("mu", "k"), masked(fl.e_h), {"units": "1", "long_name": "apex-height error of z*"}),
        e_v_star=(("mu", "k"), masked(fl.e_v), {"units": "1", "long_name": "speed error of z*"}),
        angle_saturated=(("mu", "k"), fl.angle_saturated.reshape(shape)),
    )
    for v in ("converged", "survived", "fail_reason", "strides_to_converge", "final_err_h",
              "final_err_v", "period"):
        data[v] = (("mu", "k"), np.asarray(sw[v].transpose("mu", "k").values), dict(sw[v].attrs))
        data[v][2]["source"] = "slipjax.analyses.sweep.run_sweep"
    coords = dict(mu=("mu", mu, {"units": "s"}), k=("k", k, {"units": "N/m"}),
                  component=("component", names), component_in=("component_in", names),
                  mode=("mode", np.arange(nz)))
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(title="slipjax Floquet analysis of the apex return map", terrain="flat",
                    strategy=args.strategy, ts_mode=args.ts_mode, n_strides=args.strides,
                    warmup=args.warmup, max_iter=args.max_iter, tol=tol.tol, tol_last=tol.last,
                    component_units=" ".join(stability.STATE_UNITS[:nz]),
                    jax_version=jax.__version__)
    for f in Params._fields:
        if f not in ("mu", "k"):
            ds.attrs[f"param_{f}"] = np.asarray(getattr(base, f)).item()
    return ds


def compare(ds, tol: Tolerance, n_strides: int) -> dict:
    """Agreement of ``rho < 1`` with ``converged``, and the disagreements sorted by cause."""
    ex = ds["exists"].values
    rho = ds["rho"].fillna(np.inf).values
    conv = ds["converged"].values.astype(bool)
    surv = ds["survived"].values.astype(bool)
    stable = ex & (rho < 1.0)
    err_star = np.maximum(np.abs(ds["e_h_star"].fillna(np.inf).values),
                          np.abs(ds["e_v_star"].fillna(np.inf).values))
    in_band = err_star < tol.tol
    n = conv.size
    out = dict(n=n, agree=float(np.mean(stable == conv)),
               agree_band=float(np.mean((stable & in_band) == conv)),
               stable=int(stable.sum()), converged=int(conv.sum()), exists=int(ex.sum()))
    reason = ds["fail_reason"].values
    groups = {
        "stable, the run from the paper's initial apex failed (outside the basin)":
            stable & ~conv & ~surv,
        "stable, survived, but z* itself is outside the 1 % band":
            stable & ~conv & surv & ~in_band,
        "stable, z* inside the band, not within 1 % for the last 5 apexes (slow)":
            stable & ~conv & surv & in_band,
        "rho >= 1 but converged": ex & (rho >= 1.0) & conv,
        "no fixed point found but converged": ~ex & conv,
    }
    out["groups"] = {}
    for name, m in groups.items():
        if not m.any():
            continue
        info = dict(count=int(m.sum()), rho=(float(np.min(rho[m])), float(np.max(rho[m]))))
        if "failed" in name:
            u, c = np.unique(reason[m], return_counts=True)
            info["fail_reasons"] = dict(zip(u.tolist(), c.tolist()))
        if "band" in name or "slow" in name:
            info["max_err_star_%"] = (100 * float(np.min(err_star[m])), 100 * float(np.max(err_star[m])))
            fe = np.maximum(np.abs(ds["final_err_h"].values[m]), np.abs(ds["final_err_v"].values[m]))
            info["final_err_%"] = (100 * float(np.nanmin(fe)), 100 * float(np.nanmax(fe)))
            info["max|final_err - err*|_%"] = 100 * float(np.nanmax(np.abs(fe - err_star[m])))
            info[f"rho^{n_strides}"] = (float(np.min(rho[m]) ** n_strides), float(np.max(rho[m]) ** n_strides))
        out["groups"][name] = info
    out["none_found"] = [(float(ds.mu[i]), float(ds.k[j]), str(reason[i, j]))
                         for i, j in np.argwhere(~ex)]
    return out


def main(argv=None):
    args = parse(argv)
    os.makedirs(args.out, exist_ok=True)
    mu = np.linspace(*args.mu, args.n_mu)
    k = np.linspace(*args.k, args.n_k)
    base = Params.paper(strategy=args.strategy, ts_mode=args.ts_mode)
    M, K = np.meshgrid(mu, k, indexing="ij")
    cfg = SimConfig(n_strides=args.strides)
    tol = Tolerance()

    t0 = time.time()
    mus = np.append(M.ravel(), base.mu)  # + the paper's operating point itself, at the end
    ks = np.append(K.ravel(), base.k)
    fl = stability.floquet_batch(base.replace(mu=mus, k=ks), cfg, max_iter=args.max_iter,
                                 warmup=args.warmup)
    paper = stability.Floquet(*(v[-1] for v in fl))
    fl = stability.Floquet(*(v[:-1] for v in fl))
    t_floquet = time.time() - t0
    t0 = time.time()
    sw = run_sweep(SweepSpec(grid={"mu": mu, "k": k}, base=base, config=cfg, tol=tol), progress=False)
    t_sweep = time.time() - t0

    ds = dataset(mu, k, fl, sw, base, args, tol)
    nc = os.path.join(args.out, "floquet.nc")
    tmp = nc + f".tmp{os.getpid()}"
    enc = {v: {"zlib": True} for v in ds.data_vars if ds[v].dtype.kind in "fiub"}
    ds.to_netcdf(tmp, engine="h5netcdf", encoding=enc)
    os.replace(tmp, nc)
    png = plot.floquet_map(ds, os.path.join(args.out, "floquet.png"),
                           title=f"{args.strategy.upper()}, ts_mode={args.ts_mode}, flat ground: "
                                 f"Floquet spectral radius vs. {args.strides}-stride sweep")

    c = compare(ds, tol, args.strides)
    print(f"grid {args.n_mu} x {args.n_k} (mu {args.mu[0]:g}-{args.mu[1]:g} s, "
          f"k {args.k[0]:g}-{args.k[1]:g} N/m), {args.strategy}, ts_mode={args.ts_mode}")
    print(f"floquet: {t_floquet:.1f} s (compile included); sweep: {t_sweep:.1f} s")
    print(f"fixed point found at {c['exists']}/{c['n']}; rho < 1 at {c['stable']}; "
          f"converged at {c['converged']}")
    print(f"agreement (rho < 1) == converged: {100 * c['agree']:.1f} %")
    print(f"agreement (rho < 1 and z* within the 1 % band) == converged: {100 * c['agree_band']:.1f} %")
    for name, info in c["groups"].items():
        print(f"  {info.pop('count')} x {name}: " + ", ".join(
            f"{k_}={_fmt(v)}" for k_, v in info.items()))
    for mu_, k_, why in c["none_found"]:
        print(f"  no fixed point found at mu={mu_:.3g}, k={k_:.0f} (sweep: {why})")
    print(f"paper point (mu={float(base.mu):g}, k={float(base.k):g}): exists={bool(paper.exists)}, "
          f"rho={float(paper.rho):.4f}, multipliers "
          + ", ".join(f"{v:.4f}" for v in paper.multipliers)
          + "; z* = " + ", ".join(f"{n}={v:.5g}" for n, v in zip(stability.STATE_NAMES, paper.z))
          + f"; e_h*={100 * float(paper.e_h):+.2f} %, e_v*={100 * float(paper.e_v):+.2f} %")
    print(f"wrote {nc} and {png}")
    return ds, c


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, tuple):
        return "[" + ", ".join(f"{u:.3g}" for u in v) + "]"
    return str(v)


if __name__ == "__main__":
    main()
