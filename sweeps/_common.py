"""Scaffolding shared by the grid sweeps in ``sweeps/`` (not a study of its own).

The scripts ``gain_stiffness.py``, ``terrains.py``, ``strategies.py`` and ``roughness.py``
all take the same options (``--n``, ``--strides``, ``--out``, ``--chunk``, ``--overwrite``,
``--no-progress``, and for the rough-ground ones ``--seeds``), name their outputs after
the options that differ from the defaults, run one :func:`slipjax.analyses.sweep.run_sweep`,
write its stability map and print a headline, a summary and the files written. A script
imports this module from its own folder::

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import _common
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Callable, Iterable

from slipjax.analyses.sweep import SweepError, SweepSpec, run_sweep
from slipjax.engine.edge import import_while_compiling

SCRIPT_CHUNK = 512
"""The study scripts' chunk since their first version, half the library's
(``slipjax.engine.edge.DEFAULT_CHUNK``, which ran 4096 configurations warm in 0.71-0.84 s
against 0.87-0.97 s at 512). Kept: the chunk is part of a sweep's fingerprint, and a new
default would make every finished result in sweeps-out/ "a different sweep"."""


def parser(prog: str, doc: str, n: int, strides: int, seeds: int | None = None,
           seeds_help: str = "rough-ground seeds") -> argparse.ArgumentParser:
    """The argument parser of a sweep script, with the options every sweep shares.

    ``prog`` is the script's name, ``doc`` its docstring (the first paragraph becomes the
    description), ``n`` and ``strides`` the defaults of ``--n`` and ``--strides``. With
    ``seeds`` a default, ``--seeds`` is added too (help: ``seeds_help``). Options are in
    the order --n, [--seeds,] --strides, --out, --chunk, --overwrite, --no-progress.
    """
    ap = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=n, help=f"grid points per axis (default: {n})")
    if seeds is not None:
        ap.add_argument("--seeds", type=int, default=seeds,
                        help=f"{seeds_help} (default: {seeds})")
    ap.add_argument("--strides", type=int, default=strides,
                    help=f"strides per run (default: {strides})")
    ap.add_argument("--out", default="sweeps-out", help="output folder (default: sweeps-out/)")
    ap.add_argument("--chunk", type=int, default=SCRIPT_CHUNK,
                    help=f"configurations per chunk (default: {SCRIPT_CHUNK})")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace a result of a different sweep")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def parse(ap: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    """Parse ``argv`` with ``ap`` and check ``--n >= 2`` (and ``--seeds >= 1`` if present).

    A bad value ends the program through ``ap.error`` (usage, message, exit status 2).
    """
    args = ap.parse_args(argv)
    if args.n < 2:
        ap.error("--n must be at least 2")
    if getattr(args, "seeds", 1) < 1:
        ap.error("--seeds must be at least 1")
    return args


def output_name(stem: str, args: argparse.Namespace, n: int, seeds: int | None = None,
                strides: int | None = None) -> str:
    """The file stem of a sweep's outputs: ``stem`` plus a suffix per non-default option.

    ``-n<N>`` when ``args.n != n``; ``-s<S>`` when ``seeds`` is given and ``args.seeds``
    differs from it; ``-<K>strides`` when ``strides`` is given and ``args.strides``
    differs from it (in this order). Options given as None never add a suffix.
    """
    name = stem + ("" if args.n == n else f"-n{args.n}")
    if seeds is not None and args.seeds != seeds:
        name += f"-s{args.seeds}"
    if strides is not None and args.strides != strides:
        name += f"-{args.strides}strides"
    return name


def run(prog: str, args: argparse.Namespace, name: str, spec: SweepSpec,
        axes: tuple[str, str], headline: Callable[[object], str],
        summary: Callable[[object], Iterable[str]], **map_kw) -> int:
    """Run a sweep script's sweep, write its stability map and print the report.

    Creates ``args.out`` and writes ``<name>.nc`` there with :func:`run_sweep` (resuming or
    loading a finished result unless ``args.overwrite``). A :class:`SweepError` is printed
    as ``<prog>: error: <message>`` on stderr and gives the exit status 2. Otherwise it
    writes ``<name>.png`` with :func:`slipjax.plot.stability_map` (``axes`` and
    ``map_kw``), prints ``<prog>: <headline(ds)>: <timing>`` (the wall time and
    configurations per second, or that the finished result was loaded), the lines of
    ``summary(ds)`` indented by two spaces and ``wrote: <nc>, <png>``, and returns 0.
    """
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, name + ".nc")
    done = os.path.exists(path) and not args.overwrite
    t0 = time.perf_counter()
    try:
        with import_while_compiling("slipjax.plot"):  # the map's imports beside XLA's compile
            ds = run_sweep(spec, path, overwrite=args.overwrite, progress=not args.no_progress)
    except SweepError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    png = os.path.join(args.out, name + ".png")
    from slipjax import plot  # (imported beside the compile above when one ran)

    plot.stability_map(ds, *axes, path=png, **map_kw)
    n = ds.survived.size
    print(f"{prog}: {headline(ds)}: "
          + ("loaded the finished result" if done else f"{wall:.1f} s ({n / wall:.0f} configs/s)"))
    for line in summary(ds):
        print("  " + line)
    print(f"wrote: {path}, {png}")
    return 0


def runs(values, mask) -> list[tuple[float, float]]:
    """Contiguous runs of ``values`` where ``mask`` holds, as (first, last) pairs of floats."""
    out, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if (not m or i == len(mask) - 1) and start is not None:
            out.append((float(values[start]), float(values[i if m else i - 1])))
            start = None
    return out
