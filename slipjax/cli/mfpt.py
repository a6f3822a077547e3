"""``slipjax mfpt``: the mean first-passage time on stochastic ground (Byl & Tedrake 2009;
docs/model.md#stochastic-ground) of one configuration or a grid of them, written as ``DIR/mfpt.nc`` and drawn as
``DIR/mfpt.png``.

Exit status: 0 when the map was computed; 2 for a bad command line (found before anything
is compiled); 1 if an output could not be written; 130 when interrupted (finished groups
of configurations are kept in ``DIR/mfpt.nc.partial/`` and a rerun resumes there).
"""

from __future__ import annotations

import argparse
import os
import sys

from ..model.params import FLOAT_FIELDS, Params, validate
from .common import (
    CONTROLLERS,
    PROG,
    STRATEGIES,
    TS_MODES,
    UsageError,
    accuracy_config,
    add_accuracy_options,
    add_ground_options,
    axis_items,
    check_out_dir,
    control_of,
    count,
    ground_of,
    parse_sets,
    take_sets,
)

EPILOG = """\
ground: at every apex the ground ahead changes by dh, i.i.d. per stride (docs/model.md#stochastic-ground):
  Gaussian with standard deviation --sigma [m], or uniform on [-a, a] with --a [m].
axes (--grid NAME=VALUES, repeatable): any float parameter (mu, k, c, m, ...), VALUES
  START:STOP:NUM (an inclusive linspace) or a list a,b,c. Without --grid: the one
  configuration the --sets give.

  slipjax mfpt --grid mu=0:0.3:16 --grid k=2000:20000:16 --sigma 0.02 --out mfpt-out

result: DIR/mfpt.nc with, per configuration, mfpt (strides from the flat-ground steady
state, the failing one included; inf where the runner never fails; a lower bound where
resolved is 0), log10_mfpt, rate (the metastable escape rate per stride), tail_mass (the
probability that a run from the steady state ends in the ground's mass beyond the
quadrature's range rather than by failing: about 1e-30 per stride on Gaussian ground, 0
on uniform), never_fails (bounded ground whose reachable mesh holds no failing stride),
resolved, nodes (the mesh's size), has_fixed_point, stable and p_fail_star (the
probability that the first stride from the steady state fails); its attributes record
the ground, the mesh settings, tol and every fixed parameter. DIR/mfpt.png: a heatmap of
log10 MFPT (paper's point marked). A configuration without a flat-ground gait has
has_fixed_point 0, mfpt 0 and log10_mfpt -1.

mesh: from the steady state, one stride per quadrature node of dh from every new node; a
landing farther than --threshold (scaled by the linearised chain's stationary spread)
from every node becomes a node, until none is added (Saglam & Byl 2014).
"""


def add_mfpt_parser(sub) -> argparse.ArgumentParser:
    """Register ``slipjax mfpt``."""
    from ..analyses.mesh import DEFAULT_MAX_NODES, DEFAULT_ORDER, DEFAULT_THRESHOLDS

    p = sub.add_parser(
        "mfpt", help="mean first-passage time on stochastic ground (Markov chain per configuration)",
        description="The mean first-passage time (strides to failure) on ground that changes "
                    "randomly at every stride,\nfrom a Markov chain over the apex state and the "
                    "controller's memory on a mesh grown by reachability.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_ground_options(p)
    p.add_argument("--grid", action="append", default=[], metavar="NAME=VALUES",
                   help="a parameter axis (repeatable)")
    p.add_argument("--controller", choices=CONTROLLERS, default=None, help="hfc (default) or fixed")
    p.add_argument("--strategy", choices=STRATEGIES, default=None, help="energy compensation (default vsc)")
    p.add_argument("--ts", choices=TS_MODES, default=None, help="Ts of Eq. 6: paper or measured")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="set",
                   help="a fixed parameter (repeatable; names as in 'slipjax run')")
    p.add_argument("--threshold", type=float, default=None, metavar="D",
                   help="distance (scaled) below which a landing joins its nearest node (default "
                        + ", ".join(f"{v:g} on {'Gaussian' if k == 'gauss' else k}" for k, v in
                                    DEFAULT_THRESHOLDS.items()) + " ground; halve it to check convergence)")
    p.add_argument("--order", type=count, default=DEFAULT_ORDER, metavar="N",
                   help="Gauss nodes of dh per mesh node (default %(default)s)")
    p.add_argument("--max-nodes", type=count, default=DEFAULT_MAX_NODES, metavar="N", dest="max_nodes",
                   help="the most nodes of one configuration's mesh (default %(default)s)")
    p.add_argument("--chain-grid", default=None, help=argparse.SUPPRESS)  # the box grid, gone
    add_accuracy_options(p)
    p.add_argument("--out", default="mfpt-out", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="replace a different result in DIR")
    p.add_argument("--no-progress", action="store_true", dest="no_progress", help="no progress bar")
    p.add_argument("--no-plot", action="store_true", dest="no_plot", help="no PNG")
    p.set_defaults(func=cmd_mfpt)
    return p


