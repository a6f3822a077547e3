"""Checks of the reference oracle (tests/oracle.py) against analytic truths."""
import os
import sys

import numpy as np
import pytest
from scipy.optimize import brentq

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # tests/
from oracle import FLAT, PAPER, simulate  # noqa: E402

G = PAPER["g"]


def test_ballistic_flight_flat_fixed():
    """Apex 0 -> touchdown and liftoff -> apex follow the closed-form parabola."""
    p = dict(PAPER, theta_td=0.3)
    o = simulate(p, FLAT, 2, controller="fixed")
    th, r0 = 0.3, p["r0"]
    t_td = np.sqrt(2 * (p["y0"] - r0 * np.cos(th)) / G)
    assert o["td_t"][0] == pytest.approx(t_td, abs=1e-11)
    assert o["td_x"][0] == pytest.approx(p["vx0"] * t_td, abs=1e-11)
    assert o["td_vy"][0] == pytest.approx(-G * t_td, abs=1e-11)
    assert o["foot_x"][0] == pytest.approx(p["vx0"] * t_td + r0 * np.sin(th), abs=1e-11)
    assert o["foot_y"][0] == 0.0
    for n in (1, 2):  # liftoff of stride n -> apex n
        vy = o["lo_vy"][n - 1]
        assert o["apex_t"][n] - o["lo_t"][n - 1] == pytest.approx(vy / G, abs=1e-11)
        assert o["apex_y"][n] == pytest.approx(o["lo_y"][n - 1] + vy ** 2 / (2 * G), abs=1e-11)
        assert o["apex_x"][n] == pytest.approx(o["lo_x"][n - 1] + o["lo_vx"][n - 1] * vy / G,
                                               abs=1e-11)
    # second touchdown from apex 1
    t2 = np.sqrt(2 * (o["apex_y"][1] - r0 * np.cos(th)) / G)
    assert o["td_t"][1] - o["apex_t"][1] == pytest.approx(t2, abs=1e-11)


def test_energy_conserved_without_damping():
    """c = 0, fixed angle, no compensation: every apex has the same energy."""
    p = dict(PAPER, c=0.0, theta_td=0.35)
    o = simulate(p, FLAT, 8, controller="fixed")
    E = o["apex_E"][np.isfinite(o["apex_E"])]
    assert E.size >= 4  # this angle is not the neutral one: it may stub later
    assert np.ptp(E) < 1e-9 * E[0]
    closure = (o["E_lo"] - o["E_td"]) - (o["W_comp"] - o["W_damp"])
    assert np.nanmax(np.abs(closure)) < 1e-9
    assert np.nanmax(np.abs(o["W_damp"])) == 0.0


def test_vertical_damped_hop_matches_linear_oscillator():
    """Hopping in place with theta = 0: stance is m u'' + c u' + k u = 0 exactly."""
    p = dict(PAPER, xd_des=0.0, vx0=0.0, theta_td=0.0)
    o = simulate(p, FLAT, 1, controller="fixed")
    m, k, c, r0 = p["m"], p["k"], p["c"], p["r0"]
    v_td = -np.sqrt(2 * G * (p["y0"] - r0))
    w0, zeta = np.sqrt(k / m), c / (2 * np.sqrt(k * m))
    s, wd = zeta * w0, w0 * np.sqrt(1 - zeta ** 2)
    A = m * G / k                      # u = r - (r0 - m g / k), u(0) = m g / k
    B = (v_td + s * A) / wd
    u = lambda t: np.exp(-s * t) * (A * np.cos(wd * t) + B * np.sin(wd * t))
    du = lambda t: np.exp(-s * t) * ((B * wd - s * A) * np.cos(wd * t)
                                     - (A * wd + s * B) * np.sin(wd * t))
    force = lambda t: m * G - k * u(t) - c * du(t)
    t_b = brentq(du, 1e-9, np.pi / wd, xtol=1e-15)
    t_lo = brentq(force, t_b + 1e-6, t_b + 0.5 * np.pi / wd + 0.05, xtol=1e-15)
    t_td = o["td_t"][0]
    assert o["bottom_t"][0] - t_td == pytest.approx(t_b, abs=1e-9)
    assert o["bottom_r"][0] == pytest.approx(r0 - A + u(t_b), abs=1e-9)
    assert o["lo_t"][0] - t_td == pytest.approx(t_lo, abs=1e-9)
    assert o["lo_vy"][0] == pytest.approx(du(t_lo), abs=1e-9)
    assert o["lo_kind"][0] == "force"
    assert o["W_damp"][0] == pytest.approx(o["E_td"][0] - o["E_lo"][0], rel=1e-9)
