"""Batches: failure isolation, vmapped equals looped, no recompilation."""

import jax
import numpy as np
import pytest

from conftest import N30
from slipjax import STATUSES, Params, accuracy, run, terrain
from slipjax.model.params import RIC, VSC, impulse_for
from slipjax.engine import edge
from slipjax.engine.runner import REC, program, terrain_host

FIELDS = ("apex_y", "apex_vx", "td_t", "lo_t", "bottom_r", "dE_plus", "dE_minus", "theta_td",
          "peak_force", "W_comp")
ACROSS_PROGRAMS = 1e-10
"""How close (relative) records of one sample are in two programs: alone (8 lanes, or the
one-robot program) and in the batch (32 lanes). XLA fuses and contracts the programs'
arithmetic differently, so values differ by a few ulp, and a rough-ground run amplifies
that over its strides (measured: bit for bit equal for 24 strides, then 4e-12 of
peak_force by stride 27)."""


def mixed_batch():
    rng = np.random.default_rng(7)
    n = 16
    mu = rng.uniform(0.05, 0.2, n)
    k = rng.uniform(5000.0, 8000.0, n)
    c = np.full(n, 10.0)
    theta = np.full(n, 0.3)
    ctrl = np.zeros(n, np.int32)
    strat = rng.integers(0, 3, n).astype(np.int32)  # vsc, cfc, ric mixed
    k[3] = 600.0  # too soft: the body falls
    ctrl[7], theta[7] = 1, 0.7  # fixed, far ahead: bounces back
    ctrl[11], theta[11] = 1, -0.2  # fixed, behind: never rises (no apex)
    p = Params.paper(mu=mu, k=k, c=c, theta_td=theta, controller=ctrl, strategy=strat)
    rough = [terrain.rough(seed=s, x_max=60.0) for s in range(n)]
    return p, terrain.stack(rough)


@pytest.fixture(scope="module")
def batch_result():
    p, t = mixed_batch()
    return p, t, run(p, t, N30)


def test_failures_are_flagged_and_isolated(batch_result):
    p, t, r = batch_result
    names = [STATUSES[s] for s in r.status]
    assert names[3] == "fall" and names[7] == "bounce_back" and names[11] == "no_apex"
    assert r.fail_stride[3] >= 1 and r.fail_stride[7] >= 1 and r.fail_stride[11] == 1
    others = [i for i in range(16) if i not in (3, 7, 11)]
    assert all(names[i] == "ok" for i in others)
    for leaf in r:
        a = np.asarray(leaf)
        if a.dtype.kind == "f":
            assert np.all(np.isfinite(a))
    # entries past a failure hold the fill value; 'reached' marks them
    for i in (3, 7, 11):
        n = r.fail_stride[i]
        assert np.all(r.reached[i, n:] == 0) and np.all(r.apex_y[i, n + 1 :] == 0)


def test_batch_equals_each_sample_alone(batch_result):
    p, t, r = batch_result
    for i in range(16):
        pi = Params(*(np.asarray(leaf)[i] if np.ndim(leaf) else leaf for leaf in p))
        ti = terrain.Terrain(*(np.asarray(a)[i] for a in t))
        ri = run(pi, ti, N30)
        assert ri.status == r.status[i] and ri.fail_stride == r.fail_stride[i]
        for f in FIELDS:
            # relative to the quantities a field is computed from (energies: E_TD ~ 290 J)
            scale = np.max(np.abs(r.E_td[i])) if f.startswith(("dE", "W_")) else 1.0
            np.testing.assert_allclose(getattr(ri, f), getattr(r, f)[i], rtol=ACROSS_PROGRAMS,
                                       atol=ACROSS_PROGRAMS * scale)


def test_second_call_with_same_shapes_does_not_recompile(batch_result):
    p, t, _ = batch_result
    n_dev = len(jax.local_devices())
    fn, _ = program(impulse_for(p, N30), True, n_dev)
    before = fn._cache_size()
    assert before >= 1  # the fixture's run compiled this very program
    run(p._replace(mu=np.asarray(p.mu) * 1.01), t, N30)
    assert fn._cache_size() == before
    # one robot: flat and sunken terrains share a padded size, hence one compile
    single, _ = program(impulse_for(Params.paper(), N30), False, n_dev)
    run(Params.paper(), terrain.flat(), N30)
    n = single._cache_size()
    assert n >= 1
    run(Params.paper(mu=0.12), terrain.sunken(), N30)
    assert single._cache_size() == n


