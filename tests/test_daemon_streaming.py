"""The daemon prints a job while its worker halftones it (docs/daemon.md, "Streaming"):
``printerd serve`` and the simulator in their own processes on a real pty, jobs through the
API. Each test acts at a moment it sees on the event stream (the job printing while its
``stage_detail`` still shows the halftoning), never at a time it guesses:

- the print is bit for bit the separations of the ordinary, non-overlapped path;
- a cancel mid-stream aborts the device job and stops the worker; the next job prints;
- ``kill -9`` of the daemon mid-stream: after a restart the job prints once, complete and
  bit for bit the same (the device continues the job it holds);
- SIGTERM mid-stream: the drain finishes the job (its worker completes the halftoning).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import halftone
from gamut.document import save
from gamut.document.examples import card
from printerd import pipeline
from printerd.testing import DaemonProcess, printer_table
from sim.testing import SimProcess

DPI = 300
BAND_ROWS = 4
EXTRA = f'[mapping]\nmethod = "clip"\nclusters = 4\nseed = 0\n[halftone]\nband-rows = {BAND_ROWS}\n'


def daemon_for(root, device):
    """A daemon whose printer ``p`` is the simulator the test runs at ``device``."""
    return DaemonProcess(root, extra=EXTRA, printers=printer_table("p", str(device), dpi=DPI), verbose=True)


@pytest.fixture(scope="module")
def documents(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stream-docs")
    docs = {}
    for ppi in (30.0, 10.0):
        path = folder / f"card-{ppi:g}.svbrdf"
        save(card(ppi=ppi), path)
        mapped = pipeline.map_document(path, "alps-reference",
                                       pipeline.MapSettings(method="clip", n_clusters=4, seed=0))
        out = pipeline.halftone_to_folder(mapped, "alps-reference", folder / f"expected-{ppi:g}", dpi=DPI,
                                          settings=pipeline.HalftoneSettings(band_rows=BAND_ROWS))
        docs[ppi] = (path.read_bytes(), halftone.read_separations(out))
    return docs


def assert_same(printed_folder, expected):
    printed = halftone.read_separations(printed_folder)
    assert printed.print_order == expected.print_order and printed.shape == expected.shape
    for ink in expected.print_order:
        np.testing.assert_array_equal(printed.planes[ink], expected.planes[ink], err_msg=ink)


def streaming(job: dict) -> bool:
    """The job is printing while its worker still halftones it."""
    return job["stage"] == "printing" and "; halftoning band" in (job["stage_detail"] or "")


def follow_until_streaming(client, job_id):
    """Follow the job's events until it streams; that event's job (AssertionError if it ends first)."""
    for event in client.events(job=job_id):
        if event.get("type") != "job":
            continue
        job = event["job"]
        if streaming(job):
            return job
        if job["state"] in ("completed", "aborted", "canceled"):
            raise AssertionError(f"job {job_id} ended {job['state']} without streaming: {job}")
    raise AssertionError("the event stream ended")


@pytest.mark.slow
def test_a_streamed_print_is_bit_identical_to_the_non_overlapped_path(tmp_path, documents):
    doc, expected = documents[30.0]
    record = tmp_path / "printed"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI)) as sim:
        with daemon_for(tmp_path / "d", sim.path) as daemon:
            client = daemon.client()
            job = client.submit(doc)
            seen = follow_until_streaming(client, job["id"])
            # printing while halftoning band k of n, k < n: the halftoning had not ended
            k, n = re.search(r"halftoning band (\d+) of (\d+)", seen["stage_detail"]).groups()
            assert int(k) < int(n), seen["stage_detail"]
            final = client.wait(job["id"])
            assert final["state"] == "completed", final
            assert "halftoning" not in final["stage_detail"]
    assert sorted(p.name for p in record.iterdir()) == [f"job-{final['printed_job_id']}"]
    assert_same(record / f"job-{final['printed_job_id']}", expected)


@pytest.mark.slow
def test_cancel_mid_stream_aborts_on_the_device_stops_the_worker_and_the_next_job_prints(tmp_path, documents):
    (doc, _), (small, small_expected) = documents[30.0], documents[10.0]
    record = tmp_path / "printed"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI)) as sim:
        with daemon_for(tmp_path / "d", sim.path) as daemon:
            client = daemon.client()
            victim = client.submit(doc)
            follow_until_streaming(client, victim["id"])
            client.cancel(victim["id"])
            after = client.submit(small)
            final = client.wait(victim["id"])
            assert final["state"] == "canceled" and final["state_reasons"] == ["job-canceled-by-user"]
            done = client.wait(after["id"])
            assert done["state"] == "completed"
            # the canceled job's worker stopped and its growing folder is gone
            assert not (tmp_path / "d" / "spool" / "separations" / str(victim["id"])).exists()
    assert not (record / f"job-{final['printed_job_id']}").exists()
    assert (record / f"job-{final['printed_job_id']}-failed").is_dir()
    assert_same(record / f"job-{done['printed_job_id']}", small_expected)


@pytest.mark.slow
def test_kill_9_mid_stream_then_restart_prints_the_job_once_bit_identical(tmp_path, documents):
    doc, expected = documents[30.0]
    record, link = tmp_path / "printed", tmp_path / "tty"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link)) as sim:
        daemon = daemon_for(tmp_path / "d", link).start()
        try:
            job = daemon.client().submit(doc)
            seen = follow_until_streaming(daemon.client(), job["id"])
            daemon.kill()
            daemon.start()
            final = daemon.client().wait(job["id"])
        finally:
            daemon.stop()
        assert sim.proc.poll() is None
    assert final["state"] == "completed", final
    # the same device job, continued: the device held it across the daemon's crash
    assert final["printed_job_id"] == seen["printed_job_id"]
    assert sorted(p.name for p in record.iterdir()) == [f"job-{final['printed_job_id']}"]
    assert_same(record / f"job-{final['printed_job_id']}", expected)


@pytest.mark.slow
def test_sigterm_mid_stream_drains_the_streamed_job(tmp_path, documents):
    doc, expected = documents[30.0]
    record, link = tmp_path / "printed", tmp_path / "tty"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link)):
        daemon = daemon_for(tmp_path / "d", link).start()
        job = daemon.client().submit(doc)
        follow_until_streaming(daemon.client(), job["id"])
        assert daemon.stop() == 0
        with daemon.start():
            final = daemon.client().job(job["id"])
    assert final["state"] == "completed", final
    assert_same(record / f"job-{final['printed_job_id']}", expected)
