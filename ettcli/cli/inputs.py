"""CLI-side input parsing: what the ``ett`` command line gives as text, turned into values.

``--at`` points, ``--levels`` lists and ``--uncertainty`` files are the CLI's: the library
takes deviation vectors, level lists and validated distributions. Library errors carry neutral
locations (``samples``, ``max_moment``, ``resume``; inline as ```prob```); :func:`to_flags`
maps them to the flags a CLI user typed, for error lines and log messages alike.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import yaml

from ..atomic import note_input
from ..engine.ettmap import EttMap
from ..errors import EttError, InputError
from ..io.case import DuplicateKey, YamlLimit, duplicate_key_error, safe_load_unique
from ..io.config import validate_uncertainty

__all__ = ["FLAGS", "to_flags", "error_line", "FlagNames", "check_hdf5_output", "load_uncertainty", "parse_at",
           "parse_levels"]

#: neutral locations of library errors -> the ``ett`` flags that set them
FLAGS = {
    "at": "--at", "cache_dir": "--cache-dir", "epochs": "--epochs", "force": "--force", "json_file": "--json-file",
    "levels": "--levels", "max_moment": "--max-moment", "output": "--output", "prob": "--prob",
    "quantiles": "--quantiles", "resume": "--resume", "samples": "--samples", "save_samples": "--save-samples", "split": "--split", "no_split": "--no-split", "trajectories": "--trajectories", "workers": "--workers", "scheduler": "--scheduler",
    "uncertainty": "--uncertainty", "weights": "--weights", "plots": "--plots",
}
_INLINE = re.compile(r"`([a-z_]+)`")


def to_flags(text: str, where: str | None = None) -> str:
    """``text`` as a CLI user reads it: a leading neutral location ``where`` and every inline
    ```name``` that :data:`FLAGS` knows become flags (```max_moment``` -> ``--max-moment``)."""
    if where in FLAGS and text.startswith(where):
        text = FLAGS[where] + text[len(where):]
    return _INLINE.sub(lambda m: FLAGS.get(m.group(1), m.group(0)), text)


def error_line(exc: EttError) -> str:
    """The one-line message of a library error, in the CLI's terms."""
    return to_flags(str(exc), getattr(exc, "where", None))


class FlagNames(logging.Filter):
    """A logging filter that writes the library's neutral option names as the CLI's flags."""

    def filter(self, record: logging.LogRecord) -> bool:
        """Rewrite the record's message (formatted once, here) and keep it."""
        text = record.getMessage()
        new = to_flags(text)
        if new != text:
            record.msg, record.args = new, ()
        return True


def load_uncertainty(ett: EttMap, path: str | None, file_label: str = "the ETT file") -> tuple[dict, str]:
    """The uncertainty to use: ``path`` (a YAML mapping) or the ETT file's ``/uncertainty``
    (errors then name ``file_label``)."""
    if path is not None:
        p = Path(path)
        where = f"--uncertainty {p}:"
        note_input(p, "the --uncertainty file")
        if p.exists() and not p.is_dir() and not p.is_file():  # a FIFO waits forever, /dev/zero never ends
            raise InputError("--uncertainty", f"{str(p)!r} is not a regular file; give a YAML file mapping variables "
                                              "to distributions")
        try:
            data = safe_load_unique(p.read_text())
        except FileNotFoundError:
            raise InputError("--uncertainty", f"file {str(p)!r} not found") from None
        except DuplicateKey as exc:
            raise duplicate_key_error(where, exc) from None
        except (IsADirectoryError, UnicodeDecodeError, PermissionError) as exc:
            raise InputError("--uncertainty", f"{str(p)!r} cannot be read as a YAML text file ({type(exc).__name__}); "
                                              "give a YAML file mapping variables to distributions") from None
        except yaml.YAMLError as exc:
            raise InputError(where.rstrip(":"), f"not valid YAML ({getattr(exc, 'problem', exc)}); fix the syntax") from None
        except YamlLimit as exc:
            raise InputError(where.rstrip(":"), f"not accepted: {exc}") from None
        unc = validate_uncertainty(data, where)
        return unc, where
    if not ett.uncertainty:
        raise InputError("--uncertainty", "the ETT file carries no uncertainty (its case has no 'uncertainty:'); "
                                          "pass --uncertainty U.yaml, e.g. '{x: {distribution: normal, std: 0.01}}'")
    return ett.uncertainty, f"{file_label}: /uncertainty"


def parse_at(items, variables: list[str]) -> list[np.ndarray]:
    """``--at "x=0.05,y=0.08"`` items -> deviation vectors (unnamed variables stay at 0)."""
    out = []
    for item in items or []:
        d = np.zeros(len(variables))
        if not item.strip():
            raise InputError("--at", f"got {item!r}; write NAME=DEVIATION pairs, e.g. --at x=0.05,y=0.08 (the "
                                     "nominal point is --at x=0)")
        given: set[str] = set()
        for part in item.split(","):
            if not part.strip():
                continue
            if "=" not in part:
                raise InputError("--at", f"got {item!r}; write NAME=DEVIATION pairs, e.g. --at x=0.05,y=0.08")
            name, val = (p.strip() for p in part.split("=", 1))
            if name not in variables:
                raise InputError("--at", f"{name!r} is not a variable of the map ({', '.join(variables)})")
            if name in given:
                raise InputError("--at", f"got {item!r}: {name} is given twice; give each variable once")
            given.add(name)
            try:
                d[variables.index(name)] = float(val)
            except ValueError:
                raise InputError("--at", f"{name}={val!r}: not a number") from None
            if not np.isfinite(d[variables.index(name)]):
                raise InputError("--at", f"{name}={val!r}: not a finite number; give a finite deviation, "
                                         f"e.g. --at {name}=0.01")
        out.append(d)
    return out


#: Names that say a file is something other than HDF5: an HDF5 output under one of them would
#: be misread by the next program (``ett generate -o g.csv`` wrote HDF5 there; a review).
NOT_HDF5 = (".csv", ".json", ".yaml", ".yml", ".npy", ".npz", ".txt", ".png", ".pdf")


def check_hdf5_output(path, option: str) -> None:
    """An output that is written as HDF5: not '-' (only ``expand -o -`` writes to stdout) and
    not under a text, NumPy or image file name."""
    if str(path) == "-":
        raise InputError(option, "'-' is stdout, but this output is an HDF5 file; give a file name, e.g. out.h5")
    suffix = Path(str(path)).suffix.lower()
    if suffix in NOT_HDF5:
        raise InputError(option, f"{str(path)!r}: this output is an HDF5 file, not {suffix}; give a name ending in "
                                 ".h5")


def parse_levels(text: str | None) -> list[float]:
    """``--levels 0.1,0.5,0.9`` -> the quantile levels (default 0.1, 0.5, 0.9)."""
    if text is None:
        return [0.1, 0.5, 0.9]
    parts = [x.strip() for x in text.split(",")]
    if any(not x for x in parts):  # '0.1,,0.9' or a trailing comma: a level left out, said rather than skipped
        raise InputError("--levels", f"got {text!r} with an empty item; give comma-separated probabilities, e.g. "
                                     "0.1,0.75,0.9")
    try:
        levels = [float(x) for x in parts]
    except ValueError:
        raise InputError("--levels", f"got {text!r}; give comma-separated probabilities, e.g. 0.1,0.75,0.9") from None
    if not levels or any(not 0.0 < q < 1.0 for q in levels):
        raise InputError("--levels", f"got {text!r}; every level must lie strictly between 0 and 1")
    return levels
