"""The ``slipjax`` command line: ``slipjax run``, ``slipjax sweep``, ``slipjax plot`` (and more).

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
import numpy as np

from . import __version__, report, scenarios
from .params import CONTROLLERS, FLOAT_FIELDS, STRATEGIES, TS_MODES, Params, SimConfig, validate
from .terrain import KINDS as T_KINDS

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


def add_accuracy_options(p) -> None:
    """``--tol`` and ``--dt``, the same on every command that simulates (SPEC §8)."""
    p.add_argument("--tol", type=_number, default=SimConfig._field_defaults["tol"], metavar="TOL",
                   help="accuracy: every apex height and speed within TOL (m, m/s) of the exact "
                        "solution; each sample's stance step is chosen for it (default: %(default)g)")
    p.add_argument("--dt", type=_number, default=None, metavar="S",
                   help="force one stance RK4 step [s] for every sample instead (a sample it is "
                        "too coarse for ends with status step_too_coarse)")


def config_error(e: ValueError) -> "UsageError":
    """A :class:`SimConfig` error in the command line's words."""
    msg = str(e).replace("n_strides=", "--strides ").replace("dt=", "--dt ").replace("tol=", "--tol ")
    return UsageError(msg)


def warn_coarse(status) -> None:
    """Tell how many samples a forced ``--dt`` was too coarse for (status ``step_too_coarse``)."""
    from .integrate import STEP_TOO_COARSE

    n = int(np.sum(np.asarray(status) == STEP_TOO_COARSE))
    if n:
        print(f"{PROG}: warning: --dt is too coarse for {n} sample(s) (status step_too_coarse: "
              "not simulated); leave --dt out to choose the step from --tol", file=sys.stderr)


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
    add_accuracy_options(p)
    p.add_argument("--out", default=os.path.join(".", "slipjax-out"), metavar="DIR",
                   help="folder for the figures and the CSV (default: ./slipjax-out/)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the records as JSON")
    p.add_argument("--no-plots", action="store_true", help="skip the figures (CSV still written)")
    p.add_argument("--animate", nargs="?", const="gif", default=None, choices=("gif", "mp4"),
                   help="also write an animation SCENARIO-STRATEGY.gif (default) or .mp4 (needs "
                        "ffmpeg) into --out: body, spring leg, foot, ground, COM trail")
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
    config = SimConfig(n_strides=args.strides, dt=args.dt, tol=args.tol)
    try:
        config.check()
    except ValueError as e:
        raise config_error(e) from None
    try:
        sc = scenarios.get(args.scenario, args.strides, controller=controller, strategy=strategy,
                           **({"ts_mode": args.ts_mode} if args.ts_mode else {}), **terrain_kw,
                           **sets)
        validate(sc.params)
    except ValueError as e:
        raise UsageError(str(e)) from None
    # stance samples for the figures: 0.6 s at the smallest step the run may take (its
    # refinement divides the step by up to 4 per round)
    from .accuracy import stance_step

    h = float(stance_step(sc.params, config)) / (1.0 if config.dt is not None else 4.0)
    config = config._replace(save_stance=save_stance_for(h))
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
    warn_coarse(rec.status)

    p = sc.params
    stem = f"{sc.name}-{'fixed' if settings['controller'] == 'fixed' else settings['strategy']}"
    over = ", ".join(f"{k}={v}" for k, v in settings["overrides"].items())
    title = (f"slipjax run: scenario {sc.name} ({scenarios.DESCRIPTIONS[sc.name]})\n"
             f"  controller {settings['controller']}, strategy {settings['strategy']}, "
             f"Ts {TS_MODES[int(p.ts_mode)]}, dt {float(rec.dt):.3g} s "
             f"({'forced' if config.dt is not None else f'for tol {config.tol:g}'}; "
             f"err_est {float(rec.err_est):.2g}), {config.n_strides} strides; "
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
                rec, p, scenario=sc.name, extra=dict(extra, accuracy_tol=config.tol)))
            written.append(json_path)
        if not args.no_plots:
            from . import plot  # matplotlib only when plotting

            fig = os.path.join(out_dir, stem + ".png")
            plot.paper_figure(rec, p, sc.terrain, fig, scenario=sc.name)
            written.append(fig)
            mot = os.path.join(out_dir, stem + "-motion.png")
            plot.motion_sequence(rec, p, sc.terrain, mot, scenario=sc.name)
            written.append(mot)
        if args.animate:
            from . import plot  # matplotlib only when plotting

            ext = args.animate
            if ext == "mp4":
                import shutil

                if shutil.which("ffmpeg") is None:
                    print(f"{PROG}: warning: ffmpeg not found; writing a GIF instead of MP4",
                          file=sys.stderr)
                    ext = "gif"
            anim = os.path.join(out_dir, f"{stem}.{ext}")
            plot.animate(rec, p, sc.terrain, anim, scenario=sc.name)
            written.append(anim)
    except OSError as e:
        print(f"{PROG}: error: could not write an output: {e}", file=sys.stderr)
        return 1
    if not args.quiet:
        print("wrote: " + ", ".join(written))
    return 0


