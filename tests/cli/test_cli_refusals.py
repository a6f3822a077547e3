"""Refusals every command makes alike, each before anything is traced or compiled."""

import jax.monitoring
import pytest

from slipjax.cli import build_parser, main, prepare_run, prepare_sweep

from cli_errors import one_line_error


@pytest.fixture
def no_compile():
    """Fail the test if JAX traces or compiles anything (refusals come before compiling)."""
    events = []

    def listen(event, duration, **kw):
        if event.startswith("/jax/core/compile"):
            events.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    yield
    jax.monitoring.unregister_event_duration_listener(listen)
    assert not events, f"compiled before refusing: {sorted(set(events))}"


def commands(tmp):
    """A minimal command line of every command that simulates (the output in ``tmp``)."""
    return {
        "run": ["run", "--strides", "4", "--out", str(tmp / "run")],
        "sweep": ["sweep", "--grid", "mu=0:0.3:2", "--strides", "4", "--no-plot",
                  "--out", str(tmp / "sweep.nc")],
        "viability": ["viability", "--state", "s=0.5:0.9:3", "--no-plot", "--out", str(tmp / "via")],
        "mfpt": ["mfpt", "--no-plot", "--out", str(tmp / "mfpt")],
        "tune": ["tune", "--param", "mu", "--steps", "1", "--out", str(tmp / "tune")],
        "gradcheck": ["gradcheck", "--strides", "2"],
    }


def _refused(argv, capsys) -> str:
    assert main(argv) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    return one_line_error(cap.err)


# ------------------------------------------------------------------ --tol with --dt


@pytest.mark.parametrize("command", ["run", "sweep", "viability", "mfpt", "tune", "gradcheck"])
def test_tol_with_dt_is_refused(command, tmp_path, capsys, no_compile):
    argv = commands(tmp_path)[command] + ["--tol", "1e-7", "--dt", "0.002"]
    err = _refused(argv, capsys)
    assert err == ("slipjax: error: --tol 1e-07 and --dt 0.002 cannot be given together: --tol "
                   "chooses each sample's stance step for that accuracy, --dt forces one step for "
                   "every sample; give one of them")
    assert list(tmp_path.iterdir()) == []  # no output folder made


@pytest.mark.parametrize("command, key", [("sweep", "tol"), ("tune", "dt")])
def test_tol_with_dt_across_the_config_file_is_refused(command, key, tmp_path, capsys, no_compile):
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"{key} = {1e-7 if key == 'tol' else 0.002}\n")
    other = ["--dt", "0.002"] if key == "tol" else ["--tol", "1e-7"]
    err = _refused([command, str(cfg)] + commands(tmp_path)[command][1:] + other, capsys)
    assert f"cannot be given together ({key} from config file {cfg})" in err


def test_tol_or_dt_alone_is_taken():
    def config(*extra):
        return prepare_sweep(build_parser().parse_args(["sweep", "--grid", "mu=0:0.3:2", *extra]))[0].config

    assert (config().dt, config().tol) == (None, 1e-6)
    assert (config("--tol", "1e-8").dt, config("--tol", "1e-8").tol) == (None, 1e-8)
    assert config("--dt", "0.002").dt == 0.002
    assert prepare_run(build_parser().parse_args(["run", "--dt", "0.002"]))[1].dt == 0.002
    assert prepare_run(build_parser().parse_args(["run", "--tol", "1e-8"]))[1].tol == 1e-8


# ------------------------------------------- the fixed controller with a strategy

FIXED_WITH_CFC = ("slipjax: error: controller fixed applies no compensation: it cannot be "
                  "combined with strategy cfc (leave the strategy out or give none)")


@pytest.mark.parametrize("command, how", [
    ("run", "flags"), ("run", "set"), ("sweep", "flags"), ("sweep", "set"), ("mfpt", "flags"),
    ("viability", "flags"), ("viability", "set"), ("tune", "set"), ("gradcheck", "set"),
])
def test_fixed_controller_with_a_strategy_is_refused_alike(command, how, tmp_path, capsys,
                                                           no_compile):
    extra = (["--controller", "fixed", "--strategy", "cfc"] if how == "flags"
             else ["--set", "controller=fixed", "--set", "strategy=cfc"])
    assert _refused(commands(tmp_path)[command] + extra, capsys) == FIXED_WITH_CFC
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("axes, bad", [
    (["--grid", "strategy=vsc,cfc", "--controller", "fixed"], "cfc"),  # an axis against --controller
    (["--grid", "strategy=none,ric", "--grid", "controller=hfc,fixed"], "ric"),  # two grid axes
])
def test_fixed_controller_with_a_strategy_axis_is_refused(axes, bad, tmp_path, capsys, no_compile):
    """The sweep's axes go through the same rule: a grid pairing the fixed controller with a
    named strategy other than none is refused before anything compiles; the same axes
    without the fixed controller, or zipped so that fixed meets only none, are not."""
    argv = ["sweep", *axes, "--strides", "4", "--no-plot", "--out", str(tmp_path / "s.nc")]
    assert _refused(argv, capsys) == ("slipjax: error: axes controller/strategy: controller fixed "
                                      "applies no compensation: it cannot be combined with strategy "
                                      f"{bad} (leave the strategy out or give none)")
    assert list(tmp_path.iterdir()) == []
    from slipjax import SweepSpec

    SweepSpec(grid={"strategy": ["vsc", "cfc"], "controller": ["hfc"]}).check()
    SweepSpec(grid={"mu": [0.1]}, zip={"controller": ["hfc", "fixed"], "strategy": ["cfc", "none"]}).check()


