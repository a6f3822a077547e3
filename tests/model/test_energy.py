"""Energy: conservation of the passive SLIP, fourth-order convergence, bookkeeping closure."""

import numpy as np
import pytest

from conftest import N30, oracle_run
from slipjax import Params, SimConfig, run, terrain

# A human-scale passive runner that survives 10 strides near its neutral angle.
HUMAN = dict(m=80.0, k=20000.0, r0=1.0, c=0.0, y0=1.0, vx0=5.0, xd_des=5.0, y_des=1.0,
             controller="fixed", theta_td=0.40)
N10 = 10


def passive(dt):
    return run(Params.paper(**HUMAN), terrain.flat(), SimConfig(n_strides=N10, dt=dt))


@pytest.fixture(scope="module")
def passive_runs():
    return {dt: passive(dt) for dt in (4e-3, 2e-3, 1e-3)}


def test_undamped_passive_slip_conserves_energy(passive_runs):
    r = passive_runs[1e-3]
    assert r.status == 0
    e = r.apex_E
    drift = np.abs(np.diff(e)) / e[0]
    assert drift.max() <= 1e-9, drift.max()
    # the Eq. 10 energies at touchdown and liftoff equal the apex energy too
    assert np.allclose(r.E_td, e[0], rtol=1e-9) and np.allclose(r.E_lo, e[0], rtol=1e-9)


def test_fourth_order_convergence_including_event_times(passive_runs):
    """Halving dt shrinks the errors about 16-fold: the events are located in the step."""
    ref = oracle_run(Params.paper(**HUMAN), terrain.flat(), N10)
    a, b = passive_runs[4e-3], passive_runs[2e-3]
    for key in ("apex_y", "apex_vx", "lo_t", "bottom_t", "td_t"):
        ea = np.max(np.abs(getattr(a, key) - ref[key]))
        eb = np.max(np.abs(getattr(b, key) - ref[key]))
        ratio = ea / eb
        assert 10.0 < ratio < 24.0, (key, ea, eb, ratio)
    # RK4's energy error on a near-harmonic oscillator is one order higher (ratio ~32)
    ea = np.max(np.abs(a.apex_E - ref["apex_E"]))
    eb = np.max(np.abs(b.apex_E - ref["apex_E"]))
    assert ea / eb > 10.0


FINE = SimConfig(n_strides=N10, dt=1e-3)  # shares its compile with passive(1e-3)


def test_energy_bookkeeping_closes_for_every_strategy():
    """E_LO - E_TD = W_comp - W_damp over each stance (both integrated alongside).

    At dt = 1e-3; at the default 5e-3 the closure is about 5e-8 of E_TD, RK4's own energy
    error (it shrinks as dt^4)."""
    for strategy in ("vsc", "cfc", "ric", "none"):
        p = Params.paper(strategy=strategy)
        r = run(p, terrain.flat(), FINE)
        assert r.status == 0
        closure = (r.E_lo - r.E_td) - (r.W_comp - r.W_damp)
        assert np.max(np.abs(closure) / r.E_td) < 1e-8, strategy
        assert np.all(r.W_damp > 0)


def test_vsc_work_formula_and_undamped_delivery():
    p = Params.paper(c=0.0)
    r = run(p, terrain.flat(), FINE)
    assert r.status == 0
    depth_b = 0.74 - r.bottom_r
    dk = 2 * r.dE_plus / depth_b**2
    formula = 0.5 * dk * (depth_b**2 - (0.74 - r.lo_r) ** 2)
    assert np.allclose(r.W_comp, formula, rtol=1e-8, atol=1e-9)
    # with c = 0 liftoff is at r0 exactly (F = (k + dk)(r0 - r) reaches 0 there)
    assert np.allclose(r.lo_r, 0.74, atol=1e-10)
    assert np.allclose(r.W_comp, r.dE_plus, rtol=1e-8, atol=1e-9)


