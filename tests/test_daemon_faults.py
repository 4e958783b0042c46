"""Device conditions through the daemon, from ``python -m sim serve --fault``: the job goes
processing-stopped with the IPP reason, the printer says why, ``resume`` continues, and what
was printed in the end is bit for bit the job's separations."""

from __future__ import annotations

import signal

import numpy as np
import pytest

import halftone
from gamut.document import save
from gamut.document.examples import card
from printerd import pipeline
from printerd.testing import QUICK_MAPPING, DaemonProcess, printer_table, wait_until
from sim.testing import SimProcess

DPI = 100


@pytest.fixture(scope="module")
def doc(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fault-doc")
    path = folder / "card.svbrdf"
    save(card(ppi=20.0), path)
    mapped = pipeline.map_document(path, "alps-reference", pipeline.MapSettings(method="clip", seed=0))
    expected = halftone.read_separations(pipeline.halftone_to_folder(mapped, "alps-reference", folder / "sep", dpi=DPI))
    return path.read_bytes(), expected


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    """One daemon for the module; its printer's device is a stable tty path that each test
    serves with a simulator of its own (the daemon reconnects to each on its own)."""
    folder = tmp_path_factory.mktemp("faults")
    link = folder / "tty"
    printers = printer_table("p", str(link), dpi=DPI, extra="reconnect-timeout = 2")
    # no printer is on the link yet: each test starts its own
    with DaemonProcess(folder / "d", extra=QUICK_MAPPING, printers=printers, verbose=True).start(connected=False) as d:
        yield d.client(), link


def _sim(record, link, *faults):
    args = ["--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link), "-v"]
    for f in faults:
        args += ["--fault", f]
    return SimProcess(*args)


def _stopped_with(client, job_id, reason):
    job = client.job(job_id)
    printer = client.printer("p")
    if job["state"] == "processing-stopped" and reason in job["state_reasons"] and reason in printer["state_reasons"]:
        return job, printer
    return None


def _assert_printed(record, final, expected):
    printed = halftone.read_separations(record / f"job-{final['printed_job_id']}")
    for ink in expected.print_order:
        np.testing.assert_array_equal(printed.planes[ink], expected.planes[ink], err_msg=ink)
    complete = [p.name for p in record.iterdir() if not p.name.endswith("-failed")]
    assert complete == [f"job-{final['printed_job_id']}"]


def test_paper_out_stops_the_job_with_media_empty_and_resume_completes_it(tmp_path, doc, daemon):
    data, expected = doc
    (client, link), record = daemon, tmp_path / "printed"
    with _sim(record, link, "paper-out@pass=1,row=10", "reload=never") as sim:
        job = client.submit(data)
        stopped, printer = wait_until(lambda: _stopped_with(client, job["id"], "media-empty"),
                                      message="processing-stopped, media-empty")
        assert printer["state"] == "stopped" and printer["media"]["ready"] is False
        assert printer["current_job"] == job["id"] and "media-empty" in stopped["message"]
        assert [j["state"] for j in client.jobs()] == ["processing-stopped"]
        sim.signal(signal.SIGUSR1)  # the operator loads paper ...
        wait_until(lambda: "media-empty" not in client.job(job["id"])["state_reasons"], message="paper loaded")
        # ... and the job waits for the operator's word (auto-resume is off)
        assert client.job(job["id"])["state"] == "processing-stopped"
        client.resume("p")
        final = client.wait(job["id"])
    assert final["state"] == "completed", final
    _assert_printed(record, final, expected)


def test_a_jam_stops_the_job_with_media_jam_and_resume_prints_it_again(tmp_path, doc, daemon):
    data, expected = doc
    (client, link), record = daemon, tmp_path / "printed"
    with _sim(record, link, "jam@pass=1,row=10", "reload=0.2"):
        job = client.submit(data)
        _, printer = wait_until(lambda: _stopped_with(client, job["id"], "media-jam"), message="media-jam")
        assert printer["state"] == "stopped"
        client.resume("p")
        final = client.wait(job["id"])
    assert final["state"] == "completed"
    # the jammed sheet is recorded as failed; the job printed once, whole, after the resume
    assert any(p.name.endswith("-failed") for p in record.iterdir())
    _assert_printed(record, final, expected)


def test_ribbon_out_stops_with_marker_supply_empty_until_the_ribbon_is_replaced(tmp_path, doc, daemon):
    data, expected = doc
    (client, link), record = daemon, tmp_path / "printed"
    ink = max(expected.print_order, key=lambda i: int(expected.planes[i].sum()))
    short = int(expected.planes[ink].sum()) // 2
    sim = _sim(record, link, f"ribbon={ink}:{short}").start()
    try:
        job = client.submit(data)
        _, printer = wait_until(lambda: _stopped_with(client, job["id"], "marker-supply-empty"),
                                message="marker-supply-empty")
        assert printer["state"] == "stopped"
        # the operator puts in a new ribbon (a fresh simulator on the same tty) and resumes
        sim.stop()
        sim = _sim(record, link).start()
        client.resume("p")
        final = client.wait(job["id"])
    finally:
        sim.stop()
    assert final["state"] == "completed"
    _assert_printed(record, final, expected)


def test_a_disconnect_mid_job_reconnects_on_its_own(tmp_path, doc, daemon):
    data, expected = doc
    (client, link), record = daemon, tmp_path / "printed"
    with _sim(record, link, "disconnect@pass=1,row=10") as sim:
        final = client.wait(client.submit(data)["id"])
        assert client.printer("p")["connected"]
        log = sim.log()
    assert final["state"] == "completed"
    assert "session 2" in log  # the job went on in a second link session
    _assert_printed(record, final, expected)


def test_the_printer_gone_is_visible_and_it_continues_when_it_is_back(tmp_path, doc, daemon):
    data, expected = doc
    (client, link), record = daemon, tmp_path / "printed"
    args = ("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link), "--row-time", "0.003")
    sim = SimProcess(*args).start()
    try:
        job = client.submit(data)
        wait_until(lambda: client.job(job["id"])["stage"] == "printing", message="printing")
        sim.stop()  # the printer is switched off
        stopped = wait_until(lambda: (lambda j, p: (j, p) if j["state"] == "processing-stopped"
                                      and not p["connected"] else None)(client.job(job["id"]), client.printer("p")),
                             message="stopped, offline")
        assert "printer-stopped" in stopped[0]["state_reasons"] and "offline-report" in stopped[1]["state_reasons"]
        sim = SimProcess(*args).start()  # ... and on again: it forgot the job
        final = client.wait(job["id"])
    finally:
        sim.stop()
    assert final["state"] == "completed"
    _assert_printed(record, final, expected)
