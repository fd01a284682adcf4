"""Worker threads that the calling thread can wait for through Ctrl-C.

ett's threads spend their time inside heyoka (C++). If the process exits while one of them is
still in there, the C++ runtime aborts ("terminate called without an active exception", exit
134) instead of ett's exit 130 with nothing written. So on Ctrl-C the caller sets a stop flag
and waits until every started thread has returned (each ends after its current piece).

``Thread.is_alive()`` cannot be trusted for that wait: after a ``join()`` that a Ctrl-C
interrupted, CPython (3.11 here) can report a thread that is still running as stopped, and the
old wait loops then let the process exit under it (a review saw exit 134 in 1 of 10 Ctrl-Cs of
``ett validate``; the thread's frame was inside ``propagate_until``). Each worker here sets its
own flags when it begins and when it returns, and the waits use only those.
"""

from __future__ import annotations

import threading
from typing import Callable

__all__ = ["Workers"]

#: How long a worker whose ``start()`` a Ctrl-C interrupted is given to come up before it is
#: taken as never started (it then never runs: it would see the stop flag and return at once).
START_GRACE = 1.0


class Workers:
    """Daemon threads running ``target(k)`` for ``k`` in ``ids``; :meth:`wait` joins them all.

    ``stop`` is the flag the targets poll between pieces; a Ctrl-C in :meth:`start` or
    :meth:`wait` sets it, waits for every started thread to return (through further Ctrl-Cs),
    then re-raises. ``interrupted_again`` says whether more Ctrl-Cs came meanwhile.
    """

    def __init__(self, target: Callable[[int], None], ids, stop: threading.Event):
        self.stop = stop
        self.interrupted_again = False
        self._items = []
        for k in ids:
            began, done = threading.Event(), threading.Event()

            def run(k=k, began=began, done=done):
                began.set()
                try:
                    target(k)
                finally:
                    done.set()

            self._items.append((threading.Thread(target=run, daemon=True), began, done))
        self._launched: list[tuple[threading.Thread, threading.Event, threading.Event]] = []

    def start(self) -> None:
        try:  # a Ctrl-C between two starts must not leave the first one running
            for item in self._items:
                self._launched.append(item)
                item[0].start()
        except KeyboardInterrupt:
            self._finish()
            raise

    def wait(self) -> None:
        try:
            for _, _, done in self._launched:
                while not done.wait(0.1):
                    pass
        except KeyboardInterrupt:
            self._finish()
            raise

    def _finish(self) -> None:
        """Stop, and wait for every launched thread that began (through further Ctrl-Cs)."""
        self.stop.set()
        for _, began, done in self._launched:
            waited = 0.0
            while True:
                try:
                    if done.wait(0.1):
                        break
                    waited += 0.1
                    if not began.is_set() and waited >= START_GRACE:
                        break  # its start() was interrupted before the thread came up: it never runs
                except KeyboardInterrupt:
                    self.interrupted_again = True
