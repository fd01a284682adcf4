"""Cloning's weights do not depend on the CPU's choice of torch kernels (ettcli/torch_kernels.py).

Another machine cannot be had in a test, so these check the mechanism on this one: the two
kernel choices that depend on the CPU (ATen's capability, MKL's code path) each change the
weights of a short cloning run when forced otherwise, `ett train` pins both before torch is
imported (its weights are those of a process started with the pins in its environment), and the
weights and the summary record what was in use."""

import json
import os
import subprocess
import sys

import h5py
import pytest

from conftest import tanh_cloning_case
from ettcli import torch_kernels as K


def _train(case, **env):
    """`ett train` in a fresh process whose environment has only ``env`` of the pinned variables;
    returns (the weights' bytes, the summary's torch_kernels, the weights file's record)."""
    e = {k: v for k, v in os.environ.items() if k not in K.PINS}
    e.update(env)
    r = subprocess.run([sys.executable, "-m", "ettcli", "train", str(case), "--force", "-q"], env=e,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    weights = case.parent / "u.h5"
    with h5py.File(weights) as f:
        blob = b"".join(f[k][()].tobytes() for k in sorted(f.keys()))
        attr = json.loads(f.attrs["torch_kernels"])
    summary = json.loads((case.parent / "u.h5.train.json").read_text())["torch_kernels"]
    return blob, summary, attr


def test_ett_train_pins_the_kernels_that_change_the_weights(tmp_path):
    with open("/proc/cpuinfo") if os.path.exists("/proc/cpuinfo") else open(os.devnull) as fh:
        if " avx2" not in fh.read():
            pytest.skip("the pinned capability is AVX2; this CPU has not got it")
    case = tanh_cloning_case(tmp_path, epochs=3, batch_size=256)
    pinned, summary, attr = _train(case)  # nothing in the environment: ett sets the pins
    assert summary == attr
    assert summary["torch_cpu_capability"] == "AVX2", summary
    assert {k: summary[k] for k in K.PINS} == K.PINS and summary["mkl"] in (True, False), summary
    # the same bytes as a process that had the pins in its environment from its start
    assert _train(case, **K.PINS)[0] == pinned
    # and each pin matters: forced to the other choice, the weights change (which is why a
    # machine with other kernels would train other weights without them); recorded as such
    default_aten, s, _ = _train(case, ATEN_CPU_CAPABILITY="default")
    assert s["torch_cpu_capability"] == "DEFAULT" and s["ATEN_CPU_CAPABILITY"] == "default"
    assert default_aten != pinned
    if summary["mkl"]:  # a torch without MKL ignores MKL_CBWR
        auto_mkl, s, _ = _train(case, MKL_CBWR="AUTO")
        assert s["MKL_CBWR"] == "AUTO" and s["torch_cpu_capability"] == "AVX2"
        assert auto_mkl != pinned


def test_pinning_after_torch_is_imported_says_so_once(monkeypatch, caplog):
    import torch  # noqa: F401  (the situation: torch already imported, no earlier pin in this process)

    for k in K.PINS:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setattr(K, "_warned", False)
    monkeypatch.setattr(K, "_pinned_before_import", False)
    with caplog.at_level("WARNING", logger="ett"):
        assert K.pin_torch_kernels() is False
        assert K.pin_torch_kernels() is False
    warned = [r.getMessage() for r in caplog.records if "pin its CPU kernels" in r.getMessage()]
    assert len(warned) == 1 and "ATEN_CPU_CAPABILITY=avx2" in warned[0] and "MKL_CBWR=COMPATIBLE" in warned[0]
    for k in K.PINS:  # nothing set behind torch's back (ett cannot know whether torch has read it)
        assert k not in os.environ
    for k, v in K.PINS.items():  # torch and MKL read these case and all: "compatible" is not MKL's
        monkeypatch.setenv(k, v.swapcase())
    assert K.pin_torch_kernels() is False
    for k, v in K.PINS.items():
        monkeypatch.setenv(k, v)
    assert K.pin_torch_kernels() is True  # the environment had them before torch: pinned


def test_a_users_own_value_set_before_torch_is_kept_and_not_warned_about_later(monkeypatch, caplog):
    """The first call (before torch's import) leaves the user's explicit choice; a later call in the
    same process (``--resume`` reads the checkpoint after torch is imported) is not a late import."""
    import torch  # noqa: F401

    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "default")
    monkeypatch.delenv("MKL_CBWR", raising=False)
    monkeypatch.setattr(K, "_warned", False)
    monkeypatch.setattr(K, "_pinned_before_import", True)  # as the conftest's call before any import left it
    with caplog.at_level("WARNING", logger="ett"):
        assert K.pin_torch_kernels() is True
    assert not [r for r in caplog.records if "pin its CPU kernels" in r.getMessage()]
    assert os.environ["ATEN_CPU_CAPABILITY"] == "default"
