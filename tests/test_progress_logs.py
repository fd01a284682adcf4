"""Progress where no bar can draw (stderr a log or a pipe): periodic lines, not silence."""

import logging

import ettcli.progress as progress


def test_a_bar_in_a_log_reports_every_log_every_seconds_and_at_its_end(monkeypatch, caplog):
    """Under pytest stderr is not a terminal, as in a pipeline's log: with LOG_EVERY 0 every
    advance is a line (count, total, the info) and the end one more; with the default 30 s a
    short bar prints nothing."""
    assert not progress.stderr_console().is_terminal
    monkeypatch.setattr(progress, "LOG_EVERY", 0.0)
    with caplog.at_level(logging.INFO, logger="ett"):
        with progress.Reporter().bar("splitting", 5) as advance:
            advance(1, "1 accepted")
            advance(2)
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0].startswith("splitting: 1 of 5, 1 accepted (")
    assert lines[1].startswith("splitting: 3 of 5, 1 accepted (")  # the last info is kept
    assert lines[2].startswith("splitting: 3 of 5, 1 accepted, done (") and len(lines) == 3
    caplog.clear()
    monkeypatch.setattr(progress, "LOG_EVERY", 30.0)
    with caplog.at_level(logging.INFO, logger="ett"):
        with progress.Reporter().bar("quick", 2) as advance:
            advance(2)
    assert caplog.records == []


def test_a_quiet_reporter_logs_no_progress(monkeypatch, caplog):
    monkeypatch.setattr(progress, "LOG_EVERY", 0.0)
    with caplog.at_level(logging.INFO, logger="ett"):
        with progress.Reporter(enabled=False).bar("x", 2) as advance:
            advance(2)
    assert caplog.records == []
