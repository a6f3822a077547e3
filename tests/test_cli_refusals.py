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
