"""Progress and logs on stderr (results go to stdout or files)."""

from __future__ import annotations

import contextlib
import logging
import sys
import time

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

log = logging.getLogger("ett")

_console = Console(stderr=True)


def stderr_console() -> Console:
    return _console


def setup_logging(quiet: bool = False, verbose: bool = False) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose else logging.INFO)
    log.handlers.clear()
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter("ett: %(message)s"))
    log.addHandler(h)
    log.setLevel(level)
    log.propagate = False


class Reporter:
    """Stages with a spinner, and bars for counted work, all on stderr."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled

    @contextlib.contextmanager
    def stage(self, text: str):
        t = time.perf_counter()
        if not self.enabled:
            yield
            return
        if not _console.is_terminal:  # no spinner in logs and pipes: one line when done
            yield
            log.info("%s: %.2f s", text, time.perf_counter() - t)
            return
        with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                      console=_console, transient=True) as p:
            p.add_task(text, total=None)
            yield
        log.info("%s: %.2f s", text, time.perf_counter() - t)

    @contextlib.contextmanager
    def bar(self, text: str, total: int):
        """Yields ``advance(n=1, info=None)``; ``info`` (e.g. the current loss) follows the text."""
        if not self.enabled or not _console.is_terminal:
            yield _no_advance
            return
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TimeRemainingColumn(), console=_console, transient=True) as p:
            task = p.add_task(text, total=total)

            def advance(n=1, info=None):
                p.update(task, advance=n, description=f"{text} {info}" if info else text)

            yield advance


def _no_advance(n=1, info=None):
    return None


@contextlib.contextmanager
def bar(progress: "Reporter | None", text: str, total: int):
    """``progress.bar(text, total)``, or a no-op without a reporter."""
    if progress is None:
        yield _no_advance
        return
    with progress.bar(text, total) as advance:
        yield advance
