"""Objects shared between threads, stressed: their public methods run from several threads
at once with the interpreter switching threads every microsecond
(``sys.setswitchinterval``), so that a read of shared state without the owner's lock meets
the owner's writes within a second instead of once an afternoon.

Each test records every exception a thread raises and checks, after the threads end, that
there were none and that the object's results are those of a run without contention.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable

import pytest

from devices.link import Lane
from devices.messages import Band, Compression, Resume
from devices.sizing import BandSizer, LossRateEstimator
from devices.transport import loopback_pair


@pytest.fixture
def switch_often():
    """Switch threads every microsecond (the default is 5 ms) while the test runs."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        yield
    finally:
        sys.setswitchinterval(before)


class Hammer:
    """Threads that call ``work`` until told to stop; every exception they raise is kept."""

    def __init__(self) -> None:
        self.errors: list[BaseException] = []
        self.calls = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self, work: Callable[[], None], threads: int = 3) -> None:
        def loop() -> None:
            while not self._stop.is_set():
                try:
                    work()
                except BaseException as exc:  # noqa: BLE001 - kept for the assertion
                    self.errors.append(exc)
                    return
                self.calls += 1

        for _ in range(threads):
            t = threading.Thread(target=loop, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=30)
            assert not t.is_alive(), "a hammering thread did not end"


def _band(i: int) -> Band:
    return Band(job_id=1, pass_index=0, first_row=i, row_count=1, compression=Compression.NONE,
                data=bytes([i % 251]) * 40)


# --- devices.link.Link and its lanes -------------------------------------------------------


def test_link_state_read_from_other_threads_while_the_link_thread_sends_and_acknowledges(links, switch_often):
    """Bands and control messages go out from two threads while three others read the
    link's counts, windows and counters: no reader meets a deque changing under it, every
    count is within the window, every snapshot's counters agree, and the device receives
    each message once, in order on each lane."""
    a, b = loopback_pair()
    received: dict[Lane, list] = {Lane.DATA: [], Lane.CONTROL: []}

    def on_message(m) -> None:
        received[Lane.CONTROL if isinstance(m, Resume) else Lane.DATA].append(m)

    links(b, "device", window=32, on_message=on_message).start()
    host = links(a, "host", window=32, keepalive=None).start()
    host.connect(timeout=30)
    bands, controls = 2000, 200
    window = host.peer_window
    bad: list[str] = []

    def read_state() -> None:
        in_flight, unacked, credit = host.in_flight, host.unacknowledged, host.peer_credit
        host.data_window_open, host.connected, host.control_lane  # noqa: B018 - reads under test
        s = host.stats_snapshot()
        if not (0 <= in_flight <= window and 0 <= unacked <= window and 0 <= credit <= window):
            bad.append(f"in_flight {in_flight}, unacknowledged {unacked}, credit {credit}, window {window}")
        if s.frames_acknowledged > s.data_frames_sent or s.data_transmissions != s.data_frames_sent + s.retransmissions:
            bad.append(f"snapshot disagrees with itself: {s}")

    readers = Hammer()
    readers.start(read_state, threads=2)
    readers.start(lambda: host.in_flight, threads=2)  # the count the driver polls between bands
    errors: list[BaseException] = []

    def send_all(make: Callable[[int], object], count: int) -> None:
        try:
            for i in range(count):
                host.send(make(i), timeout=60)
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    senders = [threading.Thread(target=send_all, args=(_band, bands)),
               threading.Thread(target=send_all, args=(Resume, controls))]
    for t in senders:
        t.start()
    for t in senders:
        t.join(timeout=120)
    host.flush(timeout=60)
    readers.stop()
    assert not errors and not readers.errors, (errors, readers.errors)
    assert not bad, bad[:5]
    assert readers.calls > 100  # the readers did run beside the senders
    assert host.wait_for(lambda: len(received[Lane.DATA]) == bands and len(received[Lane.CONTROL]) == controls, 30)
    assert [m.first_row for m in received[Lane.DATA]] == list(range(bands))
    assert [m.job_id for m in received[Lane.CONTROL]] == list(range(controls))
    assert host.in_flight == host.unacknowledged == 0


# --- devices.sizing.BandSizer --------------------------------------------------------------


def _sizer_run(counters: list[tuple[int, int, int, float | None]]) -> list[tuple[int, int]]:
    sizer = BandSizer(400, 3, 32, estimator=LossRateEstimator())
    return [(sizer.update(*c), sizer.in_flight) for c in counters]


def test_band_sizers_in_several_threads_share_nothing(switch_often):
    """A BandSizer (and its LossRateEstimator) belongs to the one thread that sends a job's
    bands (the Printer's request lock makes it so): it has no lock. Sizers in several
    threads at once must then share no hidden state: each gives, band for band, the rows
    and window of the same counters fed to one sizer with no other thread running."""
    counters = []
    r = t = w = 0
    for i in range(400):  # a line that turns noisy half way, with the band data rate known from band 20
        t += 3
        w += 3 * 1231
        r += (i % 3 == 0) if i > 200 else 0
        counters.append((r, t, w, 92160.0 if i >= 20 else None))
    expected = _sizer_run(counters)
    assert len(set(expected)) > 2  # the plan does change along the way
    results: list[list[tuple[int, int]]] = []
    errors: list[BaseException] = []

    def run() -> None:
        try:
            for _ in range(20):
                results.append(_sizer_run(counters))
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=run) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=120)
    assert not errors, errors
    assert len(results) == 80 and all(got == expected for got in results)


# --- printerd.daemon.engine.Engine and its printer runners ---------------------------------


