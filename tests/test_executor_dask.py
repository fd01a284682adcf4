"""The executor layer (ettcli.montecarlo.executor): seeded chunks, local threads and Dask, identical bytes.

The Dask tests share one 2-process LocalCluster started by ett's own DaskExecutor (module
fixture), plus the one that ``ett validate --workers 2`` starts itself; together they take
about half a minute on a loaded 2-core machine.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time

import numpy as np
import pytest

from cli_harness import run
from conftest import harmonic
from ettcli import build_system, load_case
from ettcli.uncertainty.distributions import input_model
from ettcli.montecarlo.executor import LocalExecutor, chunk_bounds, chunk_seed
from ettcli.montecarlo.simulate import simulate
from ettcli.model.problem import problem_from_case
from ettcli.montecarlo.validate import draw_samples

distributed = pytest.importorskip("distributed")  # the 'test' extra installs it; CI always runs these

UNC = {"x": {"distribution": "normal", "std": 0.01}, "v": {"distribution": "normal", "std": 0.01},
       "k": {"distribution": "uniform", "half_width": 0.05}}


@pytest.fixture(scope="module")
def case_files(tmp_path_factory):
    """A harmonic-oscillator case with small chunks (many of them), and its ETT file."""
    import yaml

    d = tmp_path_factory.mktemp("dask")
    c = d / "case.yaml"
    c.write_text(yaml.safe_dump(harmonic(uncertainty=UNC, settings={"validate": {"chunk_size": 64}}),
                                sort_keys=False))
    assert run("expand", c, "-o", d / "h.h5", "-q").exit_code == 0
    return c, d / "h.h5"


@pytest.fixture(scope="module")
def dask_executor():
    """ett's DaskExecutor on a LocalCluster of 2 worker processes (what --workers 2 starts)."""
    from ettcli.montecarlo.executor import DaskExecutor

    ex = DaskExecutor(workers=2)
    yield ex
    ex.close()


def _system(case_path):
    system = build_system(load_case(case_path))
    return system, problem_from_case(system)


# --------------------------------------------------------------------------- seeds and chunks
def test_chunk_seed_is_the_spawned_child_and_chunks_cover_the_samples():
    # the reference: numpy's own SeedSequence.spawn, which chunk_seed must equal without spawning k children
    for seed in (0, 20240917):
        kids = np.random.SeedSequence(seed).spawn(6)
        for k in (0, 1, 5):
            assert np.array_equal(chunk_seed(seed, k).generate_state(8), kids[k].generate_state(8))
    assert chunk_bounds(10, 4) == [(0, 4), (4, 8), (8, 10)]
    assert chunk_bounds(8, 4) == [(0, 4), (4, 8)]


def test_a_chunks_draws_depend_on_the_seed_and_its_index_only(case_files):
    model = input_model(load_case(case_files[0]).model.uncertainty, ["x", "v", "k"], "u")
    z3, d3 = draw_samples(model, 7, 3 * 512, 512)
    z2, d2 = draw_samples(model, 7, 2 * 512 + 5, 512)
    assert np.array_equal(d3[: 2 * 512], d2[: 2 * 512])  # more samples: the first chunks unchanged
    assert d2.shape == (2 * 512 + 5, 3)  # (a partial chunk draws variable by variable: not a prefix of a whole one)
    assert not np.array_equal(draw_samples(model, 8, 512, 512)[1], d3[:512])  # another seed, other draws
    # chunks are independent streams: the sample correlation of two chunks' standard normals is
    # N(0, 1/n) for independent draws; 4.5 standard errors is a false alarm once in ~1.5e5 runs
    r = np.corrcoef(z3[:512, 0], z3[512:1024, 0])[0, 1]
    assert abs(r) < 4.5 / np.sqrt(512), r
    # and each is standard normal: its mean within 4.5 standard errors of 0
    assert abs(z3[:, 0].mean()) < 4.5 / np.sqrt(len(z3))


