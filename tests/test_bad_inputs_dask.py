"""Bad input to the executor options of ``ett validate`` (--workers, --scheduler,
settings.executor, settings.validate.chunk_size): one line naming the flag or YAML path, the
value and the fix, exit 2, before the Monte Carlo, no output file left."""

from __future__ import annotations

import sys

import pytest
import yaml

from cli_harness import assert_bad_input, run
from conftest import harmonic

UNC = {"x": {"distribution": "normal", "std": 0.01}, "v": {"distribution": "normal", "std": 0.01}}
NOWHERE = "tcp://127.0.0.1:1"  # port 1 on loopback: nothing listens there


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_dask")
    c = d / "case.yaml"
    c.write_text(yaml.safe_dump(harmonic(uncertainty=UNC), sort_keys=False))
    assert run("expand", c, "-o", d / "h.h5", "-q").exit_code == 0
    return d


def _case(base, settings):
    p = base / f"case_{abs(hash(repr(settings)))}.yaml"
    p.write_text(yaml.safe_dump(harmonic(uncertainty=UNC, settings=settings), sort_keys=False))
    return p


# (settings of the case or None, extra args, block the dask import, exit code, words)
ROWS = [
    (None, ["--workers", "0"], False, 2, ["--workers", "'0'"]),
    (None, ["--workers", "2", "--scheduler", NOWHERE], False, 2, ["--scheduler", NOWHERE, "--workers 2", "give one"]),
    (None, ["--scheduler", NOWHERE, "--threads", "2"], False, 2, ["--threads", "got 2", "drop --threads"]),
    (None, ["--scheduler", NOWHERE], False, 2, ["--scheduler", NOWHERE, "could not connect", "tcp://HOST:8786"]),
    # a malformed address: said at once (it waited 20 s for a connection, then printed a traceback)
    (None, ["--scheduler", "foo"], False, 2, ["--scheduler", "'foo' is not a Dask scheduler address", "missing port"]),
    (None, ["--scheduler", "tcp://host:bar"], False, 2, ["--scheduler", "not a Dask scheduler address"]),
    (None, ["--scheduler", "tcp://:8786"], False, 2, ["--scheduler", "a host and a port"]),
    (None, ["--workers", "2"], True, 2, ["--workers", "optional extra 'dask'", "pip install 'ettcli[dask]'"]),
    (None, ["--scheduler", NOWHERE], True, 2, ["--scheduler", "pip install 'ettcli[dask]'"]),
    ({"executor": {"workers": 2}}, [], True, 2, ["settings.executor.workers", "pip install 'ettcli[dask]'"]),
    ({"executor": {"workers": 0}}, [], False, 2, ["settings.executor.workers", "0"]),
    ({"executor": {"scheduler": "tcp://10.1.2.3:8786"}}, [], False, 2,
     ["settings.executor.scheduler", "tcp://10.1.2.3:8786", "--scheduler ADDRESS"]),
    ({"validate": {"chunk_size": 100}}, [], False, 2,
     ["settings.validate.chunk_size", "got 100", "batch_size = 8", "use 104"]),
    ({"validate": {"chunk_size": 0}}, [], False, 2, ["settings.validate.chunk_size", "0"]),
]


@pytest.mark.parametrize("settings, extra, block, code, words", ROWS,
                         ids=[" ".join(map(str, r[1])) or str(r[0]) for r in ROWS])
def test_bad_executor_input(base, tmp_path, monkeypatch, settings, extra, block, code, words):
    import ettcli.montecarlo.executor as E

    monkeypatch.setattr(E, "CONNECT_TIMEOUT", 2.0)  # refused at once; the timeout only bounds retries
    if block:  # the extra is not installed: `import distributed` fails
        for name in [m for m in sys.modules if m == "distributed" or m.startswith("distributed.")]:
            monkeypatch.delitem(sys.modules, name)
        monkeypatch.setitem(sys.modules, "distributed", None)
    case = base / "case.yaml" if settings is None else _case(base, settings)
    out = tmp_path / "r.json"
    assert_bad_input(["validate", case, base / "h.h5", "-n", 50, "--json-file", out, *extra], code, words, [out])


@pytest.mark.parametrize("scheduler, workers, word", [(None, 2, "--workers"), (NOWHERE, None, "--scheduler")])
def test_a_switched_case_is_refused_on_dask_before_a_cluster_starts(monkeypatch, scheduler, workers, word):
    """Its per-sample boundary-value solves run on this process only: said before any cluster
    starts or any scheduler is contacted (DaskExecutor must not be reached)."""
    import ettcli.montecarlo.executor as E
    from ettcli.io.case import load_case
    from ettcli.errors import InputError
    from ettcli.cli.app import _validate_executor

    from conftest import CASES

    def no_cluster(*a, **k):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(E, "DaskExecutor", no_cluster)
    case = load_case(CASES / "lv_classical" / "case.yaml")
    assert case.model.controls  # the refusal is about this
    with pytest.raises(InputError, match=f"^{word}: a switched or boundary-value case"):
        _validate_executor(case, scheduler, workers, None)
