"""``python -m devices`` as a hostile user meets it: bad options, Ctrl-C at every moment, and
the ways a host that gives up could leave the printer wedged (issue 14).

Every case runs the CLI in a subprocess. The printer is either the simulator in another
process on a real pty (``sim.testing.SimProcess``), or, for the moments of connecting that
the simulator passes through too fast to hit, a scripted device on a pty in this process
(:class:`ScriptedDevice`): it stays silent, or answers the link but not a request, for as
long as the test needs, so each interrupt lands at a known step. Nothing waits on a clock:
each test waits for the event (a frame, a message, a progress line) that puts the CLI where
the interrupt must land, with a generous deadline only against a hang.
"""

from __future__ import annotations

import os
import queue
import re
import select
import signal
import subprocess
import sys

import numpy as np
import OpenImageIO as oiio
import pytest

from devices.driver import Printer
from devices.frame import FrameKind, FrameParser
from devices.link import Link
from devices.messages import Abort, Identify, JobBegin, JobState
from halftone.folder import write_separations
from sim.printer import SimConfig, SimPrinter
from sim.pty_server import PtyTransport
from sim.testing import SimProcess, random_planes

INKS = ("silver", "cyan", "magenta", "yellow", "black")
DEADLINE = 60.0  # only against a hang; no test waits this long when it passes


@pytest.fixture
def job(tmp_path):
    return write_separations(random_planes(INKS, 200, 64, seed=4), tmp_path / "job")


@pytest.fixture
def slow_job(tmp_path):
    """Long enough that the simulator (at --row-time 0.002) is still printing it after 2 s."""
    return write_separations(random_planes(INKS, 600, 64, seed=5), tmp_path / "slow-job")


def _devices(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "devices", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "devices", *args], capture_output=True, text=True,
                          timeout=DEADLINE)


def _finish(proc: subprocess.Popen) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=DEADLINE)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    return proc.returncode, err


def _assert_interrupted(code: int, err: str) -> None:
    assert code == 130, err
    assert "Traceback" not in err and err.count("\n") == 1 and "interrupted" in err, err


class ScriptedDevice:
    """A device on a fresh pty in this process, advanced one step at a time by the test."""

    def __init__(self) -> None:
        self.transport = PtyTransport()
        self.path = self.transport.slave_path
        self.link: Link | None = None
        self.inbox: queue.Queue = queue.Queue()

    def wait_connects(self, n: int) -> None:
        """Read the line without answering until ``n`` CONNECT frames have come."""
        parser, seen = FrameParser(), 0
        while seen < n:
            data = self.transport.read(4096, DEADLINE)
            assert data, "the host sent no CONNECT"
            seen += sum(f.kind == FrameKind.CONNECT for f in parser.feed(data))

    def answer_link(self) -> None:
        """From now on the link answers (the next CONNECT opens a session)."""
        self.link = Link(self.transport, role="device", on_message=self.inbox.put).start()

    def next_message(self, kind: type):
        while True:
            m = self.inbox.get(timeout=DEADLINE)
            if isinstance(m, kind):
                return m

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
        self.transport.close()


@pytest.fixture
def device():
    d = ScriptedDevice()
    yield d
    d.close()


# --- Ctrl-C at every moment of connecting ------------------------------------------------------


@pytest.mark.parametrize("connects", [1, 3])
def test_ctrl_c_while_the_printer_does_not_answer_connect(device, job, connects):
    # --connect-timeout far beyond the test: the CLI is still connecting whenever the
    # interrupt comes, however loaded the machine (it was 2 s of CONNECTs, and lost).
    proc = _devices("send", "-q", "--connect-timeout", "600", "--port", device.path, str(job))
    device.wait_connects(connects)
    proc.send_signal(signal.SIGINT)
    _assert_interrupted(*_finish(proc))