def test_the_engine_answers_submit_hold_release_cancel_and_reads_from_several_threads(tmp_path, switch_often):
    """Two threads submit, one holds, releases and cancels at random (seeded), two read the
    queue, the jobs and the printers, while the engine's scheduler and printer thread move
    the jobs: every call answers or refuses with the engine's own Conflict, every job ends,
    canceled when a cancel of it was accepted (or completed, when the device finished the
    sheet before it could drop it), and no job is aborted."""
    import random

    from printerd.daemon.config import load_config
    from printerd.daemon.engine import Engine
    from printerd.daemon.errors import Conflict
    from printerd.testing import QUICK_MAPPING, DaemonProcess, printer_table, small_document, wait_until
    from sim.testing import SimProcess

    documents = [small_document(seed, (8, 6)) for seed in range(3)]
    terminal = ("completed", "aborted", "canceled")
    with SimProcess("--dpi", "100", "100") as sim:
        config = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printer_table("p", sim.path, dpi=100)).config
        engine = Engine(load_config(config))
        engine.start()
        try:
            submitted: list[int] = []
            canceled: set[int] = set()
            stopping: set[int] = set()
            lock = threading.Lock()
            errors: list[BaseException] = []
            bad: list[str] = []

            def submit(offset: int) -> None:
                try:
                    for k in range(6):
                        job = engine.submit(documents[(offset + k) % 3], owner_uid=1000, owner="alice",
                                            title=f"t{offset}-{k}", hold=k % 3 == 2)
                        with lock:
                            submitted.append(job["id"])
                except BaseException as exc:  # noqa: BLE001
                    errors.append(exc)

            def control() -> None:
                rng = random.Random(5)
                try:
                    for _ in range(60):
                        with lock:
                            ids = list(submitted)
                        if not ids:
                            time.sleep(0.01)
                            continue
                        job_id = rng.choice(ids)
                        action = rng.choice(("hold", "release", "release", "cancel"))
                        try:
                            answer = getattr(engine, action)(job_id)
                            if action == "cancel":
                                # canceled at once, or (printing) once the device dropped it;
                                # a sheet the device finished first is completed
                                (canceled if answer["state"] == "canceled" else stopping).add(job_id)
                        except Conflict:
                            pass  # finished, or not in a state the action applies to
                        time.sleep(rng.uniform(0.0, 0.02))
                except BaseException as exc:  # noqa: BLE001
                    errors.append(exc)

            def read() -> None:
                jobs = engine.jobs(all=True)
                for j in jobs:
                    if j["state"] not in terminal + ("pending", "pending-held", "processing", "processing-stopped"):
                        bad.append(f"job {j['id']} in state {j['state']!r}")
                status = engine.status()
                if status["queue_length"] < 0:
                    bad.append(f"queue length {status['queue_length']}")
                for p in engine.printers():
                    if p["state"] not in ("idle", "processing", "stopped"):
                        bad.append(f"printer {p['name']} in state {p['state']!r}")

            readers = Hammer()
            readers.start(read, threads=2)
            actors = [threading.Thread(target=submit, args=(i,)) for i in range(2)] + [threading.Thread(target=control)]
            for t in actors:
                t.start()
            for t in actors:
                t.join(timeout=300)
            for job_id in submitted:  # what is still held goes on
                try:
                    engine.release(job_id)
                except Conflict:
                    pass
            wait_until(lambda: all(engine.job(i)["state"] in terminal for i in submitted), timeout=300,
                       message="every job ended")
            readers.stop()
        finally:
            engine.stop()
    assert not errors and not readers.errors, (errors, readers.errors)
    assert not bad, bad[:5]
    assert readers.calls > 20 and len(submitted) == 12
    finals = {i: engine.job(i)["state"] for i in submitted}
    ended_canceled = {i for i, state in finals.items() if state == "canceled"}
    assert canceled <= ended_canceled <= canceled | stopping, (finals, canceled, stopping)
    assert all(state == "completed" for i, state in finals.items() if i not in ended_canceled), finals
    assert ended_canceled and len(ended_canceled) < len(finals), finals  # both outcomes were met


# --- printerd.daemon.workers.WorkerPool (the local executor's processes) ---------------------


def test_the_worker_pool_takes_submissions_from_several_threads_while_it_is_replaced(switch_often):
    """Three threads submit while a fourth replaces the pool (as after a worker died): each
    call returns a future that gives the right answer, or one the replacement cancelled or
    broke; none is lost or answered wrong, and the pool serves afterwards."""
    from concurrent.futures import CancelledError
    from concurrent.futures.process import BrokenProcessPool

    from printerd.daemon.workers import WorkerPool

    pool = WorkerPool(2, on_progress=lambda *report: None)
    try:
        assert pool.submit(pow, 3, 4).result(timeout=300) == 81  # started (the workers import once)
        futures: list[tuple[int, object]] = []
        errors: list[BaseException] = []
        lock = threading.Lock()

        def submit(offset: int) -> None:
            try:
                for k in range(40):
                    n = offset * 1000 + k
                    f = pool.submit(pow, n, 2)
                    with lock:
                        futures.append((n, f))
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)

        def replace() -> None:
            try:
                wait_for_some = time.monotonic() + 60
                while len(futures) < 30 and time.monotonic() < wait_for_some:
                    time.sleep(0.001)
                pool.reset()
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)

        threads = [threading.Thread(target=submit, args=(i,)) for i in range(3)] + [threading.Thread(target=replace)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=300)
        assert not errors, errors
        answered = 0
        for n, f in futures:
            try:
                assert f.result(timeout=300) == n * n
                answered += 1
            except (CancelledError, BrokenProcessPool):
                pass  # dropped with the replaced pool: the engine submits such a job again
        assert len(futures) == 120 and answered > 0
        assert pool.submit(pow, 5, 2).result(timeout=300) == 25
    finally:
        pool.close()
