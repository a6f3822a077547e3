"""The passive SLIP's own stability (Seyfarth et al. 2002; Geyer et al. 2006) in
slipjax.analyses.stability: conservative samples (c = 0, no compensation) solved on the energy level
of their initial apex.

Seyfarth's runner: m = 80 kg, k = 20 kN/m, r0 = 1 m, c = 0, fixed touchdown angle, the
energy of an apex at 1 m and 5 m/s. Its fixed points form a family (one per energy), one
multiplier is exactly 1 (energy), the others (transverse) decide stability within the
level. The reduced map is checked against finite differences of the scipy oracle's
one-stride apex-height map (tests/oracle.py, DOP853, rtol = atol = 1e-12).

float64 (conftest). One floquet_batch call of 13 samples serves all tests (module
fixture); the HFC sample "alone" is a batch of the same size (one compile).
"""

import numpy as np
import pytest

import oracle
from conftest import oracle_params
from slipjax import Params, SimConfig, run, terrain
from slipjax.analyses import stability as S

M, K, R0, G = 80.0, 20000.0, 1.0, 9.81
E = M * G * 1.0 + 0.5 * M * 5.0**2  # the level of an apex at 1 m, 5 m/s [J]


def level_speed(h):
    return np.sqrt(2.0 * (E - M * G * h) / M)


def passive(theta_deg, y0=1.0):
    """Seyfarth's runner at a touchdown angle [deg from the vertical], started at the apex
    ``y0`` of the energy level ``E``."""
    return Params.paper(m=M, k=K, r0=R0, c=0.0, controller="fixed", theta_td=np.deg2rad(theta_deg),
                        y0=y0, vx0=float(level_speed(y0)))


# (name, params, expected): "stable" / "unstable" fixed point, or None (none exists)
CASES = [
    ("seyfarth", passive(22.0), "stable"),
    ("20", passive(20.0), "unstable"),  # flip: multiplier about -4.5
    ("21", passive(21.0), "unstable"),  # flip: about -1.2
    ("21.5", passive(21.5), "stable"),
    ("23", passive(23.0), "stable"),
    ("23.5", passive(23.5), "stable"),
    ("22.5-high", passive(22.5, 1.4), "unstable"),  # the level's upper branch: saddle, about +1.6
    ("23-high", passive(23.0, 1.4), "unstable"),
    ("18", passive(18.0), None),  # every apex drops until the foot stubs
    ("26", passive(26.0), None),  # every apex rises
    ("stubbed-start", passive(22.0, 0.92), "stable"),  # the initial apex stubs (r0 cos 22 = 0.927)
    ("hfc-none-c0", Params.paper(c=0.0, strategy="none"), "stable"),  # conservative HFC
    ("paper", Params.paper(), "stable"),  # HFC + VSC: not conservative
]
NAMES = [c[0] for c in CASES]
FIXED = [n for n, _, _ in CASES if n not in ("hfc-none-c0", "paper")]


def _batch(params_list):
    return Params(*(np.array([getattr(p, f) for p in params_list]) for f in Params._fields))


@pytest.fixture(scope="module")
def fl():
    f = S.floquet_batch(_batch([c[1] for c in CASES]))
    return {n: type(f)(*(v[i] for v in f)) for i, n in enumerate(NAMES)}


def transverse(f):
    """The full map's multipliers other than the energy one (by decreasing modulus)."""
    return np.delete(f.multipliers, int(f.energy_index))


def oracle_height_map(p, h):
    """One stride of the oracle from the apex at height ``h`` on the level ``E``: ``h'``."""
    d = oracle_params(p)
    d.update(y0=float(h), vx0=float(level_speed(h)))
    o = oracle.simulate(d, oracle.FLAT, 1, controller="fixed", strategy="none")
    assert o["status"] == "ok", o["status"]
    return o["apex_y"][1]


def test_existence_flags_and_finite_outputs(fl):
    for name, p, kind in CASES:
        f = fl[name]
        assert bool(f.conservative) == (name != "paper"), name
        assert bool(f.exists) == (kind is not None), name
        for field in ("z", "jacobian", "multipliers", "rho", "residual", "energy_multiplier"):
            assert np.all(np.isfinite(getattr(f, field))), (name, field)
        if kind is None:
            assert np.all(f.z == 0) and f.rho == 0 and f.energy_index == -1 and f.energy_multiplier == 0
        else:
            assert float(f.residual) < 1e-12, name
            assert (float(f.rho) < 1.0) == (kind == "stable"), (name, float(f.rho))


def test_seyfarth_point_matches_a_long_run(fl):
    """The stable passive gait at 22 degrees: the fixed point is where `slipjax.run` settles
    (about 0.94027 m), the energy multiplier is 1, the transverse one about -0.16."""
    f = fl["seyfarth"]
    p = passive(22.0)
    rec = run(p, terrain.flat(), SimConfig(n_strides=40))
    assert rec.status == 0
    # settled (|lambda| ~ 0.16); what is left is the integrator's energy drift, which moves the
    # run along the family by ~1e-11 m per stride
    assert abs(rec.apex_y[-1] - rec.apex_y[-2]) < 1e-9
    assert rec.apex_y[-1] == pytest.approx(0.94027, abs=1e-5)
    assert float(f.z[0]) == pytest.approx(rec.apex_y[-1], abs=1e-6)
    assert float(f.z[1]) == pytest.approx(rec.apex_vx[-1], abs=1e-6)
    assert float(f.z[1]) == pytest.approx(level_speed(float(f.z[0])), abs=1e-12)  # on the level
    assert abs(float(f.energy_multiplier) - 1.0) < 1e-6
    assert abs(f.multipliers[int(f.energy_index)] - 1.0) < 1e-6
    lam = transverse(f)
    assert abs(lam[0].imag) < 1e-12 and -0.2 < lam[0].real < -0.12
    assert float(f.rho) == pytest.approx(abs(lam[0]), rel=1e-6)
    assert np.all(np.abs(lam[1:]) < 1e-9)  # xbar, dE_plus do not act on the fixed controller
    # the stubbed start reaches the same fixed point (the warm-up restarts higher on the level)
    np.testing.assert_allclose(fl["stubbed-start"].z, f.z, rtol=1e-9, atol=1e-12)


