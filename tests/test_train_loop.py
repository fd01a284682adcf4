"""The training loop shared by trajectory and cloning modes (ettcli.training.loop): checkpoints,
interrupts, divergence as one error type, resuming; and both modes go through it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ettcli.errors import InputError, TrainingDiverged
from ettcli.training.loop import HistoryJournal, resume_from, run_epochs


def _loop(tmp_path, losses, epochs=6, start=0, every=2, interrupt_at=None):
    """Run the loop over scripted per-epoch losses; return (history, saved snapshots)."""
    history, saved, stepped = [], [], []

    def step(epoch):
        if epoch == interrupt_at:
            raise KeyboardInterrupt
        stepped.append(epoch)

    it = iter(losses)
    run_epochs(label="t", epochs=epochs, start=start, history=history, epoch_step=step,
               losses=lambda: (next(it), float("nan")), snapshot=lambda e: {"epoch": e, "history_rows": len(history)},
               save=saved.append, checkpoint_every=every, checkpoint_path=tmp_path / "c")
    return history, saved, stepped


def test_checkpoints_every_k_epochs_and_the_history(tmp_path):
    history, saved, stepped = _loop(tmp_path, [5.0, 4.0, 3.0, 2.0, 1.0, 0.5])
    assert stepped == [1, 2, 3, 4, 5, 6]
    assert [row[:2] for row in history] == [[1, 5.0], [2, 4.0], [3, 3.0], [4, 2.0], [5, 1.0], [6, 0.5]]
    assert all(math.isnan(row[2]) for row in history)  # no validation set
    assert saved == [{"epoch": 2, "history_rows": 2}, {"epoch": 4, "history_rows": 4}, {"epoch": 6, "history_rows": 6}]


def test_divergence_is_one_error_type_naming_the_epoch(tmp_path):
    """A non-finite loss stops the run: TrainingDiverged (a NumericalError, exit 3), naming the
    epoch and the setting to change; no checkpoint of the diverged state is written."""
    with pytest.raises(TrainingDiverged) as info:
        _loop(tmp_path, [1.0, 0.5, float("nan"), 0.1])
    assert info.value.exit_code == 3
    assert "epoch 3" in str(info.value) and "training.learning_rate" in str(info.value)


def test_an_interrupt_saves_the_last_completed_epoch(tmp_path):
    history, saved = [], []
    with pytest.raises(KeyboardInterrupt):
        run_epochs(label="t", epochs=10, start=0, history=history,
                   epoch_step=lambda e: (_ for _ in ()).throw(KeyboardInterrupt) if e == 4 else None,
                   losses=lambda: (1.0, 1.0), snapshot=lambda e: {"epoch": e, "history_rows": len(history)},
                   save=saved.append, checkpoint_every=100, checkpoint_path=tmp_path / "c")
    assert saved == [{"epoch": 3, "history_rows": 3}]


def test_a_resumed_loop_continues_from_its_epoch(tmp_path):
    history, saved, stepped = _loop(tmp_path, [2.0, 1.0], epochs=6, start=4)
    assert stepped == [5, 6] and [r[0] for r in history] == [5, 6]


def test_resume_refusals_name_the_neutral_option(tmp_path):
    """No checkpoint, a foreign checkpoint: InputError at 'resume' (the CLI shows --resume)."""
    from ettcli.cli.inputs import error_line

    j = HistoryJournal(tmp_path / "x.ckpt")
    tie = {"spec_hash": "h", "data_sha256": "d" * 64, "epochs": 6}
    with pytest.raises(InputError) as info:
        resume_from(tmp_path / "x.ckpt", lambda p: {}, tie, j)
    assert info.value.where == "resume" and "--" not in str(info.value)
    assert error_line(info.value).startswith("--resume: no checkpoint")
    (tmp_path / "x.ckpt").write_text("x")
    with pytest.raises(InputError, match="another case or training block"):
        resume_from(tmp_path / "x.ckpt", lambda p: {"spec_hash": "other"}, tie, j)
    # rewritten data: its epochs trained on the old data (a review: accepted, the new file's hash recorded)
    with pytest.raises(InputError, match="the training data changed since"):
        resume_from(tmp_path / "x.ckpt", lambda p: {**tie, "data_sha256": "e" * 64}, tie, j)
    # another number of epochs: said as such (it read 'belongs to another case or training block')
    with pytest.raises(InputError, match="is of a run of 6 epochs, this one asks for 8"):
        resume_from(tmp_path / "x.ckpt", lambda p: tie, {**tie, "epochs": 8}, j)
    state, history = resume_from(tmp_path / "x.ckpt", lambda p: {"spec_hash": "h", "history": np.ones((2, 4))}, tie, j)
    assert history == [[1.0] * 4] * 2  # an older ett's checkpoint: the history inside it


def test_trajectory_mode_divergence_is_training_diverged(tmp_path):
    """A learning rate far too large: the trajectory mode stops with TrainingDiverged (from the
    parameters, or from the integration of the diverged model: the same type)."""
    from test_train import fit_case

    from ettcli import load_case
    from ettcli.training.train import train

    with pytest.raises(TrainingDiverged):
        train(load_case(fit_case(tmp_path, learning_rate=1e8, epochs=5, gradient="forward")), force=True)
