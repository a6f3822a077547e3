"""``slipjax plot``: draw the stability heatmap of a sweep result (``slipjax sweep``).

Exit status: 0 when the figure was written; 2 for a bad command line or a file that is
not a sweep result; 1 if the figure could not be written.
"""

from __future__ import annotations

import argparse
import os
import sys

from .common import PROG, UsageError


def add_plot_parser(sub) -> argparse.ArgumentParser:
    """Register ``slipjax plot``."""
    p = sub.add_parser(
        "plot", help="draw the stability heatmap of a sweep result",
        description="Draw the stability map of a sweep result (slipjax sweep): outcome with\n"
                    "the failure reason, survival and convergence, strides to converge and\n"
                    "final error, the base operating point marked, one row per facet value.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Dimensions other than x, y and the facet are reduced per cell: fractions for\n"
               "survival and convergence, the most frequent outcome, medians for the\n"
               "strides to converge and the final error.")
    p.add_argument("result", metavar="RESULT.nc", help="a result file of 'slipjax sweep'")
    p.add_argument("--x", default=None, metavar="DIM",
                   help="horizontal axis (default: mu if present, else the first dimension)")
    p.add_argument("--y", default=None, metavar="DIM",
                   help="vertical axis (default: k if present, else the second dimension)")
    p.add_argument("--facet", default=None, metavar="NAME",
                   help="a dimension (or coordinate such as terrain of a zipped case) drawn as "
                        "rows; 'none' for none (default: terrain or strategy when present)")
    p.add_argument("--out", default=None, metavar="PNG", help="the figure (default: RESULT.png)")
    p.set_defaults(func=cmd_plot)
    return p


def cmd_plot(args) -> int:
    """``slipjax plot``: open a sweep result and draw :func:`slipjax.plot.stability_map`."""
    from ..analyses.sweep import RESULT_VARIABLES, SweepError, open_result

    path = args.result
    if os.path.isdir(path):
        raise UsageError(f"{path}: is a directory, not a result file")
    try:
        ds = open_result(path)
    except SweepError as e:
        raise UsageError(str(e)) from None
    lacking = [v for v in RESULT_VARIABLES if v not in ds.variables]
    if ds.attrs.get("title") != "slipjax sweep" or lacking:
        what = f"no variable {lacking[0]!r}" if lacking else "no 'slipjax sweep' title"
        raise UsageError(f"{path} is not a slipjax sweep result ({what})")
    dims = list(ds["survived"].dims)
    from .. import plot

    x0, y0 = plot.pick_axes(ds)
    x = args.x or (x0 if args.y != x0 else y0)
    y = args.y or next((d for d in (y0, x0) if d not in (None, x)), None)
    for flag, name in (("--x", x), ("--y", y)):
        if name is not None and name not in dims:
            raise UsageError(f"{flag} {name}: not a dimension of {path} (dimensions: "
                             f"{', '.join(dims)})")
    if x == y:
        raise UsageError(f"--x and --y are both {x}")
    facet = args.facet
    if facet is not None and facet.lower() == "none":
        facet = False
    elif facet is not None:
        if facet not in dims and facet not in ds.coords:
            raise UsageError(f"--facet {facet}: not a dimension or coordinate of {path} "
                             f"(dimensions: {', '.join(dims)})")
        if facet in (x, y):
            raise UsageError(f"--facet {facet}: it is already the x or y axis")
    png = args.out or os.path.splitext(path)[0] + ".png"
    if os.path.isdir(png):
        raise UsageError(f"--out {png}: is a directory")
    if not os.path.isdir(os.path.dirname(os.path.abspath(png))):
        raise UsageError(f"--out {png}: its folder does not exist")
    try:
        plot.stability_map(ds, x, y, facet=facet, path=png)
    except ValueError as e:
        raise UsageError(str(e)) from None
    except OSError as e:
        print(f"{PROG}: error: could not write {png}: {e}", file=sys.stderr)
        return 1
    print(f"wrote: {png}")
    return 0
