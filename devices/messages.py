"""Protocol messages: one dataclass per message type, with exact little-endian encodings.

Layouts are specified in ``docs/protocol.md`` (section 3). A message is the payload of one
DATA frame: a type byte, then the body. Each field of each dataclass declares its wire
encoding with :func:`wire`, so the layout is written once and both directions use it.

``decode_message(payload)`` dispatches on the type byte; malformed payloads raise
:class:`ProtocolError` naming the message type, the field and the byte offset.
"""

from __future__ import annotations

import dataclasses
import enum
import struct
from dataclasses import dataclass, field
from typing import Any, ClassVar

__all__ = [
    "PROTOCOL_VERSION",
    "ProtocolError",
    "ErrorCode",
    "DeviceState",
    "Condition",
    "JobState",
    "Compression",
    "Message",
    "InkSlot",
    "PassProgress",
    "Identify",
    "IdentifyReply",
    "StatusQuery",
    "StatusReply",
    "StatusEvent",
    "JobBegin",
    "PassBegin",
    "Band",
    "PassEnd",
    "JobEnd",
    "Abort",
    "Resume",
    "JobQuery",
    "JobStateReply",
    "JobDone",
    "JobFailed",
    "ErrorReply",
    "MESSAGE_TYPES",
    "CONTROL_TYPES",
    "decode_message",
    "encode_message",
]

PROTOCOL_VERSION = 1


class ErrorCode(enum.IntEnum):
    """Error codes carried by ERROR, JOB_FAILED, JOB_STATE and STATUS (table 3.14)."""

    OK = 0
    MALFORMED = 1
    UNKNOWN_TYPE = 2
    UNSUPPORTED_VERSION = 3
    BAD_STATE = 4
    BUSY = 5
    UNKNOWN_JOB = 6
    UNKNOWN_INK = 7
    TOO_WIDE = 8
    BAD_RESOLUTION = 9
    BAD_PASS = 10
    BAD_BAND = 11
    UNSUPPORTED_COMPRESSION = 12
    DECOMPRESSION_FAILED = 13
    PASS_CRC_MISMATCH = 14
    JOB_CRC_MISMATCH = 15
    INCOMPLETE = 16
    PAPER_OUT = 17
    RIBBON_OUT = 18
    JAM = 19
    COVER_OPEN = 20
    ABORTED = 21
    JOB_LOST = 22
    INTERNAL = 23


class DeviceState(enum.IntEnum):
    """STATUS ``state``."""

    IDLE = 0
    PRINTING = 1
    PAUSED = 2
    ERROR = 3


class Condition(enum.IntFlag):
    """STATUS ``conditions`` bits."""

    NONE = 0
    PAPER_OUT = 0x01
    RIBBON_OUT = 0x02
    RIBBON_LOW = 0x04
    JAM = 0x08
    COVER_OPEN = 0x10


class JobState(enum.IntEnum):
    """JOB_STATE ``state``."""

    UNKNOWN = 0
    RECEIVING = 1
    PAUSED = 2
    DONE = 3
    FAILED = 4


class Compression(enum.IntEnum):
    """BAND ``compression``."""

    NONE = 0
    PACKBITS = 1


class ProtocolError(ValueError):
    """A payload that does not decode (or a message that cannot be encoded).

    Attributes
    ----------
    message_type : str
        Name of the message type (or ``"message"`` when the type byte itself is bad).
    field : str
        Field being read (dotted path into lists, e.g. ``"inks[2].name"``).
    offset : int
        Byte offset in the payload (the type byte is offset 0).
    code : ErrorCode
        What a device should answer: ``MALFORMED`` or ``UNKNOWN_TYPE``.
    request_type : int
        The payload's type byte (for ERROR's ``request_type``), 0 for an empty payload.
    """

    def __init__(self, message_type: str, field: str, offset: int, problem: str,
                 code: ErrorCode = ErrorCode.MALFORMED, request_type: int = 0) -> None:
        self.message_type = message_type
        self.field = field
        self.offset = offset
        self.code = code
        self.request_type = request_type
        self.problem = problem
        super().__init__(f"{message_type}: field {field!r} at byte offset {offset}: {problem}")


# --- field codecs -------------------------------------------------------------------------


