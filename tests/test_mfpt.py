"""slipjax.mfpt's numerical pieces: the quadrature of dh, the multilinear weights, the
censored MFPT estimator (pure NumPy; the chain itself is validated against Monte Carlo in
benchmarks, see issue #14)."""

import numpy as np
import pytest

from slipjax import mfpt as M


@pytest.mark.parametrize("order", [4, 8, 16])
def test_quadrature_moments(order):
    x, w = M.Ground("gauss", 0.03).quadrature(order)
    assert w.sum() == pytest.approx(1.0) and np.all(w > 0)
    assert np.sum(w * x**2) == pytest.approx(0.03**2, rel=1e-12)
    assert np.sum(w * x**4) == pytest.approx(3 * 0.03**4, rel=1e-12)
    x, w = M.Ground("uniform", 0.05).quadrature(order)
    assert np.sum(w * x**2) == pytest.approx(0.05**2 / 3, rel=1e-12) and np.all(np.abs(x) < 0.05)


def test_ground_checks_and_draws():
    with pytest.raises(ValueError, match="sigma"):
        M.Ground("gauss", 0.0).check()
    with pytest.raises(ValueError, match="distribution"):
        M.Ground("cauchy", 0.1).check()
    d = M.Ground("uniform", 0.02).draw(np.random.default_rng(0), 100000)
    assert np.abs(d).max() <= 0.02 and abs(d.std() - 0.02 / np.sqrt(3)) < 2e-4


def test_corner_weights_interpolate_affine_functions_exactly():
    rng = np.random.default_rng(1)
    axes = (np.array([0.0, 0.3, 1.0, 1.5]), np.array([-1.0, 2.0]), np.array([5.0]),
            np.linspace(0, 1, 5))
    grid = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], 1)
    coef = rng.normal(size=4)
    f_grid = grid @ coef
    z = np.stack([rng.uniform(-0.2, 1.7, 500), rng.uniform(-1.5, 2.5, 500), np.full(500, 5.0),
                  rng.uniform(0, 1, 500)], 1)
    idx, w, inside = M.corner_weights(axes, z)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert np.all(w >= 0)
    expect = ((z[:, 0] >= 0) & (z[:, 0] <= 1.5) & (z[:, 1] >= -1) & (z[:, 1] <= 2))
    np.testing.assert_array_equal(inside, expect)
    np.testing.assert_allclose((w * f_grid[idx]).sum(axis=1)[inside], (z @ coef)[inside], atol=1e-12)


def test_censored_mean_recovers_a_geometric_mean():
    rng = np.random.default_rng(2)
    for mean in (30.0, 400.0):
        fail = rng.geometric(1.0 / mean, 20000)
        est, (lo, hi), d = M.censored_mean(fail, 300)
        assert lo < est < hi and d == int((fail <= 300).sum())
        assert est == pytest.approx(mean, rel=0.05)
    est, ci, d = M.censored_mean(np.full(10, 101), 100)
    assert d == 0 and est == float("inf") and ci[0] > 0
