"""Reliable link: delivery exactly once and in order over clean and faulty lines, NAK and
duplicate handling frame by frame, flow control, dead peers, resets and reconnects.

Every wait has a timeout, and every link is closed by the ``links`` fixture, so a failing
test cannot hang the suite.
"""

from __future__ import annotations

import struct
import threading
import time

import pytest

from devices.frame import FLAG_ACK_REQUESTED, Frame, FrameKind, FrameParser, encode_frame
from devices.link import Lane, Link, LinkFailed, LinkState, NotConnected
from devices.messages import Band, Compression, ErrorCode, ProtocolError, StatusEvent, StatusQuery
from devices.transport import FaultyTransport, Transport, loopback_pair

from conftest import LINK_TIMERS as FAST


def connected_pair(links, host_kwargs=None, device_kwargs=None, faults=None):
    a, b = loopback_pair()
    if faults:
        a = FaultyTransport(a, seed=1, **faults)
        b = FaultyTransport(b, seed=2, **faults)
    device = links(b, "device", **(device_kwargs or {})).start()
    host = links(a, "host", **(host_kwargs or {})).start()
    host.connect(timeout=10)
    return host, device


def band(i: int, size: int) -> Band:
    return Band(job_id=1, pass_index=0, first_row=i, row_count=1, compression=Compression.NONE,
                data=bytes([i % 251]) * size)


def stream(host: Link, device: Link, n: int, size: int, timeout: float = 30.0) -> list:
    """Send n bands host -> device while a consumer drains the device's queue."""
    got: list = []
    errors: list = []

    def consume() -> None:
        try:
            for _ in range(n):
                got.append(device.receive(timeout=timeout))
        except Exception as exc:  # reported below
            errors.append(exc)

    consumer = threading.Thread(target=consume)
    consumer.start()
    for i in range(n):
        host.send(band(i, size), timeout=timeout)
    host.flush(timeout=timeout)
    consumer.join(timeout=timeout)
    assert not consumer.is_alive() and not errors, errors
    return got


def assert_exactly_once_in_order(got, n, size):
    assert [m.first_row for m in got] == list(range(n))
    assert all(m.data == bytes([m.first_row % 251]) * size for m in got)


# --- over a clean line ---------------------------------------------------------------------


def test_handshake_exchanges_windows_and_payload_limits(links):
    host, device = connected_pair(links, host_kwargs={"window": 20, "max_payload": 4096},
                                  device_kwargs={"window": 6, "max_payload": 1024})
    assert host.connected and device.connected
    assert (host.peer_window, host.peer_max_payload) == (6, 1024)
    assert (device.peer_window, device.peer_max_payload) == (20, 4096)
    assert device.nonce == host.nonce != 0


def test_in_order_exactly_once_both_directions(links):
    events: list = []
    host, device = connected_pair(links, host_kwargs={"on_message": events.append},
                                  device_kwargs={"window": 8})
    n = 500
    sender = threading.Thread(target=lambda: [device.send(StatusEvent(job_id=i), timeout=10) for i in range(n)])
    sender.start()
    got = stream(host, device, n, 3000)
    sender.join(timeout=10)
    device.flush(timeout=10)
    assert_exactly_once_in_order(got, n, 3000)
    assert [e.job_id for e in events] == list(range(n))
    # A loaded machine may cause a spurious timeout (min_rto is tiny here), never a loss.
    assert host.stats.crc_errors == 0 and device.stats.crc_errors == 0
    assert device.stats.messages_delivered == n
    assert host.stats.rtt_samples > 0 and FAST["min_rto"] <= host.stats.rto <= FAST["max_rto"]


def test_sequence_numbers_wrap_around(links):
    got: list = []
    host, device = connected_pair(links, host_kwargs={"decode": bytes},
                                  device_kwargs={"decode": bytes, "on_message": got.append, "window": 64})
    n = 65536 + 300
    for i in range(n):
        host.send(struct.pack("<I", i), timeout=10)
    host.flush(timeout=30)
    assert len(got) == n
    assert [struct.unpack("<I", g)[0] for g in got[65000:]] == list(range(65000, n))


