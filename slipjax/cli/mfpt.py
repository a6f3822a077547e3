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

from ..model.params import Params, validate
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
    write_outputs,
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

policy (--policy NAME=VALUES, one configuration): the MFPT-optimal choice of NAME at
every apex among VALUES (Byl & Tedrake 2009), on a mesh grown under every value; checked
by --mc-runs Monte Carlo runs of --mc-strides strides that take the policy's action at
every apex. DIR/policy.nc: per mesh node its apex state, action and MFPT; per value the
MFPT of holding it; mfpt, the fixed gain's mfpt_fixed, mfpt_best_constant, the Monte
Carlo estimate mfpt_monte_carlo (95 % interval _lo, _hi) and monte_carlo_agrees (within
25 %). DIR/policy.png: the action taken over the mesh.

  slipjax mfpt --policy mu=0.05:0.3:6 --sigma 0.05 --out policy-out

mesh: from the steady state, one stride per quadrature node of dh from every new node; a
landing farther than --threshold (scaled by the linearised chain's stationary spread)
from every node becomes a node, until none is added (Saglam & Byl 2014).
"""


def _by_ground(defaults: dict) -> str:
    """A default per ground for a flag's help: ``'0.5 on Gaussian, 0.25 on uniform ground'``."""
    return ", ".join(f"{v:g} on {'Gaussian' if k == 'gauss' else k}" for k, v in defaults.items()) + " ground"


def add_mfpt_parser(sub) -> argparse.ArgumentParser:
    """Register ``slipjax mfpt``."""
    from ..analyses.mesh import DEFAULT_MAX_NODES, DEFAULT_ORDERS, DEFAULT_THRESHOLDS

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
                        + _by_ground(DEFAULT_THRESHOLDS) + "; halve it to check convergence)")
    p.add_argument("--order", type=count, default=None, metavar="N",
                   help="Gauss nodes of dh per mesh node (default " + _by_ground(DEFAULT_ORDERS) + ")")
    p.add_argument("--max-nodes", type=count, default=DEFAULT_MAX_NODES, metavar="N", dest="max_nodes",
                   help="the most nodes of one configuration's mesh (default %(default)s)")
    p.add_argument("--policy", default=None, metavar="NAME=VALUES",
                   help="the MFPT-optimal per-stride choice of a float parameter among VALUES (one "
                        "configuration; writes DIR/policy.nc and DIR/policy.png)")
    p.add_argument("--mc-runs", type=int, default=1024, metavar="N", dest="mc_runs",
                   help="with --policy: Monte Carlo runs of the policy (0: none; default %(default)s)")
    p.add_argument("--mc-strides", type=count, default=2000, metavar="N", dest="mc_strides",
                   help="with --policy: strides of each Monte Carlo run (default %(default)s)")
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

    from ..analyses.mesh import check_chain_field
    from ..analyses.mfpt import Ground, MeshSettings

    axes = axis_items(args.grid, "--grid")
    sets = parse_sets(args.set)
    for name in ("seed", "amplitude", "step"):
        if name in sets:
            raise UsageError(f"--set {name}: the MFPT chain runs on stochastic ground (--sigma or --a)")
    dist, scale = ground_of(args, sets)
    take_sets(args, sets, (("controller", "controller"), ("strategy", "strategy"), ("ts_mode", "ts")))
    for name in axes:
        try:
            check_chain_field(name, f"--grid {name}")
        except ValueError as e:
            raise UsageError(str(e)) from None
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
        settings = MeshSettings(threshold=args.threshold, order=args.order,
                                max_nodes=int(args.max_nodes)).check(ground)
    except ValueError as e:
        raise UsageError(f"--{str(e).split('=')[0].replace('_', '-')} {e}") from None
    actions = policy_actions(args, axes, params) if getattr(args, "policy", None) is not None else None
    out = check_out_dir(args.out)
    paths = {"nc": os.path.join(out, "mfpt.nc"), "png": os.path.join(out, "mfpt.png")}
    if actions is not None:
        paths.update(actions=actions, nc=os.path.join(out, "policy.nc"), png=os.path.join(out, "policy.png"))
    return axes, params, ground, settings, config, paths


