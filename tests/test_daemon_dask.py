"""The daemon's jobs on a Dask cluster (``[workers] dask``, docs/scale-out.md).

A real ``LocalCluster`` (two worker processes, TCP on loopback) serves the module; the
scheduler-loss test runs its own scheduler and worker as processes (``dask scheduler``,
``dask worker``) so it can kill them. Every print is compared bit for bit with what the
local path makes (the pipeline's functions, which the local workers run) and, for the queue,
with what the same daemon records when it runs its local worker processes.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import halftone
from printerd import pipeline
from printerd.daemon.config import ConfigError, parse_config
from printerd.testing import DaemonProcess, printer_table, small_document, wait_until


DPI = 150
BAND_ROWS = 8
SWATH_ROWS = 16       # 2 bands a swath: a 120-row page is 8 swaths, so the error rows travel 7 times
SIZES = [(40, 30), (36, 34), (44, 26)]
TERMINAL = ("completed", "aborted", "canceled")
SETTINGS = (f'[mapping]\nmethod = "clip"\nclusters = 4\nseed = 0\n'
            f'[halftone]\nband-rows = {BAND_ROWS}\n')
#: The large page: the cluster mapping, its pass in bands of PASS_ROWS document rows (a
#: 64 x 96 page: 6 bands, each a task of its own on the cluster)
BIG_SIZE = (64, 96)
PASS_ROWS = 16
#: The streamed page of the scheduler-loss test: 576 rows of dots, 36 swaths
STREAMED_SIZE = (64, 192)
BIG_MAPPING = dict(method="cluster", n_clusters=4, seed=0, params=(("band_rows", PASS_ROWS),))


def _printers(root: Path) -> str:
    """Simulated printers ``sim`` (clip mapping) and ``big`` (the cluster mapping in bands),
    recording into ``root/printed-sim`` and ``root/printed-big``."""
    big = (f'[printers.big.mapping]\nmethod = "cluster"\nclusters = 4\nseed = 0\n'
           f'params = {{ band_rows = {PASS_ROWS} }}\n')
    return (printer_table("sim", dpi=DPI, sim_options=("--record", str(root / "printed-sim")))
            + printer_table("big", dpi=DPI, sim_options=("--record", str(root / "printed-big")), extra=big))


def _daemon(root: Path, workers: str = "", env: dict | None = None) -> DaemonProcess:
    return DaemonProcess(root, extra=SETTINGS + workers, printers=_printers(root), env=env)


def _expected(document: bytes, folder: Path, settings: pipeline.MapSettings):
    """The local path: map_document and halftone_to_folder in this process."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "doc.svbrdf"
    path.write_bytes(document)
    mapped = pipeline.map_document(path, "alps-reference", settings)
    out = pipeline.halftone_to_folder(mapped, "alps-reference", folder / "sep", dpi=DPI,
                                      settings=pipeline.HalftoneSettings(band_rows=BAND_ROWS))
    return halftone.read_separations(out)


def _assert_same(got, exp, what: str) -> None:
    assert got.shape == exp.shape and got.print_order == exp.print_order, what
    for ink in exp.print_order:
        np.testing.assert_array_equal(got.planes[ink], exp.planes[ink], err_msg=f"{what}: {ink}")


def _recorded(record: Path) -> set[str]:
    return {p.name for p in record.iterdir()} if record.exists() else set()


def _printed_once(record: Path, finals: list[dict], earlier: set[str] = frozenset()) -> list:
    """Each job recorded once and complete, and no other recording but the ``earlier``
    ones: their separations."""
    assert sorted(_recorded(record) - set(earlier)) == sorted(f"job-{f['printed_job_id']}" for f in finals), \
        "a job printed twice or not at all"
    return [halftone.read_separations(record / f"job-{f['printed_job_id']}") for f in finals]


def _final(client, job_id: int, timeout: float = 120.0) -> dict:
    return wait_until(lambda: (lambda j: j if j["state"] in TERMINAL else None)(client.job(job_id)),
                      timeout=timeout, every=0.05, message=f"job {job_id} finished")


