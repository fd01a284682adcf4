"""Outputs of the CLI under failure: interrupts (all of validate's outputs or none), a full
disk and unwritable paths (one line naming the output), a closed stdout pipe (a quiet exit),
and out-of-memory messages that name the setting that sized the allocation."""

from __future__ import annotations

import errno
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import h5py
import pytest
import yaml

from cli_harness import assert_one_line_error, run
from conftest import harmonic

FIXTURE = pathlib.Path(__file__).resolve().parent / "data" / "ett_format_v1.h5"


@pytest.fixture(scope="module")
def case_and_map(tmp_path_factory):
    d = tmp_path_factory.mktemp("outputs")
    case = harmonic(uncertainty={"x": {"distribution": "normal", "std": 0.01},
                                 "v": {"distribution": "uniform", "half_width": 0.02}})
    (d / "case.yaml").write_text(yaml.safe_dump(case, sort_keys=False))
    assert run("expand", d / "case.yaml", "-o", d / "map.h5", "-q").exit_code == 0
    return d / "case.yaml", d / "map.h5"


def _validate_args(case_and_map, out):
    case, m = case_and_map
    # --no-cache: no integrator cache entry is written, so the only renames are the outputs'
    return ["validate", case, m, "-n", 40, "-q", "--no-cache", "--plots", out / "figs", "--save-samples",
            out / "s.h5", "--json-file", out / "r.json"]


def _everything_under(path: pathlib.Path) -> list:
    return sorted(str(p) for p in path.rglob("*")) if path.exists() else []


def test_validate_writes_all_outputs_at_the_end(case_and_map, tmp_path):
    out = tmp_path / "new" / "out"  # directories that do not exist yet are created
    r = run(*_validate_args(case_and_map, out))
    assert r.exit_code == 0, r.output
    names = {p.name for p in out.rglob("*")}
    # (no event_states.png: the event v = 0 pins v, leaving x as the only free state, and that
    # figure needs two)
    assert {"s.h5", "r.json", "histograms.png", "trajectory.png", "error_vs_distance.png",
            "event_time.png"} <= names and "event_states.png" not in names
    assert not [n for n in names if n.startswith(".")], names  # no temporaries
    assert json.loads((out / "r.json").read_text())["samples"] == 40


def _raise_interrupt(*a, **k):
    raise KeyboardInterrupt


@pytest.mark.parametrize("stage", [
    "ettcli.montecarlo.validate.simulate",            # during the Monte Carlo: nothing staged yet
    "ettcli.montecarlo.validate.save_samples",        # writing the samples file
    "ettcli.figures.error_vs_distance",      # samples and three figures staged
    "ettcli.figures.event_time",             # the last figure
    "ettcli.cli.report.validate_table",        # everything staged, the JSON file too
])
def test_interrupted_validate_writes_nothing(case_and_map, tmp_path, monkeypatch, stage):
    monkeypatch.setattr(stage, _raise_interrupt)
    out = tmp_path / "out"
    r = run(*_validate_args(case_and_map, out))
    assert r.exit_code == 130, r.output
    assert r.stderr.strip().splitlines()[-1] == "ett: interrupted; no output was written"
    assert _everything_under(tmp_path) == [], _everything_under(tmp_path)  # no output, no temporary, no directory


def test_interrupted_validate_keeps_earlier_files_and_its_own_folder(case_and_map, tmp_path, monkeypatch):
    out = tmp_path / "out"
    (out / "figs").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    monkeypatch.setattr("ettcli.figures.event_time", _raise_interrupt)
    r = run(*_validate_args(case_and_map, out))
    assert r.exit_code == 130
    assert _everything_under(tmp_path) == [str(out), str(out / "figs"), str(out / "notes.txt")]


def test_interrupt_during_the_commit_says_what_was_written(case_and_map, tmp_path, monkeypatch):
    import ettcli.atomic as A

    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:  # the second rename of the commit
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(A.os, "replace", replace)
    out = tmp_path / "out"
    r = run(*_validate_args(case_and_map, out))
    assert r.exit_code == 130
    first = pathlib.Path(calls[0])
    line = r.stderr.strip().splitlines()[-1]
    assert line == f"ett: interrupted; these outputs were written before it, complete: {first}; nothing else was written"
    left = [p for p in out.rglob("*") if p.is_file()]
    assert left == [first]  # the one committed file, complete; no temporaries
    if first.suffix == ".h5":
        with h5py.File(first) as f:
            assert f["deviations"].shape == (40, 3)  # variables x, v, k


# ---- disk full and unwritable outputs (simulated: the tests cannot fill a disk) ----

