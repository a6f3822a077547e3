"""The ``slipjax`` command line and the report module (metrics, JSON, CSV).

Every simulated run here uses the same --strides and --dt on flat ground, so JAX
compiles the simulator once for the whole file.
"""
import csv
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

import slipjax
import slipjax.engine.runner
from slipjax import Params
from slipjax.results import metrics, report
from slipjax.model import records
from slipjax.cli import build_parser, main, prepare_run
from slipjax.model.params import FIXED, NONE, VSC

from cli_errors import one_line_error

STRIDES = "8"
DT = "0.005"
BASE = ["run", "--strides", STRIDES, "--dt", DT]

APEX_KEYS = ("apex_t", "apex_x", "apex_y", "apex_href", "apex_vx", "apex_E")
STRIDE_KEYS = ("td_t", "td_x", "td_theta", "lo_t", "lo_x", "bottom_r", "dE_plus", "dE_minus")


def _strict_load(path):
    """Load JSON, refusing NaN / Infinity (strict JSON)."""
    def bad(name):
        raise ValueError(f"non-standard JSON constant {name}")
    with open(path) as fh:
        return json.load(fh, parse_constant=bad)


def _run(tmp, *extra, plots=True, name="out"):
    out = tmp / name
    js = tmp / f"{name}.json"
    argv = BASE + ["--out", str(out), "--json", str(js)] + list(extra)
    if not plots:
        argv.append("--no-plots")
    return main(argv), out, js


@pytest.fixture(scope="module")
def ok_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ok")
    rc, out, js = _run(tmp)
    return rc, out, _strict_load(js)


# ------------------------------------------------------------------------ good runs


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"slipjax {slipjax.__version__}"


def test_run_help_documents_set_names_and_fixed_angle(capsys):
    assert main(["run", "--help"]) == 0
    text = capsys.readouterr().out
    for word in ("--scenario", "--strategy", "--controller", "--ts", "--set", "--strides",
                 "--dt", "--out", "--json", "theta_td", "amplitude", "seed", "stairs-down"):
        assert word in text
    assert f"default {Params().theta_td:g} rad" in text