def policy_actions(args, axes: dict, params):
    """``--policy NAME=VALUES`` as :class:`slipjax.analyses.policy.Actions`, checked
    (:class:`UsageError` naming the flag)."""
    from ..analyses.policy import Actions

    if axes:
        raise UsageError("--policy: the policy is of one configuration; drop --grid (fix the others with --set)")
    if not 0 <= int(args.mc_runs) <= 1_000_000:
        raise UsageError(f"--mc-runs {args.mc_runs}: need 0 <= N <= 1000000")
    (name, values), = axis_items([args.policy], "--policy").items()
    try:
        return Actions(name, values).check(params)
    except ValueError as e:
        raise UsageError(f"--policy: {e}") from None


def cmd_mfpt(args) -> int:
    """``slipjax mfpt``: validate, compute the chain of every configuration, write, draw."""
    import time

    from ..analyses.mfpt import mfpt_dataset
    from ..engine.store import partial_dir

    axes, params, ground, settings, config, st = prepare_mfpt(args)
    if "actions" in st:
        return _cmd_policy(args, params, ground, settings, config, st)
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
    rc = write_outputs(ds, st["nc"], st["png"], None if args.no_plot or ds.mfpt.ndim < 1 else "mfpt_figure")
    if rc == 0:
        import shutil

        shutil.rmtree(partial_dir(st["nc"]), ignore_errors=True)
    return rc


def _cmd_policy(args, params, ground, settings, config, st) -> int:
    """``slipjax mfpt --policy``: the optimal policy, its Monte Carlo check, the file and figure."""
    import time

    from ..analyses.policy import monte_carlo, optimal_policy, policy_dataset
    from ..engine.progress import bar

    t0 = time.perf_counter()
    try:
        b = bar(not args.no_progress, None, "mesh", "nodes")
        try:
            res = optimal_policy(params, ground, st["actions"], settings, cfg=config, progress=b.update)
        finally:
            b.close()
        mc = (monte_carlo(params, ground, res, int(args.mc_runs), int(args.mc_strides), cfg=config,
                          progress=not args.no_progress) if args.mc_runs else None)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted (a policy is one configuration: nothing is kept)", file=sys.stderr)
        return 130
    except ValueError as e:
        raise UsageError(str(e)) from None
    ds = policy_dataset(params, ground, res, settings, cfg=config, mc=mc)
    print(f"{PROG} mfpt: " + "\n".join(policy_summary(ds, time.perf_counter() - t0)))
    return write_outputs(ds, st["nc"], st["png"], None if args.no_plot else "policy_figure")


def policy_summary(ds, seconds: float | None = None) -> list[str]:
    """A few lines about a policy dataset (:func:`slipjax.analyses.policy.policy_dataset`)."""
    import numpy as np

    name = ds.attrs["policy_parameter"]
    vals = np.asarray(ds.action_values, float)
    used = np.bincount(np.asarray(ds.action, int)[np.isfinite(np.asarray(ds.m, float))], minlength=len(vals))
    lines = [f"MFPT-optimal {name} among {', '.join(f'{v:g}' for v in vals)} on {ds.attrs['ground']} ground",
             f"  policy: {float(ds.mfpt):.4g} strides" + ("" if int(ds.resolved) else " (a bound: not resolved)")
             + ("" if int(ds.improved) else " (no policy beats the best constant value)")
             + f"; best constant {name} {float(ds.best_constant):g}: {float(ds.mfpt_best_constant):.4g};"
             f" the fixed gain: {float(ds.mfpt_fixed):.4g}",
             f"  nodes the policy reaches, per value: {', '.join(str(int(u)) for u in used)} "
             f"(mesh {int(ds.nodes)} nodes, {int(ds.iterations)} rounds of policy iteration)"]
    if int(ds.monte_carlo_runs):
        verdict = {1: "agrees", 0: "DISAGREES: refine the mesh (--threshold) before trusting the policy's MFPT",
                   -1: "cannot tell (no failure seen)"}[int(ds.monte_carlo_agrees)]
        lines.append(f"  Monte Carlo of the policy ({int(ds.monte_carlo_runs)} runs x {int(ds.monte_carlo_strides)} "
                     f"strides): {float(ds.mfpt_monte_carlo):.4g} ({float(ds.mfpt_monte_carlo_lo):.4g} - "
                     f"{float(ds.mfpt_monte_carlo_hi):.4g}); the chain {verdict}")
    if seconds is not None:
        lines.append(f"  wall time {seconds:.1f} s")
    return lines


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
