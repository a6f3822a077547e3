"""slipjax gradcheck: agreement is reported and sets the exit status."""

from slipjax.cli import main


def test_gradcheck_agrees_and_reports(capsys):
    code = main(["gradcheck", "--param", "mu", "--param", "c", "--strides", "4"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "all agree" in out and "central FD" in out and "FD step" in out
    rows = [line.split() for line in out.splitlines() if line.strip().startswith(("mu ", "c "))]
    assert len(rows) == 2
    for row in rows:
        fwd, rev, fd = (float(v) for v in row[2:5])
        assert abs(fwd - rev) <= 1e-9 * abs(fwd) and abs(fwd - fd) <= 1e-5 * abs(fwd)


def test_gradcheck_exit_1_when_tolerance_is_impossible(capsys):
    code = main(["gradcheck", "--param", "mu", "--param", "c", "--strides", "4", "--rtol", "1e-15",
                 "--atol", "1e-30"])  # the first test's problem: its compiled functions are reused
    out = capsys.readouterr().out
    assert code == 1 and "DISAGREE" in out


def test_gradcheck_bad_input(capsys):
    assert main(["gradcheck", "--param", "stiffness"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "valid names" in err and "Traceback" not in err
    assert main(["gradcheck", "--scenario", "flat", "--set", "seed=3"]) == 2
