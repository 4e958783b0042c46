"""printerd.systemd: sd_notify, the watchdog and socket activation, against real sockets.

No systemd runs: the test plays the manager. It binds the AF_UNIX datagram socket that
``$NOTIFY_SOCKET`` names (a path, or an ``@name`` in the abstract namespace) and reads what
arrives, with the sender's credentials (SO_PASSCRED), as the manager does. Socket activation
runs a real child process that inherits listening sockets as descriptors 3, 4, ... (through
``systemd-socket-activate`` where it is installed, and by hand otherwise).
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import pytest

from printerd import systemd
from printerd.systemd import Notifier, Watchdog, activated_unix_socket, listen_fds, notify, watchdog_interval
from tests.sdnotify import Manager

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def path_manager(tmp_path):
    m = Manager(str(tmp_path / "notify"))
    yield m
    m.close()


@pytest.fixture
def abstract_manager():
    m = Manager(f"@printerd-test-{uuid.uuid4().hex}")
    yield m
    m.close()


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch):
    for key in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "LISTEN_FDS", "LISTEN_PID", "LISTEN_FDNAMES"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setattr(systemd, "_default", None)
    monkeypatch.setattr(systemd, "_default_kept", False)


# -- notify ------------------------------------------------------------------------------------

@pytest.mark.parametrize("manager", ["path_manager", "abstract_manager"])
def test_notify_sends_one_datagram_with_our_credentials(request, manager, monkeypatch):
    m = request.getfixturevalue(manager)
    monkeypatch.setenv("NOTIFY_SOCKET", m.address)
    assert notify("READY=1", "STATUS=2 jobs queued; sim: idle") is True
    lines, pid = m.receive()
    assert lines == ["READY=1", "STATUS=2 jobs queued; sim: idle"]
    assert pid == os.getpid()  # what NotifyAccess=main checks


def test_notify_is_a_noop_without_a_manager(path_manager):
    assert notify("READY=1") is False
    assert Notifier("").notify("READY=1") is False
    assert not path_manager.pending()


def test_a_newline_in_a_value_cannot_forge_an_assignment(path_manager):
    Notifier(path_manager.address).notify("STATUS=printer 'a\nREADY=1'")
    lines, _ = path_manager.receive()
    assert lines == ["STATUS=printer 'a READY=1'"]


def test_notify_refuses_a_line_without_an_assignment(path_manager):
    with pytest.raises(ValueError, match="KEY=VALUE"):
        Notifier(path_manager.address).notify("READY")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        notify("=1")  # even with no manager: a programming error shows in tests


def test_unset_environment_hides_the_socket_from_children_but_keeps_notifying(path_manager, monkeypatch):
    monkeypatch.setenv("NOTIFY_SOCKET", path_manager.address)
    assert notify("READY=1", unset_environment=True)
    assert "NOTIFY_SOCKET" not in os.environ
    child = subprocess.run([sys.executable, "-c", "import os; print(os.environ.get('NOTIFY_SOCKET'))"],
                           capture_output=True, text=True, check=True)
    assert child.stdout.strip() == "None"
    assert notify("STOPPING=1")
    assert path_manager.receive()[0] == ["READY=1"]
    assert path_manager.receive()[0] == ["STOPPING=1"]


def test_a_manager_that_went_away_does_not_raise(tmp_path, caplog):
    gone = Manager(str(tmp_path / "gone"))
    gone.close()  # the path stays, nobody reads it: ECONNREFUSED
    n = Notifier(gone.address)
    assert n.notify("READY=1") is False
    assert Notifier(str(tmp_path / "never")).notify("READY=1") is False  # ENOENT
    assert n.notify("STATUS=x") is False
    assert sum("cannot notify" in r.message for r in caplog.records) == 2  # once per notifier


def test_an_unusable_address_disables_notification(caplog):
    n = Notifier("vsock:2:1234")
    assert not n.enabled and n.notify("READY=1") is False
    assert "not a path" in caplog.text


# -- watchdog ----------------------------------------------------------------------------------

def test_watchdog_interval_reads_usec_and_checks_the_pid():
    me = os.getpid()
    assert watchdog_interval({"WATCHDOG_USEC": "30000000"}) == 30.0
    assert watchdog_interval({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(me)}) == 0.5
    assert watchdog_interval({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(me + 1)}) is None
    assert watchdog_interval({}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "lots"}) is None


def test_watchdog_from_environ_consumes_the_variables(monkeypatch):
    monkeypatch.setenv("WATCHDOG_USEC", "4000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    wd = Watchdog.from_environ()
    assert wd.interval == 4.0 and wd.period == 2.0
    assert "WATCHDOG_USEC" not in os.environ and "WATCHDOG_PID" not in os.environ
    assert Watchdog.from_environ() is None


class StampedNotifier(Notifier):
    """A real notifier that also notes when each datagram left (the receiver may lag)."""

    def __init__(self, address: str) -> None:
        super().__init__(address)
        self.sent_at: list[float] = []

    def notify(self, *lines: str) -> bool:
        self.sent_at.append(time.monotonic())
        return super().notify(*lines)


def test_watchdog_task_pings_at_half_the_interval(path_manager):
    notifier = StampedNotifier(path_manager.address)
    wd = Watchdog(0.2, notifier=notifier)

    async def main():
        task = asyncio.create_task(wd.run())
        try:
            for _ in range(3):
                lines, pid = await asyncio.to_thread(path_manager.receive)
                assert lines == ["WATCHDOG=1"] and pid == os.getpid()
        finally:
            task.cancel()

    asyncio.run(main())
    assert wd.period == 0.1 and wd.pings >= 3
    # Never sent faster than half the interval: asyncio.sleep never returns early, so this
    # lower bound holds however loaded the machine is.
    sent = notifier.sent_at
    assert all(b - a >= 0.1 * 0.99 for a, b in zip(sent, sent[1:]))


def test_watchdog_withholds_pings_while_unhealthy(path_manager):
    state = {"healthy": False, "checks": 0}

    def healthy():
        state["checks"] += 1
        if state["checks"] == 3:
            state["healthy"] = True
        if state["checks"] == 2:
            raise RuntimeError("engine thread died")
        return state["healthy"]

    wd = Watchdog(0.05, healthy=healthy, notifier=Notifier(path_manager.address))
    thread = wd.start_thread()
    try:
        lines, _ = path_manager.receive()
    finally:
        wd.stop()
        thread.join(10)
    assert lines == ["WATCHDOG=1"]
    assert state["checks"] >= 3  # the first ping came only after the check turned healthy
    assert not thread.is_alive()


def test_watchdog_rejects_a_nonsense_interval():
    with pytest.raises(ValueError, match="positive"):
        Watchdog(0)


# -- socket activation -------------------------------------------------------------------------

# The child: takes its passed descriptors, reports what it got and what its environment still
# says, then answers one connection on each socket with its name.
CHILD = textwrap.dedent("""
    import json, os, sys
    from printerd.systemd import listen_fds
    got = listen_fds()
    report = {
        "pid": os.getpid(),
        "fds": [[p.fd, p.name, p.socket is not None and p.socket.getsockname(),
                 p.socket is not None and p.socket.type == 1, os.get_inheritable(p.fd)] for p in got],
        "env": {k: os.environ.get(k) for k in ("LISTEN_FDS", "LISTEN_PID", "LISTEN_FDNAMES")},
    }
    print(json.dumps(report), flush=True)
    for p in got:
        conn, _ = p.socket.accept()
        conn.sendall(p.name.encode())
        conn.close()
