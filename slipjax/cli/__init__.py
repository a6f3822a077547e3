"""The ``slipjax`` command line: ``slipjax run``, ``slipjax sweep``, ``slipjax plot`` (and more).

A thin wrapper over the public API. Structure: :func:`build_parser` makes an argparse
parser with one subparser per subcommand; each subcommand lives in its own module
(:mod:`~slipjax.cli.run`, :mod:`~slipjax.cli.sweep`, :mod:`~slipjax.cli.plot`,
:mod:`~slipjax.cli.gradcheck`, :mod:`~slipjax.cli.tune`, :mod:`~slipjax.cli.viability`, :mod:`~slipjax.cli.mfpt`) with an ``add_<name>_parser``
function that registers its options and a ``cmd_<name>(args) -> int`` function that
runs it; what they share is in :mod:`~slipjax.cli.common`, and no command module imports
another. :func:`main` parses, dispatches and turns every command-line error into one
line ``slipjax: error: ...`` on stderr with exit status 2 (no traceback).

Exit status of ``slipjax run``: 0 whenever the simulation ran, whatever its outcome (a
fall is a result, reported in the table and the JSON); 2 for a bad command line (found
before anything is compiled); 1 if an output could not be written after the run.
"""

from __future__ import annotations

import argparse
import sys

from .. import __version__
from .common import PROG, Parser, UsageError, parse_sets
from .gradcheck import add_gradcheck_parser, cmd_gradcheck
from .plot import add_plot_parser, cmd_plot
from .run import add_run_parser, cmd_run, prepare_run
from .sweep import add_sweep_parser, cmd_sweep, load_sweep_config, prepare_sweep, sweep_summary
from .tune import add_tune_parser, cmd_tune, prepare_tune
from .mfpt import add_mfpt_parser, cmd_mfpt, prepare_mfpt
from .viability import add_viability_parser, cmd_viability, prepare_viability

__all__ = [
    "PROG", "UsageError", "add_gradcheck_parser", "add_plot_parser", "add_run_parser",
    "add_sweep_parser", "add_tune_parser", "build_parser", "cmd_gradcheck", "cmd_plot", "cmd_run",
    "cmd_sweep", "cmd_tune", "load_sweep_config", "main", "parse_sets", "prepare_run",
    "prepare_sweep", "prepare_tune", "prepare_viability", "sweep_summary", "add_viability_parser",
    "cmd_viability", "add_mfpt_parser", "cmd_mfpt", "prepare_mfpt",
]


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser, one subparser per subcommand (each sets ``func``)."""
    parser = Parser(prog=PROG, description="Batched, differentiable SLIP runners under Hybrid "
                                           "Feedback Control (Han et al. 2014), in JAX.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    add_run_parser(sub)
    add_sweep_parser(sub)
    add_plot_parser(sub)
    add_gradcheck_parser(sub)
    add_tune_parser(sub)
    add_viability_parser(sub)
    add_mfpt_parser(sub)
    parser.commands = tuple(sub.choices)  # the subcommand names, for messages
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``slipjax`` console script; returns the exit status."""
    from ..engine.edge import setup

    # float64, the compilation cache, one JAX device per core (the sweep flags below, once
    # the command is known: they are for run and sweep only)
    setup(sweep_flags=False)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            raise UsageError(f"a command is required: {', '.join(parser.commands)} "
                             f"(see '{PROG} --help')")
        if args.command in ("run", "sweep", "viability", "mfpt"):
            from ..engine.devices import use_sweep_flags

            use_sweep_flags()  # XLA:CPU options for sweeps (SLIPJAX_SWEEP_FLAGS=0 turns them off)
        return int(args.func(args))
    except UsageError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
