"""Wire framing of the printerd protocol: frame encoder, CRCs and a resynchronising parser.

The layout is specified in ``docs/protocol.md`` ("Framing"). Every frame is::

    SYNC(2) KIND(1) FLAGS(1) SEQ(2) ACK(2) WINDOW(2) LENGTH(2) HCRC(2) PAYLOAD(LENGTH) PCRC(4)

all little-endian. ``HCRC`` is CRC-16/CCITT-FALSE over the first 12 header bytes, so a
receiver rejects a false sync at once instead of waiting for a bogus length's worth of
bytes; ``PCRC`` is CRC-32 (ISO-HDLC, as zlib) over the payload. There is no byte stuffing:
the header CRC makes resynchronisation cheap without it, and stuffing would cost up to
2x on dense bitmaps.

References
----------
Klipper, ``docs/Protocol.md`` (message blocks, resynchronisation by discarding bytes).
R. N. Williams, "A painless guide to CRC error detection algorithms" (1993), for the
CRC parameter conventions (poly, init, reflection, xorout) quoted here.
"""

from __future__ import annotations

import binascii
import enum
import struct
import zlib
from dataclasses import dataclass, field

__all__ = [
    "SYNC",
    "HEADER_SIZE",
    "TRAILER_SIZE",
    "OVERHEAD",
    "MAX_PAYLOAD",
    "FLAG_ACK_REQUESTED",
    "FLAG_CONTROL",
    "KNOWN_FLAGS",
    "FrameKind",
    "Frame",
    "FrameError",
    "ParserStats",
    "FrameParser",
    "crc16_ccitt",
    "crc32",
    "encode_frame",
]

SYNC = b"\xa5\x5a"
"""The two sync bytes that open every frame."""

_HEADER = struct.Struct("<2sBBHHHH")  # sync, kind, flags, seq, ack, window, length
_HCRC = struct.Struct("<H")
_PCRC = struct.Struct("<I")

HEADER_SIZE = _HEADER.size + _HCRC.size  # 14
TRAILER_SIZE = _PCRC.size  # 4
OVERHEAD = HEADER_SIZE + TRAILER_SIZE  # 18 bytes per frame
MAX_PAYLOAD = 32768
"""Protocol-wide maximum payload length in bytes; a peer may declare a smaller one."""

FLAG_ACK_REQUESTED = 0x01
"""FLAGS bit 0: the receiver must answer with an ACK frame at once (keepalive, window probe)."""

FLAG_CONTROL = 0x02
"""FLAGS bit 1 (link version 2): the frame belongs to the control lane, whose SEQ, ACK and
WINDOW are a sequence space of their own (``docs/protocol.md`` 2.8)."""

KNOWN_FLAGS = FLAG_ACK_REQUESTED | FLAG_CONTROL
"""Every FLAGS bit the protocol defines (a version 1 receiver knows only ``FLAG_ACK_REQUESTED``)."""

_KNOWN_FLAGS = KNOWN_FLAGS


class FrameKind(enum.IntEnum):
    """Frame kinds (``KIND`` byte). Only ``DATA`` frames carry sequence numbers."""

    DATA = 0x00
    ACK = 0x01
    NAK = 0x02
    CONNECT = 0x03
    CONNECT_ACK = 0x04
    RESET = 0x05


_KINDS = frozenset(int(k) for k in FrameKind)


class FrameError(ValueError):
    """A frame that cannot be encoded (field out of range)."""


