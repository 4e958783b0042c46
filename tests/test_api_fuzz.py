"""Hypothesis throws malformed HTTP and JSON at a real daemon's socket; it keeps serving.

Raw bytes go over ``AF_UNIX`` (no HTTP client library in the way). Whatever answer comes
back must be HTTP with a JSON error body (never a traceback, never a 500), and after every
example a well-formed ``GET /v1/status`` on a fresh connection must still be answered. At
the end the daemon is alive and its log holds no traceback (no internal error happened).
"""

from __future__ import annotations

import json
import socket
import string
from urllib.parse import quote

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from printerd.client import ApiError
from printerd.daemon.jobs import TERMINAL_STATES
from printerd.testing import QUICK_MAPPING, DaemonProcess

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    with DaemonProcess(tmp_path_factory.mktemp("fuzz"), extra=QUICK_MAPPING) as d:
        d.client().pause("sim")  # fuzzed submissions stay queued (they are canceled at the end)
        yield d
        for job in d.client().jobs():
            try:
                d.client().cancel(job["id"])
            except ApiError:
                # a fuzzed document may fail its validation between the listing and the cancel
                assert d.client().job(job["id"])["state"] in TERMINAL_STATES
        assert d.alive(), d.log_text()[-3000:]
        assert "Traceback" not in d.log_text(), d.log_text()[-5000:]


