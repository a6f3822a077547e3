"""The ``slipjax`` command line: ``slipjax run`` (more subcommands can be added).

A thin wrapper over the public API. Structure: :func:`build_parser` makes an argparse
parser with one subparser per subcommand; each subcommand has an ``add_<name>_parser``
function that registers its options and a ``cmd_<name>(args) -> int`` function that
runs it. :func:`main` parses, dispatches and turns every command-line error into one
line ``slipjax: error: ...`` on stderr with exit status 2 (no traceback).

Exit status of ``slipjax run``: 0 whenever the simulation ran, whatever its outcome (a
fall is a result, reported in the table and the JSON); 2 for a bad command line (found
before anything is compiled); 1 if an output could not be written after the run.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile

import jax

from . import __version__, report, scenarios
from .params import CONTROLLERS, FLOAT_FIELDS, STRATEGIES, TS_MODES, Params, SimConfig, validate

PROG = "slipjax"
TERRAIN_SETTINGS = ("seed", "amplitude")  # --set names that go to the terrain
ROUGH = ("rough", "rough-smooth")
CATEGORICAL = {"strategy": STRATEGIES, "controller": CONTROLLERS, "ts_mode": TS_MODES}
SET_NAMES = FLOAT_FIELDS + tuple(CATEGORICAL) + TERRAIN_SETTINGS
AMPLITUDE_MAX = 10.0  # [m]


class UsageError(Exception):
    """A bad command line: reported as one line ``slipjax: error: ...``, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors raise :class:`UsageError` instead of printing usage."""

    def error(self, message):
        raise UsageError(f"{message} (see '{self.prog} --help')")


# --------------------------------------------------------------------------- helpers


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def _count(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def parse_sets(items: list[str]) -> dict[str, object]:
    """Parse ``--set NAME=VALUE`` items into a dict (later items win).

    Model parameters become floats, ``strategy``/``controller``/``ts_mode`` stay strings,
    ``seed`` an integer >= 0 and ``amplitude`` a float in [0, 10] m. Raises
    :class:`UsageError` for an unknown name (listing the valid ones) or a bad value.
    """
    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name:
            raise UsageError(f"--set needs NAME=VALUE, got {item!r}")
        if name not in SET_NAMES:
            raise UsageError(f"unknown parameter {name!r} in --set {item}; valid names: "
                             + ", ".join(SET_NAMES))
        if name in CATEGORICAL:
            if text not in CATEGORICAL[name]:
                raise UsageError(f"--set {item}: {name} must be one of "
                                 + ", ".join(CATEGORICAL[name]))
            out[name] = text
            continue
        try:
            value = float(text)
        except ValueError:
            raise UsageError(f"--set {item}: {text!r} is not a number") from None
        if name == "seed":
            if not (math.isfinite(value) and value == int(value) and 0 <= value < 2**63):
                raise UsageError(f"--set {item}: seed must be an integer >= 0")
            out[name] = int(value)
        elif name == "amplitude":
            if not (math.isfinite(value) and 0.0 <= value <= AMPLITUDE_MAX):
                raise UsageError(f"--set {item}: amplitude={value:g} is out of range: need "
                                 f"0 <= amplitude <= {AMPLITUDE_MAX:g} m")
            out[name] = value
        else:
            out[name] = value
    return out


def _check_out_dir(path: str) -> str:
    """Create ``path`` if needed and check that a file can be written in it."""
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".slipjax-write-test-"):
            pass
    except OSError as e:
        raise UsageError(f"--out {path}: cannot write there ({e.strerror or e})") from None
    return path


def _check_json_path(path: str) -> str:
    """Check that ``path`` can be written (its folder exists and is writable)."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise UsageError(f"--json {path}: is a directory")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".slipjax-write-test-"):
            pass
    except OSError as e:
        raise UsageError(f"--json {path}: cannot write there ({e.strerror or e})") from None
    return path


def save_stance_for(dt: float) -> int:
    """Stance samples to keep per stride for plots: 0.6 s of stance at step ``dt``, >= 64."""
    return int(min(20000, max(64, math.ceil(0.6 / dt) + 8)))


# ------------------------------------------------------------------------------- run

_FIXED_THETA = Params._field_defaults["theta_td"]