def crc16_ccitt(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, xorout 0.

    Check value: ``crc16_ccitt(b"123456789") == 0x29B1``.
    """
    return binascii.crc_hqx(data, crc)


def crc32(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-32/ISO-HDLC (zlib): poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF.

    Check value: ``crc32(b"123456789") == 0xCBF43926``. Pass the previous value as
    ``crc`` to continue a running CRC over several pieces.
    """
    return zlib.crc32(data, crc)


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded frame.

    Attributes
    ----------
    kind : FrameKind
        What the frame is (data, acknowledgement, ...).
    seq : int
        Sequence number of a DATA frame (mod 2**16); 0 in other kinds.
    ack : int
        Cumulative acknowledgement: the next DATA sequence number the sender expects.
    window : int
        Receive credit: DATA frames the sender can still accept beyond ``ack``.
    payload : bytes
        Frame payload (a message for DATA frames).
    flags : int
        FLAGS byte (``FLAG_ACK_REQUESTED``, ``FLAG_CONTROL``).
    """

    kind: FrameKind
    seq: int = 0
    ack: int = 0
    window: int = 0
    payload: bytes = b""
    flags: int = 0

    def encode(self) -> bytes:
        """The frame's bytes on the wire."""
        return encode_frame(self.kind, self.seq, self.ack, self.window, self.payload, self.flags)


def encode_frame(
    kind: int,
    seq: int = 0,
    ack: int = 0,
    window: int = 0,
    payload: bytes | bytearray | memoryview = b"",
    flags: int = 0,
) -> bytes:
    """Encode one frame.

    Raises
    ------
    FrameError
        If a field does not fit its width or the payload exceeds ``MAX_PAYLOAD``.
    """
    if kind not in _KINDS:
        raise FrameError(f"frame field 'kind': unknown kind {kind!r}")
    for name, value in (("seq", seq), ("ack", ack), ("window", window)):
        if not 0 <= value <= 0xFFFF:
            raise FrameError(f"frame field {name!r}: {value} does not fit in 16 bits")
    if not 0 <= flags <= 0xFF or flags & ~_KNOWN_FLAGS:
        raise FrameError(f"frame field 'flags': unknown bits in {flags:#x}")
    n = len(payload)
    if n > MAX_PAYLOAD:
        raise FrameError(f"frame field 'length': payload of {n} bytes exceeds {MAX_PAYLOAD}")
    header = _HEADER.pack(SYNC, kind, flags, seq, ack, window, n)
    return b"".join(
        (header, _HCRC.pack(binascii.crc_hqx(header, 0xFFFF)), payload, _PCRC.pack(zlib.crc32(payload)))
    )


@dataclass(slots=True)
class ParserStats:
    """Receive diagnostics of a :class:`FrameParser`.

    Attributes
    ----------
    frames : int
        Valid frames returned.
    bytes_discarded : int
        Bytes dropped while hunting for a valid frame (garbage, corrupt frames).
    header_errors : int
        Sync found but header CRC, kind, flags or length invalid.
    crc_errors : int
        Header valid but payload CRC-32 wrong.
    """

    frames: int = 0
    bytes_discarded: int = 0
    header_errors: int = 0
    crc_errors: int = 0


@dataclass
class FrameParser:
    """Incremental, resynchronising frame parser.

    ``feed`` accepts any bytes and returns the complete valid frames they finish. It never
    raises on garbage: on a bad header or CRC it discards one byte and scans for the next
    SYNC, so a valid frame following garbage or a corrupt frame is still recovered. After
    ``feed`` returns, the buffer holds less than one maximal frame.

    Parameters
    ----------
    max_payload : int
        Largest payload accepted; longer declared lengths count as header errors.
    flags : int
        FLAGS bits accepted; a header with any other bit set is a header error (a link
        speaking version 1 passes ``FLAG_ACK_REQUESTED`` only, as a version 1 device does).
    """

    max_payload: int = MAX_PAYLOAD
    stats: ParserStats = field(default_factory=ParserStats)
    flags: int = KNOWN_FLAGS

    def __post_init__(self) -> None:
        if not 0 <= self.max_payload <= MAX_PAYLOAD:
            raise ValueError(f"max_payload: {self.max_payload} not in 0..{MAX_PAYLOAD}")
        if self.flags & ~KNOWN_FLAGS:
            raise ValueError(f"flags: {self.flags:#x} has bits the protocol does not define")
        self._buf = bytearray()

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Consume ``data``; return the frames completed by it, in order."""
        buf = self._buf
        buf += data
        frames: list[Frame] = []
        pos = 0
        end = len(buf)
        stats = self.stats
        unknown_flags = ~self.flags & 0xFF
        view = memoryview(buf)
        try:
            while True:
                start = buf.find(SYNC, pos)
                if start < 0:
                    # Keep a trailing first sync byte: it may begin the next frame.
                    keep = 1 if end > pos and buf[end - 1] == SYNC[0] else 0
                    stats.bytes_discarded += end - pos - keep
                    pos = end - keep
                    break
                stats.bytes_discarded += start - pos
                pos = start
                if end - pos < HEADER_SIZE:
                    break
                _, kind, flags, seq, ack, window, length = _HEADER.unpack_from(buf, pos)
                (hcrc,) = _HCRC.unpack_from(buf, pos + _HEADER.size)
                if (
                    binascii.crc_hqx(view[pos : pos + _HEADER.size], 0xFFFF) != hcrc
                    or kind not in _KINDS
                    or flags & unknown_flags
                    or length > self.max_payload
                ):
                    stats.header_errors += 1
                    stats.bytes_discarded += 1
                    pos += 1
                    continue
                total = HEADER_SIZE + length + TRAILER_SIZE
                if end - pos < total:
                    break
                p0 = pos + HEADER_SIZE
                (pcrc,) = _PCRC.unpack_from(buf, p0 + length)
                if zlib.crc32(view[p0 : p0 + length]) != pcrc:
                    stats.crc_errors += 1
                    stats.bytes_discarded += 1
                    pos += 1
                    continue
                frames.append(Frame(FrameKind(kind), seq, ack, window, bytes(view[p0 : p0 + length]), flags))
                stats.frames += 1
                pos += total
        finally:
            view.release()
        del buf[:pos]
        return frames

    def reset(self) -> None:
        """Drop any partial frame (e.g. after reopening the transport)."""
        self._buf.clear()
