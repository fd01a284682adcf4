"""Bad inputs of the security area, as a table: (input, exit code, words of the one-line error,
no output left behind). A case file that names an integrator cache directory is refused before
any work: the directory is chosen only by --cache-dir or $ETT_CACHE_DIR."""

from __future__ import annotations

import pytest
import yaml

from cli_harness import assert_bad_input
from conftest import harmonic

FIX = ["--cache-dir", "ETT_CACHE_DIR"]

# (case settings, command, exit code, words)
ROWS = [
    # an absolute directory a case file might choose (never created: the key is refused first)
    ({"cache": {"directory": "/srv/untrusted-cache"}}, "expand", 2, ["settings.cache.directory", "'/srv/untrusted-cache'", *FIX]),
    ({"cache": {"directory": "cache"}}, "expand", 2, ["settings.cache.directory", "'cache'", *FIX]),
    ({"cache": {"directory": "~/.cache/ett"}}, "expand", 2, ["settings.cache.directory", *FIX]),
    ({"cache": {"directory": 5}}, "expand", 2, ["settings.cache.directory", "5", *FIX]),
    ({"cache": {"directory": ["a"]}}, "expand", 2, ["settings.cache.directory", "['a']", *FIX]),
    ({"cache": {"enabled": True, "directory": "x"}}, "validate", 2, ["settings.cache.directory", *FIX]),
    ({"cache": {"directory": "x"}}, "train", 2, ["settings.cache.directory", *FIX]),
    ({"cache": {"enabled": "sometimes"}}, "expand", 2, ["settings.cache.enabled", "'sometimes'"]),
]


@pytest.mark.parametrize("settings,command,code,words", ROWS, ids=[f"{r[1]}-{i}" for i, r in enumerate(ROWS)])
def test_bad_security_input(tmp_path, settings, command, code, words):
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(harmonic(settings=settings)))
    out = tmp_path / "out.h5"
    if command == "expand":
        args = ["expand", case, "-o", out]
    elif command == "validate":
        (tmp_path / "some.h5").write_bytes(b"")
        args = ["validate", case, tmp_path / "some.h5", "--json-file", out]
    else:
        args = ["train", case]
    assert_bad_input(args, code, words, [out])
