"""The IPP/1.1 and IPP/2.x message encoding (RFC 8010 section 3), both directions.

A message is a version, an operation id (request) or status code (response), a request id,
attribute groups, and the data that follows them (the document)::

    version-number      2 bytes  (major, minor)
    operation-id/status 2 bytes
    request-id          4 bytes
    { begin-attribute-group-tag 1 byte
      { value-tag 1 byte, name-length 2 bytes, name, value-length 2 bytes, value } ... } ...
    end-of-attributes-tag (0x03)
    data

An attribute's further values repeat the value-tag with a zero name-length; a collection
value is ``begCollection``, then ``memberAttrName`` + value(s) per member, then
``endCollection`` (RFC 8010 section 3.1.6). Out-of-band values (``unsupported``,
``unknown``, ``no-value``, ...) have an empty value.

The well-kept Python IPP packages on PyPI (pyipp, aioipp) are clients: they encode requests
and decode responses for the attributes they know. A printer has to decode any request,
including collections and malformed ones, and say where it is wrong; so this is ours.

:func:`decode` refuses anything that does not follow the grammar with :class:`IppError`
naming the byte offset; it never reads past the end and never allocates more than the input.

References
----------
RFC 8010, Internet Printing Protocol/1.1: Encoding and Transport (2017).
RFC 8011, Internet Printing Protocol/1.1: Model and Semantics (2017).
"""

from __future__ import annotations

import datetime as _dt
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

__all__ = ["IppError", "Tag", "Attribute", "Group", "Message", "decode", "encode",
           "OUT_OF_BAND", "STRING_TAGS", "MAX_NESTING"]


class IppError(ValueError):
    """A message that does not follow RFC 8010; :attr:`offset` is the byte it went wrong at."""

    def __init__(self, offset: int, message: str) -> None:
        super().__init__(f"byte {offset}: {message}")
        self.offset = offset


class Tag:
    """Delimiter and value tags (RFC 8010 section 3.5, IANA IPP registry)."""

    # delimiters
    OPERATION = 0x01
    JOB = 0x02
    END = 0x03
    PRINTER = 0x04
    UNSUPPORTED_GROUP = 0x05
    SUBSCRIPTION = 0x06
    EVENT_NOTIFICATION = 0x07
    RESOURCE = 0x08
    DOCUMENT = 0x09
    SYSTEM = 0x0A
    # out-of-band values
    UNSUPPORTED = 0x10
    DEFAULT = 0x11
    UNKNOWN = 0x12
    NO_VALUE = 0x13
    NOT_SETTABLE = 0x15
    DELETE_ATTRIBUTE = 0x16
    ADMIN_DEFINE = 0x17
    # integer values
    INTEGER = 0x21
    BOOLEAN = 0x22
    ENUM = 0x23
    # octet-string values
    OCTET_STRING = 0x30
    DATE_TIME = 0x31
    RESOLUTION = 0x32
    RANGE = 0x33
    BEG_COLLECTION = 0x34
    TEXT_LANG = 0x35
    NAME_LANG = 0x36
    END_COLLECTION = 0x37
    # character-string values
    TEXT = 0x41
    NAME = 0x42
    KEYWORD = 0x44
    URI = 0x45
    URI_SCHEME = 0x46
    CHARSET = 0x47
    LANGUAGE = 0x48
    MIME_TYPE = 0x49
    MEMBER_NAME = 0x4A
    EXTENSION = 0x7F


#: Value tags whose value is empty.
OUT_OF_BAND = frozenset(range(0x10, 0x20))
#: Value tags held as Python ``str``.
STRING_TAGS = frozenset({Tag.TEXT, Tag.NAME, Tag.KEYWORD, Tag.URI, Tag.URI_SCHEME, Tag.CHARSET,
                         Tag.LANGUAGE, Tag.MIME_TYPE, Tag.MEMBER_NAME, 0x40, 0x43})
#: Collections nested deeper than this are refused (a bound on recursion, not a protocol rule).
MAX_NESTING = 16

_U16 = struct.Struct(">H")
_HEAD = struct.Struct(">BBHi")
_RES = struct.Struct(">iiB")
_RANGE = struct.Struct(">ii")
_DATE = struct.Struct(">HBBBBBBcBB")