def test_delivery_shortfall_with_damping_is_measured():
    """How much of dE_plus each strategy delivers with damping (paper preset, strides 21-30).

    Measured: VSC lifts off at zero force a few mm before r0 and delivers 0.06 % less
    than dE_plus (the extra stiffness keeps dk (r0 - r_LO)^2 / 2); CFC keeps the force
    positive up to r0 and delivers dE_plus exactly; RIC delivers about 5.6 % MORE, because
    during the 1 ms impulse the spring (about 1 kN at bottom) speeds the extension up too,
    so the work of the 18 kN impulse force exceeds (impulse)^2 / 2m: this is why RIC's
    apex settles about 5 % high (README, paper claims)."""
    short = {}
    for strategy in ("vsc", "cfc", "ric"):
        r = run(Params.paper(strategy=strategy), terrain.flat(), N30)
        assert r.status == 0
        sel = slice(20, 30)
        short[strategy] = (r.dE_plus[sel] - r.W_comp[sel]) / r.dE_plus[sel]
        if strategy == "cfc":
            assert np.all(r.lo_kind[sel] == 2) and np.allclose(r.lo_r[sel], 0.74, atol=1e-10)
        else:
            assert np.all(r.lo_kind[sel] == 1) and np.all(r.lo_r[sel] < 0.74 - 1e-3)
    assert np.all((short["vsc"] > 1e-4) & (short["vsc"] < 5e-3)), short["vsc"]
    assert np.all(np.abs(short["cfc"]) < 1e-6), short["cfc"]
    assert np.all((short["ric"] < -0.02) & (short["ric"] > -0.10)), short["ric"]


def test_the_stance_field_reads_only_position_and_velocity():
    """Reverse mode records only the first FIELD_COMPONENTS components of each step's
    state (slipjax.model.stance._recorded_while): the field must not read the work
    integrals. Its Jacobian's columns for them are zero for every compensation form, and
    one RK4 step passes their cotangent through unchanged."""
    import jax
    import jax.numpy as jnp

    from slipjax.model.dynamics import FIELD_COMPONENTS, Comp, Leg, rk4_step, stance_rates

    leg = Leg(m=jnp.float64(23.6), k=jnp.float64(6000.0), c=jnp.float64(10.0), r0=jnp.float64(1.0),
              g=jnp.float64(9.81), px=jnp.float64(0.1), py=jnp.float64(0.0))
    s = jnp.array([0.0, 0.95, 1.2, -0.4, 3.0, 1.5])
    for comp in (Comp(jnp.float64(0.0), jnp.float64(800.0)), Comp(jnp.float64(50.0), jnp.float64(0.0))):
        jac = np.asarray(jax.jacfwd(stance_rates)(s, leg, comp))
        assert np.all(jac[:, FIELD_COMPONENTS:] == 0.0)
        assert np.any(jac[:, :FIELD_COMPONENTS] != 0.0)
        step = jax.jacfwd(lambda x: rk4_step(x, stance_rates(x, leg, comp), 4e-3, leg, comp)[0])(s)
        np.testing.assert_array_equal(np.asarray(step)[:, FIELD_COMPONENTS:],
                                      np.eye(6)[:, FIELD_COMPONENTS:])


def test_mass_scaling_leaves_the_motion_as_it_is():
    """Scaling m, k and c by one factor leaves the equations of motion (divided by m) and
    the controller's targets as they are: HFC with every compensation strategy runs the
    same strides for a 2 kg and an 80 kg robot as for the paper's 23.6 kg (the work
    scales with m). Batched: one robot per strategy and mass."""
    base = Params.paper()
    m0 = float(base.m)
    rows = [(s, f) for s in ("vsc", "cfc", "ric", "none") for f in (1.0, 2.0 / m0, 80.0 / m0)]
    scale = np.array([f for _, f in rows])
    p = base._replace(m=m0 * scale, k=float(base.k) * scale, c=float(base.c) * scale,
                      strategy=np.array([Params.paper(strategy=s).strategy for s, _ in rows]))
    r = run(p, terrain.flat(), FINE)
    assert np.all(r.status == 0)
    for i, (s, f) in enumerate(rows):
        j = rows.index((s, 1.0))
        for name in ("apex_y", "apex_vx", "td_t", "lo_t"):
            np.testing.assert_allclose(getattr(r, name)[i], getattr(r, name)[j], rtol=1e-10, atol=1e-12,
                                       err_msg=f"{name}, {s}, m x {f:.3g}")
        np.testing.assert_allclose(r.W_comp[i], f * r.W_comp[j], rtol=1e-9, atol=1e-12)
