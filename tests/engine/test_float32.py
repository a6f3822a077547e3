"""float32 runs the paper scenarios without failure (in a subprocess: x64 is global)."""

import json
import os
import subprocess
import sys

SCRIPT = r"""
import json, numpy as np, jax
assert not jax.config.read("jax_enable_x64")
from slipjax import SimConfig, run, scenarios
cfg = SimConfig(n_strides=30)
out = {}
for name in ("flat", "hop", "sunken", "stairs-down"):
    sc = scenarios.get(name, 30)
    r = run(sc.params, sc.terrain, cfg)
    assert r.apex_y.dtype == np.float32
    out[name] = dict(status=int(r.status), y=r.apex_y.astype(float).tolist())
print(json.dumps(out))
"""


def test_float32_paper_scenarios(paper_runs):
    env = dict(os.environ, JAX_ENABLE_X64="0")
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    for name, v in out.items():
        assert v["status"] == 0, name
    # accuracy against the float64 run: measured about 1e-4 m over 30 strides
    import numpy as np

    for name in ("flat", "sunken", "stairs-down"):
        y64 = paper_runs[name][1].apex_y
        err = np.max(np.abs(np.asarray(out[name]["y"]) - y64))
        assert err < 2e-3, (name, err)
        print(name, "float32 apex error", err)
