"""Reliable, ordered, flow-controlled message delivery over a byte transport (both roles).

Implements section 2 of ``docs/protocol.md``: connect handshake, 16-bit sequence numbers,
cumulative acknowledgements carried by every frame, receive credit (``WINDOW``), NAK of a
gap, selective retransmission on NAK or timeout, adaptive RTO (Jacobson/Karels with Karn's
rule), zero-window probes, keepalive and dead-peer detection.

The same :class:`Link` serves the host (``role="host"``: connects, probes, fails on a dead
peer) and the device (``role="device"``: answers connects, resets when it has no session).
It is driven by :meth:`Link.poll` (one read-process-timers step), either from a background
thread (:meth:`Link.start`) or from the caller's own loop; :meth:`Link.send`, :meth:`Link.flush` and
:meth:`Link.receive` drive ``poll`` themselves when no thread runs.

References
----------
V. Jacobson, "Congestion avoidance and control", SIGCOMM 1988 (SRTT/RTTVAR).
P. Karn and C. Partridge, "Improving round-trip time estimates in reliable transport
protocols", SIGCOMM 1987 (no RTT samples from retransmitted segments).
RFC 6298, "Computing TCP's retransmission timer".
"""

from __future__ import annotations

import secrets
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from .errors import LinkFailed, NotConnected  # defined there, re-exported here
from .frame import FLAG_ACK_REQUESTED, MAX_PAYLOAD, Frame, FrameKind, FrameParser, encode_frame
from .messages import Message, ProtocolError, decode_message
from .rto import CLOCK_GRANULARITY, RtoEstimator
from .transport import Transport, TransportError

__all__ = [
    "LINK_VERSION",
    "LinkFailed",
    "NotConnected",
    "LinkStats",
    "Link",
    "LinkState",
]

LINK_VERSION = 1
_CONNECT = struct.Struct("<HIHHH")  # version, nonce, window, max_payload, reserved
_SEQ_MOD = 1 << 16
# Marks, among a poll's deliveries, where a host opened a new session (on_connect is called
# there, outside the lock, in order with the messages).
_NEW_SESSION = object()
_HALF = 1 << 15


class LinkState:
    """Link states (strings, for readable logs)."""

    UNCONNECTED = "unconnected"
    CONNECTING = "connecting"
    OPEN = "open"
    FAILED = "failed"
    CLOSED = "closed"


@dataclass
class LinkStats:
    """Counters and timer state of a :class:`Link` (read them; do not write)."""

    frames_sent: int = 0
    frames_received: int = 0
    data_frames_sent: int = 0
    payload_bytes_sent: int = 0
    messages_delivered: int = 0
    payload_bytes_delivered: int = 0
    retransmissions: int = 0
    timeouts: int = 0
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


