"""On-disk cache of built heyoka integrators, keyed on the system's structure, authenticated.

Building a high-order variational integrator is dominated by symbolic work (formulating the
variational equations, common-subexpression elimination, decomposition) that heyoka's own
JIT cache does not skip. A pickled integrator loads several times faster than a build, so
ett pickles each one it builds under a key hashed from everything that shapes it (the
symbolic right-hand sides, the variational arguments and order, integrator options, the
heyoka version) and nothing that doesn't (parameter values, network weights, initial
states, which are all runtime values).

The same authenticated store keeps the directional engine's recovery matrices for large
lattices (:func:`ettcli.engine.jets.lattice_recovery`: a function of the lattice's size alone,
tens of MB to ~630 MB at m = 8, k = 8, where they take most of a minute to compute).

Within one process built objects are also kept in memory.

Security
--------
Unpickling runs code, so an entry is unpickled only after it is proven to be one that ett
itself wrote for this user and this key:

* **Where.** The cache directory comes from the CLI's cache-directory flag, ``$ETT_CACHE_DIR`` or the user
  default (``$XDG_CACHE_HOME/ett``, else ``~/.cache/ett``), never from a case file (a case
  is input: it may come from anyone). ett creates the directory ``0700``.
* **What.** Each entry is ``MAGIC + HMAC-SHA256(secret, MAGIC + name + NUL + pickle) +
  pickle``. The 32-byte secret is per user and lives *outside* the cache, in
  ``$ETT_CACHE_KEY_FILE``, else ``$XDG_CONFIG_HOME/ett/cache.key``, else
  ``~/.config/ett/cache.key``; it is created on first use from ``os.urandom``, mode
  ``0600``, atomically (written to a private temporary file, then hard-linked into place, so
  a concurrent first use never sees a partial key and two processes agree on one key). The
  MAC is checked (in constant time) before a single byte is unpickled; a missing, short or
  wrong MAC means: warn one line, do not unpickle, rebuild, overwrite the entry.
* **The key itself.** A key file that is not a regular file, not owned by this user,
  readable or writable by group or others, or not 32 bytes, is refused with a warning and
  the disk cache is switched off for the run (integrators are built in memory): a key
  others can read is a key others can forge with.

What an attacker who can write the cache directory, but cannot read the key, can do:

* plant or edit an entry: its MAC cannot be forged without the secret (HMAC-SHA256), so it
  is rejected before unpickling and rebuilt - no code of theirs runs;
* rename or copy a valid entry to another key name: the name is inside the MAC, so it is
  rejected (no integrator of one structure is used for another);
* replay an older valid entry of the same name: it is an integrator ett built for exactly
  that structure and heyoka version, so it gives the same results;
* plant a symlink at an entry's name: entries are written to a fresh ``mkstemp`` file and
  ``os.replace`` d over the name, which replaces the link, never its target;
* delete entries or fill the disk: ett rebuilds (slower) or warns that it cannot write -
  a denial of service, nothing more.

Nothing here protects against someone who can read the key file or write the user's
config directory or ett's installation: they can already run code as the user.

heyoka's own disk cache
-----------------------
heyoka (>= 7) keeps a second, persistent cache of its own: the object code of every function
it compiles, in an SQLite file (``~/.cache/heyoka/cache.db`` or ``$HEYOKA_CACHE_DIR``, up to
20 GiB by default), keyed by a hash of the code and loaded without authentication - code an
attacker who can write that file could plant and this process would run. Opening it also
costs: heyoka checks the whole file (``PRAGMA quick_check``) at a process's first compilation,
0.63 s for a 2.47 GB file on the development machine against 0.02 s for an empty one, and the
file only grows. So ett's command-line processes switch it off
(:func:`disable_heyoka_disk_cache`, from :mod:`ettcli.cli.startup` as heyoka loads): the
builds worth keeping are in the authenticated cache above, and a cold build is a real
compilation. A library user's process keeps heyoka's setting (call
:func:`disable_heyoka_disk_cache`, or heyoka's ``llvm_state.set_diskcache_enabled``, to
change it). The benchmarks switch it off in every child process, so that "cold" means
compiled, not fetched from heyoka's file (``bench/expand.py``).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import logging
import os
import pickle
import stat
import tempfile
from pathlib import Path
from typing import Callable

from ..atomic import atomic_path
from ..errors import OutputExists

log = logging.getLogger("ett")

_MEMORY: dict[str, object] = {}

MAGIC = b"ETT-CACHE-HMAC-SHA256-v1\n"
KEY_BYTES = 32
MAC_BYTES = hashlib.sha256().digest_size


def default_directory() -> Path:
    """The cache directory: ``$ETT_CACHE_DIR``, else ``$XDG_CACHE_HOME/ett``, else ``~/.cache/ett``."""
    env = os.environ.get("ETT_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "ett"


def default_key_file() -> Path:
    """The secret key: ``$ETT_CACHE_KEY_FILE``, else ``$XDG_CONFIG_HOME/ett/cache.key``, else
    ``~/.config/ett/cache.key`` (outside the cache directory, so write access to the cache does
    not give the key)."""
    env = os.environ.get("ETT_CACHE_KEY_FILE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CONFIG_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".config") / "ett" / "cache.key"


class KeyRefused(Exception):
    """The key file exists but must not be used (permissions, owner, size, type)."""


def _read_key(path: Path) -> bytes:
    """The key in ``path``; :class:`KeyRefused` if it is unsafe, FileNotFoundError if absent."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyRefused(f"{path} is not a regular file")
        if hasattr(os, "getuid") and st.st_uid != os.getuid():
            raise KeyRefused(f"{path} belongs to uid {st.st_uid}, not to you (uid {os.getuid()})")
        if st.st_mode & 0o077:
            raise KeyRefused(f"{path} has mode {stat.S_IMODE(st.st_mode):04o}; others may read it, so they could "
                             f"forge cache entries; run 'chmod 600 {path}'")
        data = os.read(fd, KEY_BYTES + 1)
    finally:
        os.close(fd)
    if len(data) != KEY_BYTES:
        raise KeyRefused(f"{path} holds {len(data)}{'+' if len(data) > KEY_BYTES else ''} bytes, not a "
                         f"{KEY_BYTES}-byte key; delete it and ett makes a new one")
    return data