RUN_EPILOG = f"""\
parameters for --set (SI units; defaults are the paper preset of SPEC §1):
  m [kg], k [N/m], c [N s/m], r0 [m], g [m/s^2], mu [s] (Eq. 7 gain),
  y_des [m] (apex height above the foothold), xd_des [m/s] (0: hopping),
  x0 [m], y0 [m] (initial apex height above the ground), vx0 [m/s],
  theta_td [rad] (touchdown angle of --controller fixed; default {_FIXED_THETA:g} rad),
  dt_imp [s] (RIC impulse duration), strategy, controller, ts_mode,
  and for the rough and rough-smooth terrains: seed (integer, default 0),
  amplitude [m] (default 0.02).
  Each value is checked against its allowed range before anything is compiled.

scenarios:
""" + "\n".join(f"  {name:<13} {text}" for name, text in scenarios.DESCRIPTIONS.items()) + """

outputs in --out, named <scenario>-<strategy> (<scenario>-fixed for --controller fixed):
  .png         paper-style figure (as Figs. 11/13/15): COM trajectory over the terrain
               and horizontal speed, phase portrait, apex-height and speed errors
  -motion.png  stick-figure motion sequence (as Figs. 10/12/14)
  .csv         the records, one row per apex n (with stride n); empty cell = missing
--json PATH writes the records, the metrics and their units as JSON (null = missing).
Errors are signed fractions in the data and % in the table.

exit status: 0 when the simulation ran, whatever its outcome (a fall is a result);
2 for a bad command line; 1 if an output could not be written.
"""


def add_run_parser(sub) -> argparse.ArgumentParser:
    """Register ``slipjax run``."""
    p = sub.add_parser(
        "run", help="simulate one scenario and report it (table, figures, CSV, JSON)",
        description="Simulate one SLIP runner under Hybrid Feedback Control (Han et al. 2014)\n"
                    "on a named scenario from the paper's preset and initial conditions, print\n"
                    "a per-stride summary, and write the figures and the records.",
        epilog=RUN_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", choices=scenarios.NAMES, default="flat",
                   help="the experiment (default: flat)")
    p.add_argument("--strategy", choices=STRATEGIES, default=None,
                   help="energy compensation: vsc (Eqs. 14-15), cfc (Eq. 13), ric (Eq. 12), none "
                        "(default: vsc; none for hop-open and --controller fixed)")
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="hfc (Hybrid Feedback Control, default) or fixed: the passive SLIP at "
                        f"touchdown angle theta_td (default {_FIXED_THETA:g} rad, set it with "
                        "--set theta_td=...), no compensation")
    p.add_argument("--ts", choices=TS_MODES, default=None, dest="ts_mode",
                   help="Ts of Eq. 6: paper, pi sqrt(m/k) (default), or measured, the previous "
                        "stance's duration")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="sets",
                   help="override a parameter (repeatable); names below")
    p.add_argument("--strides", type=_count, default=30, metavar="N",
                   help="number of strides, apex to apex (default: 30)")
    p.add_argument("--dt", type=_number, default=SimConfig._field_defaults["dt"], metavar="S",
                   help="stance RK4 step [s] (default: %(default)g)")
    p.add_argument("--out", default=os.path.join(".", "slipjax-out"), metavar="DIR",
                   help="folder for the figures and the CSV (default: ./slipjax-out/)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the records as JSON")
    p.add_argument("--no-plots", action="store_true", help="skip the figures (CSV still written)")
    p.add_argument("--quiet", action="store_true", help="do not print the summary table")
    p.set_defaults(func=cmd_run)
    return p