class _Reader:
    __slots__ = ("buf", "pos", "mtype")

    def __init__(self, buf: bytes, pos: int, mtype: str) -> None:
        self.buf = buf
        self.pos = pos
        self.mtype = mtype

    def take(self, n: int, name: str) -> bytes:
        if self.pos + n > len(self.buf):
            raise ProtocolError(self.mtype, name, self.pos,
                                f"needs {n} bytes, only {len(self.buf) - self.pos} remain")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def fail(self, name: str, offset: int, problem: str) -> ProtocolError:
        return ProtocolError(self.mtype, name, offset, problem)


class _UInt:
    def __init__(self, size: int) -> None:
        self.size = size
        self.fmt = struct.Struct("<" + {1: "B", 2: "H", 4: "I", 8: "Q"}[size])
        self.max = (1 << (8 * size)) - 1

    def encode(self, value: Any, name: str, out: bytearray) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= self.max:
            raise ProtocolError("encode", name, len(out), f"{value!r} is not an integer in 0..{self.max}")
        out += self.fmt.pack(value)

    def decode(self, r: _Reader, name: str) -> Any:
        return self.fmt.unpack(r.take(self.size, name))[0]


class _Enum(_UInt):
    def __init__(self, enum_type: type[enum.IntEnum] | type[enum.IntFlag], size: int) -> None:
        super().__init__(size)
        self.enum_type = enum_type
        self.is_flag = issubclass(enum_type, enum.IntFlag)
        self.all_bits = 0
        if self.is_flag:
            for member in enum_type:
                self.all_bits |= int(member)

    def encode(self, value: Any, name: str, out: bytearray) -> None:
        super().encode(int(value), name, out)

    def decode(self, r: _Reader, name: str) -> Any:
        at = r.pos
        raw = super().decode(r, name)
        if self.is_flag:
            if raw & ~self.all_bits:
                raise r.fail(name, at, f"unknown {self.enum_type.__name__} bits {raw & ~self.all_bits:#x}")
            return self.enum_type(raw)
        try:
            return self.enum_type(raw)
        except ValueError:
            raise r.fail(name, at, f"{raw} is not a {self.enum_type.__name__}") from None


class _Str:
    def encode(self, value: Any, name: str, out: bytearray) -> None:
        if not isinstance(value, str):
            raise ProtocolError("encode", name, len(out), f"{value!r} is not a str")
        data = value.encode("utf-8")
        if len(data) > 255:
            raise ProtocolError("encode", name, len(out), f"{len(data)} UTF-8 bytes exceed 255")
        out.append(len(data))
        out += data

    def decode(self, r: _Reader, name: str) -> Any:
        (n,) = r.take(1, name)
        at = r.pos
        data = r.take(n, name)
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise r.fail(name, at + exc.start, "invalid UTF-8") from None


class _Rest:
    """Bytes to the end of the payload (BAND data)."""

    def encode(self, value: Any, name: str, out: bytearray) -> None:
        if not isinstance(value, (bytes, bytearray, memoryview)):
            raise ProtocolError("encode", name, len(out), f"{type(value).__name__} is not bytes")
        out += value

    def decode(self, r: _Reader, name: str) -> Any:
        return r.take(len(r.buf) - r.pos, name)


class _List:
    def __init__(self, element: Any) -> None:
        self.element = element

    def encode(self, value: Any, name: str, out: bytearray) -> None:
        items = tuple(value)
        if len(items) > 255:
            raise ProtocolError("encode", name, len(out), f"{len(items)} elements exceed 255")
        out.append(len(items))
        for i, item in enumerate(items):
            self.element.encode(item, f"{name}[{i}]", out)

    def decode(self, r: _Reader, name: str) -> Any:
        (n,) = r.take(1, name)
        return tuple(self.element.decode(r, f"{name}[{i}]") for i in range(n))


class _Record:
    """A nested record (dataclass with wire fields), e.g. one ink slot."""

    def __init__(self, record_type: type) -> None:
        self.record_type = record_type

    def encode(self, value: Any, name: str, out: bytearray) -> None:
        if not isinstance(value, self.record_type):
            raise ProtocolError("encode", name, len(out), f"{value!r} is not a {self.record_type.__name__}")
        for fname, codec in _wire_fields(self.record_type):
            codec.encode(getattr(value, fname), f"{name}.{fname}", out)

    def decode(self, r: _Reader, name: str) -> Any:
        return self.record_type(**{f: c.decode(r, f"{name}.{f}") for f, c in _wire_fields(self.record_type)})