def test_local_results_do_not_depend_on_threads_or_chunking(case_files):
    system, pb = _system(case_files[0])
    dev = np.random.default_rng(5).normal(scale=0.01, size=(301, 3))  # 301: a partial last batch
    ref_out, ref_hit = simulate(system, pb, dev, batch=8, executor=LocalExecutor(1), chunk_size=8)
    assert ref_hit.all()
    for threads, chunk in ((1, 2048), (2, 64), (3, 16), (2, 296)):
        out, hit = simulate(system, pb, dev, batch=8, executor=LocalExecutor(threads), chunk_size=chunk)
        assert out.tobytes() == ref_out.tobytes() and np.array_equal(hit, ref_hit), (threads, chunk)
    # the outputs are the event states: v = 0 there, and x**2 + v**2/k is conserved (the
    # amplitude); integrator tolerance eps gives both to ~1e-15 of the O(1) amplitude
    x0, v0 = pb.x0[0] + dev[:, 0], pb.x0[1] + dev[:, 1]
    k = pb.pars[0] + dev[:, 2]
    amp = np.sqrt(x0**2 + v0**2 / k)
    i_x = pb.outputs.index("x")
    np.testing.assert_allclose(np.abs(ref_out[:, i_x]), amp, rtol=0, atol=1e-13)


# --------------------------------------------------------------------------- Dask
def test_the_local_cluster_listens_on_loopback_only(dask_executor):
    import psutil

    client = dask_executor.client
    info = client.scheduler_info()
    addrs = [info["address"], *info["workers"]]
    assert len(info["workers"]) == 2
    assert all(a.startswith("tcp://127.0.0.1:") for a in addrs), addrs
    pids = {os.getpid(), *client.run(os.getpid).values()}
    pids |= {c.pid for c in psutil.Process().children(recursive=True)}  # nannies and workers
    listening = [(p, c.laddr) for p in pids for c in psutil.Process(p).net_connections("inet")
                 if c.status == psutil.CONN_LISTEN]
    ports = {int(a.rsplit(":", 1)[1]) for a in addrs}
    assert ports <= {a.port for _, a in listening}, "the check must see the cluster's own sockets"
    assert all(a.ip == "127.0.0.1" for _, a in listening), listening


def test_no_gc_callback_in_this_process_can_swallow_a_ctrl_c(dask_executor):
    """The local cluster's scheduler runs in this process and hooked a diagnosis into Python's gc
    callbacks; a Ctrl-C landing while one ran became a KeyboardInterrupt that Python swallowed
    ("Exception ignored in"), and `ett validate --workers 2` exited 0 (CI, once). The executor
    removes it."""
    import gc

    assert dask_executor.cluster is not None
    assert not [cb for cb in gc.callbacks if "distributed" in getattr(cb, "__module__", "") + repr(cb)], gc.callbacks


def test_validate_on_two_worker_processes_gives_the_local_bytes(case_files, tmp_path):
    c, h5 = case_files
    args = ["validate", c, h5, "-n", 1000, "-q", "--json"]
    local = run(*args)
    assert local.exit_code == 0, local.output
    one = run(*args, "--threads", 1)
    workers = run(*args, "--workers", 2, "--json-file", tmp_path / "w.json")
    assert workers.exit_code == 0, workers.output
    assert json.loads(local.stdout)["samples"] == 1000  # 16 chunks of 64 (the last of 40)
    assert workers.stdout == local.stdout == one.stdout
    assert (tmp_path / "w.json").read_text() == local.stdout


def test_validate_against_a_scheduler_gives_the_local_bytes(case_files, dask_executor):
    c, h5 = case_files
    args = ["validate", c, h5, "-n", 700, "-q", "--json", "--prob", "v < 0"]
    local = run(*args)
    remote = run(*args, "--scheduler", dask_executor.client.scheduler.address)
    assert remote.exit_code == 0, remote.output
    assert remote.stdout == local.stdout


@contextlib.contextmanager
def _calling(fn):
    """A progress reporter whose bar calls ``fn(count)`` at each completed chunk."""

    class P:
        done = 0

        @contextlib.contextmanager
        def bar(self, text, total):
            P.total = total

            def advance(n=1, info=None):
                P.done += n
                fn(P.done)

            yield advance

    yield P()


def test_a_killed_worker_process_changes_nothing(case_files, dask_executor):
    system, pb = _system(case_files[0])
    dev = np.random.default_rng(11).normal(scale=0.01, size=(2400, 3))
    ref_out, ref_hit = simulate(system, pb, dev, batch=8, executor=LocalExecutor(2), chunk_size=40)
    client = dask_executor.client
    pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    killed = []

    def kill_once(done):
        if not killed:
            killed.append(done)
            os.kill(victim, signal.SIGKILL)

    with _calling(kill_once) as prog:
        out, hit = simulate(system, pb, dev, batch=8, executor=dask_executor, chunk_size=40, progress=prog)
    assert killed == [1] and prog.total == 60  # killed after the first of 60 chunks: mid-run
    assert out.tobytes() == ref_out.tobytes() and np.array_equal(hit, ref_hit)
    # the victim is gone (its nanny started another worker); the cluster still has two
    client.wait_for_workers(2, timeout=60)
    assert victim not in client.run(os.getpid).values()