# ----------------------------------------------------------------------------- sweep

SWEEP_EPILOG = """\
axes (--grid NAME=VALUES, repeatable; the dimensions of the result, in this order):
  any parameter of --set below (m, k, c, r0, g, mu, y_des, xd_des, x0, y0, vx0,
  theta_td, dt_imp), the categorical strategy, controller, ts_mode, and the terrain's
  terrain, seed, amplitude [m] and step [m] (stair height / pit depth).
  VALUES is START:STOP:NUM (an inclusive linspace of NUM values), A:B (the integers
  A, A+1, ..., B-1: seed=0:8 is eight seeds) or a list a,b,c (numbers, or names
  for categorical axes: strategy=vsc,cfc,ric,none, terrain=flat,rough).
  --zip NAME=a,b,c (repeatable, equal lengths) sweeps its axes together as one
  dimension 'case'.

config file (slipjax sweep CONFIG.toml): its keys mirror the flags, e.g.
  out = "result.nc"          strides = 30          terrain = "flat"
  strategy = "vsc"           controller = "hfc"    tol = 1e-6     chunk = 1024
  overwrite = false          no_progress = false   records = false
  [grid]                     [zip]                 [set]
  mu = "0:0.3:12"            terrain = ["flat", "sunken"]      c = 20
  k = [2000, 6000, 20000]    step = [0.05, 0.05]               amplitude = 0.03
  Flags given on the command line override the file (a --grid axis replaces the
  file's axis of that name). Relative paths are relative to the current directory.

result: a NetCDF file (xarray / h5netcdf) with one dimension per axis and the
variables survived, converged, fail_reason, fail_stride, strides_to_converge,
final_err_h, final_err_v (signed fractions; missing where the run failed), and
more; finished chunks are kept in RESULT.partial/ and a rerun of the same sweep
resumes there. RESULT.png beside it is the heatmap (see 'slipjax plot').

exit status: 0 when the sweep ran (whatever the runs did); 2 for a bad command
line, config file or result file (found before anything is compiled); 1 if an
output could not be written.
"""

SWEEP_KEYS = ("grid", "zip", "set", "terrain", "strategy", "controller", "ts", "strides", "dt", "tol",
              "chunk", "out", "overwrite", "no_progress", "no_plot", "records", "coordinator",
              "num_processes", "process_id")
_SWEEP_DEFAULTS = dict(strides=30, dt=None, tol=SimConfig._field_defaults["tol"], chunk=1024,
                       out="sweep.nc")


def _axis_items(items: list[str], flag: str) -> dict[str, object]:
    """Parse ``--grid`` / ``--zip`` items ``NAME=VALUES`` into name -> values (in order)."""
    from .sweep import SweepError, linspace_axis

    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name:
            raise UsageError(f"{flag} needs NAME=VALUES, got {item!r}")
        if name in out:
            raise UsageError(f"{flag} {name}: axis {name!r} is given twice")
        try:
            out[name] = linspace_axis(text)
        except SweepError as e:
            raise UsageError(f"{flag} {name}: {e}") from None
    return out


def _config_axis(name: str, value, where: str):
    """An axis of a config file: a string (as on the command line), a list, or a scalar."""
    from .sweep import SweepError, linspace_axis

    if isinstance(value, str):
        try:
            return linspace_axis(value.strip())
        except SweepError as e:
            raise UsageError(f"{where}: axis {name}: {e}") from None
    if isinstance(value, list):
        if not all(isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in value):
            raise UsageError(f"{where}: axis {name}: values must be numbers or names")
        return value
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [value]
    raise UsageError(f"{where}: axis {name}: need a string like \"0:0.3:12\" or a list")


