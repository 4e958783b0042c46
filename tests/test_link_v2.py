"""Link version 2 (docs/protocol.md 2.1-2.4, 2.8): version negotiation with a version 1 peer,
SACK bitmaps frame by frame, selective repeat of exactly the lost frames without a timeout,
duplicate acknowledgements from a version 1 peer, the control lane overtaking a full data
window, and delivery exactly once and in order on each lane over a line that flips bits,
drops, duplicates and reorders.

Every wait has a timeout and every link is closed by the ``links`` fixture.
"""

from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest

from devices.frame import FLAG_ACK_REQUESTED, FLAG_CONTROL, Frame, FrameKind, FrameParser, encode_frame
from devices.link import LINK_VERSION, Lane, Link, LinkState, sack_bitmap
from devices.messages import Abort, Band, Compression, ErrorCode, Resume, StatusEvent, StatusQuery
from devices.transport import FaultyTransport, Transport, loopback_pair

CONNECT = struct.Struct("<HIHHH")


def band(i: int, size: int = 20) -> Band:
    return Band(job_id=1, pass_index=0, first_row=i, row_count=1, compression=Compression.NONE,
                data=bytes([i % 251]) * size)


# --- version negotiation -------------------------------------------------------------------


def test_a_version_2_host_and_a_version_1_device_agree_on_version_1(links):
    a, b = loopback_pair()
    device = links(b, "device", version=1, on_message=lambda m: None).start()
    host = links(a, "host").start()
    host.connect(timeout=10)
    assert host.version == LINK_VERSION == 2
    assert host.peer_version == device.peer_version == 1
    assert not host.control_lane and not device.control_lane
    host.send(Abort(7, ErrorCode.ABORTED), timeout=5)  # a control type: the data lane in v1
    host.send(band(0), timeout=5)
    host.flush(timeout=5)
    assert host.stats.control_frames_sent == 0 and device.stats.messages_delivered == 2


def test_both_version_2_open_a_control_lane(links):
    a, b = loopback_pair()
    device = links(b, "device", control_window=3, on_message=lambda m: None).start()
    host = links(a, "host", control_window=5).start()
    host.connect(timeout=10)
    assert host.peer_version == device.peer_version == 2
    assert host.control_lane and device.control_lane
    assert (host._control.peer_window, device._control.peer_window) == (3, 5)


def test_a_device_without_control_window_declines_the_lane(links):
    a, b = loopback_pair()
    links(b, "device", control_window=0, on_message=lambda m: None).start()
    host = links(a, "host").start()
    host.connect(timeout=10)
    assert host.peer_version == 2 and not host.control_lane
    host.send(Resume(3), timeout=5)
    host.flush(timeout=5)
    assert host.stats.control_frames_sent == 0


class Scripted:
    """Raw frames to and from a device Link driven by explicit poll() calls."""

    def __init__(self, device: Link, wire: Transport) -> None:
        self.device, self.wire, self.parser = device, wire, FrameParser()

    def send(self, frame: Frame) -> list[Frame]:
        self.wire.write(frame.encode())
        self.device.poll(timeout=0.05)
        return self.parser.feed(self.wire.read(1 << 16, timeout=0.05))

    def connect(self, version: int, control_window: int = 4) -> Frame:
        (ack,) = self.send(Frame(FrameKind.CONNECT, payload=CONNECT.pack(version, 99, 16, 4096, control_window)))
        return ack

    def data(self, seq: int, flags: int = 0) -> list[Frame]:
        return self.send(Frame(FrameKind.DATA, seq=seq, window=16, payload=StatusQuery().encode(), flags=flags))


@pytest.fixture
def scripted(links):
    a, b = loopback_pair()
    delivered: list = []
    device = links(b, "device", window=8, control_window=2, on_message=delivered.append)
    return Scripted(device, a), device, delivered


def test_device_answers_the_lower_version(scripted):
    host, device, _ = scripted
    version, nonce, window, _, control = CONNECT.unpack(host.connect(version=7).payload)
    assert (version, nonce, window, control) == (2, 99, 8, 2)   # a later host: version 2
    host2 = host.connect(version=1, control_window=0)  # same nonce: a retransmitted CONNECT
    assert host2.kind == FrameKind.CONNECT_ACK


