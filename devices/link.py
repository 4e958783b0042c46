"""Reliable, ordered, flow-controlled message delivery over a byte transport (both roles).

Implements section 2 of ``docs/protocol.md``: connect handshake with version negotiation,
16-bit sequence numbers, cumulative acknowledgements carried by every frame, receive credit
(``WINDOW``), and two lanes (version 2): the data lane and a control lane with a sequence
space and window of its own, so that ABORT, RESUME and status requests overtake queued bands.
Losses are repaired by selective repeat: the receiver keeps frames after a gap and reports
them (version 2: a SACK bitmap in every ACK and NAK; version 1: one NAK per gap), and the
sender retransmits exactly the frames a later delivery proves lost (the RACK rule of
RFC 8985, exact on a line that never reorders), or on three duplicate acknowledgements
(version 1 peers); the adaptive RTO (Jacobson/Karels with Karn's rule) is the last resort,
for a lost tail, and retransmits one frame without shrinking the window.

The same :class:`Link` serves the host (``role="host"``: connects, probes, fails on a dead
peer) and the device (``role="device"``: answers connects, resets when it has no session).
It is driven by :meth:`Link.poll` (one read-process-timers step), either from a background
thread (:meth:`Link.start`) or from the caller's own loop; :meth:`Link.send`, :meth:`Link.flush` and
:meth:`Link.receive` drive ``poll`` themselves when no thread runs.

Threads: every piece of session state (the lanes' queues and sequence numbers, the timers,
``state``, :class:`LinkStats`) is changed only under the link's lock, by the polling thread or
by a caller of the public methods, and every public method and property reads it under the
same lock. The lanes (``_Lane``) have no lock of their own: they are the link's state, only
touched with the link's lock held. Callbacks (``on_message``, ``on_connect``, ``on_error``)
run in the polling thread outside the lock.

References
----------
V. Jacobson, "Congestion avoidance and control", SIGCOMM 1988 (SRTT/RTTVAR).
P. Karn and C. Partridge, "Improving round-trip time estimates in reliable transport
protocols", SIGCOMM 1987 (no RTT samples from retransmitted segments).
RFC 6298, "Computing TCP's retransmission timer".
RFC 2018, "TCP selective acknowledgment options" (SACK).
RFC 5681, section 3.2, "Fast retransmit" (three duplicate acknowledgements).
RFC 8985, "The RACK-TLP loss detection algorithm for TCP" (time-based loss detection).
"""

from __future__ import annotations

import dataclasses
import enum
import secrets
import struct
import threading
import time
from collections import deque
from collections.abc import Collection, Iterable
from dataclasses import dataclass
from typing import Any, Callable

from . import interrupts
from .errors import LinkFailed, NotConnected  # defined there, re-exported here
from .frame import (
    FLAG_ACK_REQUESTED, FLAG_CONTROL, MAX_PAYLOAD, OVERHEAD, Frame, FrameKind, FrameParser, encode_frame,
)
from .messages import CONTROL_TYPES, Message, ProtocolError, decode_message
from .rto import CLOCK_GRANULARITY, RtoEstimator
from .transport import Transport, TransportError

__all__ = [
    "LINK_VERSION",
    "LINK_VERSIONS",
    "MAX_SACK_BYTES",
    "sack_bitmap",
    "Lane",
    "LinkFailed",
    "NotConnected",
    "LinkStats",
    "Link",
    "LinkState",
]

LINK_VERSION = 2
"""Highest link protocol version this implementation speaks."""
LINK_VERSIONS = (1, 2)
"""Every link version it speaks (a peer of version 1 gets the version 1 behaviour)."""
MAX_SACK_BYTES = 32
"""Longest SACK bitmap sent: frames up to 256 beyond ``ACK`` (protocol.md 2.3)."""

_CONNECT = struct.Struct("<HIHHH")  # version, nonce, window, max_payload, control_window (v1: reserved)
_SEQ_MOD = 1 << 16
# Marks, among a poll's deliveries, where a host opened a new session (on_connect is called
# there, outside the lock, in order with the messages).
_NEW_SESSION = object()
_HALF = 1 << 15
_DUP_ACKS = 3  # duplicate acknowledgements that trigger a fast retransmit (RFC 5681 3.2)


class Lane(enum.IntEnum):
    """The two lanes of a version 2 link (protocol.md 2.8)."""

    DATA = 0
    CONTROL = 1


class LinkState:
    """Link states (strings, for readable logs)."""

    UNCONNECTED = "unconnected"
    CONNECTING = "connecting"
    OPEN = "open"
    FAILED = "failed"
    CLOSED = "closed"


@dataclass
class LinkStats:
    """Counters and timer state of a :class:`Link` (read them; do not write).

    The link changes them under its lock; for several counters that must agree (a rate, a
    loss ratio) read :meth:`Link.stats_snapshot` rather than this live object.

    ``retransmissions`` counts every repeated DATA transmission; ``fast_retransmissions``
    those sent on evidence of a loss (a SACK gap, a NAK, duplicate acknowledgements) rather
    than on a timeout (``timeouts``). ``data_transmissions`` and ``data_wire_bytes`` count
    every DATA transmission, first or repeated, and its bytes with framing: with
    ``retransmissions`` they measure the line's loss rate (:mod:`devices.sizing`).
    ``frames_acknowledged`` and ``payload_bytes_acknowledged`` count the DATA frames (either
    lane) and payload bytes the peer's cumulative acknowledgements released: what it has
    taken in, at the rate it takes it in, whatever the buffers below the link hold.
    """

    frames_sent: int = 0
    frames_received: int = 0
    data_frames_sent: int = 0
    control_frames_sent: int = 0
    payload_bytes_sent: int = 0
    frames_acknowledged: int = 0
    payload_bytes_acknowledged: int = 0
    data_transmissions: int = 0
    data_wire_bytes: int = 0
    messages_delivered: int = 0
    payload_bytes_delivered: int = 0
    retransmissions: int = 0
    fast_retransmissions: int = 0
    timeouts: int = 0
    dup_acks: int = 0
    naks_sent: int = 0
    naks_received: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    beyond_window: int = 0
    probes_sent: int = 0
    malformed_messages: int = 0
    resets_sent: int = 0
    crc_errors: int = 0
    header_errors: int = 0
    bytes_discarded: int = 0
    rtt_samples: int = 0
    srtt: float | None = None
    rttvar: float | None = None
    min_rtt: float | None = None
    rto: float = 0.0