def test_every_controller_of_a_batched_base_meets_the_strategy_axis(no_compile):
    """A base batched over controllers is checked at each of them, not at its first only."""
    import numpy as np

    from slipjax import Params, SweepSpec
    from slipjax.analyses.sweep_spec import SweepError
    from slipjax.model.params import CHOICES

    codes = np.array([CHOICES["controller"].index(c) for c in ("hfc", "fixed")], np.int32)
    base = Params.paper()._replace(controller=codes)
    with pytest.raises(SweepError, match="controller fixed applies no compensation"):
        SweepSpec(base=base, grid={"strategy": ["none", "cfc"]}).check()
    with pytest.raises(SweepError, match="controller fixed applies no compensation"):
        SweepSpec(base=base._replace(controller=codes[::-1]), grid={"strategy": ["cfc"]}).check()


def test_control_choice():
    from slipjax.model.params import control_choice

    assert control_choice() == ("hfc", "vsc")
    assert control_choice(strategy="ric") == ("hfc", "ric")
    assert control_choice(default="none") == ("hfc", "none")
    assert control_choice("fixed") == ("fixed", "none")
    assert control_choice("fixed", "none") == ("fixed", "none")
    for strategy in ("vsc", "cfc", "ric"):
        with pytest.raises(ValueError, match=f"combined with strategy {strategy}"):
            control_choice("fixed", strategy)
    with pytest.raises(ValueError, match="controller must be one of hfc, fixed"):
        control_choice("pid")
    with pytest.raises(ValueError, match="strategy must be one of"):
        control_choice("hfc", "pd")


def test_fixed_controller_without_a_strategy_is_taken(tmp_path):
    """``--controller fixed`` alone (vibly's passive SLIP in ``viability``): strategy none."""
    from slipjax.cli import prepare_mfpt, prepare_viability
    from slipjax.model.params import FIXED, NONE

    def parse(command, *extra):
        return build_parser().parse_args(commands(tmp_path)[command][:] + list(extra))

    via = prepare_viability(parse("viability", "--controller", "fixed", "--action",
                                  "theta_td=0.1:0.3:3", "--strategy", "none"))[2]
    run = prepare_run(parse("run", "--controller", "fixed"))[0].params
    sweep = prepare_sweep(parse("sweep", "--set", "controller=fixed"))[0].base
    mfpt = prepare_mfpt(parse("mfpt", "--controller", "fixed", "--set", "theta_td=0.3"))[1]
    for p in (via, run, sweep, mfpt):
        assert (int(p.controller), int(p.strategy)) == (FIXED, NONE)


# ------------------------------------------------------------------ mfpt --policy


@pytest.mark.parametrize("extra, message", [
    (["--policy", "kk=0:0.3:4"], "--policy: policy parameter 'kk': need a float parameter of the runner"),
    (["--policy", "x0=0:1:3"], "--policy: policy parameter 'x0': need a float parameter of the runner"),
    (["--grid", "x0=0:1:3"], "--grid x0: need a float parameter of the runner, one of"),
    (["--policy", "mu=0.1"], "--policy: policy mu: need 2 to 64 finite values, got 1"),
    (["--policy", "mu"], "--policy needs NAME=VALUES"),
    (["--policy", "mu=0:0.3:4", "--grid", "k=4000,8000"], "--policy: the policy is of one configuration"),
    (["--policy", "mu=0:0.3:4", "--mc-runs", "-1"], "--mc-runs -1: need 0 <= N <= 1000000"),
    (["--policy", "k=-100,8000"], "--policy: parameter k=-100 is out of range: need 0 < k"),
])
def test_bad_policy_is_refused(extra, message, tmp_path, capsys, no_compile):
    err = _refused(commands(tmp_path)["mfpt"] + extra, capsys)
    assert err.startswith("slipjax: error: " + message), err
    if "x0=" in extra[1]:  # the start position is no parameter of the chain: not offered
        assert "x0" not in err.split("one of", 1)[1].strip().split(", "), err
    assert list(tmp_path.iterdir()) == []
