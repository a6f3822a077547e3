"""slipjax.analyses.mfpt and slipjax.analyses.mesh: the ground's distributions and Gauss rules (slipjax.model.ground,
pure NumPy and JAX), the censored MFPT estimator, then the chain on its mesh against
direct Monte Carlo (Gaussian and uniform ground), bounded ground that never fails, the
per-node failure probability, refinement and the MFPT's fall with sigma where Monte
Carlo cannot reach, the batched map and the command (issue #20)."""

import numpy as np
import pytest

import jax

from slipjax.analyses import mfpt as M
from slipjax.analyses import mesh as MS
from slipjax.model.ground import Ground
from slipjax.model.params import Params


@pytest.fixture(scope="module", autouse=True)
def _x64():
    jax.config.update("jax_enable_x64", True)


# ----------------------------------------------------------------- the ground (slipjax.model.ground)


@pytest.mark.parametrize("lo, hi", [(-1.0, 1.0), (-0.04, 0.03), (-1.0, -0.05), (0.02, 0.2)])
def test_gauss_rule_matches_the_truncated_normal(lo, hi):
    """The rule's weights sum to the interval's mass and reproduce its moments up to degree
    2 order - 1 (scipy's truncated normal as the reference)."""
    from scipy.stats import norm, truncnorm

    s = 0.02
    x, w = Ground("gauss", s).rule(np.array([lo]), np.array([hi]), 6)
    mass = norm.cdf(hi / s) - norm.cdf(lo / s)
    assert w.sum() == pytest.approx(mass, rel=1e-10) and np.all(w > 0)
    assert np.all((x >= lo) & (x <= hi))
    t = truncnorm(max(lo / s, -12), min(hi / s, 12))
    for k in (1, 2, 3, 6, 11):
        assert (w[0] * (x[0] / s) ** k).sum() / w.sum() == pytest.approx(t.moment(k), rel=1e-8, abs=1e-9)
    xu, wu = Ground("uniform", 0.05).rule(np.array([-0.05]), np.array([0.02]), 4)
    assert wu.sum() == pytest.approx(0.7) and (wu * xu ** 2).sum() / 0.7 == pytest.approx(
        (0.02 ** 3 + 0.05 ** 3) / 3 / 0.07)


def test_ground_tails_in_log_space_and_numpy_equals_jax():
    import jax.numpy as jnp

    g = Ground("gauss", 0.02)
    dh = np.array([-0.3, -0.05, 0.0, 0.04, 0.3])
    for f in (g.cdf, g.sf, g.log_cdf, g.log_sf):
        np.testing.assert_allclose(np.asarray(f(jnp.asarray(dh))), f(dh), rtol=1e-12)
    # 15 sigma: 1 - Phi rounds to 0, the log tail does not
    from scipy.stats import norm

    assert 1.0 - g.cdf(np.array(0.3)) == 0.0
    assert g.log_sf(np.array(0.3)) == pytest.approx(norm.logsf(15.0), rel=1e-12)
    assert g.log_cdf_inv(g.log_cdf(np.array(-0.3))) == pytest.approx(-0.3, rel=1e-9)
    u = Ground("uniform", 0.05)
    assert u.sf(np.array(0.06)) == 0.0 and u.log_sf(np.array(0.06)) == -np.inf
    assert u.mass(np.array(-0.05), np.array(0.05)) == pytest.approx(1.0)


def test_ground_checks_and_draws():
    with pytest.raises(ValueError, match="sigma"):
        M.Ground("gauss", 0.0).check()
    with pytest.raises(ValueError, match="distribution"):
        M.Ground("cauchy", 0.1).check()
    d = M.Ground("uniform", 0.02).draw(np.random.default_rng(0), 100000)
    assert np.abs(d).max() <= 0.02 and abs(d.std() - 0.02 / np.sqrt(3)) < 2e-4


