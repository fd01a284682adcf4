"""Atomic output: write to a temporary file beside the target, then rename.

A crash, an error or Ctrl-C leaves either the old file or the complete new one, never a
half-written file. Existing files are kept unless ``force`` is set.

On top of that, a command can *declare* its outputs before it starts working
(:func:`declare`: every check that can be made then, is made then) and run inside a
:func:`transaction`: every declared output written in it goes to a temporary file, and the
renames happen together when the transaction ends without an error. An error or an
interrupt anywhere inside removes every temporary (and every directory the transaction
created) and leaves the targets as they were: all of a command's outputs, or none.
Files that are not declared outputs (cache entries, training checkpoints) are committed at
once, as before.

Failures to write (disk full, read-only file system, no permission) become one-line
:class:`OutputWriteError` naming the output; the class is also an :class:`OSError`, so
callers that tolerate a failed write (the integrator cache) keep doing so.
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import tempfile
import threading
from pathlib import Path

from .errors import EttError, OutputExists

__all__ = ["OutputWriteError", "atomic_path", "begin", "check_writable", "declare", "declare_dir", "end", "note_input",
           "transaction", "write_bytes_atomic", "write_stdout", "written"]

#: Exit code of a write that failed for lack of space or an I/O error (sysexits.h EX_IOERR);
#: a path the user cannot write (read-only, no permission) is an input error (exit 2).
EX_IOERR = 74


class OutputWriteError(EttError, OSError):
    """An output could not be written: one line naming the output, the reason and the fix."""

    def __init__(self, message: str, exit_code: int = EX_IOERR):
        EttError.__init__(self, message)
        self.exit_code = exit_code

    def __str__(self) -> str:
        return EttError.__str__(self)


def write_stdout(data: bytes) -> None:
    """All of ``data`` to stdout's binary layer, then flushed.

    One ``write`` is not enough: with ``PYTHONUNBUFFERED=1`` (or ``python -u``, common in
    containers and CI) ``sys.stdout.buffer`` is the raw file, whose ``write`` may take part of
    the data and say so (a pipe took 65,536 of 20 MB and ett exited 0). A reader that closed the
    pipe raises BrokenPipeError (the CLI exits 141); any other failure (a full disk behind a
    redirection) is an :class:`OutputWriteError` (exit 74), not an internal error."""
    import sys

    out = sys.stdout.buffer
    view = memoryview(data)
    try:
        while view:
            n = out.write(view)
            if n is None:  # a non-blocking stdout that is full: wait until it takes more
                import select

                select.select([], [out], [])
                continue
            view = view[n:]
        out.flush()
    except BrokenPipeError:
        raise
    except OSError as exc:
        raise OutputWriteError(f"stdout: could not be written ({exc.strerror or exc}); free space where stdout "
                               "goes, or redirect it to a file") from None


class _Session:
    """What one command declared, staged and wrote (reset by :func:`begin`)."""

    def __init__(self):
        self.outputs: dict[Path, str] = {}  # declared output -> its option, e.g. the JSON file's
        self.missing: set[Path] = set()  # directories of declared outputs that did not exist when declared
        self.staging = False
        self.staged: list[tuple[Path, Path]] = []  # (temporary, target)
        self.made: list[Path] = []  # directories created for staged outputs
        self.written: list[Path] = []  # declared outputs that are complete on disk
        self.track_inputs = False  # a CLI command: outputs must not replace the files it reads
        self.inputs: dict[str, str] = {}  # real path of each file read -> what it is


_session = _Session()


def begin() -> None:
    """Forget the previous command's outputs (the CLI calls this as each command starts), and
    from now on refuse outputs that would replace a file the command reads (:func:`note_input`)."""
    global _session
    _session = _Session()
    _session.track_inputs = True


def end() -> None:
    """The command is over: stop tracking its inputs (library calls after it track none)."""
    _session.track_inputs = False
    _session.inputs.clear()


def note_input(path: Path, what: str) -> None:
    """``path`` is read by this command (``what``: e.g. 'the case file'): in a CLI command no
    output may replace it, even where overwriting is allowed (``force``: generating data with
    the case file as the output wrote HDF5 over the case). Outside a command (the library)
    nothing is tracked."""
    if _session.track_inputs:
        _session.inputs.setdefault(_real(path), what)


def _check_not_an_input(path: Path, label: str) -> None:
    what = _session.inputs.get(_real(path)) if _session.track_inputs else None
    if what is not None:
        raise OutputExists(f"{label}: is {what}, which this command reads; choose another output path")


def written() -> list[Path]:
    """The declared outputs this command has completely written so far."""
    return list(_session.written)


def _key(path: Path) -> Path:
    return Path(os.path.abspath(Path(path).expanduser()))


def _real(path: Path) -> str:
    """The file ``path`` names, links followed: what two paths are compared by."""
    return os.path.realpath(Path(path).expanduser())


def _label(path: Path, option: str | None = None) -> str:
    option = option or _session.outputs.get(_key(path))
    return f"{option} {path}" if option else str(path)


def _cannot_create_in(directory: Path) -> OSError | None:
    """Why no file can be created in ``directory`` (None: one can): a probe file, made and
    removed. ``os.access`` alone answers yes for root, and for file systems that refuse writes
    for their own reasons (read-only mounts seen through permissions, NFS root squashing, ACLs,
    sysfs): the output then failed only after the work (a review: a 10^6-sample Monte Carlo lost)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".ett-probe-", dir=directory)
    except OSError as exc:
        return exc
    os.close(fd)
    try:
        os.unlink(name)
    except OSError:
        pass
    return None


