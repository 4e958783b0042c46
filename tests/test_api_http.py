"""The API's contract (docs/api.md) on a real daemon: status codes, error bodies, limits, events."""

from __future__ import annotations

import http.client
import json
import os
import socket
import threading

import pytest

from printerd.client import ApiError
from printerd.testing import QUICK_MAPPING, DaemonProcess, small_document

LIMIT = 1 << 20


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    with DaemonProcess(tmp_path_factory.mktemp("http"), extra='max-document-size = "1M"\n' + QUICK_MAPPING) as d:
        yield d


def call(daemon, method: str, target: str, body: bytes | None = None, headers: dict | None = None):
    """One raw HTTP exchange: (status, headers, decoded JSON body)."""
    conn = http.client.HTTPConnection("printerd", timeout=60)
    conn.sock = socket.socket(socket.AF_UNIX)
    conn.sock.connect(str(daemon.socket))
    try:
        conn.request(method, target, body=body, headers=headers or {})
        r = conn.getresponse()
        data = r.read()
        assert r.getheader("Content-Type", "").startswith("application/json"), (r.status, data[:200])
        return r.status, r, json.loads(data)
    finally:
        conn.close()


def assert_error(result, status: int, code: str) -> str:
    got, _, body = result
    assert got == status, body
    assert set(body) == {"error"} and body["error"]["code"] == code, body
    message = body["error"]["message"]
    assert message and "\n" not in message and "Traceback" not in message
    return message


def test_unknown_routes_and_methods_are_json_errors(daemon):
    assert "/v1/nope" in assert_error(call(daemon, "GET", "/v1/nope"), 404, "not-found")
    assert_error(call(daemon, "GET", "/"), 404, "not-found")
    status, response, _ = result = call(daemon, "DELETE", "/v1/jobs/1")
    assert_error(result, 405, "method-not-allowed")
    assert "POST" not in response.getheader("Allow") and "GET" in response.getheader("Allow")
    assert_error(call(daemon, "GET", "/v1/jobs/1/cancel"), 405, "method-not-allowed")


def test_bad_parameters_are_400_naming_them(daemon):
    assert "'twelve'" in assert_error(call(daemon, "GET", "/v1/jobs/twelve"), 400, "bad-request")
    assert "'all'" in assert_error(call(daemon, "GET", "/v1/jobs?all=maybe"), 400, "bad-request")
    assert "'hold'" in assert_error(call(daemon, "POST", "/v1/jobs?hold=2", body=b"x"), 400, "bad-request")
    assert_error(call(daemon, "GET", "/v1/events?job=-3"), 400, "bad-request")
    assert "empty" in assert_error(call(daemon, "POST", "/v1/jobs", body=b""), 400, "bad-request")
    assert_error(call(daemon, "POST", "/v1/jobs?title=" + "t" * 2000, body=b"x"), 400, "bad-request")


def test_missing_things_are_404(daemon):
    assert_error(call(daemon, "GET", "/v1/jobs/987654"), 404, "not-found")
    assert_error(call(daemon, "GET", "/v1/jobs/99999999999999999999999"), 404, "not-found")
    assert_error(call(daemon, "GET", "/v1/printers/nope"), 404, "not-found")
    assert_error(call(daemon, "POST", "/v1/jobs?printer=nope", body=small_document()), 404, "not-found")
    with pytest.raises(ApiError) as err:
        list(daemon.client().events(job=987654))
    assert err.value.status == 404


def test_a_document_over_the_limit_is_413_by_length_and_when_streamed(daemon):
    before = len(daemon.client().jobs(all=True))
    assert_error(call(daemon, "POST", "/v1/jobs", body=b"x" * (LIMIT + 1)), 413, "too-large")
    # chunked, so the daemon learns the size only while reading: it stops at the limit
    read_fd, write_fd = os.pipe()

    def feed() -> None:
        with os.fdopen(write_fd, "wb") as w:
            try:
                for _ in range(64):
                    w.write(b"y" * (1 << 16))  # 4 MiB in all
            except BrokenPipeError:
                pass

    feeder = threading.Thread(target=feed)
    feeder.start()
    with os.fdopen(read_fd, "rb") as r, pytest.raises(ApiError) as err:
        daemon.client().submit(r)
    feeder.join()
    assert (err.value.status, err.value.code) == (413, "too-large")
    assert len(daemon.client().jobs(all=True)) == before  # nothing was queued
    # exactly the limit is fine
    job = daemon.client().submit(b"z" * LIMIT, hold=True)
    assert job["size"] == LIMIT
    daemon.client().cancel(job["id"])


