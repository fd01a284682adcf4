"""Bad ``settings.engine.threads`` values, table-driven: ``ett expand CASE -o out.h5`` must end
in one ``ett: error:`` line naming the YAML path and the value received, exit 2, before any
work, and leave no ``out.h5`` behind. A row is ``(id, threads, words)``."""

from __future__ import annotations

import pytest

from cli_harness import assert_bad_input
from conftest import harmonic

ROWS = [
    ("zero", 0, ["settings.engine.threads", "0", "greater than or equal to 1"]),
    ("negative", -2, ["settings.engine.threads", "-2", "greater than or equal to 1"]),
    ("float", 2.5, ["settings.engine.threads", "2.5", "integer"]),
    ("float-integral", 2.0, ["settings.engine.threads", "2.0", "integer"]),  # strict: no silent 2.0 -> 2
    ("bool", True, ["settings.engine.threads", "got true", "integer"]),  # not silently 1 thread
    ("string", "all", ["settings.engine.threads", "all", "integer"]),
    ("list", [2], ["settings.engine.threads", "integer"]),
]


@pytest.mark.parametrize("threads,words", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_bad_engine_threads(tmp_path, write_case, threads, words):
    case = write_case(harmonic(settings={"engine": {"threads": threads}}))
    out = tmp_path / "out.h5"
    assert_bad_input(["expand", case, "-o", out], 2, [str(case), *words], [out])
