"""``slipjax tune``: minimise the closed-loop objective over chosen parameters.

Registered by :func:`slipjax.cli.build_parser` through :func:`add_tune_parser`; follows
the conventions of :mod:`slipjax.cli.common` (every command-line error is one line
``slipjax: error: ...`` on stderr with exit status 2, found before anything is
compiled). A thin wrapper over :mod:`slipjax.analyses.tune`.

Options come from the command line, from an optional TOML file (``slipjax tune
CONFIG.toml``; keys are the long option names, see ``slipjax tune --help``), and from
the defaults, in that order of precedence.

Exit status: 0 when the tuning ran; 2 for a bad command line or configuration, or a
checkpoint in --out from a different tuning; 1 if an output could not be written.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time

from ..model.params import Params, validate
from ..analyses.survival import DEFAULT_WARMUP, WARMUP_MAX
from .common import (
    PARAM_UNITS,
    PROG,
    RANDOM_KINDS,
    TOL_DEFAULT,
    TRAINING_KINDS,
    UsageError,
    accuracy_config,
    add_ground_options,
    check_out_dir,
    control_of,
    count,
    ground_of,
    load_config,
    number,
    parse_sets,
)

MODES = ("forward", "reverse")
CHECKPOINT = "checkpoint.json"

OBJECTIVES = ("tracking", "survival")
TUNE_KINDS = TRAINING_KINDS + ("stochastic",)
# per objective: the defaults of the options that depend on it (None in DEFAULTS)
BY_OBJECTIVE = {"tracking": {"train_seeds": "0:8", "test_seeds": "100:108", "strides": 20},
                "survival": {"train_seeds": "0:64", "test_seeds": "100:164", "strides": 200}}

DEFAULTS = {"param": [], "terrain": "rough-smooth", "objective": None, "train_seeds": None,
            "test_seeds": None, "steps": 50, "strides": None, "warmup": None, "sigma": None,
            "a": None, "dt": None, "tol": None, "lr": 0.1, "clip": 1.0, "optimizer": "adam",
            "mode": "forward", "checkpoint_strides": False, "patience": 10, "min_rel_improvement": 1e-4, "sets": [],
            "bounds": [], "out": None, "overwrite": False, "no_plots": False, "quiet": False}
# TOML key -> argparse dest (keys may also be written with '-' instead of '_')
TOML_KEYS = {"param": "param", "terrain": "terrain", "objective": "objective",
             "warmup": "warmup", "sigma": "sigma", "a": "a", "train_seeds": "train_seeds",
             "test_seeds": "test_seeds", "steps": "steps", "strides": "strides", "dt": "dt", "tol": "tol",
             "lr": "lr", "clip": "clip", "optimizer": "optimizer", "mode": "mode",
             "checkpoint_strides": "checkpoint_strides", "patience": "patience", "min_rel_improvement": "min_rel_improvement",
             "set": "sets", "bound": "bounds", "out": "out", "overwrite": "overwrite",
             "no_plots": "no_plots", "quiet": "quiet"}

TUNE_EPILOG = """\
tunable parameters and their default bounds (override with --bound NAME=LO:HI[:SCALE]):
{bounds}
  The optimiser works on an unconstrained z with p = lo + (hi - lo) sigmoid(z)
  (scale linear), or log p = log lo + (log hi - log lo) sigmoid(z) (scale log), so p
  never leaves its bounds; the start (the preset, or --set NAME=VALUE) must lie
  strictly inside.