def check_writable(path: Path, force: bool, flag: str = "`force`", option: str | None = None) -> None:
    """Refuse an output that cannot be written, before any work is done.

    The path must not be a directory, its nearest existing ancestor must be a writable
    directory (not a file: ``out.json/x.json``), and an existing file needs ``force``.
    ``option`` (the CLI passes its flag) names the output in the message.
    """
    path = Path(path)
    label = _label(path, option)
    if path.is_dir():
        raise OutputExists(f"{label}: is a directory; give a file name, e.g. {path / 'out'}")
    anc = _key(path).parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise OutputExists(f"{label}: {anc} is a file, not a directory; choose an output path in a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputExists(f"{label}: cannot write in directory {anc} (read-only or no permission); choose "
                           "another output path")
    refused = _cannot_create_in(anc)
    if refused is not None:
        code = refused.errno
        fix = ("read-only file system; choose an output path on a writable disk" if code == errno.EROFS else
               "permission denied; choose an output path you can write" if code in (errno.EACCES, errno.EPERM) else
               f"{refused.strerror or refused}; choose another output path")
        raise OutputExists(f"{label}: cannot write in directory {anc}: {fix}")
    _check_not_an_input(path, label)
    if (path.exists() or path.is_symlink()) and not force:
        raise OutputExists(f"{label}: exists; pass {flag} to overwrite it, or choose another output path")


def _note_missing(directory: Path) -> None:
    d = _key(directory)
    while not d.exists() and d != d.parent:
        _session.missing.add(d)
        d = d.parent


def declare(path: Path, force: bool, option: str, flag: str = "`force`") -> Path:
    """Check ``path`` now (:func:`check_writable`) and mark it an output of this command;
    directories it needs that do not exist yet are removed again if the command fails."""
    path = Path(path)
    check_writable(path, force, flag, option)
    real = _real(path)
    for other, other_option in _session.outputs.items():  # one file, two outputs: one would be lost
        if _real(other) == real:
            raise OutputExists(f"{option} {path}: is also {other_option} {other}; give each output its own path")
    _session.outputs[_key(path)] = option
    _note_missing(path.parent)
    return path


def is_declared(path: Path) -> bool:
    """Whether ``path`` is already an output of this command (:func:`declare`)."""
    return _key(Path(path)) in _session.outputs


