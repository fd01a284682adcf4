"""Reading HDF5 inputs as data: only what is inside the file, and no more than expected.

An HDF5 file can make its reader read *other* files: an external link (``h5py.ExternalLink``)
points at an object in another file, a virtual dataset maps its elements from other files,
and a dataset with external storage keeps its raw bytes in any file named in the header (a
weights file could read ``/etc/...`` as a weight matrix; the recorded SHA-256 of the weights
file would not change when those bytes do). And a 17 KB file can declare a chunked dataset of
20,000 x 20,000 with a fill value: reading it allocates 3.2 GB. Every HDF5 input of ett
(weights, ETT files, points, cloning data) is therefore checked by :func:`check_self_contained`
when opened, and each dataset's shape is checked *before* it is read (:func:`check_shape`).
Soft links (within the file) are allowed.
"""

from __future__ import annotations

__all__ = ["check_self_contained", "check_shape", "check_read_size", "MAX_OBJECTS"]

#: Objects (groups and datasets) an input may hold: ett's own files hold a few dozen; a walk
#: past this many is refused rather than left to run (a crafted 58 KB file of 40 groups, each
#: hard-linking the one before twice, was walked about 2^40 times before visited objects were
#: skipped; a file of millions of real objects is not one of ett's).
MAX_OBJECTS = 100_000


def check_self_contained(f, describe, error=ValueError) -> None:
    """Raise ``error(describe(text))`` if ``f`` (an open h5py File) holds an external link, a
    virtual dataset or a dataset stored outside the file."""
    import h5py

    seen: set = set()  # objects by identity: hard links can make cycles and fan-outs (each object once)

    def walk(group, prefix: str) -> None:
        for name in group:
            path = f"{prefix}/{name}"
            if len(seen) > MAX_OBJECTS:
                raise error(describe(f"holds more than {MAX_OBJECTS} objects (at {path}); ett's files hold a few "
                                     "dozen: check the file"))
            link = group.get(name, getlink=True)
            if isinstance(link, h5py.ExternalLink):
                raise error(describe(f"{path} is an external link to {link.filename}:{link.path}; ett reads only "
                                     "what is inside the file: copy the data into it"))
            if isinstance(link, h5py.SoftLink):
                continue  # within this file (and already visited, or visited where it points)
            obj = group.get(name)
            if obj is None:  # a hard link to nothing (damaged) reads as nothing: the readers say what is missing
                continue
            key = hash(obj.id)  # h5py: the file and object numbers, the same for every link to one object
            if key in seen:
                continue
            seen.add(key)
            if isinstance(obj, h5py.Group):
                walk(obj, path)
            elif isinstance(obj, h5py.Dataset):
                if obj.is_virtual:
                    raise error(describe(f"{path} is a virtual dataset (its data live in other files); ett reads "
                                         "only what is inside the file: write the data into it"))
                if obj.external:
                    raise error(describe(f"{path} keeps its data in an external file ({obj.external[0][0]}); ett "
                                         "reads only what is inside the file: write the data into it"))

    try:
        walk(f, "")
    except (OSError, KeyError, RuntimeError) as exc:  # a damaged header: unreadable links or objects
        raise error(describe(f"cannot be walked ({type(exc).__name__}: {' '.join(str(exc).split())[:120]}); the file "
                             "is damaged")) from None


def check_shape(ds, expected: tuple, describe, error=ValueError, label: str | None = None) -> None:
    """Raise ``error(describe(text))`` unless dataset ``ds`` has shape ``expected`` (``None``
    entries: any length) - before anything is read from it. ``label`` names the dataset in the
    text (default: its HDF5 path)."""
    got = tuple(ds.shape) if ds.shape is not None else ()
    if len(got) != len(expected) or any(e is not None and g != e for g, e in zip(got, expected)):
        want = "(" + ", ".join("N" if e is None else str(e) for e in expected) + ("," if len(expected) == 1 else "") + ")"
        raise error(describe(f"{label or ds.name} has shape {got}, expected {want}"))


def check_read_size(ds, describe, error=ValueError, label: str | None = None, running: list | None = None,
                    copies: int = 2) -> None:
    """Raise ``error(describe(text))`` if reading dataset ``ds`` whole (as float64 at least, in
    ``copies`` arrays: the read and its float64 copy) would take more than half of this
    machine's memory - before it is read. ``running``, a one-element list, carries the bytes of
    the datasets read before it by the same loader, which count too (two datasets of 10 GiB each
    passed one at a time, a review found). For the inputs whose rows are the user's (points,
    training data): a 1.4 KB file declaring (1e9, 3) with a fill value grew ett to 12 GB before
    anything noticed (Linux overcommits: no MemoryError)."""
    from .memory import physical_memory

    need = float(ds.size or 0) * max(int(ds.dtype.itemsize), 8) * copies
    total = need + (running[0] if running else 0.0)
    if running is not None:
        running[0] = total
    have = physical_memory()
    if have is None:  # not a POSIX system: nothing to compare with
        return
    if total > have / 2:
        raise error(describe(f"{label or ds.name} declares shape {tuple(ds.shape)}: with what is read with it, "
                             f"{total / 2**30:.3g} GiB, more than half of this machine's {have / 2**30:.3g} GiB; "
                             "split the data or check the file"))
