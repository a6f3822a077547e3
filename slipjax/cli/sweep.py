"""``slipjax sweep``: evaluate a grid of configurations, summarise it and draw the heatmap.

Exit status: 0 when the sweep ran (whatever the runs did); 2 for a bad command line,
config file or result file (found before anything is compiled); 1 if an output could not
be written; 130 when interrupted.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import jax

from ..engine.edge import DEFAULT_CHUNK
from ..model.params import Params, validate
from .common import (
    AMPLITUDE_MAX,
    CONTROLLERS,
    OK,
    PROG,
    STATUSES,
    STRATEGIES,
    TERRAIN_KINDS,
    TERRAIN_SETTINGS,
    TOL_DEFAULT,
    TS_MODES,
    UsageError,
    accuracy_config,
    axis_items,
    check_terrain_sets,
    config_axis,
    control_of,
    count,
    load_config,
    number,
    parse_sets,
    warn_coarse,
)

SWEEP_EPILOG = """\
axes (--grid NAME=VALUES, repeatable; the dimensions of the result, in this order):
  any parameter of --set below (m, k, c, r0, g, mu, y_des, xd_des, x0, y0, vx0,
  theta_td, dt_imp), the categorical strategy, controller, ts_mode, and the terrain's
  terrain, seed, amplitude [m], step [m] (stair height / pit depth), and sigma [m]
  or a [m] of stochastic ground (terrain=stochastic, docs/model.md#stochastic-ground: the ground changes by
  dh at each apex, Gaussian of std sigma or uniform on [-a, a], i.i.d. per stride;
  runs of any length go in blocks of strides: --strides 2000 --grid seed=0:4096
  gives a survival curve in fail_stride).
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
_SWEEP_DEFAULTS = {"strides": 30, "chunk": DEFAULT_CHUNK, "out": "sweep.nc"}  # --tol, --dt: none


def load_sweep_config(path: str) -> dict:
    """Read a sweep config file (TOML) into a dict of flag values; raise :class:`UsageError`
    for an unreadable file, bad TOML, an unknown key or a value of the wrong type."""
    cfg: dict = {}
    for key, k, value in load_config(path, SWEEP_KEYS):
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
                cfg[k] = {n: config_axis(n, v, f"config file {path}: [{k}]")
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
                    "spread over the devices, resumable), write it as NetCDF with its stability\n"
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
    p.add_argument("--terrain", choices=TERRAIN_KINDS, default=None,
                   help="terrain of every configuration unless gridded (default: flat)")
    p.add_argument("--strategy", choices=STRATEGIES, default=None,
                   help="energy compensation unless gridded (default: vsc; none with "
                        "--controller fixed)")
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="hfc (default) or fixed, as in 'slipjax run'")
    p.add_argument("--ts", choices=TS_MODES, default=None, dest="ts",
                   help="Ts of Eq. 6: paper (default) or measured")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="set",
                   help="a fixed parameter (repeatable; names as in 'slipjax run', "
                        "step [m] for the stairs and the pit, and terrain=KIND as --terrain)")
    p.add_argument("--strides", type=count, default=None, metavar="N",
                   help="strides per run (default: 30)")
    p.add_argument("--tol", type=number, default=None, metavar="TOL",
                   help=f"accuracy: every apex height and speed within TOL (m, m/s) of the exact "
                        f"solution; each configuration's stance step is chosen for it (default: "
                        f"{TOL_DEFAULT:g})")
    p.add_argument("--dt", type=number, default=None, metavar="S",
                   help="force one stance RK4 step [s] for every configuration instead of --tol "
                        "(one it is too coarse for ends with status step_too_coarse)")
    p.add_argument("--chunk", type=count, default=None, metavar="N",
                   help=f"configurations per compiled chunk (default: {DEFAULT_CHUNK})")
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
    p.add_argument("--num-processes", type=count, default=None, metavar="N", dest="num_processes")
    p.add_argument("--process-id", type=count, default=None, metavar="I", dest="process_id")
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
    m["from_file"] = [k for k in ("tol", "dt") if getattr(args, k) is None and k in cfg]
    for k in ("overwrite", "no_progress", "no_plot", "records"):
        m[k] = bool(getattr(args, k)) or bool(cfg.get(k, False))
    for name, choices in (("terrain", TERRAIN_KINDS), ("strategy", STRATEGIES),
                          ("controller", CONTROLLERS), ("ts", TS_MODES)):
        if m[name] is not None and m[name] not in choices:
            raise UsageError(f"{name} must be one of {', '.join(choices)}; got {m[name]!r}")
    grid = dict(cfg.get("grid", {}))
    grid.update(axis_items(args.grid, "--grid"))
    zipped = axis_items(args.zip, "--zip") if args.zip else dict(cfg.get("zip", {}))
    m["grid"], m["zip"] = grid, zipped
    m["set"] = list(cfg.get("set", [])) + list(args.set)
    return m