def exchange(path, data: bytes, wait: float = 0.5) -> bytes:
    """Send ``data`` on a fresh connection; whatever comes back within ``wait`` s of silence."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(wait)
    out = b""
    try:
        s.connect(str(path))
        try:
            s.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the daemon refused early (and closed): read what it said
        while True:
            try:
                chunk = s.recv(65536)
            except (socket.timeout, ConnectionResetError):
                break
            if not chunk:
                break
            out += chunk
    finally:
        s.close()
    return out


def check_answers(raw: bytes) -> None:
    """Each HTTP response in ``raw``: a status below 500 and, when an error, a JSON error body."""
    while raw:
        head, sep, rest = raw.partition(b"\r\n\r\n")
        assert sep, f"truncated response head: {raw[:300]!r}"
        lines = head.split(b"\r\n")
        proto, status, *_ = lines[0].split(b" ", 2)
        assert proto.startswith(b"HTTP/"), lines[0]  # aiohttp echoes the request's version
        status = int(status)
        assert status < 500, raw[:1000]
        headers = {k.strip().lower(): v.strip() for k, _, v in (line.partition(b":") for line in lines[1:])}
        if headers.get(b"transfer-encoding") == b"chunked":  # an event stream: not followed here
            assert status == 200 and headers.get(b"content-type", b"").startswith(b"application/x-ndjson")
            return
        length = int(headers.get(b"content-length", b"0"))
        body, raw = rest[:length], rest[length:]
        assert headers.get(b"content-type", b"").startswith(b"application/json"), raw[:300]
        if len(body) < length:
            return  # cut short by our read timeout
        value = json.loads(body)
        if status >= 400:
            assert set(value) == {"error"} and isinstance(value["error"]["code"], str), value
            assert "\n" not in value["error"]["message"] and "Traceback" not in value["error"]["message"]


def still_serving(daemon) -> None:
    raw = exchange(daemon.socket, b"GET /v1/status HTTP/1.1\r\nHost: printerd\r\nConnection: close\r\n\r\n", wait=30)
    assert raw.startswith(b"HTTP/1.1 200 "), raw[:300]
    assert json.loads(raw.partition(b"\r\n\r\n")[2])["printers"][0]["name"] == "sim"


# --------------------------------------------------------------------------- strategies
PATHS = ["/v1/status", "/v1/printers", "/v1/printers/sim", "/v1/printers/sim/pause", "/v1/printers/nope/resume",
         "/v1/jobs", "/v1/jobs/1", "/v1/jobs/1/cancel", "/v1/jobs/1/hold", "/v1/jobs/1/release",
         "/v1/jobs/-1", "/v1/jobs/99999999999999999999999", "/v1/jobs/%00", "/v1/events?job=x", "/", "/v2/x",
         "/v1/printers/%2e%2e/etc", "/v1//jobs", "/v1/jobs/1/cancel/extra"]
TOKENS = st.sampled_from([b"GET", b"POST", b"PUT", b"DELETE", b"HEAD", b"OPTIONS", b"PATCH", b"CONNECT",
                          b"G\x00T", b"get", b"POST /", b""])
SEGMENT = st.text(string.printable + "éあ\x00\x7f", max_size=30).map(lambda t: t.encode("utf-8", "surrogatepass"))
QUERY_KEYS = st.sampled_from(["printer", "title", "hold", "all", "user", "origin", "job", "x", "", "hold[]"])
JSONISH = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
                       lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                       max_leaves=12)


@st.composite
def requests(draw) -> bytes:
    method = draw(TOKENS)
    path = draw(st.sampled_from(PATHS).map(str.encode) | SEGMENT.map(lambda s: b"/v1/" + s))
    if draw(st.booleans()):
        query = draw(st.lists(st.tuples(QUERY_KEYS, SEGMENT), max_size=4))
        path += b"?" + b"&".join(k.encode() + b"=" + v for k, v in query)
    version = draw(st.sampled_from([b"HTTP/1.1", b"HTTP/1.0", b"HTTP/2.0", b"HTTP/1.1 extra", b"HTP/1", b""]))
    headers = [b"Host: printerd"] if draw(st.booleans()) else []
    body_kind = draw(st.sampled_from(["none", "json", "bytes", "chunked", "bad-chunked", "lying-length"]))
    body = b""
    if body_kind == "json":
        body = json.dumps(draw(JSONISH)).encode()
        headers += [b"Content-Type: application/json", b"Content-Length: %d" % len(body)]
    elif body_kind == "bytes":
        body = draw(st.binary(max_size=300))
        headers.append(b"Content-Length: %d" % len(body))
    elif body_kind == "chunked":
        parts = draw(st.lists(st.binary(min_size=1, max_size=50), max_size=3))
        body = b"".join(b"%x\r\n%s\r\n" % (len(p), p) for p in parts) + b"0\r\n\r\n"
        headers.append(b"Transfer-Encoding: chunked")
    elif body_kind == "bad-chunked":
        body = draw(st.binary(max_size=60))
        headers.append(b"Transfer-Encoding: chunked")
    elif body_kind == "lying-length":
        body = draw(st.binary(max_size=40))
        headers.append(b"Content-Length: " + draw(st.sampled_from([b"-1", b"abc", b"99999999999999999999",
                                                                   b"1, 2", b"0x10", b""])))
    headers += [draw(st.tuples(SEGMENT, SEGMENT).map(lambda kv: kv[0] + b": " + kv[1]))
                for _ in range(draw(st.integers(0, 2)))]
    headers.append(b"Connection: close")
    return method + b" " + path + b" " + version + b"\r\n" + b"\r\n".join(headers) + b"\r\n\r\n" + body


# --------------------------------------------------------------------------- the tests
@FUZZ
@given(data=st.binary(max_size=600))
def test_raw_bytes_get_a_json_error_or_nothing_and_the_daemon_keeps_serving(daemon, data):
    check_answers(exchange(daemon.socket, data))
    still_serving(daemon)


@FUZZ
@given(data=requests())
def test_malformed_requests_get_json_errors_and_the_daemon_keeps_serving(daemon, data):
    check_answers(exchange(daemon.socket, data))
    still_serving(daemon)


@FUZZ
@given(body=JSONISH, query=st.lists(st.tuples(QUERY_KEYS, SEGMENT), max_size=4),
       path=st.sampled_from(["/v1/jobs", "/v1/jobs/1/cancel", "/v1/printers/sim/resume", "/v1/status"]))
def test_json_bodies_where_none_or_a_document_is_expected(daemon, body, query, path):
    payload = json.dumps(body).encode()
    # A well-formed request line (the values percent-encoded): what is malformed is the body.
    target = path.encode() + (b"?" + b"&".join(quote(k).encode() + b"=" + quote(v).encode() for k, v in query)
                              if query else b"")
    request = (b"POST " + target + b" HTTP/1.1\r\nHost: printerd\r\nContent-Type: application/json\r\n"
               b"Content-Length: %d\r\nConnection: close\r\n\r\n%s" % (len(payload), payload))
    raw = exchange(daemon.socket, request, wait=10)
    assert raw, "no answer to a complete request"
    check_answers(raw)
    status = int(raw.split(b" ", 2)[1])
    if path == "/v1/status":
        assert status == 405
    still_serving(daemon)


def test_a_client_that_vanishes_mid_upload_leaves_no_job(daemon):
    before = {j["id"] for j in daemon.client().jobs(all=True)}
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(daemon.socket))
    s.sendall(b"POST /v1/jobs?title=vanished HTTP/1.1\r\nHost: printerd\r\nContent-Length: 100000\r\n\r\n" + b"x" * 5000)
    s.close()
    still_serving(daemon)
    after = daemon.client().jobs(all=True)
    assert not [j for j in after if j["id"] not in before and j["title"] == "vanished"]