@dataclass(eq=False)  # identity: two equal messages are still two sends
class _Queued:
    payload: bytes
    sent: bool = False


@dataclass
class _Outgoing:
    seq: int
    payload: bytes
    first_sent: float
    sent_at: float
    transmissions: int
    sacked: bool = False        # the peer holds it (SACK), beyond a gap


class _Lane:
    """One lane's sequence spaces: what we send on it and what we receive on it.

    Not locked: part of its :class:`Link`'s state, read and changed only with the link's
    lock held.
    """

    def __init__(self, lane: Lane, window: int) -> None:
        self.lane = lane
        self.flag = FLAG_CONTROL if lane == Lane.CONTROL else 0
        self.window = window  # our receive window on this lane
        # Delivered messages survive a session reset: they were acknowledged, so the
        # application must still see them.
        self.rx_queue: deque[Any] = deque()
        self.reset()

    def reset(self) -> None:
        self.next_seq = 0
        self.unacked: deque[_Outgoing] = deque()
        self.pending: deque[_Queued] = deque()
        self.peer_window = 0   # declared in the handshake (0: the lane is closed)
        self.peer_ack = 0
        self.peer_credit = 0
        self.expected = 0
        self.out_of_order: dict[int, bytes] = {}
        self.nak_sent_for: int | None = None
        self.ack_due = False
        self.nak_due = False
        self.advertised = self.window
        self.rack_time = 0.0   # send time of the newest transmission known delivered
        self.progress_at = 0.0  # when an acknowledgement last released or SACKed a frame
        self.dup_acks = 0

    def open(self, peer_window: int) -> None:
        self.peer_window = peer_window
        self.peer_ack = 0
        self.peer_credit = peer_window

    def credit(self) -> int:
        return max(0, self.window - len(self.rx_queue) - len(self.out_of_order))


def _seq_diff(a: int, b: int) -> int:
    """``(a - b) mod 2**16``."""
    return (a - b) & 0xFFFF


