"""Messages: byte layouts against docs/protocol.md, round trips, fuzzed decoding."""

from __future__ import annotations

import enum
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices import messages as m
from devices.messages import (
    MESSAGE_TYPES,
    Band,
    Compression,
    Condition,
    DeviceState,
    ErrorCode,
    IdentifyReply,
    InkSlot,
    JobBegin,
    JobStateReply,
    JobState,
    PassProgress,
    ProtocolError,
    StatusEvent,
    decode_message,
)
from devices import packbits


def test_type_table_matches_the_spec():
    expected = {
        0x01: "IDENTIFY", 0x02: "STATUS_QUERY", 0x03: "JOB_BEGIN", 0x04: "PASS_BEGIN", 0x05: "BAND",
        0x06: "PASS_END", 0x07: "JOB_END", 0x08: "ABORT", 0x09: "RESUME", 0x0A: "JOB_QUERY",
        0x81: "IDENTIFY_REPLY", 0x82: "STATUS_REPLY", 0x83: "STATUS_EVENT", 0x84: "JOB_STATE",
        0x85: "JOB_DONE", 0x86: "JOB_FAILED", 0x8F: "ERROR",
    }
    assert {t: c.NAME for t, c in MESSAGE_TYPES.items()} == expected


def test_job_begin_layout():
    msg = JobBegin(job_id=7, width=1000, height=20, dpi_x=600, dpi_y=300, passes=("silver", "cyan"))
    want = (
        b"\x03" + struct.pack("<IIIHH", 7, 1000, 20, 600, 300) + b"\x02" + b"\x06silver" + b"\x04cyan"
    )
    assert msg.encode() == want
    assert decode_message(want) == msg


def test_band_layout_and_rows():
    rows = bytes([0xF0, 0x00, 0xFF, 0x80])  # two rows of width 9 -> stride 2
    band = Band(job_id=1, pass_index=2, first_row=40, row_count=2, compression=Compression.PACKBITS,
                data=packbits.encode(rows))
    wire = band.encode()
    assert wire[:13] == b"\x05" + struct.pack("<IBIHB", 1, 2, 40, 2, 1)
    assert decode_message(wire).rows_data(width=9) == rows
    raw = Band(1, 2, 40, 2, Compression.NONE, rows)
    assert raw.rows_data(9) == rows
    with pytest.raises(ProtocolError, match="BAND: field 'data'.*expected 6"):
        raw.rows_data(width=17)
    with pytest.raises(ProtocolError, match="BAND: field 'data'"):
        Band(1, 2, 40, 2, Compression.PACKBITS, b"\x05ab").rows_data(9)


def test_status_event_layout():
    msg = StatusEvent(state=DeviceState.PAUSED, job_id=9, pass_index=3, pass_count=8,
                      conditions=Condition.PAPER_OUT | Condition.RIBBON_LOW, error=ErrorCode.OK)
    assert msg.encode() == b"\x83" + struct.pack("<BIBBHH", 2, 9, 3, 8, 0x05, 0)


def test_identify_reply_layout():
    msg = IdentifyReply(1, "M", "S", "F", 600, 600, 4800, 16, 8192, (InkSlot("gold", 55),))
    want = (b"\x81" + struct.pack("<H", 1) + b"\x01M\x01S\x01F" + struct.pack("<HHIHH", 600, 600, 4800, 16, 8192)
            + b"\x01\x04gold\x37")
    assert msg.encode() == want
    assert IdentifyReply.decode(want) == msg
    assert IdentifyReply(1, "", "", "", 1, 1, 1, 1, 0, ()).max_payload_bytes == 32768


@pytest.mark.parametrize(
    "payload, pattern",
    [
        (b"", "message: field 'type' at byte offset 0: empty"),
        (b"\x40", "unknown message type 0x40"),
        (b"\x03" + b"\x00" * 5, r"JOB_BEGIN: field 'job_id'|JOB_BEGIN: field 'width' at byte offset 5"),
        (b"\x02\x00", "STATUS_QUERY: field 'end' at byte offset 1: 1 unexpected trailing bytes"),
        (b"\x83\x07" + b"\x00" * 10, "STATUS_EVENT: field 'state' at byte offset 1: 7 is not a DeviceState"),
        (b"\x83\x00" + b"\x00" * 6 + b"\x40\x00\x00\x00", "field 'conditions' at byte offset 8: unknown Condition bits 0x40"),
        (b"\x04\x01\x00\x00\x00\x00\x02\xc3\x28", "PASS_BEGIN: field 'ink' at byte offset 7: invalid UTF-8"),
        (b"\x84\x01\x00\x00\x00\x01\x00\x00\x01\x00\x00", r"JOB_STATE: field 'passes\[0\].rows' at byte offset 9"),
    ],
)
def test_malformed_payloads_name_type_field_offset(payload, pattern):
    with pytest.raises(ProtocolError, match=pattern):
        decode_message(payload)


