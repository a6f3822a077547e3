"""Tuning (slipjax.analyses.tune, ``slipjax tune``): the loss falls, bounds hold, outputs have the
required columns and keys, an interrupted run resumes to the uninterrupted result, a
mismatched checkpoint is refused, and bad input is one line with exit status 2.

Every tuning here tunes ``mu`` on 2 training and 2 test terrains over 6 strides, so JAX
compiles the forward-mode objective once for the whole file.
"""
import csv
import json
import math

import numpy as np
import pytest

import slipjax.analyses.gradients
import slipjax.analyses.tune
from slipjax.analyses import tune as TU
from slipjax.cli import main

from cli_errors import one_line_error

BASE = ["tune", "--param", "mu", "--set", "mu=0.02", "--train-seeds", "0:2",
        "--test-seeds", "100:102", "--strides", "6", "--quiet"]
SUMMARY_KEYS = {"params_initial", "params_final", "train_loss_initial", "train_loss_final",
                "test_loss_initial", "test_loss_final"}


def _tune(out, *extra, steps=4, plots=False):
    argv = BASE + ["--steps", str(steps), "--out", str(out)] + list(extra)
    if not plots:
        argv.append("--no-plots")
    return main(argv)


def _history(out):
    with open(out / "history.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


def _summary(out):
    with open(out / "summary.json") as fh:
        return json.load(fh)


@pytest.fixture(scope="module")
def run4(tmp_path_factory):
    """An uninterrupted 4-step tuning from a poor start (mu = 0.02 s; the optimum is ~0.12)."""
    out = tmp_path_factory.mktemp("run4")
    assert _tune(out, plots=True) == 0
    return out


@pytest.fixture
def no_sim(monkeypatch):
    """Fail the test if tuning or a gradient is reached (errors must come before compiling)."""
    def boom(*a, **k):
        raise AssertionError("the tuning ran")
    monkeypatch.setattr(slipjax.analyses.tune, "tune", boom)
    monkeypatch.setattr(slipjax.analyses.gradients, "value_and_grad", boom)
    monkeypatch.setattr(slipjax.analyses.gradients, "value", boom)


def test_tuning_decreases_the_training_loss_from_a_poor_mu(run4):
    cols, h = _history(run4)
    s = _summary(run4)
    assert s["params_initial"] == {"mu": 0.02}
    assert s["train_loss_final"] < 0.85 * s["train_loss_initial"]
    assert s["test_loss_final"] < s["test_loss_initial"]  # held-out terrains improve too
    assert np.all(np.diff(h[:, 1]) < 0) and np.all(np.diff(h[:, 2]) > 0)  # mu rises toward ~0.12
    assert s["params_final"]["mu"] == h[-1, 2] and s["train_loss_final"] == h[-1, 1]
    assert (run4 / "tuning.png").stat().st_size > 10_000


def test_outputs_have_exactly_the_required_columns_and_keys(run4):
    cols, h = _history(run4)
    assert cols == ["step", "loss", "mu"]
    assert h[:, 0].tolist() == [0, 1, 2, 3, 4]
    s = _summary(run4)
    assert set(s) == SUMMARY_KEYS
    assert set(s["params_initial"]) == set(s["params_final"]) == {"mu"}
    assert all(math.isfinite(s[k]) for k in SUMMARY_KEYS if k.endswith("loss_initial")
               or k.endswith("loss_final"))


def test_bound_transform_keeps_parameters_inside():
    bnds = TU.resolve_bounds(["mu", "k", "c"], {"mu": (0.01, 0.03)})
    assert bnds[0] == TU.Bound(0.01, 0.03, "linear") and bnds[1].scale == "log"
    for z in (-1e3, -40.0, -5.0, 0.0, 5.0, 40.0, 1e3):
        p = TU.from_z(bnds, [z, z, z])
        assert all(b.lo <= v <= b.hi for b, v in zip(bnds, p))
    p = np.array([0.02, 6000.0, 10.0])
    z = TU.to_z(bnds, p)
    np.testing.assert_allclose(TU.from_z(bnds, z), p, rtol=1e-14)
    h = 1e-6
    fd = (TU.from_z(bnds, z + h) - TU.from_z(bnds, z - h)) / (2 * h)
    np.testing.assert_allclose(TU.dp_dz(bnds, z), fd, rtol=1e-7)
    with pytest.raises(ValueError, match="strictly inside"):
        TU.to_z(bnds, [0.03, 6000.0, 10.0])
    with pytest.raises(ValueError, match="allowed range"):
        TU.resolve_bounds(["m"], {"m": (0.0, 10.0, "linear")})  # m > 0


def test_tuning_stays_within_a_tight_bound(tmp_path):
    # big steps push mu hard against the upper bound 0.03 (the optimum is ~0.12)
    assert _tune(tmp_path, "--bound", "mu=0.01:0.03", "--lr", "2", steps=5) == 0
    _, h = _history(tmp_path)
    assert np.all((h[:, 2] > 0.01) & (h[:, 2] < 0.03))
    assert h[-1, 2] > 0.029


def test_resume_continues_and_equals_the_uninterrupted_run(run4, tmp_path, capsys):
    assert _tune(tmp_path, steps=2) == 0
    _, h2 = _history(tmp_path)
    assert h2[:, 0].tolist() == [0, 1, 2]
    ck = json.loads((tmp_path / "checkpoint.json").read_text())
    assert ck["step"] == 2 and len(ck["history"]["loss"]) == 3
    capsys.readouterr()
    argv = [a for a in BASE if a != "--quiet"] + ["--steps", "4", "--out", str(tmp_path),
                                                  "--no-plots"]
    assert main(argv) == 0
    assert "resumed from step 2" in capsys.readouterr().out
    _, h4 = _history(tmp_path)
    _, ref = _history(run4)
    np.testing.assert_array_equal(h4[:3], h2)  # the first two steps are kept, not redone
    np.testing.assert_allclose(h4, ref, rtol=1e-12, atol=0)
    assert json.loads((tmp_path / "checkpoint.json").read_text())["step"] == 4
    # asking for fewer steps than the checkpoint holds is refused
    assert _tune(tmp_path, steps=3) == 2


def test_mismatched_checkpoint_is_refused_unless_overwrite(run4, tmp_path, capsys, monkeypatch):
    ck = (run4 / "checkpoint.json").read_text()
    (tmp_path / "checkpoint.json").write_text(ck)
    real = slipjax.analyses.tune.tune
    monkeypatch.setattr(slipjax.analyses.tune, "tune", lambda *a, **k: pytest.fail("tuning ran"))
    for extra, needle in ((["--lr", "0.2"], "lr"), (["--set", "c=12"], "set"),
                          (["--train-seeds", "0:3"], "train_seeds")):
        capsys.readouterr()
        assert _tune(tmp_path, *extra) == 2
        line = one_line_error(capsys.readouterr().err)
        assert "different tuning" in line and needle in line and "--overwrite" in line
    assert (tmp_path / "checkpoint.json").read_text() == ck  # untouched
    monkeypatch.setattr(slipjax.analyses.tune, "tune", real)
    assert _tune(tmp_path, "--lr", "0.2", "--overwrite", steps=1) == 0
    assert json.loads((tmp_path / "checkpoint.json").read_text())["fingerprint"]["lr"] == 0.2


def test_config_file_equals_the_command_line(run4, tmp_path):
    cfg = tmp_path / "tune.toml"
    cfg.write_text('param = ["mu"]\ntrain_seeds = "0:2"\ntest-seeds = "100:102"\n'
                   f'strides = 6\nsteps = 4\nout = "{tmp_path / "out"}"\nno_plots = true\n'
                   'quiet = true\n[set]\nmu = 0.02\n')
    assert main(["tune", str(cfg)]) == 0
    np.testing.assert_array_equal(_history(tmp_path / "out")[1], _history(run4)[1])
    assert _summary(tmp_path / "out") == _summary(run4)


def test_early_stop_rule():
    assert TU.early_stop_step([1.0, 0.5, 0.5, 0.5], patience=2, min_rel_improvement=0.01) == 3
    assert TU.early_stop_step([1.0, 0.9, 0.8, 0.7], patience=2, min_rel_improvement=0.01) is None
    assert TU.early_stop_step([1.0, 1.0, 1.0], patience=0, min_rel_improvement=0.01) is None


@pytest.mark.parametrize("argv, needle", [
    (["--param", "foo"], "unknown parameter 'foo' for --param; tunable: m, k, c"),
    (["--param", "mu", "--param", "mu"], "more than once"),
    (["--train-seeds", "0-8"], "--train-seeds: seed range '0-8' is malformed"),
    (["--train-seeds", "a:b"], "malformed"),
    (["--test-seeds", "0:8:2"], "malformed"),
    (["--train-seeds", "5:5"], "is empty"),
    (["--test-seeds", "8:3"], "is empty"),
    (["--train-seeds=-2:3"], ">= 0"),
    (["--set", "mu=0.7"], "not strictly inside its bounds"),
    (["--set", "seed=3"], "--train-seeds"),
    (["--bound", "mu=0.2:0.1"], "lo < hi"),
    (["--bound", "k=1:2"], "not tuned"),
    (["--steps", "-1"], "--steps"),
    (["--strides", "0"], "--strides"),
    (["--lr", "0"], "--lr"),
    (["--terrain", "moon"], "invalid choice"),
    (["--terrain", "flat", "--set", "amplitude=0.01"], "amplitude"),
])
def test_bad_command_line(argv, needle, tmp_path, capsys, no_sim):
    full = ["tune", "--param", "mu"] + argv if argv[0] != "--param" else ["tune"] + argv
    rc = main(full + ["--out", str(tmp_path / "o")])
    assert rc == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    assert needle in one_line_error(cap.err)


@pytest.mark.parametrize("text, needle", [
    ('param = "mu"\nlearning_rate = 1\n', "unknown key 'learning_rate'"),
    ('param = "mu"\nsteps = "ten"\n', "steps must be an integer"),
    ('param = = "mu"\n', "invalid TOML"),
])
def test_bad_config_file(text, needle, tmp_path, capsys, no_sim):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert main(["tune", str(cfg), "--out", str(tmp_path / "o")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]


def test_missing_param_out_and_config(tmp_path, capsys, no_sim):
    assert main(["tune", "--out", str(tmp_path)]) == 2
    assert "--param" in capsys.readouterr().err
    assert main(["tune", "--param", "mu"]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["tune", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_held_out_loss_reuses_the_training_program(run4, monkeypatch):
    """The held-out set's loss goes through the forward-mode program the tuning compiled
    where the shapes agree (no value program): on the training terrains it is the
    training loss of step 0 to the bit; a held-out set of another size or other settings
    takes the value program."""
    from slipjax import Params, SimConfig
    from slipjax.analyses import gradients as G

    p = Params.paper(mu=0.02)
    train = TU.make_problem(("mu",), p, "rough-smooth", [0, 1], 6, cfg=SimConfig())
    test = TU.make_problem(("mu",), p, "rough-smooth", [100, 101], 6, cfg=SimConfig())
    assert TU._same_program(test, train)
    assert not TU._same_program(TU.make_problem(("mu",), p, "rough-smooth", [100, 101, 102], 6), train)
    assert not TU._same_program(TU.make_problem(("mu",), p, "rough-smooth", [100, 101], 7), train)

    def boom(*a, **k):
        raise AssertionError("the value program was used")

    monkeypatch.setattr(G, "value", boom)
    assert TU.evaluate(train, [0.02], like=train) == _summary(run4)["train_loss_initial"]
    assert TU.evaluate(test, [0.02], like=train) == _summary(run4)["test_loss_initial"]