def test_ctrl_c_while_waiting_for_identify(device, job):
    proc = _devices("send", "-q", "--port", device.path, str(job))
    device.answer_link()
    device.next_message(Identify)  # the session is open; the reply never comes
    proc.send_signal(signal.SIGINT)
    _assert_interrupted(*_finish(proc))


def test_ctrl_c_while_waiting_for_job_begin_aborts_the_job(device, job):
    # JOB_BEGIN is on the device: it may hold the job, so a host that gives up aborts it.
    proc = _devices("send", "-q", "--port", device.path, str(job))
    device.answer_link()
    device.next_message(Identify)
    device.link.send(SimPrinter(SimConfig(inks=INKS)).identify_reply())
    begin = device.next_message(JobBegin)
    proc.send_signal(signal.SIGINT)
    abort = device.next_message(Abort)
    assert abort.job_id == begin.job_id
    _assert_interrupted(*_finish(proc))


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.15, 0.3, 0.6])
def test_ctrl_c_during_start_up_is_never_a_traceback(device, job, delay):
    # Once the CLI's first statement runs, it exits 130 with one line, whichever import
    # or step it was in.
    proc = _devices("send", "-q", "--connect-timeout", "600", "--port", device.path, str(job))
    select.select([], [], [], delay)  # a moment of start-up, not a synchronisation
    proc.send_signal(signal.SIGINT)
    code, err = _finish(proc)
    if not _interpreters_own(code, err):
        _assert_interrupted(code, err)


def _interpreters_own(code: int, err: str) -> bool:
    """Whether a start-up interrupt was handled by CPython before any project code ran.

    Before Python installs its SIGINT handler the signal kills the process (the shell
    reports 130); while CPython imports ``site`` it reports "Fatal Python error:
    init_import_site" (exit 1); in runpy, before the package's ``__main__`` starts, it
    prints runpy's own traceback. None of these may show a frame of the project.
    """
    ours = re.search(r"[/\\](devices|sim)[/\\]\w+\.py", err)
    assert not ours, err
    return code == -signal.SIGINT or code == 1 and err.startswith("Fatal Python error: init_import_site")


# --- the printer is never left wedged ---------------------------------------------------------


def _wait_for_line(proc: subprocess.Popen, text: str) -> None:
    while True:
        ready, _, _ = select.select([proc.stderr], [], [], DEADLINE)
        line = proc.stderr.readline() if ready else ""
        assert line, f"the CLI ended (or hung) before printing {text!r}"
        if text in line:
            return


# (the line the CLI prints when the interrupt comes, how many Ctrl-Cs): streaming bands;
# all passes sent, waiting for JOB_DONE; two at once (the second lands in the give-up path,
# which must still abort the job). The driver acts on a recorded interrupt at its next wait
# (devices.interrupts), so each ends the same way.
@pytest.mark.parametrize("at, signals", [("pass 2/5", 1), ("waiting for the printer", 1), ("pass 2/5", 2)],
                         ids=["streaming", "waiting-for-job-done", "twice"])
