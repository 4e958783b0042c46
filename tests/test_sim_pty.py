"""Round trips over a real pseudo-terminal to the simulator running in another process.

Each test starts ``python -m sim serve --pty --record DIR`` (via ``sim.testing.SimProcess``),
prints a small job with the driver, and compares what the simulator recorded with what was
sent, bit for bit, through ``halftone.folder.read_separations``.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from devices.driver import ConnectionLostError, JobFailedError, JobLostError, Printer
from devices.messages import ErrorCode
from halftone.folder import read_separations, write_separations
from sim.testing import SimProcess, random_planes

INKS = ("silver", "cyan", "magenta", "yellow", "black")
HEIGHT, WIDTH = 200, 64
JOB_TIMEOUT = 30.0


@pytest.fixture
def job(tmp_path):
    planes = random_planes(INKS, HEIGHT, WIDTH, seed=1)
    return planes, write_separations(planes, tmp_path / "sent", metadata={"name": "test page"})


@pytest.fixture
def long_job(tmp_path):
    """Twice the rows: enough bytes (16 kB) that a 1e-4 bit error rate surely hits some."""
    planes = random_planes(INKS, 2 * HEIGHT, WIDTH, seed=2)
    return planes, write_separations(planes, tmp_path / "sent-long")


def _assert_recorded(record: Path, job_id: int, planes: dict) -> None:
    got = read_separations(record / f"job-{job_id}")
    assert got.print_order == INKS
    assert got.shape == next(iter(planes.values())).shape
    for ink in INKS:
        assert np.array_equal(got.planes[ink], planes[ink]), ink
    assert got.metadata["status"] == "done"


def _print(path: str, folder: Path, **kwargs):
    events = []
    with Printer.connect(path, reconnect_timeout=10.0) as printer:
        result = printer.print_job(folder, progress=events.append, timeout=JOB_TIMEOUT, **kwargs)
        stats = printer.link.stats
    return result, events, stats


@pytest.fixture(scope="module")
def clean_sim(tmp_path_factory):
    """One fault-free simulator shared by the tests that only need a working printer."""
    record = tmp_path_factory.mktemp("clean-record")
    with SimProcess("--record", record) as sim:
        yield sim, record


def test_clean_round_trip_is_bit_identical(clean_sim, job):
    sim, record = clean_sim
    planes, folder = job
    result, events, _ = _print(sim.path, folder)
    _assert_recorded(record, result.job_id, planes)
    stride = (WIDTH + 7) // 8
    assert (result.pass_count, result.rows, result.byte_count) == (5, 5 * HEIGHT, 5 * HEIGHT * stride)
    assert events[0].event == "begin" and events[-1].event == "done"
    sent = [e.bytes_sent for e in events if e.event == "band"]
    assert sent == sorted(sent) and sent[-1] == result.byte_count
    # The preview composites the planes in print order: paper with no dot stays white,
    # a dot of black on top of everything is black's nominal colour.
    png = oiio.ImageBuf(str(record / f"job-{result.job_id}" / "page.png"))
    assert (png.spec().width, png.spec().height) == (WIDTH, HEIGHT)
    pixels = png.get_pixels(oiio.UINT8)
    blank = ~np.any([planes[i] for i in INKS], axis=0)
    assert np.all(pixels[blank] == 255)
    black_only = planes["black"] & ~np.any([planes[i] for i in INKS[:-1]], axis=0)
    assert np.all(pixels[black_only] == round(0.1 * 255))


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_sim_exits_cleanly_on_a_signal_and_removes_its_tty_link(tmp_path, signum):
    sim = SimProcess("--record", tmp_path / "rec").start()
    try:
        link = Path(sim.path)
        assert link.is_symlink() and os.readlink(link).startswith("/dev/pts/")
        assert os.isatty(fd := os.open(link, os.O_RDWR | os.O_NOCTTY)) and os.close(fd) is None
        sim.signal(signum)
        assert sim.proc.wait(10) == 0
        assert not link.exists()
    finally:
        sim.stop()


def test_bit_errors_are_recovered_by_retransmission(tmp_path, long_job):
    planes, folder = long_job
    record = tmp_path / "rec"
    with SimProcess("--record", record, "--ber", "1e-4", "--fault", "seed=3") as sim:
        result, _, stats = _print(sim.path, folder)
    _assert_recorded(record, result.job_id, planes)
    assert stats.retransmissions > 0


def test_dropped_and_duplicated_bytes_are_recovered(tmp_path, long_job):
    planes, folder = long_job
    record = tmp_path / "rec"
    with SimProcess("--record", record, "--fault", "drop=2e-4", "--fault", "dup=2e-4") as sim:
        result, _, stats = _print(sim.path, folder)
    _assert_recorded(record, result.job_id, planes)
    assert stats.retransmissions > 0


def test_paper_out_pauses_until_the_operator_reloads_then_resumes(tmp_path, job):
    """Paper runs out at pass 2; the job stays paused until the operator (SIGUSR1) reloads."""
    planes, folder = job
    record = tmp_path / "rec"
    events = []
    with SimProcess("--record", record, "--fault", "paper-out@pass=2", "--fault", "reload=never") as sim:
        def operator(event):
            events.append(event)
            if event.event == "paused":
                sim.signal(signal.SIGUSR1)
        with Printer.connect(sim.path) as printer:
            result = printer.print_job(folder, progress=operator, timeout=JOB_TIMEOUT)
    _assert_recorded(record, result.job_id, planes)
    assert result.pauses == 1
    kinds = [e.event for e in events]
    assert kinds.index("paused") < kinds.index("resumed") < kinds.index("done")
    paused = events[kinds.index("paused")]
    assert "PAPER_OUT" in paused.message and paused.status.pass_index == 2


def test_ribbon_out_fails_cleanly(tmp_path, job):
    planes, folder = job
    record = tmp_path / "rec"
    with SimProcess("--record", record, "--fault", "ribbon=cyan:1000") as sim:
        with pytest.raises(JobFailedError, match="RIBBON_OUT.*cyan ribbon") as info:
            _print(sim.path, folder)
    assert info.value.code == ErrorCode.RIBBON_OUT
    # The dots before the ribbon ran out are the only ones printed on the cyan pass.
    failed = read_separations(record / f"job-{info.value.failed.job_id}-failed")
    assert failed.metadata["status"] == "failed" and failed.metadata["error"] == "RIBBON_OUT"
    row = info.value.failed.row
    assert int(planes["cyan"][:row].sum()) <= 1000 < int(planes["cyan"][:row + 1].sum())
    assert np.array_equal(failed.planes["cyan"][:row], planes["cyan"][:row])
    assert not failed.planes["cyan"][row:].any() and not failed.planes["magenta"].any()
    assert not (record / f"job-{info.value.failed.job_id}").exists()


def test_jam_fails_the_job_naming_pass_and_row(tmp_path, job):
    _, folder = job
    with SimProcess("--record", tmp_path / "rec", "--fault", "jam@pass=1,row=50") as sim:
        with pytest.raises(JobFailedError, match="JAM at pass 1 row 50") as info:
            _print(sim.path, folder)
    assert info.value.code == ErrorCode.JAM


def test_slow_acks_still_deliver(tmp_path, job):
    planes, folder = job
    record = tmp_path / "rec"
    with SimProcess("--record", record, "--fault", "slow-ack=0.1") as sim:
        result, _, stats = _print(sim.path, folder)
    _assert_recorded(record, result.job_id, planes)
    assert stats.srtt is not None and stats.srtt >= 0.1  # the RTO adapted to the slow path


def test_disconnect_mid_job_resumes_where_the_device_says(tmp_path, job):
    planes, folder = job
    record = tmp_path / "rec"
    with SimProcess("--record", record, "--fault", "disconnect@pass=1,row=100") as sim:
        result, events, _ = _print(sim.path, folder, band_rows=16)
    _assert_recorded(record, result.job_id, planes)
    assert result.reconnects == 1
    kinds = [e.event for e in events]
    assert "reconnecting" in kinds and "reconnected" in kinds
    # Resumed inside pass 1, not from the start: pass 0 was not sent twice.
    stride = (WIDTH + 7) // 8
    assert result.wire_bytes < 2 * result.byte_count - HEIGHT * stride


def test_device_restart_mid_job_fails_cleanly(tmp_path, job):
    _, folder = job
    record = tmp_path / "rec"
    with SimProcess("--record", record, "--fault", "restart@pass=2,row=10") as sim:
        with pytest.raises(JobLostError, match="no part of it may be assumed printed"):
            _print(sim.path, folder, band_rows=16)
    assert not any(p.name.startswith("job-") for p in record.iterdir())


def test_send_cli_exit_status_and_progress(clean_sim, job):
    sim, record = clean_sim
    planes, folder = job
    proc = subprocess.run([sys.executable, "-m", "devices", "send", "--port", sim.path, str(folder),
                           "--json", "--timeout", "30"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "pass 5/5" in proc.stderr and "confirmed" in proc.stderr
    result = json.loads(proc.stdout)
    _assert_recorded(record, result["job_id"], planes)


def test_send_cli_failure_is_one_line_and_nonzero(tmp_path, job):
    _, folder = job
    with SimProcess("--record", tmp_path / "rec", "--fault", "ribbon=black:10") as sim:
        proc = subprocess.run([sys.executable, "-m", "devices", "send", "-q", "--port", sim.path, str(folder)],
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and "RIBBON_OUT" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_send_cli_bad_folder_is_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "devices", "send", "--port", str(tmp_path / "no-tty"),
                           str(tmp_path / "no-such-folder")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "no-such-folder" in proc.stderr and "Traceback" not in proc.stderr


def test_missing_port_is_a_clear_connection_error(tmp_path):
    with pytest.raises(ConnectionLostError, match="no-tty"):
        Printer.connect(str(tmp_path / "no-tty"))


def test_sim_cli_refuses_a_bad_fault_in_one_line():
    proc = subprocess.run([sys.executable, "-m", "sim", "serve", "--pty", "--fault", "jam@pass=x"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "jam@pass=x" in proc.stderr and proc.stderr.count("\n") == 1


@pytest.mark.parametrize("option, value, says", [
    ("--dpi", ["70000", "600"], "65535"),
    ("--dpi", ["0", "600"], "65535"),
    ("--serial", ["x" * 300], "255 UTF-8 bytes"),
    ("--max-width", ["0"], "4294967295"),
    # a repeated ink is named (it was reported as "at most 255 distinct inks")
    ("--inks", ["cyan,black,cyan,gloss,black"], "'cyan', 'black' given more than once"),
    ("--inks", [",".join(f"ink{k}" for k in range(256))], "256 inks, the protocol carries at most 255"),
])
def test_sim_cli_refuses_option_values_the_protocol_cannot_carry(option, value, says):
    # Before, these were accepted and the simulator died (exit 2) at the first IDENTIFY
    # of a connected host, or reported a printer no host can use.
    proc = subprocess.Popen([sys.executable, "-m", "sim", "serve", "--pty", option, *value],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate(timeout=10)
        pytest.fail(f"sim serve {option} {value[0][:10]}: kept serving")
    assert proc.returncode == 2 and out == ""
    assert option in err and err.count("\n") == 1 and "Traceback" not in err
    assert says in err, err


def test_send_cli_ctrl_c_while_connecting_is_130_without_a_traceback(tmp_path, job):
    # A port where nobody answers: the CLI is inside Printer.connect (sending CONNECTs)
    # when the interrupt comes; the docs promise exit 130 and one line, no traceback.
    # --connect-timeout far beyond the test's own deadline: the CLI is still connecting when
    # the interrupt lands however loaded the machine is (with the 2 s of CONNECTs it had, a
    # busy machine let it give up first: exit 1). The test waits on the CONNECT frame, an
    # event, not on the retry schedule; tests/test_devices_cli.py covers the other moments.
    _, folder = job
    master, slave = os.openpty()
    try:
        proc = subprocess.Popen([sys.executable, "-m", "devices", "send", "-q", "--connect-timeout", "600",
                                 "--port", os.ttyname(slave), str(folder)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            ready, _, _ = select.select([master], [], [], 30)
            assert ready, "the CLI never sent a CONNECT"
            assert os.read(master, 1024).startswith(b"\xa5\x5a\x03")  # a CONNECT frame
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=10)
    finally:
        os.close(master)
        os.close(slave)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.count("\n") == 1 and "interrupted" in err


def test_job_timeout_while_the_printer_is_silent_is_a_timeout(tmp_path):
    # The printer stops answering mid-job (a stopped process: nothing reads the pty). The
    # job's timeout is what ends it: TimeoutError, as print_job documents, not a
    # ConnectionLostError claiming reconnect_timeout ran out when no reconnect was tried.
    planes = random_planes(("cyan",), 400, 1024, seed=3)
    folder = write_separations(planes, tmp_path / "big")
    with SimProcess() as sim:
        def stop_printer(event):
            if event.event == "begin":
                os.kill(sim.proc.pid, signal.SIGSTOP)
        try:
            with Printer.connect(sim.path, reconnect_timeout=60.0) as printer:
                with pytest.raises(TimeoutError, match="timed out"):
                    printer.print_job(folder, progress=stop_printer, timeout=2.0)
        finally:
            os.kill(sim.proc.pid, signal.SIGCONT)