def test_submission_is_201_and_text_stays_on_one_line(daemon):
    status, _, job = call(daemon, "POST", "/v1/jobs?hold=1&title=two%0Alines&origin=test", body=small_document())
    assert status == 201
    assert job["title"] == "two\\nlines" and job["origin"] == "test" and job["state"] == "pending-held"
    assert daemon.client().cancel(job["id"])["state"] == "canceled"


def test_a_path_sent_as_the_document_is_only_bytes(daemon, tmp_path):
    # The daemon never opens a path for a client: a path as the body is a (bad) document.
    good = tmp_path / "card.svbrdf"
    good.write_bytes(small_document(3))
    job = daemon.client().submit(str(good).encode())
    final = daemon.client().wait(job["id"])
    assert job["size"] == len(str(good).encode())
    assert final["state"] == "aborted" and "document-format-error" in final["state_reasons"]


def test_conflicts_are_409(daemon):
    c = daemon.client()
    job = c.submit(small_document(), hold=True)
    status, _, again = call(daemon, "POST", f"/v1/jobs/{job['id']}/hold")  # held stays held
    assert status == 200 and again["state"] == "pending-held"
    c.release(job["id"])
    if c.job(job["id"])["state"] == "pending":
        assert_error(call(daemon, "POST", f"/v1/jobs/{job['id']}/release"), 409, "conflict")
    c.cancel(job["id"])
    c.wait(job["id"])
    for action in ("release", "hold", "cancel"):
        assert_error(call(daemon, "POST", f"/v1/jobs/{job['id']}/{action}"), 409, "conflict")


def test_job_events_end_with_the_terminal_state(daemon):
    c = daemon.client()
    job = c.submit(small_document(4))
    events = list(c.events(job=job["id"]))
    assert events and all(e["type"] == "job" and e["job"]["id"] == job["id"] for e in events)
    assert events[-1]["job"]["state"] == "completed"
    assert not [e for e in events[:-1] if e["job"]["state"] in ("completed", "aborted", "canceled")]
    progress = [e["job"]["progress"] for e in events]
    assert progress[-1] == 1.0
    # a finished job: one line, then the end
    again = list(c.events(job=job["id"]))
    assert len(again) == 1 and again[0]["job"]["state"] == "completed"


def test_printer_events_follow_pause_and_resume(daemon):
    c = daemon.client()
    seen: list[dict] = []
    first = threading.Event()

    def follow() -> None:
        for event in c.events(printer="sim"):
            seen.append(event)
            first.set()
            if event["type"] == "printer" and not event["printer"]["paused"] and len(seen) > 2:
                return

    follower = threading.Thread(target=follow, daemon=True)
    follower.start()
    assert first.wait(30)
    c.pause("sim")
    c.resume("sim")
    follower.join(60)
    assert not follower.is_alive()
    printer_states = [e["printer"]["paused"] for e in seen if e["type"] == "printer"]
    assert printer_states[0] is False and True in printer_states and printer_states[-1] is False


def test_the_event_stream_is_ndjson_with_the_current_state_first(daemon):
    conn = http.client.HTTPConnection("printerd", timeout=60)
    conn.sock = socket.socket(socket.AF_UNIX)
    conn.sock.connect(str(daemon.socket))
    try:
        conn.request("GET", "/v1/events?printer=sim")
        r = conn.getresponse()
        assert r.status == 200 and r.getheader("Content-Type").startswith("application/x-ndjson")
        first = json.loads(r.readline())
        assert first["type"] == "printer" and first["printer"]["name"] == "sim"
    finally:
        conn.close()
    assert daemon.client().status()["printers"][0]["name"] == "sim"  # a closed stream harms nothing


def test_open_event_streams_end_when_the_daemon_stops(tmp_path):
    from printerd.client import DaemonUnreachable

    d = DaemonProcess(tmp_path, extra=QUICK_MAPPING).start()
    first, ended = threading.Event(), threading.Event()
    outcome: list[object] = []

    def follow() -> None:
        try:
            for event in d.client().events():
                outcome.append(event)
                first.set()
        except DaemonUnreachable as exc:
            outcome.append(exc)
        ended.set()

    try:
        follower = threading.Thread(target=follow, daemon=True)
        follower.start()
        conn = socket.socket(socket.AF_UNIX)
        conn.connect(str(d.socket))  # and an idle keep-alive connection
        assert first.wait(60)  # the stream has sent its first lines
        assert d.stop(timeout=60) == 0  # SIGTERM: a clean exit, not the SIGKILL fallback
        assert ended.wait(30), "an event stream outlived the daemon"
        assert outcome and outcome[0]["type"] == "printer"
        assert not d.socket.exists()  # the daemon removed its socket
        conn.close()
    finally:
        d.stop()
