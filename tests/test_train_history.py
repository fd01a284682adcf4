"""The training history is journalled append-only, so an epoch costs the same at epoch 20,000
as at epoch 1, and an interrupted run resumes to the same weights, log and summary."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml

from ettcli import load_case
from ettcli.errors import InputError
from ettcli.training.train import HistoryJournal, train
from test_train import fit_case


def _log_without_seconds(path):
    rows = [l.split(",") for l in path.read_text().splitlines()]
    assert rows[0] == ["epoch", "loss", "validation_loss", "seconds"]
    return [r[:3] for r in rows]


def test_the_journal_appends_only_new_rows_and_resumes_exactly(tmp_path):
    j = HistoryJournal(tmp_path / "weights" / "x.ckpt.h5")  # a directory the first checkpoint creates
    hist = [[e, 1.0 / e, float("nan"), 0.1 * e] for e in range(1, 8)]
    j.sync(hist, 3)
    assert j.path.stat().st_size == 3 * 4 * 8
    j.sync(hist, 7)  # appends 4 rows, does not rewrite the first 3
    assert j.path.stat().st_size == 7 * 4 * 8
    j2 = HistoryJournal(tmp_path / "weights" / "x.ckpt.h5")
    got = j2.load(5, "--resume")  # a checkpoint naming 5 rows: the 2 later ones (a crash) are dropped
    assert j2.path.stat().st_size == 5 * 4 * 8
    assert [r[0] for r in got] == [1, 2, 3, 4, 5] and all(isinstance(r[0], int) for r in got)
    np.testing.assert_array_equal(np.array(got, dtype=float), np.array(hist[:5], dtype=float))  # bit for bit, NaN too
    with pytest.raises(InputError, match="holds 5 of its 6 epochs"):
        HistoryJournal(tmp_path / "weights" / "x.ckpt.h5").load(6, "--resume")


def test_a_checkpoint_does_not_grow_with_the_history(tmp_path):
    """The checkpoint names a row count; the rows sit once in the journal (32 bytes per epoch)."""
    p = fit_case(tmp_path, epochs=40, checkpoint_every=10, batch_size=7)
    import ettcli.training.train as T

    sizes, seen = [], []
    orig = T._save_checkpoint

    def spy(path, payload):
        orig(path, payload)
        sizes.append(path.stat().st_size)
        seen.append((payload["history_rows"], HistoryJournal(path).path.stat().st_size))
        assert "history" not in payload

    T._save_checkpoint = spy
    try:
        train(load_case(p), force=True)
    finally:
        T._save_checkpoint = orig
    assert seen == [(10, 320), (20, 640), (30, 960), (40, 1280)]
    assert max(sizes) - min(sizes) < 64, sizes  # the same datasets every time (HDF5 metadata may jitter)
    assert not (tmp_path / "fit.parameters.ckpt.h5.history").exists()  # removed with the checkpoint


def test_an_interrupted_trajectory_run_resumes_to_the_same_log_and_summary(tmp_path, monkeypatch):
    import ettcli.training.sensitivities as S

    p = fit_case(tmp_path, epochs=20, checkpoint_every=5, batch_size=7)
    ref = train(load_case(p), force=True)
    ref_log = _log_without_seconds(tmp_path / "fit.parameters.log.csv")
    calls = {"n": 0}
    orig = S.ForwardSensitivity.value_and_grad

    def flaky(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 5 * 12 + 2:  # during epoch 13: the interrupt checkpoints epoch 12, mid-interval
            raise KeyboardInterrupt
        return orig(self, *a, **k)

    monkeypatch.setattr(S.ForwardSensitivity, "value_and_grad", flaky)
    with pytest.raises(KeyboardInterrupt):
        train(load_case(p), force=True)
    monkeypatch.setattr(S.ForwardSensitivity, "value_and_grad", orig)
    with h5py.File(tmp_path / "fit.parameters.ckpt.h5") as f:
        assert int(f["history_rows"][()]) == 12 and "history" not in f.attrs
    res = train(load_case(p), force=True, resume=True)
    assert _log_without_seconds(tmp_path / "fit.parameters.log.csv") == ref_log
    seconds = np.loadtxt(tmp_path / "fit.parameters.log.csv", delimiter=",", skiprows=1)[:, 3]
    assert np.all(np.diff(seconds) > 0), seconds  # the clock continues across the resume (epoch 12 -> 13)
    assert res["parameters"] == ref["parameters"] and res["final_loss"] == ref["final_loss"]
    summary = json.loads((tmp_path / "fit.parameters.train.json").read_text())
    assert summary["final_loss"] == ref["final_loss"] and summary["epochs"] == 20
    assert summary["seconds"] == pytest.approx(seconds[-1], rel=1e-8)  # the whole training, not the resumed part (the log prints 10 digits)


def test_an_interrupted_cloning_run_resumes_to_the_same_weights_and_log(tmp_path, monkeypatch):
    from conftest import interrupt_adam

    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, size=(256, 2))
    with h5py.File(tmp_path / "bc.h5", "w") as f:
        f["inputs"], f["outputs"] = X, np.tanh(-1.5 * X[:, :1] - 0.8 * X[:, 1:])
    case = {"name": "clone", "state": ["x", "v"], "parameters": {},
            "networks": {"u": {"inputs": ["x", "v"], "hidden": [8], "outputs": 1, "activation": "tanh",
                               "input_bounds": [[-1, 1], [-1, 1]], "weights": "u.h5"}},
            "dynamics": {"x": "v", "v": "u[0]"}, "initial_state": {"x": 0.5, "v": 0.0}, "event": {"time": 1.0},
            "expansion": {"variables": ["x"], "order": 1},
            "training": {"mode": "cloning", "data": {"file": "bc.h5"}, "epochs": 12, "batch_size": 64,
                         "learning_rate": 3e-3, "validation_fraction": 0.25, "checkpoint_every": 4}}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    ref = train(load_case(p), force=True)
    with h5py.File(tmp_path / "u.h5") as f:
        ref_w = f["W0"][()]
    ref_log = _log_without_seconds(tmp_path / "u.h5.log.csv")
    restore = interrupt_adam(monkeypatch, 3 * 6 + 2)  # 3 steps per epoch: during epoch 7, after the epoch-4 checkpoint
    with pytest.raises(KeyboardInterrupt):
        train(load_case(p), force=True)
    restore()
    assert HistoryJournal(tmp_path / "u.h5.ckpt.pt").path.stat().st_size == 6 * 4 * 8
    res = train(load_case(p), force=True, resume=True)
    with h5py.File(tmp_path / "u.h5") as f:
        np.testing.assert_array_equal(f["W0"][()], ref_w)  # bit for bit
    assert _log_without_seconds(tmp_path / "u.h5.log.csv") == ref_log
    assert res["final_loss"] == ref["final_loss"]
    assert not (tmp_path / "u.h5.ckpt.pt").exists() and not (tmp_path / "u.h5.ckpt.pt.history").exists()
    # the summary keeps every field across the resume (a mis-edited line once dropped the data's range)
    summary = json.loads((tmp_path / "u.h5.train.json").read_text())
    np.testing.assert_allclose(summary["data_input_range"], [X.min(axis=0), X.max(axis=0)], rtol=0, atol=0)
    seconds = np.loadtxt(tmp_path / "u.h5.log.csv", delimiter=",", skiprows=1)[:, 3]
    assert np.all(np.diff(seconds) > 0) and summary["seconds"] == pytest.approx(seconds[-1], rel=1e-8)
