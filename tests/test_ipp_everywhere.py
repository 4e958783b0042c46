"""Debian's own ipptool test files against a real ``printerd serve`` with a simulated printer:
``ipp-everywhere.test`` (which includes ipp-2.0.test and ipp-1.1.test) passes every test it
runs, with the PWG raster samples made by Ghostscript for each advertised resolution and
raster type; and the front refuses malformed requests, other users' jobs and keeps serving."""

from __future__ import annotations

import re
import subprocess

import pytest

from printerd.fronts.ipp.encoding import Tag, decode, encode
from printerd.fronts.ipp.operations import Status
from printerd.testing import QUICK_MAPPING, DaemonProcess, printer_table, wait_until

from tests.ipp_util import HAVE_GS, HAVE_IPPTOOL, attrs, call, free_port, ipptool_folder, post, request, write_jpeg

pytestmark = pytest.mark.skipif(not HAVE_IPPTOOL, reason="ipptool (cups-ipp-utils) is not installed")


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ipp-daemon")
    port = free_port()
    # 50 dpi: the samples (150 and 300 dpi pages) are box-filtered by 3 and 6, which keeps the
    # dozens of full pages the test files print cheap to convert and to map
    with DaemonProcess(folder, extra=f'[ipp]\nlisten = "127.0.0.1:{port}"\n' + QUICK_MAPPING,
                       printers=printer_table("p", dpi=50), verbose=True) as d:
        d.port = port
        d.uri = f"ipp://127.0.0.1:{port}/ipp/print/p"
        yield d


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    if not HAVE_GS:
        pytest.skip("Ghostscript makes the sample documents the test files print")
    return ipptool_folder(tmp_path_factory.mktemp("ipptool"))


def _cancel_active(daemon) -> None:
    """Cancel what the ipptool files queued (dozens of full pages), so that the other tests'
    jobs do not wait behind them."""
    client = daemon.client()
    for job in client.jobs():
        try:
            client.cancel(job["id"])
        except Exception:  # noqa: BLE001 - it finished meanwhile
            pass


def _summary(out: str) -> tuple[int, int, int, int]:
    """(tests, passed, failed, skipped) from ipptool -t's [PASS]/[FAIL]/[SKIP] lines (its
    "Summary:" line is printed only for some files)."""
    marks = re.findall(r"\[(PASS|FAIL|SKIP)\]\s*$", out, flags=re.M)
    passed, failed, skipped = (marks.count(k) for k in ("PASS", "FAIL", "SKIP"))
    assert marks, out[-3000:]
    return len(marks), passed, failed, skipped


@pytest.mark.slow
def test_ipp_everywhere_test_passes_every_test(daemon, folder):
    try:
        run = subprocess.run(["ipptool", "-t", "-f", "color.jpg", daemon.uri, "ipp-everywhere.test"], cwd=folder,
                             capture_output=True, text=True, timeout=900)
    finally:
        _cancel_active(daemon)
    total, passed, failed, skipped = _summary(run.stdout)
    print(f"ipp-everywhere.test: {total} tests, {passed} passed, {failed} failed, {skipped} skipped")
    assert failed == 0 and run.returncode == 0, "\n".join(
        line for line in run.stdout.splitlines() if "FAIL" in line or "EXPECTED" in line or "GOT" in line)
    # the PWG raster print tests ran (not skipped): one per sample, plain, deflate and gzip
    prints = [line for line in run.stdout.splitlines() if line.strip().startswith("Print ") and "dpi" in line]
    assert len([p for p in prints if "[PASS]" in p]) >= 2 * 11 * 3, "\n".join(prints)
    assert passed >= 60


@pytest.mark.slow
def test_ipp_2_0_test_with_a_photo_passes(daemon, folder):
    photo = write_jpeg(folder / "photo.jpg", seed=5)
    try:
        run = subprocess.run(["ipptool", "-t", "-f", str(photo), daemon.uri, "ipp-2.0.test"], cwd=folder,
                             capture_output=True, text=True, timeout=900)
    finally:
        _cancel_active(daemon)
    total, passed, failed, skipped = _summary(run.stdout)
    print(f"ipp-2.0.test -f photo.jpg: {total} tests, {passed} passed, {failed} failed, {skipped} skipped")
    assert failed == 0 and run.returncode == 0, run.stdout[-4000:]
    # the first print job of the file waited for the photo to complete: it did, on the simulator
    jobs = daemon.client().jobs(all=True)
    assert any(j["origin"] == "ipp" and j["state"] == "completed" for j in jobs)


def test_a_print_job_is_the_daemons_own_job_and_completes(daemon, tmp_path):
    photo = write_jpeg(tmp_path / "p.jpg", 24, 16).read_bytes()
    resp = call(daemon.port, request(0x0002, daemon.uri, data=photo, user="bob",
                                     operation=[("document-format", Tag.MIME_TYPE, "image/jpeg"),
                                                ("job-name", Tag.NAME, "tiny photo")],
                                     job=[("printerd-finish", Tag.KEYWORD, "gloss")]))
    assert resp.code == Status.OK
    job_id = attrs(resp)["job-id"][0]
    client = daemon.client()
    job = client.job(job_id)
    assert job["origin"] == "ipp" and job["requesting_user"] == "bob" and job["title"] == "tiny photo"
    final = client.wait(job_id)
    assert final["state"] == "completed", final
    got = attrs(call(daemon.port, request(0x0009, daemon.uri, user="bob",
                                          operation=[("job-id", Tag.INTEGER, job_id)])))
    assert got["job-state"] == [9] and got["job-originating-user-name"] == ["bob"]