def _workers_text(cluster) -> str:
    return f'[workers]\ndask = "{cluster.scheduler_address}"\nswath-rows = {SWATH_ROWS}\n'


@pytest.fixture(scope="module")
def documents(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dask-docs")
    docs = [small_document(seed, size) for seed, size in enumerate(SIZES)]
    return [(d, _expected(d, folder / f"clip-{i}", pipeline.MapSettings(method="clip", n_clusters=4))) for i, d in enumerate(docs)]


@pytest.fixture(scope="module")
def big_document(tmp_path_factory):
    """The large page (several bands of the cluster mapping's pass) and its local-path print."""
    document = small_document(7, BIG_SIZE)
    return document, _expected(document, tmp_path_factory.mktemp("dask-big"), pipeline.MapSettings(**BIG_MAPPING))


@pytest.fixture(scope="module")
def cluster():
    """One LocalCluster for the module: two worker processes, one thread each, loopback TCP.

    Each nanny sets its workers' environment (``OPENBLAS_NUM_THREADS=1``, ...) in this
    process too, before every start of a worker: it is put back after the module, so that
    the daemons later tests start do not inherit it.
    """
    from distributed import LocalCluster

    environ = dict(os.environ)
    try:
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", protocol="tcp",
                          dashboard_address=None) as c:
            yield c
    finally:
        os.environ.clear()
        os.environ.update(environ)


# --- the swath chain (no cluster) ------------------------------------------------------------

