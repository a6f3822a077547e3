"""Running the sweep worker and comparing two sweep results (test helpers)."""

import os
import subprocess
import sys

import numpy as np

WORKER = os.path.join(os.path.dirname(__file__), "sweep_worker.py")


def with_devices(n: int) -> dict:
    """The environment of a subprocess with ``n`` host devices: the session's own, its
    ``XLA_FLAGS`` (tests/conftest.py) kept."""
    flags = os.environ.get("XLA_FLAGS", "")
    return dict(os.environ, XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count={n}".strip())


def run_worker(args, env=None):
    """``python sweep_worker.py ARGS`` in a subprocess (see its docstring)."""
    return subprocess.run([sys.executable, WORKER, *args], capture_output=True, text=True,
                          timeout=600, env=env)


def assert_close(a, b, tol=1e-12):
    """Same variables; floats within ``tol`` (relative and absolute), everything else equal."""
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        x, y = a[name].values, b[name].values
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=tol, atol=tol, err_msg=name)
        else:
            assert np.array_equal(x, y), name
