"""slipjax.mfpt: the quadrature of dh, the multilinear weights and the censored MFPT
estimator (pure NumPy), then the chain against direct Monte Carlo, its surviving
intervals against one-stride runs, the batched map and the command (issue #14)."""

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


def test_cubic_weights_are_third_order_and_fall_back_at_the_ends():
    rng = np.random.default_rng(4)
    axes = (np.linspace(-1, 2, 13), np.linspace(0, 1, 9), np.array([0.3]))
    grid = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], 1)
    z = np.stack([rng.uniform(-1, 2, 400), rng.uniform(0, 1, 400), np.full(400, 0.3)], 1)
    f = lambda x: np.sin(2 * x[:, 0]) * np.cos(3 * x[:, 1])  # noqa: E731
    err = {}
    for cubic in (False, True):
        idx, w, inside = M.corner_weights(axes, z, cubic)
        np.testing.assert_allclose(w.sum(axis=1), 1.0)
        np.testing.assert_allclose((w * (grid @ [0.7, -1.3, 2.0])[idx]).sum(1), z @ [0.7, -1.3, 2.0])
        inner = np.all((z[:, :2] > [a[1] for a in axes[:2]]) & (z[:, :2] < [a[-2] for a in axes[:2]]), 1)
        err[cubic] = np.abs((w * f(grid)[idx]).sum(1) - f(z))[inner].max()
    assert w.shape[1] == 16 and err[True] < 0.2 * err[False]
    # a point in an end cell of axis 0 gets linear weights there (2 taps), cubic along axis 1
    idx, w, _ = M.corner_weights(axes, np.array([[-0.9, 0.55, 0.3]]), True)
    assert np.count_nonzero(w) == 2 * 4


def test_censored_mean_recovers_a_geometric_mean():
    rng = np.random.default_rng(2)
    for mean in (30.0, 400.0):
        fail = rng.geometric(1.0 / mean, 20000)
        est, (lo, hi), d = M.censored_mean(fail, 300)
        assert lo < est < hi and d == int((fail <= 300).sum())
        assert est == pytest.approx(mean, rel=0.05)
    est, ci, d = M.censored_mean(np.full(10, 101), 100)
    assert d == 0 and est == float("inf") and ci[0] > 0


# ----------------------------------------------------------------- the chain against Monte Carlo
# (float64; one chain per configuration at the default grid and quadrature; the compiled
# one-stride map, probe and fixed-point search are shared by every test of this file)

import jax  # noqa: E402

from slipjax.params import Params  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def _x64():
    jax.config.update("jax_enable_x64", True)


@pytest.mark.parametrize("over, sigma, strides", [({}, 0.05, 800), ({"mu": 0.2, "k": 12000.0}, 0.05, 800),
                                                  ({}, 0.04, 1600)])
def test_chain_mfpt_agrees_with_monte_carlo(over, sigma, strides):
    """Issue #14: where the MFPT lies between 20 and 2000 strides the chain is within 25 %
    of direct simulation (README's table: 1.00, 0.94 and 1.09 here)."""
    p = Params.paper(**over)
    g = M.Ground("gauss", sigma)
    chain = M.markov_chain(p, g)
    r = M.solve(chain)
    mc = M.monte_carlo(p, g, 1024, strides, seed=3)
    assert 20 < mc.mfpt < 2000 and mc.failures > 900
    assert r.exists and abs(r.mfpt / mc.mfpt - 1.0) < 0.25, (r.mfpt, mc.mfpt, mc.ci)
    # the metastable rate and the MFPT describe the same exponential tail
    assert 1.0 / r.rate == pytest.approx(r.mfpt, rel=0.1)
    assert 0.0 <= r.escaped < 0.05
    # the chain's survival curve follows the simulated one
    s_chain, s_mc = M.survival(chain, 60), mc.survival()[:61]
    assert np.abs(s_chain - s_mc).max() < 0.08
    assert np.all(np.diff(s_chain) <= 1e-12) and s_chain[0] == pytest.approx(1.0)


# ------------------------------------------- the smooth estimate (slipjax.survival) against them


@pytest.mark.parametrize("mu,k", [(0.1, 6000.0), (0.2, 12000.0)])
def test_the_stub_boundary_is_the_foot_clearance(mu, k):
    """At the fixed point, the stride stubs exactly when the ground rises by the foot's
    clearance c: 0.1 mm below it the stride survives, 0.1 mm above it stubs."""
    from slipjax import stability
    from slipjax import survival as S

    p = Params.paper()._replace(mu=mu, k=k)
    cfg = M.SimConfig()
    z = M.fixed_point(p, cfg, False)
    q = M._rows(M._batched(p, 1), 0, 1)
    c = float(S.foot_clearance(q, stability.apex_of(q, np.asarray(z), False)))
    assert 0.0 < c < 0.3
    _, ok = M.one_stride(p, np.stack([z, z]), np.array([c - 1e-4, c + 1e-4]), cfg)
    assert bool(ok[0]) and not bool(ok[1])


