"""Atomic output: write to a temporary file beside the target, then rename.

A crash, an error or Ctrl-C leaves either the old file or the complete new one, never a
half-written file. Existing files are kept unless ``force`` is set.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from ._errors import OutputExists


def check_writable(path: Path, force: bool, flag: str = "--force") -> None:
    if path.exists() and not force:
        raise OutputExists(f"{path}: exists; pass {flag} to overwrite it, or choose another output path")


@contextlib.contextmanager
def atomic_path(path: Path, force: bool = False, flag: str = "--force"):
    """Yield a temporary path; on success it replaces ``path``."""
    path = Path(path)
    check_writable(path, force, flag)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; outputs follow the umask
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_bytes_atomic(path: Path, data: bytes, force: bool = False, flag: str = "--force") -> None:
    with atomic_path(path, force, flag) as tmp:
        tmp.write_bytes(data)
