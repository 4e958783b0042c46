"""The daemon end to end: ``printerd serve`` in its own process, the simulator in another on a
real pty, jobs through the API (printerd.client), a real SQLite journal and spool.

The simulator is started by the test (its pty path is the printer's device), so that what it
recorded can be compared, bit for bit, with the separations :mod:`printerd.pipeline` makes
for the same document with the same settings.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

import halftone
from gamut.document import save
from gamut.document.examples import card
from printerd import pipeline
from printerd.client import ApiError
from printerd.testing import QUICK_MAPPING, DaemonProcess, printer_table, wait_until
from sim.testing import SimProcess

DPI = 100


@pytest.fixture(scope="module")
def documents(tmp_path_factory):
    folder = tmp_path_factory.mktemp("docs")
    paths = {}
    for ppi in (10.0, 20.0, 24.0):
        paths[ppi] = folder / f"card-{ppi:g}.svbrdf"
        save(card(ppi=ppi), paths[ppi])
    return paths


def expected_separations(path, out, method="clip", clusters=4):
    settings = pipeline.MapSettings(method=method, n_clusters=clusters, seed=0)
    mapped = pipeline.map_document(path, "alps-reference", settings)
    return halftone.read_separations(pipeline.halftone_to_folder(mapped, "alps-reference", out, dpi=DPI))


def assert_same(printed_folder, expected):
    printed = halftone.read_separations(printed_folder)
    assert printed.print_order == expected.print_order and printed.shape == expected.shape
    for ink in expected.print_order:
        np.testing.assert_array_equal(printed.planes[ink], expected.planes[ink], err_msg=ink)


@pytest.mark.slow
def test_card_through_the_api_completes_and_prints_bit_exact(tmp_path, documents):
    record = tmp_path / "printed"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI)) as sim:
        with DaemonProcess(tmp_path / "d", extra='[mapping]\nmethod = "cluster"\nclusters = 4\n',
                           printers=printer_table("p", sim.path, dpi=DPI), verbose=True) as daemon:
            client = daemon.client()
            job = client.submit(documents[10.0].read_bytes(), title="card.svbrdf")
            assert job["state"] in ("pending", "processing") and job["owner_uid"] == os.getuid()
            stages = []
            final = client.wait(job["id"], on_event=lambda e: stages.append(e["job"]["stage"]))
            assert final["state"] == "completed", final
            assert final["state_reasons"] == ["job-completed-successfully"] and final["progress"] == 1.0
            assert {"printing", "done"} <= set(stages)
            assert client.jobs() == [] and [j["id"] for j in client.jobs(all=True)] == [job["id"]]
            printer = client.printer("p")
            assert printer["state"] == "idle" and printer["connected"] and printer["current_job"] is None
    expected = expected_separations(documents[10.0], tmp_path / "expected", method="cluster")
    assert sorted(p.name for p in record.iterdir()) == [f"job-{final['printed_job_id']}"]
    assert_same(record / f"job-{final['printed_job_id']}", expected)


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    """One simulator and one daemon, shared by the tests below (each looks at its own jobs)."""
    folder = tmp_path_factory.mktemp("running")
    record = folder / "printed"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--row-time", "0.001") as sim:
        with DaemonProcess(folder / "d", extra=QUICK_MAPPING, printers=printer_table("p", sim.path, dpi=DPI),
                           verbose=True) as daemon:
            yield daemon.client(), record, folder


def test_a_bad_document_between_two_good_ones_aborts_only_itself(running, documents):
    client, record, folder = running
    before = set(record.iterdir()) if record.exists() else set()
    good1 = client.submit(documents[20.0].read_bytes(), title="one")
    bad = client.submit(b"PK\x03\x04 this is not a document", title="bad.svbrdf")
    good2 = client.submit(documents[24.0].read_bytes(), title="two")
    finals = [client.wait(j["id"]) for j in (good1, bad, good2)]
    assert client.status()["queue_length"] == 0
    assert [f["state"] for f in finals] == ["completed", "aborted", "completed"]
    assert finals[1]["state_reasons"] == ["document-format-error"]
    assert "bad.svbrdf" in finals[1]["message"] and "\n" not in finals[1]["message"]
    new = sorted(p.name for p in set(record.iterdir()) - before)
    assert new == sorted(f"job-{f['printed_job_id']}" for f in (finals[0], finals[2]))
    assert_same(record / f"job-{finals[0]['printed_job_id']}", expected_separations(documents[20.0], folder / "e1"))
    assert_same(record / f"job-{finals[2]['printed_job_id']}", expected_separations(documents[24.0], folder / "e2"))


def test_hold_release_cancel_and_their_conflicts(running, documents):
    client, record, _ = running
    held = client.submit(documents[20.0].read_bytes(), hold=True)
    assert (held["state"], held["state_reasons"]) == ("pending-held", ["job-hold-until-specified"])
    assert held["owner_uid"] == os.getuid() and held["requesting_user"] == held["owner"]
    doomed = client.submit(documents[20.0].read_bytes(), hold=True)
    assert client.cancel(doomed["id"])["state"] == "canceled"
    with pytest.raises(ApiError) as info:
        client.release(doomed["id"])
    assert info.value.status == 409
    assert client.job(held["id"])["state"] == "pending-held"  # a held job stays held
    assert client.release(held["id"])["state"] in ("pending", "processing")
    final = client.wait(held["id"])
    assert final["state"] == "completed"
    for action in (client.cancel, client.hold, client.release):
        with pytest.raises(ApiError) as info:
            action(final["id"])
        assert info.value.status == 409 and info.value.code == "conflict"
    with pytest.raises(ApiError) as info:
        client.job(9999)
    assert info.value.status == 404
    with pytest.raises(ApiError) as info:
        client.submit(documents[20.0].read_bytes(), printer="nope")
    assert info.value.status == 404
    ids = [j["id"] for j in client.jobs(all=True)]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    assert (record / f"job-{final['printed_job_id']}").is_dir()


def test_cancel_while_printing_aborts_on_the_device_and_the_next_job_prints(running, documents):
    client, record, _ = running
    victim = client.submit(documents[24.0].read_bytes())
    after = client.submit(documents[20.0].read_bytes())
    wait_until(lambda: client.job(victim["id"])["stage"] == "printing"
               and client.job(victim["id"])["progress"] > 0.62, every=0.01, message="printing")
    client.cancel(victim["id"])
    final = client.wait(victim["id"])
    assert final["state"] == "canceled" and final["state_reasons"] == ["job-canceled-by-user"]
    assert client.wait(after["id"])["state"] == "completed"
    # the device recorded the aborted sheet as failed, never as a complete print
    assert not (record / f"job-{final['printed_job_id']}").exists()
    assert (record / f"job-{final['printed_job_id']}-failed").is_dir()


def test_pause_keeps_jobs_queued_and_resume_prints_them(running, documents):
    client, _, _ = running
    wait_until(lambda: client.printer("p")["connected"], message="printer connected")
    paused = client.pause("p")
    try:
        assert paused["paused"] and paused["state"] == "stopped" and "paused" in paused["state_reasons"]
        job = client.submit(documents[20.0].read_bytes())
        # it is prepared ahead, but does not print while the printer is paused
        wait_until(lambda: "job-queued-for-marker" in client.job(job["id"])["state_reasons"],
                   message="separations ready")
        assert client.printer("p")["current_job"] is None
        assert client.printer("p")["queued_jobs"] == 1
    finally:
        assert client.resume("p")["paused"] is False
    assert client.wait(job["id"])["state"] == "completed"
