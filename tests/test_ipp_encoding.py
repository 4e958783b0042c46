"""printerd.fronts.ipp.encoding against the byte layouts of RFC 8010 (Appendix A and section 3.1.6)."""

from __future__ import annotations

import datetime as dt
import struct

import pytest

from printerd.fronts.ipp.encoding import Attribute, IppError, Message, Tag, collection, decode, encode


def _attr(tag: int, name: bytes, value: bytes) -> bytes:
    return bytes((tag,)) + struct.pack(">H", len(name)) + name + struct.pack(">H", len(value)) + value


#: RFC 8010 Appendix A.1 "Print-Job Request", byte for byte (the document is "%!PDF...").
PRINT_JOB = (b"\x01\x01" b"\x00\x02" b"\x00\x00\x00\x01" b"\x01"
             + _attr(0x47, b"attributes-charset", b"utf-8")
             + _attr(0x48, b"attributes-natural-language", b"en-us")
             + _attr(0x45, b"printer-uri", b"ipp://printer.example.com/ipp/print/pinetree")
             + _attr(0x42, b"job-name", b"foobar")
             + _attr(0x22, b"ipp-attribute-fidelity", b"\x01")
             + b"\x02"
             + _attr(0x21, b"copies", b"\x00\x00\x00\x14")
             + _attr(0x44, b"sides", b"two-sided-long-edge")
             + b"\x03" + b"%!PDF...")


def test_the_rfc_print_job_request_decodes_to_its_attributes():
    msg = decode(PRINT_JOB)
    assert msg.version == (1, 1) and msg.code == 0x0002 and msg.request_id == 1
    ops, job = msg.groups
    assert ops.tag == Tag.OPERATION and job.tag == Tag.JOB
    assert [(a.name, a.tag, a.values) for a in ops] == [
        ("attributes-charset", Tag.CHARSET, ["utf-8"]),
        ("attributes-natural-language", Tag.LANGUAGE, ["en-us"]),
        ("printer-uri", Tag.URI, ["ipp://printer.example.com/ipp/print/pinetree"]),
        ("job-name", Tag.NAME, ["foobar"]),
        ("ipp-attribute-fidelity", Tag.BOOLEAN, [True])]
    assert job.get("copies").values == [20] and job.get("sides").value == "two-sided-long-edge"
    assert msg.data == b"%!PDF..."


def test_encoding_the_decoded_request_gives_back_the_rfc_bytes():
    assert encode(decode(PRINT_JOB)) == PRINT_JOB


def test_additional_values_have_a_zero_name_length():
    # RFC 8010 section 3.1.5: a 1setOf value repeats the value-tag with name-length 0
    msg = Message((2, 0), 0x000B, 7)
    msg.new_group(Tag.OPERATION).add("requested-attributes", Tag.KEYWORD, ["a", "bc"])
    assert encode(msg) == (b"\x02\x00\x00\x0b\x00\x00\x00\x07\x01"
                           + _attr(0x44, b"requested-attributes", b"a") + _attr(0x44, b"", b"bc") + b"\x03")
    assert decode(encode(msg)).groups[0].get("requested-attributes").values == ["a", "bc"]


#: RFC 8010 section 3.1.6: media-col = {media-size = {x-dimension = 21000, y-dimension = 29700},
#: media-type = "stationery"}, as begCollection / memberAttrName / value / endCollection.
MEDIA_COL = (_attr(0x34, b"media-col", b"")
             + _attr(0x4A, b"", b"media-size") + _attr(0x34, b"", b"")
             + _attr(0x4A, b"", b"x-dimension") + _attr(0x21, b"", struct.pack(">i", 21000))
             + _attr(0x4A, b"", b"y-dimension") + _attr(0x21, b"", struct.pack(">i", 29700))
             + _attr(0x37, b"", b"")
             + _attr(0x4A, b"", b"media-type") + _attr(0x44, b"", b"stationery")
             + _attr(0x37, b"", b""))


def test_a_collection_decodes_and_encodes_per_section_3_1_6():
    raw = b"\x02\x00\x00\x02\x00\x00\x00\x01\x02" + MEDIA_COL + b"\x03"
    msg = decode(raw)
    col = msg.groups[0].get("media-col")
    assert col.tag == Tag.BEG_COLLECTION
    size = col.member("media-size")
    assert size.member("x-dimension").value == 21000 and size.member("y-dimension").value == 29700
    assert col.member("media-type").value == "stationery"
    assert encode(msg) == raw
    built = Message((2, 0), 2, 1)
    built.new_group(Tag.JOB).add("media-col", Tag.BEG_COLLECTION, [collection([
        ("media-size", Tag.BEG_COLLECTION, [collection([("x-dimension", Tag.INTEGER, 21000),
                                                        ("y-dimension", Tag.INTEGER, 29700)])]),
        ("media-type", Tag.KEYWORD, "stationery")])])
    assert encode(built) == raw