def _seq_diff(a: int, b: int) -> int:
    """``(a - b) mod 2**16``."""
    return (a - b) & 0xFFFF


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
        Called (from the polling thread) with each delivered message, in order. Without it,
        messages queue for :meth:`receive`, and the queue's length lowers our credit (flow
        control: a consumer that stops reading stops the sender). The callback must not block.
    on_error : callable, optional
        Called with the :class:`ProtocolError` of a DATA payload that does not decode (it
        was received and acknowledged; the application decides what to answer). Without
        it, queue mode queues the error and :meth:`receive` raises it.
    on_connect : callable, optional
        Called (device role) when a host opens a new session, from the polling thread and
        outside the link's lock, like ``on_message``; it must not block.
    decode : callable
        Payload -> message; :func:`devices.messages.decode_message` by default.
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
        if not 16 <= max_payload <= MAX_PAYLOAD:
            raise ValueError(f"max_payload: {max_payload} not in 16..{MAX_PAYLOAD}")
        if max_retries < 0:
            raise ValueError(f"max_retries: {max_retries} is negative")
        self.transport = transport
        self.role = role
        self.window = window
        self.max_payload = max_payload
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
        self._parser = FrameParser(max_payload=max_payload)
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
        self.peer_window = 0  # declared in the handshake
        self.peer_max_payload = MAX_PAYLOAD
        self.peer_version = 0
        # Delivered messages survive a session reset: they were acknowledged, so the
        # application must still see them.
        self._rx_queue: deque[Any] = deque()
        self._reset_session()

    # --- session state ---------------------------------------------------------------------

    def _reset_session(self) -> None:
        self._next_seq = 0
        self._unacked: deque[_Outgoing] = deque()
        self._pending: deque[_Queued] = deque()
        self._peer_ack = 0
        self._peer_credit = 0
        self._expected = 0
        self._out_of_order: dict[int, bytes] = {}
        self._nak_sent_for: int | None = None
        self._ack_due = False
        self._advertised = self.window
        now = time.monotonic()
        self._last_rx = now
        self._last_tx = now
        self._probe_sent_at: float | None = None  # first unanswered probe
        self._last_probe = 0.0
        self._rto.reset()
        self.stats.rto = self._rto.rto

    @property
    def connected(self) -> bool:
        """Whether a session is open."""
        return self.state == LinkState.OPEN

    @property
    def in_flight(self) -> int:
        """DATA frames sent and not yet acknowledged."""
        return len(self._unacked)

    def _credit(self) -> int:
        return max(0, self.window - len(self._rx_queue) - len(self._out_of_order))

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
            If the device does not answer ``connect_attempts`` CONNECTs.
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

    def send(self, message: Message | bytes | bytearray | memoryview, timeout: float | None = None) -> None:
        """Queue ``message`` for reliable delivery; block while the peer's window is full.

        Returns once the message's frame is on the wire (not when it is acknowledged: use
        :meth:`flush`). Called from the polling thread (e.g. in ``on_message``) it never
        blocks: the message waits in the send queue until the window opens.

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
            queued = _Queued(bytes(payload))
            self._pending.append(queued)
            self._pump()
            if queued.sent or threading.get_ident() == self._polling_thread:
                return
        try:
            self._wait(lambda: queued.sent, timeout, "send")
        except BaseException:
            with self._lock:
                if not queued.sent:
                    if queued in self._pending:
                        self._pending.remove(queued)  # withdrawn: it will never be sent
                    raise

    def flush(self, timeout: float | None = None) -> None:
        """Wait until every message sent has been acknowledged by the peer."""
        self._wait(lambda: not self._pending and not self._unacked, timeout, "flush")

    def receive(self, timeout: float | None = None) -> Any:
        """Queue mode: the next delivered message, in order.

        Raises
        ------
        ProtocolError
            If the next payload did not decode (see ``on_error``).
        TimeoutError
            If nothing arrives within ``timeout``.
        LinkFailed
            If the link fails with nothing left to receive.
        """
        self._wait(lambda: bool(self._rx_queue), timeout, "receive", fail_first=False)
        with self._lock:
            item = self._rx_queue.popleft()
            credit = self._credit()
            # Window update: the peer may be stalled on the credit we last advertised.
            if self.state == LinkState.OPEN and (
                self._advertised == 0 or credit - self._advertised >= max(1, self.window // 4)
            ):
                self._send_control(FrameKind.ACK)
        if isinstance(item, ProtocolError):
            raise item
        return item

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
                    self._rx_queue.extend(messages)
                    if messages:
                        self._cond.notify_all()
                    deliveries = [d for d in deliveries if d is _NEW_SESSION]
                if self._ack_due and self.state == LinkState.OPEN:
                    self._send_control(FrameKind.ACK)
            self._timers(now)
            self._pump()
        for item in deliveries:
            if item is _NEW_SESSION:
                self.on_connect()  # type: ignore[misc]
            elif isinstance(item, ProtocolError):
                if self.on_error is not None:
                    self.on_error(item)
            else:
                self.on_message(item)  # type: ignore[misc]

    def _next_wait(self) -> float:
        wait = self.tick
        if self._unacked:
            wait = min(wait, max(0.0, self._unacked[0].sent_at + self._rto.rto - time.monotonic()))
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
        self._last_rx = now
        self._probe_sent_at = None
        self._on_ack(frame.ack, frame.window, now)
        if kind == FrameKind.NAK:
            self.stats.naks_received += 1
            if self._unacked and self._unacked[0].seq == frame.ack:
                self._retransmit(self._unacked[0], now)
        elif kind == FrameKind.DATA:
            self._on_data(frame, deliveries)
        if frame.flags & FLAG_ACK_REQUESTED:
            self._ack_due = True

    def _on_connect(self, frame: Frame, now: float, deliveries: list[Any]) -> None:
        try:
            version, nonce, window, max_payload, _ = _CONNECT.unpack(frame.payload)
        except struct.error:
            self.stats.malformed_messages += 1
            return
        if not 1 <= window < _HALF or not 16 <= max_payload <= MAX_PAYLOAD:
            self.stats.malformed_messages += 1
            return
        new_session = not (self.state == LinkState.OPEN and nonce == self.nonce)
        if new_session:
            self._reset_session()
            self.nonce = nonce
            self.peer_version = version
            self.peer_window = window
            self.peer_max_payload = max_payload
            self._peer_credit = window
            self.state = LinkState.OPEN
            self._cond.notify_all()
        self._last_rx = now
        try:
            self._write(encode_frame(
                FrameKind.CONNECT_ACK,
                payload=_CONNECT.pack(LINK_VERSION, nonce, self.window, self.max_payload, 0),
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
            version, nonce, window, max_payload, _ = _CONNECT.unpack(frame.payload)
        except struct.error:
            self.stats.malformed_messages += 1
            return
        if nonce != self.nonce:
            return
        if version != LINK_VERSION:
            self._fail(f"device speaks link version {version}, host {LINK_VERSION}", device_terminal=True)
            return
        if not 1 <= window < _HALF or not 16 <= max_payload <= MAX_PAYLOAD:
            self._fail(f"device declared window {window}, max_payload {max_payload}: out of range",
                       device_terminal=True)
            return
        self.peer_version = version
        self.peer_window = window
        self.peer_max_payload = max_payload
        self._peer_ack = 0
        self._peer_credit = window
        self._last_rx = now
        self.state = LinkState.OPEN
        self._cond.notify_all()

    def _on_ack(self, ack: int, window: int, now: float) -> None:
        base = self._unacked[0].seq if self._unacked else self._next_seq
        released = _seq_diff(ack, base)
        if released > len(self._unacked):
            return  # stale (older than what we know) or bogus: ignore, window too
        newest: _Outgoing | None = None
        ambiguous = False
        for _ in range(released):
            newest = self._unacked.popleft()
            ambiguous = ambiguous or newest.transmissions > 1
        self._peer_ack = ack
        self._peer_credit = window
        if newest is not None:
            # Karn's rule, applied to the whole cumulative ack: if any frame it releases was
            # retransmitted, the ack may have been triggered by the retransmission (filling
            # a gap), and the newest frame's age measures loss recovery, not the round trip.
            if not ambiguous:
                self._rto.sample(now - newest.sent_at)
                self.stats.rtt_samples = self._rto.samples
                self.stats.srtt = self._rto.srtt
                self.stats.rttvar = self._rto.rttvar
            self.stats.rto = self._rto.reset_backoff()
            self._cond.notify_all()

    def _on_data(self, frame: Frame, deliveries: list[Any]) -> None:
        d = _seq_diff(frame.seq, self._expected)
        if d == 0:
            self._deliver(frame.payload, deliveries)
            self._expected = (self._expected + 1) & 0xFFFF
            while self._expected in self._out_of_order:
                self._deliver(self._out_of_order.pop(self._expected), deliveries)
                self._expected = (self._expected + 1) & 0xFFFF
            self._ack_due = True
            if self._out_of_order and self._nak_sent_for != self._expected:
                self._send_nak()
        elif d < _HALF:
            if d < self.window:
                if frame.seq not in self._out_of_order:
                    self._out_of_order[frame.seq] = frame.payload
                    self.stats.out_of_order += 1
                else:
                    self.stats.duplicates += 1
            else:
                self.stats.beyond_window += 1
            if self._nak_sent_for != self._expected:
                self._send_nak()
        else:
            self.stats.duplicates += 1
            self._ack_due = True

    def _deliver(self, payload: bytes, deliveries: list[Any]) -> None:
        try:
            item = self._decode(payload)
        except ProtocolError as exc:
            self.stats.malformed_messages += 1
            item = exc
        self.stats.messages_delivered += 1
        self.stats.payload_bytes_delivered += len(payload)
        deliveries.append(item)

    # --- sending (lock held) ---------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        try:
            self.transport.write(data)
        except TransportError as exc:
            self._fail(f"transport: {exc}", device_terminal=True)
            raise self.failure from exc  # type: ignore[misc]
        self.stats.frames_sent += 1
        self._last_tx = time.monotonic()

    def _write_frame(self, kind: FrameKind, seq: int = 0, payload: bytes = b"", flags: int = 0) -> None:
        credit = self._credit()
        self._write(encode_frame(kind, seq, self._expected, credit, payload, flags))
        self._advertised = credit
        self._ack_due = False

    def _send_control(self, kind: FrameKind, flags: int = 0) -> None:
        try:
            self._write_frame(kind, flags=flags)
        except LinkFailed:
            pass

    def _send_reset(self) -> None:
        try:
            self._write(encode_frame(FrameKind.RESET))
        except LinkFailed:
            pass

    def _send_nak(self) -> None:
        self._nak_sent_for = self._expected
        self.stats.naks_sent += 1
        self._send_control(FrameKind.NAK)

    def _can_send_new(self) -> bool:
        return (
            self.state == LinkState.OPEN
            and len(self._unacked) < self.peer_window
            and _seq_diff(self._next_seq, self._peer_ack) < self._peer_credit
        )

    def _pump(self) -> None:
        """Transmit queued messages while the peer's window allows."""
        while self._pending and self._can_send_new():
            queued = self._pending.popleft()
            queued.sent = True
            payload = queued.payload
            now = time.monotonic()
            out = _Outgoing(self._next_seq, payload, now, now, 1)
            self._next_seq = (self._next_seq + 1) & 0xFFFF
            self._unacked.append(out)
            try:
                self._write_frame(FrameKind.DATA, out.seq, payload)
            except LinkFailed:
                return
            # Time the frame from when the transport took it: a write that blocked on a
            # full OS buffer is local queueing, not round trip.
            out.sent_at = out.first_sent = self._last_tx
            self.stats.data_frames_sent += 1
            self.stats.payload_bytes_sent += len(payload)
            self._cond.notify_all()

    def _retransmit(self, out: _Outgoing, now: float) -> None:
        out.transmissions += 1
        out.sent_at = now
        self.stats.retransmissions += 1
        try:
            self._write_frame(FrameKind.DATA, out.seq, out.payload)
        except LinkFailed:
            return
        out.sent_at = self._last_tx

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
                FrameKind.CONNECT, payload=_CONNECT.pack(LINK_VERSION, self.nonce, self.window, self.max_payload, 0)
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
        if self._unacked:
            oldest = self._unacked[0]
            if now - oldest.sent_at >= self._rto.rto:
                if oldest.transmissions > self.max_retries:
                    self._fail(
                        f"frame {oldest.seq} unacknowledged after {oldest.transmissions} transmissions",
                        device_terminal=False,
                    )
                    return
                self.stats.timeouts += 1
                self._retransmit(oldest, now)
                self.stats.rto = self._rto.backoff()
                # A small probe beside the big retransmission: on a noisy line the peer
                # proves it is alive with tiny frames even while every copy of a large one
                # is corrupted, so the failure is named as the frame's, not "peer silent".
                if self._probe_sent_at is None:
                    self._probe(now)
        elif self._pending and not self._can_send_new():
            # Zero window: probe so a lost window update cannot stall us forever.
            if now - self._last_probe >= self._rto.rto:
                self._probe(now)
        elif self.keepalive is not None and now - max(self._last_tx, self._last_rx) >= self.keepalive:
            self._probe(now)
        if self.role == "host":
            waiting = [t for t in (self._probe_sent_at, self._unacked[0].first_sent if self._unacked else None)
                       if t is not None]
            if waiting and now - max(self._last_rx, min(waiting)) > self.dead_after:
                self._fail(f"peer silent for {now - self._last_rx:.2f} s", device_terminal=False)

    def _probe(self, now: float) -> None:
        if self._probe_sent_at is None:
            self._probe_sent_at = now
        self._last_probe = now
        self.stats.probes_sent += 1
        self._send_control(FrameKind.ACK, flags=FLAG_ACK_REQUESTED)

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
