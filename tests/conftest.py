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


def tanh_cloning_case(tmp_path: Path, *, epochs: int, batch_size: int) -> Path:
    """A small cloning case (SIREN 2 -> [32, 32] -> 1 on 3,000 seeded pairs of a tanh feedback
    law, weights ``u.h5``, log ``u.h5.log.csv``) written to ``tmp_path``; returns its path."""
    import h5py
    import numpy as np

    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, size=(3000, 2))
    with h5py.File(tmp_path / "bc.h5", "w") as f:
        f["inputs"], f["outputs"] = X, np.tanh(-1.5 * X[:, :1] - 0.8 * X[:, 1:])
    case = {"name": "clone", "state": ["x", "v"], "parameters": {},
            "networks": {"u": {"inputs": ["x", "v"], "hidden": [32, 32], "outputs": 1, "activation": "sin",
                               "omega0": 3.0, "input_bounds": [[-1, 1], [-1, 1]], "weights": "u.h5"}},
            "dynamics": {"x": "v", "v": "u[0]"}, "initial_state": {"x": 0.5, "v": 0.0}, "event": {"time": 1.0},
            "expansion": {"variables": ["x"], "order": 1},
            "training": {"mode": "cloning", "data": {"file": "bc.h5"}, "epochs": epochs, "batch_size": batch_size,
                         "learning_rate": 3e-3, "validation_fraction": 0.2}}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    return p


def interrupt_adam(monkeypatch, at_call: int):
    """Make torch's Adam raise KeyboardInterrupt at its ``at_call``-th step (a Ctrl-C mid-run);
    returns the function that puts the real step back."""
    import torch

    orig = torch.optim.Adam.step
    calls = {"n": 0}

    def flaky(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == at_call:
            raise KeyboardInterrupt
        return orig(self, *a, **k)

    monkeypatch.setattr(torch.optim.Adam, "step", flaky)
    return lambda: monkeypatch.setattr(torch.optim.Adam, "step", orig)
