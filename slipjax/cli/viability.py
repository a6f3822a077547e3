"""``slipjax viability``: a transition map over apex states x actions, its viability kernel
and measure (Heim & Sproewitz 2019; docs/model.md#viability), written as ``DIR/viability.nc`` and drawn as
``DIR/viability.png``.

Exit status: 0 when the map was computed; 2 for a bad command line (found before anything
is compiled); 1 if an output could not be written; 130 when interrupted (finished chunks
are kept in ``DIR/viability.nc.partial/`` and a rerun resumes there).
"""

from __future__ import annotations

import argparse
import os
import sys

from ..model.params import Params, validate
from ..analyses.viability import CHUNK
from .common import (
    CONTROLLERS,
    PROG,
    STRATEGIES,
    TS_MODES,
    UsageError,
    accuracy_config,
    add_accuracy_options,
    axis_items,
    check_out_dir,
    control_of,
    count,
    parse_sets,
    take_sets,
    write_outputs,
    warn_coarse,
)

DEFAULT_STATE = "s=0.1:0.995:180"  # vibly's SLIP demo grid: linspace(0.1, 1, 181)[:-1]

EPILOG = f"""\
states (--state NAME=VALUES, repeatable): s (the normalised apex height
  m g y / (m g y + m vx^2/2) on the energy level of --set y0, vx0), or y0 [m] and/or
  vx0 [m/s]. Default: {DEFAULT_STATE}.
actions (--action NAME=VALUES, repeatable): any float parameter held for the stride,
  e.g. theta_td [rad, from the vertical] with --controller fixed (the passive SLIP),
  or k, mu for HFC; none for the closed loop.
VALUES: START:STOP:NUM (an inclusive linspace) or a list a,b,c.

vibly's SLIP demo (180 states x 161 angles of attack from -10 to 70 degrees):
  slipjax viability --state s=0.1:0.995:180 --action theta_td=-0.174533:1.221730:161 \\
      --controller fixed --set m=80 --set k=8200 --set r0=1 --set c=0 \\
      --set y0=0.85 --set vx0=5.5 --out viability-out

result: DIR/viability.nc with the transition map (s_next, Q_map, Q_F, status, y_next,
vx_next, dt, err_est) and the kernel (Q_V, S_V, S_M, Q_M); DIR/viability.png.
"""