def _enospc(self, data):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("cmd", ["expand", "propagate", "eval"])
def test_disk_full_is_one_line_naming_the_output(cmd, case_and_map, tmp_path, monkeypatch):
    case, m = case_and_map
    (tmp_path / "p.csv").write_text("x,v,k\n0,0,0\n")
    args, out, flag = {
        "expand": (["expand", case, "-o", tmp_path / "o.h5", "-q"], tmp_path / "o.h5", "--output"),
        "propagate": (["propagate", m, "-q", "--json-file", tmp_path / "r.json"], tmp_path / "r.json", "--json-file"),
        "eval": (["eval", m, tmp_path / "p.csv", "-o", tmp_path / "o.npy"], tmp_path / "o.npy", "--output"),
    }[cmd]
    monkeypatch.setattr(pathlib.Path, "write_bytes", _enospc)
    r = run(*args)
    assert_one_line_error(r, 74, flag, str(out), "disk is full", "No space left on device")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.csv"]  # nothing written, no temporary


@pytest.mark.parametrize("where,err,code,words", [
    ("mkstemp", errno.EROFS, 2, ["read-only file system", "writable disk"]),
    ("mkstemp", errno.EACCES, 2, ["permission denied", "you can write"]),
    ("replace", errno.EACCES, 2, ["permission denied"]),
    ("replace", errno.EIO, 74, ["could not write it", "check the path and the disk"]),
])
def test_unwritable_outputs_are_one_line(where, err, code, words, case_and_map, tmp_path, monkeypatch):
    import ettcli.atomic as A

    def fail(*a, **k):
        raise OSError(err, os.strerror(err))

    if where == "mkstemp":
        monkeypatch.setattr(A.tempfile, "mkstemp", fail)
    else:
        monkeypatch.setattr(A.os, "replace", fail)
    out = tmp_path / "new" / "r.json"  # its folder is created for it, and removed again
    r = run("propagate", case_and_map[1], "-q", "--json-file", out)
    assert_one_line_error(r, code, "--json-file", str(out), *words)
    assert list(tmp_path.iterdir()) == []


def test_an_output_directory_that_cannot_be_written_is_refused_before_work(case_and_map, tmp_path, monkeypatch):
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if pathlib.Path(p) == tmp_path else real(p, mode))
    r = run("propagate", case_and_map[1], "-q", "--json-file", tmp_path / "r.json")
    assert_one_line_error(r, 2, "--json-file", "cannot write in directory", str(tmp_path))
    assert "exact moments" not in r.stderr


# ---- a closed stdout: quiet, like other Unix tools ----

ENV = dict(os.environ, ETT_CACHE_DIR=tempfile.mkdtemp(prefix="ett-pipe-cache-"))


@pytest.mark.parametrize("args", [["propagate", str(FIXTURE), "--json", "-q"], ["info", str(FIXTURE)],
                                  ["eval", str(FIXTURE), "POINTS", "-o", "-"],
                                  ["expand", str(FIXTURE.parent / "harmonic_v1.yaml"), "-o", "-", "-q"]])