def test_impulse_segment_left_out_only_without_ric(batch_result):
    """Without a RIC sample the impulse segment is not compiled, and nothing changes:
    the same batch (its RIC samples made VSC) through the program with the segment and
    through the one without it gives the same bits in every record."""
    p, t, _ = batch_result
    q = p._replace(strategy=np.where(np.asarray(p.strategy) == RIC, VSC, p.strategy).astype(np.int32))
    assert impulse_for(p, N30).impulse and not impulse_for(q, N30).impulse
    n = len(q.mu)
    n_dev = len(jax.local_devices())
    lanes = edge.lanes_for(2 * n, n_dev, N30.n_strides)  # as run() calls it: the fixture's program
    inputs = edge.pack_chunk(q, terrain_host(t, n), n) + (np.asarray(accuracy.stance_step(q, N30)),)
    records = lambda name: name[len(REC):] if name.startswith(REC) else None

    def through(config):
        fn, layout = program(config, True, n_dev)
        return layout.unpack(*edge.map_chunks(fn, inputs, n, lanes), records)

    with_seg, without = through(N30), through(N30._replace(impulse=False))
    assert with_seg.keys() == without.keys() and len(with_seg) > 30
    for name in with_seg:
        assert np.array_equal(with_seg[name], without[name]), name
    with pytest.raises(ValueError, match="impulse=False .* strategy='ric'"):
        run(p, t, N30._replace(impulse=False))


def test_values_only_trace_changes_no_bit(batch_result):
    """The dispatched runs are traced without the derivative-only event code
    (``spread(values=True)``, :func:`slipjax.model.events.values_only`): the same batch
    through the program run() uses and through one traced with that code gives the same
    bits in every record, and the values-only program traces a good deal less."""
    from slipjax.engine.runner import run_one
    from slipjax.results.metrics import Tolerance

    p, t, _ = batch_result
    config = impulse_for(p, N30)
    n = len(p.mu)
    n_dev = len(jax.local_devices())
    lanes = edge.lanes_for(2 * n, n_dev, N30.n_strides)
    inputs = edge.pack_chunk(p, terrain_host(t, n), n) + (np.asarray(accuracy.stance_step(p, N30)),)
    records = lambda name: name[len(REC):] if name.startswith(REC) else None  # noqa: E731
    fn, layout = program(config, True, n_dev)
    full_layout = edge.OutputLayout()
    full = edge.spread(run_one, (config, Tolerance(), full_layout), n_dev, True, values=False)
    got = layout.unpack(*edge.map_chunks(fn, inputs, n, lanes), records)
    want = full_layout.unpack(*edge.map_chunks(full, inputs, n, lanes), records)
    assert got.keys() == want.keys() and len(got) > 30
    for name in got:
        assert np.array_equal(got[name], want[name]), name
    chunk = [np.asarray(a)[:lanes] for a in inputs]
    sizes = [len(s._jits[0].lower(*chunk).as_text()) for s in (fn, full)]
    assert sizes[0] < 0.85 * sizes[1], sizes


def test_record_block_unpacks_to_the_records_of_the_scan():
    """The run program's records go through the stride scan as one block
    (integrate.simulate_block) and are packed whole (OutputLayout.pack's block): every
    record comes back with its shape, dtype and value, as simulate gives it one array per
    record (to rounding: XLA's kernels differ), on a run that fails in stride 4."""
    from slipjax.model.integrate import simulate, simulate_block
    from slipjax.model.params import SimConfig

    cfg = SimConfig(n_strides=6, save_stance=3)
    p = Params.paper(k=2500.0)  # too soft for the paper's speed: fails within the run
    t = terrain_host(terrain.rough(seed=3, x_max=30.0))
    layout = edge.OutputLayout()

    def both(p, t):
        rec, _, block = simulate_block(p, t, cfg)
        return simulate(p, t, cfg), rec, layout.pack({"status": rec.status}, block, REC)

    plain, viewed, (fl, it) = jax.jit(both)(p, t)
    got = layout.unpack(np.asarray(fl)[None], np.asarray(it)[None])
    assert plain.status != 0 and plain.fail_stride > 1  # failed, after some strides
    for name in plain._fields:
        want = np.asarray(getattr(plain, name))
        for v in (np.asarray(getattr(viewed, name)), got[REC + name][0] if REC + name in got else None):
            if v is None:  # run-level fields are not in the block
                assert name in ("status", "fail_stride", "dt", "err_est")
                continue
            assert v.shape == want.shape and v.dtype == want.dtype, name
            np.testing.assert_allclose(v, want, rtol=1e-14, atol=1e-14, err_msg=name)