def test_mesh_settings_are_checked_before_anything_compiles():
    for bad, name in [(dict(threshold=0.0), "threshold"), (dict(order=0), "order"),
                      (dict(max_nodes=0), "max_nodes"), (dict(bisect=-1), "bisect")]:
        with pytest.raises(ValueError, match=name):
            M.MeshSettings(**bad).check()
    with pytest.raises(TypeError, match="MeshSettings"):
        M.mfpt(Params.paper(), Ground("gauss", 0.05), (9, 7, 5, 1))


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
# (float64; one mesh per configuration at the default settings; the compiled one-stride
# map, clearance, fixed-point search and Monte Carlo block are shared by every test here)


@pytest.mark.parametrize("over, ground, runs, strides", [
    ({}, ("gauss", 0.05), 1024, 800),
    ({"mu": 0.2, "k": 12000.0}, ("gauss", 0.05), 1024, 800),
    ({}, ("gauss", 0.04), 1024, 1600),
    ({}, ("uniform", 0.1), 1024, 800),
])
def test_chain_mfpt_agrees_with_monte_carlo(over, ground, runs, strides):
    """Issue #20: the chain on its mesh within 25 % of direct simulation (the larger MFPTs,
    to 1e5, are in benchmarks/mfpt.py's table)."""
    p = Params.paper(**over)
    g = Ground(*ground)
    mesh = M.markov_chain(p, g)
    r = M.solve(mesh)
    mc = M.monte_carlo(p, g, runs, strides, seed=3)
    assert 20 < mc.mfpt < 2000 and mc.failures > 300
    assert r.resolved and not r.never_fails and mesh.closed
    assert abs(r.mfpt / mc.mfpt - 1.0) < 0.25, (r.mfpt, mc.mfpt, mc.ci)
    # the metastable rate and the MFPT describe the same exponential tail
    assert 1.0 / r.rate == pytest.approx(r.mfpt, rel=0.1)
    assert r.tail_mass < 1e-12 and r.nodes == len(mesh.nodes) < 5000
    # the chain's survival curve follows the simulated one
    s_chain, s_mc = M.survival(mesh, 60), mc.survival()[:61]
    assert np.abs(s_chain - s_mc).max() < 0.08
    assert np.all(np.diff(s_chain) <= 1e-12) and s_chain[0] == pytest.approx(1.0)


def test_an_unstable_fixed_point_is_flagged_unresolved():
    """m 40 kg, k 4000 N/m (rho 1.36): the runner leaves its fixed point unprovoked; the
    chain follows Monte Carlo there (benchmarks/mfpt.py: 10.4 against 10.2) but the value
    is not validated in general (mfpt.UNSTABLE), so it is flagged."""
    p = Params.paper(m=40.0, k=4000.0)
    g = Ground("gauss", 0.04)
    r = M.mfpt(p, g)
    mc = M.monte_carlo(p, g, 512, 200, seed=4)
    assert not r.resolved and mc.failures > 500
    assert abs(r.mfpt / mc.mfpt - 1) < 0.25, (r.mfpt, mc.mfpt)


def test_the_first_strides_failure_probability_matches_one_stride_runs():
    """The per-node failure probability (the stub tail in log space plus failing nodes) at
    the fixed point against 2e5 one-stride runs from it on sampled ground."""
    p = Params.paper()
    g = Ground("gauss", 0.05)
    r = M.mfpt(p, g)
    z = M.fixed_point(p, M.SimConfig(), False)
    n = 200_000
    dh = g.draw(np.random.default_rng(5), n)
    _, ok = M.one_stride(p, np.broadcast_to(z, (n, 4)), dh)
    k = int((~ok).sum())
    assert k > 150
    assert abs(r.p_fail_star * n - k) < 4 * np.sqrt(k), (r.p_fail_star * n, k)


def test_bounded_ground_that_never_fails():
    """Uniform ground with a = 50 mm: no node of the reachable mesh can fail, so the MFPT is
    inf (never_fails); 512 runs x 1000 strides see no failure. At a = 100 mm it fails."""
    p = Params.paper()
    r = M.mfpt(p, Ground("uniform", 0.05))
    assert r.never_fails and r.resolved and r.mfpt == np.inf and r.rate == 0.0
    mc = M.monte_carlo(p, Ground("uniform", 0.05), 512, 1000, seed=2)
    assert mc.failures == 0
    assert not M.mfpt(p, Ground("uniform", 0.1)).never_fails