def test_ctrl_c_mid_job_aborts_it_and_the_next_job_prints(tmp_path, slow_job, job, at, signals):
    record = tmp_path / "rec"
    # 10 ms a row: the printer is still printing the 3000 rows when the host has sent them all
    with SimProcess("--record", record, "--row-time", "0.01") as sim:
        proc = subprocess.Popen([sys.executable, "-m", "devices", "send", "--port", sim.path, str(slow_job)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for_line(proc, at)
        for _ in range(signals):
            proc.send_signal(signal.SIGINT)
        code, err = _finish(proc)
        assert code == 130 and "Traceback" not in err
        assert err.strip().splitlines()[-1].endswith("aborted on the printer"), err
        status = _run("status", "--port", sim.path)
        assert status.returncode == 0 and "job: none" in status.stdout, status.stdout + status.stderr
        again = _run("send", "-q", "--port", sim.path, str(job), "--json")
    assert again.returncode == 0, again.stderr
    assert len(list(record.glob("job-*-failed"))) == 1  # the interrupted one, aborted


def test_a_timed_out_job_is_aborted_and_the_next_session_prints(tmp_path, slow_job, job):
    with SimProcess("--row-time", "0.002") as sim:
        first = _run("send", "-q", "--port", sim.path, str(slow_job), "--timeout", "2")
        assert first.returncode == 1 and "timed out" in first.stderr and "Traceback" not in first.stderr
        assert first.stderr.count("\n") == 1
        again = _run("send", "-q", "--port", sim.path, str(job))
    assert again.returncode == 0, again.stderr


def test_a_job_left_behind_is_seen_and_aborted_by_a_new_session(slow_job, job):
    with SimProcess("--row-time", "0.002") as sim:
        class GiveUp(Exception):
            pass

        def give_up(event):
            if event.event == "pass" and event.pass_index == 1:
                raise GiveUp
        with Printer.connect(sim.path) as printer:
            with pytest.raises(GiveUp):
                printer.print_job(slow_job, progress=give_up, abort_on_give_up=False)
            left = printer.left_behind
        assert left is not None
        refused = _run("send", "-q", "--port", sim.path, str(job))
        assert refused.returncode == 1 and "BUSY" in refused.stderr
        status = _run("status", "--port", sim.path)
        assert f"job {left}: receiving" in status.stdout, status.stdout
        with Printer.connect(sim.path) as printer:
            current = printer.current_job()
            assert current is not None and current.job_id == left
            assert current.state == JobState.RECEIVING and current.passes[0].ended
        aborted = _run("abort", "--port", sim.path)
        assert aborted.returncode == 0 and f"job {left}: aborted" in aborted.stderr
        assert _run("abort", "--port", sim.path, "--job", str(left)).returncode == 0  # already failed
        again = _run("send", "-q", "--port", sim.path, str(job))
        assert again.returncode == 0, again.stderr
        with Printer.connect(sim.path) as printer:
            assert printer.current_job() is None and printer.abort_job() is None


def test_a_stale_job_failed_of_another_job_does_not_fail_the_new_one(slow_job, job):
    with SimProcess() as sim:
        with Printer.connect(sim.path) as printer:
            with pytest.raises(ZeroDivisionError):
                printer.print_job(slow_job, progress=lambda e: e.event == "pass" and 1 / 0,
                                  abort_on_give_up=False, job_id=77)
            # A late answer to an earlier session's ABORT: JOB_FAILED(77) arrives while
            # job 78 runs. It must be set aside, not end job 78 (it was DeviceProtocolError).
            printer.link.send(Abort(77))
            result = printer.print_job(job, job_id=78)
            assert result.job_id == 78 and printer.stale_events == 1


# --- bad input: exit 2, one line naming the option or file ---------------------------------------


@pytest.mark.parametrize("option, value", [
    ("--timeout", "nan"), ("--timeout", "inf"), ("--timeout", "0"), ("--timeout", "-1"),
    ("--reconnect-timeout", "nan"), ("--connect-timeout", "0"), ("--baud", "0"),
    ("--baud", "9e99"), ("--band-rows", "0"), ("--band-rows", "x"), ("--job-id", "0"),
])
def test_send_refuses_bad_option_values_naming_the_option(tmp_path, job, option, value):
    proc = _run("send", "--port", str(tmp_path / "tty"), str(job), option, value)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and option in proc.stderr, proc.stderr


def test_send_refuses_an_8_bit_plane_naming_the_file(tmp_path, job):
    # A contone TIFF in place of a halftoned plane: it printed thresholded, exit 0.
    path = job / "cyan.tif"
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(64, 200, 1, oiio.UINT8))
    out.write_image(np.full((200, 64), 200, np.uint8))
    out.close()
    with SimProcess() as sim:
        proc = _run("send", "-q", "--port", sim.path, str(job))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and "cyan.tif" in proc.stderr and "1-bit" in proc.stderr


@pytest.mark.parametrize("command", [["send"], ["status"], ["abort"]])
def test_an_unreachable_port_is_exit_1_naming_it(tmp_path, job, command):
    port = str(tmp_path / "no-tty")
    proc = _run(*command, "--port", port, *([str(job)] if command == ["send"] else []))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and port in proc.stderr


def test_a_printer_that_never_answers_is_exit_1(device, job):
    proc = _run("send", "-q", "--connect-timeout", "0.5", "--port", device.path, str(job))
    assert proc.returncode == 1 and "CONNECT" in proc.stderr and proc.stderr.count("\n") == 1


# --- sim serve --link: never a user's file, never another simulator's link ---------------------


def _sim(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim", "serve", "--pty", *args], capture_output=True,
                          text=True, timeout=DEADLINE)


def test_sim_link_refuses_to_replace_a_regular_file(tmp_path):
    user_file = tmp_path / "f.txt"
    user_file.write_text("a user's notes\n")
    proc = _sim("--link", str(user_file))
    assert proc.returncode == 2 and "--link" in proc.stderr and proc.stderr.count("\n") == 1
    assert user_file.read_text() == "a user's notes\n" and not user_file.is_symlink()


def test_sim_link_refuses_a_symlink_that_is_not_a_tty_link(tmp_path):
    target = tmp_path / "notes"
    target.write_text("x")
    (tmp_path / "l").symlink_to(target)
    proc = _sim("--link", str(tmp_path / "l"))
    assert proc.returncode == 2 and "--link" in proc.stderr
    assert os.readlink(tmp_path / "l") == str(target)


def test_a_second_sim_on_the_same_link_is_refused_and_the_first_keeps_it(tmp_path):
    link = tmp_path / "tty"
    with SimProcess("--link", link) as first:
        pts = os.readlink(link)
        second = _sim("--link", str(link))
        assert second.returncode == 2 and "another simulator" in second.stderr
        assert os.readlink(link) == pts  # neither replaced nor removed by the second
        assert Printer.connect(first.path).close() is None  # and still served
    assert not link.exists()  # the first removes its own link on exit


def test_a_killed_sims_link_is_taken_over(tmp_path):
    link = tmp_path / "tty"
    sim = SimProcess("--link", link).start()
    sim.proc.kill()
    sim.stop(keep_stale_link=True)
    assert link.is_symlink()  # left behind by the kill
    with SimProcess("--link", link) as again:
        Printer.connect(again.path).close()
        again.proc.kill()
    # The harness removes what a killed simulator leaves, so that a host reconnecting meanwhile
    # cannot open the pseudo-terminal number the kernel has handed to another process.
    assert not link.exists() and not link.is_symlink()


@pytest.mark.parametrize("option, value", [("--baud", "inf"), ("--baud", "nan"), ("--baud", "0"),
                                           ("--row-time", "inf"), ("--ber", "nan")])
def test_sim_refuses_non_finite_options(option, value):
    proc = _sim(option, value)
    assert proc.returncode == 2 and option in proc.stderr and proc.stderr.count("\n") == 1


def test_sim_unwritable_record_folder_is_exit_1(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    proc = _sim("--record", str(blocker / "rec"))
    assert proc.returncode == 1 and "--record" in proc.stderr and proc.stderr.count("\n") == 1


def test_a_job_left_behind_is_resumed_by_print_job_with_its_id(tmp_path, slow_job):
    # The daemon's case: it prints with abort_on_give_up=False and, after a restart, calls
    # print_job again with the job's device id. The device answers the repeated JOB_BEGIN
    # with the job's state and the driver goes on from there, sending no pass twice.
    from halftone.folder import read_separations

    record = tmp_path / "rec"
    with SimProcess("--record", record) as sim:
        with Printer.connect(sim.path) as printer:
            with pytest.raises(KeyboardInterrupt):
                printer.print_job(slow_job, job_id=4242, abort_on_give_up=False, band_rows=32,
                                  progress=lambda e: e.event == "pass" and e.pass_index == 3 and _interrupt())
            assert printer.left_behind == 4242
        with Printer.connect(sim.path) as printer:
            state = printer.current_job()
            assert state is not None and state.job_id == 4242 and [p.ended for p in state.passes[:3]] == [1, 1, 1]
            events = []
            result = printer.print_job(slow_job, job_id=4242, progress=events.append)
            assert printer.left_behind is None
            # Once more with the id (a daemon restarted after the job ended): the device
            # says DONE, the driver confirms the totals and sends no band.
            again = printer.print_job(slow_job, job_id=4242)
            assert again.wire_bytes == 0 and again.crc32 == result.crc32
    sent = read_separations(slow_job)
    got = read_separations(record / "job-4242")
    assert all(np.array_equal(got.planes[ink], sent.planes[ink]) for ink in INKS)
    stride = (64 + 7) // 8
    assert result.wire_bytes <= 2 * 600 * stride  # passes 3 and 4 only (uncompressed at most)
    assert [e.pass_index for e in events if e.event == "pass"] == [3, 4]
    assert [p.name for p in record.iterdir()] == ["job-4242"]  # recorded once


def _interrupt():
    raise KeyboardInterrupt


def test_a_deeply_nested_job_json_is_bad_input(tmp_path):
    folder = tmp_path / "nested"
    folder.mkdir()
    (folder / "job.json").write_text("[" * 100_000 + "]" * 100_000)
    proc = _run("send", "--port", str(tmp_path / "tty"), str(folder))
    assert proc.returncode == 2 and "job.json" in proc.stderr and proc.stderr.count("\n") == 1


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.1, 0.2, 0.3])
def test_sim_ctrl_c_at_start_up_is_never_a_traceback_of_ours(tmp_path, delay):
    # Serving, SIGINT is the normal stop (exit 0, link removed); before that, 130 and one
    # line; before the project's first statement, the interpreter's own (_interpreters_own).
    link = tmp_path / "tty"
    proc = subprocess.Popen([sys.executable, "-m", "sim", "serve", "--pty", "--link", str(link)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    select.select([], [], [], delay)  # a moment of start-up, not a synchronisation
    proc.send_signal(signal.SIGINT)
    code, err = _finish(proc)
    if _interpreters_own(code, err):
        return
    assert code in (0, 130), (code, err)
    assert err == ("" if code == 0 else "python -m sim: interrupted\n")
    assert not link.exists()


def test_sim_ctrl_c_while_a_host_streams_stops_it_cleanly(tmp_path, slow_job):
    # The simulator's main thread is inside its link's waits mid-job: Ctrl-C stops the server
    # (exit 0, link removed), it does not raise out of a wait (it was exit 130 there).
    with SimProcess("--link", tmp_path / "tty", "--row-time", "0.01") as sim:
        proc = subprocess.Popen([sys.executable, "-m", "devices", "send", "--reconnect-timeout", "1",
                                 "--port", sim.path, str(slow_job)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for_line(proc, "pass 2/5")
        sim.signal(signal.SIGINT)
        assert sim.proc.wait(DEADLINE) == 0
        assert sim.log() == "" and not (tmp_path / "tty").exists()
        code, err = _finish(proc)
    assert code == 1 and "Traceback" not in err  # the host lost its printer: exit 1, said so


def test_sim_ctrl_c_while_serving_stops_it_cleanly(tmp_path):
    with SimProcess("--link", tmp_path / "tty") as sim:
        sim.signal(signal.SIGINT)
        assert sim.proc.wait(DEADLINE) == 0
        assert sim.log() == "" and not (tmp_path / "tty").exists()


def test_list_into_a_closed_pipe_says_nothing():
    # `python -m devices list | head -0`: the reader is gone; no traceback, no
    # "Exception ignored" at exit.
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run([sys.executable, "-m", "devices", "list", "--json"], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=DEADLINE)
    finally:
        os.close(write_end)
    assert proc.returncode == 1 and proc.stderr == ""
