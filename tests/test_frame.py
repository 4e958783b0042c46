"""Frame codec: layout, CRC check values against bitwise reference CRCs, resynchronisation."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from devices.frame import (
    FLAG_ACK_REQUESTED,
    HEADER_SIZE,
    MAX_PAYLOAD,
    OVERHEAD,
    SYNC,
    Frame,
    FrameError,
    FrameKind,
    FrameParser,
    crc16_ccitt,
    crc32,
    encode_frame,
)


def bitwise_crc16_ccitt_false(data: bytes) -> int:
    """Textbook MSB-first CRC-16: poly 0x1021, init 0xFFFF (independent of binascii)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def bitwise_crc32(data: bytes) -> int:
    """Textbook reflected CRC-32: poly 0xEDB88320, init/xorout 0xFFFFFFFF."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


def test_crc_check_values():
    assert crc16_ccitt(b"123456789") == 0x29B1 == bitwise_crc16_ccitt_false(b"123456789")
    assert crc32(b"123456789") == 0xCBF43926 == bitwise_crc32(b"123456789")
    data = bytes(range(256)) * 3
    assert crc16_ccitt(data) == bitwise_crc16_ccitt_false(data)
    assert crc32(data) == bitwise_crc32(data)
    assert crc32(data[100:], crc32(data[:100])) == crc32(data)


def test_worked_example_from_the_spec():
    # docs/protocol.md, "Worked example": DATA seq 1, ack 0, window 8, payload 02 (STATUS_QUERY).
    wire = encode_frame(FrameKind.DATA, seq=1, ack=0, window=8, payload=b"\x02")
    header = wire[:12]
    assert header == bytes.fromhex("a55a 00 00 0100 0000 0800 0100".replace(" ", ""))
    assert wire[12:14] == struct.pack("<H", bitwise_crc16_ccitt_false(header))
    assert wire[14:15] == b"\x02"
    assert wire[15:] == struct.pack("<I", bitwise_crc32(b"\x02"))
    assert len(wire) == OVERHEAD + 1
    # The exact bytes printed in the spec, and the ACK that follows them there.
    assert wire.hex(" ") == "a5 5a 00 00 01 00 00 00 08 00 01 00 ad ac 02 a1 8e 0c 3c"
    ack = encode_frame(FrameKind.ACK, ack=2, window=7)
    assert ack.hex(" ") == "a5 5a 01 00 00 00 02 00 07 00 00 00 a4 e8 00 00 00 00"
    spec = (Path(__file__).resolve().parent.parent / "docs" / "protocol.md").read_text()
    assert "a5 5a 01 00 00 00 02 00 07 00 00 00 a4 e8 00 00 00 00" in spec
    assert "ad ac | 02 | a1 8e 0c 3c" in spec


def test_round_trip_all_kinds():
    parser = FrameParser()
    frames = [
        Frame(kind, seq=65535, ack=12, window=3, payload=bytes([kind]) * kind, flags=FLAG_ACK_REQUESTED)
        for kind in FrameKind
    ]
    out = parser.feed(b"".join(f.encode() for f in frames))
    assert out == frames
    assert parser.buffered == 0
    assert parser.stats.frames == len(frames)
    assert parser.stats.bytes_discarded == 0


def test_max_payload_round_trip_and_limit():
    payload = bytes(range(256)) * (MAX_PAYLOAD // 256)
    (frame,) = FrameParser().feed(encode_frame(FrameKind.DATA, payload=payload))
    assert frame.payload == payload
    with pytest.raises(FrameError, match="length"):
        encode_frame(FrameKind.DATA, payload=payload + b"x")


@pytest.mark.parametrize(
    "kwargs, field",
    [({"seq": 65536}, "seq"), ({"ack": -1}, "ack"), ({"window": 1 << 20}, "window"), ({"flags": 0x80}, "flags")],
)
def test_encode_rejects_bad_fields(kwargs, field):
    with pytest.raises(FrameError, match=field):
        encode_frame(FrameKind.ACK, **kwargs)
    with pytest.raises(FrameError, match="kind"):
        encode_frame(0x77)


def test_byte_by_byte_feed():
    wire = encode_frame(FrameKind.DATA, seq=7, payload=b"hello" * 100)
    parser = FrameParser()
    got = []
    for b in wire:
        got += parser.feed(bytes([b]))
    assert [f.payload for f in got] == [b"hello" * 100]


def test_resync_after_garbage_and_corrupt_frame():
    good1 = encode_frame(FrameKind.DATA, seq=1, payload=b"A" * 50)
    bad = bytearray(encode_frame(FrameKind.DATA, seq=2, payload=b"B" * 50))
    bad[HEADER_SIZE + 10] ^= 0x04  # payload bit flip: header fine, CRC-32 fails
    good2 = encode_frame(FrameKind.DATA, seq=3, payload=b"C" * 50)
    garbage = b"\x00\xa5\xa5\x5a\xff" + SYNC + b"\x01\x02"
    parser = FrameParser()
    out = parser.feed(garbage + good1 + bytes(bad) + garbage + good2)
    assert [f.seq for f in out] == [1, 3]
    assert parser.stats.crc_errors == 1
    assert parser.stats.header_errors >= 1
    assert parser.stats.bytes_discarded == 2 * len(garbage) + len(bad)


def test_false_length_does_not_stall_the_next_frame():
    # A header claiming a long payload but with a wrong header CRC must be rejected at
    # once, so the following frame comes out of the same feed.
    fake = bytearray(encode_frame(FrameKind.DATA, payload=b""))[:HEADER_SIZE]
    struct.pack_into("<H", fake, 10, 30000)
    good = encode_frame(FrameKind.ACK, ack=5)
    out = FrameParser().feed(bytes(fake) + good)
    assert [f.ack for f in out] == [5]


def test_parser_limit_on_declared_length():
    parser = FrameParser(max_payload=16)
    out = parser.feed(encode_frame(FrameKind.DATA, payload=b"x" * 17) + encode_frame(FrameKind.DATA, payload=b"y"))
    assert [f.payload for f in out] == [b"y"]
    assert parser.stats.header_errors >= 1
    with pytest.raises(ValueError, match="max_payload"):
        FrameParser(max_payload=MAX_PAYLOAD + 1)


def test_buffer_is_bounded_on_endless_garbage():
    parser = FrameParser()
    for i in range(200):
        assert parser.feed(bytes([(i * 7 + j) % 251 for j in range(1000)]).replace(SYNC, b"..")) == []
        assert parser.buffered <= 1


def test_band_example_from_the_spec():
    from devices.messages import Band, Compression
    from devices.packbits import encode

    rows = bytes.fromhex("ffffffff0000000f")
    band = Band(1, 0, 0, 2, Compression.PACKBITS, encode(rows))
    wire = encode_frame(FrameKind.DATA, seq=5, ack=1, window=32, payload=band.encode())
    assert wire.hex(" ") == (
        "a5 5a 00 00 05 00 01 00 20 00 13 00 fc 31 05 01 00 00 00 00 00 00 00 00 02 00 01 "
        "fd ff fe 00 00 0f 48 60 3f 16"
    )
    assert crc32(rows) == 0x6F40E26E == bitwise_crc32(rows)
    spec = (Path(__file__).resolve().parent.parent / "docs" / "protocol.md").read_text()
    assert "a5 5a 00 00 05 00 01 00 20 00 13 00 fc 31" in spec and "48 60 3f 16" in spec
