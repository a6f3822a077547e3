"""The paper's claims (docs/model.md#paper-results), measured. Where the template model differs, the test
asserts what it does do, with its figures, and README says so."""

import numpy as np

from conftest import N30
from slipjax import SimConfig, run, scenarios

SimConfigs = {40: SimConfig(n_strides=40)}


def errors(r, p):
    eh = (r.apex_y - r.apex_href - p.y_des) / p.y_des
    ev = (r.apex_vx - p.xd_des) / p.xd_des if p.xd_des > 0 else r.apex_vx / np.sqrt(p.g * p.r0)
    return eh, ev


def test_hopping_recovers_within_two_cycles_with_hfc_and_decays_without():
    sc = scenarios.get("hop", 30)
    r = run(sc.params, sc.terrain, N30)
    assert r.status == 0
    eh, ev = errors(r, sc.params)
    # measured: 0.8400, 0.8259 (first stance uncompensated, dE_plus_1 = 0), 0.8406, ...
    assert abs(eh[2]) < 0.01 and np.all(np.abs(eh[2:]) < 0.01)
    assert np.all(np.abs(ev) < 1e-12)  # it stays in place
    sc = scenarios.get("hop-open", 30)
    r = run(sc.params, sc.terrain, N30)
    n = int(np.sum(r.reached == 4)) + 1
    assert n >= 10
    assert np.all(np.diff(r.apex_y[:n]) < 0)  # decays every cycle


def test_flat_running_converges_within_1_percent():
    sc = scenarios.get("flat", 30)
    r = run(sc.params, sc.terrain, N30)
    eh, ev = errors(r, sc.params)
    assert r.status == 0
    # measured steady state: +0.51 % height, -0.59 % speed (the paper's Ts bias, docs/model.md#control)
    assert np.all(np.abs(eh[-10:]) < 0.01) and np.all(np.abs(ev[-10:]) < 0.01)
    assert np.ptp(eh[-5:]) < 1e-4  # settled to period 1


def _recovery(name, n_strides=40):
    sc = scenarios.get(name, n_strides)
    r = run(sc.params, sc.terrain, SimConfigs[n_strides])
    assert r.status == 0
    eh, ev = errors(r, sc.params)
    e = np.maximum(np.abs(eh), np.abs(ev))[1:]  # apex n, n = 1..N
    change = np.flatnonzero(np.diff(r.foot_y) != 0) + 1  # index of the first stride on a new level
    return e, change


def test_sunken_and_stairs_down_errors_return_to_about_1_percent_after_each_change():
    """Measured (VSC, 40 strides): the stride that meets a new level jumps (sunken: +6 %
    entering the pit, -5 % leaving; stairs: +18 % per 150 mm step down, since the apex is
    measured above the new foothold), then the errors are back within 2.5 % (largest
    measured 2.07 %) after 2 strides
    and within 1 % (0.5-0.6 %) by the end: "about 1 %" holds in that sense. Between the
    stairs' edges (7 strides apart) the speed error oscillates up to 2.1 %."""
    for name, n_changes in (("sunken", 2), ("stairs-down", 4)):
        e, change = _recovery(name)
        assert len(change) == n_changes, (name, change)
        bounds = list(change) + [len(e)]
        for a, b in zip(bounds[:-1], bounds[1:]):
            assert e[a] > 0.04  # the disturbance is real
            assert np.all(e[a + 2 : b] < 0.025), (name, a, e[a : b])
        assert np.all(e[-5:] < 0.01), (name, e[-5:])