class _Level(_UInt):
    """An ink level: 0..100 percent, or 255 for unknown."""

    def __init__(self) -> None:
        super().__init__(1)

    def encode(self, value: Any, name: str, out: bytearray) -> None:
        if isinstance(value, int) and 100 < value < 255:
            raise ProtocolError("encode", name, len(out), f"level {value} not in 0..100 or 255")
        super().encode(value, name, out)

    def decode(self, r: _Reader, name: str) -> Any:
        at = r.pos
        value = super().decode(r, name)
        if 100 < value < 255:
            raise r.fail(name, at, f"level {value} not in 0..100 or 255")
        return value


U8, U16, U32, U64 = _UInt(1), _UInt(2), _UInt(4), _UInt(8)
STR = _Str()


def wire(codec: Any, default: Any = dataclasses.MISSING) -> Any:
    """Declare a dataclass field with its wire codec."""
    if default is dataclasses.MISSING:
        return field(metadata={"wire": codec})
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable default")
    return field(default=default, metadata={"wire": codec})


_WIRE_CACHE: dict[type, tuple[tuple[str, Any], ...]] = {}


def _wire_fields(cls: type) -> tuple[tuple[str, Any], ...]:
    cached = _WIRE_CACHE.get(cls)
    if cached is None:
        cached = tuple((f.name, f.metadata["wire"]) for f in dataclasses.fields(cls) if "wire" in f.metadata)
        _WIRE_CACHE[cls] = cached
    return cached


# --- messages --------------------------------------------------------------------------------

MESSAGE_TYPES: dict[int, type["Message"]] = {}
"""Type byte -> message class."""


class Message:
    """Base of all messages. Subclasses are dataclasses with a ``TYPE`` byte."""

    TYPE: ClassVar[int]
    NAME: ClassVar[str]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "TYPE" in cls.__dict__:
            if cls.TYPE in MESSAGE_TYPES:
                raise TypeError(f"message type {cls.TYPE:#04x} registered twice")
            MESSAGE_TYPES[cls.TYPE] = cls

    def encode(self) -> bytes:
        """The message as a DATA frame payload (type byte, then body)."""
        out = bytearray((self.TYPE,))
        try:
            for name, codec in _wire_fields(type(self)):
                codec.encode(getattr(self, name), name, out)
        except ProtocolError as exc:
            raise ProtocolError(self.NAME, exc.field, exc.offset, exc.problem) from None
        return bytes(out)

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> "Message":
        """Decode a payload; on :class:`Message` itself, dispatch on the type byte."""
        payload = bytes(payload)
        if not payload:
            raise ProtocolError("message", "type", 0, "empty payload")
        mcls = MESSAGE_TYPES.get(payload[0])
        if mcls is None:
            raise ProtocolError("message", "type", 0, f"unknown message type {payload[0]:#04x}",
                                code=ErrorCode.UNKNOWN_TYPE, request_type=payload[0])
        if cls is not Message and mcls is not cls:
            raise ProtocolError(cls.NAME, "type", 0, f"type byte {payload[0]:#04x} is {mcls.NAME}",
                                request_type=payload[0])
        r = _Reader(payload, 1, mcls.NAME)
        try:
            values = {name: codec.decode(r, name) for name, codec in _wire_fields(mcls)}
            if r.pos != len(payload):
                raise ProtocolError(mcls.NAME, "end", r.pos, f"{len(payload) - r.pos} unexpected trailing bytes")
        except ProtocolError as exc:
            exc.request_type = payload[0]
            raise
        return mcls(**values)


def decode_message(payload: bytes | bytearray | memoryview) -> Message:
    """Decode one DATA payload into its message; raises :class:`ProtocolError`."""
    return Message.decode(payload)


def encode_message(message: Message) -> bytes:
    """``message.encode()``, for symmetry with :func:`decode_message`."""
    return message.encode()


@dataclass(frozen=True)
class InkSlot:
    """A physical ink loaded in the printer: its name and fill level in percent (255: unknown)."""

    name: str = wire(STR)
    level: int = wire(_Level(), 255)


@dataclass(frozen=True)
class PassProgress:
    """JOB_STATE per pass: rows received contiguously from row 0, and whether PASS_END verified."""

    rows: int = wire(U32, 0)
    ended: int = wire(U8, 0)


# host -> device


@dataclass(frozen=True)
class Identify(Message):
    """IDENTIFY (0x01): ask the device who it is."""

    TYPE: ClassVar[int] = 0x01
    NAME: ClassVar[str] = "IDENTIFY"
    protocol_version: int = wire(U16, PROTOCOL_VERSION)