def load_sweep_config(path: str) -> dict:
    """Read a sweep config file (TOML) into a dict of flag values; raise :class:`UsageError`
    for an unreadable file, bad TOML, an unknown key or a value of the wrong type."""
    import tomllib

    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise UsageError(f"config file {path}: no such file") from None
    except OSError as e:
        raise UsageError(f"config file {path}: cannot read it ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"config file {path}: invalid TOML ({e})") from None
    cfg: dict = {}
    for key, value in raw.items():
        k = key.replace("-", "_")
        if k not in SWEEP_KEYS:
            raise UsageError(f"config file {path}: unknown key {key!r}; valid keys: "
                             + ", ".join(SWEEP_KEYS))
        where = f"config file {path}: key {key!r}"
        if k in ("grid", "zip", "set"):
            if not isinstance(value, dict):
                raise UsageError(f"{where} must be a table ([{k}])")
            if k == "set":
                for n, v in value.items():
                    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                        raise UsageError(f"{where}: {n} must be a number or a name")
                cfg[k] = [f"{n}={v}" for n, v in value.items()]
            else:
                cfg[k] = {n: _config_axis(n, v, f"config file {path}: [{k}]")
                          for n, v in value.items()}
        elif k in ("strides", "chunk", "num_processes", "process_id"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise UsageError(f"{where} must be an integer, got {value!r}")
            cfg[k] = value
        elif k in ("dt", "tol"):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise UsageError(f"{where} must be a number, got {value!r}")
            cfg[k] = float(value)
        elif k in ("overwrite", "no_progress", "no_plot", "records"):
            if not isinstance(value, bool):
                raise UsageError(f"{where} must be true or false, got {value!r}")
            cfg[k] = value
        else:
            if not isinstance(value, str):
                raise UsageError(f"{where} must be a string, got {value!r}")
            cfg[k] = value
    return cfg


def add_sweep_parser(sub) -> argparse.ArgumentParser:
    """Register ``slipjax sweep``."""
    p = sub.add_parser(
        "sweep", help="evaluate a grid of configurations and map where the runner is stable",
        description="Run a parameter sweep (a Cartesian grid over named axes, chunked, vmapped,\n"
                    "sharded over the devices, resumable), write it as NetCDF with its stability\n"
                    "metrics, print a summary and draw the heatmap beside it.\n"
                    "Example: slipjax sweep --grid mu=0:0.3:12 --grid k=2000:20000:12 "
                    "--out result.nc",
        epilog=SWEEP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", nargs="?", default=None, metavar="CONFIG.toml",
                   help="a sweep config file (keys mirror the flags; see below)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=VALUES",
                   help="a swept axis (repeatable): START:STOP:NUM, A:B or a,b,c")
    p.add_argument("--zip", action="append", default=[], metavar="NAME=a,b,c",
                   help="axes swept together as one dimension 'case' (repeatable)")
    p.add_argument("--terrain", choices=T_KINDS, default=None,
                   help="terrain of every configuration unless gridded (default: flat)")
    p.add_argument("--strategy", choices=STRATEGIES, default=None,
                   help="energy compensation unless gridded (default: vsc; none with "
                        "--controller fixed)")
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="hfc (default) or fixed, as in 'slipjax run'")
    p.add_argument("--ts", choices=TS_MODES, default=None, dest="ts",
                   help="Ts of Eq. 6: paper (default) or measured")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="set",
                   help="a fixed parameter (repeatable; names as in 'slipjax run', and "
                        "step [m] for the stairs and the pit)")
    p.add_argument("--strides", type=_count, default=None, metavar="N",
                   help="strides per run (default: 30)")
    p.add_argument("--tol", type=_number, default=None, metavar="TOL",
                   help=f"accuracy: every apex height and speed within TOL (m, m/s) of the exact "
                        f"solution; each configuration's stance step is chosen for it (default: "
                        f"{_SWEEP_DEFAULTS['tol']:g})")
    p.add_argument("--dt", type=_number, default=None, metavar="S",
                   help="force one stance RK4 step [s] for every configuration instead (one it is "
                        "too coarse for ends with status step_too_coarse)")
    p.add_argument("--chunk", type=_count, default=None, metavar="N",
                   help="configurations per compiled chunk (default: 1024)")
    p.add_argument("--out", default=None, metavar="RESULT.nc",
                   help="the result file (default: sweep.nc); the heatmap goes to RESULT.png")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a result (or partial result) of a different sweep")
    p.add_argument("--records", action="store_true",
                   help="also keep the per-stride apex records in the result")
    p.add_argument("--no-progress", action="store_true", dest="no_progress",
                   help="no progress bar")
    p.add_argument("--no-plot", action="store_true", dest="no_plot", help="no heatmap PNG")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="jax.distributed coordinator (with --num-processes and --process-id)")
    p.add_argument("--num-processes", type=_count, default=None, metavar="N", dest="num_processes")
    p.add_argument("--process-id", type=_count, default=None, metavar="I", dest="process_id")
    p.set_defaults(func=cmd_sweep)
    return p