def test_beyond_monte_carlo_refinement_and_the_fall_with_sigma():
    """Where the MFPT is far beyond direct simulation (sigma 10-25 mm at the paper's point):
    halving the threshold changes it by less than 10 % at 20 mm; the escape rate grows
    with sigma; MFPTs beyond float64's resolution (10 and 15 mm here) are flagged and
    reported as the bound RESOLVABLE, above every resolved one; nothing is NaN."""
    p = Params.paper()
    fine = M.mfpt(p, Ground("gauss", 0.02), M.MeshSettings(threshold=MS.DEFAULT_THRESHOLD / 2))
    coarse = M.mfpt(p, Ground("gauss", 0.02))
    assert fine.resolved and coarse.resolved and 1e6 < coarse.mfpt
    assert abs(fine.mfpt / coarse.mfpt - 1) < 0.1, (fine.mfpt, coarse.mfpt)
    ms = [M.mfpt(p, Ground("gauss", s)) for s in (0.01, 0.015)] + [coarse, M.mfpt(p, Ground("gauss", 0.025))]
    rates = [r.rate for r in ms]
    assert all(0 < a < b for a, b in zip(rates, rates[1:])), rates
    for r in ms:
        assert np.isfinite(np.log10(r.mfpt)) and np.isfinite(r.rate) and r.mfpt >= 1
        if r.resolved:
            assert 1.0 / r.rate == pytest.approx(r.mfpt, rel=0.1) and r.mfpt < MS.RESOLVABLE
        else:
            assert r.mfpt == MS.RESOLVABLE and 1.0 / r.rate > MS.RESOLVABLE
    assert not ms[0].resolved and ms[2].resolved and ms[3].mfpt < ms[2].mfpt


# ------------------------------------------- the smooth estimate (slipjax.analyses.survival) against them


@pytest.mark.parametrize("mu,k", [(0.1, 6000.0), (0.2, 12000.0)])
def test_the_stub_boundary_is_the_foot_clearance(mu, k):
    """At the fixed point, the stride stubs exactly when the ground rises by the foot's
    clearance c: 0.1 mm below it the stride survives, 0.1 mm above it stubs."""
    p = Params.paper()._replace(mu=mu, k=k)
    cfg = M.SimConfig()
    z = M.fixed_point(p, cfg, False)
    c = float(MS.clearances(p, z[None, :])[0])
    assert 0.0 < c < 0.3
    _, ok = M.one_stride(p, np.stack([z, z]), np.array([c - 1e-4, c + 1e-4]), cfg)
    assert bool(ok[0]) and not bool(ok[1])


@pytest.mark.parametrize("mu,k", [(0.1, 6000.0), (0.2, 12000.0)])
def test_smooth_estimate_matches_monte_carlo(mu, k):
    """The smooth estimate (32 runs) against direct simulation (2048 runs, the same 100
    strides, from the fixed point): within 15 % and inside twice the Monte Carlo interval."""
    from slipjax.analyses import survival as S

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


# ----------------------------------------------------------------- the map and the command