def test_version_1_device_answers_1_and_ignores_the_control_window(links):
    a, b = loopback_pair()
    device = links(b, "device", version=1, window=8)
    host = Scripted(device, a)
    version, _, _, _, control = CONNECT.unpack(host.connect(version=2, control_window=4).payload)
    assert (version, control) == (1, 0)
    assert device.peer_version == 1 and not device.control_lane


def test_version_1_device_treats_the_control_flag_as_a_header_error(links):
    a, b = loopback_pair()
    device = links(b, "device", version=1, window=8, on_message=lambda m: None)
    host = Scripted(device, a)
    host.connect(version=2)
    assert host.data(0, flags=FLAG_CONTROL) == []
    assert device.stats.header_errors == 1 and device.stats.messages_delivered == 0


def test_version_0_connect_is_ignored(scripted):
    host, device, _ = scripted
    assert host.send(Frame(FrameKind.CONNECT, payload=CONNECT.pack(0, 99, 16, 4096, 0))) == []
    assert device.state == LinkState.UNCONNECTED


# --- SACK, frame by frame ------------------------------------------------------------------


def test_sack_bitmap_layout():
    assert sack_bitmap(5, []) == b""
    assert sack_bitmap(5, [6, 7, 9]) == bytes([0b00001011])
    assert sack_bitmap(65535, [0, 10]) == bytes([0b00000001, 0b00000100])  # wraps: 0 is bit 0
    assert sack_bitmap(0, [300]) == b""   # bit 299, beyond 32 bytes of bitmap: left out
    assert sack_bitmap(0, [300], limit=64) == bytes(37) + bytes([1 << 3])


def test_every_arrival_after_a_gap_is_reported_with_the_sack_bitmap(scripted):
    host, device, delivered = scripted
    host.connect(version=2)
    (nak,) = host.data(1)
    assert (nak.kind, nak.ack, nak.payload) == (FrameKind.NAK, 0, bytes([0b1]))
    (nak,) = host.data(3)  # version 1 sends one NAK per gap; version 2 reports each arrival
    assert (nak.kind, nak.ack, nak.payload, nak.window) == (FrameKind.NAK, 0, bytes([0b101]), 6)
    (nak,) = host.data(0)  # 0 and 1 delivered; 2 still missing, 3 held
    assert (nak.kind, nak.ack, nak.payload) == (FrameKind.NAK, 2, bytes([0b1]))
    (ack,) = host.data(2)
    assert (ack.kind, ack.ack, ack.payload) == (FrameKind.ACK, 4, b"")
    assert len(delivered) == 4


def test_control_lane_frames_have_their_own_sequence_space(scripted):
    host, device, delivered = scripted
    host.connect(version=2)
    (ack,) = host.data(0, flags=FLAG_CONTROL)
    assert (ack.kind, ack.flags, ack.ack, ack.window) == (FrameKind.ACK, FLAG_CONTROL, 1, 2)
    (ack,) = host.data(0)  # data lane seq 0 is not a duplicate of control seq 0
    assert (ack.kind, ack.flags, ack.ack) == (FrameKind.ACK, 0, 1)
    assert len(delivered) == 2


# --- the sender: selective repeat, duplicate acks, timeouts ---------------------------------


#: Timers that never fire within a test: where a test asserts that a loss was repaired
#: without a timeout, the retransmission timer and the dead-peer limit must not be what a
#: slow, loaded machine can reach between two of the test's steps.
NEVER = dict(initial_rto=3600.0, min_rto=3600.0, max_rto=3600.0, dead_after=3600.0, keepalive=None)


