"""Gradients through the closed loop: forward = reverse = finite differences; event-time
sensitivities; the snapped-event variant is wrong; no NaN with failures or clipping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from slipjax import Params, SimConfig, terrain as T
from slipjax.analyses import gradients as G
from slipjax.model.flight import touchdown
from slipjax.engine.runner import as_arrays, terrain_arrays

CFG = SimConfig(n_strides=10)
B = 4
NAMES = ("mu", "k", "c", "dt_imp")
STRATEGY_BATCH = ("vsc", "cfc", "ric", "none")


def rough_batch():
    return T.stack([T.rough_smooth(seed=s, x_max=30.0) for s in range(B)])


def strategies_problem(**params):
    """One robot per compensation strategy (VSC, CFC, RIC, whose impulse ends at a time cap
    t_B + dt_imp, and none) on rough ground, differentiated in the gains, the stiffness,
    the damping and the impulse duration. Every problem of this shape shares the compiled
    objective and gradients (the module's fixtures, the stiff leg, the two-device run)."""
    from slipjax.model.params import STRATEGIES

    codes = np.array([STRATEGIES.index(s) for s in STRATEGY_BATCH])
    return G.problem(NAMES, Params.paper(strategy=codes, **params), rough_batch(), CFG, fix_step=True)


@pytest.fixture(scope="module")
def prob():
    return strategies_problem()


@pytest.fixture(scope="module")
def grads(prob):
    (vf, (sf, _)), gf = G.value_and_grad(prob, mode="forward")
    (vr, (sr, _)), gr = G.value_and_grad(prob, mode="reverse")
    fd, _ = G.finite_difference(prob, rel_step=1e-6)
    return dict(vf=float(vf), vr=float(vr), gf=np.asarray(gf), gr=np.asarray(gr), fd=fd,
                sf=np.asarray(sf), sr=np.asarray(sr))


def test_forward_equals_reverse(grads):
    assert np.all(grads["sf"] == 0) and np.all(grads["sr"] == 0)
    assert abs(grads["vf"] - grads["vr"]) <= 1e-12 * abs(grads["vf"])
    np.testing.assert_allclose(grads["gf"], grads["gr"], rtol=1e-9, atol=0)


def test_autodiff_matches_central_differences(grads):
    # measured: 4e-8 (mu) and 4e-9 (k) relative on continuous rough ground
    np.testing.assert_allclose(grads["gf"], grads["fd"], rtol=1e-5, atol=0)
    np.testing.assert_allclose(grads["gr"], grads["fd"], rtol=1e-5, atol=0)


def test_touchdown_time_gradient_is_the_implicit_function_formula():
    """dt/dtheta = -(dg/dtheta)/(dg/dt) for g = y - r0 cos(th) - h(x + r0 sin(th))."""
    r0, g, y0, vx = 0.74, 9.81, 0.84, 2.8
    for ground, slope in ((T.flat(), 0.0), (T.profile([0.0, 20.0], [0.0, 1.0], linear=True), 0.05)):
        tj = terrain_arrays(ground)

        def t_td(th):
            return touchdown(1.0, y0 + slope * 1.0, vx, th, r0, g, tj)[0]

        for th in (0.1, 0.3):
            t = float(t_td(th))
            dg_dth = r0 * np.sin(th) - slope * r0 * np.cos(th)
            dg_dt = -g * t - slope * vx
            assert float(jax.grad(t_td)(th)) == pytest.approx(-dg_dth / dg_dt, rel=1e-12)


def test_stance_event_time_gradients_match_finite_differences():
    """d(bottom time)/d(theta_td) and d(liftoff time)/d(k) through the located events."""
    base = as_arrays(Params.paper(controller="fixed", theta_td=0.3))
    tj = terrain_arrays(T.flat())
    from slipjax.model.integrate import simulate

    from slipjax.model.accuracy import stance_step

    h = stance_step(base, SimConfig())  # held fixed: the derivative at a fixed step

    def times(x):
        p = base._replace(theta_td=x[0], k=x[1])
        r = simulate(p, tj, SimConfig(n_strides=1), h)
        return jnp.stack([r.bottom_t[0], r.lo_t[0]])

    x = jnp.array([0.3, 6000.0])
    jac = np.asarray(jax.jit(jax.jacfwd(times))(x))
    f = jax.jit(times)
    for i, h in enumerate((1e-6, 1e-2)):
        e = np.zeros(2)
        e[i] = h
        fd = (np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h)
        np.testing.assert_allclose(jac[:, i], fd, rtol=1e-5)


def test_snapped_events_give_wrong_gradients(prob, grads):
    """Snapping events to the step grid (cfg.locate=False) makes the objective piecewise
    constant in time: its autodiff gradient misses the event-time sensitivity and
    disagrees with the finite differences of the located objective."""
    snapped = prob._replace(cfg=CFG._replace(locate=False))
    (_, _), gs = G.value_and_grad(snapped, mode="forward")
    gs = np.asarray(gs)
    rel = np.abs(gs - grads["fd"]) / np.abs(grads["fd"])
    assert np.all(np.isfinite(gs))
    assert np.max(rel) > 1e-2, rel  # measured: wrong by far more than the 1e-5 of the located
    rel_located = np.abs(grads["gf"] - grads["fd"]) / np.abs(grads["fd"])
    assert np.max(rel_located) < 1e-5


def test_no_nan_in_gradients_with_failures_and_angle_clipping(prob):
    y0 = np.array([0.84, 0.2, 0.84, 0.84])  # sample 1 stubs its toe at once
    vx0 = np.array([2.8, 2.8, 10.0, 2.8])  # sample 2 asks for an arcsin argument > 1
    bad = strategies_problem(y0=y0, vx0=vx0)  # the shapes of prob: forward mode compiles nothing
    for mode in ("forward", "reverse"):
        (v, (status, losses)), g = G.value_and_grad(bad, mode=mode)
        assert np.all(np.isfinite(np.asarray(g))) and np.isfinite(float(v)), mode
        assert int(status[1]) != 0  # failed, and its loss is the finite penalty
        assert float(losses[1]) == pytest.approx(1.0)
    from slipjax import run

    r = run(Params.paper(vx0=10.0), T.flat(), CFG)
    assert bool(r.angle_saturated[0])


def test_every_strategy_and_reverse_loop_agree(prob, grads):
    """Every strategy in one batch (``prob``): forward mode, the adjoint reverse mode (the
    default) and plain jax.grad through the bounded scans give the same gradient, and the
    impulse duration matters (through the RIC sample: the cap's sensitivity is tested)."""
    scan = G.scan_config(jax.tree_util.tree_map(np.asarray, prob.base), CFG, loop="scan")
    (_, (status, _)), gs = G.value_and_grad(prob._replace(cfg=scan), mode="reverse")
    assert np.all(np.asarray(status) == 0)
    np.testing.assert_allclose(np.asarray(gs), grads["gf"], rtol=1e-9, atol=0)
    assert abs(grads["gf"][3]) > 1e-6


def test_gradients_exact_on_a_stiff_leg(prob, grads):
    """At k = 20000 N/m (omega dt = 0.15) an event shift along the rates at the event,
    instead of the exact dRK4/dtau, is off by ~5e-5 relative; the exact one matches the
    central differences as well as at the paper's k. Same shapes as ``prob``: no compile."""
    stiff = strategies_problem(k=20000.0)
    (_, (status, _)), gf = G.value_and_grad(stiff, mode="forward")
    # reverse mode with prob's trip bounds (enough here: the stiffer leg's stance takes
    # fewer of its smaller steps), so that it too runs prob's compiled program
    bounds = G.scan_config(jax.tree_util.tree_map(np.asarray, prob.base), CFG)
    (_, (status_r, _)), gr = G.value_and_grad(stiff._replace(cfg=bounds), mode="reverse")
    assert np.all(np.asarray(status_r) == 0)
    fd, _ = G.finite_difference(stiff, rel_step=1e-6)
    assert np.all(np.asarray(status) == 0)
    np.testing.assert_allclose(np.asarray(gf), fd, rtol=1e-6, atol=0)  # measured 8e-8, 3e-8
    np.testing.assert_allclose(np.asarray(gr), np.asarray(gf), rtol=1e-9, atol=0)


TWO_DEVICES = r"""
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
sys.path.insert(0, {here!r})
import test_gradients as tg
from slipjax.analyses import gradients as G
assert len(jax.devices()) == 2
prob = tg.strategies_problem()
assert G.devices_for(G.batch_size_of(prob)) == 2
(vf, _), gf = G.value_and_grad(prob, mode="forward")
(vr, _), gr = G.value_and_grad(prob._replace(cfg=prob.cfg._replace(checkpoint_strides=True)), mode="reverse")
print(json.dumps(dict(vf=float(vf), gf=[float(x) for x in gf], gr=[float(x) for x in gr])))
"""


def test_gradients_split_over_two_devices_equal_one(grads):
    """With one device per core the batch is shard_map-ped and the parts psum-ed: same numbers
    (reverse mode there with the strides checkpointed, ``checkpoint_strides``: the same
    gradient as without, which the module's fixture computes)."""
    import json
    import os
    import subprocess
    import sys

    from sweep_results import with_devices

    here = os.path.dirname(__file__)
    r = subprocess.run([sys.executable, "-c", TWO_DEVICES.format(here=here)], capture_output=True,
                       text=True, env=with_devices(2), timeout=600, cwd=here)
    assert r.returncode == 0, r.stderr[-3000:]
    two = json.loads(r.stdout.strip().splitlines()[-1])
    assert abs(two["vf"] - grads["vf"]) <= 1e-12 * abs(grads["vf"])
    np.testing.assert_allclose(two["gf"], grads["gf"], rtol=1e-10, atol=0)
    np.testing.assert_allclose(two["gr"], grads["gr"], rtol=1e-10, atol=0)
