"""printerctl against a real ``printerd serve`` with a simulated printer, as subprocesses.

Tables for people, ``--json`` for programs, the documented exit statuses (0 ok, 1 failure,
2 bad input, 69 daemon not reachable), ``--socket`` and ``PRINTERD_SOCKET``, and the
progress bar of ``submit --wait`` only on a terminal.
"""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import time

import pytest

from printerd.testing import QUICK_MAPPING, SOURCE_ROOT, DaemonProcess, small_document


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    with DaemonProcess(tmp_path_factory.mktemp("ctl"), extra=QUICK_MAPPING) as d:
        yield d


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ctl-docs")
    (d / "card.svbrdf").write_bytes(small_document(0))
    (d / "other.svbrdf").write_bytes(small_document(1))
    (d / "notes.svbrdf").write_text("not a document\n")
    return d


def printerctl(*args: str, socket=None, input: bytes | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SOURCE_ROOT))
    env.pop("PRINTERD_SOCKET", None)
    if socket is not None:
        env["PRINTERD_SOCKET"] = str(socket)
    return subprocess.run([sys.executable, "-m", "printerd.cli", *args], capture_output=True, env=env,
                          timeout=600, input=input)


def out(r: subprocess.CompletedProcess) -> str:
    return r.stdout.decode()


def test_status_table_and_json(daemon):
    r = printerctl("status", socket=daemon.socket)
    assert r.returncode == 0, r.stderr
    lines = out(r).splitlines()
    assert lines[0].startswith("printerd ") and "jobs queued" in lines[0]
    assert lines[1].split()[:3] == ["PRINTER", "STATE", "REASONS"]
    assert lines[2].split()[0] == "sim"
    r = printerctl("status", "--json", socket=daemon.socket)
    status = json.loads(r.stdout)
    assert status["printers"][0]["name"] == "sim" and status["pid"] == daemon.process.pid


def test_status_of_one_printer_and_inks(daemon):
    printer = daemon.client().printer("sim")
    r = printerctl("status", "sim", socket=daemon.socket)
    assert r.returncode == 0, r.stderr
    assert "printer:   sim" in out(r) and f"inkset:    {printer['inkset']}" in out(r)
    ink_rows = [line.split() for line in out(r).splitlines() if line.startswith("sim ")]
    assert [row[1] for row in ink_rows] == [ink["name"] for ink in printer["inks"]]
    r = printerctl("inks", "--json", socket=daemon.socket)
    assert json.loads(r.stdout) == {"sim": printer["inks"]}
    r = printerctl("inks", "sim", socket=daemon.socket)
    assert [line.split()[1] for line in out(r).splitlines()[1:]] == [ink["name"] for ink in printer["inks"]]


def test_submit_wait_completes_and_jobs_lists_it(daemon, files):
    r = printerctl("submit", str(files / "card.svbrdf"), "--wait", "--json", socket=daemon.socket)
    assert r.returncode == 0, r.stderr
    job = json.loads(r.stdout)
    assert job["state"] == "completed" and job["title"] == "card.svbrdf" and job["origin"] == "cli"
    assert job["owner_uid"] == os.getuid()
    r = printerctl("jobs", "--all", socket=daemon.socket)
    row = next(line.split() for line in out(r).splitlines() if line.split()[0] == str(job["id"]))
    assert row[1:4] == ["sim", job["owner"], "card.svbrdf"] and row[5] == "completed"
    assert row[4] == time.strftime("%H:%M:%S", time.localtime(job["created"]))  # submitted today
    r = printerctl("jobs", "--all", "--json", socket=daemon.socket)
    assert job["id"] in [j["id"] for j in json.loads(r.stdout)["jobs"]]  # shaped like GET /v1/jobs
    # finished jobs are not in the queue
    r = printerctl("jobs", "--json", socket=daemon.socket)
    assert job["id"] not in [j["id"] for j in json.loads(r.stdout)["jobs"]]


