"""Shared helpers of the CLI tests and the table-driven bad-input tests.

A bad-input row is ``(args, exit_code, words)``: running ``ett *args`` must exit with
``exit_code``, print exactly one ``ett: error: ...`` line on stderr containing every word of
``words`` (and no traceback), and leave no output file behind.
"""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from ettcli.cli.app import app

runner = CliRunner()


def run(*args, input=None):
    """``ett *args`` in-process: the click result (``exit_code``, ``stdout``, ``stderr``)."""
    return runner.invoke(app, [str(a) for a in args], input=input)


def assert_one_line_error(r, code: int, *fragments: str) -> str:
    """One ``ett: error:`` line naming every fragment, exit ``code``, no traceback."""
    assert r.exit_code == code, (r.exit_code, r.output)
    lines = [l for l in r.stderr.splitlines() if l.startswith("ett: error") or "Traceback" in l
             or l.startswith("ett: internal error")]
    assert len(lines) == 1 and lines[0].startswith("ett: error: "), r.stderr
    assert "Traceback" not in r.output
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    return lines[0]


def assert_bad_input(args, code: int, words, outputs=()) -> str:
    """Run a bad-input row; check the one-line error and that none of ``outputs`` exists."""
    r = run(*args)
    line = assert_one_line_error(r, code, *words)
    for p in outputs:
        assert not Path(p).exists(), f"{p} was left behind"
        leftovers = list(Path(p).parent.glob(f".{Path(p).name}*")) if Path(p).parent.exists() else []
        assert not leftovers, f"temporary files left behind: {leftovers}"
    return line