def test_map_flags_a_configuration_without_gait_and_matches_one_chain():
    """A batch with a configuration that has no flat-ground gait: it is flagged, with no
    NaN, and the other's MFPT equals the single-configuration chain; the dataset records
    the configuration."""
    p = Params.paper(k=np.array([6000.0, 300.0]))
    g = Ground("gauss", 0.05)
    res = M.mfpt_map(p, g, group=1)  # group 1: the compiled fixed-point search of one robot
    assert res["has_fixed_point"].tolist() == [True, False] and res["stable"].tolist() == [True, False]
    for k in M.MAP_VARIABLES:
        assert np.all(np.isfinite(np.asarray(res[k], float))), k
    assert res["mfpt"][1] == 0 and res["log10_mfpt"][1] == -1 and res["nodes"][1] == 0
    one = M.mfpt(Params.paper(), g)
    assert res["mfpt"][0] == pytest.approx(one.mfpt, rel=1e-9) and res["nodes"][0] == one.nodes
    assert res["resolved"][0] and not res["never_fails"][0]
    ds = M.mfpt_dataset({"k": [6000.0, 300.0]}, p, g, group=1)
    assert ds.mfpt.dims == ("k",) and ds.has_fixed_point.values.tolist() == [True, False]
    assert ds.attrs["threshold"] == MS.DEFAULT_THRESHOLD and ds.attrs["order"] == MS.DEFAULT_ORDER
    assert ds.attrs["param_mu"] == 0.1 and ds.attrs["param_strategy"] == "vsc"
    assert ds.attrs["tol"] == M.SimConfig().tol and ds.attrs["dist"] == "gauss"
    assert "param_k" not in ds.attrs
    for axes, word in (({"x0": [0.0, 1.0]}, "x0"), ({"k": [6000.0]}, "holds 2"), ({"k": [[6000.0, 300.0]]}, "1-D")):
        with pytest.raises(ValueError, match=word):  # refused before anything runs
            M.check_axes(axes, p)


