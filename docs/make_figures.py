"""Regenerate the README figures into docs/img/.

    python docs/make_figures.py            # reuses sweeps-out/*.nc when present
    python docs/make_figures.py --recompute

Writes ``docs/img/gain_stiffness.png`` (the mu x k stability map of
``sweeps/gain_stiffness.py``: its ``sweeps-out/gain_stiffness.nc`` if present, else the
sweep is run), ``docs/img/stairs-down.png`` (the paper-style figure of
``slipjax run --scenario stairs-down``), ``docs/img/floquet.png`` (``sweeps/floquet.py``:
its ``sweeps-out/floquet.nc`` if present, else recomputed on a small grid) and
``docs/img/flat.gif`` (an animation of 8 strides of flat running, ``slipjax.plot.animate``).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import sys
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMG = os.path.join(ROOT, "docs", "img")
SWEEPS_OUT = os.path.join(ROOT, "sweeps-out")


def _sweep_module(name: str):
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "sweeps", name + ".py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def gain_stiffness(recompute: bool) -> str:
    from slipjax import plot
    from slipjax.analyses.sweep import open_result

    nc = os.path.join(SWEEPS_OUT, "gain_stiffness.nc")
    if recompute or not os.path.exists(nc):
        os.makedirs(SWEEPS_OUT, exist_ok=True)
        _sweep_module("gain_stiffness").main(["--out", SWEEPS_OUT, "--no-progress"]
                                             + (["--overwrite"] if recompute else []))
    ds = open_result(nc)
    path = os.path.join(IMG, "gain_stiffness.png")
    plot.stability_map(ds, "mu", "k", path=path, dpi=90)
    return path


def stairs_down() -> str:
    from slipjax.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        status = main(["run", "--scenario", "stairs-down", "--out", tmp, "--quiet"])
        if status != 0:
            raise SystemExit(f"slipjax run --scenario stairs-down failed ({status})")
        path = os.path.join(IMG, "stairs-down.png")
        shutil.copyfile(os.path.join(tmp, "stairs-down-vsc.png"), path)
    return path


def floquet(recompute: bool) -> str:
    import xarray as xr

    from slipjax import plot

    nc = os.path.join(SWEEPS_OUT, "floquet.nc")
    path = os.path.join(IMG, "floquet.png")
    if recompute or not os.path.exists(nc):
        with tempfile.TemporaryDirectory() as tmp:
            _sweep_module("floquet").main(["--n", "12", "--out", tmp])
            shutil.copyfile(os.path.join(tmp, "floquet.png"), path)
        return path
    with xr.open_dataset(nc, engine="h5netcdf") as ds:
        ds = ds.load()
    plot.floquet_map(ds, path, title=f"{ds.attrs.get('strategy', 'vsc').upper()}, "
                                     f"ts_mode={ds.attrs.get('ts_mode', 'paper')}, flat ground: "
                                     f"Floquet spectral radius vs. "
                                     f"{ds.attrs.get('n_strides', 30)}-stride sweep")
    return path


def flat_gif(strides: int = 8) -> str:
    from slipjax import SimConfig, plot, run, scenarios

    sc = scenarios.get("flat", strides)
    rec = run(sc.params, sc.terrain, SimConfig(n_strides=strides, save_stance=128))
    path = os.path.join(IMG, "flat.gif")
    plot.animate(rec, sc.params, sc.terrain, path, fps=15, dpi=80, scenario="flat")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recompute", action="store_true",
                    help="rerun the sweeps even if sweeps-out/ holds their results")
    args = ap.parse_args(argv)
    os.makedirs(IMG, exist_ok=True)
    for make in (lambda: gain_stiffness(args.recompute), stairs_down,
                 lambda: floquet(args.recompute), flat_gif):
        t0 = time.perf_counter()
        path = make()
        print(f"wrote {os.path.relpath(path, ROOT)} ({os.path.getsize(path) / 1e3:.0f} kB, "
              f"{time.perf_counter() - t0:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
