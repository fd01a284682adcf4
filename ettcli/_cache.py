"""On-disk cache of built heyoka integrators, keyed on the system's structure.

Building a high-order variational integrator is dominated by symbolic work (formulating the
variational equations, common-subexpression elimination, decomposition) that heyoka's own
JIT cache does not skip. A pickled integrator loads several times faster than a build, so
ett pickles each one it builds under a key hashed from everything that shapes it (the
symbolic right-hand sides, the variational arguments and order, integrator options, the
heyoka version) and nothing that doesn't (parameter values, network weights, initial
states, which are all runtime values).

Within one process built objects are also kept in memory.
"""

from __future__ import annotations

import logging
import os
import pickle
from pathlib import Path
from typing import Callable

from ._atomic import atomic_path

log = logging.getLogger("ett")

_MEMORY: dict[str, object] = {}


def default_directory() -> Path:
    env = os.environ.get("ETT_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "ett"


class IntegratorCache:
    """``get(key, build)``: the cached object for ``key``, building (and storing) it if absent."""

    def __init__(self, directory: str | Path | None = None, enabled: bool = True, memory: bool = True):
        self.directory = Path(directory).expanduser() if directory else default_directory()
        self.enabled = enabled
        self.memory = memory

    def _file(self, key: str) -> Path:
        return self.directory / f"{key}.pickle"

    def get(self, key: str, build: Callable[[], object]) -> tuple[object, str]:
        """Return ``(object, source)`` with ``source`` one of ``memory``, ``disk``, ``built``."""
        if self.memory and key in _MEMORY:
            return _MEMORY[key], "memory"
        obj = None
        source = "built"
        if self.enabled:
            f = self._file(key)
            if f.is_file():
                try:
                    with f.open("rb") as fh:
                        obj = pickle.load(fh)
                    source = "disk"
                except Exception as exc:  # a stale or corrupt entry is rebuilt, never fatal
                    log.warning("ignoring unreadable cache entry %s (%s: %s)", f, type(exc).__name__, exc)
                    obj = None
        if obj is None:
            obj = build()
            if self.enabled:
                try:
                    self.directory.mkdir(parents=True, exist_ok=True)
                    with atomic_path(self._file(key), force=True) as tmp:
                        with tmp.open("wb") as fh:
                            pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)
                except OSError as exc:
                    log.warning("could not write the integrator cache in %s (%s); continuing without it",
                                self.directory, exc)
        if self.memory:
            _MEMORY[key] = obj
        return obj, source


def clear_memory() -> None:
    _MEMORY.clear()
