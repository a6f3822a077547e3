"""The shape every command-line usage error must have (shared by the CLI tests)."""


def one_line_error(err: str) -> str:
    """Assert ``err`` (stderr) is one ``slipjax: error: ...`` line with no traceback; return it."""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("slipjax: error: "), err
    assert "Traceback" not in err
    return lines[0]
