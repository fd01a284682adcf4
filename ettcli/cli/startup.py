"""The ``ett`` process's start-up cost: heyoka imported without sympy, its disk cache off.

heyoka's extension module imports sympy while it initialises, if sympy is installed (torch
installs it), for its optional ``to_sympy``/``from_sympy`` conversions, which ett never uses:
about 0.3-0.5 s of every command's start on the development machine (``python -X importtime -c
"import heyoka"``: sympy is ~490 of heyoka's ~770 ms). The console script therefore installs
:class:`HeyokaWithoutSympy`, a meta-path finder that, on the first ``import heyoka`` of the
process and only for its duration, makes ``import sympy`` fail, then restores it: sympy stays
importable afterwards (by torch or anyone), and heyoka loads lazily as before (commands that
never integrate never import it). As heyoka loads, the same hook switches off heyoka's own
persistent compiled-code cache (:func:`ettcli.engine.cache.disable_heyoka_disk_cache`: object
code loaded unauthenticated, and a whole-file check at each process's first compilation, 0.6 s
on a 2.5 GB file; :mod:`ettcli.engine.cache` says why). Library users (``import ettcli``) are
not affected: only :func:`ettcli.cli.app.main` installs it.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys

__all__ = ["HeyokaWithoutSympy", "install"]


class _Loader(importlib.abc.Loader):
    def __init__(self, inner):
        self.inner = inner

    def create_module(self, spec):
        return self.inner.create_module(spec)

    def exec_module(self, module):
        blocked = "sympy" not in sys.modules
        if blocked:
            sys.modules["sympy"] = None  # `import sympy` raises ImportError while heyoka initialises
        try:
            self.inner.exec_module(module)
        finally:
            if blocked and "sympy" in sys.modules and sys.modules["sympy"] is None:
                del sys.modules["sympy"]
        from ..engine.cache import disable_heyoka_disk_cache

        disable_heyoka_disk_cache()  # heyoka is in sys.modules now: this imports nothing new


class HeyokaWithoutSympy(importlib.abc.MetaPathFinder):
    """Finds ``heyoka`` as the path finder does, and wraps its loader (see the module docstring)."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "heyoka":
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
        if spec is None or spec.loader is None:
            return spec
        spec.loader = _Loader(spec.loader)
        return spec


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (once; a no-op when heyoka is already loaded)."""
    if "heyoka" in sys.modules or any(isinstance(f, HeyokaWithoutSympy) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, HeyokaWithoutSympy())