def test_hold_release_cancel_and_their_refusals(daemon, files):
    r = printerctl("submit", str(files / "other.svbrdf"), "--hold", "--title", "held one", socket=daemon.socket)
    assert r.returncode == 0, r.stderr
    job_id = int(out(r).split()[1])
    assert out(r).strip() == f"job {job_id} on sim: pending-held (job-hold-until-specified)"
    r = printerctl("jobs", "--json", socket=daemon.socket)
    assert {j["id"]: j["state"] for j in json.loads(r.stdout)["jobs"]}[job_id] == "pending-held"
    r = printerctl("cancel", str(job_id), "--json", socket=daemon.socket)
    assert r.returncode == 0 and json.loads(r.stdout)["state"] == "canceled"
    r = printerctl("release", str(job_id), socket=daemon.socket)
    assert r.returncode == 1 and "not held" in r.stderr.decode()  # 409 is a failure, not bad input
    r = printerctl("hold", str(job_id), socket=daemon.socket)
    assert r.returncode == 1 and "error:" in r.stderr.decode()
    r = printerctl("cancel", "999999", socket=daemon.socket)
    assert r.returncode == 2 and "999999" in r.stderr.decode()  # no such job: bad input
    r = printerctl("cancel", "twelve", socket=daemon.socket)
    assert r.returncode == 2  # usage


def test_pause_and_resume(daemon, files):
    r = printerctl("pause", "sim", socket=daemon.socket)
    assert r.returncode == 0, r.stderr
    assert out(r).strip().endswith("(paused)")
    try:
        r = printerctl("submit", str(files / "card.svbrdf"), "--json", socket=daemon.socket)
        job = json.loads(r.stdout)
        time.sleep(1.0)
        now = daemon.client().job(job["id"])  # paused: it may be prepared, but nothing prints
        assert now["state"] in ("pending", "processing") and now["printed_job_id"] is None
        assert now["stage"] not in ("printing", "done")
    finally:
        r = printerctl("resume", "sim", "--json", socket=daemon.socket)
    assert r.returncode == 0 and json.loads(r.stdout)["paused"] is False
    assert daemon.client().wait(job["id"])["state"] == "completed"
    r = printerctl("pause", "nope", socket=daemon.socket)
    assert r.returncode == 2


def test_bad_input_is_exit_2_and_a_bad_document_fails_its_job(daemon, files):
    r = printerctl("submit", str(files / "missing.svbrdf"), socket=daemon.socket)
    assert r.returncode == 2 and "missing.svbrdf" in r.stderr.decode() and b"Traceback" not in r.stderr
    r = printerctl("submit", str(files / "card.svbrdf"), "--printer", "nope", socket=daemon.socket)
    assert r.returncode == 2 and "nope" in r.stderr.decode()
    r = printerctl("submit", str(files / "notes.svbrdf"), "--wait", socket=daemon.socket)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert ": aborted" in out(r) and "document-format-error" in out(r)


def test_submit_from_standard_input(daemon, files):
    r = printerctl("submit", "-", "--json", socket=daemon.socket, input=(files / "card.svbrdf").read_bytes())
    assert r.returncode == 0, r.stderr
    job = json.loads(r.stdout)
    assert job["title"] == "stdin" and job["size"] == (files / "card.svbrdf").stat().st_size


def test_the_socket_option_before_or_after_the_command(daemon):
    assert printerctl("--socket", str(daemon.socket), "status", "--json").returncode == 0
    assert printerctl("status", "--json", "--socket", str(daemon.socket)).returncode == 0


def test_daemon_not_reachable_is_exit_69_saying_how_to_start_it(tmp_path):
    for args, sock in ((["status"], tmp_path / "absent.sock"), (["jobs", "--socket", str(tmp_path / "x.sock")], None)):
        r = printerctl(*args, socket=sock)
        assert r.returncode == 69, r.stderr
        err = r.stderr.decode()
        assert "printerd serve" in err and "not reachable" in err and len(err.splitlines()) == 1
    # a socket file with nothing listening: refused
    import socket as _socket

    s = _socket.socket(_socket.AF_UNIX)
    s.bind(str(tmp_path / "dead.sock"))
    s.close()
    r = printerctl("status", socket=tmp_path / "dead.sock")
    assert r.returncode == 69 and "refused" in r.stderr.decode()


