"""The environment of the benches' timed child processes: a user's, with Python's bytecode cache.

A timed child (a cold or warm ``ett expand``, a DA peer) must start as a user's process does.
``pip install`` compiles every module's bytecode, so a user's ettcli, numpy or daceypy imports
read ``__pycache__``; a development shell that sets ``PYTHONDONTWRITEBYTECODE`` (this one did)
leaves an editable checkout's ``ettcli`` without it, and every child then compiled ettcli's
~110 modules from source (~0.1 s each process, measured) while daceypy and numpy, installed
from wheels, did not: a bias against ett in every process-level timing before this module.

:func:`child_env` is ``os.environ`` without ``PYTHONDONTWRITEBYTECODE`` (plus the given
variables); :func:`precompile` writes ettcli's bytecode once, before the first timed child,
as pip does for an installed package.
"""

from __future__ import annotations

import compileall
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

__all__ = ["child_env", "precompile"]


def child_env(**extra: str) -> dict:
    """The timed children's environment: this one, bytecode caching on, and ``extra``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env.update(extra)
    return env


def precompile() -> None:
    """ettcli's bytecode, as ``pip install`` leaves it (a no-op when it is up to date)."""
    if not compileall.compile_dir(str(ROOT / "ettcli"), quiet=1):
        raise SystemExit("bench: could not compile ettcli's bytecode (see above)")
