"""``printerd cups install`` / ``uninstall`` and the MIME type, against a real private cupsd.

Each test gets its own cupsd (tests/cupsd.py: its own config, spool and ServerBin in a
temporary folder, on a Unix socket and a loopback port); no printerd daemon is needed here
(tests/test_cups_print.py prints through one).
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

from tests.cupsd import Cupsd, CupsdUnavailable, cupsd_missing_reason, python_for

REPO = Path(__file__).resolve().parent.parent
MIME_TYPE = "application/vnd.printerd.svbrdf+zip"

pytestmark = pytest.mark.skipif(cupsd_missing_reason() is not None, reason=str(cupsd_missing_reason()))


def printerd(cupsd: Cupsd, *args: str, user: str | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    """``python -m printerd ARGS`` against ``cupsd``'s folders, with this worktree's code."""
    e = dict(cupsd.env if env is None else env)
    e["PYTHONPATH"] = str(REPO)
    return subprocess.run([sys.executable, "-m", "printerd", *args], env=e, capture_output=True, text=True,
                          timeout=120, cwd=REPO)


def install_args(cupsd: Cupsd, *extra: str) -> list[str]:
    return ["cups", "install", "--serverbin", str(cupsd.serverbin), "--serverroot", str(cupsd.serverroot),
            "--python", python_for("lp"), "--socket", str(cupsd.root / "no-daemon.sock"), *extra]


@pytest.fixture
def cupsd():
    try:
        with Cupsd() as c:
            yield c
    except CupsdUnavailable as exc:
        pytest.skip(str(exc))


def queues(cupsd: Cupsd) -> dict[str, str]:
    out = cupsd.run("lpstat", "-v", check=False).stdout
    return {line.split()[2].rstrip(":"): line.split()[3] for line in out.splitlines() if line.startswith("device for ")}


def test_install_creates_backend_mime_files_and_an_enabled_accepting_queue(cupsd):
    r = printerd(cupsd, *install_args(cupsd, "--printer", "sim", "--queue", "card"))
    assert r.returncode == 0, r.stderr
    backend = cupsd.serverbin / "backend" / "printerd"
    st = backend.stat()
    # cupsd runs a backend as root only if it is not readable by others (mode 0700/0744...);
    # 0755, owned by root, not writable by others, not setuid: it runs as lp.
    assert stat.S_IMODE(st.st_mode) == 0o755 and st.st_uid == 0
    assert backend.read_bytes().startswith(f"#!{python_for('lp')} -I\n".encode())
    for name in ("printerd.types", "printerd.convs"):
        assert (cupsd.serverroot / name).read_bytes() == (REPO / "printerd" / "cups" / name).read_bytes()
    assert "backend as lp: printerd backend: uid 7" in r.stdout or "backend as lp: printerd backend: uid" in r.stdout
    assert queues(cupsd) == {"card": "printerd:/sim"}
    attrs = cupsd.ipp("/printers/card", "Get-Printer-Attributes",
                      ["printer-state", "printer-is-accepting-jobs", "printer-error-policy",
                       "printer-make-and-model"])
    assert attrs["printer-is-accepting-jobs"] == "true"
    assert attrs["printer-state"] == "idle"  # enabled: a disabled queue is "stopped"
    assert attrs["printer-error-policy"] == "abort-job"
    assert not (cupsd.serverroot / "ppd" / "card.ppd").exists()


def test_install_runs_the_check_as_lp_with_lps_uid(cupsd):
    r = printerd(cupsd, *install_args(cupsd, "--printer", "sim"))
    assert r.returncode == 0, r.stderr
    import pwd

    lp_uid = pwd.getpwnam("lp").pw_uid
    assert f"printerd backend: uid {lp_uid}," in r.stdout
    assert "daemon not reachable" in r.stdout  # the socket given does not exist: said, not fatal


def test_install_is_idempotent_and_repairs_a_disabled_queue(cupsd):
    assert printerd(cupsd, *install_args(cupsd, "--printer", "sim")).returncode == 0
    cupsd.run("cupsdisable", "sim")
    cupsd.run("cupsreject", "sim")
    r = printerd(cupsd, *install_args(cupsd, "--printer", "sim"))
    assert r.returncode == 0, r.stderr
    assert "installed" not in r.stdout  # nothing rewritten: same backend, same MIME files
    assert queues(cupsd) == {"sim": "printerd:/sim"}
    attrs = cupsd.ipp("/printers/sim", "Get-Printer-Attributes", ["printer-state", "printer-is-accepting-jobs"])
    assert attrs == {"printer-state": "idle", "printer-is-accepting-jobs": "true"}


def test_install_rewrites_a_tampered_backend(cupsd):
    assert printerd(cupsd, *install_args(cupsd, "--printer", "sim")).returncode == 0
    backend = cupsd.serverbin / "backend" / "printerd"
    good = backend.read_bytes()
    backend.write_bytes(b"#!/bin/sh\nexit 0\n")
    backend.chmod(0o777)
    r = printerd(cupsd, *install_args(cupsd, "--printer", "sim"))
    assert r.returncode == 0, r.stderr
    assert f"installed the backend {backend}" in r.stdout
    assert backend.read_bytes() == good and stat.S_IMODE(backend.stat().st_mode) == 0o755


def test_operator_timeout_goes_into_the_device_uri(cupsd):
    r = printerd(cupsd, *install_args(cupsd, "--printer", "sim", "--operator-timeout", "90"))
    assert r.returncode == 0, r.stderr
    assert queues(cupsd) == {"sim": "printerd:/sim?operator-timeout=90"}


def test_uninstall_removes_queue_backend_and_mime_files_and_is_idempotent(cupsd):
    for q in ("one", "two"):
        assert printerd(cupsd, *install_args(cupsd, "--printer", "sim", "--queue", q)).returncode == 0
    folders = ["--serverbin", str(cupsd.serverbin), "--serverroot", str(cupsd.serverroot)]
    r = printerd(cupsd, "cups", "uninstall", "--queue", "one", *folders)
    assert r.returncode == 0, r.stderr
    assert queues(cupsd) == {"two": "printerd:/sim"}
    assert (cupsd.serverbin / "backend" / "printerd").exists()  # "two" still uses it
    assert "still used by two" in r.stdout
    r = printerd(cupsd, "cups", "uninstall", *folders)
    assert r.returncode == 0, r.stderr
    assert queues(cupsd) == {}
    assert not (cupsd.serverbin / "backend" / "printerd").exists()
    assert not (cupsd.serverroot / "printerd.types").exists()
    assert not (cupsd.serverroot / "printerd.convs").exists()
    r = printerd(cupsd, "cups", "uninstall", *folders)
    assert r.returncode == 0, r.stderr
    assert "removed" not in r.stdout


def test_uninstall_keeps_other_queues(cupsd):
    probe = cupsd.serverbin / "backend" / "probe"
    probe.write_text("#!/bin/sh\nexit 0\n")
    probe.chmod(0o755)
    cupsd.run("lpadmin", "-p", "other", "-E", "-v", "probe:/x")
    assert printerd(cupsd, *install_args(cupsd, "--printer", "sim")).returncode == 0
    folders = ["--serverbin", str(cupsd.serverbin), "--serverroot", str(cupsd.serverroot)]
    assert printerd(cupsd, "cups", "uninstall", *folders).returncode == 0
    assert queues(cupsd) == {"other": "probe:/x"}


def test_install_when_cupsd_is_not_running_says_so(cupsd):
    env = dict(cupsd.env, CUPS_SERVER=str(cupsd.root / "nothing-here.sock"))
    r = printerd(cupsd, *install_args(cupsd, "--printer", "sim"), env=env)
    assert r.returncode == 1
    assert r.stderr.startswith("printerd cups install: error: cupsd is not running or not reachable at ")
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (cupsd.serverbin / "backend" / "printerd").exists()


def test_install_by_someone_who_may_not_administer_cupsd_says_so():
    # root is not in this cupsd's SystemGroup: lpadmin is refused as it would be for a user.
    try:
        c = Cupsd(system_group="lpadmin").start()
    except CupsdUnavailable as exc:
        pytest.skip(str(exc))
    try:
        r = printerd(c, *install_args(c, "--printer", "sim"))
        assert r.returncode == 1
        assert "you may not administer cupsd (lpadmin: Forbidden)" in r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
        assert queues(c) == {}
    finally:
        c.stop()


def test_install_with_an_interpreter_lp_cannot_run_says_so(cupsd):
    private = Path(tempfile.mkdtemp(prefix="printerd-private-"))  # 0700: lp cannot enter
    try:
        (private / "python3").symlink_to(python_for("lp"))
        args = install_args(cupsd, "--printer", "sim")
        args[args.index("--python") + 1] = str(private / "python3")
        r = printerd(cupsd, *args)
        assert r.returncode == 1
        assert "lp cannot run" in r.stderr and "--python" in r.stderr
        assert queues(cupsd) == {}  # no queue pointing at a backend that cannot run
    finally:
        (private / "python3").unlink()
        private.rmdir()


def test_install_without_a_daemon_and_without_printer_says_what_to_do(cupsd):
    args = [a for a in install_args(cupsd)]
    r = printerd(cupsd, *args)
    assert r.returncode == 1
    assert "cannot ask printerd for its printers" in r.stderr and "pass --printer" in r.stderr


# -- the MIME type --------------------------------------------------------------------------

@pytest.fixture
def documents(tmp_path_factory) -> dict[str, Path]:
    """A real document, the same bytes without the extension, and other zips."""
    folder = Path(tempfile.mkdtemp(prefix="printerd-docs-"))
    folder.chmod(0o755)
    subprocess.run([sys.executable, "-m", "gamut.document.examples", "--ppi", "10", str(folder)], check=True,
                   capture_output=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    card = folder / "card.svbrdf"
    (folder / "card-no-extension").write_bytes(card.read_bytes())
    with zipfile.ZipFile(folder / "manifest-second", "w") as z:  # a zip, manifest not first
        z.writestr("readme.txt", "x")
        z.writestr("manifest.json", "{}")
    (folder / "notes.txt").write_text("plain text\n")
    yield {p.name: p for p in folder.iterdir()}
    for p in folder.iterdir():
        p.unlink()
    folder.rmdir()


def test_cupsd_types_documents_by_extension_and_by_content(cupsd, documents):
    assert printerd(cupsd, *install_args(cupsd, "--printer", "sim")).returncode == 0
    cupsd.restart()  # cupsd reads MIME files when it starts
    # Hold the jobs: typing happens when the job is queued; no daemon is needed for it.
    expected = {"card.svbrdf": MIME_TYPE, "card-no-extension": MIME_TYPE,
                "manifest-second": "application/octet-stream", "notes.txt": "text/plain"}
    for i, name in enumerate(expected, start=1):
        out = cupsd.run("lp", "-d", "sim", "-H", "indefinite", str(documents[name])).stdout
        assert out.startswith(f"request id is sim-{i} ")
    for i, (name, mime) in enumerate(expected.items(), start=1):
        assert cupsd.job_state(i)["document-format-detected"] == mime, name
    # From stdin there is no file name: typed by content alone.
    out = cupsd.run("lp", "-d", "sim", "-H", "indefinite", input=documents["card.svbrdf"].read_bytes()).stdout
    assert out.startswith("request id is sim-5 ")
    assert cupsd.job_state(5)["document-format-detected"] == MIME_TYPE
    # cupsfilter, with the same MIME database, agrees and finds the (empty) filter chain.
    r = cupsd.run("cupsfilter", "-c", str(cupsd.cups_files_conf), "-m", "application/vnd.cups-raw",
                  "--list-filters", str(documents["card-no-extension"]), check=False)
    assert r.returncode == 0, r.stderr
    r = cupsd.run("cupsfilter", "-c", str(cupsd.cups_files_conf), "-m", "application/vnd.cups-raw",
                  "--list-filters", str(documents["manifest-second"]), check=False)
    assert "Unable to determine MIME type" in r.stderr


def test_without_the_mime_files_a_document_is_not_typed(cupsd, documents):
    assert printerd(cupsd, *install_args(cupsd, "--printer", "sim")).returncode == 0
    for name in ("printerd.types", "printerd.convs"):
        (cupsd.serverroot / name).unlink()
    cupsd.restart()
    cupsd.run("lp", "-d", "sim", "-H", "indefinite", str(documents["card-no-extension"]))
    assert cupsd.job_state(1)["document-format-detected"] == "application/octet-stream"


# -- the backend file needs no sources ----------------------------------------------------------

def test_the_backend_runs_as_nobody_without_reading_the_sources(tmp_path):
    """The installed backend carries its modules: it names no source folder and runs as a user
    who cannot read them (a checkout under a 0700 home, as cupsd's lp meets it)."""
    from printerd.cups.install import BACKEND_MODULES, backend_script

    if os.geteuid() != 0:
        pytest.skip("running the backend as another user needs root")
    python = python_for("nobody")
    data = backend_script(python, "/nonexistent/printerd.sock")
    assert data == backend_script(python, "/nonexistent/printerd.sock")  # reinstalling changes nothing
    assert str(REPO).encode() not in data
    folder = Path(tempfile.mkdtemp(prefix="printerd-backend-"))
    try:
        folder.chmod(0o755)
        backend = folder / "printerd"
        backend.write_bytes(data)
        backend.chmod(0o755)
        with zipfile.ZipFile(backend) as archive:
            assert sorted(archive.namelist()) == sorted(["__main__.py", *BACKEND_MODULES])
        r = subprocess.run([str(backend), "--check"], user="nobody", group="nogroup", extra_groups=[],
                           cwd="/", env={"PATH": "/usr/bin:/bin"}, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert "uid 65534" in r.stdout and "/nonexistent/printerd.sock" in r.stdout
    finally:
        for entry in folder.iterdir():
            entry.unlink()
        folder.rmdir()


def test_install_refuses_when_lp_cannot_reach_a_running_daemon(cupsd, tmp_path_factory):
    """A daemon whose socket lp may not open (its group is root's, not lp): install exits 1
    naming the fix, and creates no queue whose jobs would sit held, retrying."""
    from printerd.testing import DaemonProcess

    root = Path(tempfile.mkdtemp(prefix="printerd-noaccess-"))
    root.chmod(0o755)
    try:
        with DaemonProcess(root, extra='socket-mode = "0660"\n', socket_group="") as d:
            args = install_args(cupsd, "--printer", "sim")
            args[args.index("--socket") + 1] = str(d.socket)
            r = printerd(cupsd, *args)
        assert r.returncode == 1, (r.stdout, r.stderr)
        assert "permission denied" in r.stderr and 'socket-group = "lp"' in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert queues(cupsd) == {}
    finally:
        subprocess.run(["rm", "-rf", str(root)])
