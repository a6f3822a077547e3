"""The smooth survival objective on stochastic ground (slipjax.analyses.survival): its pieces against
scipy, its gradient against finite differences, and tuning through it (Python and CLI).
Its stub boundary and its MFPT against Monte Carlo are in test_mfpt.py (they share that
file's compiled one-stride maps and Monte Carlo blocks).

Every compiled function here has one shape: 32 runs x 100 stochastic strides after 20
flat ones, sigma 50 mm (the CLI test's command uses the same, so it reuses them)."""

import json
import os

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy import stats  # noqa: E402

from slipjax import Params, SimConfig  # noqa: E402
from slipjax.analyses import gradients as G  # noqa: E402
from slipjax.analyses import survival as S  # noqa: E402
from slipjax.analyses import tune as TU  # noqa: E402

SIGMA = 0.05
OBJ = S.Objective("gauss", SIGMA, 20)
RUNS, STRIDES = 32, 100


def test_hazard_and_conditioned_draws_against_scipy():
    c = np.array([-0.08, -0.01, 0.0, 0.03, 0.2])
    for obj, dist in ((S.Objective("gauss", 0.04), stats.norm(scale=0.04)),
                      (S.Objective("uniform", 0.05), stats.uniform(-0.05, 0.1))):
        np.testing.assert_allclose(np.asarray(S.stub_hazard(obj, c)), dist.sf(c), rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(np.asarray(S.stub_cdf(obj, c)), dist.cdf(c), rtol=1e-12)
    # the hazard keeps its precision far in the tail (1 - F would round to 0)
    assert float(S.stub_hazard(S.Objective("gauss", 0.01), 0.1)) == pytest.approx(stats.norm.sf(10), rel=1e-10)
    # draws conditioned on dh < c follow the truncated distribution
    u = S.draws(range(4), 2500).ravel()
    for obj, trunc in ((S.Objective("gauss", 0.04), stats.truncnorm(-np.inf, 0.02 / 0.04, scale=0.04)),
                       (S.Objective("uniform", 0.05), stats.uniform(-0.05, 0.07))):
        dh = np.asarray(S.conditioned_step(obj, u, 0.02))
        assert dh.max() < 0.02
        assert stats.kstest(dh, trunc.cdf).pvalue > 1e-3


def test_draws_are_per_seed_and_checked():
    a, b = S.draws([3, 4], 50), S.draws([4], 50)
    np.testing.assert_array_equal(a[1], b[0])
    assert 0 < a.min() and a.max() < 1
    with pytest.raises(ValueError, match="seeds must be >= 0"):
        S.draws([-1], 5)
    with pytest.raises(ValueError, match=r"sigma=0 is out of range: need 0 < sigma <= 1 m"):
        S.Objective("gauss", 0.0).check()
    with pytest.raises(ValueError, match="ground distribution must be one of gauss, uniform"):
        S.Objective("normal", 0.02).check()
    with pytest.raises(ValueError, match="warmup"):
        S.Objective("gauss", 0.02, -1).check()
    with pytest.raises(ValueError, match="n_strides"):
        S.problem(("mu",), Params.paper(), OBJ, range(2), 0)


@pytest.fixture(scope="module")
def problem_paper():
    return S.problem(("mu",), Params.paper(), OBJ, range(RUNS), STRIDES)


def test_forward_gradient_matches_finite_differences(problem_paper):
    (v, (status, _)), g = G.value_and_grad(problem_paper, mode="forward")
    fd, _ = G.finite_difference(problem_paper, rel_step=1e-4)
    assert np.isfinite(float(v)) and float(v) < 0  # log10 of a rate below 1
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4)
    assert abs(float(g[0])) > 1e-3  # mu changes the survival here