def test_window_limits_frames_in_flight_and_blocks_send(links):
    host, device = connected_pair(links, host_kwargs={"dead_after": 1.0, "keepalive": 0.1},
                                  device_kwargs={"window": 4})
    # The device application does not read: its queue fills, its credit falls to zero.
    for i in range(4):
        host.send(band(i, 10), timeout=5)
    with pytest.raises(TimeoutError):
        host.send(band(4, 10), timeout=0.3)
    # Zero-window probes keep the link alive past dead_after: wait for the probes (the
    # event) over more than dead_after of the link's clock, not for a fixed sleep.
    stalled_at, probes = time.monotonic(), host.stats.probes_sent
    deadline = stalled_at + 20
    while host.stats.probes_sent < probes + 3 or time.monotonic() - stalled_at <= 1.0:
        assert host.connected, host.failure
        assert time.monotonic() < deadline, "no zero-window probes"
        threading.Event().wait(0.01)
    assert host.connected and host.in_flight <= 4
    got = [device.receive(timeout=5) for _ in range(4)]
    host.send(band(5, 10), timeout=5)  # the withdrawn band 4 was never sent
    assert [m.first_row for m in got] == [0, 1, 2, 3]
    assert device.receive(timeout=5).first_row == 5


def test_send_from_the_polling_thread_never_blocks(links):
    # A device answering from its on_message callback while the host does not read replies.
    def answer(msg):
        device.send(StatusEvent(job_id=msg.first_row))

    host, device = connected_pair(links, host_kwargs={"window": 2}, device_kwargs={"on_message": answer})
    for i in range(20):
        host.send(band(i, 10), timeout=5)
    host.flush(timeout=5)
    assert [host.receive(timeout=5).job_id for _ in range(20)] == list(range(20))


def test_oversized_message_is_refused(links):
    host, _ = connected_pair(links, device_kwargs={"max_payload": 256})
    with pytest.raises(ValueError, match="BAND: payload of 313 bytes exceeds the peer's max_payload 256"):
        host.send(band(0, 300), timeout=5)


def test_malformed_payload_is_acknowledged_and_reported(links):
    errors: list = []
    host, device = connected_pair(links, device_kwargs={"on_error": errors.append, "on_message": lambda m: None})
    host.send(b"\x02\x99", timeout=5)  # STATUS_QUERY with a trailing byte
    host.send(StatusQuery(), timeout=5)
    host.flush(timeout=5)
    assert len(errors) == 1 and errors[0].code is ErrorCode.MALFORMED
    assert device.stats.malformed_messages == 1


def test_malformed_payload_raises_from_receive_in_queue_mode(links):
    host, device = connected_pair(links)
    host.send(b"\x7f", timeout=5)
    host.send(StatusQuery(), timeout=5, lane=Lane.DATA)  # behind it on the same lane
    with pytest.raises(ProtocolError, match="unknown message type 0x7f"):
        device.receive(timeout=5)
    assert isinstance(device.receive(timeout=5), StatusQuery)


# --- over faulty lines ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "faults, n, size",
    [
        ({"bit_error_rate": 1e-4}, 1500, 200),
        # At BER 1e-3 a 1 KiB frame almost never survives: short frames, patient retries.
        ({"bit_error_rate": 1e-3}, 400, 20),
        ({"drop_rate": 1e-3, "duplicate_rate": 1e-3}, 800, 100),
        ({"bit_error_rate": 3e-4, "drop_rate": 3e-4, "duplicate_rate": 3e-4}, 600, 60),
    ],
    ids=["ber1e-4", "ber1e-3", "drop+dup", "all"],
)
def test_exactly_once_in_order_over_faulty_lines(links, faults, n, size):
    patient = {"max_retries": 60, "dead_after": 30.0}
    host, device = connected_pair(links, host_kwargs=patient, device_kwargs={"window": 8, **patient},
                                  faults=faults)
    got = stream(host, device, n, size)
    assert_exactly_once_in_order(got, n, size)
    s, d = host.stats, device.stats
    assert s.retransmissions > 0
    assert d.crc_errors + d.header_errors > 0
    # The device's acknowledgements released each frame once, however often it was sent
    # (the driver measures the line's rate by these counters).
    assert s.frames_acknowledged == s.data_frames_sent == d.messages_delivered == n
    assert s.payload_bytes_acknowledged == d.payload_bytes_delivered == n * len(band(0, size).encode())
    assert FAST["min_rto"] <= s.rto <= FAST["max_rto"]