@dataclass
class Attribute:
    """One attribute: ``name``, the value tag of its values (one tag; IPP allows mixing, as
    for ``integer | rangeOfInteger``, then :attr:`tags` holds one per value) and its values.

    Python types of the values, by tag: integer and enum ``int``; boolean ``bool``; the
    character-string tags ``str``; octetString ``bytes``; dateTime an aware
    :class:`datetime.datetime`; resolution ``(x, y, units)`` (units 3 = dpi, 4 = dpcm);
    rangeOfInteger ``(lower, upper)``; textWithLanguage/nameWithLanguage ``(language, text)``;
    collection a ``list`` of member :class:`Attribute`; out-of-band ``None``.
    """

    name: str
    tag: int
    values: list[Any] = field(default_factory=list)
    tags: list[int] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.values, list):
            self.values = [self.values]

    @property
    def value(self) -> Any:
        """The first value (most attributes have one)."""
        return self.values[0] if self.values else None

    def tag_of(self, i: int) -> int:
        return self.tags[i] if self.tags is not None else self.tag

    def member(self, name: str, i: int = 0) -> "Attribute | None":
        """Member ``name`` of the ``i``-th collection value."""
        for m in self.values[i]:
            if m.name == name:
                return m
        return None


@dataclass
class Group:
    """An attribute group: its delimiter tag and attributes in order."""

    tag: int
    attributes: list[Attribute] = field(default_factory=list)

    def get(self, name: str) -> Attribute | None:
        for a in self.attributes:
            if a.name == name:
                return a
        return None

    def add(self, name: str, tag: int, values: Any) -> Attribute:
        a = Attribute(name, tag, values if isinstance(values, list) else [values])
        self.attributes.append(a)
        return a

    def __iter__(self) -> Iterator[Attribute]:
        return iter(self.attributes)


@dataclass
class Message:
    """An IPP request or response."""

    version: tuple[int, int] = (2, 0)
    code: int = 0
    request_id: int = 1
    groups: list[Group] = field(default_factory=list)
    data: bytes = b""

    def group(self, tag: int) -> Group | None:
        """The first group with ``tag``."""
        for g in self.groups:
            if g.tag == tag:
                return g
        return None

    def new_group(self, tag: int) -> Group:
        g = Group(tag)
        self.groups.append(g)
        return g


# --------------------------------------------------------------------------- decoding
class _Reader:
    def __init__(self, data: bytes | memoryview) -> None:
        self.data = memoryview(data)
        self.pos = 0

    def take(self, n: int, what: str) -> memoryview:
        if self.pos + n > len(self.data):
            raise IppError(self.pos, f"the message ends inside {what} ({n} bytes wanted, "
                                     f"{len(self.data) - self.pos} left)")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def byte(self, what: str) -> int:
        return self.take(1, what)[0]

    def u16(self, what: str) -> int:
        return _U16.unpack(self.take(2, what))[0]


def _text(raw: memoryview, at: int, what: str) -> str:
    try:
        return bytes(raw).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise IppError(at + exc.start, f"{what} is not UTF-8") from None