def test_another_users_job_operations_are_not_authorized(daemon, tmp_path):
    resp = call(daemon.port, request(0x0005, daemon.uri, user="carol"))  # Create-Job
    job_id = attrs(resp)["job-id"][0]
    assert daemon.client().job(job_id)["state"] == "pending-held"
    for op in (0x0008, 0x0006):  # Cancel-Job, Send-Document
        r = call(daemon.port, request(op, daemon.uri, user="mallory", data=b"x",
                                      operation=[("job-id", Tag.INTEGER, job_id), ("last-document", Tag.BOOLEAN, True)]))
        assert r.code == Status.NOT_AUTHORIZED
    assert daemon.client().job(job_id)["state"] == "pending-held"
    r = call(daemon.port, request(0x0008, daemon.uri, user="carol", operation=[("job-id", Tag.INTEGER, job_id)]))
    assert r.code == Status.OK
    assert daemon.client().job(job_id)["state"] == "canceled"


def test_malformed_ipp_is_bad_request_and_the_connection_closes(daemon):
    good = encode(request(0x000B, daemon.uri))
    status, body, closed = post(daemon.port, good[:20])
    assert status == 200 and closed
    assert decode(body).code == Status.BAD_REQUEST
    status, body, closed = post(daemon.port, good)
    assert status == 200 and decode(body).code == Status.OK


def test_an_unsupported_format_and_bad_image_data_are_refused_clearly(daemon):
    r = call(daemon.port, request(0x0002, daemon.uri, data=b"%PDF-1.4",
                                  operation=[("document-format", Tag.MIME_TYPE, "application/pdf")]))
    assert r.code == Status.DOCUMENT_FORMAT_NOT_SUPPORTED
    r = call(daemon.port, request(0x0002, daemon.uri, data=b"\xff\xd8\xffnot really a jpeg",
                                  operation=[("document-format", Tag.MIME_TYPE, "image/jpeg")]))
    assert r.code == Status.DOCUMENT_FORMAT_ERROR
    message = r.groups[0].get("status-message").value
    assert "jpeg" in message.lower() and "\n" not in message
    wait_until(lambda: daemon.client().status(), message="the daemon answers")


def test_create_job_then_a_gzip_send_document_prints_the_same_job(daemon, tmp_path):
    import gzip

    photo = write_jpeg(tmp_path / "s.jpg", 16, 12, seed=3).read_bytes()
    created = call(daemon.port, request(0x0005, daemon.uri, user="dave",
                                        operation=[("job-name", Tag.NAME, "two steps")]))
    job_id = attrs(created)["job-id"][0]
    assert daemon.client().job(job_id)["state_reasons"] == ["job-incoming"]
    sent = call(daemon.port, request(0x0006, daemon.uri, user="dave", data=gzip.compress(photo),
                                     operation=[("job-id", Tag.INTEGER, job_id), ("last-document", Tag.BOOLEAN, True),
                                                ("document-format", Tag.MIME_TYPE, "image/jpeg"),
                                                ("compression", Tag.KEYWORD, "gzip")]))
    assert sent.code == Status.OK and attrs(sent)["job-id"] == [job_id]
    final = daemon.client().wait(job_id)
    assert final["state"] == "completed" and final["title"] == "two steps", final
    again = call(daemon.port, request(0x0006, daemon.uri, user="dave", data=photo,
                                      operation=[("job-id", Tag.INTEGER, job_id), ("last-document", Tag.BOOLEAN, True)]))
    assert again.code in (Status.NOT_POSSIBLE, Status.MULTIPLE_DOCUMENTS)


def test_only_the_configured_address_is_listened_on(daemon):
    import socket

    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.2", daemon.port), timeout=5).close()
    socket.create_connection(("127.0.0.1", daemon.port), timeout=5).close()


def test_the_printer_icon_and_page_the_attributes_name_are_served(daemon):
    import urllib.request

    import numpy as np
    import OpenImageIO as oiio

    g = call(daemon.port, request(0x000B, daemon.uri, operation=[
        ("requested-attributes", Tag.KEYWORD, ["printer-icons", "printer-more-info"])])).group(Tag.PRINTER)
    icon_uri, page_uri = g.get("printer-icons").value, g.get("printer-more-info").value
    with urllib.request.urlopen(icon_uri.replace("localhost", "127.0.0.1"), timeout=30) as r:
        assert r.headers["Content-Type"] == "image/png"
        png = r.read()
    path = daemon.config.parent / "icon.png"
    path.write_bytes(png)
    pixels = oiio.ImageBuf(str(path)).get_pixels(oiio.UINT8)
    assert pixels.shape == (128, 128, 3) and np.all(pixels == pixels[0, 0])
    with urllib.request.urlopen(page_uri, timeout=30) as r:
        assert b"printerd printer p" in r.read()