def test_closed_stdout_exits_quietly(args, tmp_path):
    """The reader closes the pipe before ett writes (ett needs ~1 s to start): the write
    fails with EPIPE every time. Exit 141 (128 + SIGPIPE) is what a shell reports for
    `yes | head -1`'s writer, so `set -o pipefail` scripts see ett like any other tool."""
    pts = tmp_path / "p.npy"
    import numpy as np

    np.save(pts, np.zeros((5000, 3)))
    args = [str(pts) if a == "POINTS" else a for a in args]
    p = subprocess.Popen([sys.executable, "-m", "ettcli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env=ENV)
    p.stdout.close()
    err = p.stderr.read()
    assert p.wait(timeout=120) == 141 and err == b"", err


def test_head_in_a_shell_pipe(tmp_path):
    """`ett ... | head -c1`: the first byte arrives, ett exits 0 (its output fitted the pipe
    before head closed it) or 141 (it did not), and prints nothing on stderr."""
    script = (f"set -o pipefail; {sys.executable} -m ettcli propagate {FIXTURE} --json -q 2>{tmp_path}/err "
              f"| head -c1 > {tmp_path}/first; echo ${{PIPESTATUS[0]}} > {tmp_path}/rc")
    subprocess.run(["bash", "-c", script], env=ENV, timeout=120, check=False)
    assert (tmp_path / "first").read_bytes() == b"{"
    assert int((tmp_path / "rc").read_text()) in (0, 141)
    assert (tmp_path / "err").read_bytes() == b""


# ---- out of memory: the fix fits the stage that ran out ----

def test_too_many_samples_is_named_as_the_cause(case_and_map, monkeypatch):
    # 1e13 samples of 2 variables need 160 TB: refused before any is drawn (exit 2) ...
    r = run("propagate", case_and_map[1], "-q", "--prob", "x < 0.7", "--samples", 10**13)
    assert_one_line_error(r, 2, "--samples", "GiB of memory")
    # ... and where the estimate passes but the allocation fails (a real MemoryError), the
    # error still names the samples
    monkeypatch.setattr("ettcli.uncertainty.propagate.check_sample_memory", lambda *a, **k: None)
    monkeypatch.setattr("ettcli.montecarlo.validate.check_sample_memory", lambda *a, **k: None)
    r = run("propagate", case_and_map[1], "-q", "--prob", "x < 0.7", "--samples", 10**13)
    line = assert_one_line_error(r, 3, "out of memory", "while sampling", "--samples", "settings.propagate.samples")
    assert "order" not in line
    case, m = case_and_map
    r = run("validate", case, m, "-q", "-n", 10**13)
    assert_one_line_error(r, 3, "out of memory", "--samples", "settings.validate.samples")


def test_memory_in_the_expansion_or_the_moments_names_the_order(case_and_map, tmp_path, monkeypatch):
    def oom(*a, **k):
        raise MemoryError

    monkeypatch.setattr("ettcli.engine.expansion.make_flow", oom)
    r = run("expand", case_and_map[0], "-o", tmp_path / "o.h5", "-q")
    line = assert_one_line_error(r, 3, "out of memory while expanding", "expansion.order", "expansion.variables")
    assert "--samples" not in line
    monkeypatch.setattr("ettcli.uncertainty.moments.to_latent", oom)
    r = run("propagate", case_and_map[1], "-q", "--max-moment", 8)
    assert_one_line_error(r, 3, "out of memory while computing the exact moments", "--max-moment")


def test_a_real_ctrl_c_during_the_monte_carlo_leaves_nothing(case_and_map, tmp_path):
    """SIGINT, as a terminal's Ctrl-C sends it, one second into a Monte Carlo that needs
    about 30 s (2e6 samples; 2e5 take ~3 s here): exit 130 and no output, no folder."""
    import signal

    case, m = case_and_map
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "ettcli", "validate", str(case), str(m), "-n", "2000000", "--plots",
                          str(out / "figs"), "--json-file", str(out / "r.json"), "--save-samples", str(out / "s.h5")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                         # a shell's background job inherits SIGINT ignored; a terminal's ett would not
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = ""
    while "building the system" not in seen:  # the Monte Carlo starts right after this line
        line = p.stderr.readline()
        assert line, f"ett ended early: {seen}"
        seen += line
    import time

    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "ett: interrupted; no output was written"
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_ctrl_c_with_dask_workers_is_one_line(case_and_map, tmp_path):
    """With --workers, a terminal's Ctrl-C reaches the worker processes too, and each printed its
    asyncio runner's tracebacks (~100 lines for two; a review): they now ignore SIGINT (Dask
    preload), and the parent stops and closes the cluster. SIGINT (to the process group, as a
    terminal sends it) 1 s into the Monte Carlo: exit 130, no traceback, nothing written."""
    import signal
    import time

    pytest.importorskip("distributed")
    case, m = case_and_map
    out = tmp_path / "r.json"
    p = subprocess.Popen([sys.executable, "-m", "ettcli", "validate", str(case), str(m), "-n", "4000000",
                          "--workers", "2", "--json-file", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = ""
    while "Monte Carlo:" not in seen:  # the cluster is up and its workers are working
        line = p.stderr.readline()
        assert line, f"ett ended early: {seen}"
        seen += line
    time.sleep(1.0)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "ett: interrupted; no output was written", err
    assert not out.exists()


def test_no_output_replaces_a_file_the_command_reads_even_with_force(case_and_map, tmp_path):
    """`ett generate CASE -o CASE --force` wrote HDF5 over the case file. An output that is (or
    links to) one of the command's inputs - the case, the ETT file, the points, a weights or
    data file read on the way - is refused, --force or not, and the input is left as it was."""
    case, m = case_and_map
    d = tmp_path / "w"
    d.mkdir()
    c, e = d / "case.yaml", d / "map.h5"
    c.write_bytes(case.read_bytes())
    e.write_bytes(m.read_bytes())
    (d / "link.yaml").symlink_to(c)
    (d / "p.csv").write_text("x,v\n0.001,0.0\n")
    before = {p: p.read_bytes() for p in (c, e, d / "p.csv")}
    for args, words in [
        (["expand", c, "-o", c, "--force", "-q"], ["--output", "is the case file"]),
        (["expand", c, "-o", d / "link.yaml", "--force", "-q"], ["--output", "is the case file"]),
        (["propagate", e, "--json-file", e, "--force"], ["--json-file", "is the ETT file"]),
        (["validate", c, e, "-n", 20, "--json-file", c, "--force", "-q"], ["--json-file", "is the case file"]),
        (["eval", e, d / "p.csv", "-o", d / "p.csv", "--force"], ["--output", "is the POINTS file"]),
    ]:
        assert_one_line_error(run(*args), 2, *words)
    assert {p: p.read_bytes() for p in before} == before


class _RawStdout:
    """stdout's binary layer as PYTHONUNBUFFERED=1 makes it: a raw file whose write may take
    only part of the data (at most ``chunk`` bytes here) and says how much."""

    def __init__(self, chunk=None, fail_after=None):
        self.data, self.chunk, self.fail_after = bytearray(), chunk, fail_after

    def write(self, b):
        if self.fail_after is not None and len(self.data) >= self.fail_after:
            raise OSError(28, "No space left on device")
        n = len(b) if self.chunk is None else min(self.chunk, len(b))
        self.data += bytes(b[:n])
        return n

    def flush(self):
        pass


def test_stdout_gets_every_byte_of_a_result_when_writes_are_partial(monkeypatch):
    """One write() of 20 MB to a raw stdout took 65,536 bytes and ett exited 0 (a review)."""
    import types

    from ettcli.atomic import write_stdout

    raw = _RawStdout(chunk=4096)
    monkeypatch.setattr(sys, "stdout", types.SimpleNamespace(buffer=raw))
    data = os.urandom(100_000)
    write_stdout(data)
    assert bytes(raw.data) == data


def test_a_full_disk_behind_stdout_is_exit_74_not_an_internal_error(monkeypatch):
    import types

    from ettcli.atomic import OutputWriteError, write_stdout

    monkeypatch.setattr(sys, "stdout", types.SimpleNamespace(buffer=_RawStdout(chunk=4096, fail_after=8192)))
    with pytest.raises(OutputWriteError, match=r"stdout: could not be written \(No space left on device\)") as e:
        write_stdout(b"x" * 100_000)
    assert e.value.exit_code == 74


def test_expand_refuses_to_write_binary_to_a_terminal(case_and_map, monkeypatch, tmp_path):
    monkeypatch.setattr("ettcli.cli.app._stdout_is_terminal", lambda: True)
    assert_one_line_error(run("expand", case_and_map[0], "-o", "-"), 2, "--output", "terminal", "ett propagate -")


def test_an_output_directory_that_refuses_files_is_found_before_the_work(case_and_map, monkeypatch, tmp_path):
    """os.access says yes for root and for file systems that refuse writes for their own
    reasons; validate then ran its whole Monte Carlo and failed at the end (--plots: an internal
    error). Outputs are now probed by creating a file; here the file system refuses it."""
    import ettcli.atomic as atomic

    def refuse(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(atomic.tempfile, "mkstemp", refuse)
    for flag, target in (("--plots", tmp_path / "figs"), ("--json-file", tmp_path / "r.json"),
                         ("--save-samples", tmp_path / "s.h5")):
        r = run("validate", *case_and_map, "-n", 100, flag, target)
        line = assert_one_line_error(r, 2, flag, "cannot write in directory")
        assert "Monte Carlo" not in r.stderr, line  # nothing ran


def test_files_derived_from_a_map_record_their_provenance(case_and_map, tmp_path):
    """The samples file of validate had only case_name and seed, and eval's HDF5 output no
    attribute at all (a review): both now tie themselves to the map and the software."""
    case, m = case_and_map
    with h5py.File(m) as f:
        sha = f.attrs["case_sha256"]
    (tmp_path / "p.csv").write_text("x,v,k\n0.001,0.0,0.0\n0.0,0.002,0.0\n")
    assert run("eval", m, tmp_path / "p.csv", "-o", tmp_path / "o.h5").exit_code == 0
    assert run("validate", case, m, "-n", 64, "--save-samples", tmp_path / "s.h5", "-q").exit_code == 0
    for name, count in (("o.h5", ("points_count", 2)), ("s.h5", ("samples", 64))):
        with h5py.File(tmp_path / name) as f:
            a = dict(f.attrs)
        assert a["case_sha256"] == sha and a[count[0]] == count[1], a
        for key in ("case_name", "map_created", "weights_sha256", "created", "ettcli_version", "heyoka_version",
                    "numpy_version"):
            assert key in a, (name, key)