def test_reverse_gradient_matches_finite_differences():
    """Reverse mode through the chain rule of ``finish`` (no warm-up: one compiled stride),
    on k as well as mu, at a 2 kg robot scaled from the paper's (same Froude number), with
    the strides checkpointed (``checkpoint_strides``: each stride's loops run again in the
    backward pass; test_gradients.py checks the default against forward mode)."""
    s = (2.0 / 23.6) ** (1 / 3)  # length scale of a geometrically similar robot
    p = Params.paper()._replace(m=2.0, r0=Params.paper().r0 * s, y0=Params.paper().y0 * s,
                                vx0=Params.paper().vx0 * s ** 0.5, xd_des=Params.paper().xd_des * s ** 0.5,
                                y_des=Params.paper().y_des * s, k=6000.0 * 2.0 / 23.6 / s,
                                mu=0.1 * s ** 0.5, c=Params.paper().c * 2.0 / 23.6 / s ** 0.5)
    prob = S.problem(("mu", "k"), p, S.Objective("gauss", 0.05 * s, 0), range(8), 40,
                     SimConfig(checkpoint_strides=True))
    (v, (status, _)), g = G.value_and_grad(prob, mode="reverse")
    fd, _ = G.finite_difference(prob, rel_step=1e-5)
    assert np.isfinite(float(v)) and np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-9)
    assert -3 < float(v) < -1 and abs(fd[0]) > 0.1 and abs(fd[1]) > 1e-5  # MFPT 10-1000


def test_tune_lengthens_survival(problem_paper):
    """Three Adam steps on mu at the paper's point lower the escape rate (the MFPT grows)."""
    res = TU.tune(problem_paper, steps=3, lr=0.2, progress=False)
    assert res.train_loss_final < res.train_loss_initial - 0.01
    g0 = res.history["grad"]["mu"][0]
    assert np.sign(res.theta_final[0] - res.theta_initial[0]) == -np.sign(g0)


def test_tune_command_survival(tmp_path):
    from slipjax.cli import main

    out = str(tmp_path / "t")
    rc = main(["tune", "--terrain", "stochastic", "--sigma", str(SIGMA), "--param", "mu",
               "--train-seeds", f"0:{RUNS}", "--test-seeds", f"100:{100 + RUNS}",
               "--strides", str(STRIDES), "--warmup", "20", "--steps", "1", "--quiet",
               "--no-plots", "--out", out])
    assert rc == 0
    summ = json.load(open(os.path.join(out, "summary.json")))
    assert summ["objective"] == "survival"
    for k in ("train", "test"):
        for when in ("initial", "final"):
            assert summ[f"{k}_mfpt_{when}"] == pytest.approx(10 ** -summ[f"{k}_loss_{when}"])
    assert 20 < summ["train_mfpt_initial"] < 400


def test_tune_command_checkpoints_strides_in_reverse_mode(tmp_path):
    """``--checkpoint-strides`` reaches the problems' configuration (the one the reverse
    gradient runs; test_reverse_gradient_matches_finite_differences runs it) and the
    tuning's fingerprint, so a checkpoint of the other setting is not resumed."""
    from slipjax.cli import build_parser, prepare_tune

    def plan(*extra):
        argv = ["tune", "--terrain", "stochastic", "--sigma", str(SIGMA), "--param", "mu",
                "--mode", "reverse", "--out", str(tmp_path / "t"), *extra]
        return prepare_tune(build_parser().parse_args(argv))

    on, off = plan("--checkpoint-strides"), plan()
    assert on.train.cfg.checkpoint_strides and on.test.cfg.checkpoint_strides
    assert not off.train.cfg.checkpoint_strides
    from slipjax.analyses import tune as TU
    fps = [TU.fingerprint(p.train, p.bounds, lr=p.lr, optimizer=p.optimizer, clip=p.clip,
                          mode=p.mode, meta=p.meta) for p in (on, off)]
    assert fps[0] != fps[1]


@pytest.mark.parametrize("argv,msg", [
    (["--objective", "survival"], "--objective survival runs on stochastic ground"),
    (["--terrain", "stochastic", "--objective", "tracking"], "tracking objective is not defined"),
    (["--sigma", "0.02"], "--sigma: only the survival objective"),
    (["--terrain", "stochastic", "--sigma", "0"], "--sigma: sigma=0 is out of range"),
    (["--terrain", "stochastic", "--set", "a=2"], "a=2 is out of range: need 0 < a <= 1 m"),
    (["--terrain", "stochastic", "--sigma", "0.02", "--set", "sigma=0.03"], "contradicts"),
    (["--terrain", "stochastic", "--warmup", "20000"], "--warmup 20000 is out of range"),
    (["--checkpoint-strides"], "--checkpoint-strides is for --mode reverse"),
])
def test_tune_command_rejects(argv, msg, tmp_path, capsys):
    from slipjax.cli import main

    rc = main(["tune", "--param", "mu", "--out", str(tmp_path / "x"), *argv])
    assert rc == 2
    assert msg in capsys.readouterr().err
