"""Reference outputs for a change that must not change behaviour, and their comparison.

    python benchmarks/reference_outputs.py write DIR      # record them
    python benchmarks/reference_outputs.py compare A B    # after the change: A vs B

Recorded: ``slipjax run --json`` for every scenario and strategy (and the fixed
controller), 30 strides; the main sweep's dataset (``sweeps/gain_stiffness.py --n 16``,
flat, VSC, 30 strides); a short tuning history (``slipjax tune --param mu``, 6 Adam steps,
forward mode); the Floquet fixed point and multipliers at the paper point. ``compare``
prints, per output, whether it is bitwise identical and otherwise the largest difference.
"""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIOS = ("flat", "hop", "hop-open", "sunken", "stairs-down", "stairs-up", "rough", "rough-smooth")
STRATEGIES = ("vsc", "cfc", "ric", "none")

FLOQUET = r"""
import json, sys
import jax; jax.config.update("jax_enable_x64", True)
import numpy as np
from slipjax import Params
from slipjax.analyses.stability import floquet_batch
r = floquet_batch(Params.paper(mu=np.array([0.1]), k=np.array([6000.0])))
print(json.dumps({k: np.asarray(v).tolist() if np.asarray(v).dtype.kind != "c" else
                  [np.real(v).tolist(), np.imag(v).tolist()] for k, v in r._asdict().items()}))
"""


def _slipjax(*args, cwd=None):
    cmd = [sys.executable, "-m", "slipjax.cli", *args]  # the slipjax on PYTHONPATH, if set
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd or ROOT)
    if r.returncode != 0:
        raise RuntimeError(" ".join(cmd) + "\n" + r.stderr[-2000:])
    return r.stdout


def write(out: str) -> None:
    os.makedirs(out, exist_ok=True)
    for sc in SCENARIOS:
        for st in STRATEGIES + ("fixed",):
            extra = ["--controller", "fixed"] if st == "fixed" else ["--strategy", st]
            _slipjax("run", "--scenario", sc, *extra, "--strides", "30", "--no-plots", "--quiet",
                     "--out", os.path.join(out, "runs"), "--json", os.path.join(out, f"run-{sc}-{st}.json"))
    r = subprocess.run([sys.executable, os.path.join(ROOT, "sweeps", "gain_stiffness.py"), "--n", "16",
                        "--out", out], capture_output=True, text=True, cwd=ROOT,
                       env=dict(os.environ, SLIPJAX_CACHE="0"))
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    _slipjax("tune", "--param", "mu", "--steps", "6", "--strides", "10", "--train-seeds", "0:4",
             "--test-seeds", "100:102", "--no-plots", "--quiet", "--out", os.path.join(out, "tune"))
    r = subprocess.run([sys.executable, "-c", FLOQUET], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    with open(os.path.join(out, "floquet.json"), "w") as f:
        f.write(r.stdout.strip().splitlines()[-1])
    print(f"wrote the reference outputs to {out}")


def _diff(a, b, path=""):
    """Largest absolute difference between two JSON values (inf if their shapes differ)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return float("inf"), f"{path}: keys differ: {sorted(set(a) ^ set(b))}"
        worst = (0.0, "")
        for k in a:
            if k in ("slipjax_version", "created"):
                continue
            worst = max(worst, _diff(a[k], b[k], f"{path}.{k}"), key=lambda w: w[0])
        return worst
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return float("inf"), f"{path}: lengths differ"
        worst = (0.0, "")
        for i, (u, v) in enumerate(zip(a, b)):
            worst = max(worst, _diff(u, v, f"{path}[{i}]"), key=lambda w: w[0])
        return worst
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return abs(float(a) - float(b)), path
    return (0.0, "") if a == b else (float("inf"), f"{path}: {a!r} != {b!r}")


def compare(a: str, b: str) -> int:
    import xarray as xr

    bad = 0
    files = sorted(os.path.relpath(p, a) for p in glob.glob(os.path.join(a, "*.json"))
                   + glob.glob(os.path.join(a, "tune", "*.json")))
    for rel in files:
        with open(os.path.join(a, rel)) as f:
            x = json.load(f)
        with open(os.path.join(b, rel)) as f:
            y = json.load(f)
        d, where = _diff(x, y)
        same = x == y
        print(f"{rel:40s} {'identical' if same else f'max |diff| {d:.3g} at {where}'}")
        bad += d > 0 and not same
    for rel in sorted(os.path.relpath(p, a) for p in glob.glob(os.path.join(a, "*.nc"))):
        x, y = xr.open_dataset(os.path.join(a, rel)), xr.open_dataset(os.path.join(b, rel))
        worst, where = 0.0, ""
        for name in x.data_vars:
            u, v = x[name].values, y[name].values
            if u.dtype.kind == "f":
                d = float(np.nanmax(np.abs(u - v))) if u.size else 0.0
                d = d if np.array_equal(np.isnan(u), np.isnan(v)) else float("inf")
            else:
                d = 0.0 if np.array_equal(u, v) else float("inf")
            if d > worst:
                worst, where = d, name
        print(f"{rel:40s} {'identical' if worst == 0 else f'max |diff| {worst:.3g} in {where}'}")
        bad += worst > 0
    print(f"{bad} output(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "write":
        write(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)
