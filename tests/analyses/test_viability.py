"""Viability (slipjax.analyses.viability, docs/model.md#viability): the transition map against the scipy oracle cell
by cell, the vectorised kernel iteration against a literal implementation on hand-made
maps, kernel properties, the input checks and the ``slipjax viability`` command.

One compiled shape (36 pairs, one stride, the default accuracy) serves the whole file: the
module's map, the CLI run and the resume test all use the same grid size."""

import itertools

import numpy as np
import pytest

from conftest import oracle_run
from slipjax import Params, terrain
from slipjax.analyses import viability as V

# vibly's SLIP demo parameters (m 80 kg, k 8200 N/m, r0 1 m, apex 0.85 m at 5.5 m/s)
PASSIVE = Params.paper(m=80.0, k=8200.0, r0=1.0, c=0.0, y0=0.85, vx0=5.5, controller="fixed",
                       strategy="none")
S_GRID = np.linspace(0.2, 0.95, 6)
A_GRID = np.deg2rad([-5.0, 10.0, 22.0, 35.0, 50.0, 65.0])


@pytest.fixture(scope="module")
def tmap():
    return V.transition_map({"s": S_GRID}, {"theta_td": A_GRID}, PASSIVE)


@pytest.fixture(scope="module")
def oracle_cells():
    """One oracle stride from every pair (status, next apex height above the foothold, speed)."""
    out = {}
    for (i, s), (j, a) in itertools.product(enumerate(S_GRID), enumerate(A_GRID)):
        y, vx = V.apex_of_s(PASSIVE, s)
        o = oracle_run(PASSIVE._replace(y0=float(y), vx0=float(vx), theta_td=float(a)),
                       terrain.flat(), 1)
        out[i, j] = (o["status"], o["apex_y"][1] - o["apex_href"][1], o["apex_vx"][1])
    return out


# ------------------------------------------------------------------ the energy level


def test_s_round_trip_and_energy():
    s = np.linspace(0.05, 1.0, 20)
    y, vx = V.apex_of_s(PASSIVE, s)
    e = PASSIVE.m * PASSIVE.g * y + 0.5 * PASSIVE.m * vx**2
    np.testing.assert_allclose(e, V.total_energy(PASSIVE), rtol=1e-13)
    np.testing.assert_allclose(V.s_of_apex(PASSIVE, y, vx), s, rtol=1e-13)
    # the parameters' own apex sits on its level at its own s
    s0 = V.s_of_apex(PASSIVE, 0.85, 5.5)
    np.testing.assert_allclose(V.apex_of_s(PASSIVE, s0), (0.85, 5.5), rtol=1e-13)


# ------------------------------------------------------------------ the map against the oracle


def test_transition_map_matches_the_oracle_cell_by_cell(tmap, oracle_cells):
    assert tmap.Q_F.dims == ("s", "theta_td") and tmap.Q_F.shape == (6, 6)
    reasons = tmap.fail_reason.values
    n_fail = n_ok = 0
    for (i, j), (status, y, vx) in oracle_cells.items():
        assert reasons[i, j] == status, (S_GRID[i], A_GRID[j])
        if status == "ok":
            n_ok += 1
            assert abs(tmap.y_next.values[i, j] - y) < 1e-6
            assert abs(tmap.vx_next.values[i, j] - vx) < 1e-6
            assert not tmap.Q_F.values[i, j]
        else:
            n_fail += 1
            assert tmap.Q_F.values[i, j] and tmap.Q_map.values[i, j] == -1
            assert np.isnan(tmap.s_next.values[i, j])
    assert n_ok >= 5 and n_fail >= 5  # the grid has both, several failure reasons among them
    assert len(set(reasons[tmap.Q_F.values])) >= 2
    assert float(tmap.err_est.max()) <= 1e-6


def test_passive_strides_conserve_energy_and_bins_are_digitize(tmap):
    ok = ~tmap.Q_F.values
    y, vx = tmap.y_next.values[ok], tmap.vx_next.values[ok]
    e = PASSIVE.m * PASSIVE.g * y + 0.5 * PASSIVE.m * vx**2
    np.testing.assert_allclose(e, V.total_energy(PASSIVE), rtol=1e-7)
    np.testing.assert_array_equal(tmap.Q_map.values[ok], np.digitize(tmap.s_next.values[ok], S_GRID))