def test_fixed_size_values_have_their_rfc_layouts():
    msg = Message((2, 0), 0, 1)
    g = msg.new_group(Tag.PRINTER)
    g.add("r", Tag.RESOLUTION, (300, 600, 3))
    g.add("q", Tag.RANGE, (1, 99))
    g.add("d", Tag.DATE_TIME, dt.datetime(2026, 12, 17, 8, 30, 15, tzinfo=dt.timezone(dt.timedelta(hours=-5))))
    g.add("t", Tag.TEXT_LANG, ("en", "hi"))
    g.add("n", Tag.NO_VALUE, [None])
    raw = encode(msg)
    # resolution: x (4), y (4), units (1); rangeOfInteger: lower (4), upper (4)
    assert _attr(0x32, b"r", struct.pack(">iiB", 300, 600, 3)) in raw
    assert _attr(0x33, b"q", struct.pack(">ii", 1, 99)) in raw
    # dateTime is RFC 2579 DateAndTime: year (2), month, day, hour, min, sec, deci-sec, '+'/'-', hours, minutes
    assert _attr(0x31, b"d", b"\x07\xea\x0c\x11\x08\x1e\x0f\x00-\x05\x00") in raw
    assert _attr(0x35, b"t", b"\x00\x02en\x00\x02hi") in raw
    assert _attr(0x13, b"n", b"") in raw
    back = decode(raw).groups[0]
    assert back.get("r").value == (300, 600, 3) and back.get("q").value == (1, 99)
    assert back.get("d").value == dt.datetime(2026, 12, 17, 13, 30, 15, tzinfo=dt.timezone.utc)
    assert back.get("t").value == ("en", "hi") and back.get("n").value is None


@pytest.mark.parametrize("raw, where, what", [
    (PRINT_JOB[:5], 0, "header"),
    (b"\x02\x00\x00\x0b\x00\x00\x00\x01", 8, "no end-of-attributes"),
    (b"\x02\x00\x00\x0b\x00\x00\x00\x01\x21\x00\x01a\x00\x04\x00\x00\x00\x01\x03", 8, "before any attribute group"),
    (b"\x02\x00\x00\x0b\x00\x00\x00\x01\x01\x21\x00\x01a\x00\x03\x00\x00\x01\x03", 15, "4 bytes"),
    (b"\x02\x00\x00\x0b\x00\x00\x00\x01\x01\x44\x00\x00\x00\x01a\x03", 9, "before any attribute"),
    (b"\x02\x00\x00\x0b\x00\x00\x00\x01\x01\x44\x00\x01a\xff\xff\x03", 15, "ends inside a value"),
    (b"\x02\x00\x00\x0b\x00\x00\x00\x01\x01\x44\x00\x01a\x00\x01\xff\x03", 15, "UTF-8"),
    (b"\x02\x00\x00\x0b\x00\x00\x00\x01\x01\x22\x00\x01a\x00\x01\x02\x03", 15, "boolean"),
    (b"\x02\x00\x00\x0b\x00\x00\x00\x01\x01\x37\x00\x01a\x00\x00\x03", 9, "outside a collection"),
])
def test_malformed_messages_are_refused_naming_the_byte(raw, where, what):
    with pytest.raises(IppError) as err:
        decode(raw)
    assert err.value.offset == where and what in str(err.value), str(err.value)


def test_collections_nested_too_deep_are_refused_not_recursed():
    depth = 40
    raw = (b"\x02\x00\x00\x02\x00\x00\x00\x01\x02" + _attr(0x34, b"c", b"")
           + (_attr(0x4A, b"", b"m") + _attr(0x34, b"", b"")) * depth
           + _attr(0x37, b"", b"") * (depth + 1) + b"\x03")
    with pytest.raises(IppError, match="nested deeper"):
        decode(raw)


def test_an_attribute_of_mixed_syntaxes_keeps_each_values_tag():
    msg = Message((2, 0), 0, 1)
    msg.new_group(Tag.PRINTER).attributes.append(Attribute("x", Tag.INTEGER, [1, (2, 3)], [Tag.INTEGER, Tag.RANGE]))
    back = decode(encode(msg)).groups[0].get("x")
    assert back.values == [1, (2, 3)] and back.tags == [Tag.INTEGER, Tag.RANGE]