""")


def _child_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LISTEN_")}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


def _listening(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.listen()
    return s


def _ask(path: Path, timeout: float = 30) -> bytes:
    """Connect (retrying while the socket is bound but not yet listening) and read the answer."""
    deadline = time.monotonic() + timeout
    while True:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as c:
            c.settimeout(timeout)
            try:
                c.connect(str(path))
            except (ConnectionRefusedError, FileNotFoundError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
                continue
            return c.recv(100)


def test_listen_fds_takes_real_inherited_sockets(tmp_path):
    paths = [tmp_path / "a.sock", tmp_path / "b.sock"]
    socks = [_listening(p) for p in paths]
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    # The manager's part, in the child before exec: the sockets onto fds 3 and 4, and
    # LISTEN_PID = the pid that exec keeps.
    manager = (f"import fcntl, os; a = fcntl.fcntl({socks[0].fileno()}, fcntl.F_DUPFD, 100);"
               f"b = fcntl.fcntl({socks[1].fileno()}, fcntl.F_DUPFD, 100); os.dup2(a, 3); os.dup2(b, 4);"
               "os.environ.update(LISTEN_PID=str(os.getpid()), LISTEN_FDS='2', LISTEN_FDNAMES='api:spare');"
               f"os.execv({sys.executable!r}, [{sys.executable!r}, {str(script)!r}])")
    child = subprocess.Popen([sys.executable, "-c", manager], env=_child_env(), stdout=subprocess.PIPE,
                             text=True, pass_fds=[s.fileno() for s in socks])
    try:
        report = json.loads(child.stdout.readline())
        assert [f[:4] for f in report["fds"]] == [[3, "api", str(paths[0]), True], [4, "spare", str(paths[1]), True]]
        assert [f[4] for f in report["fds"]] == [False, False]  # close-on-exec: workers don't inherit
        assert report["env"] == {"LISTEN_FDS": None, "LISTEN_PID": None, "LISTEN_FDNAMES": None}
        for s in socks:
            s.close()  # only the child holds them now: an answer proves it served them
        assert _ask(paths[0]) == b"api" and _ask(paths[1]) == b"spare"
        assert child.wait(30) == 0
    finally:
        child.kill()


@pytest.mark.skipif(shutil.which("systemd-socket-activate") is None,
                    reason="systemd-socket-activate not installed (Debian package systemd)")
def test_listen_fds_under_systemd_socket_activate(tmp_path):
    path = tmp_path / "api.sock"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    env = _child_env()
    child = subprocess.Popen(["systemd-socket-activate", "-l", str(path), "--fdname=printerd.socket",
                              "-E", "PYTHONPATH=" + env["PYTHONPATH"], sys.executable, str(script)],
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # It binds and listens, then waits for the first connection before it execs us.
        assert _ask(path) == b"printerd.socket", child.stderr.read() if child.poll() is not None else ""
        report = json.loads(child.stdout.readline())
        assert [f[:4] for f in report["fds"]] == [[3, "printerd.socket", str(path), True]]
        assert report["env"]["LISTEN_FDS"] is None
        assert child.wait(30) == 0
    finally:
        child.kill()


def test_listen_fds_ignores_descriptors_meant_for_another_process():
    env = {"LISTEN_FDS": "1", "LISTEN_PID": str(os.getpid() + 1)}
    assert listen_fds(environ=env) == [] and env == {}
    env = {"LISTEN_FDS": "1"}  # no LISTEN_PID: not for us either (sd_listen_fds)
    assert listen_fds(environ=env, unset_environment=False) == [] and env == {"LISTEN_FDS": "1"}
    assert listen_fds(environ={}) == []
    with pytest.raises(ValueError, match="not integers"):
        listen_fds(environ={"LISTEN_FDS": "two", "LISTEN_PID": str(os.getpid())})


def test_listen_fds_refuses_a_descriptor_that_is_not_open():
    probe = os.open(os.devnull, os.O_RDONLY)  # lowest free descriptor; the next ones are free too
    os.close(probe)
    first_free = probe
    n = first_free - systemd.LISTEN_FDS_START + 1
    if n < 1:
        pytest.skip("descriptor 3 is free in this process: nothing to count past")
    with pytest.raises(ValueError, match=f"descriptor {first_free} is not open"):
        listen_fds(environ={"LISTEN_FDS": str(n), "LISTEN_PID": str(os.getpid())})


def test_activated_unix_socket_picks_the_configured_path(tmp_path):
    a, b = _listening(tmp_path / "a.sock"), _listening(tmp_path / "b.sock")
    udp = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        passed = [systemd.ListenFd(a.fileno(), "x", a), systemd.ListenFd(b.fileno(), "y", b),
                  systemd.ListenFd(udp.fileno(), "z", udp)]
        assert activated_unix_socket(tmp_path / "b.sock", passed=passed) is b
        assert activated_unix_socket(None, passed=passed[:1]) is a
        assert activated_unix_socket(tmp_path / "other.sock", passed=passed[1:]) is b  # the unit decides
        assert activated_unix_socket(tmp_path / "a.sock", passed=passed[2:]) is None
        assert activated_unix_socket(tmp_path / "a.sock", passed=[]) is None
        with pytest.raises(ValueError, match="none is bound to"):
            activated_unix_socket(tmp_path / "other.sock", passed=passed)
    finally:
        for s in (a, b, udp):
            s.close()


# -- SystemdManager (printerd serve's service manager) -----------------------------------------

class _Config:  # the one field of printerd.daemon.config.Config the manager reads
    def __init__(self, socket):
        self.socket = socket


def test_systemd_manager_speaks_for_the_daemon_and_hides_the_variables(path_manager, monkeypatch, tmp_path):
    monkeypatch.setenv("NOTIFY_SOCKET", path_manager.address)
    monkeypatch.setenv("WATCHDOG_USEC", "60000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    sm = systemd.SystemdManager()
    assert not {"NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"} & set(os.environ)  # workers won't inherit
    assert sm.watchdog.interval == 60.0
    assert sm.listen_socket(_Config(tmp_path / "api.sock")) is None  # not socket-activated
    sm.ready(_Config(tmp_path / "api.sock"))
    sm.status("2 jobs queued; sim: processing")
    sm.status("2 jobs queued; sim: processing")  # unchanged: not sent again
    sm.reloading()
    sm.reloaded(False, "printerd.toml: workers: must be a positive integer")
    sm.stopping()
    got = [path_manager.receive()[0] for _ in range(5)]
    assert got[0] == ["READY=1", f"STATUS=serving on {tmp_path / 'api.sock'}"]
    assert got[1] == ["STATUS=2 jobs queued; sim: processing"]
    assert got[2][0] == "RELOADING=1" and got[2][2] == "STATUS=reloading the config"
    usec = int(got[2][1].removeprefix("MONOTONIC_USEC="))
    assert abs(usec / 1e6 - time.clock_gettime(time.CLOCK_MONOTONIC)) < 60
    assert got[3] == ["READY=1", "STATUS=config reload failed, running config kept: "
                                 "printerd.toml: workers: must be a positive integer"]
    assert got[4][0] == "STOPPING=1"
    assert not path_manager.pending()


def test_systemd_manager_pings_from_the_loop_only_while_healthy(path_manager, monkeypatch):
    monkeypatch.setenv("NOTIFY_SOCKET", path_manager.address)
    monkeypatch.setenv("WATCHDOG_USEC", "100000")
    sm = systemd.SystemdManager()
    alive = {"engine": False}
    sm.healthy = lambda: alive["engine"]

    async def main():
        sm.start_watchdog(asyncio.get_running_loop())
        await asyncio.sleep(0.3)  # several periods: nothing may arrive while unhealthy
        assert not path_manager.pending()
        alive["engine"] = True
        lines, _ = await asyncio.to_thread(path_manager.receive)
        sm.stop_watchdog()
        await asyncio.sleep(0)
        return lines

    assert asyncio.run(main()) == ["WATCHDOG=1"]


def test_systemd_manager_without_systemd_does_nothing(tmp_path):
    sm = systemd.SystemdManager()
    assert sm.watchdog is None and not sm.notifier.enabled
    assert sm.listen_socket(_Config(tmp_path / "api.sock")) is None
    sm.ready(_Config(tmp_path / "api.sock"))  # no socket anywhere: must simply not fail
    sm.stopping()
    sm.start_watchdog(None)  # no watchdog asked for: the loop is not even touched
    sm.stop_watchdog()
