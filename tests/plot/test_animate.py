"""``slipjax run --animate`` writes an animation of the run (GIF by default)."""

import pytest

from slipjax.cli import build_parser, main

PIL = pytest.importorskip("PIL.Image")


def test_run_animate_writes_a_gif(tmp_path, capsys):
    out = tmp_path / "tmp"
    assert main(["run", "--animate", "--strides", "4", "--out", str(out), "--no-plots"]) == 0
    gif = out / "flat-vsc.gif"
    assert gif.is_file()
    assert str(gif) in capsys.readouterr().out
    with PIL.open(gif) as im:
        assert im.format == "GIF"
        assert im.n_frames > 10
        assert im.size[0] >= 300 and im.size[1] >= 100


def test_animate_defaults_to_gif_and_rejects_other_formats(capsys):
    p = build_parser()
    assert p.parse_args(["run", "--animate"]).animate == "gif"
    assert p.parse_args(["run", "--animate", "mp4"]).animate == "mp4"
    assert p.parse_args(["run"]).animate is None
    assert main(["run", "--animate", "avi"]) == 2
    assert "--animate" in capsys.readouterr().err