def add_viability_parser(sub) -> argparse.ArgumentParser:
    """Register ``slipjax viability``."""
    p = sub.add_parser(
        "viability", help="transition map, viability kernel and measure over apex states x actions",
        description="One stride from every state-action pair of a grid (vmapped, spread over the devices, "
                    "resumable),\nthe viability kernel and its measure by vibly's conventions "
                    "(docs/model.md#viability).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--state", action="append", default=[], metavar="NAME=VALUES",
                   help=f"a state axis (repeatable; default {DEFAULT_STATE})")
    p.add_argument("--action", action="append", default=[], metavar="NAME=VALUES",
                   help="an action axis (repeatable; none: the closed loop)")
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="hfc (default) or fixed (the passive SLIP: theta_td held, no compensation)")
    p.add_argument("--strategy", choices=STRATEGIES, default=None,
                   help="energy compensation (default: vsc; none with --controller fixed)")
    p.add_argument("--ts", choices=TS_MODES, default=None, help="Ts of Eq. 6: paper or measured")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="set",
                   help="a fixed parameter (repeatable; names as in 'slipjax run')")
    add_accuracy_options(p)
    p.add_argument("--chunk", type=count, default=CHUNK, metavar="N",
                   help="state-action pairs per saved chunk (default: %(default)s)")
    p.add_argument("--out", default="viability-out", metavar="DIR",
                   help="output folder (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="replace a different result in DIR")
    p.add_argument("--no-progress", action="store_true", dest="no_progress", help="no progress bar")
    p.add_argument("--no-plot", action="store_true", dest="no_plot", help="no PNG")
    p.set_defaults(func=cmd_viability)
    return p


def prepare_viability(args):
    """Check the command line and return ``(states, actions, params, config, settings)``;
    raises :class:`UsageError` before anything is compiled."""
    from ..analyses.viability import ViabilityError, check_inputs

    states = axis_items(args.state or [DEFAULT_STATE], "--state")
    actions = axis_items(args.action, "--action")
    sets = parse_sets(args.set)
    for name in ("seed", "amplitude"):
        if name in sets:
            raise UsageError(f"--set {name}: the viability map runs on flat ground")
    take_sets(args, sets, (("controller", "controller"), ("strategy", "strategy"), ("ts_mode", "ts")))
    for name in list(states) + list(actions):
        if name in sets:
            raise UsageError(f"{name} is both an axis and fixed (--set {name})")
    args.controller, strategy = control_of(args.controller, args.strategy)
    config = accuracy_config(args.dt, args.tol, n_strides=1)
    try:
        params = validate(Params.paper(strategy=strategy, controller=args.controller,
                                       **({"ts_mode": args.ts} if args.ts else {}), **sets))
    except ValueError as e:
        raise UsageError(f"--set: {e}") from None
    try:
        check_inputs(states, actions, params)
    except ViabilityError as e:
        raise UsageError(str(e)) from None
    if not (1 <= args.chunk <= 1 << 20):
        raise UsageError(f"--chunk {args.chunk} is out of range: need 1 <= chunk <= 1048576")
    out = check_out_dir(args.out)
    settings = {"nc": os.path.join(out, "viability.nc"), "png": os.path.join(out, "viability.png")}
    return states, actions, params, config, settings


def summary(ds, seconds: float | None = None) -> list[str]:
    """A few lines about a kernel Dataset: its size, failures, kernel and accuracy."""
    import numpy as np

    from ..model.records import OK, STATUSES
    from ..analyses.viability import kernel_bounds

    sdims = ds.attrs["state_dims"].split()
    adims = ds.attrs.get("action_dims", "").split()
    n = int(ds.Q_F.size)
    shape = " x ".join(f"{d} {ds.sizes[d]}" for d in sdims + adims)
    lines = [f"{n} state-action pairs ({shape}), one stride each"]
    reasons, counts = np.unique(ds.fail_reason.values, return_counts=True)
    fails = sorted(((int(c), str(r)) for r, c in zip(reasons, counts) if r != STATUSES[OK]), reverse=True)
    lines.append(f"  failed {100 * float(ds.Q_F.values.mean()):.1f} %"
                 + ("; " + ", ".join(f"{r} {c}" for c, r in fails) if fails else ""))
    bounds = ", ".join(f"{d} {lo:.4g}-{hi:.4g}" for d, (lo, hi) in kernel_bounds(ds).items())
    lines.append(f"  viability kernel: {100 * float(ds.S_V.values.mean()):.1f} % of the states"
                 f" ({bounds}); viable pairs {100 * float(ds.Q_V.values.mean()):.1f} %; "
                 f"largest measure {float(ds.S_M.values.max()):.3f}; "
                 f"{int(ds.attrs['kernel_iterations'])} iteration(s)")
    lines.append(f"  accuracy: largest estimated apex error {float(ds.err_est.values.max()):.2g} "
                 f"(m, m/s); stance step {float(ds.dt.values.min()):.3g}-{float(ds.dt.values.max()):.3g} s")
    if seconds is not None:
        lines.append(f"  wall time {seconds:.2f} s ({n / max(seconds, 1e-9):.0f} strides/s)")
    return lines


def cmd_viability(args) -> int:
    """``slipjax viability``: validate, compute the map and its kernel, write, draw."""
    import time

    from ..engine.edge import import_while_compiling
    from ..engine.store import partial_dir
    from ..analyses.viability import ViabilityError, kernel, transition_map

    states, actions, params, config, st = prepare_viability(args)
    t0 = time.perf_counter()
    try:
        with import_while_compiling("slipjax.plot", not args.no_plot):  # beside XLA's compile
            ds = transition_map(states, actions, params, config=config, out=st["nc"],
                                progress=not args.no_progress, chunk=args.chunk,
                                overwrite=args.overwrite, finish=kernel)  # written once
    except ViabilityError as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted: finished chunks are kept in {partial_dir(st['nc'])}/; run the same "
              "command again to resume", file=sys.stderr)
        return 130
    seconds = time.perf_counter() - t0
    print(f"{PROG} viability: " + "\n".join(summary(ds, seconds)))
    warn_coarse(ds.status.values)
    return write_outputs(ds, st["nc"], st["png"], None if args.no_plot else "viability_figure",
                         nc_written=True)
