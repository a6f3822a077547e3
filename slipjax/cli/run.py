"""``slipjax run``: simulate one scenario and report it (table, figures, CSV, JSON).

Exit status: 0 whenever the simulation ran, whatever its outcome (a fall is a result,
reported in the table and the JSON); 2 for a bad command line (found before anything is
compiled); 1 if an output could not be written after the run.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

from .. import __version__
from ..results import report
from ..model import scenarios
from ..model import terrain as T
from ..model.params import Params, SimConfig, validate
from .common import (
    CONTROLLERS,
    PROG,
    RANDOM_KINDS,
    SCENARIOS,
    STRATEGIES,
    TERRAIN_SETTINGS,
    TS_MODES,
    UsageError,
    accuracy_config,
    add_accuracy_options,
    check_json_path,
    check_out_dir,
    check_terrain_sets,
    control_of,
    count,
    parse_sets,
    warn_coarse,
)


def save_stance_for(dt: float) -> int:
    """Stance samples to keep per stride for plots: 0.6 s of stance at step ``dt``, >= 64."""
    return int(min(20000, max(64, math.ceil(0.6 / dt) + 8)))


_FIXED_THETA = Params._field_defaults["theta_td"]

RUN_EPILOG = f"""\
parameters for --set (SI units; defaults are the paper preset of docs/model.md#paper-preset):
  m [kg], k [N/m], c [N s/m], r0 [m], g [m/s^2], mu [s] (Eq. 7 gain),
  y_des [m] (apex height above the foothold), xd_des [m/s] (0: hopping),
  x0 [m], y0 [m] (initial apex height above the ground), vx0 [m/s],
  theta_td [rad] (touchdown angle of --controller fixed; default {_FIXED_THETA:g} rad),
  dt_imp [s] (RIC impulse duration), strategy, controller, ts_mode,
  and for the rough and rough-smooth terrains: seed (integer, default 0),
  amplitude [m] (default 0.02); for the stochastic terrain (docs/model.md#stochastic-ground: the ground
  changes by dh at each apex, i.i.d. per stride): seed, and either sigma [m]
  (Gaussian dh, 0 < sigma <= 1, default 0.02) or a [m] (dh uniform on [-a, a],
  0 < a <= 1).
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
    p.add_argument("--scenario", choices=SCENARIOS, default="flat",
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
    p.add_argument("--strides", type=count, default=30, metavar="N",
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
    controller, strategy = control_of(args.controller, args.strategy,
                                      "none" if args.scenario == "hop-open" else "vsc")
    terrain_kw = {k: sets.pop(k) for k in TERRAIN_SETTINGS if k in sets}
    check_terrain_sets(terrain_kw, [args.scenario], f"scenario {args.scenario}")
    config = accuracy_config(args.dt, args.tol, n_strides=args.strides)
    try:
        sc = scenarios.get(args.scenario, args.strides, controller=controller, strategy=strategy,
                           **({"ts_mode": args.ts_mode} if args.ts_mode else {}), **terrain_kw,
                           **sets)
        validate(sc.params)
    except ValueError as e:
        raise UsageError(str(e)) from None
    # stance samples for the figures: 0.6 s at the smallest step the run may take (its
    # refinement divides the step by up to 4 per round)
    from ..model.accuracy import stance_step

    h = float(stance_step(sc.params, config)) / (1.0 if config.dt is not None else 4.0)
    config = config._replace(save_stance=save_stance_for(h))
    notes = {}
    if "theta_td" in sets and controller != "fixed":
        notes["theta_td"] = "theta_td only acts with --controller fixed"
    if "dt_imp" in sets and strategy != "ric":
        notes["dt_imp"] = "dt_imp only acts with --strategy ric"
    settings = {"controller": controller, "strategy": strategy,
                "overrides": {**sets, **terrain_kw}, "notes": notes}
    return sc, config, settings


def cmd_run(args) -> int:
    """``slipjax run``: simulate, print the summary, write figures, CSV and JSON."""
    from ..engine.edge import import_while_compiling
    from ..engine.runner import run  # here: keeps `--help` fast

    sc, config, settings = prepare_run(args)
    out_dir = check_out_dir(args.out)
    json_path = check_json_path(args.json) if args.json else None
    for text in settings["notes"].values():
        print(f"{PROG}: warning: {text}", file=sys.stderr)

    figures = not args.no_plots or bool(args.animate)
    with import_while_compiling("slipjax.plot", figures):  # matplotlib beside XLA's compile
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
    extra = {"slipjax_version": __version__, "description": scenarios.DESCRIPTIONS[sc.name],
             "overrides": settings["overrides"]}
    if isinstance(sc.terrain, T.Stochastic):
        extra["terrain"] = {"seed": int(sc.terrain.seed), "dist": sc.terrain.dist,
                            ("sigma" if sc.terrain.dist == "gauss" else "a"): float(sc.terrain.scale)}
    elif sc.name in RANDOM_KINDS:
        extra["terrain"] = {"seed": int(settings["overrides"].get("seed", 0)),
                            "amplitude": float(settings["overrides"].get("amplitude", 0.02))}
    written = []
    try:
        csv_path = os.path.join(out_dir, stem + ".csv")
        report.write_csv(csv_path, rec, p)
        written.append(csv_path)
        if json_path:
            report.write_json(json_path, report.records_dict(
                rec, p, scenario=sc.name, extra=dict(extra, accuracy_tol=config.tol)))
            written.append(json_path)
        ground = sc.terrain  # the figures draw a profile of x: stochastic ground as it was met
        if isinstance(ground, T.Stochastic):
            n_run = int(rec.fail_stride) if int(rec.fail_stride) > 0 else config.n_strides
            ground = ground.profile(rec.apex_x[:n_run])
        if not args.no_plots:
            from .. import plot  # matplotlib only when plotting

            fig = os.path.join(out_dir, stem + ".png")
            plot.paper_figure(rec, p, ground, fig, scenario=sc.name)
            written.append(fig)
            mot = os.path.join(out_dir, stem + "-motion.png")
            plot.motion_sequence(rec, p, ground, mot, scenario=sc.name)
            written.append(mot)
        if args.animate:
            from .. import plot  # matplotlib only when plotting

            ext = args.animate
            if ext == "mp4":
                import shutil

                if shutil.which("ffmpeg") is None:
                    print(f"{PROG}: warning: ffmpeg not found; writing a GIF instead of MP4",
                          file=sys.stderr)
                    ext = "gif"
            anim = os.path.join(out_dir, f"{stem}.{ext}")
            plot.animate(rec, p, ground, anim, scenario=sc.name)
            written.append(anim)
    except OSError as e:
        print(f"{PROG}: error: could not write an output: {e}", file=sys.stderr)
        return 1
    if not args.quiet:
        print("wrote: " + ", ".join(written))
    return 0
