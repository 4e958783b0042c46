"""Hypothesis mutates valid IPP requests (lengths, tags, truncation, huge values) and sends them
to a real ``printerd serve``: every connection is answered or closed, the daemon keeps serving
and no accepted job is lost."""

from __future__ import annotations

import socket
import struct

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from printerd.fronts.ipp.encoding import IppError, Tag, decode, encode
from printerd.fronts.ipp.operations import Status
from printerd.testing import QUICK_MAPPING, DaemonProcess, printer_table

from tests.ipp_util import attrs, call, free_port, request, write_jpeg


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ipp-fuzz")
    port = free_port()
    with DaemonProcess(folder, extra=f'max-document-size = "2M"\n[ipp]\nlisten = "127.0.0.1:{port}"\n' + QUICK_MAPPING,
                       printers=printer_table("p", dpi=100), verbose=True) as d:
        d.port = port
        d.uri = f"ipp://127.0.0.1:{port}/ipp/print/p"
        d.photo = write_jpeg(folder / "f.jpg", 8, 8).read_bytes()
        yield d


def _seeds(uri: str, photo: bytes) -> list[bytes]:
    return [
        encode(request(0x000B, uri, operation=[("requested-attributes", Tag.KEYWORD, ["all", "media-col-database"])])),
        encode(request(0x0004, uri, operation=[("document-format", Tag.MIME_TYPE, "image/jpeg")],
                       job=[("media", Tag.KEYWORD, "iso_a4_210x297mm")])),
        encode(request(0x000A, uri, operation=[("which-jobs", Tag.KEYWORD, "all"), ("limit", Tag.INTEGER, 5)])),
        encode(request(0x0009, uri, operation=[("job-id", Tag.INTEGER, 1)])),
        encode(request(0x0002, uri, operation=[("document-format", Tag.MIME_TYPE, "image/jpeg")], data=photo)),
    ]


@st.composite
def mutated(draw, seeds):
    data = bytearray(draw(st.sampled_from(seeds)))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "truncate", "length", "tag", "insert", "huge"]))
        if not data:
            break
        at = draw(st.integers(0, len(data) - 1))
        if kind == "flip":
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "truncate":
            del data[at:]
        elif kind == "length" and at + 2 <= len(data):
            data[at:at + 2] = struct.pack(">H", draw(st.sampled_from([0, 1, 3, 4, 0x7FFF, 0xFFFF])))
        elif kind == "tag":
            data[at] = draw(st.sampled_from([0x00, 0x01, 0x03, 0x05, 0x0F, 0x13, 0x34, 0x37, 0x4A, 0x7F, 0xFF]))
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "huge":  # a long value of a valid attribute appended to the operation group
            data[9:9] = bytes((0x41,)) + struct.pack(">H", 1) + b"x" + struct.pack(">H", 0x7FFF) + b"y" * 0x7FFF
    return bytes(data)


def _exchange(port: int, body: bytes) -> bytes | None:
    """The response body, or None when the daemon closed the connection without one."""
    with socket.create_connection(("127.0.0.1", port), timeout=60) as s:
        s.sendall(f"POST /ipp/print/p HTTP/1.1\r\nHost: x\r\nContent-Type: application/ipp\r\n"
                  f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n".encode() + body)
        raw = b""
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            raw += chunk
    if not raw:
        return None
    head, _, rest = raw.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 "), raw[:200]
    return rest if head.split()[1] == b"200" else None


@pytest.mark.slow
def test_mutated_requests_are_answered_or_closed_and_the_daemon_keeps_serving(daemon):
    before = {j["id"]: j for j in daemon.client().jobs(all=True)}
    accepted: list[int] = []

    @settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(mutated(_seeds(daemon.uri, daemon.photo)))
    def one(body):
        answer = _exchange(daemon.port, body)
        if answer is not None:
            try:
                resp = decode(answer)
            except IppError as exc:  # the daemon must always answer in valid IPP
                raise AssertionError(f"not IPP: {exc}: {answer[:80]!r}") from None
            if resp.code in (Status.OK, Status.OK_IGNORED) and resp.group(Tag.JOB) is not None:
                accepted.extend(attrs(resp).get("job-id", []))

    one()
    # still serving, over IPP and the local API
    assert call(daemon.port, request(0x000B, daemon.uri)).code == Status.OK
    client = daemon.client()
    jobs = {j["id"]: j for j in client.jobs(all=True)}
    assert set(before) <= set(jobs) and set(accepted) <= set(jobs), "a job was lost"
    for job_id in accepted:
        assert jobs[job_id]["state"] not in ("aborted",) or jobs[job_id]["message"], jobs[job_id]


def test_a_request_over_the_size_limit_is_refused_and_closed(daemon):
    from tests.ipp_util import post

    body = encode(request(0x0002, daemon.uri, data=b"\xff\xd8\xff" + b"\0" * (3 << 20)))
    try:
        status, _body, closed = post(daemon.port, body)
    except ConnectionError:  # the daemon closed before the client read its 413: refused too
        status, closed = 413, True
    assert status == 413 and closed
    assert call(daemon.port, request(0x000B, daemon.uri)).code == Status.OK