def _value(tag: int, raw: memoryview, at: int, name: str) -> Any:
    n = len(raw)
    if tag in OUT_OF_BAND:
        return None
    if tag in (Tag.INTEGER, Tag.ENUM):
        if n != 4:
            raise IppError(at, f"{name}: an integer value is 4 bytes, not {n}")
        return struct.unpack(">i", raw)[0]
    if tag == Tag.BOOLEAN:
        if n != 1 or raw[0] > 1:
            raise IppError(at, f"{name}: a boolean value is one byte 0 or 1")
        return bool(raw[0])
    if tag == Tag.DATE_TIME:
        if n != 11:
            raise IppError(at, f"{name}: a dateTime value is 11 bytes, not {n}")
        year, month, day, hour, minute, sec, _ds, sign, oh, om = _DATE.unpack(raw)
        if sign not in (b"+", b"-") or oh > 14 or om > 59:
            raise IppError(at, f"{name}: a bad dateTime UTC offset")
        offset = _dt.timedelta(hours=oh, minutes=om) * (1 if sign == b"+" else -1)
        try:
            return _dt.datetime(year, month, day, hour, minute, min(sec, 59), tzinfo=_dt.timezone(offset))
        except ValueError as exc:
            raise IppError(at, f"{name}: a bad dateTime ({exc})") from None
    if tag == Tag.RESOLUTION:
        if n != 9:
            raise IppError(at, f"{name}: a resolution value is 9 bytes, not {n}")
        return _RES.unpack(raw)
    if tag == Tag.RANGE:
        if n != 8:
            raise IppError(at, f"{name}: a rangeOfInteger value is 8 bytes, not {n}")
        return _RANGE.unpack(raw)
    if tag in (Tag.TEXT_LANG, Tag.NAME_LANG):
        r = _Reader(raw)
        lang = _text(r.take(r.u16("a language length"), "the language"), at + 2, name)
        text = _text(r.take(r.u16("a text length"), "the text"), at + r.pos, name)
        if r.pos != n:
            raise IppError(at + r.pos, f"{name}: bytes after the text of a text/nameWithLanguage value")
        return (lang, text)
    if tag in STRING_TAGS:
        return _text(raw, at, name)
    return bytes(raw)  # octetString and tags this module does not know: kept as bytes


def _read_collection(r: _Reader, depth: int, owner: str) -> list[Attribute]:
    if depth > MAX_NESTING:
        raise IppError(r.pos, f"{owner}: collections nested deeper than {MAX_NESTING}")
    members: list[Attribute] = []
    current: Attribute | None = None
    while True:
        at = r.pos
        tag = r.byte("a collection")
        name_len = r.u16("a name length")
        if name_len:
            raise IppError(at + 1, f"{owner}: a collection member has a name-length of {name_len} (must be 0)")
        value_at = r.pos + 2
        raw = r.take(r.u16("a value length"), "a value")
        if tag == Tag.END_COLLECTION:
            if len(raw):
                raise IppError(value_at, f"{owner}: endCollection with a value")
            return members
        if tag == Tag.MEMBER_NAME:
            current = Attribute(_text(raw, value_at, "a member name"), 0, [])
            if not current.name:
                raise IppError(value_at, f"{owner}: an empty member name")
            members.append(current)
            continue
        if tag <= Tag.SYSTEM:
            raise IppError(at, f"{owner}: a delimiter tag 0x{tag:02x} inside a collection")
        if current is None:
            raise IppError(at, f"{owner}: a collection value before any memberAttrName")
        _append(current, tag, _collection_or_value(r, tag, raw, value_at, current.name, depth))


def _collection_or_value(r: _Reader, tag: int, raw: memoryview, at: int, name: str, depth: int) -> Any:
    if tag == Tag.BEG_COLLECTION:
        return _read_collection(r, depth + 1, name)
    if tag == Tag.EXTENSION:
        raise IppError(at - 3, f"{name}: extension value tag 0x7f is not supported")
    return _value(tag, raw, at, name)


def _append(attr: Attribute, tag: int, value: Any) -> None:
    if not attr.values and attr.tags is None:
        attr.tag = tag
    elif tag != attr.tag or attr.tags is not None:
        if attr.tags is None:
            attr.tags = [attr.tag] * len(attr.values)
        attr.tags.append(tag)
    attr.values.append(value)


