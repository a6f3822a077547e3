"""slipjax.analyses.robustness.step_tolerance against runs just below and just above the reported steps."""

import os

import numpy as np
import pytest

from slipjax import Params
from slipjax.results.metrics import Tolerance
from slipjax.analyses.robustness import step_runs, step_tolerance, tolerated


def test_step_tolerance_brackets_the_tolerated_steps():
    p = Params.paper(mu=np.array([0.1, 0.2, 0.1]), k=np.array([6000.0, 12000.0, 3000.0]))
    r = step_tolerance(p, warmup=15, recover=10)
    assert r.steady.tolist() == [True, True, False]  # k = 3000 N/m does not run steadily
    assert r.down[2] == 0.0 and r.up[2] == 0.0
    # the paper robot: the paper's 150 mm stairs down are tolerated, and 100 mm-ish up
    assert 0.15 < r.down[0] < 0.5 and 0.05 < r.up[0] < 0.2
    steady = np.flatnonzero(r.steady)
    assert np.all(r.down_refused[steady] - r.down[steady] <= 1e-3 + 1e-12)
    assert np.all(r.up_refused[steady] - r.up[steady] <= 1e-3 + 1e-12)
    # runs at the reported steps are tolerated, runs at the refused ones are not
    from slipjax import SimConfig, run, terrain

    q = Params(*(np.broadcast_to(np.asarray(v), (3,))[steady] for v in p))
    x_edge = np.asarray(run(q, terrain.flat(), SimConfig(n_strides=15)).apex_x)[:, 15] + 1e-3
    steps = np.concatenate([-r.down[steady], -r.down_refused[steady], r.up[steady], r.up_refused[steady]])
    qq = Params(*(np.tile(np.asarray(v), 4) for v in q))
    rec = step_runs(qq, np.tile(x_edge, 4), steps, 25, SimConfig())
    ok = tolerated(rec, qq, Tolerance()).reshape(4, -1)
    at_bound = np.stack([r.down_refused[steady] >= 2 * q.r0 - 1e-12, r.up_refused[steady] >= q.r0 - 1e-12])
    assert np.all(ok[0]) and np.all(ok[2])
    assert np.all(~ok[1] | at_bound[0]) and np.all(~ok[3] | at_bound[1])


P3 = Params.paper(mu=np.array([0.1, 0.2, 0.1]), k=np.array([6000.0, 12000.0, 3000.0]))


def test_trials_continue_the_warm_up_exactly():
    """A trial (the strides from the step on, started from the warm-up's last apex state,
    controller memory included) is the same run as the whole run from the initial apex."""
    from slipjax import SimConfig, accuracy
    from slipjax.analyses.robustness import _Runs, _batch

    p = _batch(P3, 3)
    runs = _Runs(p, SimConfig(), Tolerance(), 5, 6, None)  # the call shape step_tolerance uses
    h = np.asarray(accuracy.stance_step(p, SimConfig()), float)
    z = np.zeros(3)
    start = np.stack([z, p.x0 + z, p.y0 + z, p.vx0 + z, z, p.vx0 + z, np.pi * np.sqrt(p.m / p.k), z, z], 1)
    warm = runs.chain(np.arange(3), np.zeros((3, 2)), start, h, 3)
    assert warm["status"][:2].tolist() == [0, 0]
    cfg = np.repeat([0, 1], 4)
    steps = np.array([-0.1, 0.05, -0.3, 0.12, -0.1, 0.05, -0.9, 0.13])
    x_edge = warm["state"][cfg, 1] + 1e-3
    trial = runs.chain(cfg, np.stack([x_edge, steps], 1), warm["state"][cfg], h[cfg], 2)
    qq = Params(*(np.asarray(v)[cfg] for v in p))
    full = step_runs(qq, x_edge, steps, 25, SimConfig())
    same_step = np.asarray(full.dt) == h[cfg]  # (run refines a sample that misses tol)
    assert same_step.sum() >= 6
    np.testing.assert_array_equal(trial["status"][same_step], np.asarray(full.status)[same_step])
    np.testing.assert_allclose(trial["est_height"][same_step],
                               (full.apex_y - full.apex_href)[same_step, 15:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(trial["est_vx"][same_step], full.apex_vx[same_step, 15:], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(runs.good(trial)[same_step], tolerated(full, qq, Tolerance())[same_step])


def test_an_interrupted_search_resumes_from_its_last_round(tmp_path, monkeypatch):
    from slipjax.analyses import robustness as R

    whole = step_tolerance(P3)
    ck = tmp_path / "st.partial"
    calls = []
    real = R._Runs.estimated

    def stop_at_fourth(self, *a, **kw):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(self, *a, **kw)

    monkeypatch.setattr(R._Runs, "estimated", stop_at_fourth)
    with pytest.raises(KeyboardInterrupt, match="resume"):
        step_tolerance(P3, checkpoint=str(ck))
    saved = sorted(os.listdir(ck))
    assert saved == ["manifest.json", "round_0000.npz", "round_0001.npz", "warmup.npz"]
    calls.clear()
    monkeypatch.setattr(R._Runs, "estimated", lambda self, *a, **kw: (calls.append(1), real(self, *a, **kw))[1])
    again = step_tolerance(P3, checkpoint=str(ck))
    for a, b in zip(again, whole):
        np.testing.assert_array_equal(a, b)
    n_rounds = 1 + int(np.ceil(np.log2(2 * 0.74 / 1e-3)))  # the bound, then bisection to 1 mm
    assert len(calls) == n_rounds - 2  # neither the warm-up nor the saved rounds again
    assert not ck.exists()  # removed once the search is done
    # a partial result of other arguments is refused, or discarded with overwrite
    monkeypatch.setattr(R._Runs, "estimated", stop_at_fourth)
    calls.clear()
    with pytest.raises(KeyboardInterrupt):
        step_tolerance(P3, checkpoint=str(ck))
    monkeypatch.setattr(R._Runs, "estimated", real)
    with pytest.raises(ValueError, match="different step-tolerance search"):
        step_tolerance(P3, checkpoint=str(ck), resolution=2e-3)
    coarse = step_tolerance(P3, checkpoint=str(ck), resolution=2e-3, overwrite=True)
    assert np.all(coarse.down_refused - coarse.down <= 2e-3 + 1e-12)
    assert not ck.exists()


def test_the_sweep_script_writes_resumes_and_refuses(tmp_path, capsys):
    import importlib.util

    import jax

    jax.devices()  # the backend is up: the script's setup() cannot change this session's devices
    path = os.path.join(os.path.dirname(__file__), os.pardir, os.pardir, "sweeps", "step_tolerance.py")
    spec = importlib.util.spec_from_file_location("step_tolerance_script", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = str(tmp_path)
    args = ["--n", "2", "--mu", "0.1", "0.2", "--k", "6000", "12000", "--out", out, "--no-progress"]
    assert script.main(args) == 0
    assert "steady running: 4 of 4" in capsys.readouterr().out
    assert sorted(os.listdir(out)) == ["step_tolerance-n2.nc", "step_tolerance-n2.png"]
    assert script.main(args) == 0
    assert "loaded the finished result" in capsys.readouterr().out
    other = ["--mu", "0.1", "0.25"]
    assert script.main(args + other) == 2
    assert "other arguments; use --overwrite" in capsys.readouterr().err
    assert script.main(args + other + ["--overwrite"]) == 0
