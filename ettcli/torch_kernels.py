"""Torch's CPU kernels pinned, so that cloning gives the same weights on another x86-64 machine.

Cloning trains in float32 with Adam for hundreds of epochs, and such training amplifies a
difference in the last bit of one kernel into weights that differ by tenths: the comet case's
G&CNET retrained on an AVX2-only AMD machine differed from the one trained on the machine
before by up to 0.25, and the certificate's P(|v_rel| <= 0.43 m/s) moved from 0.707 to 0.661.
Two of torch's choices depend on the machine it runs on, not on the code or the seed:

* **ATen's CPU capability** (``DEFAULT``, ``AVX2``, ``AVX512``): torch compiles its elementwise
  kernels (the SIREN's ``sin``, Adam's update) once per instruction set and picks the widest the
  CPU has. ``ATEN_CPU_CAPABILITY=avx2`` caps it at AVX2, which Intel's Core and Xeon CPUs have
  since 2013 and AMD's since 2015 (not Intel's low-end Pentium, Celeron and Atom lines until
  about 2020); on a CPU without it torch falls back to a narrower set, and the record says so.
* **MKL's code path** for the matrix products: MKL dispatches on the CPU's make and model.
  ``MKL_CBWR=COMPATIBLE`` (MKL's "conditional numerical reproducibility") makes it take the same
  path on every Intel or AMD x86-64 CPU, for the same MKL version and thread count (cloning runs
  on one thread: :func:`ettcli.training.torch_run.one_torch_thread`) and aligned arrays (torch
  allocates tensors on 64-byte boundaries). A torch built without MKL ignores it (recorded:
  ``mkl``).

Both are read from the environment when torch first needs them (ATen's at its first dispatched
operation, MKL's at its first call), which ett cannot observe once torch is imported, so
:func:`pin_torch_kernels` sets them only before torch's import (leaving any value the
environment already has: an explicit choice is the user's, and is recorded), and every module
of ett that imports torch calls it first. A process that imported torch before ett could pin
it, without the pins in its environment, is warned and trains as the machine decides;
:func:`torch_kernels` records what was in use either way (weights and training summary carry
it). The values are compared as torch and MKL read them, case and all (``DEFAULT`` is not
ATen's ``default``). Measured on the development machine (tests/test_torch_kernels.py): the
capability and MKL's path each change the weights of a short cloning run, and the pins set by
ett give the weights of a process started with them in its environment.

Reproducible *across* machines therefore means: the same torch (and its MKL) version, x86-64 with
AVX2, and the same training data (their SHA-256 is in the weights' provenance). Other
architectures (ARM) train with their own kernels.
"""

from __future__ import annotations

import logging
import os
import sys

__all__ = ["PINS", "pin_torch_kernels", "torch_kernels"]

log = logging.getLogger("ett")

#: The environment variables ett sets before importing torch, and their values.
PINS = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "COMPATIBLE"}

_warned = False
_pinned_before_import = False  # a call of this process set (or found) the pins before torch's import


def pin_torch_kernels() -> bool:
    """Set :data:`PINS` in the environment where it has no value, if torch is not imported yet.

    Returns whether torch will use (or uses) the kernels ett chose: ``True`` when torch was not
    imported yet (it will read the environment as left here: the pins, or the user's own values),
    when an earlier call did that before torch's import, or when torch was imported first but the
    environment held the pinned values exactly (set before the process started); ``False``
    otherwise, with one warning per process: the weights then depend on this machine's CPU."""
    global _warned, _pinned_before_import
    if "torch" not in sys.modules:
        for k, v in PINS.items():
            os.environ.setdefault(k, v)
        _pinned_before_import = True
        return True
    if _pinned_before_import or all(os.environ.get(k) == v for k, v in PINS.items()):
        return True
    if not _warned:
        _warned = True
        log.warning("torch was imported before ett could pin its CPU kernels (%s): the trained weights may "
                    "differ on another machine; set these in the environment before importing torch",
                    ", ".join(f"{k}={v}" for k, v in PINS.items()))
    return False


def torch_kernels() -> dict:
    """What torch computes with, for the provenance of trained weights: its version, ATen's CPU
    capability in use, whether it computes with MKL (``MKL_CBWR`` means nothing otherwise), and the
    two environment variables of :data:`PINS` as the process has them (empty: unset, i.e. the
    machine decided)."""
    import torch

    return {"torch_version": torch.__version__, "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "mkl": torch.backends.mkl.is_available(), **{k: os.environ.get(k, "") for k in PINS}}
