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


def _flight_cases(n=96, seed=1):
    """Apex states over fine rough ground: forward, backward, in place, and flights that
    cross several windows of cells."""
    rng = np.random.default_rng(seed)
    vx = rng.choice([-3.0, -0.4, 0.0, 1e-13, 0.5, 2.8, 6.0], n)
    return dict(x=rng.uniform(0.0, 12.5, n), y=rng.uniform(0.6, 1.4, n), vx=vx,  # ground 0.5-12 m
                vy=rng.uniform(-1.0, 2.0, n), theta=rng.uniform(-0.6, 0.6, n),
                duration=rng.uniform(0.0, 0.7, n))


def _searches():
    import jax

    from slipjax.model import flight

    def both(c, t):
        td = flight.touchdown(c["x"], c["y"], c["vx"], c["theta"], 0.74, G, t)
        clear = flight.min_clearance(c["x"], c["y"], c["vx"], c["vy"], c["duration"], G, t)
        return td + (clear,)

    return jax.jit(jax.vmap(both, in_axes=(0, None)))


def test_windowed_flight_searches_equal_a_search_of_every_cell(monkeypatch):
    """Touchdown and clearance searched a window of cells at a time (flight.WINDOW) give the
    bit-for-bit answers of a search of every cell, on 1 cm cells (a flight crosses tens of
    them, several windows), moving either way or in place, risers included."""
    from slipjax.model import flight

    ground = terrain.rough(seed=3, amplitude=0.05, x_max=12.0, start=0.5, cell=0.01)
    assert ground.n_edges > 10 * flight.WINDOW
    cases = _flight_cases()
    windowed = [np.asarray(a) for a in _searches()(cases, ground)]
    monkeypatch.setattr(flight, "WINDOW", 10 * ground.n_edges)  # every cell at once
    whole = [np.asarray(a) for a in _searches()(cases, ground)]
    for a, b in zip(windowed, whole):
        np.testing.assert_array_equal(a, b)
    t_td, stubbed, found = windowed[:3]
    assert found.all() and 0 < stubbed.sum() < len(t_td)  # both kinds of start are covered
    # independent checks: the foot is at or below the ground at touchdown and above it at
    # every earlier sampled time; the clearance is the least COM height over the flight
    # (sampled, and at the cell edges from either side)
    x, y, vx, th = (cases[k] for k in ("x", "y", "vx", "theta"))
    for j in np.flatnonzero(~stubbed):
        ts = np.linspace(0.0, t_td[j], 400)[:-1]
        foot = x[j] + 0.74 * np.sin(th[j]) + vx[j] * ts
        above = y[j] - 0.5 * G * ts**2 - 0.74 * np.cos(th[j]) - terrain.height_np(ground, foot)
        assert (above > -1e-12).all()
        t = t_td[j]
        px = x[j] + 0.74 * np.sin(th[j]) + vx[j] * t
        ground_at = max(terrain.height_np(ground, px), terrain.height_np(ground, px - 1e-9))  # a riser's top
        assert y[j] - 0.5 * G * t**2 - 0.74 * np.cos(th[j]) - ground_at < 1e-9
    clear = windowed[3]
    e = np.asarray(ground.edges)
    for j in range(len(x)):
        d, v, vy = cases["duration"][j], vx[j], cases["vy"][j]
        ts = np.linspace(0.0, d, 200)
        if abs(v) > 1e-12:  # the times the COM crosses an edge, where the minimum may lie
            te = (e - x[j]) / v
            ts = np.concatenate([ts, te[(te >= 0) & (te <= d)]])
        px = x[j] + v * ts
        y_t = y[j] + vy * ts - 0.5 * G * ts**2
        sides = [terrain.height_np(ground, px + dx) for dx in (-1e-9, 0.0, 1e-9)]
        low = min(float(np.min(y_t - s)) for s in sides)
        assert abs(clear[j] - low) < 1e-8  # the samples hold the cells' ends