def test_foot_below_ground_at_the_touchdown_angle_fails(tmap):
    y, _ = V.apex_of_s(PASSIVE, S_GRID)
    below = y[:, None] < PASSIVE.r0 * np.cos(A_GRID)[None, :]
    assert below.any() and (~below).any()
    assert np.all(tmap.fail_reason.values[below] == "stubbed")
    assert not np.any(tmap.fail_reason.values[~below] == "stubbed")


# ------------------------------------------------------------------ the kernel, literally


def _points(b, state_shape):
    """docs/model.md#viability in words: bin b lies between grid points b-1 and b; off an end, one point."""
    idx = np.unravel_index(b, tuple(n + 1 for n in state_shape))
    per = [[0] if bi == 0 else [n - 1] if bi == n else [bi - 1, bi] for bi, n in zip(idx, state_shape)]
    return list(itertools.product(*per))


def direct_kernel(q_map, q_f, n_state):
    """vibly's loops, one pair at a time (the reference for the vectorised iteration)."""
    state_shape = q_map.shape[:n_state]
    acts = tuple(range(n_state, q_map.ndim))
    proj = (lambda q, f: f(q, axis=acts)) if acts else (lambda q, f: q.astype(float) if f is np.mean else q.copy())
    q_v = ~q_f.copy()
    s_v = proj(q_v, np.any)
    while True:
        for pair in np.ndindex(q_v.shape):
            if q_v[pair] and any(not s_v[pt] for pt in _points(q_map[pair], state_shape)):
                q_v[pair] = False
        s_new = proj(q_v, np.any)
        if np.array_equal(s_new, s_v):
            break
        s_v = s_new
    s_m = proj(q_v, np.mean)
    q_m = np.zeros(q_v.shape)
    for pair in np.ndindex(q_v.shape):
        if q_v[pair]:
            q_m[pair] = np.mean([s_m[pt] for pt in _points(q_map[pair], state_shape)])
    return q_v, s_v, s_m, q_m


def _check_against_direct(q_map, q_f, n_state):
    q_v, s_v, _ = V.viable_pairs(q_map, q_f, n_state)
    s_m, q_m = V.measure(q_v, q_map, n_state)
    r_v, r_s, r_m, r_q = direct_kernel(q_map, q_f, n_state)
    np.testing.assert_array_equal(q_v, r_v)
    np.testing.assert_array_equal(s_v, r_s)
    np.testing.assert_allclose(s_m, r_m, rtol=0, atol=1e-15)
    np.testing.assert_allclose(q_m, r_q, rtol=0, atol=1e-15)
    return q_v, s_v


def test_kernel_cascade_by_hand():
    # grid points 0, 1, 2; one action. State 0 fails; 1 lands between points 1 and 2 (bin 2)
    f = np.array([[True], [False], [False]])
    q_v, s_v = _check_against_direct(np.array([[-1], [2], [3]]), f, 1)
    assert s_v.tolist() == [False, True, True]  # bin 3 is off the top: point 2 alone
    # now state 2 lands between points 0 and 1: it drops (0 is not viable), then state 1,
    # whose bin needs point 2, drops in the next iteration
    q_v, s_v, its = V.viable_pairs(np.array([[-1], [2], [1]]), f, 1)
    assert not s_v.any() and its >= 2
    _check_against_direct(np.array([[-1], [2], [1]]), f, 1)
    # bin 0 (below the grid) has point 0 alone
    q_v, s_v, _ = V.viable_pairs(np.array([[0], [0], [2]]), np.zeros((3, 1), bool), 1)
    assert s_v.all()


@pytest.mark.parametrize("state_shape,action_shape,seed", [
    ((7,), (3, 4), 0), ((4, 5), (3,), 1), ((10,), (), 2), ((3, 3, 2), (2,), 3), ((12,), (5,), 4)])
def test_kernel_matches_the_literal_iteration(state_shape, action_shape, seed):
    rng = np.random.default_rng(seed)
    shape = state_shape + action_shape
    n_bins = int(np.prod([n + 1 for n in state_shape]))
    q_map = rng.integers(0, n_bins, size=shape)
    q_f = rng.random(shape) < 0.25
    q_map = np.where(q_f, -1, q_map)
    q_v, s_v = _check_against_direct(q_map, q_f, len(state_shape))
    assert not np.any(q_v & q_f)


