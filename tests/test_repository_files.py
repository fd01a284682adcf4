"""Committed data files carry no trace of the machine that wrote them.

An HDF5 attribute rewritten in place keeps its old value's bytes in the file's free space:
``cases/drone_racing/weights/gcnet.h5`` read back clean through h5py while its raw bytes still
held the absolute paths (its work and temporary directories) of the run that wrote it. So the
raw bytes are scanned.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: absolute paths of a build or user machine (a user's clone has none of these)
MACHINE_PATH = re.compile(rb"(?<![A-Za-z0-9_.])/(?:work|tmp|root|home|Users)/[A-Za-z0-9_.+-]")
BINARY = (".h5", ".hdf5", ".npz", ".npy", ".pt", ".png", ".pickle")


def _tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / p for p in out.splitlines() if p.endswith(BINARY)]


def test_committed_binary_files_hold_no_machine_paths():
    files = _tracked()
    assert files, "no committed data files found"
    found = {}
    for f in files:
        hits = MACHINE_PATH.findall(f.read_bytes())
        if hits:
            found[str(f.relative_to(ROOT))] = sorted({h.decode("latin-1") for h in hits})[:3]
    assert not found, f"machine paths in committed files (rewrite them into a fresh file): {found}"