def test_energy_direction_of_every_conservative_fixed_point(fl):
    """dH/dz is a left eigenvector of DP with eigenvalue 1 (the linearised map conserves
    energy), energy_index points at that multiplier, and rho is the largest of the others."""
    for name, p, kind in CASES:
        f = fl[name]
        if kind is None or not f.conservative:
            continue
        z, jac = f.z, f.jacobian
        grad = np.zeros_like(z)
        grad[0], grad[1] = p.m * p.g, p.m * z[1]
        np.testing.assert_allclose(grad @ jac, grad, rtol=0, atol=1e-6 * np.abs(grad).max())
        assert abs(float(f.energy_multiplier) - 1.0) < 1e-6, name
        assert abs(f.multipliers[int(f.energy_index)] - 1.0) < 1e-6, name
        assert float(f.rho) == pytest.approx(np.abs(transverse(f)).max(), rel=1e-6), name


@pytest.mark.parametrize("name", [n for n in FIXED if dict((c[0], c[2]) for c in CASES)[n]])
def test_reduced_multiplier_matches_oracle_finite_differences(fl, name):
    """On the level, the oracle's map h -> h' has slipjax's fixed point (to 1e-6 m) and its
    slope there is slipjax's transverse multiplier, sign included, to 1e-4 relative.

    The slope: central differences at steps 1e-5 and 5e-6 m, Richardson-extrapolated (at
    20 degrees the fixed point is 0.6 mm above the stub limit and the map bends: the plain
    1e-5 difference is off by 4e-5 relative there); round-off ~1e-12 / 1e-5 = 1e-7."""
    f = fl[name]
    p = dict((c[0], c[1]) for c in CASES)[name]
    h = float(f.z[0])
    assert abs(oracle_height_map(p, h) - h) < 1e-6

    def central(d):
        return (oracle_height_map(p, h + d) - oracle_height_map(p, h - d)) / (2 * d)

    slope = (4 * central(5e-6) - central(1e-5)) / 3
    lam = transverse(f)[0]
    assert abs(lam.imag) < 1e-12
    assert lam.real == pytest.approx(slope, rel=1e-4)
    assert float(f.rho) == pytest.approx(abs(slope), rel=1e-4)


def test_angles_with_stable_and_unstable_fixed_points(fl):
    """Seyfarth's band at this energy and stiffness: stable fixed points from about 21.15
    (a flip: the multiplier passes -1) to 23.7 degrees from the vertical (measured; there
    the stable branch meets the upper branch's saddles and above it no fixed point is
    left), unstable saddles on the upper branch of the same level."""
    stable = sorted(float(np.rad2deg(p.theta_td)) for n, p, k in CASES if n in FIXED and k == "stable"
                    and p.y0 == 1.0)
    assert stable == [21.5, 22.0, 23.0, 23.5]
    assert [float(fl[n].rho) < 1 for n in ("20", "21", "21.5")] == [False, False, True]
    for n in ("20", "21"):  # flip: the transverse multiplier is below -1
        assert transverse(fl[n])[0].real < -1.0
    for n in ("22.5-high", "23-high"):  # saddle: above +1, the apex well above the lower branch
        assert transverse(fl[n])[0].real > 1.0 and fl[n].z[0] > 1.1


def test_mixed_batch_gives_the_hfc_sample_its_own_answer(fl):
    """The paper HFC sample in the mixed batch == the same in a batch of only itself
    (same size, so the same compiled function), and its known operating point."""
    alone = S.floquet_batch(_batch([Params.paper()] * len(CASES)))
    f = fl["paper"]
    for field in f._fields:  # to rounding: the lanes of a vmapped call may round differently
        a, b = np.asarray(getattr(f, field)), np.asarray(getattr(alone, field)[0])
        if a.dtype.kind in "biu":
            np.testing.assert_array_equal(a, b, err_msg=field)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12, err_msg=field)
    assert not f.conservative and f.energy_index == -1 and f.energy_multiplier == 0
    assert float(f.rho) == pytest.approx(0.72308, abs=1e-5)  # README's paper point


def test_conservative_hfc_has_a_transverse_spectrum(fl):
    """HFC with strategy none and c = 0 conserves energy: its fixed point on the level of the
    paper's initial apex (0.84 m, 2.8 m/s) is stable within it (a complex pair), dE_plus 0."""
    f = fl["hfc-none-c0"]
    lam = transverse(f)
    assert abs(lam[0].imag) > 0.1 and float(f.rho) == pytest.approx(abs(lam[0]), rel=1e-6)
    assert f.z[3] == 0.0
    m = Params.paper().m
    assert m * G * f.z[0] + 0.5 * m * f.z[1] ** 2 == pytest.approx(m * G * 0.84 + 0.5 * m * 2.8**2,
                                                                    rel=1e-12)


def test_single_robot_entry_points_validate_plain_values():
    """Plain Python values are validated before anything is traced: a bad one is named."""
    bad = passive(22.0)._replace(k=-1.0)
    for fn in (S.floquet, S.fixed_point, S.gait_sensitivity):
        with pytest.raises(ValueError, match="k=-1"):
            fn(bad)
