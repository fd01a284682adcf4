"""The integrator cache runs no code from a place an input chooses, and unpickles only what it wrote.

Every test uses its own key file under ``tmp_path`` (never the user's) and its own cache
directory. The "attack" pickles below create a marker file when unpickled (``__reduce__``
returning ``open(marker, 'w')``): the marker's absence proves nothing was unpickled.
"""

from __future__ import annotations

import logging
import os
import pickle
import stat

import pytest
import yaml

from cli_harness import assert_bad_input, run
from conftest import harmonic
from ettcli import build_system, expand, load_case
from ettcli.engine.cache import KEY_BYTES, MAGIC, IntegratorCache, clear_memory, default_key_file, seal


class Evil:
    """Unpickling this creates ``marker``: a stand-in for arbitrary code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def ett_log():
    """The warnings the 'ett' logger emits during a test (it does not propagate to the root)."""
    records: list[logging.LogRecord] = []

    class H(logging.Handler):
        def emit(self, record):
            records.append(record)

    h = H(level=logging.WARNING)
    lg = logging.getLogger("ett")
    lg.addHandler(h)
    old = lg.level
    lg.setLevel(logging.WARNING)
    yield records
    lg.removeHandler(h)
    lg.setLevel(old)


def _cache(tmp_path, **kw):
    return IntegratorCache(tmp_path / "cache", key_file=tmp_path / "config" / "cache.key", **kw)


def _build_counter():
    calls = []

    def build():
        calls.append(1)
        return {"integrator": "stand-in", "n": len(calls)}

    return build, calls


def test_a_valid_entry_round_trips_and_the_key_and_directory_are_private(tmp_path):
    c = _cache(tmp_path)
    build, calls = _build_counter()
    clear_memory()
    obj, src = c.get("k1", build)
    assert src == "built" and calls == [1]
    key = tmp_path / "config" / "cache.key"
    assert stat.S_IMODE(key.stat().st_mode) == 0o600 and key.stat().st_size == KEY_BYTES
    assert stat.S_IMODE((tmp_path / "cache").stat().st_mode) == 0o700
    assert not any(p.name.endswith(".key") for p in (tmp_path / "cache").iterdir())  # the key is not in the cache
    blob = (tmp_path / "cache" / "k1.pickle").read_bytes()
    assert blob == seal(key.read_bytes(), "k1", pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
    clear_memory()
    obj2, src2 = _cache(tmp_path).get("k1", build)  # a new process, same key file
    assert src2 == "disk" and obj2 == obj and calls == [1]


def test_the_default_key_lives_outside_the_cache_directory(monkeypatch, tmp_path):
    monkeypatch.delenv("ETT_CACHE_KEY_FILE", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg-config"))
    assert default_key_file() == tmp_path / "xdg-config" / "ett" / "cache.key"
    monkeypatch.setenv("ETT_CACHE_KEY_FILE", str(tmp_path / "elsewhere.key"))
    assert default_key_file() == tmp_path / "elsewhere.key"


@pytest.mark.parametrize("forge", ["plain pickle", "forged header", "other key"])
def test_a_crafted_entry_is_not_unpickled_and_is_rebuilt(tmp_path, ett_log, forge):
    marker = tmp_path / "PWNED"
    evil = pickle.dumps(Evil(marker))
    c = _cache(tmp_path)
    build, calls = _build_counter()
    clear_memory()
    c.get("k1", build)  # creates the key and a genuine entry
    entry = tmp_path / "cache" / "k1.pickle"
    if forge == "plain pickle":  # what older ett wrote, or an attacker's file
        entry.write_bytes(evil)
    elif forge == "forged header":
        entry.write_bytes(MAGIC + os.urandom(32) + evil)
    else:  # sealed correctly, but with a key that is not this user's
        entry.write_bytes(seal(os.urandom(KEY_BYTES), "k1", evil))
    clear_memory()
    obj, src = _cache(tmp_path).get("k1", build)
    assert not marker.exists(), "the crafted pickle was executed"
    assert src == "built" and calls == [1, 1] and obj["n"] == 2
    assert any("authentication code" in r.getMessage() and str(entry) in r.getMessage() for r in ett_log)
    clear_memory()  # the rebuilt entry overwrote the crafted one and verifies
    assert _cache(tmp_path).get("k1", build)[1] == "disk" and calls == [1, 1]


@pytest.mark.parametrize("damage", ["flip a payload byte", "flip a MAC byte", "truncate", "rename"])
def test_a_tampered_entry_fails_the_mac(tmp_path, ett_log, damage, monkeypatch):
    c = _cache(tmp_path)
    build, calls = _build_counter()
    clear_memory()
    c.get("k1", build)
    entry = tmp_path / "cache" / "k1.pickle"
    blob = bytearray(entry.read_bytes())
    target = "k1"
    if damage == "flip a payload byte":
        blob[-3] ^= 0x01
    elif damage == "flip a MAC byte":
        blob[len(MAGIC) + 5] ^= 0x80
    elif damage == "truncate":
        blob = blob[: len(MAGIC) + 20]
    else:  # a valid entry of one structure moved under another structure's name
        target = "k2"
    (tmp_path / "cache" / f"{target}.pickle").write_bytes(bytes(blob))
    loads = []
    real = pickle.loads
    monkeypatch.setattr(pickle, "loads", lambda *a, **k: loads.append(1) or real(*a, **k))
    clear_memory()
    _, src = _cache(tmp_path).get(target, build)
    assert src == "built" and loads == []  # rejected before unpickling
    assert sum("authentication code" in r.getMessage() for r in ett_log) == 1


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660], ids=["0640", "0604", "0660"])
def test_a_key_others_can_read_disables_the_disk_cache(tmp_path, ett_log, mode):
    key = tmp_path / "config" / "cache.key"
    key.parent.mkdir()
    key.write_bytes(os.urandom(KEY_BYTES))
    os.chmod(key, mode)
    before = key.read_bytes()
    build, calls = _build_counter()
    clear_memory()
    _, src = _cache(tmp_path).get("k1", build)
    assert src == "built"
    assert not (tmp_path / "cache").exists()  # nothing written
    msgs = [r.getMessage() for r in ett_log]
    assert len(msgs) == 1 and "refusing the cache key" in msgs[0] and "chmod 600" in msgs[0], msgs
    assert key.read_bytes() == before and stat.S_IMODE(key.stat().st_mode) == mode  # left as it was


def test_a_foreign_or_malformed_key_disables_the_disk_cache(tmp_path, ett_log):
    key = tmp_path / "config" / "cache.key"
    key.parent.mkdir()
    key.write_bytes(b"short")
    os.chmod(key, 0o600)
    clear_memory()
    assert _cache(tmp_path).get("k1", _build_counter()[0])[1] == "built"
    assert not (tmp_path / "cache").exists()
    assert "not a 32-byte key" in ett_log[-1].getMessage()
    if os.geteuid() == 0:  # only root can give a file away; elsewhere the owner check is still exercised below
        key.write_bytes(os.urandom(KEY_BYTES))
        os.chown(key, 12345, 12345)
        clear_memory()
        assert _cache(tmp_path).get("k1", _build_counter()[0])[1] == "built"
        assert "belongs to uid 12345" in ett_log[-1].getMessage()
        assert not (tmp_path / "cache").exists()


def test_a_real_integrator_entry_crafted_on_disk_is_not_run(write_case, tmp_path, ett_log):
    """End to end with heyoka integrators: every entry replaced by an attack pickle."""
    marker = tmp_path / "PWNED"
    cache = IntegratorCache(tmp_path / "cache")  # the suite's temporary key (conftest)
    case = load_case(write_case(harmonic()))
    clear_memory()
    a = expand(build_system(case), cache)
    entries = sorted((tmp_path / "cache").glob("*.pickle"))
    assert entries
    for f in entries:
        f.write_bytes(pickle.dumps(Evil(marker)))
    clear_memory()
    b = expand(build_system(case), cache)
    assert not marker.exists()
    assert b.attrs["integrator_source"] == "built"
    assert (a.coefficients == b.coefficients).all()
    clear_memory()
    assert expand(build_system(case), cache).attrs["integrator_source"] == "disk"  # rebuilt entries verify


def test_a_case_cannot_choose_the_cache_directory(write_case, tmp_path):
    marker = tmp_path / "PWNED"
    evil_dir = tmp_path / "evil"
    evil_dir.mkdir()
    clear_memory()
    # a poisoned directory with entries under every name ett could look up is never even listed
    for name in ("a", "b"):
        (evil_dir / f"{name}.pickle").write_bytes(pickle.dumps(Evil(marker)))
    out = tmp_path / "out.h5"
    for value in (str(evil_dir), "evil", "~/x"):
        p = write_case(harmonic(settings={"cache": {"directory": value}}))
        assert_bad_input(["expand", p, "-o", out], 2,
                         ["settings.cache.directory", repr(value), "--cache-dir", "ETT_CACHE_DIR"], [out])
    assert not marker.exists()
    assert sorted(f.name for f in evil_dir.iterdir()) == ["a.pickle", "b.pickle"]
    # `enabled` stays a setting, and an explicit null directory is the default
    p = write_case(harmonic(settings={"cache": {"enabled": False, "directory": None}}))
    assert load_case(p).settings.cache.enabled is False


def test_the_cli_uses_the_flag_directory_and_verifies_it(write_case, tmp_path):
    marker = tmp_path / "PWNED"
    p = write_case(harmonic())
    d = tmp_path / "flagcache"
    clear_memory()
    r = run("expand", p, "-o", tmp_path / "a.h5", "--cache-dir", d, "-q")
    assert r.exit_code == 0, r.output
    entries = list(d.glob("*.pickle"))
    assert entries and all(f.read_bytes().startswith(MAGIC) for f in entries)
    for f in entries:
        f.write_bytes(pickle.dumps(Evil(marker)))
    clear_memory()
    r = run("expand", p, "-o", tmp_path / "b.h5", "--cache-dir", d)
    assert r.exit_code == 0, r.output
    assert not marker.exists()
    assert "authentication code" in r.stderr and "Traceback" not in r.output


def test_a_crafted_cloning_checkpoint_is_not_unpickled(tmp_path):
    """`ett train --resume` reads the checkpoint beside the case's weights as data only."""
    import h5py
    import numpy as np
    import torch

    marker = tmp_path / "PWNED"
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(64, 2))
    with h5py.File(tmp_path / "bc.h5", "w") as f:
        f["inputs"], f["outputs"] = X, np.tanh(X[:, :1])
    case = {"name": "clone", "state": ["x", "v"], "parameters": {},
            "networks": {"u": {"inputs": ["x", "v"], "hidden": [4], "outputs": 1, "activation": "tanh",
                               "input_bounds": [[-1, 1], [-1, 1]], "weights": "u.h5"}},
            "dynamics": {"x": "v", "v": "u[0]"}, "initial_state": {"x": 0.5, "v": 0.0}, "event": {"time": 1.0},
            "expansion": {"variables": ["x"], "order": 1},
            "training": {"mode": "cloning", "data": {"file": "bc.h5"}, "epochs": 2, "batch_size": 16}}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    torch.save({"spec_hash": "x", "payload": Evil(marker)}, tmp_path / "u.h5.ckpt.pt")
    r = run("train", p, "--resume", "-q")
    assert not marker.exists()
    line = [l for l in r.stderr.splitlines() if l.startswith("ett: error")]
    assert r.exit_code == 2 and len(line) == 1 and "--resume" in line[0] and "not a checkpoint" in line[0], r.output
    assert not (tmp_path / "u.h5").exists()


def test_an_ett_file_from_a_case_that_named_a_cache_directory_still_propagates(write_case, tmp_path):
    """Older ett embedded such cases in its files; reading a file uses no cache, so it is no error."""
    from ettcli.io.ettfile import write_ett

    case = load_case(write_case(harmonic()))
    m = expand(build_system(case), IntegratorCache(enabled=False))
    text = yaml.safe_dump({**harmonic(), "settings": {"cache": {"directory": "/somewhere"}}})
    write_ett(m, str(tmp_path / "old.h5"), extra={"case/yaml": text})
    r = run("propagate", tmp_path / "old.h5", "-u", write_case({"x": {"distribution": "normal", "std": 0.01}},
                                                               "unc.yaml"), "-q", "--json")
    assert r.exit_code == 0, r.output