def prepare_run(args) -> tuple[scenarios.Scenario, SimConfig, dict]:
    """Check the command line of ``run`` and build its scenario and configuration.

    Everything is validated here, in NumPy, before anything is compiled. Raises
    :class:`UsageError`.
    """
    sets = parse_sets(args.sets)
    for name, option in (("strategy", "--strategy"), ("controller", "--controller"),
                         ("ts_mode", "--ts")):
        if name in sets:
            given = getattr(args, name)
            if given is not None and given != sets[name]:
                raise UsageError(f"--set {name}={sets[name]} contradicts {option} {given}")
            setattr(args, name, sets.pop(name))
    controller = args.controller or "hfc"
    if controller == "fixed":
        if args.strategy not in (None, "none"):
            raise UsageError(f"--controller fixed applies no compensation; it cannot be combined "
                             f"with --strategy {args.strategy} (leave --strategy out or use none)")
        strategy = "none"
    else:
        strategy = args.strategy or ("none" if args.scenario == "hop-open" else "vsc")
    terrain_kw = {k: sets.pop(k) for k in TERRAIN_SETTINGS if k in sets}
    if terrain_kw and args.scenario not in ROUGH:
        raise UsageError(f"--set {', '.join(terrain_kw)}: only the rough and rough-smooth "
                         f"terrains take them, not scenario {args.scenario}")
    config = SimConfig(n_strides=args.strides, dt=args.dt, save_stance=save_stance_for(args.dt)
                       if (0 < args.dt <= 0.05) else 64)
    try:
        config.check()
    except ValueError as e:
        msg = str(e).replace("n_strides=", "--strides ").replace("dt=", "--dt ")
        raise UsageError(msg) from None
    try:
        sc = scenarios.get(args.scenario, args.strides, controller=controller, strategy=strategy,
                           **({"ts_mode": args.ts_mode} if args.ts_mode else {}), **terrain_kw,
                           **sets)
        validate(sc.params)
    except ValueError as e:
        raise UsageError(str(e)) from None
    notes = {}
    if "theta_td" in sets and controller != "fixed":
        notes["theta_td"] = "theta_td only acts with --controller fixed"
    if "dt_imp" in sets and strategy != "ric":
        notes["dt_imp"] = "dt_imp only acts with --strategy ric"
    settings = dict(controller=controller, strategy=strategy, overrides={**sets, **terrain_kw},
                    notes=notes)
    return sc, config, settings


def cmd_run(args) -> int:
    """``slipjax run``: simulate, print the summary, write figures, CSV and JSON."""
    from .runner import run  # here: keeps `--help` fast

    sc, config, settings = prepare_run(args)
    out_dir = _check_out_dir(args.out)
    json_path = _check_json_path(args.json) if args.json else None
    for text in settings["notes"].values():
        print(f"{PROG}: warning: {text}", file=sys.stderr)

    rec = run(sc.params, sc.terrain, config)

    p = sc.params
    stem = f"{sc.name}-{'fixed' if settings['controller'] == 'fixed' else settings['strategy']}"
    over = ", ".join(f"{k}={v}" for k, v in settings["overrides"].items())
    title = (f"slipjax run: scenario {sc.name} ({scenarios.DESCRIPTIONS[sc.name]})\n"
             f"  controller {settings['controller']}, strategy {settings['strategy']}, "
             f"Ts {TS_MODES[int(p.ts_mode)]}, dt {config.dt:g} s, {config.n_strides} strides; "
             f"y_des {float(p.y_des):g} m, xd_des {float(p.xd_des):g} m/s"
             + (f"\n  overrides: {over}" if over else ""))
    if not args.quiet:
        report.print_summary(rec, p, title=title)
    extra = dict(slipjax_version=__version__, description=scenarios.DESCRIPTIONS[sc.name],
                 overrides=settings["overrides"])
    if sc.name in ROUGH:
        extra["terrain"] = dict(seed=int(settings["overrides"].get("seed", 0)),
                                amplitude=float(settings["overrides"].get("amplitude", 0.02)))
    written = []
    try:
        csv_path = os.path.join(out_dir, stem + ".csv")
        report.write_csv(csv_path, rec, p)
        written.append(csv_path)
        if json_path:
            report.write_json(json_path, report.records_dict(
                rec, p, scenario=sc.name, dt=config.dt, extra=extra))
            written.append(json_path)
        if not args.no_plots:
            from . import plot  # matplotlib only when plotting

            fig = os.path.join(out_dir, stem + ".png")
            plot.paper_figure(rec, p, sc.terrain, fig, dt=config.dt, scenario=sc.name)
            written.append(fig)
            mot = os.path.join(out_dir, stem + "-motion.png")
            plot.motion_sequence(rec, p, sc.terrain, mot, dt=config.dt, scenario=sc.name)
            written.append(mot)
    except OSError as e:
        print(f"{PROG}: error: could not write an output: {e}", file=sys.stderr)
        return 1
    if not args.quiet:
        print("wrote: " + ", ".join(written))
    return 0


# ------------------------------------------------------------------------------ main


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser, one subparser per subcommand (each sets ``func``)."""
    parser = _Parser(prog=PROG, description="Batched, differentiable SLIP runners under Hybrid "
                                            "Feedback Control (Han et al. 2014), in JAX.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    add_run_parser(sub)
    parser.commands = tuple(sub.choices)  # the subcommand names, for messages
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``slipjax`` console script; returns the exit status."""
    jax.config.update("jax_enable_x64", True)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            raise UsageError(f"a command is required: {', '.join(parser.commands)} "
                             f"(see '{PROG} --help')")
        return int(args.func(args))
    except UsageError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
