"""Benchmark: ``ett train`` throughput must not fall as the training history grows.

Trains the Lotka-Volterra case (``cases/lotka_volterra/learn.yaml``, 18 parameters, trajectory
mode) for ``--epochs`` epochs (default 21,000) into a temporary directory, with the case's
checkpoints every 50 epochs, and reads the per-epoch wall-clock times that ett itself records
in the training log (``seconds`` column). Printed: epochs/s over a window of ``--window``
epochs ending at epoch ~1,000 (early) and at the last epoch (late), as the window's mean and
as the inverse median epoch duration, and their ratios late/early,
which is ~1 when the per-epoch cost is constant (it was 22/168 = 0.13 at epoch 23,400 when
every epoch copied the whole history and every checkpoint rewrote it as JSON).

Measured on the shared 2-core development machine, 21,000 epochs (epochs/s, mean / median):

=========================  ============  ============  ==============
                           epoch 1,000   epoch 21,000  ratio
=========================  ============  ============  ==============
before (history copied)    288 / 408     39 / 93       0.136 / 0.227
after (journal)            255 / 415     300 / 417     1.18 / 1.006
=========================  ============  ============  ==============

(the means move with the other processes on the machine; the medians are the per-epoch cost).

Usage: ``python bench/train_history.py [--epochs 21000] [--window 500]``
"""

from __future__ import annotations

import argparse
import csv
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def rate(rows: list[tuple[int, float]], end: int, window: int) -> tuple[float, float]:
    """Epochs per second over the ``window`` epochs ending at epoch ``end``: ``(mean, median)``,
    the median from the per-epoch durations (robust to other processes taking the CPU for a while,
    which on a shared machine moves the mean by 2x between windows)."""
    t = dict(rows)
    dts = np.diff([t[e] for e in range(end - window, end + 1)])
    return window / (t[end] - t[end - window]), 1.0 / float(np.median(dts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=21_000)
    ap.add_argument("--window", type=int, default=500)
    args = ap.parse_args()
    if args.epochs < 1000 + args.window:
        ap.error(f"--epochs {args.epochs}: give at least {1000 + args.window} (1,000 + --window)")

    from ettcli import load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.io.case import override_weights
    from ettcli.training.train import train

    with tempfile.TemporaryDirectory(prefix="ett-bench-train-") as tmp:
        tmp = Path(tmp)
        src = ROOT / "cases" / "lotka_volterra"
        shutil.copy(src / "learn.yaml", tmp / "learn.yaml")
        shutil.copytree(src / "data", tmp / "data")
        case = load_case(tmp / "learn.yaml")
        override_weights(case, [f"N={tmp / 'weights' / 'lv_net.h5'}"], flag="--output")
        wall = time.perf_counter()
        train(case, force=True, cache=IntegratorCache(enabled=False), epochs=args.epochs)
        wall = time.perf_counter() - wall
        with (tmp / "weights" / "lv_net.h5.log.csv").open() as fh:
            rows = [(int(float(r["epoch"])), float(r["seconds"])) for r in csv.DictReader(fh)]
    early = rate(rows, 1000, args.window)
    late = rate(rows, args.epochs, args.window)
    print(f"ett train, Lotka-Volterra case, {args.epochs} epochs in {wall:.1f} s")
    print(f"epochs/s over the {args.window} epochs to   (mean)  (median)")
    print(f"  epoch 1,000            {early[0]:8.1f}  {early[1]:8.1f}")
    print(f"  epoch {args.epochs:<17,}{late[0]:8.1f}  {late[1]:8.1f}")
    print(f"ratio late/early: mean {late[0] / early[0]:.3f}, median {late[1] / early[1]:.3f}  "
          "(constant per-epoch cost: ~1)")


if __name__ == "__main__":
    main()