def sack_bitmap(expected: int, held: Iterable[int], limit: int = MAX_SACK_BYTES) -> bytes:
    """The SACK bitmap of protocol.md 2.3: bit ``i`` (LSB first) is frame ``expected + 1 + i``.

    Trailing zero bytes are not sent; frames beyond ``limit`` bytes of bitmap are left out.
    """
    offsets = [_seq_diff(s, expected) - 1 for s in held]
    offsets = [o for o in offsets if 0 <= o < 8 * limit]
    if not offsets:
        return b""
    bitmap = bytearray(max(offsets) // 8 + 1)
    for o in offsets:
        bitmap[o >> 3] |= 1 << (o & 7)
    return bytes(bitmap)


class Link:
    """One end of a reliable link.

    Parameters
    ----------
    transport : Transport
        The byte stream; the link does not close it.
    role : {"host", "device"}
        The host connects and detects dead peers; the device answers.
    window : int
        Our receive window in DATA frames (declared in the handshake), 1..32767.
    max_payload : int
        Largest payload we accept (declared in the handshake), 16..32768.
    on_message : callable, optional
        Called (from the polling thread) with each delivered message, in order of arrival
        (in order within each lane). Without it, messages queue for :meth:`receive`, and the
        queue's length lowers our credit (flow control: a consumer that stops reading stops
        the sender). The callback must not block.
    on_error : callable, optional
        Called with the :class:`ProtocolError` of a DATA payload that does not decode (it
        was received and acknowledged; the application decides what to answer). Without
        it, queue mode queues the error and :meth:`receive` raises it.
    on_connect : callable, optional
        Called (device role) when a host opens a new session, from the polling thread and
        outside the link's lock, like ``on_message``; it must not block.
    decode : callable
        Payload -> message; :func:`devices.messages.decode_message` by default.
    version : int
        Highest link version spoken, 1..``LINK_VERSION``; the session uses the lower of the
        two ends' (``peer_version``). Version 1 has one lane, NAKs without SACK and rejects
        frames with ``FLAG_CONTROL`` (the simulator's ``--link-version 1``).
    control_window : int
        Our receive window on the control lane (version 2), 0..32767; 0 declines the lane.
    control_types : collection of int
        Message ``TYPE`` bytes that :meth:`send` puts on the control lane when the session
        has one (:data:`devices.messages.CONTROL_TYPES`); ``send(..., lane=)`` overrides.
    initial_rto, min_rto, max_rto : float
        Retransmission timeout before any RTT sample and its bounds, seconds.
    max_retries : int
        Retransmissions of one frame before the link fails.
    keepalive : float or None
        Host: probe an idle peer every this many seconds (``None``: never).
    dead_after : float
        Host: fail when nothing has arrived for this long while awaiting an answer.
    connect_interval : float
        Host: resend CONNECT this often while connecting.
    connect_attempts : int
        Host: CONNECTs sent before giving up.
    read_size : int
        Bytes asked of the transport per read.
    tick : float
        Longest wait in one :meth:`poll` (timers are checked at least this often).
    """

    def __init__(
        self,
        transport: Transport,
        role: str = "host",
        *,
        window: int = 32,
        max_payload: int = MAX_PAYLOAD,
        on_message: Callable[[Any], None] | None = None,
        on_error: Callable[[ProtocolError], None] | None = None,
        on_connect: Callable[[], None] | None = None,
        decode: Callable[[bytes], Any] = decode_message,
        version: int = LINK_VERSION,
        control_window: int = 8,
        control_types: Collection[int] = CONTROL_TYPES,
        initial_rto: float = 0.5,
        min_rto: float = 0.02,
        max_rto: float = 4.0,
        max_retries: int = 10,
        keepalive: float | None = 1.0,
        dead_after: float = 5.0,
        connect_interval: float = 0.25,
        connect_attempts: int = 8,
        read_size: int = 1 << 16,
        tick: float = 0.05,
    ) -> None:
        if role not in ("host", "device"):
            raise ValueError(f"role: {role!r} is not 'host' or 'device'")
        if not 1 <= window < _HALF:
            raise ValueError(f"window: {window} not in 1..{_HALF - 1}")
        if not 0 <= control_window < _HALF:
            raise ValueError(f"control_window: {control_window} not in 0..{_HALF - 1}")
        if not 16 <= max_payload <= MAX_PAYLOAD:
            raise ValueError(f"max_payload: {max_payload} not in 16..{MAX_PAYLOAD}")
        if max_retries < 0:
            raise ValueError(f"max_retries: {max_retries} is negative")
        if version not in LINK_VERSIONS:
            raise ValueError(f"version: {version} not in {LINK_VERSIONS}")
        self.transport = transport
        self.role = role
        self.window = window
        self.max_payload = max_payload
        self.version = version
        self.control_window = control_window if version >= 2 else 0
        self.control_types = frozenset(control_types)
        self.on_message = on_message
        self.on_error = on_error
        self.on_connect = on_connect
        self._decode = decode
        self.initial_rto = initial_rto
        self.min_rto = min_rto
        self.max_rto = max_rto
        self.max_retries = max_retries
        self.keepalive = keepalive if role == "host" else None
        self.dead_after = dead_after
        self.connect_interval = connect_interval
        self.connect_attempts = connect_attempts
        self.read_size = read_size
        self.tick = tick

        self._rto = RtoEstimator(initial_rto, min_rto, max_rto)  # validates the bounds
        self.stats = LinkStats(rto=initial_rto)
        # A version 1 end knows no FLAG_CONTROL: such a frame is a header error to it.
        self._parser = FrameParser(max_payload=max_payload,
                                   flags=FLAG_ACK_REQUESTED | (FLAG_CONTROL if version >= 2 else 0))
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._poll_lock = threading.Lock()
        self._polling_thread: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = False
        self.state = LinkState.UNCONNECTED
        self.failure: LinkFailed | None = None
        self.nonce = 0
        self._connects_sent = 0
        self._last_connect = 0.0
        self.peer_max_payload = MAX_PAYLOAD
        self.peer_version = 0
        self._data = _Lane(Lane.DATA, window)
        self._control = _Lane(Lane.CONTROL, self.control_window)
        self._lanes = (self._control, self._data)  # control first: it goes ahead
        self._reset_session()

    # --- session state ---------------------------------------------------------------------

    def _reset_session(self) -> None:
        for lane in self._lanes:
            lane.reset()
        now = time.monotonic()
        self._last_rx = now
        self._last_tx = now
        self._probe_sent_at: float | None = None  # first unanswered probe
        self._last_probe = 0.0
        self._min_rtt: float | None = None
        self._rto.reset()
        self.stats.rto = self._rto.rto

    @property
    def connected(self) -> bool:
        """Whether a session is open."""
        with self._lock:
            return self.state == LinkState.OPEN

    @property
    def peer_window(self) -> int:
        """The peer's receive window on the data lane, as declared in the handshake."""
        with self._lock:
            return self._data.peer_window

    @property
    def control_lane(self) -> bool:
        """Whether the session has a control lane (version 2, both ends declared a window)."""
        with self._lock:
            return self._control.peer_window > 0

    @property
    def in_flight(self) -> int:
        """Data-lane DATA frames that may still be on the line: sent, neither acknowledged
        nor reported held by the peer (SACK). A gap does not freeze this count: frames the
        peer holds beyond a lost one are not in flight."""
        # Under the lock: the polling thread appends to and pops from this deque, and
        # iterating a deque that changes meanwhile raises RuntimeError.
        with self._lock:
            return sum(1 for out in self._data.unacked if not out.sacked)

    @property
    def peer_credit(self) -> int:
        """The peer's current credit on the data lane (``WINDOW`` of its latest frame)."""
        with self._lock:
            return self._data.peer_credit

    @property
    def data_window_open(self) -> bool:
        """Whether a new data-lane frame may be sent now (the peer's window and credit allow it).

        A sender that waits for this rather than blocking in :meth:`send` stays free to send
        on the control lane meanwhile.
        """
        with self._lock:
            return self._can_send_new(self._data)

    @property
    def unacknowledged(self) -> int:
        """Data-lane DATA frames not yet cumulatively acknowledged (bounded by the peer's window)."""
        with self._lock:
            return len(self._data.unacked)

    def stats_snapshot(self) -> LinkStats:
        """A copy of :attr:`stats` taken under the lock: counters that agree with each other.

        Each counter of :attr:`stats` read alone is current; several read one after another
        may straddle a frame the polling thread handled between the reads (a retransmission
        counted, its transmission not yet). Take a snapshot to compute with several.
        """
        with self._lock:
            return dataclasses.replace(self.stats)

    # --- public API ------------------------------------------------------------------------

    def start(self) -> "Link":
        """Start the background polling thread (host: and begin connecting)."""
        with self._lock:
            if self._thread is not None:
                return self
            if self.role == "host" and self.state == LinkState.UNCONNECTED:
                self._begin_connect()
            self._thread = threading.Thread(target=self._run, name=f"link-{self.role}", daemon=True)
            self._thread.start()
        return self

    def connect(self, timeout: float | None = 10.0) -> None:
        """Host: open a session (new nonce) and wait until it is open.

        Raises
        ------
        LinkFailed
            If the device does not answer ``connect_attempts`` CONNECTs, or speaks no
            version this end speaks.
        TimeoutError
            If ``timeout`` passes first.
        """
        if self.role != "host":
            raise ValueError("connect: only the host role connects")
        with self._lock:
            self._raise_if_dead()
            if self.state == LinkState.UNCONNECTED:
                self._begin_connect()
        self._wait(lambda: self.state == LinkState.OPEN, timeout, "connect")

    def send(self, message: Message | bytes | bytearray | memoryview, timeout: float | None = None,
             *, lane: Lane | None = None) -> None:
        """Queue ``message`` for reliable delivery; block while its lane's window is full.

        Returns once the message's frame is on the wire (not when it is acknowledged: use
        :meth:`flush`). Called from the polling thread (e.g. in ``on_message``) it never
        blocks: the message waits in the send queue until the window opens.

        Parameters
        ----------
        lane : Lane, optional
            Default: the control lane for the types in ``control_types``, else data. A
            session without a control lane (version 1) carries everything on the data lane.

        Raises
        ------
        ValueError
            If the encoded message exceeds the peer's maximum payload.
        LinkFailed
            If the link fails (device role: :class:`NotConnected` without a session).
        TimeoutError
            If the window stays full for ``timeout`` seconds (the message is withdrawn).
        """
        payload = message if isinstance(message, (bytes, bytearray, memoryview)) else message.encode()
        with self._lock:
            self._raise_if_dead()
            if self.role == "device" and self.state != LinkState.OPEN:
                raise NotConnected("device link: no host session")
            if self.role == "host" and self.state == LinkState.UNCONNECTED:
                self._begin_connect()
            limit = self.peer_max_payload if self.state == LinkState.OPEN else MAX_PAYLOAD
            if len(payload) > limit:
                name = getattr(message, "NAME", "message")
                raise ValueError(f"{name}: payload of {len(payload)} bytes exceeds the peer's max_payload {limit}")
            if lane is None:
                lane = Lane.CONTROL if len(payload) and payload[0] in self.control_types else Lane.DATA
            if lane == Lane.CONTROL and self.state == LinkState.OPEN and not self.control_lane:
                lane = Lane.DATA
            queued = _Queued(bytes(payload))
            target = self._control if lane == Lane.CONTROL else self._data
            target.pending.append(queued)
            self._pump()
            if queued.sent or threading.get_ident() == self._polling_thread:
                return
        try:
            self._wait(lambda: queued.sent, timeout, "send")
        except BaseException:
            with self._lock:
                if not queued.sent:
                    for each in self._lanes:
                        if queued in each.pending:
                            each.pending.remove(queued)  # withdrawn: it will never be sent
                    raise

    def flush(self, timeout: float | None = None) -> None:
        """Wait until every message sent (on either lane) has been acknowledged by the peer."""
        self._wait(lambda: not any(lane.pending or lane.unacked for lane in self._lanes), timeout, "flush")

    def wait_for(self, predicate: Callable[[], bool], timeout: float | None = None) -> bool:
        """Wait until ``predicate()`` holds (e.g. ``lambda: not link.connected``); its value.

        The predicate is evaluated under the link's lock, at once and again whenever the link
        changes state, acknowledges or delivers (and at least every ``tick``); ``False`` when
        ``timeout`` passes first. For callers that wait on the link's state rather than on a
        message (tests, a supervisor); not from the polling thread, whose own work it awaits.
        """
        if threading.get_ident() == self._polling_thread:
            raise RuntimeError("link wait_for: cannot wait from the polling thread (an on_message/on_connect callback)")
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not predicate():
                interrupts.check()
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                if self._thread is None or not self._thread.is_alive():
                    self._cond.release()  # an unthreaded link makes progress only by polling
                    try:
                        self.poll(self.tick if remaining is None else min(remaining, self.tick))
                    finally:
                        self._cond.acquire()
                else:
                    self._cond.wait(self.tick if remaining is None else min(remaining, self.tick))
            return True

    def receive(self, timeout: float | None = None) -> Any:
        """Queue mode: the next delivered message, control lane first, in order within a lane.

        Raises
        ------
        ProtocolError
            If the next payload did not decode (see ``on_error``).
        TimeoutError
            If nothing arrives within ``timeout``.
        LinkFailed
            If the link fails with nothing left to receive.
        """
        return self.receive_from(timeout)[1]

    def receive_from(self, timeout: float | None = None,
                     lanes: Collection[Lane] = (Lane.CONTROL, Lane.DATA)) -> tuple[Lane, Any]:
        """Queue mode: ``(lane, message)`` of the next message delivered on one of ``lanes``.

        The control lane's queue is served first. A device that cannot take bands for now
        (its print buffer is full) passes ``lanes=(Lane.CONTROL,)``: the data lane's credit
        then falls to zero while control messages still come through. Raises as
        :meth:`receive`.
        """
        chosen = [lane for lane in self._lanes if lane.lane in lanes]
        self._wait(lambda: any(lane.rx_queue for lane in chosen), timeout, "receive", fail_first=False)
        with self._lock:
            lane = next(lane for lane in chosen if lane.rx_queue)
            item = lane.rx_queue.popleft()
            credit = lane.credit()
            # Window update: the peer may be stalled on the credit we last advertised.
            if self.state == LinkState.OPEN and (
                lane.advertised == 0 or credit - lane.advertised >= max(1, lane.window // 4)
            ):
                self._send_control(FrameKind.ACK, lane=lane)
        if isinstance(item, ProtocolError):
            raise item
        return lane.lane, item

    def close(self) -> None:
        """End the session (host: tell the device with RESET) and stop the thread."""
        with self._lock:
            if self.state in (LinkState.OPEN, LinkState.CONNECTING) and self.role == "host":
                try:
                    self._write(encode_frame(FrameKind.RESET))
                except LinkFailed:
                    pass
            if self.state != LinkState.FAILED:
                self.state = LinkState.CLOSED
            self._stop = True
            self._cond.notify_all()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=max(1.0, 4 * self.tick))

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- polling ---------------------------------------------------------------------------

    def poll(self, timeout: float | None = None) -> None:
        """One step: read what the transport has (waiting up to ``timeout``, default the
        next timer or ``tick``), process frames, deliver messages, run the timers.

        Raises
        ------
        LinkFailed
            If the link has failed or been closed.
        """
        with self._poll_lock:
            self._polling_thread = threading.get_ident()
            try:
                self._poll_once(timeout)
            finally:
                self._polling_thread = None

    def _poll_once(self, timeout: float | None) -> None:
        with self._lock:
            self._raise_if_dead()
            wait = self._next_wait() if timeout is None else timeout
        try:
            data = self.transport.read(self.read_size, wait)
        except TransportError as exc:
            with self._lock:
                self._fail(f"transport: {exc}", device_terminal=True)
                self._raise_if_dead()
            return
        deliveries: list[Any] = []
        with self._lock:
            now = time.monotonic()
            if data:
                for frame in self._parser.feed(data):
                    self._handle(frame, now, deliveries)
                ps = self._parser.stats
                self.stats.crc_errors = ps.crc_errors
                self.stats.header_errors = ps.header_errors
                self.stats.bytes_discarded = ps.bytes_discarded
                if self.on_message is None:
                    # Queue before acknowledging, so the ACK's credit counts these messages.
                    messages = [d for d in deliveries if d is not _NEW_SESSION]
                    for lane, item in messages:
                        (self._control if lane == Lane.CONTROL else self._data).rx_queue.append(item)
                    if messages:
                        self._cond.notify_all()
                    deliveries = [d for d in deliveries if d is _NEW_SESSION]
                if self.state == LinkState.OPEN:
                    # One NAK (with the SACK bitmap) or ACK per lane for all that was read.
                    for lane in self._lanes:
                        if lane.nak_due:
                            self._send_nak(lane)
                        elif lane.ack_due:
                            self._send_control(FrameKind.ACK, lane=lane)
            self._timers(now)
            self._pump()
        for delivery in deliveries:
            if delivery is _NEW_SESSION:
                self.on_connect()  # type: ignore[misc]
                continue
            _, item = delivery
            if isinstance(item, ProtocolError):
                if self.on_error is not None:
                    self.on_error(item)
            else:
                self.on_message(item)  # type: ignore[misc]

    def _next_wait(self) -> float:
        wait = self.tick
        now = time.monotonic()
        for lane in self._lanes:
            if lane.unacked:
                since = max(lane.unacked[0].sent_at, lane.progress_at)
                wait = min(wait, max(0.0, since + self._rto.rto - now))
        return max(wait, CLOCK_GRANULARITY)

    def _run(self) -> None:
        while True:
            with self._lock:
                if self._stop or self.state in (LinkState.FAILED, LinkState.CLOSED):
                    return
            try:
                self.poll()
            except LinkFailed:
                return
            except Exception as exc:  # a bug in a callback must not leave waiters hanging
                with self._lock:
                    self._fail(f"polling thread: {type(exc).__name__}: {exc}", device_terminal=True)
                return

    def _wait(self, predicate: Callable[[], bool], timeout: float | None, what: str,
              fail_first: bool = True) -> None:
        if threading.get_ident() == self._polling_thread and not predicate():
            # Only the polling thread can make progress here: waiting would hang.
            raise RuntimeError(f"link {what}: cannot wait from the polling thread (an on_message/on_connect callback)")
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            interrupts.check()  # Ctrl-C of a command (devices.interrupts): ends the wait here
            with self._lock:
                if fail_first:
                    self._raise_if_dead()
                if predicate():
                    return
                if not fail_first:
                    self._raise_if_dead()
                if self.role == "device" and self.state == LinkState.UNCONNECTED and what in ("send", "flush"):
                    raise NotConnected(f"{what}: device link lost its host session")
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    raise TimeoutError(f"link {what}: timed out after {timeout} s")
                threaded = self._thread is not None and self._thread.is_alive()
                if threaded:
                    self._cond.wait(self.tick if remaining is None else min(remaining, self.tick))
                    continue
            self.poll(None if remaining is None else min(remaining, self.tick))

    # --- frame handling (lock held) --------------------------------------------------------

    def _handle(self, frame: Frame, now: float, deliveries: list[Any]) -> None:
        self.stats.frames_received += 1
        kind = frame.kind
        if kind == FrameKind.CONNECT:
            if self.role == "device":
                self._on_connect(frame, now, deliveries)
            return
        if kind == FrameKind.CONNECT_ACK:
            if self.role == "host" and self.state == LinkState.CONNECTING:
                self._on_connect_ack(frame, now)
            return
        if kind == FrameKind.RESET:
            if self.state == LinkState.OPEN:
                self._fail("peer reset the session", device_terminal=False)
            return
        if self.state != LinkState.OPEN:
            if self.role == "device":
                # RESET carries SEQ, ACK and WINDOW 0 (protocol.md 1.2): there is no session.
                self._send_reset()
                self.stats.resets_sent += 1
            return
        lane = self._control if frame.flags & FLAG_CONTROL else self._data
        if lane is self._control and not self.control_lane:
            self.stats.beyond_window += 1  # a lane this session does not have: nothing fits
            return
        self._last_rx = now
        self._probe_sent_at = None
        if kind == FrameKind.NAK:
            self.stats.naks_received += 1
        sack = frame.payload if self.peer_version >= 2 and kind in (FrameKind.ACK, FrameKind.NAK) else b""
        self._on_ack(lane, frame, sack, now)
        if kind == FrameKind.DATA:
            self._on_data(lane, frame, deliveries)
        if frame.flags & FLAG_ACK_REQUESTED:
            lane.ack_due = True

    def _on_connect(self, frame: Frame, now: float, deliveries: list[Any]) -> None:
        try:
            version, nonce, window, max_payload, control_window = _CONNECT.unpack(frame.payload)
        except struct.error:
            self.stats.malformed_messages += 1
            return
        if version < 1 or not 1 <= window < _HALF or not 16 <= max_payload <= MAX_PAYLOAD:
            self.stats.malformed_messages += 1
            return
        agreed = min(version, self.version)
        if agreed < 2:
            control_window = 0  # the reserved field of version 1
        elif not control_window < _HALF:
            self.stats.malformed_messages += 1
            return
        new_session = not (self.state == LinkState.OPEN and nonce == self.nonce)
        if new_session:
            self._reset_session()
            self.nonce = nonce
            self.peer_version = agreed
            self.peer_max_payload = max_payload
            self._data.open(window)
            self._control.open(control_window if self.control_window else 0)
            self.state = LinkState.OPEN
            self._cond.notify_all()
        self._last_rx = now
        try:
            self._write(encode_frame(
                FrameKind.CONNECT_ACK,
                payload=_CONNECT.pack(self.peer_version, nonce, self.window, self.max_payload,
                                      self.control_window if self.peer_version >= 2 else 0),
            ))
        except LinkFailed:
            return
        # After CONNECT_ACK is on the wire: DATA the callback sends must not overtake it
        # (a connecting host ignores DATA). Called, like on_message, after the lock is
        # released (docs/devices.md, "Threads"), in order with the session's messages.
        if new_session and self.on_connect is not None:
            deliveries.append(_NEW_SESSION)

    def _on_connect_ack(self, frame: Frame, now: float) -> None:
        try:
            version, nonce, window, max_payload, control_window = _CONNECT.unpack(frame.payload)
        except struct.error:
            self.stats.malformed_messages += 1
            return
        if nonce != self.nonce:
            return
        if not 1 <= version <= self.version:
            self._fail(f"device speaks link version {version}, host {LINK_VERSIONS[0]}..{self.version}",
                       device_terminal=True)
            return
        if version < 2:
            control_window = 0
        if not 1 <= window < _HALF or not 16 <= max_payload <= MAX_PAYLOAD or not control_window < _HALF:
            self._fail(f"device declared window {window}, max_payload {max_payload}: out of range",
                       device_terminal=True)
            return
        self.peer_version = version
        self.peer_max_payload = max_payload
        self._data.open(window)
        self._control.open(control_window if self.control_window else 0)
        if not self.control_lane:
            # Control messages queued while connecting travel on the data lane after all.
            self._data.pending.extend(self._control.pending)
            self._control.pending.clear()
        self._last_rx = now
        self.state = LinkState.OPEN
        self._cond.notify_all()

    @staticmethod
    def _delivered_at(out: _Outgoing) -> float:
        """A lower bound on the send time of the copy of ``out`` the peer has confirmed.

        For a frame sent more than once, which copy arrived is unknown (a timeout may have
        repeated a frame that was not lost): its first transmission is the safe bound. Taking
        the latest one after a needless repeat would declare lost every frame sent between
        the two copies and repeat them all.
        """
        return out.first_sent if out.transmissions > 1 else out.sent_at

    def _on_ack(self, lane: _Lane, frame: Frame, sack: bytes, now: float) -> None:
        unacked = lane.unacked
        ack = frame.ack
        base = unacked[0].seq if unacked else lane.next_seq
        released = _seq_diff(ack, base)
        if released > len(unacked):
            return  # stale (older than what we know) or bogus: ignore, window too
        newest: _Outgoing | None = None
        ambiguous = False
        delivered_at = 0.0
        acknowledged_bytes = 0
        for _ in range(released):
            newest = unacked.popleft()
            ambiguous = ambiguous or newest.transmissions > 1
            delivered_at = max(delivered_at, self._delivered_at(newest))
            acknowledged_bytes += len(newest.payload)
        self.stats.frames_acknowledged += released
        self.stats.payload_bytes_acknowledged += acknowledged_bytes
        more_credit = frame.window > lane.peer_credit
        lane.peer_ack = ack
        lane.peer_credit = frame.window
        news = released > 0
        if sack and unacked:
            for out in unacked:
                bit = _seq_diff(out.seq, ack) - 1
                if bit < 0:
                    continue
                if bit >= 8 * len(sack):
                    break
                if not out.sacked and sack[bit >> 3] >> (bit & 7) & 1:
                    out.sacked = True
                    news = True
                    delivered_at = max(delivered_at, self._delivered_at(out))
        if newest is not None:
            # Karn's rule, applied to the whole cumulative ack: if any frame it releases was
            # retransmitted, the ack may have been triggered by the retransmission (filling
            # a gap), and the newest frame's age measures loss recovery, not the round trip.
            if not ambiguous:
                r = now - newest.sent_at
                self._rto.sample(r)
                self._min_rtt = r if self._min_rtt is None else min(self._min_rtt, r)
                self.stats.rtt_samples = self._rto.samples
                self.stats.srtt = self._rto.srtt
                self.stats.rttvar = self._rto.rttvar
                self.stats.min_rtt = self._min_rtt
            self.stats.rto = self._rto.reset_backoff()
        lane.rack_time = max(lane.rack_time, delivered_at)
        if news:
            lane.progress_at = now
        if news or more_credit:
            # Fewer frames in flight, or more credit: a sender waiting for window space
            # (Link.wait_for, the driver between bands) goes on at once.
            self._cond.notify_all()
        if not unacked:
            lane.dup_acks = 0
            return
        if self.peer_version >= 2:
            # RACK (RFC 8985) on a line that never reorders: a frame not yet delivered that
            # was sent before one now known delivered is lost; retransmit it at once. Its
            # new copy is judged against later deliveries only.
            for out in list(unacked):
                if not out.sacked and out.sent_at < lane.rack_time:
                    if not self._retransmit(lane, out, now, fast=True):
                        return
            if not news and frame.kind in (FrameKind.ACK, FrameKind.NAK):
                self.stats.dup_acks += 1
            return
        # Version 1 peer: a NAK names the first missing frame; three acknowledgements that
        # release nothing while frames are out mean the peer keeps receiving without the
        # oldest (RFC 5681 3.2), unless they answer its latest copy.
        oldest = unacked[0]
        if frame.kind == FrameKind.NAK:
            if oldest.seq == ack:
                lane.dup_acks = 0
                self._retransmit(lane, oldest, now, fast=True)
        elif news:
            lane.dup_acks = 0
        elif frame.kind == FrameKind.ACK:
            lane.dup_acks += 1
            self.stats.dup_acks += 1
            srtt = self._rto.srtt or 0.0
            if lane.dup_acks >= _DUP_ACKS and now - oldest.sent_at >= srtt:
                lane.dup_acks = 0
                self._retransmit(lane, oldest, now, fast=True)

    def _on_data(self, lane: _Lane, frame: Frame, deliveries: list[Any]) -> None:
        d = _seq_diff(frame.seq, lane.expected)
        sack = self.peer_version >= 2
        if d == 0:
            self._deliver(lane, frame.payload, deliveries)
            lane.expected = (lane.expected + 1) & 0xFFFF
            while lane.expected in lane.out_of_order:
                self._deliver(lane, lane.out_of_order.pop(lane.expected), deliveries)
                lane.expected = (lane.expected + 1) & 0xFFFF
            lane.ack_due = True
            if lane.out_of_order:
                if sack:
                    lane.nak_due = True
                elif lane.nak_sent_for != lane.expected:
                    self._send_nak(lane)
        elif d < _HALF:
            if d < lane.window:
                if frame.seq not in lane.out_of_order:
                    lane.out_of_order[frame.seq] = frame.payload
                    self.stats.out_of_order += 1
                else:
                    self.stats.duplicates += 1
            else:
                self.stats.beyond_window += 1
            if sack:
                lane.nak_due = True  # every arrival after a gap updates the sender's picture
            elif lane.nak_sent_for != lane.expected:
                self._send_nak(lane)
        else:
            self.stats.duplicates += 1
            lane.ack_due = True

    def _deliver(self, lane: _Lane, payload: bytes, deliveries: list[Any]) -> None:
        try:
            item = self._decode(payload)
        except ProtocolError as exc:
            self.stats.malformed_messages += 1
            item = exc
        self.stats.messages_delivered += 1
        self.stats.payload_bytes_delivered += len(payload)
        deliveries.append((lane.lane, item))

    # --- sending (lock held) ---------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        try:
            self.transport.write(data)
        except TransportError as exc:
            self._fail(f"transport: {exc}", device_terminal=True)
            raise self.failure from exc  # type: ignore[misc]
        self.stats.frames_sent += 1
        self._last_tx = time.monotonic()

    def _write_frame(self, kind: FrameKind, lane: _Lane, seq: int = 0, payload: bytes = b"",
                     flags: int = 0) -> None:
        credit = lane.credit()
        if kind in (FrameKind.ACK, FrameKind.NAK) and self.peer_version >= 2:
            payload = sack_bitmap(lane.expected, lane.out_of_order, min(MAX_SACK_BYTES, self.peer_max_payload))
        self._write(encode_frame(kind, seq, lane.expected, credit, payload, flags | lane.flag))
        lane.advertised = credit
        lane.ack_due = False
        if kind != FrameKind.DATA:
            lane.nak_due = False

    def _send_control(self, kind: FrameKind, flags: int = 0, lane: _Lane | None = None) -> None:
        try:
            self._write_frame(kind, lane or self._data, flags=flags)
        except LinkFailed:
            pass

    def _send_reset(self) -> None:
        try:
            self._write(encode_frame(FrameKind.RESET))
        except LinkFailed:
            pass

    def _send_nak(self, lane: _Lane) -> None:
        lane.nak_sent_for = lane.expected
        self.stats.naks_sent += 1
        self._send_control(FrameKind.NAK, lane=lane)

    def _can_send_new(self, lane: _Lane) -> bool:
        return (
            self.state == LinkState.OPEN
            and len(lane.unacked) < lane.peer_window
            and _seq_diff(lane.next_seq, lane.peer_ack) < lane.peer_credit
        )

    def _pump(self) -> None:
        """Transmit queued messages while the peer's windows allow, control lane first."""
        for lane in self._lanes:
            while lane.pending and self._can_send_new(lane):
                queued = lane.pending.popleft()
                queued.sent = True
                payload = queued.payload
                now = time.monotonic()
                out = _Outgoing(lane.next_seq, payload, now, now, 1)
                lane.next_seq = (lane.next_seq + 1) & 0xFFFF
                lane.unacked.append(out)
                try:
                    self._write_frame(FrameKind.DATA, lane, out.seq, payload)
                except LinkFailed:
                    return
                # Time the frame from when the transport took it: a write that blocked on a
                # full OS buffer is local queueing, not round trip.
                out.sent_at = out.first_sent = self._last_tx
                self.stats.data_frames_sent += 1
                if lane is self._control:
                    self.stats.control_frames_sent += 1
                self.stats.payload_bytes_sent += len(payload)
                self.stats.data_transmissions += 1
                self.stats.data_wire_bytes += len(payload) + OVERHEAD
                self._cond.notify_all()

    def _retransmit(self, lane: _Lane, out: _Outgoing, now: float, fast: bool) -> bool:
        """Send ``out`` again; False (and the link failed) when its retries are used up."""
        if out.transmissions > self.max_retries:
            self._fail(f"frame {out.seq} unacknowledged after {out.transmissions} transmissions",
                       device_terminal=False)
            return False
        out.transmissions += 1
        out.sent_at = now
        self.stats.retransmissions += 1
        if fast:
            self.stats.fast_retransmissions += 1
        try:
            self._write_frame(FrameKind.DATA, lane, out.seq, out.payload)
        except LinkFailed:
            return False
        out.sent_at = self._last_tx
        self.stats.data_transmissions += 1
        self.stats.data_wire_bytes += len(out.payload) + OVERHEAD
        return True

    def _begin_connect(self) -> None:
        self._reset_session()
        self.nonce = secrets.randbits(32)
        self.state = LinkState.CONNECTING
        self._connects_sent = 0
        self._send_connect(time.monotonic())

    def _send_connect(self, now: float) -> None:
        self._connects_sent += 1
        self._last_connect = now
        try:
            self._write(encode_frame(
                FrameKind.CONNECT,
                payload=_CONNECT.pack(self.version, self.nonce, self.window, self.max_payload,
                                      self.control_window),
            ))
        except LinkFailed:
            pass

    def _timers(self, now: float) -> None:
        if self.state == LinkState.CONNECTING:
            if now - self._last_connect >= self.connect_interval:
                if self._connects_sent >= self.connect_attempts:
                    self._fail(f"no CONNECT_ACK after {self._connects_sent} CONNECTs", device_terminal=True)
                else:
                    self._send_connect(now)
            return
        if self.state != LinkState.OPEN:
            return
        busy = False
        for lane in self._lanes:
            if lane.unacked:
                busy = True
                oldest = lane.unacked[0]
                # The timer restarts on every acknowledgement that brings news (RFC 6298
                # 5.3): on a slow line the oldest frame may wait behind a window of others,
                # which is queueing, not loss, as long as acknowledgements keep coming.
                if now - max(oldest.sent_at, lane.progress_at) >= self._rto.rto:
                    # The last resort (a lost tail, or every report of a loss lost): one frame
                    # again, the window stays; the answer to the probe beside it reports the
                    # rest (SACK), so later losses are repaired without waiting a timeout.
                    self.stats.timeouts += 1
                    if not self._retransmit(lane, oldest, now, fast=False):
                        return
                    self.stats.rto = self._rto.backoff()
                    # A small probe beside the big retransmission: on a noisy line the peer
                    # proves it is alive with tiny frames even while every copy of a large one
                    # is corrupted, so the failure is named as the frame's, not "peer silent".
                    if self._probe_sent_at is None:
                        self._probe(now, lane)
            elif lane.pending or (self.role == "host" and lane is self._data and lane.peer_credit == 0):
                # (The driver waits for data_window_open with nothing queued.)
                busy = True
                if not self._can_send_new(lane) and now - self._last_probe >= self._rto.rto:
                    # Zero window: probe so a lost window update cannot stall us forever.
                    self._probe(now, lane)
        if not busy and self.keepalive is not None and now - max(self._last_tx, self._last_rx) >= self.keepalive:
            self._probe(now, self._data)
        if self.role == "host":
            waiting = [lane.unacked[0].first_sent for lane in self._lanes if lane.unacked]
            if self._probe_sent_at is not None:
                waiting.append(self._probe_sent_at)
            if waiting and now - max(self._last_rx, min(waiting)) > self.dead_after:
                self._fail(f"peer silent for {now - self._last_rx:.2f} s", device_terminal=False)

    def _probe(self, now: float, lane: _Lane) -> None:
        if self._probe_sent_at is None:
            self._probe_sent_at = now
        self._last_probe = now
        self.stats.probes_sent += 1
        self._send_control(FrameKind.ACK, flags=FLAG_ACK_REQUESTED, lane=lane)

    def _fail(self, reason: str, device_terminal: bool) -> None:
        """Host: the link is dead. Device: drop the session (terminal only if the transport died)."""
        if self.state in (LinkState.FAILED, LinkState.CLOSED):
            return
        if self.role == "device" and not device_terminal:
            self._reset_session()
            self.state = LinkState.UNCONNECTED
            self.nonce = 0
        else:
            self.state = LinkState.FAILED
            self.failure = LinkFailed(f"{self.role} link {self.transport.url}: {reason}")
        self._cond.notify_all()

    def _raise_if_dead(self) -> None:
        if self.state == LinkState.FAILED:
            raise self.failure  # type: ignore[misc]
        if self.state == LinkState.CLOSED:
            raise LinkFailed(f"{self.role} link {self.transport.url}: closed")