@pytest.mark.parametrize("mu,k", [(0.1, 6000.0), (0.2, 12000.0)])
def test_smooth_estimate_matches_monte_carlo(mu, k):
    """The smooth estimate (32 runs) against direct simulation (2048 runs, the same 100
    strides, from the fixed point): within 15 % and inside twice the Monte Carlo interval."""
    from slipjax import survival as S

    p = Params.paper()._replace(mu=mu, k=k)
    smooth = S.estimate(p, S.Objective("gauss", 0.05, 20), range(32), 100)
    est = smooth.mfpt
    assert est == pytest.approx(smooth.strides / smooth.failed, rel=1e-12)
    # nearly every failure here is a stub (the others, e.g. no_apex after a deep step down,
    # count in full)
    assert smooth.hard_failures <= 0.1 * 32
    mc = M.monte_carlo(p, M.Ground("gauss", 0.05), n_runs=2048, n_strides=100, seed=1)
    lo, hi = mc.ci
    assert abs(est / mc.mfpt - 1) < 0.15, (est, mc.mfpt, mc.ci)
    assert mc.mfpt - 2 * (mc.mfpt - lo) < est < mc.mfpt + 2 * (hi - mc.mfpt)


def test_survival_interval_brackets_the_failing_step():
    """The surviving interval's ends lie between a ground change that the stride survives
    and one that fails, checked by one-stride runs just inside and just outside."""
    p = Params.paper()
    g = M.Ground("gauss", 0.05)
    z = M.fixed_point(p, M.SimConfig(), False)
    zz = np.stack([z, z * np.array([0.97, 1.0, 1.0, 1.0])])
    lo, hi = M.survival_interval(p, zz, g, bisect=14)
    d_hi = g.ppf(hi)
    assert np.all(d_hi > 0.05) and np.all(lo < 1e-6)
    eps = 2e-3 * 0.05
    _, ok_in = M.one_stride(p, zz, d_hi - eps)
    _, ok_out = M.one_stride(p, zz, d_hi + eps)
    assert ok_in.all() and not ok_out.any()


def test_map_flags_a_configuration_without_gait_and_matches_one_chain():
    """A batch with a configuration that has no flat-ground gait: it is flagged, with no
    NaN, and the other's MFPT equals the single-configuration chain (same probe ground)."""
    st = M.MapSettings(grid=(9, 7, 5, 1), order=6)
    p = Params.paper(k=np.array([6000.0, 300.0]))
    res = M.mfpt_map(p, M.Ground("gauss", 0.05), st, group=1)  # group 1: the compiled
    # fixed-point search of one robot, shared with the other tests
    assert res["has_fixed_point"].tolist() == [True, False] and res["stable"].tolist() == [True, False]
    for k in M.MAP_VARIABLES:
        assert np.all(np.isfinite(np.asarray(res[k], float))), k
    assert res["mfpt"][1] == 0 and res["log10_mfpt"][1] == -1
    one = M.mfpt(Params.paper(), M.Ground("gauss", 0.05), st.grid, st.order)
    assert res["mfpt"][0] == pytest.approx(one.mfpt, rel=1e-9)
    assert res["log10_mfpt"][0] == pytest.approx(np.log10(one.mfpt))
    # the dataset at the default settings (grid None: the default grid, named in its attributes)
    ds = M.mfpt_dataset({"k": [6000.0, 300.0]}, p, M.Ground("gauss", 0.05), group=1)
    assert ds.attrs["grid"] == " ".join(map(str, M.default_grid(False)))
    assert ds.mfpt.dims == ("k",) and ds.has_fixed_point.values.tolist() == [True, False]
    assert 20 < float(ds.mfpt.values[0]) < 2000


def test_mfpt_command_writes_and_resumes(tmp_path):
    import xarray as xr

    from slipjax.cli import main

    out = tmp_path / "m"
    argv = ["mfpt", "--grid", "k=6000", "--sigma", "0.05", "--chain-grid", "9,7,5,1",
            "--order", "6", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    ds = xr.load_dataset(out / "mfpt.nc")
    assert set(M.MAP_VARIABLES) <= set(ds.data_vars) and ds.mfpt.dims == ("k",)
    assert (out / "mfpt.png").exists() and np.all(ds.mfpt.values > 1)
    np.testing.assert_allclose(ds.log10_mfpt.values, np.log10(ds.mfpt.values))
    assert main(["mfpt", "--sigma", "2", "--out", str(out)]) == 2


def test_mfpt_command_rejects_bad_input(capsys):
    from slipjax.cli import main

    assert main(["mfpt", "--sigma", "0", "--no-progress"]) == 2
    assert "sigma" in capsys.readouterr().err
    assert main(["mfpt", "--grid", "strategy=0:2", "--no-progress"]) == 2
    assert main(["mfpt", "--chain-grid", "9,7", "--no-progress"]) == 2
    assert "grid" in capsys.readouterr().err