def declare_dir(path: Path, names, force: bool, option: str, flag: str = "`force`") -> Path:
    """Declare the files ``names`` in the output directory ``path``; a directory that the
    command creates is removed again if the command fails before committing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputExists(f"{option} {path}: is a file; give a directory for the outputs")
    for name in names:
        declare(path / name, force, option, flag)
    return path


def _write_error(path: Path, exc: OSError) -> OutputWriteError:
    label = _label(path)
    text = exc.strerror or " ".join(str(exc).split()) or type(exc).__name__
    code = exc.errno
    if code is None:  # h5py reports the C library's error as text only
        low = text.lower()
        code = (errno.ENOSPC if "no space left" in low else errno.EROFS if "read-only file system" in low
                else errno.EACCES if "permission denied" in low else None)
    if code in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return OutputWriteError(f"{label}: could not write it: the disk is full or over quota ({text}); free some "
                                "space or write it elsewhere; nothing was left half-written")
    if code == errno.EROFS:
        return OutputWriteError(f"{label}: could not write it: read-only file system; choose an output path on a "
                                "writable disk", exit_code=2)
    if code in (errno.EACCES, errno.EPERM):
        return OutputWriteError(f"{label}: could not write it: permission denied; choose an output path you can "
                                "write", exit_code=2)
    return OutputWriteError(f"{label}: could not write it ({text}); check the path and the disk")


def _make_parents(directory: Path) -> list[Path]:
    """``mkdir -p``, returning the directories it created (outermost first)."""
    made = []
    d = Path(directory)
    while not d.exists() and d != d.parent:
        made.append(d)
        d = d.parent
    made.reverse()
    for m in made:
        m.mkdir(exist_ok=True)
    return made


def _remove_dirs(dirs) -> None:
    for d in sorted(dirs, key=lambda p: len(p.parts), reverse=True):
        with contextlib.suppress(OSError):
            d.rmdir()  # only if empty


@contextlib.contextmanager
def atomic_path(path: Path, force: bool = False, flag: str = "`force`"):
    """Yield a temporary path; on success it replaces ``path`` (inside a :func:`transaction`,
    a declared output is replaced when the transaction commits)."""
    path = Path(path)
    check_writable(path, force, flag)
    staged = _session.staging and _key(path) in _session.outputs
    made: list[Path] = []
    try:
        made = _make_parents(path.parent)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        _remove_dirs(made)
        raise _write_error(path, exc) from None
    os.close(fd)
    tmp = Path(tmp)

    def discard():
        with contextlib.suppress(OSError):
            tmp.unlink()
        if not staged:
            _remove_dirs(made)

    if staged:
        _session.made.extend(_key(m) for m in made)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; outputs follow the umask
        if staged:
            _session.staged.append((tmp, path))
            return
        _check_not_an_input(path, _label(path))  # inputs read after the output was declared
        os.replace(tmp, path)
    except OSError as exc:
        discard()
        if isinstance(exc, EttError):
            raise
        raise _write_error(path, exc) from None
    except BaseException:
        discard()
        raise
    if _key(path) in _session.outputs:
        _session.written.append(path)


def _discard_staged() -> None:
    for tmp, _ in _session.staged:
        with contextlib.suppress(OSError):
            tmp.unlink()
    _session.staged.clear()
    _remove_dirs(set(_session.made) | _session.missing)
    _session.made.clear()


def _commit() -> None:
    """Rename every staged temporary onto its target, in order. What is not renamed stays in
    the staged list (the caller removes it), so an error or interrupt here leaves complete
    outputs and no temporaries; :func:`written` says which outputs were committed."""
    masked = threading.current_thread() is threading.main_thread() and hasattr(signal, "pthread_sigmask")
    if masked:  # a real Ctrl-C during the renames is delivered after them, with every output complete
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    for _, target in _session.staged:  # inputs read after the outputs were declared: nothing is renamed
        _check_not_an_input(target, _label(target))
    try:
        while _session.staged:
            tmp, target = _session.staged[0]
            try:
                os.replace(tmp, target)
            except OSError as exc:
                err = _write_error(target, exc)
                done = ", ".join(str(p) for p in _session.written)
                missing = ", ".join(str(p) for _, p in _session.staged)
                raise OutputWriteError(f"{err}; written: {done or 'nothing'}; not written: {missing}",
                                       err.exit_code) from None
            _session.staged.pop(0)
            _session.written.append(target)
    finally:
        if masked:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def transaction():
    """Stage every declared output written inside; commit them together at the end, or,
    on any error or interrupt, remove them all (and the directories made for them)."""
    _session.staging = True
    try:
        yield
    except BaseException:
        _session.staging = False
        _discard_staged()
        raise
    _session.staging = False
    try:
        _commit()
    except BaseException:
        _discard_staged()
        raise
    _session.made.clear()
    _session.missing.clear()


def write_bytes_atomic(path: Path, data: bytes, force: bool = False, flag: str = "`force`") -> None:
    """Write ``data`` to ``path`` through :func:`atomic_path`."""
    with atomic_path(path, force, flag) as tmp:
        tmp.write_bytes(data)
