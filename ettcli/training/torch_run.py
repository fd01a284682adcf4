"""A torch training run's state: one intra-op thread while it runs, and its checkpoint (the
model, optimiser, schedule and both random generators) saved, read back as data only, and
restored. Shared by the torch modes (cloning, closed loop), which resume bit for bit from it."""

from __future__ import annotations

import contextlib
import copy

from ..errors import InputError


@contextlib.contextmanager
def one_torch_thread():
    """Torch's intra-op threads off while a torch mode trains, restored after.

    A G&CNET's layers are tiny (32 wide, batches of ~1,000): a step is microseconds of work per
    operation, and splitting it over OpenMP threads only adds synchronisation. On a loaded
    machine it is far worse: threads spin-waiting for a core held by another process made an
    epoch of the drone case (61k pairs, 2,788 parameters) 7.5 s with 2 threads against 0.27 s
    with 1, and an Adam step of the comet's 2,500-parameter SIREN at batch 256 82 ms against 3.8 ms
    (tests/test_train.py checks the loss history does not depend on the ambient count).
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def torch_state(epoch: int, model, opt, sched, rng, **extra) -> dict:
    """A torch mode's checkpoint as of the end of ``epoch``: the model, optimiser, schedule and both
    random generators (numpy's ``rng`` and torch's), with ``extra``, deep-copied."""
    import torch

    return copy.deepcopy({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                          "epoch": epoch, "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                          **extra})


def restore_torch_state(st: dict, model, opt, sched, rng) -> int:
    """Load a :func:`torch_state` checkpoint into the run's objects; the epoch it ended."""
    import torch

    model.load_state_dict(st["model"])
    opt.load_state_dict(st["opt"])
    sched.load_state_dict(st["sched"])
    rng.bit_generator.state = st["rng"]
    torch.set_rng_state(st["torch_rng"])
    return st["epoch"]


def read_torch_checkpoint(path):
    """A torch mode's checkpoint (data only); an unreadable or crafted file is an error at ``resume``.
    Read inside a torch mode's run, which pinned torch's kernels first."""
    import torch

    try:  # data only: weights_only refuses every pickled object but tensors and plain containers
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds (UnpicklingError, RuntimeError, EOFError)
        raise InputError("resume", f"{path} is not a checkpoint ett wrote ({type(exc).__name__}: "
                                   f"{' '.join(str(exc).split())[:200]}); delete it and run without "
                                   "resuming") from None