def _merge_sweep_args(args) -> dict:
    """The command line over the config file over the defaults, as one dict."""
    cfg = load_sweep_config(args.config) if args.config else {}
    m: dict = {}
    for k in ("terrain", "strategy", "controller", "ts", "strides", "dt", "tol", "chunk", "out",
              "coordinator", "num_processes", "process_id"):
        v = getattr(args, k)
        m[k] = v if v is not None else cfg.get(k, _SWEEP_DEFAULTS.get(k))
    for k in ("overwrite", "no_progress", "no_plot", "records"):
        m[k] = bool(getattr(args, k)) or bool(cfg.get(k, False))
    for name, choices in (("terrain", T_KINDS), ("strategy", STRATEGIES),
                          ("controller", CONTROLLERS), ("ts", TS_MODES)):
        if m[name] is not None and m[name] not in choices:
            raise UsageError(f"{name} must be one of {', '.join(choices)}; got {m[name]!r}")
    grid = dict(cfg.get("grid", {}))
    grid.update(_axis_items(args.grid, "--grid"))
    zipped = _axis_items(args.zip, "--zip") if args.zip else dict(cfg.get("zip", {}))
    m["grid"], m["zip"] = grid, zipped
    m["set"] = list(cfg.get("set", [])) + list(args.set)
    return m


