"""The accuracy contract (docs/model.md#accuracy) against the scipy oracle, away from the paper's point.

The spread (tests/spread.py): k 2000-1e6 N/m, c 0-300 N s/m, a 2 kg and an 80 kg robot,
stairs up and down, CFC, RIC, none, hopping, the passive SLIP; 20 strides each.
"""

import numpy as np
import pytest

from conftest import oracle_run
from slipjax import STATUSES, Params, SimConfig, accuracy, run, terrain
from spread import spread

N = 20
SPREAD = spread()


def true_error(r, o):
    """Largest apex error [m, m/s] of a slipjax run against the oracle, over the apexes both have."""
    n = min(int(np.sum(r.reached == 4)), int(np.sum(~np.isnan(o["apex_y"]))) - 1) + 1
    dh = np.abs((r.apex_y - r.apex_href)[:n] - (o["apex_y"] - o["apex_href"])[:n])
    dv = np.abs(r.apex_vx[:n] - o["apex_vx"][:n])
    return float(max(dh.max(), dv.max()))


@pytest.fixture(scope="module")
def oracle_spread():
    return [oracle_run(p, t, N) for _, p, t in SPREAD]


@pytest.mark.parametrize("tol", [1e-6, 1e-8])
def test_every_apex_meets_the_tolerance_and_the_estimate_bounds_the_error(oracle_spread, tol):
    ran = 0
    for (name, p, t), o in zip(SPREAD, oracle_spread):
        r = run(p, t, SimConfig(n_strides=N, tol=tol))
        assert STATUSES[int(r.status)] == o["status"], name
        assert int(r.fail_stride) == o["fail_stride"], name
        err = true_error(r, o)
        assert err <= tol, (name, err)
        # an upper bound of the true error, and not wildly pessimistic
        assert r.err_est >= err, (name, r.err_est, err)
        assert r.err_est <= 100 * err + 1e-3 * tol, (name, r.err_est, err)
        assert 0 < r.dt <= accuracy.H_MAX
        ran += int(np.sum(r.reached == 4))
    assert ran > 300  # most of the spread runs its 20 strides


def test_batch_of_the_spread_equals_the_spread_alone():
    """Per-sample steps in a batch: each sample gets the step it gets alone."""
    flat = [(n, p) for n, p, t in SPREAD if t is SPREAD[1][2]][:8]
    ps = [p for _, p in flat]
    batch = Params(*(np.array([getattr(p, f) for p in ps]) for f in Params._fields))
    rb = run(batch, terrain.flat(), SimConfig(n_strides=N))
    for i, p in enumerate(ps):
        r = run(p, terrain.flat(), SimConfig(n_strides=N))
        assert r.dt == rb.dt[i] and r.status == rb.status[i]
        np.testing.assert_allclose(r.apex_y, rb.apex_y[i], rtol=0, atol=1e-11)


def test_a_forced_coarse_step_is_reported_not_a_false_failure():
    """k = 1e6 and 1e7 at dt = 5e-3 and c = 1e6 used to come out as normal runs or as
    no_apex; they are step_too_coarse, while the automatic step runs them."""
    p = Params.paper(k=np.array([6000.0, 1e6, 1e7, 6000.0]), c=np.array([10.0, 10.0, 10.0, 1e6]))
    forced = run(p, terrain.flat(), SimConfig(n_strides=10, dt=5e-3))
    names = [STATUSES[s] for s in forced.status]
    assert names == ["ok", "step_too_coarse", "step_too_coarse", "step_too_coarse"]
    assert np.all(forced.fail_stride[1:] == 1) and np.all(forced.reached[1:] == 0)
    assert np.all(forced.dt == 5e-3)
    auto = run(p, terrain.flat(), SimConfig(n_strides=10))
    assert [STATUSES[s] for s in auto.status[:3]] == ["ok", "ok", "ok"]
    assert STATUSES[auto.status[3]] != "non_finite"
    for leaf in (*forced, *auto):
        a = np.asarray(leaf)
        assert a.dtype.kind != "f" or np.all(np.isfinite(a))


def test_forced_step_estimate_tracks_its_error():
    """A forced step is not refined; its estimate still says how far off it is."""
    _, p, t = next(s for s in SPREAD if s[0] == "k=20000")
    r = run(p, t, SimConfig(n_strides=N, dt=5e-3))
    o = oracle_run(p, t, N)
    err = true_error(r, o)
    assert err > 1e-6  # the defect of the fixed step: off the contract ...
    assert err <= r.err_est <= 100 * err  # ... and the estimate says so


def test_step_follows_the_time_scales():
    p = Params.paper(k=np.array([2000.0, 6000.0, 20000.0, 6000.0]), c=np.array([10.0, 10, 10, 300]))
    h = np.asarray(accuracy.stance_step(p, SimConfig()))
    assert h[0] > h[1] > h[2] and h[3] < h[1]
    h8 = np.asarray(accuracy.stance_step(p, SimConfig(tol=1e-8)))
    np.testing.assert_allclose(h8 / h, 0.01**0.25)
    with pytest.raises(ValueError, match="tol"):
        SimConfig(tol=0.5).check()


def test_run_json_reports_the_step_and_its_estimate(tmp_path, capsys):
    import json

    from slipjax.cli import main

    js = tmp_path / "a.json"
    assert main(["run", "--strides", "8", "--no-plots", "--quiet", "--out", str(tmp_path),
                 "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert d["dt"] == pytest.approx(float(accuracy.stance_step(Params.paper(), SimConfig())), rel=1e-12)
    assert 0 < d["err_est"] <= 1e-6 and d["accuracy_tol"] == 1e-6 and "err_est" in d["units"]
    # a forced step too coarse for a very stiff leg: its own status, said on stderr, exit 0
    assert main(["run", "--strides", "8", "--no-plots", "--quiet", "--out", str(tmp_path),
                 "--json", str(js), "--set", "k=1e7", "--dt", "0.005"]) == 0
    d = json.loads(js.read_text())
    assert d["status"] == "step_too_coarse" and d["fail_stride"] == 1 and d["dt"] == 0.005
    assert "too coarse for 1 sample" in capsys.readouterr().err
    assert main(["run", "--tol", "0.5"]) == 2
    assert "--tol 0.5 is out of range" in capsys.readouterr().err


def test_figures_cope_with_a_run_that_failed_in_stride_1(tmp_path):
    """c = 1e6 (the damper's time scale is 24 us) used to crash the figure code with a
    ZeroDivisionError; a forced coarse step leaves no stride at all."""
    from slipjax import plot

    p = Params.paper(c=np.array([1e6, 6000.0]), k=np.array([6000.0, 1e7]))
    runs = [run(Params.paper(c=1e6), terrain.flat(), SimConfig(n_strides=3, save_stance=64)),
            run(Params.paper(k=1e7), terrain.flat(), SimConfig(n_strides=3, dt=5e-3, save_stance=64))]
    assert [STATUSES[int(r.status)] for r in runs][1] == "step_too_coarse"
    assert all(int(r.fail_stride) == 1 for r in runs)
    for i, r in enumerate(runs):
        q = Params(*(np.asarray(v)[i] if np.ndim(v) else v for v in p))
        for fig in (plot.paper_figure, plot.motion_sequence):
            out = fig(r, q, terrain.flat(), str(tmp_path / f"{fig.__name__}{i}.png"), scenario="flat")
            assert open(out, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
        gif = plot.animate(r, q, terrain.flat(), str(tmp_path / f"a{i}.gif"), scenario="flat")
        assert open(gif, "rb").read(3) == b"GIF"