def test_device_events_survive_a_faulty_line_while_bands_flow(links):
    patient = {"max_retries": 60, "dead_after": 30.0}
    faults = {"bit_error_rate": 3e-4, "drop_rate": 3e-4, "duplicate_rate": 3e-4}
    events: list = []
    host, device = connected_pair(links, host_kwargs={"on_message": events.append, **patient},
                                  device_kwargs={"window": 8, **patient}, faults=faults)
    n_events = 150
    sender = threading.Thread(
        target=lambda: [device.send(StatusEvent(job_id=i), timeout=30) for i in range(n_events)]
    )
    sender.start()
    got = stream(host, device, 300, 60)
    sender.join(timeout=30)
    device.flush(timeout=30)
    assert_exactly_once_in_order(got, 300, 60)
    assert [e.job_id for e in events] == list(range(n_events))
    assert device.stats.retransmissions + host.stats.retransmissions > 0


# --- frame by frame, against a scripted peer ----------------------------------------------


class ScriptedHost:
    """Speaks raw frames to a device Link driven by explicit poll() calls."""

    def __init__(self, device: Link, wire: Transport) -> None:
        self.device = device
        self.wire = wire
        self.parser = FrameParser()
        self.nonce = 0x1234ABCD

    def send(self, frame: Frame) -> list[Frame]:
        self.wire.write(frame.encode())
        return self.step()

    def step(self) -> list[Frame]:
        self.device.poll(timeout=0.05)
        return self.parser.feed(self.wire.read(1 << 16, timeout=0.05))

    def connect(self, nonce: int | None = None) -> list[Frame]:
        payload = struct.pack("<HIHHH", 1, self.nonce if nonce is None else nonce, 16, 4096, 0)
        return self.send(Frame(FrameKind.CONNECT, payload=payload))

    def data(self, seq: int, message=StatusQuery(), ack: int = 0) -> list[Frame]:
        return self.send(Frame(FrameKind.DATA, seq=seq, ack=ack, window=16, payload=message.encode()))


@pytest.fixture
def scripted(links):
    a, b = loopback_pair()
    delivered: list = []
    device = links(b, "device", window=8, on_message=delivered.append)
    return ScriptedHost(device, a), device, delivered


def test_device_answers_connect_and_resets_strangers(scripted):
    host, device, delivered = scripted
    (reply,) = host.data(0)
    assert reply.kind == FrameKind.RESET and not delivered
    (ack,) = host.connect()
    assert ack.kind == FrameKind.CONNECT_ACK
    version, nonce, window, max_payload, _ = struct.unpack("<HIHHH", ack.payload)
    assert (version, nonce, window) == (1, host.nonce, 8)
    assert device.state == LinkState.OPEN and device.peer_window == 16


def test_reset_carries_zero_ack_and_window(scripted):
    # protocol.md 1.2: in CONNECT, CONNECT_ACK and RESET, ACK and WINDOW are 0. Before, a
    # device without a session sent its receive credit (the declared window) in RESET.
    host, device, delivered = scripted
    host.data(0)
    (reply,) = host.data(5, ack=3)
    assert reply.kind == FrameKind.RESET
    assert (reply.seq, reply.ack, reply.window, reply.payload) == (0, 0, 0, b"")


def test_out_of_order_frames_are_nakked_buffered_and_delivered_in_order(scripted):
    host, device, delivered = scripted
    host.connect()
    (nak,) = host.data(1, Band(1, 0, 1, 1, Compression.NONE, b"b"))
    assert (nak.kind, nak.ack) == (FrameKind.NAK, 0)
    assert host.data(2, Band(1, 0, 2, 1, Compression.NONE, b"c")) == []  # one NAK per gap
    assert delivered == []
    (ack,) = host.data(0, Band(1, 0, 0, 1, Compression.NONE, b"a"))
    assert (ack.kind, ack.ack) == (FrameKind.ACK, 3)
    assert [m.first_row for m in delivered] == [0, 1, 2]
    assert device.stats.out_of_order == 2


def test_nak_after_a_second_gap(scripted):
    host, device, delivered = scripted
    host.connect()
    host.data(1)
    host.data(3)
    frames = host.data(0)
    # 0 and 1 delivered; 2 still missing while 3 waits: NAK for 2 at once (it acks 0..1 too).
    assert [(f.kind, f.ack) for f in frames] == [(FrameKind.NAK, 2)]
    assert len(delivered) == 2