def test_kernel_properties_on_the_passive_map(tmap):
    k = V.kernel(tmap)
    q_v, s_v = k.Q_V.values, k.S_V.values
    assert not np.any(q_v & k.Q_F.values)  # viable pairs do not fail
    np.testing.assert_array_equal(s_v, q_v.any(axis=1))
    # a fixed point: one more iteration from the result drops nothing
    enc = V.enclosing(k.Q_map.values, s_v.shape)
    np.testing.assert_array_equal(q_v & s_v.ravel()[enc].all(axis=-1), q_v)
    np.testing.assert_allclose(k.S_M.values, q_v.mean(axis=1))
    assert np.all((k.Q_M.values == 0) | q_v) and 0 < s_v.sum() < s_v.size
    lo, hi = V.kernel_bounds(k)["s"]
    assert S_GRID[s_v].min() == lo and S_GRID[s_v].max() == hi


# ------------------------------------------------------------------ bad input, before compiling


@pytest.mark.parametrize("states,actions,needle", [
    ({"q": [0.1]}, None, "unknown state coordinate 'q'"),
    ({"s": [0.1, 1.2]}, None, "0 < s <= 1"),
    ({"s": [0.5, 0.2]}, None, "strictly increasing"),
    ({"s": [0.5], "y0": [1.0]}, None, "give s alone"),
    ({"s": [0.5]}, {"strategy": [0, 1]}, "unknown action 'strategy'"),
    ({"s": [0.5]}, {"k": [-1.0]}, "action k"),
    ({"y0": [0.0, 1.0]}, None, "state y0"),
    ({}, None, "states"),
])
def test_bad_input_is_refused_with_its_name(states, actions, needle):
    with pytest.raises(V.ViabilityError, match=needle.replace("(", r"\(")):
        V.transition_map(states, actions, PASSIVE)


def test_a_batched_base_configuration_is_refused():
    """The grid sets the batch: a base parameter with several values (once a NumPy
    broadcast error from inside the sweep) is refused by name."""
    with pytest.raises(V.ViabilityError, match=r"params\.k must be one value"):
        V.transition_map({"s": [0.5, 0.6]}, {"theta_td": [0.3, 0.4]},
                         PASSIVE._replace(k=np.array([8e3, 9e3])))


# ------------------------------------------------------------------ the command


def test_viability_command_writes_the_kernel_and_figure(tmp_path, tmap):
    import xarray as xr

    from slipjax.cli import main

    out = tmp_path / "v"
    argv = ["viability", "--state", "s=0.2:0.95:6", "--action",
            "theta_td=" + ",".join(repr(float(a)) for a in A_GRID), "--controller", "fixed",
            "--set", "m=80", "--set", "k=8200", "--set", "r0=1", "--set", "c=0",
            "--set", "y0=0.85", "--set", "vx0=5.5", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    with xr.open_dataset(out / "viability.nc", engine="h5netcdf") as ds:
        for name in ("s_next", "Q_map", "Q_F", "status", "y_next", "vx_next", "Q_V", "S_V", "S_M", "Q_M"):
            assert name in ds
        np.testing.assert_array_equal(ds.Q_map.values, tmap.Q_map.values)
        np.testing.assert_array_equal(ds.S_V.values, V.kernel(tmap).S_V.values)
    assert (out / "viability.png").stat().st_size > 10_000
    assert not (out / "viability.nc.partial").exists()
    # a rerun of the finished map reads it back; a different one is refused
    assert main(argv) == 0
    assert main(argv[:2] + ["s=0.2:0.95:7"] + argv[3:]) == 2


def test_viability_command_refuses_bad_lines_before_compiling(capsys):
    from slipjax.cli import main

    assert main(["viability", "--state", "s=0:0.9:5"]) == 2
    assert "0 < s <= 1" in capsys.readouterr().err
    assert main(["viability", "--action", "theta_td=0:1:3", "--controller", "fixed",
                 "--strategy", "vsc"]) == 2
    assert main(["viability", "--state", "s=0.2:0.9:4", "--set", "y0=-1"]) == 2
    assert "y0" in capsys.readouterr().err
