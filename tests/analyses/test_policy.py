"""slipjax.analyses.policy: the MFPT-optimal per-stride action (issue #20, item 7). Policy
iteration against every policy of a small chain, then one rough-ground point where the
policy's chain is checked by Monte Carlo of the policy itself and against every constant
action, and the command's refusals and file."""

import itertools

import numpy as np
import pytest
from scipy import sparse

import jax

from slipjax.analyses import mesh as MS
from slipjax.analyses import policy as P
from slipjax.model.ground import Ground
from slipjax.model.params import Params


@pytest.fixture(scope="module", autouse=True)
def _x64():
    jax.config.update("jax_enable_x64", True)


def _chain(Q, p_fail):
    n = len(p_fail)
    return MS.Mesh(np.zeros((n, 1)), np.ones(1), sparse.csr_matrix(Q), np.asarray(p_fail, float), np.zeros(n),
                   True, 0, 0, np.zeros(n), 0.0, 0.0)


def _mfpt_of(chains, pi):
    """``m`` of policy ``pi`` by a dense solve (the reference)."""
    n = len(pi)
    Q = np.stack([chains[a].Q.toarray()[i] for i, a in enumerate(pi)])
    return np.linalg.solve(np.eye(n) - Q, np.ones(n))


def test_policy_iteration_finds_the_best_of_every_policy():
    """On random 6-node chains with 3 actions, Howard's iteration ends at the policy whose
    MFPT is the largest of all 3^6 policies at every node (an MDP's optimum is uniform),
    from any start."""
    rng = np.random.default_rng(3)
    n, n_act = 6, 3
    for trial in range(4):
        chains = []
        for a in range(n_act):
            raw = rng.random((n, n)) ** 3
            fail = rng.uniform(0.002, 0.2, n)
            Q = raw / raw.sum(1, keepdims=True) * (1 - fail)[:, None]
            chains.append(_chain(Q, fail))
        every = np.array([_mfpt_of(chains, pi) for pi in itertools.product(range(n_act), repeat=n)])
        best = every.max(axis=0)
        sub = np.arange(n)
        for start in range(n_act):
            pi, rounds = P._iterate(chains, np.full(n, start), sub)
            np.testing.assert_allclose(_mfpt_of(chains, pi), best, rtol=1e-10)
            assert 1 <= rounds < P.MAX_ITERATIONS


def test_never_failing_policy_on_a_chain_with_a_safe_set():
    """Action 1 keeps nodes 1-2 in a set without exit; action 0 leaks everywhere: the safe
    policy reaches the set from node 0 and stays there."""
    leak = _chain([[0.5, 0.4, 0.0], [0.3, 0.3, 0.3], [0.0, 0.5, 0.4]], [0.1, 0.1, 0.1])
    safe = _chain([[0.0, 0.0, 0.0], [0.0, 0.5, 0.5], [0.0, 1.0, 0.0]], [1.0, 0.0, 0.0])
    pi = P._never_failing([leak, safe], np.arange(3), 0)
    assert pi is not None and list(pi) == [0, 1, 1]
    assert P._never_failing([leak, leak], np.arange(3), 0) is None


# ----------------------------------------------------------------- one rough-ground point

SIGMA = 0.06
ACTIONS = P.Actions("mu", np.array([0.05, 0.15, 0.25]))
SETTINGS = MS.MeshSettings(threshold=1.0)


@pytest.fixture(scope="module")
def policy():
    return P.optimal_policy(Params.paper(), Ground("gauss", SIGMA), ACTIONS, SETTINGS)


def test_the_policy_beats_every_constant_action_and_monte_carlo_agrees(policy):
    """The policy's chain is at least that of every constant action on the same mesh, and
    Monte Carlo that runs the policy (the nearest node's action at every apex) gives its
    MFPT within 25 %."""
    r = policy
    assert r.result.resolved and np.isfinite(r.result.mfpt)
    assert r.result.mfpt >= r.constant.max() * (1 - 1e-9)
    assert r.improved and len(np.unique(r.action[np.isfinite(r.result.m)])) > 1
    mc = P.monte_carlo(Params.paper(), Ground("gauss", SIGMA), r, 512, 1000, seed=5)
    assert mc.failures > 400
    assert abs(r.result.mfpt / mc.mfpt - 1) < 0.25, (r.result.mfpt, mc.mfpt, mc.ci)
    assert P.agrees(r.result.mfpt, mc) == 1
    # the constant action the policy is compared with: its chain against its own Monte Carlo
    const = r._replace(action=np.full(len(r.action), r.best_constant))
    mc_c = P.monte_carlo(Params.paper(), Ground("gauss", SIGMA), const, 512, 1000, seed=6)
    assert abs(r.constant[r.best_constant] / mc_c.mfpt - 1) < 0.25, (r.constant, mc_c.mfpt)


def test_policy_dataset_records_the_configuration(policy):
    ds = P.policy_dataset(Params.paper(), Ground("gauss", SIGMA), policy, SETTINGS)
    assert set(P.POLICY_VARIABLES) <= set(ds.data_vars)
    assert ds.state.shape == (len(policy.nodes), 4) and list(ds.component.values) == ["h", "vx", "xbar", "dE_plus"]
    np.testing.assert_array_equal(ds.action_value, ACTIONS.values[policy.action])
    assert float(ds.mfpt) == policy.result.mfpt and int(ds.monte_carlo_agrees) == -1
    assert ds.attrs["param_mu"] == Params.paper().mu and ds.attrs["scale"] == SIGMA
    assert ds.attrs["policy_parameter"] == "mu" and ds.attrs["threshold"] == 1.0


def test_actions_are_checked():
    p = Params.paper()
    for bad, match in [(P.Actions("kk", [0.1, 0.2]), "policy parameter 'kk'"),
                       (P.Actions("mu", [0.1]), "2 to 64"),
                       (P.Actions("mu", [0.1, 0.1]), "distinct"),
                       (P.Actions("strategy", [0, 1]), "float parameter"),
                       (P.Actions("k", [-1.0, 2000.0]), "k")]:
        with pytest.raises(ValueError, match=match):
            bad.check(p)


def test_policy_command_writes_the_policy_beside_the_fixed_gain(policy, tmp_path, capsys):
    """``slipjax mfpt --policy``: DIR/policy.nc with the same policy as the Python call,
    the fixed gain's MFPT beside it, a Monte Carlo check and the figure."""
    import xarray as xr

    from slipjax.cli import main

    out = tmp_path / "pol"
    assert main(["mfpt", "--policy", "mu=0.05,0.15,0.25", "--sigma", str(SIGMA), "--threshold", "1.0",
                 "--mc-runs", "64", "--mc-strides", "300", "--no-progress", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "MFPT-optimal mu among 0.05, 0.15, 0.25" in text and "Monte Carlo of the policy (64 runs" in text
    with xr.open_dataset(out / "policy.nc") as ds:
        np.testing.assert_array_equal(ds.action.values, policy.action)
        assert float(ds.mfpt) == pytest.approx(policy.result.mfpt, rel=1e-9)
        assert float(ds.mfpt_fixed) == pytest.approx(policy.fixed.mfpt, rel=1e-9)
        assert int(ds.monte_carlo_runs) == 64 and np.isfinite(float(ds.mfpt_monte_carlo))
    assert (out / "policy.png").stat().st_size > 10_000
