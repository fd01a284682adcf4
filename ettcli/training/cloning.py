"""Behavioural cloning of a network from (input -> output) pairs, with torch.

The network is the torch twin of the case's (:class:`~ettcli.training.torchnet.TorchNetwork`: the
same SIREN convention and input normalisation), initialised as the paper's Methods say
(:func:`~ettcli.model.networks.siren_init`) and trained with Adam on the mean squared error in
float32 (the weights are written in float64). The input normalisation must be in the case
(``input_bounds``, the [min, max] of each input over the training set): it is part of the
network's structure; if it is missing ett says which bounds the data span.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from ..figures import cloning_fit
from ..model.networks import file_sha256, heyoka_parameters, siren_init
from .data import load_cloning
from ..torch_kernels import pin_torch_kernels, torch_kernels
from .torch_run import one_torch_thread, read_torch_checkpoint, restore_torch_state, torch_state
from .loop import (HistoryJournal, checkpoint_tie, outputs_together, resume_from, run_epochs, training_seconds,
                   write_outputs, write_summary)

log = logging.getLogger("ett")


#: Cloning data that reach beyond a network's input_bounds by more than this fraction of the
#: bounds' half-width are warned about (the inputs are normalised over the bounds, so the network
#: is then trained where its normalisation did not expect data: a review's [-5, 5] against
#: bounds [0, 0.5] were inputs at -21..19 and trained without a word).
OUTSIDE_BOUNDS = 0.05


def validation_split(rng, n: int, fraction: float, groups=None):
    """(validation, training) row indices: a random ``fraction`` of the rows, or with ``groups``
    a random ``fraction`` of the groups (whole arcs held out: the validation error is then that
    on arcs the network never saw, not on neighbours of training points)."""
    if groups is None:
        perm = rng.permutation(n)
        n_val = int(round(fraction * n))
        if fraction > 0 and n_val == 0 and n >= 2:  # a validation fraction asked for holds out at least one row
            n_val = 1
        return perm[:n_val], perm[n_val:]
    ids = np.unique(groups)
    k = int(round(fraction * len(ids)))
    if fraction > 0 and k == 0 and len(ids) >= 2:  # 0.2 of 2 groups rounded to none, silently (a review)
        k = 1
    held = rng.permutation(ids)[:k]
    mask = np.isin(groups, held)
    return np.flatnonzero(mask), rng.permutation(np.flatnonzero(~mask))


def cloning_pairs(case, spec, data, progress=None):
    """The (inputs, outputs, groups) pairs of ``training.data`` (made first by its generator when
    the file is missing), columns by the network's input names; refused without the network's
    ``input_bounds``, and a warning for data reaching beyond them."""
    net = case.model.networks[spec.network]
    if data.generator is not None:  # generated pairs (any generator kind): made first when the file is missing
        from ..generators.dispatch import check_network_columns, ensure_generated

        check_network_columns(case, data.generator, spec.network, case.at("training.data.generator"))
        ensure_generated(case, data, case.at("training.data"), progress, network=spec.network)
    X, Y, groups = load_cloning(case.resolve(data.file), data, len(net.inputs), net.outputs, case.at("training.data"),
                                with_groups=True, inputs=list(net.inputs),
                                inputs_where=case.at(f"networks.{spec.network}.inputs"))
    lo, hi = X.min(axis=0), X.max(axis=0)
    if net.input_bounds is None:
        bounds = ", ".join(f"[{a:.6g}, {b:.6g}]" for a, b in zip(lo, hi))
        raise InputError(case.at(f"networks.{spec.network}.input_bounds"),
                         f"missing: the paper normalises each input's training range to [-1, 1]; the data span "
                         f"input_bounds: [{bounds}]")
    b_lo, b_hi = np.array(net.input_bounds, dtype=np.float64).T
    half = 0.5 * (b_hi - b_lo)
    reach = np.maximum((b_lo - lo) / half, (hi - b_hi) / half)  # beyond the bounds, in units of the half-width
    for i in np.flatnonzero(reach > OUTSIDE_BOUNDS):  # the network sees such inputs far outside [-1, 1]
        log.warning("%s: the data's %s spans [%.6g, %.6g], beyond input_bounds [%.6g, %.6g] (normalised to [%.3g, "
                    "%.3g] instead of [-1, 1]); set input_bounds to the data's range", case.at("training.data"),
                    net.inputs[i], lo[i], hi[i], b_lo[i], b_hi[i], (lo[i] - b_lo[i]) / half[i] - 1,
                    (hi[i] - b_lo[i]) / half[i] - 1)
    return X, Y, groups


def adam_epoch(model, opt, sched, Xt, Yt, rows, batch: int, rng) -> None:
    """One epoch of Adam on the mean squared error of ``model`` on (``Xt``, ``Yt``): ``rows`` (an
    index array, or a count) in a permutation drawn from ``rng``, in minibatches of ``batch``,
    then one step of the learning-rate schedule ``sched``."""
    import torch

    order = torch.as_tensor(rng.permutation(rows))
    for s in range(0, len(order), batch):
        sel = order[s : s + batch]
        opt.zero_grad()
        loss = torch.mean((model(Xt[sel]) - Yt[sel]) ** 2)
        loss.backward()
        opt.step()
    sched.step()


def train_cloning(case, spec, paths, *, force: bool, resume: bool, progress) -> dict:
    """Cloning mode: the torch twin of the case's network, Adam on the mean squared error
    (on one torch thread: see :func:`one_torch_thread`; with torch's CPU kernels pinned before
    torch is imported: see :mod:`ettcli.torch_kernels`)."""
    pin_torch_kernels()
    with one_torch_thread():
        return _train_cloning(case, spec, paths, force=force, resume=resume, progress=progress)


def _train_cloning(case, spec, paths, *, force: bool, resume: bool, progress) -> dict:
    import torch

    from .torchnet import TorchNetwork  # imports torch: only when cloning

    c = case.model
    net = c.networks[spec.network]
    data = spec.data_model(case.at("training"))
    X, Y, groups = cloning_pairs(case, spec, data, progress)
    lo, hi = X.min(axis=0), X.max(axis=0)
    seed = case.settings.seed if spec.seed is None else spec.seed
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    val, tr = validation_split(rng, len(X), spec.validation_fraction, groups)
    if len(tr) == 0:
        raise InputError(case.at("training.validation_fraction"), "leaves no training sample; lower it")
    if groups is not None and spec.validation_fraction > 0:  # one group held out nothing, silently (a review)
        n_groups, n_held = len(np.unique(groups)), len(np.unique(groups[val]))
        if n_held == 0:
            raise InputError(case.at("training.validation_fraction"),
                             f"{spec.validation_fraction} holds out no group: the data have {n_groups} group(s) "
                             f"({case.at('training.data.groups')}); give data with more groups, or set "
                             "validation_fraction: 0 to train on every row")
        if abs(n_held / n_groups - spec.validation_fraction) > 0.1:
            log.warning("%s: holds out %d of %d groups (%.0f%% of them, not %.0f%%): whole groups are held out",
                        case.at("training.validation_fraction"), n_held, n_groups, 100 * n_held / n_groups,
                        100 * spec.validation_fraction)
    layers = siren_init(net, rng)
    W, b = layers[-1]
    layers[-1] = (W * spec.init_scale, b * spec.init_scale)
    model = TorchNetwork(net, layers, dtype=torch.float32)
    opt = torch.optim.Adam(model.parameters(), lr=spec.learning_rate)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=spec.lr_decay)
    Xt = torch.tensor(X, dtype=torch.float32)
    Yt = torch.tensor(Y, dtype=torch.float32)
    history: list = []
    start = 0
    expected = checkpoint_tie(case.sha256, spec, file_sha256(case.resolve(data.file)))
    ckpt = paths["checkpoint"].with_suffix(".pt")
    journal = HistoryJournal(ckpt)
    if not resume:
        journal.reset()
    else:
        st, history = resume_from(ckpt, read_torch_checkpoint, expected, journal)
        start = restore_torch_state(st, model, opt, sched, rng)

    def snapshot(epoch):
        """Everything a resumed run needs, as of the end of ``epoch``. The history is append-only:
        its length stands for it (deep-copying it every epoch made each epoch slower than the last)."""
        return torch_state(epoch, model, opt, sched, rng, history_rows=len(history), **expected)

    def checkpoint(state):
        journal.sync(history, state["history_rows"])  # first the rows, then the checkpoint naming them
        with atomic_path(ckpt, force=True) as tmp:
            torch.save(state, tmp)

    def mse(sel):
        if len(sel) == 0:
            return float("nan")
        with torch.no_grad():
            return float(torch.mean((model(Xt[sel]) - Yt[sel]) ** 2))

    bs = min(spec.batch_size, len(tr))

    def epoch_step(epoch):
        adam_epoch(model, opt, sched, Xt, Yt, tr, bs, rng)

    t0 = time.perf_counter()
    run_epochs(label="cloning", epochs=spec.epochs, start=start, history=history, epoch_step=epoch_step,
               losses=lambda: (mse(tr), mse(val)), snapshot=snapshot, save=checkpoint,
               checkpoint_every=spec.checkpoint_every, progress=progress, loss_name="mse", checkpoint_path=ckpt)
    layers = model.get_layers()
    result = {"mode": "cloning", "epochs": spec.epochs, "seed": seed, "samples": int(len(tr)),
              "validation_samples": int(len(val)), "final_loss": history[-1][1], "final_validation_loss": history[-1][2],
              "seconds": training_seconds(history, t0),
              "data_input_range": [lo.tolist(), hi.tolist()],
              "torch_kernels": torch_kernels()}
    if groups is not None:  # which groups (arcs) were held out, for closed-loop checks on unseen arcs
        result["validation_groups"] = sorted(int(g) for g in np.unique(groups[val]))
    with outputs_together(paths):
        write_outputs(case, paths, net, heyoka_parameters(net, layers), history, result,
                      data_path=case.resolve(data.file))
        sel = val if len(val) else tr[: min(len(tr), 20000)]
        with torch.no_grad():
            pred = model(Xt[sel]).double().numpy()
        result["figure"] = cloning_fit(Y[sel], pred, history, paths["figure"], c.name)
        write_summary(paths, result)
    if ckpt.is_file():
        ckpt.unlink()
    journal.reset()
    return result