def test_duplicates_are_acknowledged_not_delivered_again(scripted):
    host, device, delivered = scripted
    host.connect()
    host.data(0)
    host.data(1)
    (ack,) = host.data(0)
    assert (ack.kind, ack.ack) == (FrameKind.ACK, 2)
    assert len(delivered) == 2 and device.stats.duplicates == 1


def test_frames_beyond_the_window_are_dropped(scripted):
    host, device, delivered = scripted
    host.connect()
    (nak,) = host.data(8)  # window 8: seq 0..7 acceptable
    assert nak.kind == FrameKind.NAK
    host.data(0)
    assert len(delivered) == 1 and device.stats.beyond_window == 1


def test_repeated_connect_keeps_the_session_new_nonce_resets_it(scripted):
    host, device, delivered = scripted
    host.connect()
    host.data(0)
    (again,) = host.connect()  # a retransmitted CONNECT: same nonce
    assert again.kind == FrameKind.CONNECT_ACK
    (ack,) = host.data(1)
    assert ack.ack == 2 and len(delivered) == 2
    host.connect(nonce=77)  # a new session starts at seq 0 again
    (ack,) = host.data(0)
    assert ack.ack == 1 and len(delivered) == 3


def test_ack_requested_is_answered_with_credit(scripted):
    host, device, _ = scripted
    host.connect()
    (ack,) = host.send(Frame(FrameKind.ACK, flags=FLAG_ACK_REQUESTED))
    assert (ack.kind, ack.ack, ack.window) == (FrameKind.ACK, 0, 8)


def test_host_retransmits_on_nak_and_on_timeout(links):
    a, b = loopback_pair()
    host = links(a, "host", initial_rto=0.05, min_rto=0.05, max_rto=0.2, dead_after=3600.0, keepalive=None)
    parser = FrameParser()
    wire_in = []

    def device_read(timeout=60.0):  # returns at the first frames: the timeout only bounds a failure
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            frames = parser.feed(b.read(1 << 16, timeout=0.02) or b"")
            if frames:
                wire_in.extend(frames)
                return frames
            host.poll(timeout=0.01)
        return []

    connecting = threading.Thread(target=lambda: host.connect(timeout=60))
    connecting.start()
    connect = device_read()[0]  # (a loaded machine may let the host resend it: same nonce)
    _, nonce, *_ = struct.unpack("<HIHHH", connect.payload)
    b.write(encode_frame(FrameKind.CONNECT_ACK, payload=struct.pack("<HIHHH", 1, nonce, 8, 4096, 0)))
    connecting.join(timeout=60)
    assert host.connected
    host.send(StatusQuery(), timeout=5)
    host.send(StatusQuery(), timeout=5)
    while len([f for f in wire_in if f.kind == FrameKind.DATA]) < 2 and device_read():
        pass
    assert [f.seq for f in wire_in if f.kind == FrameKind.DATA] == [0, 1]
    b.write(encode_frame(FrameKind.NAK, ack=0, window=8))
    again = device_read()[0]
    assert (again.kind, again.seq) == (FrameKind.DATA, 0)
    start = time.monotonic()
    frames = device_read()
    while len(frames) < 2 and (more := device_read()):
        frames += more
    timed_out = frames[0]
    assert (timed_out.kind, timed_out.seq) == (FrameKind.DATA, 0)
    # Beside the retransmission, a small probe asks the peer to prove it is alive.
    assert any(f.kind == FrameKind.ACK and f.flags & FLAG_ACK_REQUESTED for f in frames[1:])
    assert time.monotonic() - start >= 0.04  # not before the RTO
    assert host.stats.naks_received == 1 and host.stats.timeouts >= 1
    b.write(encode_frame(FrameKind.ACK, ack=2, window=8))
    host.flush(timeout=60)


# --- dead peers, resets, reconnects --------------------------------------------------------


def test_connect_to_nothing_fails_in_bounded_time(links):
    a, b = loopback_pair()
    host = links(a, "host", connect_interval=0.05, connect_attempts=4)
    # Bounded by the link's own rule (4 CONNECTs, then LinkFailed), not by the caller's
    # timeout (that would be TimeoutError); counted on the wire, not timed.
    with pytest.raises(LinkFailed, match="no CONNECT_ACK after 4 CONNECTs"):
        host.connect(timeout=30)
    frames = FrameParser().feed(b.read(1 << 16, timeout=1.0))
    assert [f.kind for f in frames] == [FrameKind.CONNECT] * 4


