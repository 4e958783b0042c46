"""The real daemon under a service manager played by the test: notify, watchdog, reload, stop,
socket activation.

``python -m printerd serve`` runs as a child process with ``$NOTIFY_SOCKET`` naming a
datagram socket the test reads (with the sender's credentials, as systemd does), and with
``$WATCHDOG_USEC`` set; socket activation goes through Debian's ``systemd-socket-activate``.
No systemd runs. Every wait is on a datagram or on the API, never on the clock alone.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import printerd
from gamut.document import save
from gamut.document.examples import card
from printerd.client import Client
from tests.sdnotify import Manager

CODE = Path(printerd.__file__).resolve().parent.parent  # the printerd under test


def write_config(folder: Path, extra: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "printerd.toml"
    path.write_text(f'spool = "{folder / "spool"}"\nsocket = "{folder / "p.sock"}"\n{extra}\n'
                    '[mapping]\nmethod = "clip"\nclusters = 4\nseed = 0\n'
                    '[printers.p]\ndevice = "sim"\ninkset = "alps-reference"\ndpi = 100\n')
    return path


def child_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID") and not k.startswith("LISTEN_")}
    env["PYTHONPATH"] = os.pathsep.join([str(CODE), os.environ.get("PYTHONPATH", "")])
    env.update(extra)
    return env


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(k) for k in (task / "children").read_text().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


@pytest.fixture(scope="module")
def document(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("doc") / "card.svbrdf"
    save(card(ppi=20.0), path)
    return path.read_bytes()


@pytest.fixture
def manager(tmp_path):
    m = Manager(str(tmp_path / "notify"))
    yield m
    m.close()


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(30)


@pytest.mark.slow
def test_notify_watchdog_reload_and_stop_against_the_real_daemon(tmp_path, manager, document):
    config = write_config(tmp_path / "d")
    sock = config.parent / "p.sock"
    log = (tmp_path / "daemon.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "printerd", "serve", "--config", str(config)],
                            env=child_env(NOTIFY_SOCKET=manager.address, WATCHDOG_USEC="1000000"),
                            stdout=log, stderr=log)
    seen: list = []
    try:
        # READY=1 only once the API answers: the very first connect after it must succeed.
        lines, pid = manager.wait_for("READY", timeout=180, seen=seen)
        assert pid == proc.pid, "READY=1 must come from the main process (NotifyAccess=main)"
        client = Client(sock, timeout=30)
        status = client.status()
        assert status["pid"] == proc.pid and status["queue_length"] == 0
        assert any(line.startswith("STATUS=") for line in lines)

        # The variables are not handed down: the simulated printer and the workers run without.
        kids = descendants(proc.pid)
        assert kids, "the daemon runs its simulated printer and workers as child processes"
        for kid in kids:
            try:
                environ = Path(f"/proc/{kid}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            assert not any(e.startswith((b"NOTIFY_SOCKET=", b"WATCHDOG_USEC=")) for e in environ), kid

        # STATUS= follows the queue: a held job shows up in it.
        job = client.submit(document, title="card.svbrdf", hold=True)
        while True:
            lines, pid = manager.wait_for("STATUS", timeout=60, seen=seen)
            text = next(ln for ln in lines if ln.startswith("STATUS=")).removeprefix("STATUS=")
            if text.startswith("1 job queued"):
                break
        assert pid == proc.pid and "p: " in text

        # WATCHDOG=1 every half second (WATCHDOG_USEC=1 s), from the daemon itself.
        manager.wait_for("WATCHDOG", timeout=30, seen=seen)
        manager.wait_for("WATCHDOG", timeout=30, seen=seen)
        pings = [p for lines_, p in seen if "WATCHDOG=1" in lines_]
        assert len(pings) >= 2 and set(pings) == {proc.pid}

        # SIGHUP: RELOADING=1, then READY=1 once the new config runs; the held job is still there.
        config.write_text(config.read_text().replace('spool =', 'retention = "2d"\nspool =', 1))
        proc.send_signal(signal.SIGHUP)
        lines, _ = manager.wait_for("RELOADING", timeout=60, seen=seen)
        assert any(ln.startswith("MONOTONIC_USEC=") for ln in lines)
        lines, _ = manager.wait_for("READY", timeout=60, seen=seen)
        assert "STATUS=config reloaded" in lines
        assert [(j["id"], j["state"]) for j in client.jobs()] == [(job["id"], "pending-held")]

        # A config that does not load: reported, the running one kept, the daemon up.
        good = config.read_text()
        config.write_text(good + "\nworkers = 0\n")
        proc.send_signal(signal.SIGHUP)
        manager.wait_for("RELOADING", timeout=60, seen=seen)
        lines, _ = manager.wait_for("READY", timeout=60, seen=seen)
        failed = next(ln for ln in lines if ln.startswith("STATUS="))
        assert "reload failed" in failed and "workers" in failed and "\n" not in failed
        assert client.status()["queue_length"] == 1

        # SIGTERM: STOPPING=1 and a clean exit; the held job stays in the journal.
        proc.send_signal(signal.SIGTERM)
        manager.wait_for("STOPPING", timeout=60, seen=seen)
        assert proc.wait(120) == 0
        assert not sock.exists()
    finally:
        stop(proc)
        log.close()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("systemd-socket-activate") is None,
                    reason="systemd-socket-activate not installed (Debian package systemd)")
def test_socket_activation_serves_the_passed_socket(tmp_path, manager):
    config = write_config(tmp_path / "d")  # its own socket is p.sock: the passed one must win
    passed = tmp_path / "activated.sock"
    env = child_env()
    log = (tmp_path / "daemon.log").open("wb")
    proc = subprocess.Popen(["systemd-socket-activate", "-l", str(passed), "--fdname=printerd.socket",
                             "-E", f"PYTHONPATH={env['PYTHONPATH']}", "-E", f"PATH={env['PATH']}",
                             "-E", f"HOME={env.get('HOME', '/')}", "-E", f"NOTIFY_SOCKET={manager.address}",
                             sys.executable, "-m", "printerd", "serve", "--config", str(config)],
                            env=env, stdout=log, stderr=log)
    try:
        deadline = time.monotonic() + 60
        while not passed.exists():  # bound by systemd-socket-activate before the daemon runs
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "daemon.log").read_text()
            time.sleep(0.02)
        # The first client's connection starts the daemon (exec in place: same pid), which
        # answers it on the inherited socket.
        status = None
        while status is None:
            try:
                status = Client(passed, timeout=180).status()
            except Exception:  # noqa: BLE001 - bound but not yet listening: try again
                assert proc.poll() is None and time.monotonic() < deadline + 180
                time.sleep(0.05)
        assert status["pid"] == proc.pid
        lines, pid = manager.wait_for("READY", timeout=60)
        assert pid == proc.pid and f"STATUS=serving on {passed}" in lines
        assert not (config.parent / "p.sock").exists(), "the daemon bound its own socket besides the passed one"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(120) == 0
        assert passed.exists(), "the passed socket is the manager's: the daemon must not remove it"
    finally:
        stop(proc)
        log.close()


def test_status_line_names_the_queue_and_each_printers_state():
    from printerd.daemon.serve import status_line

    assert status_line({"queue_length": 1, "printers": [{"name": "p", "state": "idle", "state_reasons": ["none"]}]}) \
        == "1 job queued; p: idle"
    assert status_line({"queue_length": 0, "printers": [
        {"name": "a", "state": "stopped", "state_reasons": ["media-empty", "cover-open"]},
        {"name": "b", "state": "processing", "state_reasons": []}]}) \
        == "0 jobs queued; a: stopped (media-empty, cover-open), b: processing"