def prepare_sweep(args):
    """Check the command line of ``sweep`` and build its :class:`~slipjax.sweep.SweepSpec`.

    Everything is validated here, in NumPy, before anything is compiled; returns
    ``(spec, settings)``. Raises :class:`UsageError`.
    """
    from .metrics import Tolerance
    from .sweep import SweepError, SweepSpec

    m = _merge_sweep_args(args)
    grid, zipped = m["grid"], m["zip"]
    axes = list(grid) + list(zipped)
    step_items = [s for s in m["set"] if s.partition("=")[0].strip() == "step"]
    sets = parse_sets([s for s in m["set"] if s not in step_items])
    step = None
    for item in step_items:
        try:
            step = float(item.partition("=")[2])
        except ValueError:
            raise UsageError(f"--set {item}: not a number") from None
        if not (math.isfinite(step) and 0.0 <= abs(step) <= AMPLITUDE_MAX):
            raise UsageError(f"--set {item}: step is out of range: need |step| <= "
                             f"{AMPLITUDE_MAX:g} m")
    if step is not None:
        sets["step"] = step
    for name in sets:
        if name in axes:
            raise UsageError(f"{name} is both swept (--grid/--zip {name}) and fixed (--set {name})")
    for name, option in (("strategy", "strategy"), ("controller", "controller"),
                         ("ts_mode", "ts"), ("terrain", "terrain")):
        given = m[option]
        if name in sets:
            if given is not None and given != sets[name]:
                raise UsageError(f"--set {name}={sets[name]} contradicts --{option} {given}")
            m[option] = given = sets.pop(name)
        if name in axes and given is not None:
            raise UsageError(f"--{option} {given} contradicts the swept axis {name}")
    controller = m["controller"] or "hfc"
    if controller == "fixed" and m["strategy"] not in (None, "none"):
        raise UsageError(f"--controller fixed applies no compensation; it cannot be combined "
                         f"with --strategy {m['strategy']} (leave --strategy out or use none)")
    strategy = m["strategy"] or ("none" if controller == "fixed" else "vsc")
    terrain = m["terrain"] or "flat"
    rough_somewhere = terrain in ROUGH or any(str(t) in ROUGH for t in
                                              list(grid.get("terrain", [])) +
                                              list(zipped.get("terrain", [])))
    for name in TERRAIN_SETTINGS:
        if name in sets and not rough_somewhere:
            raise UsageError(f"--set {name}: only the rough and rough-smooth terrains take it, "
                             f"and this sweep has none")
    try:
        config = SimConfig(n_strides=m["strides"], dt=m["dt"], tol=m["tol"]).check()
    except ValueError as e:
        raise config_error(e) from None
    fields = {k: v for k, v in sets.items() if k in Params._fields}
    try:
        base = validate(Params.paper(strategy=strategy, controller=controller,
                                     **({"ts_mode": m["ts"]} if m["ts"] else {}), **fields))
    except ValueError as e:
        raise UsageError(f"--set: {e}") from None
    if not (1 <= m["chunk"] <= 1 << 20):
        raise UsageError(f"--chunk {m['chunk']} is out of range: need 1 <= chunk <= 1048576")
    try:
        spec = SweepSpec(grid=grid, zip=zipped or None, base=base, terrain=terrain,
                         seed=int(sets.get("seed", 0)),
                         amplitude=float(sets.get("amplitude", 0.02)),
                         step=sets.get("step"), config=config, tol=Tolerance(), chunk=m["chunk"],
                         records=m["records"]).check()
    except (SweepError, ValueError) as e:
        raise UsageError(str(e)) from None
    dist = (m["coordinator"], m["num_processes"], m["process_id"])
    if any(v is not None for v in dist):
        if any(v is None for v in dist):
            raise UsageError("--coordinator, --num-processes and --process-id go together")
        host, sep, port = m["coordinator"].rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise UsageError(f"--coordinator {m['coordinator']!r}: need HOST:PORT")
        if m["num_processes"] < 1:
            raise UsageError(f"--num-processes {m['num_processes']}: need at least 1")
        if not 0 <= m["process_id"] < m["num_processes"]:
            raise UsageError(f"--process-id {m['process_id']}: need 0 <= I < --num-processes "
                             f"{m['num_processes']}")
    out = m["out"]
    if os.path.isdir(out):
        raise UsageError(f"--out {out}: is a directory; give a file name such as {out}/result.nc")
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise UsageError(f"--out {out}: folder {folder} does not exist")
    settings = dict(out=out, png=os.path.splitext(out)[0] + ".png", overwrite=m["overwrite"],
                    progress=not m["no_progress"], plot=not m["no_plot"], dist=dist,
                    strategy=strategy, controller=controller, terrain=terrain)
    return spec, settings


def sweep_summary(ds, seconds: float | None = None) -> list[str]:
    """A few lines about a sweep result: its size, survived %, converged %, the failure
    reasons, and (with ``seconds``) the wall time and configurations per second."""
    import numpy as np

    dims = list(ds["survived"].dims)
    n = int(np.prod([ds.sizes[d] for d in dims]))
    surv = float(ds["survived"].values.mean()) * 100
    conv = float(ds["converged"].values.mean()) * 100
    shape = " x ".join(f"{d} {ds.sizes[d]}" for d in dims)
    lines = [f"{n} configurations ({shape}), {int(ds.attrs.get('n_strides', 0))} strides each",
             f"  survived {surv:.1f} %, converged {conv:.1f} %"]
    reasons, counts = np.unique(ds["fail_reason"].values, return_counts=True)
    fails = sorted(((int(c), str(r)) for r, c in zip(reasons, counts) if r != "ok"), reverse=True)
    if fails:
        lines[-1] += "; failures: " + ", ".join(f"{r} {c}" for c, r in fails)
    if "err_est" in ds:
        err = ds["err_est"].values
        dt = ds["dt"].values
        lines.append(f"  accuracy: largest estimated apex error {float(err.max()):.2g} (m, m/s; tol "
                     f"{ds.attrs.get('accuracy_tol', float('nan')):g}); stance step "
                     f"{float(dt.min()):.3g}-{float(dt.max()):.3g} s")
    if seconds is not None:
        lines.append(f"  wall time {seconds:.1f} s ({n / max(seconds, 1e-9):.1f} configs/s)")
    return lines


