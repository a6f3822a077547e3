"""slipjax.robustness.step_tolerance against runs just below and just above the reported steps."""

import numpy as np

from slipjax import Params
from slipjax.metrics import Tolerance
from slipjax.robustness import step_runs, step_tolerance, tolerated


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
