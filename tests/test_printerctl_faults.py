"""Device conditions as the operator sees them through printerctl: paper out and an open
cover mid-job.

The simulator runs in its own process on a pty (the daemon's printer is the tty's stable
link), with ``--fault paper-out@...`` (or ``cover-open@...``) and no automatic reload.
``printerctl jobs --json`` and ``printerctl status`` show ``media-empty`` (``door-open``, and
IPP clients see it in ``printer-state-reasons``); the operator loads paper or closes the
cover (SIGUSR1 to the simulator) and ``printerctl resume`` lets the job complete, printed once.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

from printerd.fronts.ipp.encoding import Tag
from printerd.testing import QUICK_MAPPING, SOURCE_ROOT, DaemonProcess, printer_table, small_document, wait_until
from sim.testing import SimProcess

from tests.ipp_util import attrs, call, free_port, request


def printerctl(socket, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SOURCE_ROOT), PRINTERD_SOCKET=str(socket))
    return subprocess.run([sys.executable, "-m", "printerd.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300)


def until(predicate, what: str):
    """``predicate()`` once it is true (polled every 0.2 s, for up to 300 s)."""
    return wait_until(predicate, timeout=300.0, every=0.2, message=what)


def submit_until_stopped(daemon, document, reason: str) -> tuple[int, dict]:
    """Submit ``document`` with printerctl and wait until the job is stopped for ``reason``.

    The fault run's preamble: ``jobs --json`` shows the job ``processing-stopped`` with
    ``reason`` while printing, and ``status`` shows printer ``sim`` stopped with it on that
    job. Returns the job's id and its ``jobs --json`` entry.
    """
    r = printerctl(daemon.socket, "submit", str(document), "--json")
    assert r.returncode == 0, r.stderr
    job_id = json.loads(r.stdout)["id"]

    def stopped():
        jobs = json.loads(printerctl(daemon.socket, "jobs", "--json").stdout)["jobs"]
        job = next(j for j in jobs if j["id"] == job_id)
        return job if job["state"] == "processing-stopped" and reason in job["state_reasons"] else None

    job = until(stopped, what=f"processing-stopped with {reason} in jobs --json")
    assert job["stage"] == "printing"
    table = printerctl(daemon.socket, "status")
    row = next(line.split() for line in table.stdout.splitlines() if line.startswith("sim "))
    assert row[1] == "stopped" and reason in row[2] and row[3] == str(job_id), table.stdout
    return job_id, job


def test_paper_out_shows_media_empty_in_printerctl_and_resume_completes(tmp_path):
    link, record = tmp_path / "tty", tmp_path / "printed"
    (tmp_path / "card.svbrdf").write_bytes(small_document(5, size=(16, 12)))
    printers = f'[printers.sim]\ndevice = "{link}"\ninkset = "alps-reference"\ndpi = 150\n'
    with SimProcess("--link", link, "--dpi", "150", "150", "--record", record,
                    "--fault", "paper-out@pass=1,row=4", "--fault", "reload=never") as sim, \
            DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printers) as daemon:
        job_id, _ = submit_until_stopped(daemon, tmp_path / "card.svbrdf", "media-empty")
        detail = printerctl(daemon.socket, "status", "sim").stdout
        assert "media:     not ready" in detail and "media-empty" in detail
        jobs_table = printerctl(daemon.socket, "jobs").stdout
        assert "processing-stopped" in jobs_table and "media-empty" in jobs_table

        sim.signal(signal.SIGUSR1)  # the operator loads paper; the job waits for the word
        until(lambda: "media-empty" not in daemon.client().job(job_id)["state_reasons"], what="paper loaded")
        assert daemon.client().job(job_id)["state"] == "processing-stopped"
        r = printerctl(daemon.socket, "resume", "sim")
        assert r.returncode == 0, r.stderr
        final = daemon.client().wait(job_id)
    assert final["state"] == "completed", final
    printed = sorted(p.name for p in record.iterdir() if not p.name.endswith("-failed"))
    assert printed == [f"job-{final['printed_job_id']}"]  # once, whole


def test_an_open_cover_is_door_open_in_printerctl_and_ipp_and_resume_completes(tmp_path):
    link, record = tmp_path / "tty", tmp_path / "printed"
    (tmp_path / "card.svbrdf").write_bytes(small_document(6, size=(16, 12)))
    port = free_port()
    path = "/ipp/print/sim"
    uri = f"ipp://127.0.0.1:{port}{path}"
    with SimProcess("--link", link, "--dpi", "150", "150", "--record", record,
                    "--fault", "cover-open@pass=1,row=4", "--fault", "reload=never") as sim, \
            DaemonProcess(tmp_path / "d", extra=f'[ipp]\nlisten = "127.0.0.1:{port}"\n' + QUICK_MAPPING,
                          printers=printer_table("sim", str(link))) as daemon:
        job_id, job = submit_until_stopped(daemon, tmp_path / "card.svbrdf", "door-open")
        assert "media-empty" not in job["state_reasons"]
        detail = printerctl(daemon.socket, "status", "sim").stdout
        assert "door-open" in detail and "media:     ready" in detail, detail  # the paper is there
        # IPP: the printer is stopped (5) with door-open, the job processing-stopped (6)
        printer = attrs(call(port, request(0x000B, uri, operation=[
            ("requested-attributes", Tag.KEYWORD, ["printer-state", "printer-state-reasons"])]), path), Tag.PRINTER)
        assert printer["printer-state"] == [5] and "door-open" in printer["printer-state-reasons"], printer
        ipp_job = attrs(call(port, request(0x0009, uri, operation=[("job-id", Tag.INTEGER, job_id)]), path))
        assert ipp_job["job-state"] == [6] and "door-open" in ipp_job["job-state-reasons"], ipp_job

        sim.signal(signal.SIGUSR1)  # the operator closes the cover; the job waits for the word
        until(lambda: "door-open" not in daemon.client().printer("sim")["state_reasons"], what="cover closed")
        assert daemon.client().job(job_id)["state"] == "processing-stopped"
        r = printerctl(daemon.socket, "resume", "sim")
        assert r.returncode == 0, r.stderr
        final = daemon.client().wait(job_id)
    assert final["state"] == "completed", final
    # printed once, on the sheet that was in the printer when the cover opened (none failed)
    assert sorted(p.name for p in record.iterdir()) == [f"job-{final['printed_job_id']}"]