def test_ok_run_outputs(ok_run, capsys):
    rc, out, d = ok_run
    assert rc == 0
    files = sorted(p.name for p in out.iterdir())
    assert files == ["flat-vsc-motion.png", "flat-vsc.csv", "flat-vsc.png"]
    for name in ("flat-vsc.png", "flat-vsc-motion.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    with open(out / "flat-vsc.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == int(STRIDES) + 1
    assert rows[0]["stride"] == "0" and rows[0]["td_t"] == ""  # no stride 0
    assert float(rows[-1]["apex_y"]) == pytest.approx(d["apex_y"][-1])


def test_ok_run_json(ok_run):
    _, _, d = ok_run
    n = int(STRIDES)
    for key in ("scenario", "strategy", "dt", "status", "fail_stride", "strides_to_converge",
                "converged", "final_err_h", "final_err_v", "units", "err_h", "err_v"):
        assert key in d
    assert (d["scenario"], d["strategy"], d["status"], d["fail_stride"]) == ("flat", "vsc", "ok", 0)
    assert d["dt"] == float(DT)
    for key in APEX_KEYS:
        assert len(d[key]) == n + 1 and None not in d[key]
        assert key in d["units"]
    for key in STRIDE_KEYS + ("theta_td", "W_damp", "peak_force", "stance_steps"):
        assert len(d[key]) == n and None not in d[key]
        assert key in d["units"]
    assert d["apex_y"][0] == pytest.approx(0.84) and d["apex_vx"][0] == pytest.approx(2.8)
    assert d["dE_plus"][0] == 0.0  # docs/model.md#control: dE_plus_1 = 0
    # strides are 1-based: stride n touches down after apex n-1 and before apex n
    assert all(d["apex_t"][i] < d["td_t"][i] < d["lo_t"][i] < d["apex_t"][i + 1] for i in range(n))
    assert d["final_err_h"] == pytest.approx(
        (d["apex_y"][-1] - d["apex_href"][-1] - 0.84) / 0.84)
    assert d["ric_end_t"] == [None] * n  # only defined under RIC


def test_ok_run_prints_summary(tmp_path, capsys):
    rc, _, _ = _run(tmp_path, "--scenario", "hop", plots=False)  # same shapes: no recompile
    assert rc == 0
    text = capsys.readouterr().out
    assert "strides to converge within 1 %" in text and "failure: none" in text
    lines = [ln for ln in text.splitlines() if ln.strip()[:1].isdigit()]
    assert len(lines) >= int(STRIDES) + 1  # one row per apex


# ---------------------------------------------------------------------- failed runs


def test_failed_run_exits_zero_with_nulls(tmp_path, capsys):
    # a soft leg: Eq. 5 saturates at 82 deg and the robot falls before its first touchdown
    rc, _, js = _run(tmp_path, "--set", "k=600", plots=False)
    assert rc == 0
    d = _strict_load(js)
    assert d["status"] == "fall" and d["fail_stride"] == 1
    assert d["converged"] is False and d["strides_to_converge"] == -1
    assert d["final_err_h"] is None and d["final_err_v"] is None
    for key in APEX_KEYS + ("err_h", "err_v"):
        assert d[key][0] is not None and d[key][1:] == [None] * int(STRIDES)
    for key in ("td_t", "td_x", "td_theta", "lo_t", "lo_x", "bottom_r", "dE_minus"):
        assert d[key] == [None] * int(STRIDES)
    # stride 1 was decided (at apex 0) before it failed
    assert d["theta_td"][0] is not None and d["angle_saturated"][0] is True
    assert d["theta_td"][1:] == [None] * (int(STRIDES) - 1)
    out = capsys.readouterr().out
    assert "FAILED: fall" in out and "failure: fall in stride 1" in out


def test_fixed_controller_failure_in_stance(tmp_path):
    rc, out, js = _run(tmp_path, "--controller", "fixed", "--set", "theta_td=0.7")
    assert rc == 0
    d = _strict_load(js)
    assert (d["controller"], d["strategy"]) == ("fixed", "none")
    assert d["status"] != "ok" and d["fail_stride"] >= 1
    i = d["fail_stride"] - 1
    assert d["td_t"][i] is not None and d["lo_t"][i] is None  # failed inside the stance
    assert d["theta_td"][i] == pytest.approx(0.7)
    # only theta_td, controller and strategy differ from the paper preset
    paper = report.params_dict(Params.paper())
    diff = {k for k in paper if d["params"][k] != paper[k]}
    assert diff == {"theta_td", "controller", "strategy"}
    for name in ("flat-fixed.png", "flat-fixed-motion.png", "flat-fixed.csv"):
        assert (out / name).stat().st_size > 0


# ----------------------------------------------------------------------- bad inputs


@pytest.fixture
def no_sim(monkeypatch):
    """Fail the test if the simulator is reached (errors must come before compiling)."""
    def boom(*a, **k):
        raise AssertionError("the simulation ran")
    monkeypatch.setattr(slipjax.engine.runner, "run", boom)


@pytest.mark.parametrize("extra, needle", [
    (["--set", "kk=1"], "valid names: m, k, c, r0"),
    (["--set", "k=abc"], "not a number"),
    (["--set", "k=-5"], "out of range"),
    (["--set", "theta_td=2"], "theta_td"),
    (["--set", "mu=nan"], "out of range"),
    (["--set", "k"], "NAME=VALUE"),
    (["--controller", "fixed", "--strategy", "vsc"], "controller fixed applies no compensation"),
    (["--scenario", "moon"], "invalid choice"),
    (["--strides", "0"], "--strides"),
    (["--dt", "0.5"], "--dt"),
    (["--dt", "fast"], "not a number"),
    (["--set", "seed=3"], "rough"),
    (["--scenario", "rough", "--set", "amplitude=-0.1"], "amplitude"),
])
def test_bad_command_line(extra, needle, tmp_path, capsys, no_sim):
    rc = main(BASE + ["--out", str(tmp_path / "o")] + extra)
    assert rc == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    assert needle in one_line_error(cap.err)


def test_unknown_set_name_lists_every_valid_name(capsys, no_sim):
    assert main(BASE + ["--set", "stiffness=1"]) == 2
    err = capsys.readouterr().err
    for name in ("m", "k", "c", "r0", "g", "mu", "y_des", "xd_des", "x0", "y0", "vx0",
                 "theta_td", "dt_imp", "seed", "amplitude"):
        assert f" {name}," in err or err.rstrip().endswith(f" {name}")


@pytest.mark.parametrize("target", ["file", "file/sub"])
def test_unwritable_out(target, tmp_path, capsys, no_sim):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(BASE + ["--out", str(tmp_path / target)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("slipjax: error: --out")


def test_unwritable_json(tmp_path, capsys, no_sim):
    assert main(BASE + ["--out", str(tmp_path), "--json", str(tmp_path / "no" / "x.json")]) == 2
    assert capsys.readouterr().err.startswith("slipjax: error: --json")


# ------------------------------------------------ how the command line maps to params


def _prepare(*argv):
    return prepare_run(build_parser().parse_args(["run", *argv]))


def test_strategy_defaults_and_fixed():
    assert int(_prepare()[0].params.strategy) == VSC
    assert int(_prepare("--scenario", "hop-open")[0].params.strategy) == NONE
    sc = _prepare("--controller", "fixed")[0]
    assert (int(sc.params.controller), int(sc.params.strategy)) == (FIXED, NONE)
    same = {k for k in Params._fields if k not in ("controller", "strategy")}
    assert all(getattr(sc.params, k) == getattr(Params.paper(), k) for k in same)
    sc = _prepare("--set", "r0=0.5", "--set", "xd_des=0", "--ts", "measured",
                  "--strategy", "cfc")[0]
    assert (sc.params.r0, sc.params.xd_des, int(sc.params.ts_mode), int(sc.params.strategy)) == (
        0.5, 0.0, 1, 1)


def test_seed_and_amplitude_go_to_the_terrain():
    base = _prepare("--scenario", "rough")[0].terrain
    sc = _prepare("--scenario", "rough", "--set", "seed=3", "--set", "amplitude=0.03")[0]
    assert np.max(np.abs(sc.terrain.heights)) <= 0.03
    assert np.max(np.abs(sc.terrain.heights)) > 0.02  # amplitude reached
    assert not np.allclose(sc.terrain.heights[: base.heights.size], base.heights)
    assert sc.params == _prepare("--scenario", "rough")[0].params  # nothing else changed


# ----------------------------------------------------------- metrics on hand-made data


def _records(e_h, e_v, status=0, fail_stride=0, y_des=0.84, xd_des=2.8, href=0.0):
    """Minimal records whose apex errors are exactly ``e_h``, ``e_v`` (apex 0 .. N)."""
    e_h, e_v = np.asarray(e_h, float), np.asarray(e_v, float)
    n = e_h.size - 1
    reached = np.full(n, 4)
    if fail_stride:
        reached[fail_stride - 1:] = 0
    ok = np.concatenate([[True], reached == 4])
    href = np.where(ok, href, 0.0)
    return SimpleNamespace(
        status=np.asarray(status), fail_stride=np.asarray(fail_stride), reached=reached,
        apex_y=np.where(ok, href + y_des * (1 + e_h), 0.0), apex_href=href,
        apex_vx=np.where(ok, xd_des * (1 + e_v), 0.0))


P = Params.paper()


def test_metrics_known_convergence_stride():
    e_h = [0, 0.05, -0.03, 0.02, 0.005, 0.012, 0.004, 0.003, -0.002, 0.001, 0.0]
    e_v = [0, -0.08, 0.02, 0.009, 0.0, 0.0, 0.0, -0.009, 0.0, 0.002, 0.001]
    rec = _records(e_h, e_v, href=0.15)
    got_h, got_v = metrics.apex_errors(rec, P)[:2]
    np.testing.assert_allclose(got_h, e_h, atol=1e-12)
    np.testing.assert_allclose(got_v, e_v, atol=1e-12)
    m = report.metrics(rec, P)
    assert m["strides_to_converge"] == 6  # apex 5 is the last one outside 1 %
    assert m["converged"]
    assert not report.metrics(rec, P, k=6)["converged"]  # apex 5 is among the last 6
    assert report.metrics(rec, P, tol=0.05)["strides_to_converge"] == 2  # e_v[1] = -8 %; |e_h[1]| = 5 %
    assert m["final_err_h"] == pytest.approx(0.0) and m["final_err_v"] == pytest.approx(0.001)
    # the speed error alone can delay convergence
    e_v2 = list(e_v)
    e_v2[8] = 0.011
    m2 = report.metrics(_records(e_h, e_v2), P)
    assert m2["strides_to_converge"] == 9 and not m2["converged"]


def test_metrics_within_from_the_start_and_too_short():
    assert report.metrics(_records([0.0] * 6, [0.0] * 6), P)["strides_to_converge"] == 0
    short = report.metrics(_records([0.0] * 4, [0.0] * 4), P)  # 3 strides: 4 apexes < K = 5
    assert not short["converged"] and short["strides_to_converge"] == 0


def test_metrics_failed_run_is_missing_not_zero():
    e = [0.0] * 11
    rec = _records(e, e, status=1, fail_stride=7)
    valid = records.apex_valid(rec)
    assert valid.tolist() == [True] * 7 + [False] * 4
    m = report.metrics(rec, P)
    assert m["strides_to_converge"] == -1 and not m["converged"]
    assert not m["final_valid"]
    assert int(records.last_apex(rec)) == 6
    assert records.stride_alive(rec).tolist() == [True] * 7 + [False] * 3
    # apexes past the failure hold the fill value 0, and their "errors" are not -100 %
    e_h, _ = metrics.apex_errors(rec, P)[:2]
    assert np.all(e_h[~valid] == 0.0)


def test_metrics_hopping_speed_error_and_batch():
    p = Params.hopping()
    scale = math.sqrt(p.g * p.r0)
    rec = _records([0.0] * 6, [0.0] * 6, xd_des=0.0)
    rec.apex_vx = np.array([0, 0.5, 0.02, 0.0, -0.001, 0.0]) * scale
    _, e_v = metrics.apex_errors(rec, p)[:2]
    np.testing.assert_allclose(e_v, [0, 0.5, 0.02, 0.0, -0.001, 0.0], atol=1e-12)
    assert report.metrics(rec, p)["strides_to_converge"] == 3
    # a batch of two runs (leading axis) with per-run parameters
    a = _records([0, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0] * 8)
    b = _records([0, 0.0, 0.0, 0.0, 0.03, 0.0, 0.0, 0.0], [0.0] * 8, status=1, fail_stride=5)
    batch = SimpleNamespace(**{k: np.stack([getattr(a, k), getattr(b, k)]) for k in vars(a)})
    pb = P._replace(y_des=np.array([0.84, 0.84]))
    m = report.metrics(batch, pb)
    assert m["strides_to_converge"].tolist() == [2, -1]
    assert m["converged"].tolist() == [True, False]


def test_write_json_is_strict(tmp_path):
    path = tmp_path / "x.json"
    report.write_json(str(path), {"a": float("nan"), "b": [1.0, float("inf"), np.float64(2.5)],
                                  "c": np.array([np.nan, 1.0]), "d": np.bool_(True)})
    assert _strict_load(path) == {"a": None, "b": [1.0, None, 2.5], "c": [None, 1.0], "d": True}