objective tracking (the default except on stochastic ground): mean over strides and
samples of e_h^2 + e_v^2 (apex-height and speed errors of docs/model.md#metrics, as fractions), 1 per
apex a failed sample did not reach (defaults: 20 strides, seeds 0:8 and 100:108).
training set: one terrain per seed of --train-seeds (rough-smooth, rough; --set
amplitude=A, default 0.02 m), long enough for --strides; flat, sunken and stairs-down
are the single scenario terrain (seeds unused; the test set is then the same).
objective survival (--terrain stochastic; ground changes per stride of --sigma or
--a, docs/model.md#stochastic-ground): log10 of the escape rate per stride, -log10 of the mean first-passage
time, estimated smoothly by conditioning each stride's ground on not stubbing the foot
(slipjax.analyses.survival): one run per seed of --warmup flat strides (default 20) and then
--strides stochastic ones (defaults: 200 strides, seeds 0:64 and 100:164).
seed ranges are half-open: 0:8 is the eight seeds 0..7.

CONFIG.toml keys are the long option names (param = ["mu", "k"], train_seeds = "0:8",
steps = 50, out = "DIR", ...), plus tables [set] (NAME = VALUE) and [bound]
(NAME = "LO:HI" or [LO, HI] or [LO, HI, "log"]). Options on the command line win;
a relative out is relative to the current directory.

outputs in --out:
  history.csv      step, loss (training objective), one column per tuned parameter
  summary.json     params_initial, params_final (lowest training loss),
                   train_loss_initial, train_loss_final, test_loss_initial, test_loss_final
  tuning.png       loss and parameters against step
  checkpoint.json  written after every step; the same command resumes from it (with a
                   larger --steps it continues); a different tuning is refused unless
                   --overwrite

exit status: 0 when the tuning ran; 2 for a bad command line or configuration or a
mismatched checkpoint; 1 if an output could not be written.
"""


def _epilog() -> str:
    from ..analyses.tune import DEFAULT_BOUNDS

    lines = [f"  {n:<9} {b.lo:g} .. {b.hi:g} {PARAM_UNITS[n]} ({b.scale})"
             for n, b in DEFAULT_BOUNDS.items()]
    return TUNE_EPILOG.format(bounds="\n".join(lines))


def add_tune_parser(sub) -> argparse.ArgumentParser:
    """Register ``slipjax tune``."""
    from ..analyses.tune import OPTIMIZERS

    p = sub.add_parser(
        "tune", help="tune parameters by gradient descent on the closed-loop objective",
        description="Minimise the closed-loop objective (apex-height and speed errors over\n"
                    "many strides, a batch of terrains; or, on stochastic ground, the escape\n"
                    "rate, i.e. maximise the mean first-passage time) over chosen parameters\n"
                    "with an optax optimiser and exact gradients; report it on held-out terrains.",
        epilog=_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", nargs="?", default=None, metavar="CONFIG.toml",
                   help="optional TOML file with the options below")
    p.add_argument("--param", action="append", default=None, metavar="NAME",
                   help="a parameter to tune (repeatable), e.g. --param mu --param k")
    p.add_argument("--terrain", choices=TUNE_KINDS, default=None,
                   help="terrain of the training and test sets (default: rough-smooth)")
    p.add_argument("--objective", choices=OBJECTIVES, default=None,
                   help="tracking (apex errors; default) or survival (mean first-passage "
                        "time on --terrain stochastic, its default there)")
    add_ground_options(p)
    p.add_argument("--warmup", type=count, default=None, metavar="N",
                   help=f"survival: flat strides before the stochastic ones (default: "
                        f"{DEFAULT_WARMUP})")
    p.add_argument("--train-seeds", default=None, metavar="A:B",
                   help="seeds of the training terrains, half-open (default: 0:8; survival 0:64)")
    p.add_argument("--test-seeds", default=None, metavar="A:B",
                   help="seeds of the held-out terrains, half-open (default: 100:108; survival "
                        "100:164)")
    p.add_argument("--steps", type=count, default=None, metavar="N",
                   help="optimiser steps (default: 50)")
    p.add_argument("--strides", type=count, default=None, metavar="N",
                   help="strides per run, apex to apex (default: 20; survival: 200 stochastic "
                        "strides)")
    p.add_argument("--tol", type=number, default=None, metavar="TOL",
                   help=f"accuracy of every apex (m, m/s): each run's stance step is chosen from "
                        f"its parameters for it (default: {TOL_DEFAULT:g})")
    p.add_argument("--dt", type=number, default=None, metavar="S",
                   help="force one stance RK4 step [s] instead of --tol")
    p.add_argument("--lr", type=number, default=None, metavar="LR",
                   help="learning rate in z (default: 0.1)")
    p.add_argument("--clip", type=number, default=None, metavar="NORM",
                   help="clip the z-gradient to this global norm, 0 for none (default: 1)")
    p.add_argument("--optimizer", choices=OPTIMIZERS, default=None,
                   help="optax optimiser (default: adam)")
    p.add_argument("--mode", choices=MODES, default=None,
                   help="gradient: forward (jvp / jacfwd, default; best for a few parameters) or "
                        "reverse (the adjoint of each stance's recorded steps)")
    p.add_argument("--checkpoint-strides", action="store_true", default=None,
                   help="reverse mode: keep only the apex state between strides and run each "
                        "stride again in the backward pass (about 1.1x the forward memory "
                        "instead of 3.6x, at 1.1-1.8 times the time; docs/gradients.md)")
    p.add_argument("--patience", type=count, default=None, metavar="N",
                   help="stop after N steps without relative improvement, 0: never (default: 10)")
    p.add_argument("--min-rel-improvement", type=number, default=None, metavar="F",
                   help="relative improvement of the training loss that counts (default: 1e-4)")
    p.add_argument("--set", action="append", default=None, metavar="NAME=VALUE", dest="sets",
                   help="override a parameter or the amplitude, as in slipjax run (repeatable)")
    p.add_argument("--bound", action="append", default=None, metavar="NAME=LO:HI[:SCALE]",
                   dest="bounds", help="bounds of a tuned parameter, SCALE linear or log")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="folder for history.csv, summary.json, tuning.png, checkpoint.json")
    p.add_argument("--overwrite", action="store_true", default=None,
                   help="discard a checkpoint in --out from a different tuning")
    p.add_argument("--no-plots", action="store_true", default=None, help="skip tuning.png")
    p.add_argument("--quiet", action="store_true", default=None,
                   help="no progress bar or summary")
    p.set_defaults(func=cmd_tune)
    return p


# ----------------------------------------------------------------------- configuration


def _load_toml(path: str) -> dict:
    """Read a tune config file (TOML, :func:`~slipjax.cli.common.load_config`) into a dict
    of argparse dests; raise :class:`UsageError` for a value of the wrong type."""
    return {TOML_KEYS[k]: _toml_value(path, key, TOML_KEYS[k], value)
            for key, k, value in load_config(path, TOML_KEYS)}


def _toml_value(path, key, dest, value):
    where = f"config file {path}"

    def bad(need):
        raise UsageError(f"{where}: {key} must be {need}; got {value!r}")

    if dest == "param":
        value = [value] if isinstance(value, str) else value
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            bad("a name or a list of names")
        return list(value)
    if dest == "sets":
        if isinstance(value, dict):
            items = []
            for n, v in value.items():
                if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                    raise UsageError(f"{where}: set.{n} must be a number or a name; got {v!r}")
                items.append(f"{n}={v}")
            return items
        if isinstance(value, list) and all(isinstance(v, str) for v in value):
            return list(value)
        bad('a table [set] or a list of "NAME=VALUE"')
    if dest == "bounds":
        if not isinstance(value, dict):
            bad('a table [bound] of NAME = "LO:HI" or [LO, HI]')
        items = []
        for n, v in value.items():
            if isinstance(v, str):
                items.append(f"{n}={v}")
            elif isinstance(v, list) and 2 <= len(v) <= 3:
                items.append(f"{n}=" + ":".join(str(x) for x in v))
            else:
                raise UsageError(f"{where}: bound.{n} must be \"LO:HI\" or [LO, HI] or "
                                 f"[LO, HI, SCALE]; got {v!r}")
        return items
    if dest in ("terrain", "objective", "train_seeds", "test_seeds", "optimizer", "mode", "out"):
        if not isinstance(value, str):
            bad("a string")
        return value
    if dest in ("steps", "strides", "patience", "warmup"):
        if isinstance(value, bool) or not isinstance(value, int):
            bad("an integer")
        return value
    if dest in ("dt", "tol", "lr", "clip", "min_rel_improvement", "sigma", "a"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            bad("a number")
        return float(value)
    if not isinstance(value, bool):  # overwrite, no_plots, quiet, checkpoint_strides
        bad("true or false")
    return value


def _merge(args) -> argparse.Namespace:
    """Command line over the TOML file over :data:`DEFAULTS`."""
    file = _load_toml(args.config) if args.config else {}
    merged = dict(DEFAULTS)
    merged.update(file)
    given = {k: getattr(args, k) for k in DEFAULTS if getattr(args, k, None) is not None}
    for k in ("sets", "bounds"):  # lists: the file's items first, the command line's win
        if k in given:
            given[k] = list(file.get(k, [])) + given[k]
    merged.update(given)
    merged["explicit"] = set(file) | set(given)
    merged["from_file"] = set(file) - set(given)
    return argparse.Namespace(**merged)


def parse_bounds(items: list[str], names) -> dict:
    """``NAME=LO:HI[:SCALE]`` items -> {name: (lo, hi[, scale])} (later items win)."""
    from ..analyses import tune as TU

    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"--bound needs NAME=LO:HI[:SCALE], got {item!r}")
        if name not in names:
            raise UsageError(f"--bound {item}: {name} is not tuned (tuned: {', '.join(names)})")
        parts = [s.strip() for s in text.split(":")]
        if len(parts) not in (2, 3):
            raise UsageError(f"--bound {item}: need LO:HI or LO:HI:SCALE")
        try:
            lo, hi = float(parts[0]), float(parts[1])
        except ValueError:
            raise UsageError(f"--bound {item}: LO and HI must be numbers") from None
        b = (lo, hi) if len(parts) == 2 else (lo, hi, parts[2])
        try:
            TU.resolve_bounds([name], {name: b})
        except ValueError as e:
            raise UsageError(f"--bound {item}: {e}") from None
        out[name] = b
    return out


class Plan(dict):
    """Everything ``cmd_tune`` needs, checked (attribute access for convenience)."""

    __getattr__ = dict.__getitem__


def prepare_tune(args) -> Plan:
    """Check the command line of ``tune`` and build its problems, all before compiling.

    Raises :class:`~slipjax.cli.common.UsageError`.
    """
    from ..analyses import gradients as G
    from ..analyses import survival as S
    from ..analyses import tune as TU

    a = _merge(args)
    names = list(a.param)
    if not names:
        raise UsageError("give the parameters to tune with --param NAME (repeatable) or "
                         "param = [...] in CONFIG.toml; tunable: " + ", ".join(G.TUNABLE))
    for n in names:
        if n not in G.TUNABLE:
            raise UsageError(f"unknown parameter {n!r} for --param; tunable: "
                             + ", ".join(G.TUNABLE))
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UsageError(f"--param {dup[0]} is given more than once")
    if a.terrain not in TUNE_KINDS:
        raise UsageError(f"terrain must be one of {', '.join(TUNE_KINDS)}; "
                         f"got {a.terrain!r}")
    objective = a.objective or ("survival" if a.terrain == "stochastic" else "tracking")
    if objective not in OBJECTIVES:
        raise UsageError(f"objective must be one of {', '.join(OBJECTIVES)}; got {objective!r}")
    surviving = objective == "survival"
    if surviving and a.terrain != "stochastic":
        raise UsageError(f"--objective survival runs on stochastic ground: give --terrain "
                         f"stochastic (with --sigma or --a), not {a.terrain}")
    if not surviving and a.terrain == "stochastic":
        raise UsageError("--terrain stochastic: the tracking objective is not defined there "
                         "(every run eventually fails); use --objective survival")
    for key, value in BY_OBJECTIVE[objective].items():
        if getattr(a, key) is None:
            setattr(a, key, value)
    if not surviving:
        for key in ("warmup", "sigma", "a"):
            if getattr(a, key) is not None:
                raise UsageError(f"--{key}: only the survival objective (--terrain stochastic) "
                                 f"takes it")
    a.warmup = DEFAULT_WARMUP if a.warmup is None else a.warmup
    if not (0 <= a.warmup <= WARMUP_MAX):
        raise UsageError(f"--warmup {a.warmup} is out of range: need 0 <= warmup <= {WARMUP_MAX}")
    if a.mode not in MODES:
        raise UsageError(f"mode must be one of {', '.join(MODES)}; got {a.mode!r}")
    a.checkpoint_strides = bool(a.checkpoint_strides)
    if a.checkpoint_strides and a.mode != "reverse":
        raise UsageError(f"--checkpoint-strides is for --mode reverse (forward mode keeps no "
                         f"strides to checkpoint); got --mode {a.mode}")
    if a.optimizer not in TU.OPTIMIZERS:
        raise UsageError(f"optimizer must be one of {', '.join(TU.OPTIMIZERS)}; "
                         f"got {a.optimizer!r}")
    seeds = {}
    for key, opt in (("train_seeds", "--train-seeds"), ("test_seeds", "--test-seeds")):
        try:
            seeds[key] = TU.parse_seeds(getattr(a, key))
        except ValueError as e:
            raise UsageError(f"{opt}: {e}") from None
    if not (0 <= a.steps <= 1_000_000):
        raise UsageError(f"--steps {a.steps} is out of range: need 0 <= steps <= 1000000")
    if not (math.isfinite(a.lr) and a.lr > 0):
        raise UsageError(f"--lr {a.lr:g} is out of range: need lr > 0")
    if not (math.isfinite(a.clip) and a.clip >= 0):
        raise UsageError(f"--clip {a.clip:g} is out of range: need clip >= 0 (0: none)")
    if a.patience < 0:
        raise UsageError(f"--patience {a.patience} is out of range: need patience >= 0")
    if not (0 <= a.min_rel_improvement < 1):
        raise UsageError(f"--min-rel-improvement {a.min_rel_improvement:g} is out of range: "
                         f"need 0 <= F < 1")
    from_file = [k for k in ("tol", "dt") if k in a.from_file]
    cfg = accuracy_config(a.dt, a.tol, n_strides=a.strides, checkpoint_strides=a.checkpoint_strides, note=(
        f" ({' and '.join(from_file)} from config file {args.config})" if from_file else ""))
    sets = parse_sets(a.sets)
    control_of(sets.get("controller"), sets.get("strategy"))  # the refusal (names unchanged)
    if "seed" in sets:
        raise UsageError("--set seed: give the terrains' seeds with --train-seeds and "
                         "--test-seeds")
    ground = None
    if surviving:
        ground = ground_of(a, sets)
    else:
        for key in ("sigma", "a"):
            if key in sets:
                raise UsageError(f"--set {key}: only the survival objective (--terrain "
                                 f"stochastic) takes it")
    given_amplitude = "amplitude" in sets
    amplitude = sets.pop("amplitude", 0.02)
    if given_amplitude and a.terrain not in RANDOM_KINDS:
        raise UsageError(f"--set amplitude: only the rough and rough-smooth terrains take it, "
                         f"not terrain {a.terrain}")
    try:
        params = validate(Params.paper().replace(**sets))
    except ValueError as e:
        raise UsageError(str(e)) from None
    bounds = parse_bounds(a.bounds, names)
    try:
        bnds = TU.resolve_bounds(names, bounds)
    except ValueError as e:
        raise UsageError(str(e)) from None
    for n, b in zip(names, bnds):
        v = float(getattr(params, n))
        if not (b.lo < v < b.hi):
            raise UsageError(f"start {n}={v:g} is not strictly inside its bounds "
                             f"{b.lo:g}:{b.hi:g}; change it with --set {n}=VALUE or widen "
                             f"them with --bound {n}=LO:HI")
    if a.out is None:
        raise UsageError("give the output folder with --out DIR (or out = \"DIR\" in CONFIG.toml)")
    warnings = []
    random = a.terrain in RANDOM_KINDS or surviving
    if not random and {"train_seeds", "test_seeds"} & a.explicit:
        warnings.append(f"terrain {a.terrain} is one fixed profile: the seeds are unused and "
                        f"the test set is the training set")
    for n in names:
        if n in ("y_des", "xd_des") and not surviving:
            warnings.append(f"{n} is a target of the objective: tuning it redefines the errors "
                            f"being minimised")
    if "theta_td" in names and int(params.controller) != 1:
        warnings.append("theta_td only acts with --set controller=fixed: its gradient is 0")
    if "dt_imp" in names and int(params.strategy) != 2:
        warnings.append("dt_imp only acts with --set strategy=ric: its gradient is 0")

    out_dir = check_out_dir(a.out)
    try:
        if surviving:
            obj = S.Objective(ground[0], ground[1], a.warmup)
            train = S.problem(names, params, obj, seeds["train_seeds"], a.strides, cfg)
            test = S.problem(names, params, obj, seeds["test_seeds"], a.strides, cfg)
        else:
            train = TU.make_problem(names, params, a.terrain, seeds["train_seeds"], a.strides,
                                    amplitude=amplitude, cfg=cfg)
            test = (TU.make_problem(names, params, a.terrain, seeds["test_seeds"], a.strides,
                                    amplitude=amplitude, cfg=cfg) if random else None)
    except ValueError as e:
        raise UsageError(str(e)) from None
    meta = {"param": names, "terrain": a.terrain,
            "train_seeds": _range_text(seeds["train_seeds"]) if random else None,
            "amplitude": amplitude if a.terrain in RANDOM_KINDS else None, "strides": a.strides,
            "dt": a.dt, "tol": cfg.tol, "set": {k: v for k, v in sorted(sets.items())}}
    if surviving:  # (absent for tracking: older checkpoints still match)
        meta.update(objective=objective, ground=list(ground), warmup=a.warmup)
    clip = a.clip if a.clip > 0 else None
    ck_path = os.path.join(out_dir, CHECKPOINT)
    fp = TU.fingerprint(train, bnds, lr=a.lr, optimizer=a.optimizer, clip=clip, mode=a.mode,
                        meta=meta)
    resume_step = None
    if not a.overwrite:
        try:
            ck = TU.load_checkpoint(ck_path, fp)
        except TU.CheckpointMismatch as e:
            raise UsageError(str(e)) from None
        if ck is not None:
            resume_step = int(ck["step"])
            if resume_step > a.steps:
                raise UsageError(f"{ck_path} is already at step {resume_step}, beyond --steps "
                                 f"{a.steps}; use --overwrite to start again")
    return Plan(names=names, bounds=bnds, bounds_given=bounds, params=params, cfg=cfg,
                terrain=a.terrain, objective=objective, ground=ground, warmup=a.warmup,
                seeds=seeds, amplitude=amplitude, train=train, test=test,
                steps=a.steps, lr=a.lr, clip=clip, optimizer=a.optimizer, mode=a.mode,
                patience=a.patience, min_rel_improvement=a.min_rel_improvement, out=out_dir,
                checkpoint=ck_path, overwrite=bool(a.overwrite), meta=meta, warnings=warnings,
                resume_step=resume_step, no_plots=bool(a.no_plots), quiet=bool(a.quiet))


def _range_text(r: range) -> str:
    return f"{r.start}:{r.stop}"


# -------------------------------------------------------------------------------- run


def write_history_csv(path: str, history: dict) -> None:
    """``step, loss, <one column per tuned parameter>``, one row per step."""
    from ..analyses.tune import history_rows

    cols, rows = history_rows(history)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([r[0]] + [repr(float(v)) for v in r[1:]])


def cmd_tune(args) -> int:
    """``slipjax tune``: tune, evaluate on the held-out set, write the outputs."""
    from ..analyses import tune as TU

    plan = prepare_tune(args)
    for text in plan.warnings:
        print(f"{PROG}: warning: {text}", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        res = TU.tune(plan.train, bounds=plan.bounds, steps=plan.steps, lr=plan.lr,
                      optimizer=plan.optimizer, clip=plan.clip, mode=plan.mode,
                      patience=plan.patience, min_rel_improvement=plan.min_rel_improvement,
                      checkpoint=plan.checkpoint, overwrite=plan.overwrite,
                      progress=not plan.quiet, meta=plan.meta)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; {plan.checkpoint} holds the last finished step: run the "
              f"same command again to resume", file=sys.stderr)
        return 130
    if plan.test is None:  # a fixed terrain: the test set is the training set
        test_i, test_f = res.train_loss_initial, res.train_loss_final
    else:
        like = plan.train if plan.mode == "forward" else None  # its compiled program, where it fits
        test_i = TU.evaluate(plan.test, res.theta_initial, like)
        test_f = TU.evaluate(plan.test, res.theta_final, like)
    wall = time.perf_counter() - t0
    summary = {
        "params_initial": {n: float(v) for n, v in zip(res.names, res.theta_initial)},
        "params_final": {n: float(v) for n, v in zip(res.names, res.theta_final)},
        "train_loss_initial": res.train_loss_initial,
        "train_loss_final": res.train_loss_final,
        "test_loss_initial": float(test_i),
        "test_loss_final": float(test_f),
    }
    if plan.objective == "survival":  # the loss is log10 of the escape rate per stride
        summary["objective"] = "survival"
        for k in ("train", "test"):
            for when in ("initial", "final"):
                summary[f"{k}_mfpt_{when}"] = float(10.0 ** -summary[f"{k}_loss_{when}"])
    written = []
    try:
        path = os.path.join(plan.out, "history.csv")
        write_history_csv(path, res.history)
        written.append(path)
        path = os.path.join(plan.out, "summary.json")
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=1, allow_nan=False)
            fh.write("\n")
        written.append(path)
        if not plan.no_plots:
            from .. import plot  # matplotlib only when plotting

            path = os.path.join(plan.out, "tuning.png")
            plot.tuning_figure(res.history, path)
            written.append(path)
    except OSError as e:
        print(f"{PROG}: error: could not write an output: {e}", file=sys.stderr)
        return 1
    if not plan.quiet:
        _print_summary(plan, res, summary, wall)
        print("wrote: " + ", ".join(written + [plan.checkpoint]))
    return 0


def _print_summary(plan, res, summary, wall) -> None:
    seeds = (f"train seeds {_range_text(plan.seeds['train_seeds'])}, test seeds "
             f"{_range_text(plan.seeds['test_seeds'])}")
    if plan.objective == "survival":
        dist, scale = plan.ground
        where = (f"stochastic ground ({'sigma' if dist == 'gauss' else 'a'} {scale:g} m), "
                 f"{seeds}; survival objective (log10 escape rate); {plan.warmup} flat strides "
                 f"before the stochastic ones")
    elif plan.test is not None:
        where = f"{plan.terrain} (amplitude {plan.amplitude:g} m), {seeds}"
    else:
        where = f"{plan.terrain} (one fixed profile; test = train)"
    print(f"slipjax tune: {', '.join(res.names)} on {where}, {plan.cfg.n_strides} strides\n"
          f"  {plan.optimizer} lr {plan.lr:g}"
          f"{f', clip {plan.clip:g}' if plan.clip else ''}, {plan.mode}-mode gradients")
    how = ("early stop" if res.stopped_early else "done")
    print(f"  steps: {res.steps_done} ({how}; lowest training loss at step {res.best_step})"
          + (f", resumed from step {res.resumed_from}" if res.resumed_from is not None else "")
          + f"; {wall:.1f} s")
    print(f"  {'parameter':<10} {'initial':>12} {'final':>12}   bounds")
    for n, b in zip(res.names, res.bounds):
        print(f"  {n:<10} {summary['params_initial'][n]:>12.6g} {summary['params_final'][n]:>12.6g}"
              f"   {b.lo:g}:{b.hi:g} ({b.scale})")
    print(f"  {'objective':<10} {'initial':>12} {'final':>12}")
    for k in ("train", "test"):
        print(f"  {k:<10} {summary[f'{k}_loss_initial']:>12.6g} "
              f"{summary[f'{k}_loss_final']:>12.6g}")
    if plan.objective == "survival":
        print(f"  {'MFPT':<10} {'initial':>12} {'final':>12}   (strides, 10^-objective)")
        for k in ("train", "test"):
            print(f"  {k:<10} {summary[f'{k}_mfpt_initial']:>12.6g} "
                  f"{summary[f'{k}_mfpt_final']:>12.6g}")
    failed = res.history["failed"][res.best_step]
    trips = sum(res.history["trip_limit"])
    if failed or trips:
        print(f"  failed training samples at the final point: {failed}; trip_limit samples "
              f"over all steps: {trips}")