def test_ctrl_c_cancels_the_futures_writes_nothing_and_exits_130(case_files, dask_executor, tmp_path, monkeypatch):
    import ettcli.montecarlo.executor as E

    c, h5 = case_files
    real_bar = E.bar

    @contextlib.contextmanager
    def interrupting_bar(progress, text, total):
        with real_bar(progress, text, total):
            def advance(n=1, info=None):
                raise KeyboardInterrupt

            yield advance

    monkeypatch.setattr(E, "bar", interrupting_bar)
    out = tmp_path / "r.json"
    scheduler = dask_executor.cluster.scheduler
    r = run("validate", c, h5, "-n", 2000, "--json-file", out, "--save-samples", tmp_path / "s.h5",
            "--scheduler", scheduler.address)
    assert r.exit_code == 130, r.output
    assert "interrupted" in r.stderr and "no output was written" in r.stderr
    assert not out.exists() and not (tmp_path / "s.h5").exists() and not list(tmp_path.iterdir())
    # the run's futures were cancelled and its plugin removed: nothing of it is left on the cluster
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(str(k).startswith("ett-") for k in scheduler.tasks):
        time.sleep(0.1)
    assert not [k for k in scheduler.tasks if str(k).startswith("ett-")]
    assert not [n for n in scheduler.worker_plugins if n.startswith("ett-")]


def test_a_chunk_that_kills_every_worker_it_runs_on_is_one_error(dask_executor):
    """Past the scheduler's allowed failures a chunk is given up: exit 3 naming it, not a hang.
    (Last in the file: the killed worker restarts while nothing else needs it.)"""
    from types import SimpleNamespace

    from ettcli.errors import NumericalError

    scheduler = dask_executor.cluster.scheduler
    allowed = scheduler.allowed_failures
    scheduler.allowed_failures = 0  # the first death gives the chunk up (the default allows 3)
    try:
        job = SimpleNamespace(key="killer", setup=lambda first: None, run=lambda state, item: os._exit(1))
        with pytest.raises(NumericalError, match="chunk 0 of 1 killed the Dask workers"):
            dask_executor.map(job, [0])
    finally:
        scheduler.allowed_failures = allowed
    assert not [n for n in scheduler.worker_plugins if n.startswith("ett-")]


def test_a_ctrl_c_between_thread_starts_leaves_no_thread_running(monkeypatch):
    """A Ctrl-C that lands while the local executor starts its threads (Thread.start waits for
    the new thread, so under load the signal can arrive there) must not return while a started
    thread is still working: at exit, a thread inside heyoka aborts the process ('terminate
    called') instead of exiting with 130. The second start raises; the first thread, busy in its
    setup, must have ended by the time the KeyboardInterrupt reaches the caller."""
    import threading
    import time

    from ettcli.montecarlo.executor import LocalExecutor

    class SlowJob:
        def setup(self, first):
            time.sleep(0.3)  # a thread inside a long native call
            return None

        def run(self, state, item):
            time.sleep(0.01)
            return item

    started = []
    real_start = threading.Thread.start

    def start(self):
        if getattr(getattr(self, "_target", None), "__module__", "") != "ettcli.workers":
            return real_start(self)  # another thread (a Dask nanny's of the module's cluster): not ours
        started.append(self)
        if len(started) == 2:
            raise KeyboardInterrupt
        real_start(self)

    monkeypatch.setattr(threading.Thread, "start", start)
    with pytest.raises(KeyboardInterrupt):
        LocalExecutor(threads=2).map(SlowJob(), list(range(8)))
    assert len(started) == 2
    assert not started[0].is_alive()  # joined before the interrupt was re-raised