def test_silent_peer_fails_the_host_in_bounded_time(links):
    host, device = connected_pair(links, host_kwargs={"dead_after": 0.3, "max_retries": 100})
    device.close()  # stops answering, sends nothing
    # LinkFailed, not the flush's TimeoutError: dead_after ended it, not the caller's wait.
    with pytest.raises(LinkFailed, match="peer silent"):
        host.send(StatusQuery(), timeout=30)
        host.flush(timeout=30)
    with pytest.raises(LinkFailed):
        host.send(StatusQuery(), timeout=5)


def test_retries_exhausted_fail_the_host(links):
    host, device = connected_pair(links, host_kwargs={"max_retries": 3, "dead_after": 60})
    device.close()
    with pytest.raises(LinkFailed, match="after 4 transmissions"):
        host.send(StatusQuery(), timeout=5)
        host.flush(timeout=5)


def test_idle_silent_peer_is_detected_by_keepalive(links):
    host, device = connected_pair(links, host_kwargs={"keepalive": 0.05, "dead_after": 0.3})
    device.close()
    # woken by the link's own state change; 30 s only bounds a broken keepalive
    assert host.wait_for(lambda: not host.connected, timeout=30)
    assert host.state == LinkState.FAILED and "peer silent" in str(host.failure)


def test_device_restart_resets_the_host_which_reconnects(links):
    a, b = loopback_pair()
    old_device = links(b, "device").start()
    host = links(a, "host").start()
    host.connect(timeout=5)
    old_device.close()
    connects: list = []
    new_device = links(b, "device", on_connect=lambda: connects.append(1)).start()
    with pytest.raises(LinkFailed, match="peer reset"):
        host.send(StatusQuery(), timeout=5)
        host.flush(timeout=5)
    # A new host link on the same transport opens a fresh session.
    host2 = links(a, "host").start()
    host2.connect(timeout=5)
    host2.send(StatusQuery(), timeout=5)
    assert isinstance(new_device.receive(timeout=5), StatusQuery)
    assert connects == [1]


def test_device_send_without_a_session(links):
    _, b = loopback_pair()
    device = links(b, "device")
    with pytest.raises(NotConnected):
        device.send(StatusEvent(), timeout=5)


def test_wait_for_wakes_on_the_state_change_and_refuses_the_polling_thread(links):
    host, device = connected_pair(links)
    assert not device.wait_for(lambda: not device.connected, timeout=0.05)  # nothing happened
    errors: list = []
    device.on_message = lambda msg: errors.append(_raised(lambda: device.wait_for(lambda: True, 1)))
    host.send(StatusQuery(), timeout=5)
    host.flush(timeout=5)
    assert device.wait_for(lambda: bool(errors), timeout=30)
    assert isinstance(errors[0], RuntimeError) and "polling thread" in str(errors[0])


def _raised(call):
    try:
        call()
    except Exception as exc:  # noqa: BLE001 - returned for the assertion
        return exc
    return None


def test_host_close_tells_the_device(links):
    host, device = connected_pair(links)
    host.close()
    assert device.wait_for(lambda: not device.connected, timeout=30)
    assert device.state == LinkState.UNCONNECTED


def test_bad_parameters():
    a, _ = loopback_pair()
    with pytest.raises(ValueError, match="role"):
        Link(a, role="printer")
    with pytest.raises(ValueError, match="window"):
        Link(a, window=40000)
    with pytest.raises(ValueError, match="rto"):
        Link(a, min_rto=1.0, initial_rto=0.5)


# --- the RTO estimator -----------------------------------------------------------------------


def test_rto_follows_rfc6298_by_hand():
    from devices.rto import RtoEstimator

    est = RtoEstimator(initial_rto=1.0, min_rto=0.01, max_rto=10.0)
    assert est.rto == 1.0
    # First sample 0.1: SRTT 0.1, RTTVAR 0.05, RTO 0.1 + 4 * 0.05 = 0.3.
    assert est.sample(0.1) == pytest.approx(0.3)
    # Second sample 0.3: RTTVAR = 0.75*0.05 + 0.25*|0.1-0.3| = 0.0875; SRTT = 0.875*0.1 + 0.125*0.3 = 0.125.
    assert est.sample(0.3) == pytest.approx(0.125 + 4 * 0.0875)
    assert (est.srtt, est.rttvar) == (pytest.approx(0.125), pytest.approx(0.0875))
    assert est.backoff() == pytest.approx(2 * 0.475)
    assert est.backoff() == pytest.approx(4 * 0.475)
    assert est.reset_backoff() == pytest.approx(0.475)