class ScriptedDevice:
    """Reads the host's frames raw and answers with frames written by the test.

    The host link has no thread: it polls only inside :meth:`read`, so between two reads its
    timers do not run, and every frame it wrote is on the wire when a read returns.
    """

    def __init__(self, host: Link, wire: Transport, version: int) -> None:
        self.host, self.wire, self.parser = host, wire, FrameParser()
        self.frames: list[Frame] = []
        connecting = threading.Thread(target=lambda: host.connect(timeout=60))
        connecting.start()
        connect = self.read(1)[0]  # (a loaded machine may let the host resend it: same nonce)
        _, nonce, *_ = CONNECT.unpack(connect.payload)
        wire.write(encode_frame(FrameKind.CONNECT_ACK, payload=CONNECT.pack(version, nonce, 32, 4096, 4 if version > 1 else 0)))
        connecting.join(timeout=60)
        assert host.connected and host.peer_version == version

    def read(self, count: int, timeout: float = 60.0) -> list[Frame]:
        """Frames the host sends, polling it, until ``count`` came or ``timeout`` passed.

        The timeout bounds a failing test, it is not a measure: a read that expects frames
        returns as soon as they are there. A short one asserts that nothing comes.
        """
        got: list[Frame] = []
        deadline = time.monotonic() + timeout
        while len(got) < count and time.monotonic() < deadline:
            got += self.parser.feed(self.wire.read(1 << 16, timeout=0.01) or b"")
            self.host.poll(timeout=0.005)
        got += self.parser.feed(self.wire.read(1 << 16, timeout=0.001) or b"")  # what that last poll wrote
        self.frames += got
        return got

    def answer(self, kind: FrameKind, ack: int, payload: bytes = b"") -> None:
        self.wire.write(encode_frame(kind, ack=ack, window=32, payload=payload))


def _data(frames: list[Frame]) -> list[int]:
    return [f.seq for f in frames if f.kind == FrameKind.DATA]


def test_sack_repeats_exactly_the_lost_frames_without_waiting_for_a_timeout(links):
    a, b = loopback_pair()
    host = links(a, "host", **NEVER)
    dev = ScriptedDevice(host, b, version=2)
    for i in range(8):
        host.send(band(i), timeout=5)
    assert _data(dev.read(8)) == list(range(8))
    # 0, 2 and 5 lost; the device holds 1, 3, 4, 6, 7 (bits 0, 2, 3, 5, 6 beyond ACK 0).
    dev.answer(FrameKind.NAK, 0, bytes([0b01101101]))
    repeats = dev.read(3)
    assert sorted(_data(repeats)) == [0, 2, 5]
    assert host.stats.fast_retransmissions == 3 and host.stats.timeouts == 0
    # The same report again (a duplicate) repeats nothing: those copies are newer than
    # any frame known delivered.
    dev.answer(FrameKind.NAK, 0, bytes([0b01101101]))
    assert dev.read(1, timeout=0.2) == [] and host.stats.dup_acks == 1
    dev.answer(FrameKind.ACK, 8)
    host.flush(timeout=60)
    assert host.in_flight == 0


def test_a_lost_repeat_is_repeated_again_once_a_later_frame_arrives(links):
    a, b = loopback_pair()
    host = links(a, "host", **NEVER)
    dev = ScriptedDevice(host, b, version=2)
    for i in range(3):
        host.send(band(i), timeout=5)
    dev.read(3)
    dev.answer(FrameKind.NAK, 0, bytes([0b11]))        # 0 lost
    assert _data(dev.read(1)) == [0]
    host.send(band(3), timeout=5)                      # sent after the repeat of 0
    assert _data(dev.read(1)) == [3]
    dev.answer(FrameKind.NAK, 0, bytes([0b111]))       # 3 arrived, the repeat of 0 did not
    assert _data(dev.read(1)) == [0]
    assert host.stats.timeouts == 0


def test_three_duplicate_acks_from_a_version_1_peer_repeat_the_oldest(links):
    a, b = loopback_pair()
    host = links(a, "host", **NEVER)
    dev = ScriptedDevice(host, b, version=1)
    for i in range(4):
        host.send(band(i), timeout=5)
    dev.read(4)
    dev.answer(FrameKind.ACK, 1)         # 0 delivered
    dev.answer(FrameKind.ACK, 1)
    dev.answer(FrameKind.ACK, 1)
    assert dev.read(1, timeout=0.2) == []   # two duplicates: not yet
    dev.answer(FrameKind.ACK, 1)            # the third
    (again,) = dev.read(1)
    assert (again.kind, again.seq) == (FrameKind.DATA, 1)
    assert host.stats.dup_acks == 3 and host.stats.fast_retransmissions == 1 and host.stats.timeouts == 0
    assert all(f.payload == b"" for f in dev.frames if f.kind == FrameKind.ACK)  # no SACK to a v1 peer