def test_a_values_only_trace_refuses_to_be_differentiated():
    """What a values-only trace leaves out (the event-time sensitivities) is marked: a
    forward-mode derivative of a run traced under events.values_only raises, and so does
    one of a jitted run that was first traced there (jit's cache does not know the
    context); outside it the same derivative traces. Traced only, nothing compiled."""
    import jax.numpy as jnp

    from slipjax.engine.runner import as_arrays, terrain_arrays
    from slipjax.model.events import values_only
    from slipjax.model.integrate import simulate

    p, t = as_arrays(Params.paper()), terrain_arrays(terrain.flat())
    cfg = N30._replace(n_strides=2)

    def apex(mu):
        return simulate(p._replace(mu=mu), t, cfg, h=jnp.asarray(3e-3)).apex_y[-1]

    def slope(f):
        return jax.jit(lambda mu: jax.jvp(f, (mu,), (1.0,))[1])

    slope(apex).trace(0.1)
    with values_only(), pytest.raises(TypeError, match="values_only"):
        slope(apex).trace(0.1)
    jitted = jax.jit(apex)
    with values_only():
        jitted.trace(0.1)
    with pytest.raises(TypeError, match="values_only"):
        slope(jitted).trace(0.1)


def test_small_batches_run_one_configuration_per_call(batch_result, monkeypatch):
    """By default a batch of at most edge.ONE_SAMPLE_MAX configurations runs one per call
    through the one-robot program, its calls on the devices in turn (the suite sets it to 0,
    tests/conftest.py): the same statuses and failure strides as the 128-lane calls, records
    to :data:`ACROSS_PROGRAMS` as one sample alone, both devices used; and a small sweep's metrics
    likewise."""
    from slipjax import SweepSpec, run_sweep

    p, t, r = batch_result
    monkeypatch.setattr(edge, "ONE_SAMPLE_MAX", 1024)
    assert edge.one_sample_batch(16) and not edge.one_sample_batch(1025)
    assert not edge.one_sample_batch(16, platform="gpu")
    n_dev = len(jax.local_devices())
    single, _ = program(impulse_for(p, N30), False, n_dev)
    one = run(p, t, N30)
    assert single._cache_size() >= 1  # it ran through the one-robot program
    assert single._options == edge.compile_options(False)  # compiled for its start-up
    if n_dev > 1:  # the calls went to every device (a device's program loaded in the background)
        single.wait()
        assert all(all(v is not None for v in progs) for progs in single._programs.values())
    np.testing.assert_array_equal(one.status, r.status)
    np.testing.assert_array_equal(one.fail_stride, r.fail_stride)
    np.testing.assert_array_equal(one.reached, r.reached)
    for f in FIELDS + ("dt",):
        scale = np.max(np.abs(r.E_td)) if f.startswith(("dE", "W_")) else 1.0
        np.testing.assert_allclose(getattr(one, f), getattr(r, f), rtol=ACROSS_PROGRAMS, atol=ACROSS_PROGRAMS * scale,
                                   err_msg=f)
    np.testing.assert_allclose(one.err_est, r.err_est, rtol=0, atol=1e-12)
    spec = SweepSpec(grid={"mu": np.linspace(0.0, 0.3, 3), "k": np.array([600.0, 6000.0])}, config=N30)
    small = run_sweep(spec, progress=False)
    monkeypatch.setattr(edge, "ONE_SAMPLE_MAX", 0)
    batched = run_sweep(spec, progress=False)
    for name in ("status", "fail_stride", "converged", "strides_to_converge"):
        np.testing.assert_array_equal(small[name].values, batched[name].values, err_msg=name)
    for name in ("final_err_h", "final_err_v", "err_est"):
        np.testing.assert_allclose(small[name].values, batched[name].values, rtol=1e-9, atol=1e-12, err_msg=name)


def _twice(x):
    return 2.0 * x


def test_a_task_runs_beside_a_compile_and_is_dropped_if_nothing_compiles():
    """edge.while_compiling: the task starts when a program compiles within the block (a
    failing task is only its own business); with nothing to compile it is dropped."""
    import threading

    fn = edge.Spread(_twice, (), 1)
    ran, other = threading.Event(), threading.Event()

    def failing():
        raise RuntimeError("not the caller's problem")

    with edge.while_compiling(failing), edge.while_compiling(ran.set):
        np.testing.assert_array_equal(np.asarray(fn(np.arange(3.0))), [0.0, 2.0, 4.0])
    assert ran.wait(30)
    with edge.while_compiling(other.set):
        fn(np.arange(3.0))  # the same shape: compiled already
    assert not other.is_set() and not edge._WHILE_COMPILING