def test_collocation_pieces_on_two_worker_processes_are_the_serial_solutions(dask_executor, tmp_path, monkeypatch):
    """CasADi holds the GIL while IPOPT solves, so ``ett generate``'s collocation runs in
    parallel only on processes: the continuation chain's pieces (here of 2, patched from 50;
    cut by the client) solved on the 2-worker cluster give the same solutions, bit for bit and
    in the same order, as the serial chain, and the same HDF5 datasets."""
    import h5py

    pytest.importorskip("casadi")
    from ettcli.generators import collocation as C
    from ettcli.io.case import load_case
    from conftest import CASES

    monkeypatch.setattr(C, "CHAIN_PIECE", 2)
    case = load_case(CASES / "drone_racing" / "case.yaml")
    serial = C.generate(case, tmp_path / "serial.h5", trajectories=5, seed=3)
    dask = C.generate(case, tmp_path / "dask.h5", trajectories=5, seed=3, executor=dask_executor)
    assert len(serial.solutions) == len(dask.solutions) == 5
    for a, b in zip(serial.solutions, dask.solutions):
        assert np.array_equal(a.x0, b.x0) and np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    with h5py.File(tmp_path / "serial.h5") as fs, h5py.File(tmp_path / "dask.h5") as fd:
        for name in ("inputs", "outputs", "t", "trajectory"):
            assert np.array_equal(fs[name][()], fd[name][()]), name


def test_bgoe_on_two_worker_processes_writes_the_local_file(dask_executor, tmp_path, monkeypatch):
    """BGOE's chunks of draws (its Pontryagin system and batch integrator go to the workers
    once, in the job: one plugin registration for 10 chunks, where the waves of 8 chunks
    registered it twice) give the same datasets on the 2-process cluster as on local threads."""
    import h5py

    from ettcli.generators.bgoe import BgoeSpec, generate
    from ettcli.io.case import load_case

    (tmp_path / "m.csv").write_text("x,y,z,GM\n0.3,0,0,0.5\n-0.3,0.1,0,0.4\n")
    case_yaml = {"name": "bgoe_dask", "state": ["x", "y", "z", "vx", "vy", "vz", "m"],
                 "parameters": {"w": 0.5, "Tmax": 1.0, "c": 2.0, "u": 0.0, "ix": 0.0, "iy": 0.0, "iz": 1.0},
                 "gravity": {"kind": "mascons", "file": "m.csv", "position": ["x", "y", "z"],
                             "acceleration": ["gx", "gy", "gz"]},
                 "dynamics": {"x": "vx", "y": "vy", "z": "vz", "vx": "gx + 2*w*vy + w**2*x + Tmax*u*ix/m",
                              "vy": "gy - 2*w*vx + w**2*y + Tmax*u*iy/m", "vz": "gz + Tmax*u*iz/m",
                              "m": "-Tmax*u/c"},
                 "initial_state": {"x": 0.0, "y": 0.0, "z": 1.2, "vx": 0.0, "vy": 0.0, "vz": 0.0, "m": 1.0},
                 "event": {"time": 1.0}, "expansion": {"variables": ["x"], "order": 1}}
    import yaml

    (tmp_path / "case.yaml").write_text(yaml.safe_dump(case_yaml))
    case = load_case(tmp_path / "case.yaml")
    spec = BgoeSpec(throttle="u", direction=["ix", "iy", "iz"], mass="m", mass_flow="Tmax/c",
                    target=dict(x=0.1, y=-0.2, z=1.2, vx=0.0, vy=0.0, vz=-0.05), final_mass=(0.5, 1.0),
                    duration=1.5, points_per_arc=25, arcs=10, region="x**2 + y**2 + z**2 - 0.6**2", seed=3)
    client = dask_executor.client
    registered = []
    real = client.register_plugin
    monkeypatch.setattr(client, "register_plugin", lambda plugin, name=None: registered.append(name) or real(
        plugin, name=name))
    local = generate(case, spec, tmp_path / "local.h5", chunk_arcs=1)
    dask = generate(case, spec, tmp_path / "dask.h5", chunk_arcs=1, executor=dask_executor)
    assert local["arcs"] == dask["arcs"] == 10 and "Dask" in dask["executor"] and len(registered) == 1
    with h5py.File(tmp_path / "local.h5") as fl, h5py.File(tmp_path / "dask.h5") as fd:
        for name in ("inputs", "outputs", "costates", "arc", "t"):
            assert np.array_equal(fl[name][()], fd[name][()]), name


def _square_job():
    """A job whose result is its item squared; ``setups`` counts its working states (locally)."""
    from types import SimpleNamespace

    setups = []
    job = SimpleNamespace(key="square", setup=lambda first: setups.append(first) or "state",
                          run=lambda state, item: (state, item * item))
    return job, setups


