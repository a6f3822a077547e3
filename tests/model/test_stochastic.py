"""Stochastic ground per stride (docs/model.md#stochastic-ground): the draws, runs in blocks of strides, the metrics
accumulated block by block, the sweep and the command line.

Every simulated run here has 12 strides at a forced step of 4 ms (no refinement rounds), so
that the file compiles one stride a few times: a block of 12, a block of 4 (runs of 12 in
blocks of at most 5), the sweep's versions of both, and the flat-ground references.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from slipjax import Params, SimConfig, run, scenarios
from slipjax.engine import blocks
from slipjax.results import metrics
from slipjax.analyses import stability
from slipjax import terrain as T
from slipjax.cli import main
from slipjax.model.integrate import ApexState, simulate
from slipjax.results.metrics import Tolerance, run_metrics
from slipjax.engine.runner import as_arrays
from slipjax.analyses.sweep import SweepSpec, evaluate, run_sweep

from cli_errors import one_line_error

N = 12
CFG = SimConfig(n_strides=N, dt=4e-3)
SEEDS = np.arange(4)
K = np.array([6000.0, 6000.0, 3000.0, 9000.0])  # 3000 N/m falls within the 12 strides


_simulate = jax.jit(lambda p, ground: simulate(p, ground, CFG))  # one compile per ground type


@pytest.fixture(scope="module")
def batch():
    """Four runs on Gaussian ground (sigma 30 mm), one scan each and in blocks of 4."""
    p = Params.paper(k=K)
    g = T.stochastic(SEEDS, sigma=0.03)
    return p, g, run(p, g, CFG), run(p, g, CFG, block=5)


# ------------------------------------------------------------------------------ draws


def test_draw_statistics_per_distribution():
    rng = np.random.default_rng(0)
    dh = T.draw_steps(rng, "gauss", 0.02, 200_000)
    assert abs(dh.mean()) < 3 * 0.02 / np.sqrt(dh.size) and abs(dh.std() / 0.02 - 1) < 0.01
    u = T.draw_steps(rng, "uniform", 0.03, 200_000)
    assert u.min() >= -0.03 and u.max() <= 0.03
    assert abs(u.mean()) < 3 * 0.03 / np.sqrt(3 * u.size) and abs(u.var() / (0.03**2 / 3) - 1) < 0.01
    # the stride draws of one seed: a pure function of (seed, distribution, scale, stride)
    g = T.stochastic(7, a=0.03)
    assert g.dist == "uniform" and g.scale == 0.03
    full = T.stride_steps(7, "uniform", 0.03, 50)
    np.testing.assert_array_equal(full, g.steps(50))
    np.testing.assert_array_equal(full[20:35], T.stride_steps(7, "uniform", 0.03, 15, start=20))
    assert not np.array_equal(full, T.stride_steps(8, "uniform", 0.03, 50))
    # drawn in blocks: the heights of one draw (its sequential cumulative sum), to the bit
    d = T.Draws(T.stochastic(np.array([7, 7, 3]), a=0.03))
    pieces = np.concatenate([d.next(n) for n in (1, 13, 36)], axis=1)
    np.testing.assert_array_equal(pieces[0], np.cumsum(full))
    np.testing.assert_array_equal(pieces[0], pieces[1])
    np.testing.assert_array_equal(pieces[2], T.stochastic(3, a=0.03).heights(50))


DRAWS = 100_000  # a KS test of this many draws tells a scale 5 % off (D ~ 0.012 > 0.009)


def _ks(x, dist, scale):
    """The Kolmogorov-Smirnov test of draws ``x`` against N(0, scale) or U(-scale, scale)."""
    from scipy import stats

    return (stats.kstest(x, "norm", args=(0.0, scale)) if dist == "gauss"
            else stats.kstest(x, "uniform", args=(-scale, 2.0 * scale)))


@pytest.mark.parametrize("dist, scale", [("gauss", 0.02), ("uniform", 0.05)])
def test_draws_follow_their_distribution(dist, scale):
    """The ground changes of docs/model.md#stochastic-ground are N(0, sigma) or U(-a, a), i.i.d. per stride and per
    seed, however they are drawn: slipjax.model.ground.Ground's draw (the distribution's one
    definition, which the MFPT reads), and the stochastic terrain's strides
    (one seed's run, and the same stride across seeds)."""
    from scipy import stats

    from slipjax.model.ground import Ground

    var = scale**2 if dist == "gauss" else scale**2 / 3
    kurt = 0.0 if dist == "gauss" else -1.2  # excess kurtosis
    ways = {
        "Ground.draw": Ground(dist, scale).draw(np.random.default_rng(11), (DRAWS // 100, 100)),
        "one seed's strides": T.stochastic(5, **{"sigma" if dist == "gauss" else "a": scale}).steps(DRAWS),
        "stride 1 across seeds": np.array([T.stride_steps(s, dist, scale, 1)[0] for s in range(5000)]),
    }
    assert ways["Ground.draw"].shape == (DRAWS // 100, 100)
    for way, dh in ways.items():
        dh = dh.ravel()
        n = dh.size
        assert _ks(dh, dist, scale).pvalue > 1e-3, way
        assert abs(dh.mean()) < 4 * np.sqrt(var / n), way
        assert abs(dh.var() / var - 1) < 4 * np.sqrt((2 + kurt) / n), way  # se of the variance
        assert abs(stats.skew(dh)) < 4 * np.sqrt(6 / n), way
        assert abs(stats.kurtosis(dh) - kurt) < 4 * np.sqrt(24 / n), way
        if dist == "uniform":
            assert -scale <= dh.min() < -0.99 * scale and 0.99 * scale < dh.max() <= scale, way
    # i.i.d. along a run: no correlation between a stride and the next
    run = ways["one seed's strides"]
    assert abs(np.corrcoef(run[:-1], run[1:])[0, 1]) < 4 / np.sqrt(DRAWS)
    # the test can fail: a scale 5 % off, or the other distribution of the same variance
    other = "uniform" if dist == "gauss" else "gauss"
    assert _ks(run, dist, 1.05 * scale).pvalue < 1e-6
    assert _ks(run, dist, scale / 1.05).pvalue < 1e-6
    assert _ks(run, other, scale * (np.sqrt(3) if other == "uniform" else 1 / np.sqrt(3))).pvalue < 1e-6
    # the seed: the same seed draws the same ground, another seed other ground, independently
    g = Ground(dist, scale)
    np.testing.assert_array_equal(g.draw(np.random.default_rng(3), 50), g.draw(np.random.default_rng(3), 50))
    a, b = (T.stride_steps(s, dist, scale, DRAWS // 10) for s in (5, 6))
    np.testing.assert_array_equal(a, run[: DRAWS // 10])
    assert abs(np.corrcoef(a, b)[0, 1]) < 4 / np.sqrt(a.size)


def test_kind_settings_and_errors():
    assert "stochastic" in T.KINDS and T.REGISTRY["stochastic"].per_stride
    assert "stochastic" in T.RANDOM_KINDS and "stochastic" not in T.TRAINING_KINDS
    assert {"sigma", "a"} <= set(T.SETTINGS) and T.takers("sigma") == ("stochastic",)
    g = T.build("stochastic", seed=3, sigma=0.01)
    assert isinstance(g, T.Stochastic) and (g.seed, g.dist, g.scale) == (3, "gauss", 0.01)
    assert T.build("stochastic").scale == T.SIGMA_DEFAULT
    assert T.build("stochastic", a=0.2).dist == "uniform"
    with pytest.raises(ValueError, match="mutually exclusive"):
        T.build("stochastic", sigma=0.01, a=0.01)
    for bad in (0.0, -0.01, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"sigma=.* is out of range: need 0 < sigma <= 1 m"):
            T.stochastic(0, sigma=bad)
        with pytest.raises(ValueError, match=r"need 0 < a <= 1 m"):
            T.stochastic(0, a=bad)
    with pytest.raises(ValueError, match="does not take it"):
        scenarios.get("rough", sigma=0.01)
    sc = scenarios.get("stochastic", 30, seed=5, a=0.04)
    assert sc.terrain == T.Stochastic(5, "uniform", 0.04) and sc.params == Params.paper()
    with pytest.raises(ValueError, match="not along x"):  # not a profile: no edges
        _ = g.edges


def test_block_rule():
    assert blocks.block_lengths(30) == [30] and blocks.block_lengths(250) == [250]
    assert blocks.block_lengths(2000) == [250] * 8 and blocks.block_lengths(300) == [150, 150]
    assert blocks.block_lengths(2001) == [223] * 8 + [217]
    assert blocks.block_lengths(12, 5) == [4, 4, 4] and blocks.block_lengths(7, 5) == [4, 3]
    for n in range(1, 60):
        for b in (1, 2, 5, 7, 250):
            ls = blocks.block_lengths(n, b)
            assert sum(ls) == n and max(ls) <= b and len(set(ls)) <= 2 and min(ls) > 0


# --------------------------------------------------------------------- runs in blocks


def test_block_wise_equals_one_scan(batch):
    p, g, one, blk = batch
    for name in one._fields:
        np.testing.assert_array_equal(getattr(blk, name), getattr(one, name), err_msg=name)
    assert list(one.status != 0) == [False, False, True, False] and one.fail_stride[2] > 1  # k = 3000 fails
    # and the records of simulate's own scan over the drawn heights, for one robot
    hs = T.stochastic(1, sigma=0.03).heights(N)
    rec = _simulate(as_arrays(Params.paper(k=K[1])), T.StrideGround(jnp.asarray(hs), jnp.int32(1)))
    for name in ("apex_y", "apex_vx", "apex_href", "foot_y", "td_t", "lo_x", "dE_plus", "reached"):
        np.testing.assert_array_equal(np.asarray(getattr(rec, name)), getattr(one, name)[1], err_msg=name)


def test_stride_n_lands_at_h_n(batch):
    p, g, rec, _ = batch
    h = g.heights(N)
    np.testing.assert_array_equal(h, np.cumsum(g.steps(N), axis=1))  # h_n = dh_1 + ... + dh_n
    for i in range(len(SEEDS)):
        n = N if rec.status[i] == 0 else int(rec.fail_stride[i]) - 1  # strides that reached apex
        np.testing.assert_array_equal(rec.apex_href[i, 1:n + 1], h[i, :n])
        np.testing.assert_array_equal(rec.foot_y[i, :n], h[i, :n])
        assert rec.apex_href[i, 0] == 0.0 and rec.apex_y[i, 0] == Params.paper().y0


def test_strides_equal_the_return_map_with_dh(batch):
    """Independent of the per-stride ground: stability.return_map on raised flat ground."""
    _, g, rec, _ = batch
    p = as_arrays(Params.paper(k=K[0]))
    step = jax.jit(lambda z, dh: stability.return_map(p, z, CFG, dh=dh))
    dh = g.steps(2)[0]
    z1 = step(jnp.asarray([p.y0, p.vx0, p.vx0, 0.0]), dh[0])  # apex 0, first-stride memory
    xbar1 = (rec.lo_x[0, 0] - rec.td_x[0, 0]) / (rec.lo_t[0, 0] - rec.td_t[0, 0])
    got = [rec.apex_y[0, 1] - rec.apex_href[0, 1], rec.apex_vx[0, 1], xbar1, rec.dE_plus[0, 1]]
    np.testing.assert_allclose(np.asarray(z1), got, rtol=0, atol=1e-12)
    z2 = step(z1, dh[1])  # the Markov state carries on: stride 2 from it, on h_2 - h_1 higher
    np.testing.assert_allclose(np.asarray(z2[:2]), [rec.apex_y[0, 2] - rec.apex_href[0, 2],
                                                    rec.apex_vx[0, 2]], rtol=0, atol=1e-12)


def test_tiny_sigma_is_flat_ground():
    p = Params.paper()
    flat = _simulate(as_arrays(p), jax.tree_util.tree_map(jnp.asarray, T.flat()))  # the same forced step
    flat = jax.tree_util.tree_map(np.asarray, flat)
    tiny = run(Params.paper(k=np.full(4, p.k)), T.stochastic(SEEDS, sigma=1e-9), CFG)  # the batch's shape
    tiny = jax.tree_util.tree_map(lambda v: v[2], tiny)
    assert tiny.status == flat.status == 0
    assert np.max(np.abs(tiny.apex_href)) < 1e-8
    np.testing.assert_allclose(tiny.apex_y - tiny.apex_href, flat.apex_y - flat.apex_href, rtol=0, atol=2e-8)
    np.testing.assert_allclose(tiny.apex_vx, flat.apex_vx, rtol=0, atol=2e-8)
    # ground per stride at height 0 is flat ground, to the bit
    a = _simulate(as_arrays(p), T.StrideGround(jnp.zeros(N), jnp.int32(1)))
    b = flat
    for name in a._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name)


# ------------------------------------------------------------- metrics, block by block


class _Rec(NamedTuple):
    status: np.ndarray
    fail_stride: np.ndarray
    reached: np.ndarray
    apex_y: np.ndarray
    apex_href: np.ndarray
    apex_vx: np.ndarray
    foot_y: np.ndarray
    W_comp: np.ndarray
    peak_force: np.ndarray
    peak_friction: np.ndarray
    stance_steps: np.ndarray


def _synthetic(rng, n_runs, n):
    """Records of made-up runs: errors around the tolerance settling at random, some settling
    to a period 1 or 2, footholds stepping at random (terrain changes), some failing."""
    out = []
    y_des, xd = 0.84, 2.8
    for r in range(n_runs):
        j = np.arange(n + 1)
        decay = np.exp(-j / rng.uniform(1, 10))
        e_h = 0.03 * decay * rng.standard_normal(n + 1) + rng.choice([0.0, 0.004, 0.02]) * rng.standard_normal(n + 1)
        e_v = 0.03 * decay * rng.standard_normal(n + 1) + 0.002 * rng.standard_normal(n + 1)
        kind = r % 4
        if kind == 1:  # period 1 at the end
            e_h[-12:], e_v[-12:] = 0.003, -0.002
        elif kind == 2:  # period 2 at the end
            e_h[-12:], e_v[-12:] = np.where(np.arange(12) % 2, 0.004, -0.005), 0.001
        steps = np.where(rng.random(n) < rng.choice([0.0, 0.2, 0.6]), rng.uniform(-0.08, 0.08, n), 0.004 * rng.standard_normal(n))
        foot = np.cumsum(steps)
        fail = int(rng.integers(1, n + 1)) if kind == 3 or rng.random() < 0.2 else 0
        reached = np.full(n, 4)
        if fail:
            reached[fail - 1] = rng.integers(0, 4)
            reached[fail:] = 0
        foot = np.where(reached >= 1, foot, 0.0)
        valid = np.concatenate([[True], reached == 4])
        href = np.where(valid, np.concatenate([[0.0], foot]), 0.0)
        out.append(dict(
            status=np.int32(3 if fail else 0), fail_stride=np.int32(fail), reached=reached.astype(np.int32),
            apex_y=np.where(valid, href + y_des * (1 + e_h), 0.0), apex_href=href,
            apex_vx=np.where(valid, xd * (1 + e_v), 0.0), foot_y=foot,
            W_comp=np.where(reached >= 3, rng.uniform(0, 20, n), 0.0),
            peak_force=np.where(reached >= 1, rng.uniform(200, 900, n), 0.0),
            peak_friction=np.where(reached >= 1, rng.uniform(0, 0.6, n), 0.0),
            stance_steps=np.where(reached >= 1, rng.integers(30, 90, n), 0).astype(np.int32)))
    return _Rec(*(np.stack([o[f] for o in out]) for f in _Rec._fields))


def _by_blocks(rec, p, tol, lengths):
    """The metrics of one run from its records fed block by block to the tally."""
    n = rec.reached.shape[0]
    z = jnp.zeros_like(rec.apex_y[0])
    a0 = ApexState(t=z, x=z, y=rec.apex_y[0], vx=rec.apex_vx[0], href=rec.apex_href[0], xbar=z,
                   ts_prev=z, dE_plus=z, t_lo=z, status=jnp.int32(0) + 0 * rec.status,
                   fail_stride=rec.fail_stride)
    t = metrics.tally_start(a0, p, tol)
    s = 0
    for b in lengths:
        part = rec._replace(
            reached=rec.reached[s:s + b], foot_y=rec.foot_y[s:s + b], W_comp=rec.W_comp[s:s + b],
            peak_force=rec.peak_force[s:s + b], peak_friction=rec.peak_friction[s:s + b],
            stance_steps=rec.stance_steps[s:s + b], apex_y=rec.apex_y[s:s + b + 1],
            apex_href=rec.apex_href[s:s + b + 1], apex_vx=rec.apex_vx[s:s + b + 1])
        t = metrics.tally_update(t, part, s + 1, p, tol)
        s += b
    return metrics.tally_finish(t, a0._replace(status=rec.status, fail_stride=rec.fail_stride), p, n, tol)


def _first_true_from(mask):
    """Index of the first element from which ``mask`` stays true to the end; -1 if none."""
    suffix = jnp.flip(jnp.cumprod(jnp.flip(mask.astype(np.int32)))) > 0
    n = mask.shape[0]
    first = jnp.min(jnp.where(suffix, jnp.arange(n), n))
    return jnp.where(first < n, first, -1)


def _direct_metrics(rec, p, tol):
    """docs/model.md#metrics written over the whole records at once (the implementation of
    run_metrics before it became the fold's one block): the fold's independent reference."""
    e_h, e_v, valid = metrics.apex_errors(rec, p)
    n = e_h.shape[0] - 1
    conv = metrics.convergence(rec, p, tol)
    survived = conv["survived"]
    within = valid & (jnp.abs(e_h) < tol.tol) & (jnp.abs(e_v) < tol.tol)
    err = jnp.maximum(jnp.abs(e_h), jnp.abs(e_v))
    # terrain changes: the first stride standing on a new foothold level
    done = rec.reached >= 1
    dy = jnp.abs(jnp.diff(rec.foot_y))
    is_change = jnp.concatenate([jnp.zeros((1,), bool), (dy >= tol.change) & done[1:] & done[:-1]])
    strides = jnp.arange(1, n + 1)
    order = jnp.argsort(jnp.where(is_change, strides, n + 1))[: tol.max_changes]
    c_stride = jnp.where(is_change[order], strides[order], -1)
    nxt = jnp.concatenate([c_stride[1:], jnp.full((1,), -1)])
    c_end = jnp.where(nxt > 0, nxt, n + 1)  # apex index range [change, next change)
    apex_idx = jnp.arange(n + 1)

    def per_change(cs, ce):
        seg = (apex_idx >= cs) & (apex_idx < ce) & valid
        worst = jnp.max(jnp.where(seg, err, 0.0))
        ok_here = ~seg | within
        rec_from = _first_true_from(jnp.where(apex_idx >= cs, ok_here, True))
        recovery = jnp.where((cs > 0) & (rec_from >= cs) & jnp.any(seg), rec_from - cs, -1)
        return jnp.where(cs > 0, worst, 0.0), recovery

    c_err, c_rec = jax.vmap(per_change)(c_stride, c_end)
    reached_lo = rec.reached >= 3
    n_lo = jnp.maximum(jnp.sum(reached_lo), 1)
    tail = jnp.arange(n + 1) > n - 2 * tol.last
    settle = tail & valid
    d1 = jnp.max(jnp.where(settle[1:] & settle[:-1], jnp.abs(jnp.diff(e_h)) + jnp.abs(jnp.diff(e_v)), 0.0))
    if n >= 2:
        d2 = jnp.max(jnp.where(settle[2:] & settle[:-2],
                               jnp.abs(e_h[2:] - e_h[:-2]) + jnp.abs(e_v[2:] - e_v[:-2]), 0.0))
    else:  # one stride: no period-2 pattern can be seen
        d2 = jnp.asarray(jnp.inf, e_h.dtype)
    period = jnp.where(~survived, 0, jnp.where(d1 < tol.period_tol, 1, jnp.where(d2 < tol.period_tol, 2, 0)))
    return dict(
        **conv, status=rec.status,
        fail_stride=rec.fail_stride, n_apex=jnp.sum(valid).astype(jnp.int32) - 1,
        change_stride=c_stride.astype(jnp.int32), change_max_err=c_err,
        change_recovery=c_rec.astype(jnp.int32), n_changes=jnp.sum(is_change).astype(jnp.int32),
        comp_energy_per_stride=jnp.sum(jnp.where(reached_lo, rec.W_comp, 0.0)) / n_lo,
        peak_force=jnp.max(rec.peak_force), peak_friction=jnp.max(rec.peak_friction),
        period=period.astype(jnp.int32), stance_steps=jnp.sum(rec.stance_steps).astype(jnp.int32),
    )


@pytest.mark.parametrize("tol", [Tolerance(), Tolerance(tol=0.02, last=1, change=0.01, max_changes=2)])
def test_tally_equals_run_metrics(tol):
    """The metrics' fold, block by block and as run_metrics (one block), equals the rules
    written over the whole records at once (:func:`_direct_metrics`)."""
    n = 30
    rec = _synthetic(np.random.default_rng(11), 40, n)
    p = as_arrays(Params.paper())
    ref = jax.jit(jax.vmap(lambda r: _direct_metrics(r, p, tol)))(rec)
    one = jax.jit(jax.vmap(lambda r: run_metrics(r, p, tol)))(rec)
    assert list(one) == list(ref)
    for k in ref:
        assert one[k].dtype == ref[k].dtype and one[k].shape == ref[k].shape, k
        np.testing.assert_array_equal(np.asarray(one[k]), np.asarray(ref[k]), err_msg=f"{k}, run_metrics")
    for lengths in ([30], [1, 1, 7, 7, 14]):
        got = jax.jit(jax.vmap(lambda r: _by_blocks(r, p, tol, lengths)))(rec)
        assert set(got) == set(ref)
        for k in ref:
            a, b = np.asarray(got[k]), np.asarray(ref[k])
            assert a.dtype == b.dtype and a.shape == b.shape, k
            if k == "comp_energy_per_stride":  # a sum taken in another order
                np.testing.assert_allclose(a, b, rtol=1e-14, err_msg=k)
            else:
                np.testing.assert_array_equal(a, b, err_msg=f"{k}, blocks {lengths}")
    # the cases are there: failures, changes past the slots, recoveries, both periods
    assert (ref["status"] != 0).any() and (ref["n_changes"] > tol.max_changes).any()
    assert (ref["change_recovery"] > 0).any() and (ref["change_recovery"] == -1).any()
    assert {1, 2} <= set(np.asarray(ref["period"]).tolist()) and (ref["converged"]).any()


# ------------------------------------------------------------------------ the sweep


@pytest.fixture(scope="module")
def sweeps():
    base = dict(grid={"seed": SEEDS}, terrain="stochastic", sigma=0.03, config=CFG, records=True,
                base=Params.paper(), chunk=8)
    one = run_sweep(SweepSpec(**base), progress=False)
    blk = run_sweep(SweepSpec(**base, block=5), progress=False)
    return one, blk


def test_sweep_equals_runs_and_blocks(sweeps):
    one, blk = sweeps
    p = Params.paper()
    recs = run(p, T.stochastic(SEEDS, sigma=0.03), CFG)
    for i, seed in enumerate(SEEDS):
        cell = one.sel(seed=seed)
        m = run_metrics(jax.tree_util.tree_map(lambda v: v[i], recs), p, Tolerance())
        assert int(cell.status) == int(recs.status[i]) and int(cell.fail_stride) == int(recs.fail_stride[i])
        np.testing.assert_array_equal(cell.apex_y.values, recs.apex_y[i])
        np.testing.assert_array_equal(cell.apex_href.values, recs.apex_href[i])
        assert float(cell.err_est) == float(recs.err_est[i])  # the estimate from the worst apex
        for k in ("survived", "converged", "strides_to_converge", "n_apex", "n_changes", "change_stride",
                  "change_recovery", "period", "stance_steps"):
            np.testing.assert_array_equal(cell[k].values, np.asarray(m[k]), err_msg=k)
        for k in ("change_max_err", "comp_energy_per_stride", "peak_force", "peak_friction"):
            np.testing.assert_allclose(cell[k].values, np.asarray(m[k]), rtol=1e-13, atol=1e-15, err_msg=k)
    assert one.attrs["terrain"] == "stochastic" and int(one.n_changes.max()) > 0
    for v in one.data_vars:  # in blocks of 4: the same, to rounding of one sum
        if v == "comp_energy_per_stride":
            np.testing.assert_allclose(blk[v].values, one[v].values, rtol=1e-14)
        else:
            np.testing.assert_array_equal(blk[v].values, one[v].values, err_msg=v)


def test_sweep_mixed_kinds_and_outcome_only(sweeps):
    one, _ = sweeps
    grid = {"terrain": ["flat", "stochastic"], "seed": SEEDS[:2]}
    mixed = run_sweep(SweepSpec(grid=grid, sigma=0.03, config=CFG, records=True, chunk=8), progress=False)
    flat = run_sweep(SweepSpec(grid={"seed": SEEDS}, terrain="flat", config=CFG, records=True, chunk=8),
                     progress=False)  # (4 configurations: the compiled call of the mixed sweep)
    for v in one.data_vars:
        np.testing.assert_array_equal(mixed[v].sel(terrain="stochastic").values, one[v].values[:2], err_msg=v)
        np.testing.assert_array_equal(mixed[v].sel(terrain="flat").values, flat[v].values[:2], err_msg=v)
    # without metrics (sweep.evaluate, as transition maps call it): status and the last apex
    spec = SweepSpec(grid={"seed": SEEDS}, terrain="stochastic", sigma=0.03, config=CFG, chunk=8, metrics=False,
                     records=True)
    _, res = evaluate(spec, progress=False)
    np.testing.assert_array_equal(res["status"], one.status.values)
    last = one.apex_y.values[:, -1] - one.apex_href.values[:, -1]
    np.testing.assert_array_equal(res["last_height"], last)
    np.testing.assert_array_equal(res["last_vx"], one.apex_vx.values[:, -1])


def test_sweep_spec_checks():
    from slipjax.analyses.sweep import SweepError

    with pytest.raises(SweepError, match="mutually exclusive"):
        SweepSpec(grid={"a": [0.01, 0.02]}, terrain="stochastic", sigma=0.02).check()
    with pytest.raises(SweepError, match=r"axis sigma: sigma=2 is out of range: need 0 < sigma <= 1 m"):
        SweepSpec(grid={"sigma": [0.01, 2.0]}, terrain="stochastic").check()
    a = SweepSpec(grid={"seed": SEEDS}, terrain="stochastic").fingerprint()
    assert a != SweepSpec(grid={"seed": SEEDS}, terrain="stochastic", sigma=0.03).fingerprint()


# ---------------------------------------------------------------------- command line


def test_cli_run_stochastic(tmp_path):
    import json

    for extra, name in ((["--set", "sigma=0.02"], "sigma"), (["--set", "a=0.03"], "a")):
        out, js = tmp_path / name, tmp_path / f"{name}.json"
        rc = main(["run", "--scenario", "stochastic", *extra, "--set", "seed=3", "--strides", str(N),
                   "--dt", "0.004", "--out", str(out), "--json", str(js), "--quiet"])
        assert rc == 0
        for f in ("stochastic-vsc.png", "stochastic-vsc-motion.png", "stochastic-vsc.csv"):
            assert (out / f).stat().st_size > 0
        d = json.loads(js.read_text())
        assert d["terrain"]["seed"] == 3 and name in d["terrain"]
        dist = "gauss" if name == "sigma" else "uniform"
        h = T.Stochastic(3, dist, 0.02 if name == "sigma" else 0.03).heights(N)
        href = [v for v in d["apex_href"][1:] if v is not None]  # the apexes reached
        assert len(href) > 0 and href == list(h[:len(href)])


@pytest.fixture
def no_sim(monkeypatch):
    import slipjax.engine.runner
    import slipjax.analyses.sweep

    def boom(*a, **k):
        raise AssertionError("the simulation ran")
    monkeypatch.setattr(slipjax.engine.runner, "run", boom)
    monkeypatch.setattr(slipjax.analyses.sweep, "run_sweep", boom)


@pytest.mark.parametrize("argv, needle", [
    (["run", "--scenario", "stochastic", "--set", "sigma=0"], "sigma=0 is out of range: need 0 < sigma <= 1 m"),
    (["run", "--scenario", "stochastic", "--set", "sigma=1.5"], "need 0 < sigma <= 1 m"),
    (["run", "--scenario", "stochastic", "--set", "a=-0.1"], "a=-0.1 is out of range: need 0 < a <= 1 m"),
    (["run", "--scenario", "stochastic", "--set", "a=0.1", "--set", "sigma=0.1"], "mutually exclusive"),
    (["run", "--scenario", "rough", "--set", "sigma=0.1"], "only the stochastic terrain takes it"),
    (["run", "--set", "seed=2"], "stochastic terrains take it"),
    (["sweep", "--set", "terrain=stochastic", "--set", "a=2", "--grid", "seed=0:4"], "need 0 < a <= 1 m"),
    (["sweep", "--set", "terrain=stochastic", "--grid", "sigma=0:0.1:3"], "axis sigma: sigma=0 is out of range"),
    (["sweep", "--set", "terrain=stochastic", "--set", "sigma=0.02", "--grid", "a=0.01,0.02"], "mutually exclusive"),
    (["sweep", "--grid", "mu=0:0.2:3", "--set", "sigma=0.02"], "only the stochastic terrain takes it"),
    (["sweep", "--set", "terrain=moon", "--grid", "mu=0:0.2:3"], "terrain must be one of"),
    (["gradcheck", "--scenario", "stochastic"], "changes per stride"),
])
def test_cli_errors_before_compiling(argv, needle, tmp_path, capsys, no_sim):
    rc = main(argv + (["--out", str(tmp_path / "o.nc")] if argv[0] == "sweep" else []))
    assert rc == 2
    assert needle in one_line_error(capsys.readouterr().err)


def test_cli_sweep_stochastic(tmp_path, capsys):
    out = tmp_path / "s.nc"
    rc = main(["sweep", "--set", "terrain=stochastic", "--set", "sigma=0.02", "--grid", "seed=0:8",
               "--strides", "300", "--out", str(out), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    assert "8 configurations (seed 8), 300 strides each" in capsys.readouterr().out
    from slipjax.analyses.sweep import open_result

    ds = open_result(str(out))
    assert ds.attrs["terrain"] == "stochastic" and ds.fail_stride.dims == ("seed",)
    assert (tmp_path / "s.png").stat().st_size > 0
    assert float(ds.err_est.max()) <= 1e-6