def test_unknown_type_code_and_wrong_class():
    with pytest.raises(ProtocolError) as info:
        decode_message(b"\x7f")
    assert info.value.code is ErrorCode.UNKNOWN_TYPE
    assert info.value.request_type == 0x7F
    with pytest.raises(ProtocolError) as info:
        decode_message(b"\x03\x01")
    assert (info.value.code, info.value.request_type, info.value.field) == (ErrorCode.MALFORMED, 0x03, "job_id")
    with pytest.raises(ProtocolError, match="is STATUS_QUERY"):
        JobBegin.decode(b"\x02")


def test_encode_rejects_out_of_range_fields():
    with pytest.raises(ProtocolError, match="JOB_BEGIN: field 'width'"):
        JobBegin(1, -1, 1, 1, 1, ("cyan",)).encode()
    with pytest.raises(ProtocolError, match=r"IDENTIFY_REPLY: field 'inks\[0\].level'.*level 101"):
        IdentifyReply(1, "", "", "", 1, 1, 1, 1, 1, (InkSlot("x", 101),)).encode()
    with pytest.raises(ProtocolError, match="passes"):
        JobBegin(1, 1, 1, 1, 1, tuple("abc") * 100).encode()


# --- hypothesis: round trips of every message type -----------------------------------------


def strategy_for(codec):
    if isinstance(codec, m._Level):
        return st.one_of(st.integers(0, 100), st.just(255))
    if isinstance(codec, m._Enum):
        if codec.is_flag:
            return st.integers(0, codec.all_bits).map(codec.enum_type)
        return st.sampled_from(list(codec.enum_type))
    if isinstance(codec, m._UInt):
        return st.integers(0, codec.max)
    if isinstance(codec, m._Str):
        return st.text(max_size=20)
    if isinstance(codec, m._Rest):
        return st.binary(max_size=200)
    if isinstance(codec, m._List):
        return st.lists(strategy_for(codec.element), max_size=6).map(tuple)
    if isinstance(codec, m._Record):
        return st.builds(codec.record_type, **{n: strategy_for(c) for n, c in m._wire_fields(codec.record_type)})
    raise AssertionError(codec)


message_strategy = st.one_of(
    *[st.builds(cls, **{n: strategy_for(c) for n, c in m._wire_fields(cls)}) for cls in MESSAGE_TYPES.values()]
)


@settings(max_examples=300, deadline=None)
@given(message_strategy)
def test_round_trip(msg):
    wire = msg.encode()
    assert wire[0] == msg.TYPE
    back = decode_message(wire)
    assert back == msg and type(back) is type(msg)
    for name, _ in m._wire_fields(type(msg)):
        value = getattr(back, name)
        if isinstance(getattr(msg, name), enum.Enum):
            assert isinstance(value, type(getattr(msg, name)))


@settings(max_examples=800, deadline=None)
@given(st.binary(max_size=64))
def test_random_payloads_raise_only_protocol_error(payload):
    try:
        msg = decode_message(payload)
    except ProtocolError as exc:
        assert "byte offset" in str(exc)
    else:
        assert msg.encode() == payload  # a payload that decodes is the canonical encoding


@settings(max_examples=300, deadline=None)
@given(message_strategy, st.data())
def test_mutated_messages_raise_only_protocol_error(msg, data):
    wire = bytearray(msg.encode())
    how = data.draw(st.sampled_from(["truncate", "extend", "flip"]))
    if how == "truncate":
        wire = wire[: data.draw(st.integers(0, len(wire) - 1))]
    elif how == "extend":
        wire += data.draw(st.binary(min_size=1, max_size=8))
    else:
        i = data.draw(st.integers(0, len(wire) - 1))
        wire[i] ^= 1 << data.draw(st.integers(0, 7))
    try:
        back = decode_message(bytes(wire))
    except ProtocolError:
        return
    assert back.encode() == bytes(wire)


def test_job_state_round_trip_example():
    msg = JobStateReply(5, JobState.RECEIVING, ErrorCode.OK, (PassProgress(100, 1), PassProgress(37, 0)))
    assert decode_message(msg.encode()) == msg
