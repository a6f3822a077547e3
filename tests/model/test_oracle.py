"""Against the independent scipy oracle (tests/oracle.py, DOP853, rtol = atol = 1e-12)."""

import numpy as np
import pytest

from conftest import N30, oracle_run
from slipjax import Params, SimConfig, run, terrain


@pytest.mark.parametrize("name", ["flat", "sunken", "stairs-down"])
def test_paper_scenarios_match_oracle_over_30_strides(paper_runs, name):
    sc, r, o = paper_runs[name]
    assert r.status == 0 and o["status"] == "ok"
    assert np.max(np.abs(r.apex_y - o["apex_y"])) < 1e-6
    assert np.max(np.abs(r.apex_vx - o["apex_vx"])) < 1e-6
    assert np.array_equal(r.apex_href, o["apex_href"])  # same footholds, same terrain levels
    for key in ("td_t", "bottom_t", "lo_t"):  # event times agree too
        assert np.max(np.abs(getattr(r, key) - o[key])) < 1e-5, key
    for key in ("dE_plus", "dE_minus", "theta_td"):
        assert np.max(np.abs(getattr(r, key) - o[key])) < 1e-4, key


def test_located_event_guards_are_below_1e9(paper_runs):
    for name, (sc, r, o) in paper_runs.items():
        assert r.guard_residual.max() < 1e-9, name  # |rdot| at BOTTOM [m/s], |F| at LIFTOFF [N]
        # recompute the liftoff guard from the recorded state, independently of the loop
        p = sc.params
        dx, dy = r.lo_x - r.foot_x, r.lo_y - r.foot_y
        rr = np.hypot(dx, dy)
        rdot = (dx * r.lo_vx + dy * r.lo_vy) / rr
        dk = 2 * r.dE_plus / (p.r0 - r.bottom_r) ** 2
        force = (p.k + dk) * (p.r0 - rr) - p.c * rdot
        assert np.max(np.abs(force)) < 1e-9, name
        assert np.allclose(rr, r.lo_r, atol=1e-14)


def test_ric_impulse_end_is_located():
    p = Params.paper(strategy="ric")
    r = run(p, terrain.flat(), N30)
    o = oracle_run(p, terrain.flat(), 30)
    assert r.status == 0 and o["status"] == "ok"
    assert np.allclose(r.ric_end_t - r.bottom_t, 1e-3, atol=1e-13)
    assert np.max(np.abs(r.ric_end_t - o["ric_end_t"])) < 1e-5
    assert np.max(np.abs(r.apex_y - o["apex_y"])) < 1e-6
    assert np.max(np.abs(r.apex_vx - o["apex_vx"])) < 1e-6


@pytest.mark.parametrize("strategy", ["cfc", "none"])
def test_other_strategies_match_oracle(strategy):
    p = Params.paper(strategy=strategy)
    r = run(p, terrain.flat(), N30)
    o = oracle_run(p, terrain.flat(), 30)
    names = ("ok", "fall", "collapse", "no_touchdown", "no_apex", "no_liftoff", "bounce_back", "stubbed")
    assert names[int(r.status)] == o["status"] and r.fail_stride == o["fail_stride"]
    n = int(np.sum(r.reached == 4)) + 1  # apexes reached (none: energy decays, the toe stubs)
    assert np.max(np.abs(r.apex_y[:n] - o["apex_y"][:n])) < 1e-6


def test_rough_ground_and_measured_ts_match_oracle():
    """Rough ground amplifies errors more than the paper scenarios: measured, the largest
    apex difference is 5.7e-6 m (rough, measured Ts, apex 19; 3.9e-7 m at dt/2, fourth
    order), 2.6e-7 m otherwise. The bound here is 1e-5 m."""
    for t in (terrain.rough(seed=3, amplitude=0.02, x_max=60), terrain.rough_smooth(seed=3, x_max=60)):
        for ts in ("paper", "measured"):
            p = Params.paper(ts_mode=ts)
            r = run(p, t, N30)
            o = oracle_run(p, t, 30)
            assert (r.status == 0) == (o["status"] == "ok")
            n = int(np.sum(r.reached == 4)) + 1
            assert np.max(np.abs(r.apex_y[:n] - o["apex_y"][:n])) < 1e-5


def test_passive_slip_one_stride_grid_matches_oracle():
    """m = 80 kg, k = 8200 N/m, r0 = 1 m, c = 0, one energy; a grid of apex heights and angles."""
    m, g = 80.0, 9.81
    e_over_m = 0.5 * 5.0**2 + g * 1.0
    ys, ths = np.meshgrid(np.linspace(0.95, 1.25, 7), np.linspace(0.05, 0.6, 12))
    ys, ths = ys.ravel(), ths.ravel()
    vx = np.sqrt(2 * (e_over_m - g * ys))
    p = Params.paper(m=m, k=8200.0, r0=1.0, c=0.0, y0=ys, vx0=vx, xd_des=5.0, y_des=1.0,
                     controller="fixed", theta_td=ths)
    r = run(p, terrain.flat(), SimConfig(n_strides=1))
    names = np.array(["ok", "fall", "collapse", "no_touchdown", "no_apex", "no_liftoff",
                      "bounce_back", "stubbed", "non_finite", "trip_limit"])
    agree = 0
    for i in range(ys.size):
        pi = Params.paper(m=m, k=8200.0, r0=1.0, c=0.0, y0=ys[i], vx0=vx[i], xd_des=5.0,
                          y_des=1.0, controller="fixed", theta_td=ths[i])
        o = oracle_run(pi, terrain.flat(), 1)
        assert names[r.status[i]] == o["status"], (ys[i], ths[i])
        if o["status"] == "ok":
            agree += 1
            assert abs(r.apex_y[i, 1] - o["apex_y"][1]) < 1e-6
            assert abs(r.apex_vx[i, 1] - o["apex_vx"][1]) < 1e-6
    assert agree > 20 and agree < ys.size  # the grid spans survivors and failures
