"""Comparing two sweep results (test helper)."""

import numpy as np


def assert_close(a, b, tol=1e-12):
    """Same variables; floats within ``tol`` (relative and absolute), everything else equal."""
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        x, y = a[name].values, b[name].values
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=tol, atol=tol, err_msg=name)
        else:
            assert np.array_equal(x, y), name
