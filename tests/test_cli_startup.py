"""The console script's start-up (ettcli/cli/startup.py): heyoka imported without sympy and
without its persistent compiled-code cache.

Each check runs in a fresh interpreter: the finder acts on a process's first ``import heyoka``.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import yaml

from conftest import harmonic


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_heyoka_loads_without_sympy_and_sympy_stays_importable():
    """After install(), the first ``import heyoka`` does not import sympy, heyoka integrates, and
    ``import sympy`` works afterwards (torch may need it); where sympy is not installed at all
    the last step is skipped inside the child."""
    r = _python(
        "import sys, importlib.util\n"
        "from ettcli.cli.startup import install\n"
        "install()\n"
        "import heyoka as hy\n"
        "assert 'sympy' not in sys.modules, 'sympy was imported'\n"
        "x = hy.make_vars('x')\n"
        "ta = hy.taylor_adaptive([(x, -x)], [1.0])\n"
        "ta.propagate_until(1.0)\n"
        "assert abs(ta.state[0] - 0.36787944117144233) < 1e-15, ta.state[0]\n"
        "if importlib.util.find_spec('sympy') is not None:\n"
        "    import sympy\n"
        "    assert sys.modules['sympy'] is sympy\n"
        "print('ok')\n")
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_heyoka_disk_cache_is_off_in_the_console_script_only(tmp_path):
    """With the finder installed, heyoka's persistent cache is off as soon as heyoka loads: a
    compilation leaves no file in HEYOKA_CACHE_DIR (without the finder, the control, heyoka
    writes its cache.db there - so the check can fail). Library processes keep heyoka's
    setting."""
    import os

    code = ("import heyoka as hy\n"
            "x = hy.make_vars('x')\n"
            "hy.cfunc([x * x + 3.0], [x])\n"
            "print(hy.llvm_state.get_diskcache_enabled())\n")
    for installed, want_enabled in ((True, False), (False, True)):
        d = tmp_path / f"heyoka-{installed}"
        prefix = "from ettcli.cli.startup import install\ninstall()\n" if installed else ""
        r = subprocess.run([sys.executable, "-c", prefix + code], capture_output=True, text=True, timeout=120,
                           env={**os.environ, "HEYOKA_CACHE_DIR": str(d)})
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == str(want_enabled)
        written = d.exists() and any(d.iterdir())
        assert written == want_enabled, (installed, list(d.iterdir()) if d.exists() else None)


def test_the_console_script_expands_as_the_library_does(tmp_path):
    """``python -m ettcli expand`` (the console script's main, with the finder) writes the map the
    in-process API computes, coefficient for coefficient."""
    import ettcli

    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(harmonic()))
    out = tmp_path / "ett.h5"
    r = subprocess.run([sys.executable, "-m", "ettcli", "expand", str(case), "-o", str(out), "-q"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    m = ettcli.read_ett(out)
    ref = ettcli.expand(ettcli.load_problem(case))
    np.testing.assert_array_equal(m.coefficients, ref.coefficients)