def test_local_imap_reads_items_lazily_in_order_on_one_working_state():
    """One thread: one working state (the job's own, first=True) for the whole stream, each
    item taken only after the previous result is consumed; two threads: windows of map, the
    same results in item order."""
    job, setups = _square_job()
    pulled = []

    def items():
        for i in range(7):
            pulled.append(i)
            yield i

    stream = LocalExecutor(threads=1).imap(job, items())
    assert next(stream) == ("state", 0) and pulled == [0]
    assert next(stream) == ("state", 1) and pulled == [0, 1]
    assert [r for _, r in stream] == [4, 9, 16, 25, 36] and setups == [True]
    got = list(LocalExecutor(threads=2).imap(job, iter(range(11)), window=3))
    assert [r for _, r in got] == [i * i for i in range(11)]


def test_dask_imap_installs_the_job_once_keeps_a_window_in_flight_and_cancels_on_close(dask_executor, monkeypatch):
    """The job goes to the workers once for the whole stream (one plugin registration, against
    one per wave before: BGOE's 7 MB integrator shipped and unpickled at every wave); at most
    ``window`` items are taken ahead of the consumer; results come in item order; closing the
    stream early cancels what is in flight and removes the plugin."""
    job, _ = _square_job()
    client = dask_executor.client
    registered = []
    real = client.register_plugin
    monkeypatch.setattr(client, "register_plugin", lambda plugin, name=None: registered.append(name) or real(
        plugin, name=name))
    pulled = []

    def items():
        for i in range(40):
            pulled.append(i)
            yield i

    stream = dask_executor.imap(job, items(), window=3)
    assert next(stream)[1] == 0 and len(pulled) <= 4  # 3 in flight, one more once the first was taken
    assert [next(stream)[1] for _ in range(5)] == [1, 4, 9, 16, 25]
    assert len(pulled) <= 6 + 3
    stream.close()
    assert len(registered) == 1
    scheduler = dask_executor.cluster.scheduler
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(str(k).startswith("ett-") for k in scheduler.tasks):
        time.sleep(0.1)
    assert not [k for k in scheduler.tasks if str(k).startswith("ett-")]
    assert not [n for n in scheduler.worker_plugins if n.startswith("ett-")]
    assert [r for _, r in dask_executor.imap(job, range(9))] == [i * i for i in range(9)]


def test_workers_are_waited_for_through_ctrl_c():
    """A Ctrl-C while the caller waits: every worker has returned when KeyboardInterrupt reaches
    the caller (ett must not exit while a thread is inside heyoka: 'terminate called', exit 134;
    a review saw it in 1 of 10 Ctrl-Cs of validate, Thread.is_alive() having said a running
    thread had stopped). The wait uses the workers' own flags, not is_alive()."""
    import _thread
    import threading
    import time

    from ettcli.workers import Workers

    stop = threading.Event()
    finished = []

    def target(k):
        # pieces of 10 ms, the stop flag polled between them, for up to 4 s: the Ctrl-C (at 0.05 s)
        # must come while the caller waits; 0.4 s let the workers finish first on a loaded machine
        # (the timer thread not scheduled in time: DID NOT RAISE, once, beside another pytest run)
        for _ in range(400):
            if stop.is_set():
                break
            time.sleep(0.01)
        time.sleep(0.05 * k)  # the last piece: returns a while after the stop
        finished.append(k)

    import signal

    # interrupt_main does nothing unless Python's own SIGINT handler is installed, and Python does
    # not install it in a process started with SIGINT ignored: a background job of a shell without
    # job control inherits SIG_IGN (POSIX), as the CI's runner starts the suite (the test read "DID
    # NOT RAISE" there). The test installs Python's handler for its duration.
    before = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        pool = Workers(target, range(3), stop)
        pool.start()
        threading.Timer(0.05, _thread.interrupt_main).start()
        with pytest.raises(KeyboardInterrupt):
            pool.wait()
    finally:
        signal.signal(signal.SIGINT, before)
    assert stop.is_set() and sorted(finished) == [0, 1, 2]


def test_ett_s_dask_worker_processes_leave_ctrl_c_to_the_parent():
    """The preload of ett's LocalCluster workers: SIGINT ignored in the worker process."""
    import signal

    from ettcli.montecarlo.dask_worker import dask_setup

    before = signal.getsignal(signal.SIGINT)
    try:
        dask_setup(None)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
