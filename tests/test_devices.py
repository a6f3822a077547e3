"""slipjax.devices: the process-level XLA settings of the command line and sweep scripts."""

import json
import os
import subprocess
import sys

from sweep_results import assert_close, run_worker

from slipjax.devices import SWEEP_FLAGS

PROBE = r"""
import json, os
import jax
import slipjax.devices as d
first = d.use_sweep_flags()
flags = os.environ.get("XLA_FLAGS", "")
jax.numpy.zeros(1).block_until_ready()  # the backend is up: too late from here on
os.environ["XLA_FLAGS"] = ""
late = d.use_sweep_flags()
print(json.dumps(dict(first=first, flags=flags, late=late, after=os.environ["XLA_FLAGS"])))
"""


def _probe(**env):
    e = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "SLIPJAX_SWEEP_FLAGS")}
    e.update(env)
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=e, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_sweep_flags_added_only_before_the_backend_starts():
    r = _probe()
    assert r["first"] == list(SWEEP_FLAGS) and all(f in r["flags"] for f in SWEEP_FLAGS)
    assert r["late"] == [] and r["after"] == ""
    # an option the user already set keeps the user's value; the opt-out adds nothing
    mine = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=0"
    r = _probe(XLA_FLAGS=mine)
    assert r["first"] == list(SWEEP_FLAGS[1:]) and r["flags"] == " ".join([mine, *SWEEP_FLAGS[1:]])
    r = _probe(SLIPJAX_SWEEP_FLAGS="0")
    assert r["first"] == [] and r["flags"] == ""


def test_sweep_with_the_sweep_flags_equals_the_default(tmp_path):
    """The flags change how XLA compiles and runs the loops, not what they compute."""
    from slipjax.sweep import open_result

    outs = []
    for flags in ("", " ".join(SWEEP_FLAGS)):
        out = str(tmp_path / f"r{len(outs)}.nc")
        r = run_worker(["-", "1", "0", out], env=dict(os.environ, XLA_FLAGS=flags))
        assert r.returncode == 0, r.stderr[-3000:]
        outs.append(open_result(out))
    assert_close(*outs)