def cmd_sweep(args) -> int:
    """``slipjax sweep``: validate, (join jax.distributed,) run, summarise, draw the heatmap."""
    import time

    spec, st = prepare_sweep(args)
    coord, nproc, pid = st["dist"]
    if coord is not None and nproc > 1:
        try:
            jax.distributed.initialize(coordinator_address=coord, num_processes=nproc,
                                       process_id=pid)
        except Exception as e:  # noqa: BLE001 - one line, whatever went wrong
            print(f"{PROG}: error: jax.distributed.initialize failed: "
                  f"{str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
            return 1
    from .sweep import SweepError, run_sweep

    out = st["out"]
    existed = os.path.exists(out) and not st["overwrite"]
    part = out + ".partial"
    saved = len([f for f in os.listdir(part) if f.startswith("chunk_")]) \
        if os.path.isdir(part) and not st["overwrite"] else 0
    t0 = time.perf_counter()
    try:
        ds = run_sweep(spec, out, overwrite=st["overwrite"], progress=st["progress"])
    except SweepError as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt as e:
        print(f"{PROG}: {e}" if str(e) else f"{PROG}: interrupted", file=sys.stderr)
        return 130
    seconds = time.perf_counter() - t0
    if ds is None:
        print(f"process {jax.process_index()} of {jax.process_count()}: its chunks are done; "
              f"process 0 writes {out}")
        return 0
    print(f"{PROG} sweep: " + "\n".join(sweep_summary(ds, seconds)))
    warn_coarse(ds["status"].values)
    if existed:
        print(f"  ({out} was already complete: nothing computed)")
    elif saved:
        print(f"  (resumed: {saved} chunks were already saved)")
    written = [out]
    if st["plot"]:
        try:
            from . import plot

            x, y = plot.pick_axes(ds)
            plot.stability_map(ds, x, y, path=st["png"])
            written.append(st["png"])
        except OSError as e:
            print(f"{PROG}: error: could not write the heatmap: {e}", file=sys.stderr)
            return 1
    print("wrote: " + ", ".join(written))
    return 0


# ------------------------------------------------------------------------------ plot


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
    from .sweep import SweepError, open_result

    path = args.result
    if os.path.isdir(path):
        raise UsageError(f"{path}: is a directory, not a result file")
    try:
        ds = open_result(path)
    except SweepError as e:
        raise UsageError(str(e)) from None
    needed = ("survived", "converged", "fail_reason", "strides_to_converge", "final_err_h",
              "final_err_v")
    lacking = [v for v in needed if v not in ds.variables]
    if ds.attrs.get("title") != "slipjax sweep" or lacking:
        what = f"no variable {lacking[0]!r}" if lacking else "no 'slipjax sweep' title"
        raise UsageError(f"{path} is not a slipjax sweep result ({what})")
    dims = list(ds["survived"].dims)
    from . import plot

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


# ------------------------------------------------------------------------------ main


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser, one subparser per subcommand (each sets ``func``)."""
    parser = _Parser(prog=PROG, description="Batched, differentiable SLIP runners under Hybrid "
                                            "Feedback Control (Han et al. 2014), in JAX.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    add_run_parser(sub)
    add_sweep_parser(sub)
    add_plot_parser(sub)
    from .cli_gradcheck import add_gradcheck_parser

    add_gradcheck_parser(sub)
    from .cli_tune import add_tune_parser

    add_tune_parser(sub)
    parser.commands = tuple(sub.choices)  # the subcommand names, for messages
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``slipjax`` console script; returns the exit status."""
    jax.config.update("jax_enable_x64", True)
    from .cache import enable

    enable()  # persistent compilation cache (SLIPJAX_CACHE=0 turns it off)
    from .devices import use_all_cores

    use_all_cores()  # one JAX device per core, for sweeps (SLIPJAX_DEVICES=1 turns it off)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            raise UsageError(f"a command is required: {', '.join(parser.commands)} "
                             f"(see '{PROG} --help')")
        if args.command in ("run", "sweep"):
            from .devices import use_sweep_flags

            use_sweep_flags()  # XLA:CPU options for sweeps (SLIPJAX_SWEEP_FLAGS=0 turns them off)
        return int(args.func(args))
    except UsageError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
