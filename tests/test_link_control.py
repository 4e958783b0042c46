"""The control lane end to end (docs/protocol.md 2.8): with the printer's data window full of
bands on a 921600-baud line, ABORT and RESUME reach the simulator on the control lane and
take effect at once; and the old device: a simulator speaking link version 1 still prints
bit-exactly, through a real pty.

The driver and the simulator run in this process over a paced in-memory line, so the tests
can wait on the simulator's own events (the abort handled, the job resumed). The 0.5 s is a
generous deadline for an effect the protocol bounds by 30 ms of line in flight plus one
poll, not a measurement: that is ``python -m benchmarks link``.
"""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np
import pytest

from devices.driver import JobFailedError, Printer, pack_job
from devices.link import Lane
from devices.messages import Condition, DeviceState, ErrorCode
from devices.transport import TRANSPORTS, loopback_pair
from halftone.folder import SeparationFolder, read_separations
from sim.faults import FaultAt, Faults
from sim.printer import SimConfig, SimPrinter
from sim.testing import SimProcess, random_planes

INKS = ("cyan", "magenta", "black")
BAUD = 921600
DEADLINE = 0.5
_names = itertools.count()


class Watched(SimPrinter):
    """The simulator, telling the test when (and on which lane) ABORT and RESUME arrive."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.aborted = threading.Event()
        self.resumed = threading.Event()
        self.lanes: dict[str, Lane] = {}
        self.times: dict[str, float] = {}

    def _on_abort(self, m) -> None:
        self.times["abort"], self.lanes["abort"] = time.monotonic(), self._lane
        super()._on_abort(m)
        self.aborted.set()

    def _on_resume(self, m) -> None:
        self.times["resume"], self.lanes["resume"] = time.monotonic(), self._lane
        super()._on_resume(m)
        if self.state == DeviceState.PRINTING:
            self.resumed.set()


class PacedRig:
    """A simulator serving in a thread behind a URL, on a line paced at 921600 baud."""

    def __init__(self, printer: SimPrinter) -> None:
        self.printer = printer
        self.scheme = f"pacedtest{next(_names)}"
        host_end, device_end = loopback_pair(self.scheme, baudrate=BAUD)
        self._ends = (host_end, device_end)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=printer.serve, args=(device_end, self.stop), daemon=True)
        self.thread.start()
        TRANSPORTS[self.scheme] = lambda url, **options: host_end
        self.url = f"{self.scheme}://printer"

    def close(self) -> None:
        TRANSPORTS.pop(self.scheme, None)
        self.stop.set()
        for end in self._ends:
            end.close()
        self.thread.join(5)


@pytest.fixture
def paced():
    rigs: list[PacedRig] = []

    def make(printer: SimPrinter) -> PacedRig:
        rig = PacedRig(printer)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


def _job(height: int, width: int = 640, seed: int = 4) -> SeparationFolder:
    return SeparationFolder(planes=random_planes(INKS, height, width, density=0.5, seed=seed),
                            dpi=(600.0, 600.0), print_order=INKS)


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"never happened: {what}"
        threading.Event().wait(0.005)


def _window_full(printer: Printer) -> bool:
    link = printer.link
    return link is not None and link.peer_credit == 0 and not link.data_window_open


def test_abort_overtakes_a_full_window_of_bands(paced):
    # A slow print head and a small buffer: the printer stops taking bands, its data
    # window fills and its credit falls to zero, with the job far from done.
    sim = Watched(SimConfig(inks=INKS, row_time=0.01, buffer_bytes=16 * 1024, window=32))
    rig = paced(sim)
    outcome: dict = {}
    with Printer.connect(rig.url) as printer:
        assert printer.link.control_lane and printer.link.peer_version == 2

        def run() -> None:
            try:
                printer.print_job(_job(height=400), timeout=60)
            except JobFailedError as exc:
                outcome["failed"] = exc

        job = threading.Thread(target=run)
        job.start()
        _wait_for(lambda: _window_full(printer), 30, "the printer's window filled with bands")
        queued = len(sim._link._data.rx_queue)  # bands the printer holds and has not taken
        asked = time.monotonic()
        printer.abort()
        assert sim.aborted.wait(DEADLINE), "ABORT did not reach the printer within 0.5 s"
        job.join(30)
    assert queued >= 1 and sim.lanes["abort"] == Lane.CONTROL
    assert sim.times["abort"] - asked < DEADLINE
    assert outcome["failed"].code == ErrorCode.ABORTED
    assert sim.job is None and sim.state == DeviceState.IDLE
    assert not sim.print_queue  # the bands behind the abort were discarded, not printed


def test_resume_after_paper_out_overtakes_a_full_window_of_bands(paced):
    sim = Watched(SimConfig(inks=INKS, row_time=0.001, buffer_bytes=16 * 1024, window=32),
                  Faults(paper_out=FaultAt(0, 100), reload_after=None))
    rig = paced(sim)
    result: dict = {}
    events: list = []
    with Printer.connect(rig.url) as printer:

        def run() -> None:
            # on_pause False: the driver holds the job until resume() is called.
            result["job"] = printer.print_job(_job(height=300), progress=events.append,
                                              on_pause=lambda status: False, timeout=60)

        job = threading.Thread(target=run)
        job.start()
        _wait_for(lambda: any(e.event == "paused" for e in events), 30, "the printer paused (paper out)")
        sim.service()  # the operator reloads paper: the condition clears, the job stays paused
        _wait_for(lambda: printer.last_status is not None
                  and not Condition(printer.last_status.conditions) & Condition.PAPER_OUT,
                  10, "the host saw the paper reloaded")
        _wait_for(lambda: _window_full(printer), 30, "the paused printer's window filled with bands")
        asked = time.monotonic()
        printer.resume()
        assert sim.resumed.wait(DEADLINE), "RESUME did not reach the printer within 0.5 s"
        job.join(60)
    assert sim.lanes["resume"] == Lane.CONTROL
    assert sim.times["resume"] - asked < DEADLINE
    assert result["job"].pauses == 1 and result["job"].rows == 3 * 300


def _assert_recorded(record, job_id: int, planes: dict) -> None:
    got = read_separations(record / f"job-{job_id}")
    for ink, plane in planes.items():
        assert np.array_equal(got.planes[ink], plane), ink


def test_a_version_1_simulator_prints_bit_exactly_through_a_pty(tmp_path):
    planes = random_planes(INKS, 120, 200, density=0.3, seed=8)
    record = tmp_path / "rec"
    with SimProcess("--record", record, "--link-version", "1", "--ber", "1e-5",
                    "--fault", "paper-out@pass=1", "--fault", "reload=0.2") as sim:
        with Printer.connect(sim.path) as printer:
            assert printer.link.peer_version == 1 and not printer.link.control_lane
            result = printer.print_job(SeparationFolder(planes, (600.0, 600.0), INKS), timeout=120)
            assert printer.link.stats.control_frames_sent == 0
    assert result.pauses == 1  # RESUME on the one lane, behind the bands, still works
    _assert_recorded(record, result.job_id, planes)


@pytest.mark.parametrize("faults", [
    ["--ber", "1e-6"],
    ["--ber", "1e-5", "--fault", "drop=1e-5", "--fault", "dup=1e-5"],
    ["--ber", "1e-4", "--fault", "drop=2e-5", "--fault", "dup=2e-5", "--fault", "seed=9"],
])
def test_recordings_are_bit_identical_at_every_error_rate(tmp_path, faults):
    planes = random_planes(INKS, 160, 320, density=0.4, seed=2)
    record = tmp_path / "rec"
    with SimProcess("--record", record, *faults) as sim:
        with Printer.connect(sim.path) as printer:
            result = printer.print_job(SeparationFolder(planes, (600.0, 600.0), INKS), timeout=120)
    _assert_recorded(record, result.job_id, planes)


@pytest.mark.slow
def test_no_run_stalls_at_1e_4(paced):
    # Twenty seeds, each its own line noise: every job ends within a generous bound of the
    # goodput formula's time (three times it, plus a second for connecting and the ramp
    # of the loss estimate), without a reconnect. Before link version 2 some runs at 1e-4
    # stalled for over a minute. The 2x target itself is measured by `benchmarks link`.
    from devices.sizing import BAND_OVERHEAD, byte_error_rate, goodput_share, optimal_payload

    q = byte_error_rate(1e-4)
    best = goodput_share(optimal_payload(BAND_OVERHEAD, q), BAND_OVERHEAD, q)
    packed = pack_job(_job(height=160, seed=6))
    formula = packed.byte_count / (BAUD / 10 * best)
    slowest = 0.0
    for seed in range(20):
        rig = paced(SimPrinter(SimConfig(inks=INKS), Faults(bit_error_rate=1e-4, seed=seed)))
        started = time.monotonic()
        with Printer.connect(rig.url) as printer:
            result = printer.print_job(packed, timeout=60)
            retransmissions = printer.link.stats.retransmissions
        seconds = time.monotonic() - started
        rig.close()
        assert result.reconnects == 0 and retransmissions > 0, seed
        assert seconds < 3 * formula + 1.0, f"seed {seed}: {seconds:.2f} s, formula {formula:.2f} s"
        slowest = max(slowest, seconds)
    assert slowest > formula  # the bound is not vacuous: no run beats the formula