def _run_on_a_terminal(args: list[str], socket) -> tuple[int, bytes]:
    """Run printerctl with its stdout on a pty; its exit status and everything it wrote."""
    env = dict(os.environ, PYTHONPATH=str(SOURCE_ROOT), PRINTERD_SOCKET=str(socket), COLUMNS="100", TERM="xterm")
    pid, fd = pty.fork()
    if pid == 0:
        os.execve(sys.executable, [sys.executable, "-m", "printerd.cli", *args], env)
    output = b""
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 1.0)
        if r:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not chunk:
                break
            output += chunk
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    return os.waitstatus_to_exitcode(status), output


def test_wait_shows_a_progress_bar_on_a_terminal_and_none_when_piped(daemon, files):
    code, shown = _run_on_a_terminal(["submit", str(files / "card.svbrdf"), "--wait"], daemon.socket)
    assert code == 0, shown
    assert b"\x1b[" in shown and "━".encode() in shown  # rich's bar, drawn with escapes
    assert b": completed" in shown
    r = printerctl("submit", str(files / "card.svbrdf"), "--wait", socket=daemon.socket)
    assert r.returncode == 0
    assert b"\x1b" not in r.stdout and "━".encode() not in r.stdout
    accepted, final = out(r).splitlines()  # piped: a line when accepted, one when it ended
    assert ": pending" in accepted or ": processing" in accepted
    assert ": completed" in final


