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
#: Seconds between progress lines when stderr is not a terminal (logs, pipes): see Reporter.bar.
LOG_EVERY = 30.0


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
        """Yields ``advance(n=1, info=None)``; ``info`` (e.g. the current loss) follows the text.

        On a terminal, a rich bar. In logs and pipes (stderr not a terminal) a bar cannot draw,
        and long work was silent for its whole length (an hour-long split printed nothing): there,
        one log line every :data:`LOG_EVERY` seconds with the count, the info and the time, and
        one at the end if it lasted that long."""
        if not self.enabled:
            yield _no_advance
            return
        if not _console.is_terminal:
            t0 = time.perf_counter()
            state = {"done": 0, "info": "", "last": t0}

            def line(now, done=""):
                log.info("%s: %d of %d%s%s (%.0f s)", text, state["done"], total, state["info"], done, now - t0)

            def advance(n=1, info=None):
                state["done"] += n
                state["info"] = f", {info}" if info else state["info"]
                now = time.perf_counter()
                if now - state["last"] >= LOG_EVERY:
                    state["last"] = now
                    line(now)

            yield advance
            end = time.perf_counter()
            if end - t0 >= LOG_EVERY:
                line(end, ", done")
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