def test_mfpt_command_writes_and_resumes(tmp_path):
    import xarray as xr

    from slipjax.cli import main

    out = tmp_path / "m"
    argv = ["mfpt", "--grid", "k=6000", "--a", "0.05", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    ds = xr.load_dataset(out / "mfpt.nc")
    assert set(M.MAP_VARIABLES) <= set(ds.data_vars) and ds.mfpt.dims == ("k",)
    assert (out / "mfpt.png").exists()
    assert ds.never_fails.values.tolist() == [True] and np.isinf(ds.mfpt.values).all()
    assert main(["mfpt", "--sigma", "2", "--out", str(out)]) == 2


def test_mfpt_command_rejects_bad_input(capsys):
    from slipjax.cli import main

    assert main(["mfpt", "--sigma", "0", "--no-progress"]) == 2
    assert "sigma" in capsys.readouterr().err
    assert main(["mfpt", "--grid", "strategy=0:2", "--no-progress"]) == 2
    assert main(["mfpt", "--threshold", "0", "--no-progress"]) == 2
    assert "threshold" in capsys.readouterr().err
    assert main(["mfpt", "--chain-grid", "9,7,5,1", "--no-progress"]) == 2
    assert "threshold" in capsys.readouterr().err


def test_landings_go_onto_the_mesh_by_nearest_node_or_barycentric_weights():
    """'nearest': one node, the nearest in scaled coordinates; 'simplex': weights >= 0
    summing to 1 that reproduce a point inside the nodes' hull (affine functions exactly)."""
    rng = np.random.default_rng(0)
    nodes = rng.uniform(-1, 1, (300, 3))
    scale, z0 = np.array([1.0, 2.0, 0.5]), np.zeros(3)
    z = rng.uniform(-0.3, 0.3, (50, 3))
    idx, w = MS.onto(nodes, z, scale, z0, "nearest")
    d = np.linalg.norm((nodes[None] - z[:, None]) / scale, axis=2)
    np.testing.assert_array_equal(idx[:, 0], d.argmin(1))
    idx, w = MS.onto(nodes, z, scale, z0, "simplex")
    assert np.all(w >= 0) and np.allclose(w.sum(1), 1)
    np.testing.assert_allclose((w[:, :, None] * nodes[idx]).sum(1), z, atol=1e-8)


# ------------------------------------------- bounded ground: the stub two strides ahead, Monte Carlo's hazard


def test_next_stubs_matches_a_fine_midpoint_rule():
    """mesh.next_stubs (the probability that the stride after the next one stubs, given the
    next one does not) against 4000 midpoint strides of the next stride's dh on uniform
    ground, at the fixed point and at states after extreme steps (where it is not 0)."""
    p = Params.paper()
    a = 0.078
    g = Ground("uniform", a)
    z0 = M.fixed_point(p, M.SimConfig(), False)
    z1, ok = M.one_stride(p, np.tile(z0, (3, 1)), np.array([-a, 0.9 * a, -0.6 * a]))
    z = np.vstack([z0, z1[ok]])
    c = MS.clearances(p, z)
    strides = np.zeros(len(z), int)
    got = MS.next_stubs(p, z, c, g, strides=strides)
    # the strides each row took (counted into Mesh.maps): one check stride, and for a row
    # whose landing can stub one at -a, the rule's and (where it brackets) the crossing's
    order = MS.NEXT_STUB_ORDER
    assert set(strides) <= {1, 2 + order, 2 + order + MS.CROSSING_ITERATIONS}, strides
    assert np.all(strides[got > 0] > 1)
    n = 4000
    top = np.minimum(c, a)
    u = (np.arange(n) + 0.5) / n
    dh = -a + (top[:, None] + a) * u[None, :]
    idx = np.repeat(np.arange(len(z)), n)
    _, ok2, c2 = MS.landings(p, z[idx], dh.ravel())
    s = np.where(ok2, np.clip((a - c2) / (2 * a), 0.0, 1.0), 0.0).reshape(len(z), n)
    want = s.mean(axis=1)  # dh uniform on [-a, min(c, a)]: the next stride given it does not stub
    assert np.any(want > 1e-6) and np.any(want == 0.0), want
    np.testing.assert_allclose(got, want, rtol=2e-3, atol=1e-9)


def test_hazard_mean_of_a_known_hazard():
    """mfpt.hazard_mean: runs that fail at stride n with probability h_n (varying about
    h = 0.01), their hazard the sum of h_n over the strides taken: about 1 / h, inside the
    censored estimate's interval and with a narrower one of its own; no hazard at all
    gives inf with the censored interval."""
    n, runs = 300, 4000
    h = 0.01 * (1 + 0.5 * np.sin(np.arange(1, n + 1) / 7.0))
    rng = np.random.default_rng(3)
    dies = rng.random((runs, n)) < h[None, :]
    fail = np.where(dies.any(axis=1), dies.argmax(axis=1) + 1, n + 1)
    cum = np.concatenate([[0.0], np.cumsum(h)])
    est, (lo, hi) = M.hazard_mean(fail, n, cum[np.minimum(fail, n)])
    c_est, (c_lo, c_hi), _ = M.censored_mean(fail, n)
    assert est == pytest.approx(100.0, rel=0.05) and lo < est < hi
    assert c_lo < est < c_hi and hi - lo < c_hi - c_lo
    none = np.full(50, n + 1)
    est0, ci0 = M.hazard_mean(none, n, np.zeros(50))
    assert est0 == np.inf and ci0 == M.censored_mean(none, n)[1]


def test_hazard_estimate_agrees_with_failures_and_is_tighter():
    """monte_carlo's mfpt_hazard (each run's stub probabilities summed, in place of its
    failures) on uniform ground near the noise below which the runner never fails: inside
    the censored estimate's 95 % interval, with an interval at least 3 times narrower."""
    p = Params.paper()
    mc = M.monte_carlo(p, Ground("uniform", 0.08), 1024, 1000, seed=7)
    assert mc.failures > 200
    lo, hi = mc.ci
    assert lo < mc.mfpt_hazard < hi, (mc.mfpt_hazard, mc.ci)
    assert mc.ci_hazard[0] < mc.mfpt_hazard < mc.ci_hazard[1]
    assert (mc.ci_hazard[1] - mc.ci_hazard[0]) * 3 < hi - lo, (mc.ci_hazard, mc.ci)


def test_chain_near_the_edge_of_bounded_ground_agrees_with_the_hazard_estimate():
    """Uniform ground at a = 78 mm (MFPT about 1e4), where a failure is a pair of extreme
    rises: the chain within 10 % of Monte Carlo's hazard estimate (2048 runs x 1500
    strides), at the default settings."""
    p = Params.paper()
    g = Ground("uniform", 0.078)
    r = M.mfpt(p, g)
    mc = M.monte_carlo(p, g, 2048, 1500, seed=8)
    assert r.resolved and not r.never_fails
    assert mc.ci_hazard[1] < 1.1 * mc.mfpt_hazard
    assert abs(r.mfpt / mc.mfpt_hazard - 1.0) < 0.1, (r.mfpt, mc.mfpt_hazard, mc.ci_hazard)