def test_a_timeout_repeats_one_frame_and_keeps_the_window(links):
    a, b = loopback_pair()
    host = links(a, "host", initial_rto=0.05, min_rto=0.05, max_rto=0.2, keepalive=None, dead_after=3600.0)
    dev = ScriptedDevice(host, b, version=2)
    for i in range(4):
        host.send(band(i), timeout=5)
    assert _data(dev.read(4))[:4] == [0, 1, 2, 3]
    dev.read(2)   # nothing acknowledged: the RTO fires (on a slow machine it may fire again)
    repeats = _data(dev.frames)[4:]
    # every timeout repeats the oldest frame alone, never the window; the host polls only
    # in dev.read, so every repeat it counted is among the frames read
    assert repeats and set(repeats) == {0} and host.stats.timeouts == len(repeats)
    assert any(f.flags & FLAG_ACK_REQUESTED for f in dev.frames)   # the probe beside it
    dev.answer(FrameKind.ACK, 1, bytes([0b111]))                # the probe's answer: 1..3 held
    for i in range(4, 4 + 28):   # the window is still 32 frames: 28 new ones go at once
        host.send(band(i), timeout=60)
    assert _data(dev.read(28))[:28] == list(range(4, 32))


# --- the control lane end to end -----------------------------------------------------------


def test_control_messages_overtake_a_full_data_window(links):
    a, b = loopback_pair()
    device = links(b, "device", window=4).start()
    host = links(a, "host").start()
    host.connect(timeout=10)
    for i in range(4):                       # the device does not take bands: window full
        host.send(band(i), timeout=5)
    with pytest.raises(TimeoutError):
        host.send(band(4), timeout=0.2)
    host.send(Abort(1, ErrorCode.ABORTED), timeout=1)  # on the control lane
    lane, message = device.receive_from(timeout=2, lanes=(Lane.CONTROL,))
    assert lane == Lane.CONTROL and message == Abort(1, ErrorCode.ABORTED)
    device.send(StatusEvent(job_id=1), timeout=1, lane=Lane.CONTROL)   # the reply, same lane
    got = [device.receive_from(timeout=2)[1].first_row for _ in range(4)]
    assert got == [0, 1, 2, 3]               # the bands, still in order behind it
    host.flush(timeout=5)


class ReorderWrites(Transport):
    """Holds back one write in ``every`` and delivers it after the next (frames overtake)."""

    def __init__(self, inner: Transport, every: int, seed: int) -> None:
        self.inner, self.url, self.every = inner, inner.url, every
        self.rng = np.random.default_rng(seed)
        self.held: bytes | None = None
        self.lock = threading.Lock()

    def write(self, data) -> None:
        with self.lock:
            if self.held is None and self.rng.integers(self.every) == 0:
                self.held = bytes(data)
                return
            self.inner.write(data)
            if self.held is not None:
                self.inner.write(self.held)
                self.held = None

    def read(self, max_bytes, timeout):
        return self.inner.read(max_bytes, timeout)

    def close(self) -> None:
        self.inner.close()


@pytest.mark.parametrize("ber", [0.0, 1e-5, 1e-4])
def test_each_lane_delivers_exactly_once_in_order_over_a_bad_line(links, ber):
    a, b = loopback_pair(baudrate=921600)
    faults = dict(bit_error_rate=ber, drop_rate=1e-5, duplicate_rate=1e-5)
    a = ReorderWrites(FaultyTransport(a, seed=11, **faults), every=25, seed=1)
    b = ReorderWrites(FaultyTransport(b, seed=12, **faults), every=25, seed=2)
    bands: list = []
    controls: list = []
    links(b, "device", window=16,
          on_message=lambda m: (bands if isinstance(m, Band) else controls).append(m)).start()
    host = links(a, "host", max_rto=0.5, dead_after=10.0).start()
    host.connect(timeout=10)
    n = 300
    for i in range(n):
        host.send(band(i, 150), timeout=20)
        if i % 10 == 0:
            host.send(Resume(i), timeout=20)     # control lane, interleaved
    host.flush(timeout=30)
    assert [m.first_row for m in bands] == list(range(n))
    assert all(m.data == bytes([m.first_row % 251]) * 150 for m in bands)
    assert [m.job_id for m in controls] == list(range(0, n, 10))
    assert host.stats.control_frames_sent == n // 10
    if ber:
        assert host.stats.retransmissions > 0 and host.stats.fast_retransmissions > host.stats.timeouts