def test_rto_bounds_and_granularity():
    from devices.rto import RtoEstimator

    est = RtoEstimator(initial_rto=0.5, min_rto=0.02, max_rto=1.0)
    for _ in range(50):
        est.sample(0.0001)
    assert est.rto == 0.02  # clamped to min_rto, not 0.0001 + 4 * ~0
    for _ in range(20):
        est.backoff()
    assert est.rto == 1.0
    est.sample(5.0)
    assert est.rto == 1.0
    with pytest.raises(ValueError, match="negative"):
        est.sample(-1.0)
    with pytest.raises(ValueError, match="rto bounds"):
        RtoEstimator(initial_rto=0.01, min_rto=0.02)


def test_waiting_from_a_callback_is_an_error_not_a_hang(links):
    seen: list = []
    answered = threading.Event()

    def on_message(msg):
        try:
            device.receive(timeout=1)  # nothing queued: only this thread could deliver it
        except RuntimeError as exc:
            seen.append(str(exc))
        answered.set()  # also after a wrong outcome: the assertion below says which

    host, device = connected_pair(links, device_kwargs={"on_message": on_message})
    host.send(StatusQuery(), timeout=5)
    host.flush(timeout=5)
    assert answered.wait(timeout=30)
    assert seen and "polling thread" in seen[0]


def test_messages_sent_on_connect_follow_the_connect_ack(links):
    a, b = loopback_pair()
    device = links(b, "device", on_connect=lambda: device.send(StatusEvent(job_id=99), timeout=5),
                   initial_rto=5.0, max_rto=5.0)
    device.start()
    host = links(a, "host").start()
    host.connect(timeout=60)
    assert host.receive(timeout=60).job_id == 99
    # the first copy arrived: had the host dropped it as DATA before the session, the
    # device would have sent it again (counted, whatever the time it took)
    assert device.stats.retransmissions == 0


# --- property: the receiver delivers each sequence number once, in order -------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 40), max_size=60))
def test_any_arrival_order_delivers_once_in_order(arrivals):
    a, b = loopback_pair()
    delivered: list = []
    device = Link(b, role="device", window=16, on_message=delivered.append, decode=bytes, **FAST)
    parser = FrameParser()
    try:
        a.write(encode_frame(FrameKind.CONNECT, payload=struct.pack("<HIHHH", 1, 5, 16, 4096, 0)))
        # Arbitrary arrivals (reordered, duplicated, some beyond the window), then a clean
        # in-order pass as a retransmitting sender would eventually make.
        n = 41
        for seq in list(arrivals) + list(range(n)):
            a.write(encode_frame(FrameKind.DATA, seq=seq, window=16, payload=bytes([seq])))
        for _ in range(200):
            device.poll(timeout=0.001)
            if len(delivered) >= n:
                break
        for _ in range(3):  # anything left over must not deliver again
            device.poll(timeout=0.001)
        assert delivered == [bytes([i]) for i in range(n)]
        acks = [f.ack for f in parser.feed(a.read(1 << 20, timeout=0.1)) if f.kind in (FrameKind.ACK, FrameKind.NAK)]
        assert acks == sorted(acks) and acks[-1] == n  # cumulative acks never go backwards
    finally:
        device.close()


def test_malformed_connect_is_ignored(scripted):
    host, device, _ = scripted
    assert host.send(Frame(FrameKind.CONNECT, payload=b"\x01\x00")) == []
    bad_window = struct.pack("<HIHHH", 1, 9, 0, 4096, 0)
    assert host.send(Frame(FrameKind.CONNECT, payload=bad_window)) == []
    assert device.state == LinkState.UNCONNECTED and device.stats.malformed_messages == 2


def test_device_whose_host_vanished_drops_the_session(scripted):
    host, device, _ = scripted
    device.max_retries = 2
    host.connect()
    device.send(StatusEvent(job_id=1), timeout=5)  # the scripted host never acknowledges it
    deadline = time.monotonic() + 60  # bounds a failure; the loop ends when the session drops
    while device.connected and time.monotonic() < deadline:
        device.poll(timeout=0.01)
    assert device.state == LinkState.UNCONNECTED
    with pytest.raises(NotConnected):
        device.send(StatusEvent(job_id=2), timeout=5)
    frames = host.data(0)  # (after the device's retransmissions still on the wire)
    assert frames[-1].kind == FrameKind.RESET  # the old session's frames now get RESET
    assert [f.seq for f in frames if f.kind == FrameKind.DATA] == [0, 0, 0]  # sent 1 + 2 retries


