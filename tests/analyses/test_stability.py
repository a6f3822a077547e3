"""Floquet analysis of the apex return map (slipjax.analyses.stability): Jacobian, decay, growth, batch.

float64 (conftest). Compiled functions take the parameters as arguments, so each is
compiled once for the module.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from slipjax import Params, SimConfig
from slipjax.analyses import stability as S
from slipjax.engine.runner import as_arrays

CFG = SimConfig()
PAPER = Params.paper()
UNSTABLE = Params.paper(mu=0.3, k=6000.0)  # flip instability: a real multiplier near -1.43


@functools.lru_cache(maxsize=None)
def _floquet():
    return jax.jit(functools.partial(S.floquet, cfg=CFG, measured=False))


@functools.lru_cache(maxsize=None)
def _map():
    """``P(z)`` and its status for a batch of states ``(B, 4)`` (one compile for all uses)."""
    f = functools.partial(S.return_map, cfg=CFG, measured=False, with_status=True)
    return jax.jit(jax.vmap(f, in_axes=(None, 0)))


def floquet(params):
    return jax.device_get(_floquet()(as_arrays(params)))


def iterate(params, z0, n):
    """``z_0 .. z_n`` under the map, for a batch of starts; and whether every stride succeeded."""
    p = as_arrays(params)
    zs, oks = [np.asarray(z0, float)], []
    for _ in range(n):
        z, ok = _map()(p, jnp.asarray(zs[-1]))
        zs.append(np.asarray(z))
        oks.append(np.asarray(ok))
    return np.stack(zs, 1), np.all(oks, 0)


@pytest.fixture(scope="module")
def paper_fp():
    return floquet(PAPER)


def test_paper_fixed_point(paper_fp):
    f = paper_fp
    assert bool(f.exists) and float(f.residual) < 1e-12
    z1, ok = _map()(as_arrays(PAPER), jnp.asarray(f.z[None]))
    assert bool(ok[0])
    np.testing.assert_allclose(np.asarray(z1[0]), f.z, rtol=1e-12, atol=1e-12)
    # the paper's operating point: within 1 % of the targets, and stable
    assert abs(float(f.e_h)) < 0.01 and abs(float(f.e_v)) < 0.01
    assert 0.6 < float(f.rho) < 0.85
    assert float(f.rho) == pytest.approx(float(np.max(np.abs(f.multipliers))))


def test_jacobian_matches_central_differences(paper_fp):
    """jacfwd through the located events vs. central differences of the map.

    Central differences with a scaled step of 1e-5 have truncation error ~h^2 |P'''| and
    round-off ~eps / h, both ~1e-10 here; compared in scaled units (S^-1 J S, so that
    every entry is dimensionless), to 1e-6 of the largest entry, and entry by entry.
    """
    f = paper_fp
    z = f.z
    s = np.asarray(S.scales(as_arrays(PAPER), False))
    h = 1e-5 * s
    e = np.diag(h)
    zp, _ = _map()(as_arrays(PAPER), jnp.asarray(np.concatenate([z + e, z - e])))
    zp = np.asarray(zp)
    j_fd = ((zp[:4] - zp[4:]) / (2 * h[:, None])).T
    scaled = lambda j: j * s[None, :] / s[:, None]  # noqa: E731
    a, b = scaled(f.jacobian), scaled(j_fd)
    err = np.abs(a - b)
    assert err.max() <= 1e-6 * np.abs(a).max(), err.max()
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6 * np.abs(a).max())


def test_perturbation_decays_at_the_leading_multiplier(paper_fp):
    """At the (stable) paper fixed point a small perturbation decays as |lambda_max|^n.

    The leading multipliers are a complex pair (|lambda| ~ 0.72), so |z_n - z*| itself
    decays at that rate times a bounded factor that oscillates with the pair's rotation;
    the coefficient of the leading eigenvector, c_n = (V^-1 (z_n - z*))_0, decays exactly as
    |lambda_max|^n in the linearisation. Its per-stride ratio, fitted over strides 6-24
    (where the next multiplier, |-0.34| / 0.72, has died out to < 1e-5 of it), must match
    |lambda_max| to 1e-3: the remaining error is the map's nonlinearity, O(|z - z*|) with
    |z - z*| <= 1e-4 (scaled). The plain norm's fitted rate must agree to 5 %
    (the oscillating factor spread over the 18 strides of the fit).
    """
    f = paper_fp
    s = np.asarray(S.scales(as_arrays(PAPER), False))
    rng = np.random.default_rng(0)
    d0 = rng.normal(size=(3, 4))
    d0 = 1e-4 * d0 / np.linalg.norm(d0, axis=1, keepdims=True) * s
    zs, ok = iterate(PAPER, f.z + d0, 24)
    assert ok.all()
    d = (zs - f.z) / s  # scaled deviations, (3, 25, 4)
    lam, vec = np.linalg.eig(f.jacobian * s[None, :] / s[:, None])
    i = np.argmax(np.abs(lam))
    c = np.abs(np.einsum("j,bnj->bn", np.linalg.inv(vec)[i], d))
    n = np.arange(6, 25)
    rate_c = np.exp(np.polyfit(n, np.log(c[:, n]).T, 1)[0])
    np.testing.assert_allclose(rate_c, float(f.rho), rtol=1e-3)
    norm = np.linalg.norm(d, axis=2)
    rate_norm = np.exp(np.polyfit(n, np.log(norm[:, n]).T, 1)[0])
    np.testing.assert_allclose(rate_norm, float(f.rho), rtol=0.05)
    assert np.all(norm[:, -1] < 1e-3 * norm[:, 0])


def test_unstable_fixed_point_diverges():
    """mu = 0.3 s, k = 6000 N/m: a fixed point exists, but a multiplier is about -1.43
    (flip: period doubling), so a 1e-7 perturbation grows ~1.43^n, alternating in sign,
    out of the linear range (the sweep's run from the paper's apex fails: stubbed)."""
    f = floquet(UNSTABLE)
    assert bool(f.exists) and float(f.residual) < 1e-12
    assert float(f.rho) > 1.2
    lead = f.multipliers[0]
    assert abs(lead.imag) < 1e-12 and lead.real < -1.0
    s = np.asarray(S.scales(as_arrays(UNSTABLE), False))
    zs, ok = iterate(UNSTABLE, (f.z + 1e-7 * s)[None], 24)
    assert ok.all()
    norm = np.linalg.norm((zs[0] - f.z) / s, axis=1)
    assert norm[24] > 1e3 * norm[0] and norm[24] > 1e-3
    assert np.all(np.diff(norm[3:]) > 0)  # monotone growth once the stable modes died out
    # in the linear range (strides 6-20, |z - z*| < 3e-4 scaled) the growth per stride
    # is |lambda_max|; the nonlinearity changes it by O(|z - z*|), hence 5e-3
    n = np.arange(6, 21)
    rate = np.exp(np.polyfit(n, np.log(norm[n]), 1)[0])
    assert rate == pytest.approx(float(f.rho), rel=5e-3)


def test_vmapped_batch_equals_one_at_a_time():
    """floquet_batch (jit(vmap), fixed-count Newton) == floquet one sample at a time,
    including a sample without a fixed point (no compensation: the damper drains energy
    every stride), which must be flagged, finite and zero-filled."""
    mus = np.array([0.1, 0.3, 0.05, 0.1])
    ks = np.array([6000.0, 6000.0, 15000.0, 6000.0])
    strat = np.array([0, 0, 0, 3])  # the last: strategy none
    batch = Params.paper(mu=mus, k=ks, strategy=strat)
    fb = S.floquet_batch(batch, CFG)
    assert fb.exists.tolist() == [True, True, True, False]
    for name in ("z", "jacobian", "multipliers", "rho", "residual", "e_h", "e_v"):
        assert np.all(np.isfinite(getattr(fb, name))), name
    assert np.all(fb.z[3] == 0) and fb.rho[3] == 0
    for i in range(4):
        one = floquet(Params.paper(mu=mus[i], k=ks[i], strategy=int(strat[i])))
        assert bool(one.exists) == bool(fb.exists[i])
        np.testing.assert_allclose(fb.z[i], one.z, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fb.jacobian[i], one.jacobian, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(fb.rho[i], one.rho, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(np.sort_complex(fb.multipliers[i]),
                                   np.sort_complex(one.multipliers), rtol=1e-7, atol=1e-10)


def test_single_robot_entry_points_validate_and_cast_plain_values(paper_fp):
    """`floquet(Params.paper())` with Python-scalar leaves used to fail inside a while_loop
    with a TypeError; it is cast like `run` casts, and a bad value is named first."""
    with pytest.raises(ValueError, match="k=-1"):
        S.floquet(Params.paper(k=-1.0))
    f = S.fixed_point(PAPER, max_iter=4)  # plain Python leaves, not jitted
    assert bool(f.converged)
    np.testing.assert_allclose(np.asarray(f.z), paper_fp.z, rtol=1e-9, atol=1e-9)


def test_gait_sensitivity_norm_equals_the_simulated_impulse_response(paper_fp):
    """Closed form (discrete Lyapunov) against the nonlinear map itself: one stride onto
    ground +-1e-5 m higher, then 80 strides on, the indicators' response summed in squares;
    B against central differences; an unstable fixed point has no norm (and no NaN)."""
    # the third sample is the passive SLIP (Seyfarth's runner at 22 degrees): a foothold step
    # moves it onto another energy level for good (energy multiplier 1), so it has no norm
    # (exists False, zero-filled), while its reduced map's spectral radius is reported
    passive = Params.paper(m=80.0, k=20000.0, r0=1.0, c=0.0, controller="fixed", strategy="none",
                           theta_td=np.deg2rad(22.0), y0=1.0, vx0=5.0)
    batch = Params(*(np.array([getattr(p, f) for p in (PAPER, Params.paper(mu=0.3), passive)])
                     for f in Params._fields))
    g = S.gait_sensitivity_batch(batch, CFG)
    assert g.exists.tolist() == [True, False, False] and g.norm[1] == 0.0 and g.norm[2] == 0.0
    assert float(g.rho[2]) == pytest.approx(0.1613, abs=1e-4)  # the reduced map's
    for field in g._fields:
        assert np.all(np.isfinite(getattr(g, field))), field
    p = as_arrays(PAPER)
    step = jax.jit(lambda z, dh: S.return_map(p, z, CFG, measured=False, dh=dh))
    z0 = jnp.asarray(paper_fp.z)  # the module's fixed point (one robot's floquet, computed once)
    scale = np.array([1 / PAPER.y_des, 1 / PAPER.xd_des])

    def response(d):
        z = step(z0, d)
        ys = [scale * np.asarray(z - z0)[:2]]
        for _ in range(80):
            z = step(z, 0.0)
            ys.append(scale * np.asarray(z - z0)[:2])
        return np.array(ys)

    d = 1e-5
    r = (response(d) - response(-d)) / (2 * d)
    assert np.sqrt(np.sum(r ** 2)) == pytest.approx(float(g.norm[0]), rel=1e-6)
    b_fd = (np.asarray(step(z0, d)) - np.asarray(step(z0, -d))) / (2 * d)
    np.testing.assert_allclose(g.B[0], b_fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(g.D[0], scale * g.B[0][:2], rtol=1e-12)