def prepare_sweep(args):
    """Check the command line of ``sweep`` and build its :class:`~slipjax.analyses.sweep.SweepSpec`.

    Everything is validated here, in NumPy, before anything is compiled; returns
    ``(spec, settings)``. Raises :class:`UsageError`.
    """
    from ..results.metrics import Tolerance
    from ..analyses.sweep import SweepError, SweepSpec

    m = _merge_sweep_args(args)
    grid, zipped = m["grid"], m["zip"]
    axes = list(grid) + list(zipped)
    step_items = [s for s in m["set"] if s.partition("=")[0].strip() == "step"]
    kind_items = [s for s in m["set"] if s.partition("=")[0].strip() == "terrain"]
    sets = parse_sets([s for s in m["set"] if s not in step_items and s not in kind_items])
    for item in kind_items:  # --set terrain=KIND, as --terrain KIND
        kind = item.partition("=")[2].strip()
        if kind not in TERRAIN_KINDS:
            raise UsageError(f"--set {item}: terrain must be one of {', '.join(TERRAIN_KINDS)}")
        if "terrain" in sets and sets["terrain"] != kind:
            raise UsageError(f"--set terrain={kind} contradicts --set terrain={sets['terrain']}")
        sets["terrain"] = kind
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
    controller, strategy = control_of(m["controller"], m["strategy"])
    terrain = m["terrain"] or "flat"
    kinds = {terrain} if "terrain" not in axes else {
        str(t) for t in list(grid.get("terrain", [])) + list(zipped.get("terrain", []))}
    check_terrain_sets([n for n in TERRAIN_SETTINGS if n in sets], kinds,
                       "this sweep's terrain " + ", ".join(sorted(kinds)))
    note = (f" ({' and '.join(m['from_file'])} from config file {args.config})"
            if m["from_file"] else "")
    config = accuracy_config(m["dt"], m["tol"], note=note, n_strides=m["strides"])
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
                         step=sets.get("step"), sigma=sets.get("sigma"), a=sets.get("a"),
                         config=config, tol=Tolerance(), chunk=m["chunk"],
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
    settings = {"out": out, "png": os.path.splitext(out)[0] + ".png",
                "overwrite": m["overwrite"], "progress": not m["no_progress"],
                "plot": not m["no_plot"], "dist": dist, "strategy": strategy,
                "controller": controller, "terrain": terrain}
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
    fails = sorted(((int(c), str(r)) for r, c in zip(reasons, counts) if r != STATUSES[OK]),
                   reverse=True)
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
            # the lead gathers every chunk and writes the dataset after the others are
            # done, while they wait at the shutdown barrier: allow it an hour (default 300 s)
            jax.distributed.initialize(coordinator_address=coord, num_processes=nproc,
                                       process_id=pid, shutdown_timeout_seconds=3600)
        except Exception as e:  # noqa: BLE001 - one line, whatever went wrong
            print(f"{PROG}: error: jax.distributed.initialize failed: "
                  f"{str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
            return 1
    from ..engine.store import partial_dir
    from ..analyses.sweep import SweepError, run_sweep
    from ..engine.edge import import_while_compiling

    out = st["out"]
    existed = os.path.exists(out) and not st["overwrite"]
    part = partial_dir(out)
    saved = len([f for f in os.listdir(part) if f.startswith("chunk_")]) \
        if os.path.isdir(part) and not st["overwrite"] else 0
    t0 = time.perf_counter()
    try:
        with import_while_compiling("slipjax.plot", st["plot"]):  # the heatmap's imports beside XLA's compile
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
            from .. import plot

            x, y = plot.pick_axes(ds)
            plot.stability_map(ds, x, y, path=st["png"])
            written.append(st["png"])
        except OSError as e:
            print(f"{PROG}: error: could not write the heatmap: {e}", file=sys.stderr)
            return 1
    print("wrote: " + ", ".join(written))
    return 0