def _scripted_device_answer(links, version: int, echo_nonce: bool, attempts: int = 1200):
    """The host connects; the test answers its first CONNECT. ``attempts`` CONNECTs 0.05 s
    apart bound the wait: by default a minute, so that a slow machine's late answer is still
    the one the host judges."""
    a, b = loopback_pair()
    host = links(a, "host", connect_interval=0.05, connect_attempts=attempts)
    parser = FrameParser()
    errors: list = []

    def run_host():
        try:
            host.connect(timeout=120)
        except Exception as exc:
            errors.append(exc)

    t = threading.Thread(target=run_host)
    t.start()
    frames: list[Frame] = []
    deadline = time.monotonic() + 60
    while not frames and time.monotonic() < deadline:
        frames = parser.feed(b.read(1 << 16, timeout=0.05) or b"")
    _, nonce, *_ = struct.unpack("<HIHHH", frames[0].payload)
    reply_nonce = nonce if echo_nonce else nonce ^ 1
    b.write(encode_frame(FrameKind.CONNECT_ACK, payload=struct.pack("<HIHHH", version, reply_nonce, 8, 4096, 0)))
    t.join(timeout=120)
    assert not t.is_alive()
    return host, errors


def test_host_rejects_another_link_version(links):
    # The host speaks versions 1 and 2: a device answering 3 (or 0) speaks none of them.
    for version in (3, 0):
        host, errors = _scripted_device_answer(links, version=version, echo_nonce=True)
        assert len(errors) == 1 and isinstance(errors[0], LinkFailed)
        assert f"device speaks link version {version}, host 1..2" in str(errors[0])


def test_host_ignores_a_connect_ack_for_another_session(links):
    host, errors = _scripted_device_answer(links, version=1, echo_nonce=False, attempts=3)
    assert len(errors) == 1 and "no CONNECT_ACK after 3 CONNECTs" in str(errors[0])


class CorruptLargeWrites(Transport):
    """A line on which every write longer than ``limit`` bytes arrives with a flipped bit."""

    def __init__(self, inner: Transport, limit: int) -> None:
        self.inner, self.limit, self.url = inner, limit, inner.url

    def write(self, data) -> None:
        data = bytearray(data)
        if len(data) > self.limit:
            data[len(data) // 2] ^= 0x10
        self.inner.write(bytes(data))

    def read(self, max_bytes, timeout):
        return self.inner.read(max_bytes, timeout)

    def close(self) -> None:
        self.inner.close()


def test_live_peer_on_a_line_that_eats_big_frames_is_not_called_silent(links):
    a, b = loopback_pair()
    links(b, "device").start()
    # The frame's retries (61 of at most 0.05 s) outlast dead_after many times over: only the
    # peer's answers to the probes keep the host from calling it silent. 2 s, not less: the
    # host and device threads share this process, which a loaded machine may stall a while.
    host = links(CorruptLargeWrites(a, limit=200), "host", max_retries=60, dead_after=2.0, max_rto=0.05).start()
    host.connect(timeout=60)
    host.send(StatusQuery(), timeout=60)
    host.flush(timeout=60)  # small frames pass
    with pytest.raises(LinkFailed, match="unacknowledged after 61 transmissions"):
        host.send(band(0, 1000), timeout=60)
        host.flush(timeout=120)
    assert host.stats.probes_sent >= 1


def test_on_connect_is_called_outside_the_links_lock(links):
    # Like on_message: a callback that waits for another thread which needs the link (to
    # send, or to read its state) must not deadlock on the lock the polling thread holds.
    a, b = loopback_pair()
    outcome = []

    def on_connect():
        def other():
            with device._lock:
                outcome.append("lock taken")
        t = threading.Thread(target=other)
        t.start()
        t.join(5)
        outcome.append("joined" if not t.is_alive() else "blocked")

    device = links(b, "device", on_connect=on_connect).start()
    host = links(a, "host").start()
    host.connect(timeout=10)
    host.send(StatusQuery(), timeout=5)
    assert device.receive(timeout=10) == StatusQuery()
    assert outcome == ["lock taken", "joined"]
