"""Crash safety: ``kill -9`` of ``printerd serve`` at 20 seeded random moments over the mapping,
halftoning and printing of a queue of jobs, restarting it each time; and the simulated
printer killed and restarted mid-job. Every accepted job completes exactly once: the
simulator's recordings show each job once, complete, bit for bit what the pipeline makes.

The simulator runs in its own process on a stable ``--link`` path (the printer's device),
so it outlives the daemon; ``--row-time`` keeps each print long enough to be interrupted.
"""

from __future__ import annotations

import random
import time
from collections import Counter

import numpy as np
import pytest

import halftone
from gamut.document import save
from gamut.document.examples import card
from printerd import pipeline
from printerd.testing import QUICK_MAPPING, DaemonProcess, printer_table, wait_until
from sim.testing import SimProcess

DPI = 150
PPIS = (20.0, 22.0, 24.0, 26.0, 28.0)
KILLS = 20
TERMINAL = ("completed", "aborted", "canceled")


@pytest.fixture(scope="module")
def queue_documents(tmp_path_factory):
    """Documents of different sizes (so each job's separations differ) and their expected prints."""
    folder = tmp_path_factory.mktemp("crash-docs")
    docs = []
    for ppi in PPIS:
        path = folder / f"card-{ppi:g}.svbrdf"
        save(card(ppi=ppi), path)
        mapped = pipeline.map_document(path, "alps-reference", pipeline.MapSettings(method="clip", seed=0))
        sep = pipeline.halftone_to_folder(mapped, "alps-reference", folder / f"expected-{ppi:g}", dpi=DPI)
        docs.append((path.read_bytes(), halftone.read_separations(sep)))
    return docs


def _check_printed_once(record, finals, expected):
    complete = sorted(p.name for p in record.iterdir() if not p.name.endswith("-failed"))
    printed_ids = [f["printed_job_id"] for f in finals]
    assert len(set(printed_ids)) == len(finals)
    assert complete == sorted(f"job-{i}" for i in printed_ids), "a job printed twice or not at all"
    for final, exp in zip(finals, expected):
        got = halftone.read_separations(record / f"job-{final['printed_job_id']}")
        assert got.shape == exp.shape and got.print_order == exp.print_order
        for ink in exp.print_order:
            np.testing.assert_array_equal(got.planes[ink], exp.planes[ink], err_msg=f"job {final['id']} {ink}")


def _stage_snapshot(client):
    try:
        return [(j["stage"], j["progress"]) for j in client.jobs() if j["state"] not in TERMINAL]
    except Exception:
        return []


@pytest.mark.slow
def test_kill_9_at_20_seeded_moments_every_job_completes_exactly_once(tmp_path, queue_documents):
    rng = random.Random(19)
    record = tmp_path / "printed"
    link = tmp_path / "printer-tty"
    targets = [rng.choice(("mapping", "halftoning", "printing")) for _ in range(KILLS)]
    hits: Counter[str] = Counter()
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link),
                    "--row-time", "0.0005") as sim:
        daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING + '[halftone]\nband-rows = 8\n',
                               printers=printer_table("p", str(link), dpi=DPI), verbose=True).start()
        try:
            client = daemon.client()
            accepted = [client.submit(doc, title=f"job {k}")["id"] for k, (doc, _) in enumerate(queue_documents)]
            for target in targets:
                # A random moment within the target stage when the queue still has one,
                # else a random moment of whatever runs.
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline:
                    stages = _stage_snapshot(client)
                    if not stages or any(s == target for s, _ in stages):
                        break
                    time.sleep(0.02)
                time.sleep(rng.uniform(0.0, 0.3))
                stages = _stage_snapshot(client)
                hits.update({s for s, _ in stages})
                daemon.kill()
                daemon.start(connected=False)  # the printer reconnects while the jobs are prepared
                client = daemon.client()
            finals = [client.wait(i) for i in accepted]
        finally:
            daemon.stop()
        assert sim.proc.poll() is None  # the printer outlived every crash
    assert [f["state"] for f in finals] == ["completed"] * len(accepted), (finals, daemon.log_text()[-3000:])
    assert [f["id"] for f in finals] == accepted
    # the kills landed in every stage of the pipeline
    assert hits["printing"] > 0 and hits["mapping"] + hits["validating"] > 0 and hits["halftoning"] + hits["mapping"] > 0, hits
    _check_printed_once(record, finals, [e for _, e in queue_documents])
    print(f"kills by stage: {dict(hits)}")


@pytest.mark.slow
def test_the_printer_restarting_mid_job_prints_every_job_once(tmp_path, queue_documents):
    rng = random.Random(7)
    record = tmp_path / "printed"
    link = tmp_path / "printer-tty"
    args = ("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link), "--row-time", "0.0005")
    sim = SimProcess(*args).start()
    daemon = None
    try:
        with DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printer_table("p", str(link), dpi=DPI),
                           verbose=True) as daemon:
            client = daemon.client()
            docs = queue_documents[:3]
            accepted = [client.submit(doc)["id"] for doc, _ in docs]
            for _ in range(3):
                wait_until(lambda: any(j["stage"] == "printing" and 0.62 < j["progress"] < 0.95
                                       for j in client.jobs()), timeout=60, every=0.01, message="a job printing")
                time.sleep(rng.uniform(0.0, 0.2))
                sim.power_cut()  # the printer forgets its jobs
                sim.stop()
                sim = SimProcess(*args).start()
            finals = [client.wait(i) for i in accepted]
    finally:
        sim.stop()
    assert [f["state"] for f in finals] == ["completed"] * 3, (
        [(f["state"], f["message"]) for f in finals], daemon.log_text()[-3000:])
    _check_printed_once(record, finals, [e for _, e in docs])


@pytest.mark.slow
def test_a_device_job_the_daemon_gave_up_is_dropped_as_its_own_not_another_hosts(tmp_path, queue_documents):
    """The daemon dies while printing; its journal then has the job ended (as after the daemon
    gave it up). At the next start the device is busy with that job: the daemon aborts it,
    and the log says it was this daemon's job, not another host's."""
    import sqlite3

    record = tmp_path / "printed"
    link = tmp_path / "printer-tty"
    (first, _), (second, expected) = queue_documents[:2]
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link),
                    "--row-time", "0.002"):
        daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printer_table("p", str(link), dpi=DPI),
                               verbose=True).start()
        try:
            client = daemon.client()
            job = client.submit(first)["id"]
            printing = wait_until(lambda: (lambda j: j if j["stage"] == "printing" and j["printed_job_id"] else None)(
                client.job(job)), timeout=300, every=0.01, message="the job printing")
            daemon.kill()  # the device keeps the job
            with sqlite3.connect(daemon.spool / "journal.sqlite") as db:
                db.execute("UPDATE jobs SET state = 'aborted', state_reasons = '[\"aborted-by-system\"]' WHERE id = ?",
                           (job,))
            daemon.start()
            client = daemon.client()
            final = client.wait(client.submit(second)["id"])
        finally:
            daemon.stop()
    assert final["state"] == "completed", (final, daemon.log_text()[-3000:])
    log = daemon.log_text()
    device_id = printing["printed_job_id"]
    assert f"aborting device job {device_id} of job {job} (aborted), which this daemon abandoned" in log, log[-3000:]
    assert "another host" not in log
    _check_printed_once(record, [final], [expected])