def test_swaths_carrying_the_error_rows_make_the_one_pass_dots(documents):
    from printerd.daemon import tasks

    document, expected = documents[0]
    half = {"band_rows": BAND_ROWS, "method": "ostromoukhov", "resample": "bilinear", "limits": {}}
    mapped = tasks.map_task(document, "doc", "alps-reference", pipeline.MapSettings(method="clip").as_dict())
    page = tasks.page_task(mapped, "alps-reference", DPI, half, {})
    height = page["shape"][0]
    assert list(page["shape"]) == list(expected.shape)

    def chain(carry: bool) -> dict[str, np.ndarray]:
        previous, parts = None, []
        for y0 in range(0, height, SWATH_ROWS):
            swath = tasks.halftone_swath_task(mapped, "alps-reference", DPI, half, (y0, min(height, y0 + SWATH_ROWS)),
                                              previous if carry else None)
            assert swath.nbytes == len(page["print_order"]) * swath.rows * -(-swath.width // 8)
            parts.append(tasks.unpack_planes(swath))
            previous = swath
        return {ink: np.concatenate([p[ink] for p in parts]) for ink in page["print_order"]}

    got = chain(carry=True)
    for ink in expected.print_order:
        np.testing.assert_array_equal(got[ink], expected.planes[ink], err_msg=ink)
    # and the carried error is what makes them so: fresh swaths put other dots at their seams
    fresh = chain(carry=False)
    assert any(not np.array_equal(fresh[ink], expected.planes[ink]) for ink in expected.print_order)
    with pytest.raises(ValueError, match="does not follow"):
        swath = tasks.halftone_swath_task(mapped, "alps-reference", DPI, half, (0, SWATH_ROWS), None)
        tasks.halftone_swath_task(mapped, "alps-reference", DPI, half, (2 * SWATH_ROWS, 3 * SWATH_ROWS), swath)
    with pytest.raises(ValueError, match="multiples of band_rows"):
        next(halftone.resample_bands(mapped.weights, expected.shape, band_rows=BAND_ROWS, rows=(3, 16)))


# --- config ------------------------------------------------------------------------------

@pytest.mark.parametrize("workers, message", [
    ('dask = "tcp://host"', r"workers\.dask: 'tcp://host' is not \"tcp://HOST:PORT\""),
    ('dask = "local:0"', r"workers\.dask: 'local:0': N must be in 1\.\.256"),
    ('dask = "tcp://h:70000"', r"the port must be in 1\.\.65535"),
    ('dask = "local:2"\nfallback = "later"', r"workers\.fallback: 'later': must be \"local\" or \"wait\""),
    ('processes = 0', r"workers\.processes: must be a positive integer"),
    ('dask = "local:2"\nthreads = 4', r"workers\.threads: unknown key"),
    ('swath-rows = 0', r"workers\.swath-rows: must be a positive integer"),
])
def test_bad_workers_tables_are_refused_naming_the_key(workers, message):
    import tomllib

    with pytest.raises(ConfigError, match=message):
        parse_config(tomllib.loads("[workers]\n" + workers), "printerd.toml")


def test_workers_table_and_integer_forms():
    import tomllib

    cfg = parse_config(tomllib.loads('[workers]\nprocesses = 3\ndask = "tcp://10.0.0.5:8786"\nfallback = "wait"\n'))
    assert (cfg.workers, cfg.dask, cfg.dask_fallback, cfg.swath_rows) == (3, "tcp://10.0.0.5:8786", "wait", 512)
    cfg = parse_config(tomllib.loads("workers = 2\n"))
    assert (cfg.workers, cfg.dask) == (2, None)


# --- the daemon on the cluster --------------------------------------------------------------

@pytest.fixture(scope="module")
def dask_daemon(tmp_path_factory, cluster):
    """``printerd serve`` on the module's cluster, for the tests that do not break it."""
    with _daemon(tmp_path_factory.mktemp("dask-daemon"), _workers_text(cluster)) as daemon:
        yield daemon


def test_a_queue_on_the_cluster_prints_bit_identical_to_the_local_workers(tmp_path, cluster, dask_daemon, documents,
                                                                           big_document):
    """Three small pages (clip mapping, one task each) and a large one whose cluster
    mapping runs as band tasks on both workers: every print is the local workers' dots."""
    recordings, big = {}, {}
    with _daemon(tmp_path / "local") as local:
        for mode, daemon in (("local", local), ("dask", dask_daemon)):
            client = daemon.client(timeout=30)
            status = client.status()
            assert status["executor"]["kind"] == mode
            if mode == "dask":
                assert status["executor"]["state"] == "connected"
                assert len(status["executor"]["workers"]) == 2
                before = status["executor"]
            big_job = client.submit(big_document[0], printer="big")
            jobs = [client.submit(doc) for doc, _ in documents]
            finals = [_final(client, j["id"]) for j in jobs]
            big_final = _final(client, big_job["id"])
            assert [f["state"] for f in finals + [big_final]] == ["completed"] * (len(jobs) + 1), finals + [big_final]
            recordings[mode] = _printed_once(daemon.root / "printed-sim", finals)
            (big[mode],) = _printed_once(daemon.root / "printed-big", [big_final])
    ex = dask_daemon.client(timeout=30).status()["executor"]
    # documents out, packed planes back: exactly these bytes
    queue = documents + [big_document]
    assert ex["bytes_sent"] - before["bytes_sent"] == sum(len(d) for d, _ in queue)
    assert ex["bytes_received"] - before["bytes_received"] == sum(
        len(e.print_order) * e.shape[0] * -(-e.shape[1] // 8) for _, e in queue)
    # the large page's pass ran as its 6 band tasks, on both workers
    ran = {a: n - before["band_tasks"].get(a, 0) for a, n in ex["band_tasks"].items()}
    assert sum(ran.values()) == BIG_SIZE[1] // PASS_ROWS and len([n for n in ran.values() if n > 0]) == 2, ran
    _assert_same(big["dask"], big["local"], "the large page: dask band tasks vs local workers")
    _assert_same(big["dask"], big_document[1], "the large page: dask band tasks vs the pipeline")
    text = subprocess.run([sys.executable, "-m", "printerd.cli", "--socket", str(dask_daemon.socket), "status"],
                          capture_output=True, text=True, timeout=60).stdout
    assert f"executor: dask {cluster.scheduler_address}, connected, 2 workers" in text, text
    for i, (_, expected) in enumerate(documents):
        _assert_same(recordings["dask"][i], recordings["local"][i], f"job {i}: dask vs local workers")
        _assert_same(recordings["dask"][i], expected, f"job {i}: dask vs the pipeline")


def test_the_printer_follows_the_swaths_as_they_come_back(cluster, dask_daemon, documents):
    """Streaming: the job prints while the cluster still halftones it (workers held after
    the first swath), and the print is the local path's."""
    document, expected = documents[0]
    client = dask_daemon.client(timeout=30)
    pids = [n.process.pid for n in cluster.workers.values()]
    earlier = _recorded(dask_daemon.root / "printed-sim")
    job = client.submit(document)
    prefix = f"printerd-job{job['id']}-"

    def first_swath_done():
        tasks = {str(k): ts for k, ts in list(cluster.scheduler.tasks.items()) if str(k).startswith(prefix)}
        return any(k.endswith("-swath0") and ts.state == "memory" for k, ts in tasks.items())

    wait_until(first_swath_done, timeout=60, every=0.001, message="the first swath made")
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    try:
        held = wait_until(lambda: (lambda j: j if j["stage"] == "printing" else None)(client.job(job["id"])),
                          timeout=60, message="the printer following the growing folder")
        assert held["state"] == "processing"
        swaths = [ts for k, ts in list(cluster.scheduler.tasks.items()) if str(k).startswith(prefix) and "-swath" in str(k)]
        assert any(ts.state != "memory" for ts in swaths), "all swaths were made: nothing was streamed"
        assert not (dask_daemon.spool / "separations" / str(job["id"]) / "job.json").exists()
    finally:
        for pid in pids:
            os.kill(pid, signal.SIGCONT)
    final = _final(client, job["id"])
    assert final["state"] == "completed", final
    (got,) = _printed_once(dask_daemon.root / "printed-sim", [final], earlier)
    _assert_same(got, expected, "streamed from the cluster")


def test_a_worker_killed_mid_job_leaves_the_job_to_complete_once(cluster, dask_daemon, documents):
    document, expected = documents[1]
    client = dask_daemon.client(timeout=30)
    pids = {name: n.process.pid for name, n in cluster.workers.items()}
    earlier = _recorded(dask_daemon.root / "printed-sim")
    job = client.submit(document)
    prefix = f"printerd-job{job['id']}-"

    def mapping_on():
        for key, ts in list(cluster.scheduler.tasks.items()):
            if str(key).startswith(prefix) and str(key).endswith("-map") and ts.processing_on is not None:
                return str(key), ts.processing_on.address
        return None

    # The moment the scheduler gives the mapping to a worker, that worker dies. Whatever it
    # had done is lost with it: the mapping's weights, which every swath of the page needs.
    key, address = wait_until(mapping_on, timeout=60, every=0.001, message="the mapping task on a worker")
    victim = cluster.scheduler.workers[address].name
    os.kill(pids[victim], signal.SIGKILL)
    final = _final(client, job["id"])
    assert final["state"] == "completed", final
    (got,) = _printed_once(dask_daemon.root / "printed-sim", [final], earlier)
    _assert_same(got, expected, "after the worker was killed")
    # Dask ran the mapping again (it went to processing twice), the engine saw no failure
    runs = [t for t in cluster.scheduler.story(key) if t[2] == "processing"]
    assert len(runs) >= 2, cluster.scheduler.story(key)
    assert not any(str(t.key).startswith(f"printerd-job{job['id']}-") and not str(t.key).startswith(key[:-3])
                   for t in cluster.scheduler.transition_log), "the daemon prepared the job a second time"
    assert final["message"] == ""
    # the nanny started a new worker process in place of the killed one
    wait_until(lambda: len(cluster.scheduler.workers) == 2
               and cluster.workers[victim].process.pid not in (None, pids[victim]),
               timeout=60, message="the worker restarted")


def test_a_worker_killed_after_its_band_tasks_leaves_the_large_page_to_complete_once(cluster, dask_daemon,
                                                                                       big_document):
    """The cluster mapping in band tasks: the worker holding two bands' results dies before
    the solve (which needs them) could run. Dask runs those bands again from their inputs;
    the page prints once, bit for bit the local path's, prepared once by the daemon."""
    import re

    from distributed.diagnostics.plugin import SchedulerPlugin

    document, expected = big_document
    scheduler = cluster.scheduler
    wait_until(lambda: len(scheduler.workers) == 2 and all(n.process.pid for n in cluster.workers.values()),
               timeout=60, message="two workers")
    client = dask_daemon.client(timeout=30)
    wait_until(lambda: {w["address"] for w in client.status()["executor"]["workers"]} == set(scheduler.workers),
               timeout=60, message="the daemon seeing the two workers")
    sums = re.compile(r"(printerd-job\d+-\d+)-band(\d+)-sums$")
    seen: list[tuple[str, str]] = []  # (key, state entered) of every task of a job, as the scheduler moves it
    killed: dict = {}

    plugin_errors: list[BaseException] = []

    class KillAtSecondBand(SchedulerPlugin):
        """In the scheduler's own transition (before it tells anyone): the first worker to
        hold two bands' partial sums is killed. The other worker holds at most one then, so
        the solve, which needs all six, has not run (on a loaded machine the daemon may not
        even have submitted it yet: the band tasks go first, each its own message).

        The scheduler logs and ignores a plugin's exception: one here would let the kill
        come a band later, so each is kept for the test to report."""

        def transition(self, key, *args, **kwargs):
            try:
                self._transition(key, *args, **kwargs)
            except BaseException as exc:  # noqa: BLE001 - reported by the test below
                plugin_errors.append(exc)

        def _transition(self, key, start, finish, *args, **kwargs):
            if str(key).startswith("printerd-job"):
                seen.append((str(key), finish))
            m = sums.match(str(key))
            if killed or m is None or finish != "memory":
                return
            tag = m.group(1)
            (address,) = [ws.address for ws in scheduler.tasks[key].who_has]
            held = {str(k): {ws.address for ws in ts.who_has} for k, ts in scheduler.tasks.items()
                    if str(k).startswith(tag + "-") and ts.state == "memory"}
            if sum(address in on for k, on in held.items() if sums.match(k)) < 2:
                return
            killed.update(tag=tag, address=address, name=scheduler.workers[address].name, lost=held,
                          sums_made=sum(1 for k in held if sums.match(k)),
                          solve=getattr(scheduler.tasks.get(tag + "-solve"), "state", "not submitted"))
            killed["pid"] = cluster.workers[killed["name"]].process.pid
            os.kill(killed["pid"], signal.SIGKILL)

    earlier = _recorded(dask_daemon.root / "printed-big")
    scheduler.add_plugin(KillAtSecondBand(), name="printerd-test-kill")
    try:
        job = client.submit(document, printer="big")
        final = _final(client, job["id"])
    finally:
        scheduler.remove_plugin(name="printerd-test-kill")
    assert not plugin_errors, plugin_errors
    assert killed, "no worker held two bands' sums"
    assert killed["tag"].startswith(f"printerd-job{job['id']}-") and killed["solve"] in ("waiting", "not submitted"), killed
    assert killed["sums_made"] < BIG_SIZE[1] // PASS_ROWS, killed  # the solve's inputs were not all there
    assert final["state"] == "completed" and final["message"] == "", final
    (got,) = _printed_once(dask_daemon.root / "printed-big", [final], earlier)
    _assert_same(got, expected, "the large page after its band worker was killed")
    # What only the dead worker held was made again: its two bands' sums (the solve's
    # inputs) and the band tasks whose results died with it, each run exactly twice.
    only_there = [k for k, on in killed["lost"].items() if on == {killed["address"]}]
    lost_sums = [k for k in only_there if sums.match(k)]
    lost_bands = [k for k in only_there if re.search(r"-band\d+$", k)]
    assert len(lost_sums) == 2 and lost_bands, killed
    runs = {k: seen.count((k, "processing")) for k in lost_sums + lost_bands}
    assert runs == dict.fromkeys(runs, 2), (runs, [t[:3] for t in scheduler.story(*runs)])
    # One attempt: every task of the job has the tag of the daemon's first submission.
    tags = {m.group(1) for key, _ in seen if (m := re.match(rf"(printerd-job{job['id']}-\d+)-", key))}
    assert tags == {killed["tag"]}, "the daemon prepared the job a second time"
    wait_until(lambda: len(scheduler.workers) == 2
               and cluster.workers[killed["name"]].process.pid not in (None, killed["pid"]),
               timeout=60, message="the worker restarted")


def test_a_job_cancelled_on_the_cluster_drops_its_tasks_and_prints_nothing(cluster, dask_daemon, documents):
    client = dask_daemon.client(timeout=30)
    pids = [n.process.pid for n in cluster.workers.values()]
    earlier = _recorded(dask_daemon.root / "printed-sim")
    for pid in pids:  # the job's first task stays on its worker until the cancel
        os.kill(pid, signal.SIGSTOP)
    try:
        job = client.submit(documents[0][0])
        prefix = f"printerd-job{job['id']}-"
        wait_until(lambda: any(str(k).startswith(prefix) and ts.processing_on is not None
                               for k, ts in list(cluster.scheduler.tasks.items())),
                   timeout=60, every=0.01, message="a task of the job on a worker")
        assert client.cancel(job["id"])["state"] == "canceled"
    finally:
        for pid in pids:
            os.kill(pid, signal.SIGCONT)
    wait_until(lambda: not any(str(k).startswith(prefix) for k in list(cluster.scheduler.tasks)),
               timeout=60, message="the scheduler forgot the job's tasks")
    # the next job runs on the same workers and is the only new recording
    nxt = client.submit(documents[2][0])
    final = _final(client, nxt["id"])
    assert final["state"] == "completed", final
    (got,) = _printed_once(dask_daemon.root / "printed-sim", [final], earlier)
    _assert_same(got, documents[2][1], "the job after the cancelled one")
    assert client.job(job["id"])["state"] == "canceled"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Standalone:
    """A ``dask scheduler`` and a ``dask worker`` (its nanny and worker process, in a process
    group of its own) as processes the test can stop and kill, and a daemon on them."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.port = _free_port()
        self.log = root / "dask.log"
        self.scheduler = self.worker = None
        self.start_scheduler()
        self.start_worker()

    def start_scheduler(self) -> None:
        self.scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host",
                                           "127.0.0.1", "--port", str(self.port), "--no-dashboard"],
                                          stdout=self.log.open("ab"), stderr=subprocess.STDOUT)

    def start_worker(self) -> None:
        self.worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker",
                                        f"tcp://127.0.0.1:{self.port}", "--nthreads", "1", "--nworkers", "1",
                                        "--no-dashboard", "--death-timeout", "60"],
                                       stdout=self.log.open("ab"), stderr=subprocess.STDOUT, start_new_session=True,
                                       env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent)))

    def kill_scheduler(self) -> None:
        self.scheduler.send_signal(signal.SIGKILL)
        self.scheduler.wait(10)

    def signal_worker(self, sig: int) -> None:
        try:
            os.killpg(self.worker.pid, sig)
        except ProcessLookupError:
            pass

    def kill_worker(self) -> None:
        self.signal_worker(signal.SIGCONT)
        if self.worker.poll() is None:
            os.killpg(self.worker.pid, signal.SIGKILL)
        self.worker.wait(30)

    def daemon(self, fallback: str) -> DaemonProcess:
        return _daemon(self.root / "d", f'[workers]\ndask = "tcp://127.0.0.1:{self.port}"\nfallback = "{fallback}"\n'
                                         f'swath-rows = {SWATH_ROWS}\n')

    def close(self) -> None:
        if self.scheduler.poll() is None:
            self.scheduler.kill()
        self.scheduler.wait(30)
        self.kill_worker()


@pytest.fixture
def standalone(tmp_path):
    s = _Standalone(tmp_path)
    try:
        yield s
    finally:
        s.close()


def _joined(client) -> None:
    wait_until(lambda: client.status()["executor"]["workers"], timeout=60, message="the worker joined")


@pytest.mark.slow
def test_the_scheduler_stopped_keeps_the_jobs_and_they_complete_on_the_fallback(standalone, documents):
    import threading

    with standalone.daemon("local") as daemon:
        client = daemon.client(timeout=30)
        _joined(client)
        # The worker stopped: the first job stays on the cluster until the scheduler goes.
        standalone.signal_worker(signal.SIGSTOP)
        queue = documents[:2]
        jobs = [client.submit(d) for d, _ in queue]
        events: dict[int, list[dict]] = {j["id"]: [] for j in jobs}
        finals: dict[int, dict] = {}

        def follow(job_id: int) -> None:
            finals[job_id] = daemon.client(timeout=30).wait(job_id, on_event=lambda e: events[job_id].append(e["job"]))

        threads = [threading.Thread(target=follow, args=(j["id"],), daemon=True) for j in jobs]
        for t in threads:
            t.start()
        wait_until(lambda: client.job(jobs[0]["id"])["stage"] == "mapping", timeout=60, every=0.01,
                   message="the first job on the cluster")
        standalone.kill_scheduler()
        for t in threads:
            t.join(120)
        assert [finals.get(j["id"], {}).get("state") for j in jobs] == ["completed", "completed"], finals
        # the job on the cluster went back to pending, saying why, and was prepared locally;
        # the event stream keeps the latest state of a job only, so a pending state that the
        # fallback takes at once may not reach it: the daemon's log line is what is certain
        lost = [e for e in events[jobs[0]["id"]] if e["state"] == "pending" and e["message"]]
        assert not lost or "lost the Dask scheduler" in lost[0]["message"], events[jobs[0]["id"]][-5:]
        assert f"job {jobs[0]['id']}: preparing again: lost the Dask scheduler" in daemon.log_text(), \
            daemon.log_text()[-2000:]
        ex = client.status()["executor"]
        assert ex["state"] == "lost" and f"tcp://127.0.0.1:{standalone.port}" in ex["message"], ex
        assert ex["local"]["kind"] == "local" and ex["local"]["workers"]
        got = _printed_once(daemon.root / "printed-sim", [finals[j["id"]] for j in jobs])
        for g, (_, expected), j in zip(got, queue, jobs):
            _assert_same(g, expected, f"job {j['id']} after the fallback")
        # the scheduler back on its port and the worker running again: the daemon reconnects
        standalone.start_scheduler()
        standalone.signal_worker(signal.SIGCONT)
        wait_until(lambda: client.status()["executor"]["state"] == "connected", timeout=60, message="reconnected")


@pytest.mark.slow
def test_with_fallback_wait_the_jobs_wait_for_the_scheduler_and_complete_when_it_is_back(standalone, documents):
    with standalone.daemon("wait") as daemon:
        client = daemon.client(timeout=30)
        _joined(client)
        standalone.signal_worker(signal.SIGSTOP)
        document, expected = documents[2]
        job = client.submit(document)
        wait_until(lambda: client.job(job["id"])["stage"] == "mapping", timeout=60, every=0.01,
                   message="the job on the cluster")
        standalone.kill_scheduler()
        waiting = wait_until(lambda: (lambda j: j if j["state"] == "pending" and j["message"] else None)(
            client.job(job["id"])), timeout=60, message="the job back to pending")
        assert "lost the Dask scheduler" in waiting["message"]
        ex = client.status()["executor"]
        assert ex["state"] == "lost" and ex["fallback"] == "wait" and "local" not in ex, ex
        # a reconnection tried and failed (3 s on), the dispatcher ran meanwhile: still pending
        wait_until(lambda: client.status()["executor"]["message"].startswith("cannot reach"), timeout=60,
                   message="a failed reconnection")
        assert client.job(job["id"])["state"] == "pending"
        # the scheduler back on its port with a new worker (the stopped one timed out meanwhile)
        standalone.kill_worker()
        standalone.start_scheduler()
        standalone.start_worker()
        final = _final(client, job["id"])
        assert final["state"] == "completed", final
        assert client.status()["executor"]["state"] == "connected"
        (got,) = _printed_once(daemon.root / "printed-sim", [final])
        _assert_same(got, expected, "after waiting for the scheduler")


@pytest.mark.slow
def test_a_streamed_job_that_loses_its_scheduler_with_fallback_wait_waits_and_prints_once(standalone, tmp_path):
    """The printer follows the growing folder while the cluster halftones; the scheduler
    dies mid-page: with fallback = "wait" the job keeps its sheet in the printer, says
    why it waits, and completes once, bit-identical, when a new scheduler is up."""
    document = small_document(11, STREAMED_SIZE)
    expected = _expected(document, tmp_path / "expected", pipeline.MapSettings(method="clip", n_clusters=4))
    with standalone.daemon("wait") as daemon:
        client = daemon.client(timeout=30)
        _joined(client)
        job = client.submit(document)
        folder = daemon.spool / "separations" / str(job["id"])
        # the worker held as soon as the daemon opens the growing folder (the first swaths
        # may be made; the page's 36 swaths are not)
        wait_until(lambda: (folder / "growing.json").exists(), timeout=60, every=0.001,
                   message="the growing folder begun")
        standalone.signal_worker(signal.SIGSTOP)
        wait_until(lambda: client.job(job["id"])["stage"] == "printing", timeout=60,
                   message="the printer following the growing folder")
        assert not (folder / "job.json").exists()
        standalone.kill_scheduler()
        waiting = wait_until(lambda: (lambda j: j if "waiting for a worker" in j["message"] else None)(
            client.job(job["id"])), timeout=60, message="the job waiting, saying why")
        # it keeps its printer and its device job (the driver waits for the rows not sent)
        assert "lost the Dask scheduler" in waiting["message"], waiting
        assert (waiting["state"], waiting["stage"]) == ("processing", "printing"), waiting
        device_job = waiting["printed_job_id"]
        wait_until(lambda: client.status()["executor"]["message"].startswith("cannot reach"), timeout=60,
                   message="a failed reconnection")
        job_now = client.job(job["id"])
        assert job_now["state"] not in TERMINAL and not (folder / "job.json").exists(), job_now
        standalone.kill_worker()
        standalone.start_scheduler()
        standalone.start_worker()
        final = _final(client, job["id"])
        assert final["state"] == "completed" and final["printed_job_id"] == device_job, final
        (got,) = _printed_once(daemon.root / "printed-sim", [final])
        _assert_same(got, expected, "streamed, after waiting for the scheduler")


def test_without_dask_the_daemon_runs_local_workers_and_says_why(tmp_path, documents):
    blocker = tmp_path / "no-dask"
    for name in ("dask", "distributed"):
        (blocker / name).mkdir(parents=True)
        (blocker / name / "__init__.py").write_text(f"raise ImportError('no module named {name!r} (blocked by the test)')\n")
    probe = subprocess.run([sys.executable, "-c", "import distributed"], env=dict(os.environ, PYTHONPATH=str(blocker)),
                           capture_output=True, text=True)
    assert probe.returncode != 0 and "blocked by the test" in probe.stderr
    with _daemon(tmp_path / "d", '[workers]\ndask = "local:2"\n', env={"PYTHONPATH": str(blocker)}) as daemon:
        client = daemon.client(timeout=30)
        ex = client.status()["executor"]
        assert ex["kind"] == "local"
        assert "[workers] dask = 'local:2' is unavailable" in ex["message"]
        assert "pip install 'printerd[dask]'" in ex["message"]
        job = client.submit(documents[0][0])
        final = _final(client, job["id"])
        assert final["state"] == "completed", final
        (got,) = _printed_once(daemon.root / "printed-sim", [final])
        _assert_same(got, documents[0][1], "local workers")
    assert "unavailable" in daemon.log_text()