def prepare_mfpt(args):
    """Check the command line; return ``(axes, params, ground, settings, config, paths)``.
    Raises :class:`UsageError` before anything is compiled."""
    import numpy as np

    from ..analyses.mfpt import Ground, MeshSettings

    axes = axis_items(args.grid, "--grid")
    sets = parse_sets(args.set)
    for name in ("seed", "amplitude", "step"):
        if name in sets:
            raise UsageError(f"--set {name}: the MFPT chain runs on stochastic ground (--sigma or --a)")
    dist, scale = ground_of(args, sets)
    take_sets(args, sets, (("controller", "controller"), ("strategy", "strategy"), ("ts_mode", "ts")))
    for name in axes:
        if name not in FLOAT_FIELDS or name == "x0":
            raise UsageError(f"--grid {name}: not a float parameter of the runner; use one of "
                             + ", ".join(f for f in FLOAT_FIELDS if f != "x0"))
        if name in sets:
            raise UsageError(f"{name} is both an axis and fixed (--set {name})")
        try:
            axes[name] = np.asarray(axes[name], float)
        except ValueError:
            raise UsageError(f"--grid {name}: values must be numbers") from None
    ground = Ground(dist, scale)
    args.controller, strategy = control_of(args.controller, args.strategy)
    # the chain's strides are one each whatever n_strides; the default keeps the compiled
    # functions shared with the Python API's default SimConfig()
    config = accuracy_config(args.dt, args.tol)
    base = dict(strategy=strategy, controller=args.controller,
                **({"ts_mode": args.ts} if args.ts else {}), **sets)
    mesh = np.meshgrid(*axes.values(), indexing="ij") if axes else []
    flat = {k: v.ravel() for k, v in zip(axes, mesh)}
    try:
        params = validate(Params.paper(**base, **flat))
    except ValueError as e:
        raise UsageError(f"--set/--grid: {e}") from None
    if args.chain_grid is not None:
        raise UsageError("--chain-grid: the chain's box grid is replaced by a mesh grown by "
                         "reachability; set its resolution with --threshold")
    try:
        settings = MeshSettings(threshold=args.threshold, order=int(args.order),
                                max_nodes=int(args.max_nodes)).check(ground)
    except ValueError as e:
        raise UsageError(f"--{str(e).split('=')[0].replace('_', '-')} {e}") from None
    out = check_out_dir(args.out)
    paths = {"nc": os.path.join(out, "mfpt.nc"), "png": os.path.join(out, "mfpt.png")}
    return axes, params, ground, settings, config, paths


def cmd_mfpt(args) -> int:
    """``slipjax mfpt``: validate, compute the chain of every configuration, write, draw."""
    import time

    from ..analyses.mfpt import mfpt_dataset
    from ..engine.store import partial_dir, write_netcdf

    axes, params, ground, settings, config, st = prepare_mfpt(args)
    t0 = time.perf_counter()
    try:
        ds = mfpt_dataset(axes, params, ground, settings, cfg=config, checkpoint=partial_dir(st["nc"]),
                          overwrite=args.overwrite, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted: finished configurations are kept in {partial_dir(st['nc'])}/; run the "
              "same command again to resume", file=sys.stderr)
        return 130
    except ValueError as e:
        raise UsageError(str(e)) from None
    seconds = time.perf_counter() - t0
    print(f"{PROG} mfpt: " + "\n".join(summary(ds, seconds)))
    try:
        write_netcdf(ds, st["nc"])
        written = [st["nc"]]
        if not args.no_plot and ds.mfpt.ndim >= 1:
            from ..plot import mfpt_figure

            mfpt_figure(ds, st["png"])
            written.append(st["png"])
    except OSError as e:
        print(f"{PROG}: error: could not write the result: {e}", file=sys.stderr)
        return 1
    import shutil

    shutil.rmtree(partial_dir(st["nc"]), ignore_errors=True)
    print("wrote: " + ", ".join(written))
    return 0


def summary(ds, seconds: float | None = None) -> list[str]:
    """A few lines about an MFPT dataset: its ground, its range and where it is largest."""
    import numpy as np

    n = int(ds.mfpt.size)
    ok = np.asarray(ds.has_fixed_point.values, bool).ravel()
    m = np.asarray(ds.mfpt.values, float).ravel()
    lines = [f"{n} configuration(s) on {ds.attrs['ground']} ground; {int(ok.sum())} with a flat-ground gait"]
    if ok.any():
        stable = np.asarray(ds.stable.values, bool).ravel() & ok  # unstable: not validated
        i = int(np.argmax(np.where(stable if stable.any() else ok, m, -1.0)))
        where = ", ".join(f"{d} {float(ds[d].values.ravel()[j]):.4g}"
                          for d, j in zip(ds.mfpt.dims, np.unravel_index(i, ds.mfpt.shape))) if ds.mfpt.dims else ""
        lines.append(f"  MFPT {m[ok].min():.4g} - {m[ok].max():.4g} strides"
                     + (f"; largest with a stable gait at {where}" if where else ""))
        rate = np.asarray(ds.rate.values, float).ravel()
        lines.append(f"  escape rate {rate[i]:.3g} per stride there")
        never = np.asarray(ds.never_fails.values, bool).ravel() & ok
        unres = ~np.asarray(ds.resolved.values, bool).ravel() & ok
        nodes = np.asarray(ds.nodes.values).ravel()[ok]
        lines.append(f"  never fails: {int(never.sum())}; not resolved (a bound, or an unstable gait): "
                     f"{int(unres.sum())}; unstable gait: {int((ok & ~stable).sum())}; mesh nodes "
                     f"{int(nodes.min())} - {int(nodes.max())}")
    if seconds is not None:
        lines.append(f"  wall time {seconds:.1f} s")
    return lines