def decode(data: bytes | memoryview, *, max_attributes: int = 10_000) -> Message:
    """The :class:`Message` in ``data`` (its document is the bytes after the attributes).

    Raises
    ------
    IppError
        With the byte offset where the message stops following RFC 8010 (truncated, a
        length past the end, a value of the wrong size, a value before any group, an
        additional value before any attribute, bad UTF-8, too many attributes).
    """
    r = _Reader(data)
    major, minor, code, request_id = _HEAD.unpack(r.take(8, "the message header"))
    msg = Message((major, minor), code, request_id)
    group: Group | None = None
    attr: Attribute | None = None
    count = 0
    while True:
        at = r.pos
        tag = r.byte("the attributes (no end-of-attributes-tag)")
        if tag == Tag.END:
            break
        if tag <= 0x0F:
            group = msg.new_group(tag)
            attr = None
            continue
        if group is None:
            raise IppError(at, f"value tag 0x{tag:02x} before any attribute group")
        name_len = r.u16("a name length")
        name_raw = r.take(name_len, "an attribute name")
        value_at = r.pos + 2
        raw = r.take(r.u16("a value length"), "a value")
        if tag in (Tag.END_COLLECTION, Tag.MEMBER_NAME):
            raise IppError(at, f"value tag 0x{tag:02x} outside a collection")
        if name_len:
            count += 1
            if count > max_attributes:
                raise IppError(at, f"more than {max_attributes} attributes")
            attr = Attribute(_text(name_raw, at + 3, "an attribute name"), tag, [])
            group.attributes.append(attr)
        elif attr is None:
            raise IppError(at, "an additional value (name-length 0) before any attribute")
        _append(attr, tag, _collection_or_value(r, tag, raw, value_at, attr.name, 0))
    msg.data = bytes(r.data[r.pos:])
    return msg


# --------------------------------------------------------------------------- encoding
def _bytes(tag: int, value: Any) -> bytes:
    if tag in OUT_OF_BAND:
        return b""
    if tag in (Tag.INTEGER, Tag.ENUM):
        return struct.pack(">i", int(value))
    if tag == Tag.BOOLEAN:
        return b"\x01" if value else b"\x00"
    if tag == Tag.DATE_TIME:
        d: _dt.datetime = value
        if d.tzinfo is None:
            d = d.replace(tzinfo=_dt.timezone.utc)
        off = d.utcoffset() or _dt.timedelta(0)
        minutes = int(abs(off.total_seconds()) // 60)
        return _DATE.pack(d.year, d.month, d.day, d.hour, d.minute, d.second, d.microsecond // 100000,
                          b"+" if off >= _dt.timedelta(0) else b"-", minutes // 60, minutes % 60)
    if tag == Tag.RESOLUTION:
        return _RES.pack(*value)
    if tag == Tag.RANGE:
        return _RANGE.pack(*value)
    if tag in (Tag.TEXT_LANG, Tag.NAME_LANG):
        lang, text = (v.encode("utf-8") for v in value)
        return _U16.pack(len(lang)) + lang + _U16.pack(len(text)) + text
    if isinstance(value, str):
        return value.encode("utf-8")
    return bytes(value)


def _chunk(out: list[bytes], tag: int, name: bytes, value: bytes) -> None:
    if len(name) > 0x7FFF or len(value) > 0x7FFF:
        raise ValueError(f"{name.decode(errors='replace') or 'a value'}: longer than 32767 bytes")
    out += [bytes((tag,)), _U16.pack(len(name)), name, _U16.pack(len(value)), value]


def _encode_values(out: list[bytes], attr: Attribute, name: bytes) -> None:
    if not attr.values:
        raise ValueError(f"{attr.name}: an attribute needs at least one value")
    for i, value in enumerate(attr.values):
        tag = attr.tag_of(i)
        n = name if i == 0 else b""
        if tag == Tag.BEG_COLLECTION:
            _chunk(out, tag, n, b"")
            for m in value:
                _chunk(out, Tag.MEMBER_NAME, b"", m.name.encode("utf-8"))
                _encode_values(out, m, b"")
            _chunk(out, Tag.END_COLLECTION, b"", b"")
        else:
            _chunk(out, tag, n, _bytes(tag, value))


def encode(msg: Message) -> bytes:
    """The bytes of ``msg`` (header, groups, end-of-attributes-tag, data)."""
    out = [_HEAD.pack(msg.version[0], msg.version[1], msg.code, msg.request_id)]
    for g in msg.groups:
        out.append(bytes((g.tag,)))
        for a in g.attributes:
            _encode_values(out, a, a.name.encode("utf-8"))
    out.append(bytes((Tag.END,)))
    out.append(msg.data)
    return b"".join(out)


def collection(members: Iterable[tuple[str, int, Any]]) -> list[Attribute]:
    """A collection value from ``(name, tag, value or [values])`` triples."""
    return [Attribute(n, t, v if isinstance(v, list) else [v]) for n, t, v in members]


__all__.append("collection")
