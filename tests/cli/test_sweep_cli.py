"""``slipjax sweep`` and ``slipjax plot``: grid and config paths, bad input, the plot command.

Every sweep here has 8 strides, chunk 8 and at least 8 configurations, so that they all
share one compiled chunk function (one compile for the whole file).
"""

import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from slipjax.cli import main
from slipjax.engine.store import partial_dir

from cli_errors import one_line_error

METRICS = ("survived", "converged", "fail_reason", "fail_stride", "strides_to_converge",
           "final_err_h", "final_err_v")
SMALL = ["--strides", "8", "--chunk", "8", "--no-progress"]
GRID = ["--grid", "k=2000:20000:3", "--grid", "mu=0:0.3:3"]


def sweep(capsys, *argv):
    rc = main(["sweep", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def grid_result(tmp_path_factory):
    """The --grid path: k x mu (in that order), 3 x 3."""
    d = tmp_path_factory.mktemp("grid")
    out = str(d / "result.nc")
    rc = main(["sweep", *GRID, *SMALL, "--out", out])
    assert rc == 0
    return out


def test_grid_writes_named_dims_metrics_and_heatmap(grid_result, capsys):
    ds = xr.open_dataset(grid_result, engine="h5netcdf")
    assert ds.survived.dims == ("k", "mu")  # named exactly as given, in that order
    np.testing.assert_allclose(ds.k.values, [2000.0, 11000.0, 20000.0])
    np.testing.assert_allclose(ds.mu.values, [0.0, 0.15, 0.3])
    for name in METRICS:
        assert name in ds.data_vars and ds[name].dims == ("k", "mu"), name
    assert ds.attrs["n_strides"] == 8 and '"dtype": "float64"' in ds.attrs["config_json"]
    assert ds.final_err_h.dtype == np.float64
    ds.close()
    assert os.path.exists(os.path.splitext(grid_result)[0] + ".png")
    assert not os.path.exists(partial_dir(grid_result))


def test_summary_printed(tmp_path, capsys):
    out = str(tmp_path / "s.nc")
    rc, text, err = sweep(capsys, *GRID, *SMALL, "--out", out, "--no-plot")
    assert rc == 0, err
    assert "9 configurations (k 3 x mu 3)" in text
    for word in ("survived", "converged", "configs/s", "wall time"):
        assert word in text
    assert not os.path.exists(str(tmp_path / "s.png"))
    # the same sweep again: loaded, not recomputed
    rc, text, _ = sweep(capsys, *GRID, *SMALL, "--out", out, "--no-plot")
    assert rc == 0 and "already complete" in text


def test_toml_config_equals_grid_flags(grid_result, tmp_path, capsys):
    out = tmp_path / "cfg.nc"
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(f'out = "{out}"\nstrides = 8\nchunk = 8\nno-progress = true\n'
                   '[grid]\nk = "2000:20000:3"\nmu = [0.0, 0.15, 0.3]\n')
    rc, _, err = sweep(capsys, str(cfg))
    assert rc == 0, err
    a = xr.open_dataset(grid_result, engine="h5netcdf")
    b = xr.open_dataset(out, engine="h5netcdf")
    assert a.attrs["fingerprint"] == b.attrs["fingerprint"]
    for name in a.data_vars:
        x, y = a[name].values, b[name].values
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name
    a.close()
    b.close()


def test_zip_and_categorical_axes(tmp_path, capsys):
    out = str(tmp_path / "z.nc")
    rc, _, err = sweep(capsys, "--grid", "mu=0.05,0.1,0.15,0.2", "--zip", "terrain=flat,sunken",
                       "--zip", "seed=0,0", *SMALL, "--out", out)
    assert rc == 0, err
    ds = xr.open_dataset(out, engine="h5netcdf")
    assert ds.survived.dims == ("mu", "case")
    assert list(ds.terrain.values) == ["flat", "sunken"]
    ds.close()


def _bad(capsys, tmp_path, argv, match, out_name="bad.nc"):
    out = str(tmp_path / out_name)
    rc = main(["sweep", *argv, *SMALL] + ([] if "--out" in argv else ["--out", out]))
    o, err = capsys.readouterr()
    assert rc == 2, (o, err)
    line = one_line_error(err)
    assert match in line, line
    if "--out" not in argv:
        assert not os.path.exists(out) and not os.path.exists(partial_dir(out))
        assert not os.path.exists(str(tmp_path / "bad.png"))
    return line


@pytest.mark.parametrize("argv,match", [
    (["--grid", "stiffness=1:2:3"], "unknown axis 'stiffness'"),
    (["--grid", "mu=0:0.3"], "--grid mu: malformed range '0:0.3'"),
    (["--grid", "mu=0:0.3:x"], "--grid mu: malformed range"),
    (["--grid", "mu=0:0.3:0"], "malformed range"),
    (["--grid", "mu="], "--grid mu: malformed axis values"),
    (["--grid", "mu"], "--grid needs NAME=VALUES"),
    ([], "no axes"),
    (["--grid", "k=-5:10:3"], "axis k: parameter k=-5 is out of range"),
    (["--grid", "mu=0:20:3"], "axis mu: parameter mu=20 is out of range"),
    (["--grid", "strategy=vsc,pid"], "axis strategy: 'pid' is not one of"),
    (["--grid", "seed=0.5,1"], "axis seed: seeds must be integers"),
    (["--grid", "mu=0:1:2", "--grid", "mu=1,2"], "'mu' is given twice"),
    (["--grid", "mu=0:1:2", "--set", "mu=0.2"], "both swept"),
    (["--grid", "mu=0:1:2", "--set", "k=-3"], "parameter k=-3 is out of range"),
    (["--grid", "mu=0:1:2", "--set", "nope=1"], "unknown parameter 'nope'"),
    (["--grid", "strategy=vsc,cfc", "--strategy", "vsc"], "contradicts the swept axis strategy"),
    (["--grid", "mu=0:1:2", "--zip", "k=1,2", "--zip", "c=1,2,3"], "one common, non-zero length"),
    (["--grid", "mu=0:1:2", "--dt", "1"], "--dt 1.0 is out of range"),
    (["--grid", "mu=0:1:2", "--controller", "fixed", "--strategy", "vsc"], "controller fixed applies no compensation"),
    (["--grid", "mu=0:1:2", "--coordinator", "localhost:1"], "go together"),
    (["--grid", "mu=0:1:2", "--coordinator", "host", "--num-processes", "2", "--process-id", "0"],
     "need HOST:PORT"),
    (["--grid", "mu=0:1:2", "--terrain", "moon"], "invalid choice"),
])
def test_bad_input_is_one_line_exit_2_and_no_result(argv, match, tmp_path, capsys):
    _bad(capsys, tmp_path, argv, match)


def test_bad_config_files(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('strides = 8\ncolour = "red"\n[grid]\nmu = "0:0.3:3"\n')
    _bad(capsys, tmp_path, [str(cfg)], "unknown key 'colour'")
    cfg.write_text("strides = 8\n[grid\n")
    _bad(capsys, tmp_path, [str(cfg)], "invalid TOML")
    cfg.write_text('strides = "8"\n[grid]\nmu = "0:0.3:3"\n')
    _bad(capsys, tmp_path, [str(cfg)], "key 'strides' must be an integer")
    cfg.write_text('[grid]\nmu = "0:0.3"\n')
    _bad(capsys, tmp_path, [str(cfg)], "axis mu: malformed range")
    cfg.write_text('[grid]\nk = [-1.0, 2.0]\n')
    _bad(capsys, tmp_path, [str(cfg)], "axis k: parameter k=-1")
    _bad(capsys, tmp_path, [str(tmp_path / "missing.toml")], "no such file")


def test_corrupt_or_foreign_result_refused(grid_result, tmp_path, capsys):
    junk = tmp_path / "junk.nc"
    junk.write_bytes(b"not a netcdf file")
    _bad(capsys, tmp_path, [*GRID, "--out", str(junk)], "not a readable slipjax result")
    assert junk.read_bytes() == b"not a netcdf file"
    before = os.path.getmtime(grid_result)
    line = _bad(capsys, tmp_path, ["--grid", "k=2000:20000:3", "--grid", "mu=0:0.3:4",
                                   "--out", grid_result], "different sweep")
    assert "--overwrite" in line
    assert os.path.getmtime(grid_result) == before and not os.path.exists(partial_dir(grid_result))
    _bad(capsys, tmp_path, [*GRID, "--out", str(tmp_path / "no" / "dir.nc")], "does not exist")
    _bad(capsys, tmp_path, [*GRID, "--out", str(tmp_path)], "is a directory")


def test_console_script_has_no_traceback(tmp_path):
    out = tmp_path / "x.nc"
    r = subprocess.run([sys.executable, "-m", "slipjax.cli", "sweep", "--grid", "mu=0:0.3",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "malformed range" in r.stderr
    assert not out.exists()


def test_plot_command(grid_result, tmp_path, capsys):
    png = os.path.splitext(grid_result)[0] + ".png"
    os.remove(png)
    assert main(["plot", grid_result]) == 0
    assert os.path.exists(png) and "wrote:" in capsys.readouterr().out
    other = str(tmp_path / "swapped.png")
    argv = ["plot", grid_result, "--x", "k", "--y", "mu", "--facet", "none", "--out", other]
    assert main(argv) == 0
    assert os.path.getsize(other) > 10000


@pytest.mark.parametrize("extra,match", [
    (["--x", "foo"], "--x foo: not a dimension"),
    (["--facet", "terrain"], "--facet terrain: not a dimension or coordinate"),
    (["--facet", "k"], "already the x or y axis"),
    (["--x", "mu", "--y", "mu"], "both mu"),
])
def test_plot_bad_arguments(grid_result, extra, match, capsys):
    assert main(["plot", grid_result, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and match in err and "Traceback" not in err


def test_plot_refuses_corrupt_and_foreign_files(tmp_path, capsys):
    junk = tmp_path / "junk.nc"
    junk.write_bytes(b"garbage")
    assert main(["plot", str(junk)]) == 2
    assert "not a readable slipjax result" in capsys.readouterr().err
    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"t": ("x", np.arange(3.0))}).to_netcdf(foreign, engine="h5netcdf")
    assert main(["plot", str(foreign)]) == 2
    err = capsys.readouterr().err
    assert "not a slipjax sweep result" in err and err.count("\n") == 1
    assert main(["plot", str(tmp_path / "none.nc")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "junk.png").exists() and not (tmp_path / "foreign.png").exists()