@dataclass(frozen=True)
class StatusQuery(Message):
    """STATUS_QUERY (0x02): ask for a STATUS_REPLY."""

    TYPE: ClassVar[int] = 0x02
    NAME: ClassVar[str] = "STATUS_QUERY"


@dataclass(frozen=True)
class JobBegin(Message):
    """JOB_BEGIN (0x03): a job of ``len(passes)`` passes of ``width`` x ``height`` dots."""

    TYPE: ClassVar[int] = 0x03
    NAME: ClassVar[str] = "JOB_BEGIN"
    job_id: int = wire(U32)
    width: int = wire(U32)
    height: int = wire(U32)
    dpi_x: int = wire(U16)
    dpi_y: int = wire(U16)
    passes: tuple[str, ...] = wire(_List(STR))

    def __post_init__(self) -> None:
        object.__setattr__(self, "passes", tuple(self.passes))


@dataclass(frozen=True)
class PassBegin(Message):
    """PASS_BEGIN (0x04): pass ``pass_index`` of ink ``ink`` follows."""

    TYPE: ClassVar[int] = 0x04
    NAME: ClassVar[str] = "PASS_BEGIN"
    job_id: int = wire(U32)
    pass_index: int = wire(U8)
    ink: str = wire(STR)


@dataclass(frozen=True)
class Band(Message):
    """BAND (0x05): ``row_count`` rows from ``first_row``, packed MSB first, maybe PackBits."""

    TYPE: ClassVar[int] = 0x05
    NAME: ClassVar[str] = "BAND"
    job_id: int = wire(U32)
    pass_index: int = wire(U8)
    first_row: int = wire(U32)
    row_count: int = wire(U16)
    compression: Compression = wire(_Enum(Compression, 1), Compression.NONE)
    data: bytes = wire(_Rest(), b"")

    def rows_data(self, width: int) -> bytes:
        """The band's uncompressed packed rows, checked to be ``row_count * ceil(width/8)`` bytes.

        Raises
        ------
        ProtocolError
            If the data does not decompress or has the wrong length (``data`` field).
        """
        from . import packbits  # local: messages stay importable without numpy users paying for it

        expected = self.row_count * ((width + 7) // 8)
        if self.compression == Compression.PACKBITS:
            try:
                return packbits.decode(self.data, expected_size=expected)
            except packbits.PackBitsError as exc:
                raise ProtocolError(self.NAME, "data", 13, f"PackBits data (offset 13 + inner offset): {exc}") from None
        if len(self.data) != expected:
            raise ProtocolError(self.NAME, "data", 13, f"{len(self.data)} bytes, expected {expected}")
        return bytes(self.data)


@dataclass(frozen=True)
class PassEnd(Message):
    """PASS_END (0x06): the pass had ``rows`` rows whose packed bytes have CRC-32 ``crc32``."""

    TYPE: ClassVar[int] = 0x06
    NAME: ClassVar[str] = "PASS_END"
    job_id: int = wire(U32)
    pass_index: int = wire(U8)
    rows: int = wire(U32)
    crc32: int = wire(U32)


@dataclass(frozen=True)
class JobEnd(Message):
    """JOB_END (0x07): all ``pass_count`` passes sent; CRC-32 over all of them in order."""

    TYPE: ClassVar[int] = 0x07
    NAME: ClassVar[str] = "JOB_END"
    job_id: int = wire(U32)
    pass_count: int = wire(U8)
    crc32: int = wire(U32)


@dataclass(frozen=True)
class Abort(Message):
    """ABORT (0x08): stop job ``job_id`` now."""

    TYPE: ClassVar[int] = 0x08
    NAME: ClassVar[str] = "ABORT"
    job_id: int = wire(U32)
    reason: ErrorCode = wire(_Enum(ErrorCode, 2), ErrorCode.ABORTED)


@dataclass(frozen=True)
class Resume(Message):
    """RESUME (0x09): continue a paused job."""

    TYPE: ClassVar[int] = 0x09
    NAME: ClassVar[str] = "RESUME"
    job_id: int = wire(U32)


@dataclass(frozen=True)
class JobQuery(Message):
    """JOB_QUERY (0x0A): where does job ``job_id`` stand?"""

    TYPE: ClassVar[int] = 0x0A
    NAME: ClassVar[str] = "JOB_QUERY"
    job_id: int = wire(U32)


# device -> host


@dataclass(frozen=True)
class IdentifyReply(Message):
    """IDENTIFY_REPLY (0x81): the device's identity, resolution, inks and link limits."""

    TYPE: ClassVar[int] = 0x81
    NAME: ClassVar[str] = "IDENTIFY_REPLY"
    protocol_version: int = wire(U16)
    model: str = wire(STR)
    serial: str = wire(STR)
    firmware: str = wire(STR)
    dpi_x: int = wire(U16)
    dpi_y: int = wire(U16)
    max_width: int = wire(U32)
    rx_window: int = wire(U16)
    max_payload: int = wire(U16)
    inks: tuple[InkSlot, ...] = wire(_List(_Record(InkSlot)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "inks", tuple(self.inks))

    @property
    def max_payload_bytes(self) -> int:
        """``max_payload`` with the encoding of 32768 as 0 undone."""
        return self.max_payload or 32768


@dataclass(frozen=True)
class _StatusBody(Message):
    state: DeviceState = wire(_Enum(DeviceState, 1), DeviceState.IDLE)
    job_id: int = wire(U32, 0)
    pass_index: int = wire(U8, 0)
    pass_count: int = wire(U8, 0)
    conditions: Condition = wire(_Enum(Condition, 2), Condition.NONE)
    error: ErrorCode = wire(_Enum(ErrorCode, 2), ErrorCode.OK)


@dataclass(frozen=True)
class StatusReply(_StatusBody):
    """STATUS_REPLY (0x82): answer to STATUS_QUERY or RESUME."""

    TYPE: ClassVar[int] = 0x82
    NAME: ClassVar[str] = "STATUS_REPLY"


@dataclass(frozen=True)
class StatusEvent(_StatusBody):
    """STATUS_EVENT (0x83): unsolicited, on every change of state or conditions."""

    TYPE: ClassVar[int] = 0x83
    NAME: ClassVar[str] = "STATUS_EVENT"


@dataclass(frozen=True)
class JobStateReply(Message):
    """JOB_STATE (0x84): a job's state and per-pass progress."""

    TYPE: ClassVar[int] = 0x84
    NAME: ClassVar[str] = "JOB_STATE"
    job_id: int = wire(U32)
    state: JobState = wire(_Enum(JobState, 1))
    error: ErrorCode = wire(_Enum(ErrorCode, 2), ErrorCode.OK)
    passes: tuple[PassProgress, ...] = wire(_List(_Record(PassProgress)), ())

    def __post_init__(self) -> None:
        object.__setattr__(self, "passes", tuple(self.passes))


@dataclass(frozen=True)
class JobDone(Message):
    """JOB_DONE (0x85): the job printed; totals the device received."""

    TYPE: ClassVar[int] = 0x85
    NAME: ClassVar[str] = "JOB_DONE"
    job_id: int = wire(U32)
    pass_count: int = wire(U8)
    rows: int = wire(U32)
    byte_count: int = wire(U64)
    crc32: int = wire(U32)


@dataclass(frozen=True)
class JobFailed(Message):
    """JOB_FAILED (0x86): the job ended with ``error`` at ``pass_index``/``row``; totals received."""

    TYPE: ClassVar[int] = 0x86
    NAME: ClassVar[str] = "JOB_FAILED"
    job_id: int = wire(U32)
    error: ErrorCode = wire(_Enum(ErrorCode, 2))
    pass_index: int = wire(U8, 0)
    row: int = wire(U32, 0)
    pass_count: int = wire(U8, 0)
    rows: int = wire(U32, 0)
    byte_count: int = wire(U64, 0)
    detail: str = wire(STR, "")


@dataclass(frozen=True)
class ErrorReply(Message):
    """ERROR (0x8F): a request of type ``request_type`` could not be served."""

    TYPE: ClassVar[int] = 0x8F
    NAME: ClassVar[str] = "ERROR"
    error: ErrorCode = wire(_Enum(ErrorCode, 2))
    request_type: int = wire(U8)
    detail: str = wire(STR, "")


CONTROL_TYPES: frozenset[int] = frozenset({Abort.TYPE, Resume.TYPE, StatusQuery.TYPE})
"""Message types a host sends on the control lane of a version 2 link (protocol.md 2.8):
they overtake queued bands. The device answers each on the lane it came on. ``JOB_QUERY``
stays on the data lane: its answer must count every band sent before it."""

