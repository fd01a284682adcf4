"""The training loop shared by the trajectory, cloning and closed-loop modes (``ett train``).

One implementation of what every mode needs around its own optimisation step: the spec
hash that ties a checkpoint to its case and training block, the append-only history
journal (a checkpoint costs O(rows since the last one)), resuming (missing checkpoint,
foreign checkpoint, older checkpoints with the history inside), the epoch loop with its
progress bar, divergence (one error type, :class:`~ettcli.errors.TrainingDiverged`),
periodic checkpoints, a checkpoint of the last completed epoch on interrupt, and the
outputs (weights, CSV log, JSON summary).

Error locations are neutral (``resume``, ``training.learning_rate``); the CLI maps
``resume`` to its flag.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError, TrainingDiverged
from ..jsonout import dumps
from ..model.networks import layers_from_heyoka, network_attrs, save_weights
from ..progress import bar
from ..version import __version__

__all__ = ["HistoryJournal", "checkpoint_tie", "spec_hash", "resume_from", "run_epochs", "outputs_together",
           "write_outputs", "write_summary",
           "check_finite_parameters", "rhs_uses_parameters"]

log = logging.getLogger("ett")


def spec_hash(case_sha256: str, spec, *extra: str) -> str:
    """The hash a checkpoint carries: the case text's and the training block's (a checkpoint of
    another case or block is refused on resume), and ``extra`` strings (a format's version)."""
    return hashlib.sha256(json.dumps([case_sha256, spec.model_dump(mode="json"), *extra],
                                     sort_keys=True).encode()).hexdigest()


def checkpoint_tie(case_sha256: str, spec, data_sha256: str, *extra: str) -> dict:
    """What a checkpoint records of the run it belongs to, and :func:`resume_from` compares:
    the spec hash, the training data file's SHA-256 (a resume on rewritten data trained its
    first epochs on the old data and recorded the new file's hash; a review), and the epochs."""
    return {"spec_hash": spec_hash(case_sha256, spec, *extra), "data_sha256": data_sha256, "epochs": int(spec.epochs)}


class HistoryJournal:
    """The training history of a checkpoint, kept append-only beside it (``<checkpoint>.history``).

    Rows are ``[epoch, loss, validation_loss, seconds]`` as raw little-endian float64. A
    checkpoint records how many rows it covers; :meth:`sync` appends only the rows since the
    last checkpoint, so a checkpoint costs O(rows since the last one) instead of rewriting the
    whole history (which made every checkpoint, and so the run, slower as it went on). The
    journal is appended *before* the checkpoint is replaced, so a crash between the two leaves
    extra rows, which :meth:`load` drops.
    """

    WIDTH = 4

    def __init__(self, checkpoint: Path):
        self.path = checkpoint.with_name(checkpoint.name + ".history")
        self.written = 0

    def reset(self) -> None:
        """Start an empty journal (a fresh run)."""
        self.path.unlink(missing_ok=True)
        self.written = 0

    def sync(self, history: list, n: int) -> None:
        """Make the journal hold exactly the first ``n`` rows of ``history`` (appending the new ones)."""
        if n > self.written:
            rows = np.asarray(history[self.written:n], dtype="<f8").reshape(-1, self.WIDTH)
            self.path.parent.mkdir(parents=True, exist_ok=True)  # as the checkpoint's atomic write does
            with self.path.open("ab") as fh:
                fh.write(rows.tobytes())
            self.written = n

    def load(self, n: int, where: str) -> list:
        """The first ``n`` rows (epochs as ints); the journal is cut back to them."""
        try:
            data = np.fromfile(self.path, dtype="<f8") if n else np.zeros(0)
        except OSError as exc:
            raise InputError(where, f"the checkpoint's history {self.path} cannot be read ({exc.strerror or exc}); "
                                    "delete the checkpoint and run without `resume`") from None
        if data.size < n * self.WIDTH:
            raise InputError(where, f"the checkpoint's history {self.path} holds {data.size // self.WIDTH} of its "
                                    f"{n} epochs; delete the checkpoint and run without `resume`")
        with self.path.open("ab") as fh:
            fh.truncate(n * self.WIDTH * 8)
        self.written = n
        return [[int(r[0]), *map(float, r[1:])] for r in data[: n * self.WIDTH].reshape(n, self.WIDTH)]


def resume_from(ckpt: Path, load: Callable[[Path], dict], expected: dict, journal: HistoryJournal) -> tuple[dict, list]:
    """Load the checkpoint ``ckpt`` of an interrupted run: ``(state, history)``.

    ``load`` reads the mode's checkpoint format (raising :class:`InputError` at ``resume`` for
    a file it cannot read). Refused, each with its own message: no checkpoint, other training
    data, another number of epochs, another case or training block (``expected`` from
    :func:`checkpoint_tie`). The history comes from the journal (or, for an older ett's
    checkpoint, from inside it; the journal is then restarted).
    """
    if not ckpt.is_file():
        raise InputError("resume", f"no checkpoint {ckpt} to resume from; run without `resume`")
    state = load(ckpt)
    if not isinstance(state, dict):
        state = {}
    if state.get("data_sha256") not in (None, expected["data_sha256"]):
        label = expected.get("data_label", "the training data")  # closed-loop mode: the starting network
        raise InputError("resume", f"{label} changed since {ckpt} was written (its SHA-256 was "
                                   f"{str(state['data_sha256'])[:12]}..., now {expected['data_sha256'][:12]}...): its "
                                   "epochs trained from the old one; run without `resume`")
    if state.get("epochs") is not None and int(state["epochs"]) != expected["epochs"]:
        raise InputError("resume", f"{ckpt} is of a run of {int(state['epochs'])} epochs, this one asks for "
                                   f"{expected['epochs']} (training.epochs or its override): resume with "
                                   f"{int(state['epochs'])}, or run without `resume`")
    if state.get("spec_hash") != expected["spec_hash"]:
        raise InputError("resume", f"{ckpt} belongs to another case or training block; delete it or run without "
                                   "`resume`")
    if "history" in state:  # a checkpoint of an older ett, with the history inside
        history = [list(r) for r in state["history"]]
        journal.reset()
    else:
        history = journal.load(int(state["history_rows"]), "resume")
    return state, history


def rhs_uses_parameters(system, indices) -> bool:
    """Whether any right-hand side of ``system`` holds one of the heyoka parameters ``indices``
    (a network whose weights are not among them cannot be trained through the dynamics)."""
    import heyoka as hy

    wanted = {f"p{i}" for i in indices}
    return any(str(p) in wanted for e in system.rhs for p in hy.get_params(e))


def check_finite_parameters(values, epoch: int) -> None:
    """Raise :class:`TrainingDiverged` when an optimisation step produced non-finite parameters."""
    if not np.all(np.isfinite(values)):
        raise TrainingDiverged(f"training.learning_rate: the training diverged at epoch {epoch} (non-finite "
                               "parameters); lower learning_rate")


def run_epochs(*, label: str, epochs: int, start: int, history: list, epoch_step: Callable[[int], None],
               losses: Callable[[], tuple[float, float]], snapshot: Callable[[int], dict],
               save: Callable[[dict], None], checkpoint_every: int, progress=None, loss_name: str = "loss",
               checkpoint_path: Path | None = None) -> None:
    """The epoch loop of both training modes.

    For each epoch after ``start``: ``epoch_step(epoch)`` (the mode's optimisation over one
    pass of the data), then ``losses()`` (training, validation) appended to ``history`` as
    ``[epoch, loss, validation_loss, seconds]``; a non-finite training loss is
    :class:`TrainingDiverged`; every ``checkpoint_every`` epochs ``save(snapshot(epoch))``.
    ``seconds`` is the training time since epoch 0: a resumed run continues the clock from
    its last recorded epoch (the time the run stood interrupted is not counted). On Ctrl-C
    the snapshot of the last completed epoch is saved (so a resumed run continues
    exactly) and the interrupt re-raised.
    """
    # a resumed run's clock continues from its last recorded row (it restarted at 0 before,
    # so the log of a resumed 250-step run read 1,226 s at step 200 and 5.8 s at step 201)
    t_start = time.perf_counter() - (float(history[-1][3]) if start > 0 and history else 0.0)
    last = snapshot(start)
    try:
        with bar(progress, label, epochs) as advance:
            advance(start)
            for epoch in range(start + 1, epochs + 1):
                epoch_step(epoch)
                loss, val = losses()
                history.append([epoch, loss, val, time.perf_counter() - t_start])
                if not np.isfinite(loss):
                    raise TrainingDiverged(f"training.learning_rate: the training diverged at epoch {epoch} "
                                           f"({loss_name} {loss!r}); lower learning_rate")
                advance(1, f"{loss_name} {loss:.4g}")
                last = snapshot(epoch)
                if epoch % checkpoint_every == 0:
                    save(last)
                    log.debug("epoch %d: %s %.6g%s", epoch, loss_name, loss,
                              f" (validation {val:.6g})" if np.isfinite(val) else "")
    except KeyboardInterrupt:
        save(last)  # the last completed epoch: resumes exactly
        log.warning("interrupted: checkpoint saved in %s; continue it with `resume`", checkpoint_path)
        raise


def training_seconds(history: list, t_start: float) -> float:
    """The summary's training time: the log's last row (whose clock :func:`run_epochs`
    continues across a resume, so it is the whole run's), or the time since ``t_start`` when
    the log is empty."""
    return float(history[-1][3]) if history else time.perf_counter() - t_start


@contextlib.contextmanager
def outputs_together(paths, force: bool = True):
    """The weights, log, figure and summary written inside are committed together at the end
    (:func:`ettcli.atomic.transaction`), or none of them on an error or interrupt (a Ctrl-C while
    the figure rendered left the weights and log, and a rerun then needed `force`). The
    checkpoint and the running journal are not part of it: they are written as training goes,
    for `resume`. ``force``: they were checked writable when the run started."""
    from ..atomic import declare, is_declared, transaction

    for key in ("weights", "log", "figure", "summary", "pairs"):
        if paths.get(key) is not None and not is_declared(paths[key]):
            declare(paths[key], force, f"the training {key}")
    with transaction():
        yield


#: the summary's (and the weights' provenance's) fields that hold paths
PATH_FIELDS = ("weights", "log", "figure", "summary", "pairs_file", "init_weights", "data_file", "training_file",
               "labels_from")


def shown_path(p) -> str:
    """``p`` as a training's summary and its weights' provenance record it: relative to the working
    directory when it lies under it (``-o results/net.h5`` was recorded as the machine's absolute
    path: no provenance, and a committed file then names the machine), else as it is."""
    path = Path(p)
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except (ValueError, OSError):
        return str(p)


def _shown_paths(result: dict) -> None:
    for k in PATH_FIELDS:
        if result.get(k) is not None:
            result[k] = shown_path(result[k])


def write_outputs(case, paths, net_spec, block_hy, history, result, data_path: Path | None = None) -> None:
    """The trained weights (when a network is trained) and the CSV training log, atomically;
    ``result`` (the summary) gets the provenance the weights carry: ett's version, the case's
    hash and the training data file with its SHA-256 (``data_path``)."""
    from ..model.networks import file_sha256

    result.update({"ettcli_version": __version__, "case_name": case.name, "case_sha256": case.sha256})
    if getattr(case, "training_file", None) is not None:  # the training block came from this file
        result.update({"training_file": str(case.training_file), "training_sha256": case.training_sha256})
    if data_path is not None:
        result.update({"data_file": str(data_path), "data_sha256": file_sha256(data_path)})
    _shown_paths(result)
    if net_spec is not None:
        layers = layers_from_heyoka(net_spec, block_hy)
        data_attrs = {k: result[k] for k in ("data_file", "data_sha256") if k in result}
        save_weights(paths["weights"], layers, attrs={
            "trained_by": f"ett train ({result['mode']})", "ettcli_version": __version__, "case_name": case.name,
            "case_sha256": case.sha256, "seed": result["seed"], "epochs": result["epochs"],
            "final_loss": float(result["final_loss"]), **data_attrs, **network_attrs(net_spec),
            # closed-loop mode: the network trained from, and the step kept
            **{k: result[k] for k in ("init_weights_sha256", "kept_step", "training_file", "training_sha256",
                                      "labels_case_sha256", "pairs_file") if k in result},
            # the kernels torch trained with (ettcli.torch_kernels): what cross-machine reproducibility needs
            **({"torch_kernels": json.dumps(result["torch_kernels"], sort_keys=True)} if "torch_kernels" in result
               else {})})
        result["weights"] = shown_path(paths["weights"])
    with atomic_path(paths["log"], force=True) as tmp:
        with tmp.open("w") as fh:
            fh.write("epoch,loss,validation_loss,seconds\n")
            for row in history:  # no validation set: validation_loss nan (numeric readers take it)
                fh.write(",".join(f"{v:.10g}" for v in row) + "\n")
    result["log"] = shown_path(paths["log"])


def write_summary(paths, result) -> None:
    """The JSON summary of a training run, atomically (paths as :func:`shown_path` shows them)."""
    _shown_paths(result)
    with atomic_path(paths["summary"], force=True) as tmp:
        tmp.write_text(dumps(result))
    result["summary"] = shown_path(paths["summary"])