def test_interrupting_wait_exits_130_and_the_job_goes_on(daemon, files):
    env = dict(os.environ, PYTHONPATH=str(SOURCE_ROOT), PRINTERD_SOCKET=str(daemon.socket))
    proc = subprocess.Popen([sys.executable, "-m", "printerd.cli", "submit", str(files / "card.svbrdf"), "--hold",
                             "--wait", "--title", "interrupted"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        # A held job never ends by itself; the first line says it was accepted and the wait began.
        first = proc.stdout.readline().decode()
        job = daemon.client().job(int(first.split()[1]))
        assert first.strip() == f"job {job['id']} on sim: pending-held (job-hold-until-specified)"
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130 and rest == b"", (rest, err)
    assert f"printerctl cancel {job['id']}" in err.decode() and b"Traceback" not in err
    assert daemon.client().job(job["id"])["state"] == "pending-held"  # untouched
    daemon.client().cancel(job["id"])


def test_without_socket_or_environment_the_default_configs_socket_is_used(tmp_path, daemon):
    env = dict(os.environ, PYTHONPATH=str(SOURCE_ROOT), XDG_RUNTIME_DIR=str(tmp_path))
    env.pop("PRINTERD_SOCKET", None)
    r = subprocess.run([sys.executable, "-m", "printerd.cli", "status"], capture_output=True, env=env, timeout=120)
    assert r.returncode == 69
    assert f"not reachable at {tmp_path}/printerd/printerd.sock " in r.stderr.decode()
    # PRINTERD_SOCKET wins over the default, --socket over both
    env["PRINTERD_SOCKET"] = str(daemon.socket)
    r = subprocess.run([sys.executable, "-m", "printerd.cli", "status", "--json"], capture_output=True, env=env,
                       timeout=120)
    assert r.returncode == 0
    r = subprocess.run([sys.executable, "-m", "printerd.cli", "status", "--socket", str(tmp_path / "no.sock")],
                       capture_output=True, env=env, timeout=120)
    assert r.returncode == 69 and str(tmp_path / "no.sock") in r.stderr.decode()


# -- daily use: pipes, several jobs, times, --version, interrupts (issue 27, 29) ---------------

def test_version_names_the_package_version():
    from printerd import __version__

    r = printerctl("--version")
    assert r.returncode == 0 and out(r).strip() == f"printerctl {__version__}"


def test_a_closed_pipe_is_not_an_error(daemon):
    """``printerctl status | head -1``: the reader goes away; no traceback, no 'internal error'."""
    for args in (["status"], ["jobs", "--all"], ["status", "--json"]):
        read_end, write_end = os.pipe()
        os.close(read_end)  # every write now fails with EPIPE, whatever the timing
        env = dict(os.environ, PYTHONPATH=str(SOURCE_ROOT), PRINTERD_SOCKET=str(daemon.socket))
        r = subprocess.run([sys.executable, "-m", "printerd.cli", *args], stdout=write_end,
                           stderr=subprocess.PIPE, env=env, timeout=120)
        os.close(write_end)
        assert r.returncode == 0 and r.stderr == b"", (args, r.stderr)


def test_cancel_several_ids_all_and_by_user(daemon, files):
    me = daemon.client().status()  # any call: the daemon is up
    assert me
    ids = []
    for _ in range(4):
        r = printerctl("submit", str(files / "other.svbrdf"), "--hold", "--json", socket=daemon.socket)
        ids.append(json.loads(r.stdout)["id"])
    r = printerctl("cancel", str(ids[0]), str(ids[1]), "999999", socket=daemon.socket)
    assert r.returncode == 2, r.stderr  # the unknown one is bad input; the others still go
    lines = out(r).splitlines()
    assert all(line.startswith(f"job {i} on sim: canceled") for line, i in zip(lines, ids[:2], strict=True))
    assert "999999" in r.stderr.decode()
    owner = daemon.client().job(ids[2])["owner"]
    r = printerctl("cancel", "--user", owner, "--json", socket=daemon.socket)
    assert r.returncode == 0, r.stderr
    canceled = {j["id"] for j in json.loads(r.stdout)["jobs"]}
    assert {ids[2], ids[3]} <= canceled and not canceled & {ids[0], ids[1]}
    for i in ids:
        assert daemon.client().job(i)["state"] == "canceled"
    r = printerctl("cancel", "-a", socket=daemon.socket)
    assert r.returncode == 0 and out(r).strip() == "no jobs to cancel"
    r = printerctl("cancel", socket=daemon.socket)
    assert r.returncode == 2 and "-a" in r.stderr.decode()
    r = printerctl("cancel", "-a", str(ids[0]), socket=daemon.socket)
    assert r.returncode == 2


def test_status_counts_one_job_in_the_singular(daemon, files):
    r = printerctl("submit", str(files / "other.svbrdf"), "--hold", "--json", socket=daemon.socket)
    job_id = json.loads(r.stdout)["id"]
    try:
        queued = daemon.client().status()["queue_length"]
        first = out(printerctl("status", socket=daemon.socket)).splitlines()[0]
        assert first.endswith(f"{queued} job queued" if queued == 1 else f"{queued} jobs queued"), first
        assert "1 jobs" not in first
    finally:
        printerctl("cancel", str(job_id), socket=daemon.socket)


def test_submit_refuses_closed_stdin_and_a_title_that_is_not_utf8(daemon, files):
    env = dict(os.environ, PYTHONPATH=str(SOURCE_ROOT), PRINTERD_SOCKET=str(daemon.socket))
    r = subprocess.run(["sh", "-c", f'exec "{sys.executable}" -m printerd.cli submit - <&-'], env=env,
                       capture_output=True, timeout=120)
    assert r.returncode == 2 and "standard input is closed" in r.stderr.decode(), r.stderr
    title = os.fsdecode(b"caf\xe9")  # Latin-1 bytes in a UTF-8 locale: a surrogate escape
    r = subprocess.run([sys.executable, "-m", "printerd.cli", "submit", str(files / "card.svbrdf"),
                        "--title", title], env=env, capture_output=True, timeout=120)
    err = r.stderr.decode("utf-8", "replace")
    assert r.returncode == 2 and "not valid UTF-8" in err and "internal error" not in err, err


@pytest.mark.parametrize("module", ["argparse", "printerd.client"])
def test_ctrl_c_while_loading_exits_130_without_a_traceback(module, tmp_path):
    """A SIGINT delivered while printerctl's imports load (the module's own, then the
    client's inside main) ends it with 130 and one line, never a KeyboardInterrupt traceback.
    The interrupt is sent from an import hook, so the moment is exact whatever the load."""
    code = (
        "import importlib.abc, os, signal, sys\n"
        f"TARGET = {module!r}\n"
        "class Interrupt(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path, target=None):\n"
        "        if name == TARGET:\n"
        "            os.kill(os.getpid(), signal.SIGINT)\n"
        "        return None\n"
        "sys.modules.pop(TARGET, None)\n"
        "sys.meta_path.insert(0, Interrupt())\n"
        "from printerd.cli import main\n"
        f"sys.exit(main(['status', '--socket', {str(tmp_path / 'none.sock')!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(SOURCE_ROOT)),
                       capture_output=True, timeout=120)
    err = r.stderr.decode()
    assert r.returncode == 130 and "Traceback" not in err and "interrupted" in err, (r.returncode, err)
