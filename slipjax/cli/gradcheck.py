"""``slipjax gradcheck``: forward mode, reverse mode and central differences, side by side.

A user's way to trust the gradients at their own operating point: for each parameter it
prints the derivative of the closed-loop objective (:mod:`slipjax.analyses.gradients`) by
``jax.jacfwd``, by ``jax.grad`` and by central finite differences (the step chosen and
printed), and their relative differences. Exit status 0 when all agree within
``--rtol`` (plus ``--atol`` for derivatives near zero), 1 when they do not, 2 for a bad
command line.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .common import (RANDOM_KINDS, SCENARIOS, TERRAIN_SETTINGS, TOL_DEFAULT, UsageError,
                     accuracy_config, control_of, count, number, parse_sets)


def add_gradcheck_parser(sub) -> argparse.ArgumentParser:
    """Register ``slipjax gradcheck``."""
    from ..analyses.gradients import TUNABLE

    ap = sub.add_parser(
        "gradcheck", help="check gradients of the closed-loop objective against finite differences",
        description=__doc__.splitlines()[0],
        epilog="Objective: mean over the strides of e_h^2 + e_v^2 (the errors of docs/model.md#metrics), a missing apex "
               "costing 1. The finite-difference step of a parameter p is --rel-step * max(|p|, 1e-3). "
               "On piecewise-constant ground (rough, sunken, stairs) the objective jumps where a "
               "foothold crosses a cell edge: pathwise and finite-difference derivatives can then "
               "disagree for a reason that is not a bug; prefer rough-smooth.")
    ap.add_argument("--param", action="append", metavar="NAME",
                    help=f"parameter to differentiate (repeatable; default mu); one of {', '.join(TUNABLE)}")
    ap.add_argument("--scenario", choices=SCENARIOS, default="flat")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a parameter or the terrain's seed/amplitude, as in slipjax run")
    ap.add_argument("--strides", type=count, default=10, help="strides in the objective (default 10)")
    ap.add_argument("--tol", type=number, default=None,
                    help="accuracy of every apex (m, m/s); the stance step is chosen from it and "
                         f"held fixed for the finite differences (default {TOL_DEFAULT:g})")
    ap.add_argument("--dt", type=number, default=None,
                    help="force one stance RK4 step [s] instead of --tol")
    ap.add_argument("--rtol", type=number, default=1e-5, help="relative tolerance (default 1e-5)")
    ap.add_argument("--atol", type=number, default=1e-10,
                    help="absolute tolerance for derivatives near zero (default 1e-10)")
    ap.add_argument("--rel-step", type=number, default=1e-6, help="relative finite-difference step")
    ap.set_defaults(func=cmd_gradcheck)
    return ap


def _prepare(args):
    from ..model import scenarios
    from ..analyses.gradients import TUNABLE, problem

    names = tuple(args.param or ["mu"])
    for n in names:
        if n not in TUNABLE:
            raise UsageError(f"--param {n}: not a differentiable parameter; valid names: {', '.join(TUNABLE)}")
    if len(set(names)) != len(names):
        raise UsageError("--param: a parameter is given twice")
    sets = parse_sets(args.set)
    control_of(sets.get("controller"), sets.get("strategy"))  # the refusal (names unchanged)
    terrain_kw = {k: sets.pop(k) for k in TERRAIN_SETTINGS if k in sets}
    if terrain_kw and args.scenario not in RANDOM_KINDS:
        raise UsageError(f"--set {next(iter(terrain_kw))} applies to rough terrains only")
    if not 1 <= args.strides <= 1000:
        raise UsageError(f"--strides {args.strides} is out of range: need 1 <= N <= 1000")
    for flag, v in (("--rtol", args.rtol), ("--atol", args.atol), ("--rel-step", args.rel_step)):
        if not (v > 0 and np.isfinite(v)):
            raise UsageError(f"{flag} must be a positive number")
    cfg = accuracy_config(args.dt, args.tol, n_strides=args.strides)
    try:
        sc = scenarios.get(args.scenario, args.strides, **terrain_kw, **sets)
        prob = problem(names, sc.params, sc.terrain, cfg, fix_step=True)
    except ValueError as e:
        raise UsageError(str(e)) from None
    return sc, prob


def cmd_gradcheck(args) -> int:
    """``slipjax gradcheck``: the three derivatives side by side; 0 if they agree, else 1."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..analyses.gradients import finite_difference, status_counts, theta_of, value_and_grad

    sc, prob = _prepare(args)
    theta = np.asarray(theta_of(prob))
    (val, (status, _)), g_fwd = value_and_grad(prob, mode="forward")
    (_, (status_r, _)), g_rev = value_and_grad(prob, mode="reverse")
    g_fd, steps = finite_difference(prob, rel_step=args.rel_step)
    g_fwd, g_rev = np.asarray(g_fwd), np.asarray(g_rev)
    print(f"gradcheck: scenario {sc.name}, {args.strides} strides, objective {float(val):.6e} "
          f"(samples: {status_counts(status)}; reverse-mode run: {status_counts(status_r)})")
    print(f"tolerance: |a - b| <= {args.rtol:g} * max(|a|, |b|) + {args.atol:g}")
    head = f"{'param':>8} {'value':>12} {'forward':>15} {'reverse':>15} {'central FD':>15} {'FD step':>10} " \
           f"{'|fwd-rev|/|.|':>13} {'|fwd-FD|/|.|':>13}"
    print(head)
    ok = True

    def rel(a, b):
        return abs(a - b) / max(abs(a), abs(b), 1e-300)

    def agree(a, b):
        return abs(a - b) <= args.rtol * max(abs(a), abs(b)) + args.atol

    for i, n in enumerate(prob.names):
        a, b, c = g_fwd[i], g_rev[i], g_fd[i]
        good = agree(a, b) and agree(a, c) and agree(b, c)
        ok &= good
        print(f"{n:>8} {theta[i]:12.6g} {a:15.8e} {b:15.8e} {c:15.8e} {steps[i]:10.2e} "
              f"{rel(a, b):13.2e} {rel(a, c):13.2e}{'' if good else '   DISAGREE'}")
    print("all agree" if ok else "gradients DISAGREE beyond the tolerance")
    sys.stdout.flush()
    return 0 if ok else 1