def _create_key(path: Path) -> bytes:
    """Create a fresh 0600 key at ``path`` atomically; if another process won the race, use its key."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".cache.key.", dir=path.parent)  # 0600, O_EXCL
    try:
        os.write(fd, os.urandom(KEY_BYTES))
        os.fsync(fd)
        os.close(fd)
        fd = -1
        try:
            os.link(tmp, path)  # fails if a key appeared meanwhile: never replaces one
        except FileExistsError:
            pass
    finally:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    return _read_key(path)


def load_key(path: Path | None = None) -> bytes | None:
    """The per-user cache key (created on first use), or None (with a warning) if it is unusable."""
    path = Path(path) if path is not None else default_key_file()
    try:
        try:
            return _read_key(path)
        except FileNotFoundError:
            return _create_key(path)
    except KeyRefused as exc:
        log.warning("not using the integrator cache on disk: refusing the cache key: %s", exc)
    except OSError as exc:
        log.warning("not using the integrator cache on disk: cannot read or create the cache key %s (%s)",
                    path, exc.strerror or exc)
    return None


def disable_heyoka_disk_cache() -> bool:
    """Switch heyoka's persistent compiled-code cache off in this process (module docstring,
    "heyoka's own disk cache"); False if this heyoka has none (heyoka < 7). Imports heyoka."""
    import heyoka as hy

    state = getattr(hy, "llvm_state", None)
    if state is None or not hasattr(state, "set_diskcache_enabled"):
        return False
    state.set_diskcache_enabled(False)
    return True


def _mac(key: bytes, name: str, payload) -> bytes:
    """HMAC-SHA256 of ``MAGIC + name + NUL + payload``, fed in pieces (integrators are large: no copies)."""
    h = hmac.new(key, MAGIC + name.encode() + b"\0", hashlib.sha256)
    h.update(payload)
    return h.digest()


def seal(key: bytes, name: str, payload: bytes) -> bytes:
    """The bytes of the entry ``name`` holding ``payload`` (a pickle), authenticated with ``key``."""
    return MAGIC + _mac(key, name, payload) + payload


def unseal(key: bytes, name: str, blob: bytes) -> memoryview | None:
    """The payload of an entry (a view into ``blob``) if its MAC verifies under ``key`` for ``name``;
    None otherwise."""
    head = len(MAGIC) + MAC_BYTES
    if len(blob) < head or not blob.startswith(MAGIC):
        return None
    view = memoryview(blob)
    mac, payload = view[len(MAGIC):head], view[head:]
    return payload if hmac.compare_digest(mac, _mac(key, name, payload)) else None


#: cache directories already warned about in this process (see ``IntegratorCache._store``)
_WARNED: set = set()


class IntegratorCache:
    """``get(key, build)``: the cached object for ``key``, building (and storing) it if absent.

    ``directory`` defaults to :func:`default_directory`, ``key_file`` to
    :func:`default_key_file`. Disk entries are authenticated (see the module docstring);
    with an unusable key the cache works in memory only.

    Args:
        directory: where compiled integrators are stored (default: ``$ETT_CACHE_DIR``, else
            ``$XDG_CACHE_HOME/ett``, else ``~/.cache/ett``).
        enabled: False: build every integrator (nothing read or written on disk).
        memory: also keep built integrators in this process.
        key_file: the HMAC key that authenticates disk entries.

    Example:
        >>> import ettcli
        >>> cache = ettcli.IntegratorCache(enabled=False)
        >>> cache.get("k", lambda: 42)[0]
        42
    """

    def __init__(self, directory: str | Path | None = None, enabled: bool = True, memory: bool = True,
                 key_file: str | Path | None = None):
        from ..errors import require_flag, require_path

        for name, value in (("directory", directory), ("key_file", key_file)):
            if value is not None:
                require_path(value, name, "a path (a str or a pathlib.Path) or None")
        enabled, memory = require_flag(enabled, "enabled"), require_flag(memory, "memory")
        self.directory = Path(directory).expanduser() if directory else default_directory()
        self.enabled = enabled
        self.memory = memory
        self.key_file = Path(key_file).expanduser() if key_file else default_key_file()
        self._key: bytes | None = None

    def _file(self, key: str) -> Path:
        return self.directory / f"{key}.pickle"

    def _secret(self) -> bytes | None:
        """The key, loaded once; None switches the disk cache off for this object."""
        if self._key is None and self.enabled:
            self._key = load_key(self.key_file)
            if self._key is None:
                self.enabled = False
        return self._key

    def _load(self, key: str, secret: bytes):
        """The verified, unpickled entry ``key``, or None (with a warning) if absent or not verified."""
        f = self._file(key)
        if not f.is_file():
            return None
        try:
            blob = f.read_bytes()
        except OSError as exc:
            log.warning("ignoring unreadable cache entry %s (%s); rebuilding it", f, exc.strerror or exc)
            return None
        payload = unseal(secret, key, blob)
        if payload is None:
            log.warning("ignoring cache entry %s: its authentication code is missing or wrong (tampered, truncated, "
                        "or written by another key or ett version); not loading it, rebuilding it", f)
            return None
        try:
            return pickle.loads(payload)
        except Exception as exc:  # authentic but unloadable (e.g. a library changed): rebuild, never fatal
            log.warning("ignoring unloadable cache entry %s (%s: %s); rebuilding it", f, type(exc).__name__, exc)
            return None

    def _store(self, key: str, secret: bytes, obj) -> None:
        try:
            payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
            if not self.directory.is_dir():
                self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)
                os.chmod(self.directory, 0o700)  # mkdir's mode is masked by the umask
            with atomic_path(self._file(key), force=True) as tmp:
                with tmp.open("wb") as fh:  # the header, then the payload: no concatenated copy
                    fh.write(MAGIC + _mac(secret, key, payload))
                    fh.write(payload)
        except (OSError, OutputExists) as exc:  # OutputExists: the directory cannot be written (checked first)
            if self.directory not in _WARNED:  # once per directory and process (it said so for every build)
                _WARNED.add(self.directory)
                log.warning("could not write the integrator cache in %s (%s); continuing without it",
                            self.directory, getattr(exc, "strerror", None) or exc)

    def get(self, key: str, build: Callable[[], object]) -> tuple[object, str]:
        """Return ``(object, source)`` with ``source`` one of ``memory``, ``disk``, ``built``."""
        if self.memory and key in _MEMORY:
            return _MEMORY[key], "memory"
        secret = self._secret() if self.enabled else None
        obj = self._load(key, secret) if secret is not None else None
        source = "built" if obj is None else "disk"
        if obj is None:
            obj = build()
            if secret is not None:
                self._store(key, secret, obj)
        if self.memory:
            _MEMORY[key] = obj
        return obj, source


def clear_memory() -> None:
    """Forget the integrators kept in memory (the disk cache is untouched)."""
    _MEMORY.clear()
