"""Shared fixtures. Tests never touch the user's cache or cache key: both go to fresh directories."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
import yaml

os.environ["ETT_CACHE_DIR"] = tempfile.mkdtemp(prefix="ett-test-cache-")
# and never the user's cache key: a fresh one, created 0600 on first use
os.environ["ETT_CACHE_KEY_FILE"] = str(Path(tempfile.mkdtemp(prefix="ett-test-key-")) / "cache.key")

# torch's CPU kernels pinned as `ett train` pins them, before any test imports torch (else
# every cloning test would train unpinned and be warned; ettcli/torch_kernels.py)
from ettcli.torch_kernels import pin_torch_kernels  # noqa: E402  (imports neither torch nor heyoka)

pin_torch_kernels()

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"


@pytest.fixture
def write_case(tmp_path):
    """``write_case(dict or text, name='case.yaml') -> Path``."""

    def _write(data, name: str = "case.yaml") -> Path:
        p = tmp_path / name
        p.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
        return p

    return _write


def harmonic(**over) -> dict:
    """The harmonic oscillator to maximum amplitude: closed forms exist for everything."""
    case = {
        "name": "harmonic",
        "state": ["x", "v"],
        "parameters": {"k": 2.5},
        "dynamics": {"x": "v", "v": "-k*x"},
        "initial_state": {"x": 0.3, "v": 1.1},
        "event": {"expression": "v", "direction": "decreasing", "t_max": 10.0},
        "expansion": {"variables": ["x", "v", "k"], "order": 4},
    }
    case.update(over)
    return case
