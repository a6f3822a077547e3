"""Flight is ballistic: apex and touchdown times against closed-form values."""

import numpy as np
import pytest

from conftest import N30
from slipjax import Params, run, terrain

G = 9.81


def test_first_touchdown_and_apex_times_closed_form():
    p = Params.paper(controller="fixed", theta_td=0.3)
    r = run(p, terrain.flat(), N30)
    th, r0 = 0.3, 0.74
    t_td = np.sqrt(2 * (0.84 - r0 * np.cos(th)) / G)  # fall from 0.84 m to r0 cos(theta)
    assert r.td_t[0] == pytest.approx(t_td, abs=1e-14)
    assert r.td_x[0] == pytest.approx(2.8 * t_td, abs=1e-13)
    assert r.td_vy[0] == pytest.approx(-G * t_td, abs=1e-13)
    assert r.foot_x[0] == pytest.approx(2.8 * t_td + r0 * np.sin(th), abs=1e-13)
    assert r.td_r[0] == pytest.approx(r0, abs=1e-14)
    n = int(np.sum(r.reached == 4))
    assert n >= 2
    for i in range(n):  # liftoff of stride i+1 -> apex i+1
        vy = r.lo_vy[i]
        assert r.apex_t[i + 1] - r.lo_t[i] == pytest.approx(vy / G, abs=1e-13)
        assert r.apex_y[i + 1] == pytest.approx(r.lo_y[i] + vy**2 / (2 * G), abs=1e-13)
        assert r.apex_x[i + 1] == pytest.approx(r.lo_x[i] + r.lo_vx[i] * vy / G, abs=1e-13)
        assert r.apex_vx[i + 1] == r.lo_vx[i]


def test_touchdown_on_a_riser_and_on_a_slope():
    """A step up met below its top is a touchdown at the edge; on a slope the closed-form
    root satisfies the guard."""
    p = Params.paper(controller="fixed", theta_td=0.3, x0=0.0)
    t_fall_flat = np.sqrt(2 * (0.84 - 0.74 * np.cos(0.3)) / G)
    px_flat = 2.8 * t_fall_flat + 0.74 * np.sin(0.3)
    edge = px_flat - 0.05  # the foot passes this edge 5 cm before it would land
    up = terrain.profile([edge], [0.0, 0.05])  # 5 cm riser
    r = run(p, up, N30)
    t_edge = (edge - 0.74 * np.sin(0.3)) / 2.8
    y_edge = 0.84 - 0.5 * G * t_edge**2
    assert y_edge - 0.74 * np.cos(0.3) < 0.05  # the foot is below the step top at the edge
    assert r.td_t[0] == pytest.approx(t_edge, abs=1e-13)
    assert r.foot_x[0] == pytest.approx(edge, abs=1e-12)
    assert r.foot_y[0] == 0.05
    assert r.td_r[0] < 0.74  # the leg is already compressed
    slope = terrain.profile([0.0, 10.0], [0.0, 0.5], linear=True)  # 5 % uphill
    r = run(p, slope, N30)
    t = r.td_t[0]
    foot = 2.8 * t + 0.74 * np.sin(0.3)
    guard = 0.84 - 0.5 * G * t**2 - 0.74 * np.cos(0.3) - 0.05 * foot
    assert abs(guard) < 1e-13
    assert r.foot_y[0] == pytest.approx(0.05 * foot, abs=1e-13)
