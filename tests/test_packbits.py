"""PackBits: TN1023 example, round trips, worst case, malformed input naming offsets."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.packbits import PackBitsError, decode, encode, max_encoded_size


def reference_decode(data: bytes) -> bytes:
    """Independent TN1023 decoder, straight from the note's pseudo-code."""
    out = []
    i = 0
    while i < len(data):
        h = data[i] - 256 if data[i] > 127 else data[i]
        i += 1
        if 0 <= h <= 127:
            out.extend(data[i : i + h + 1])
            i += h + 1
        elif -127 <= h <= -1:
            out.extend([data[i]] * (1 - h))
            i += 1
    return bytes(out)


TN1023_PACKED = bytes.fromhex("FE AA 02 80 00 2A FD AA 03 80 00 2A 22 F7 AA".replace(" ", ""))
TN1023_UNPACKED = bytes.fromhex(
    "AA AA AA 80 00 2A AA AA AA AA 80 00 2A 22 AA AA AA AA AA AA AA AA AA AA".replace(" ", "")
)


def test_tn1023_example():
    assert decode(TN1023_PACKED) == TN1023_UNPACKED
    assert decode(TN1023_PACKED, expected_size=len(TN1023_UNPACKED)) == TN1023_UNPACKED
    # Our encoder is free to choose other packets but must decode to the same bytes and be
    # no longer than the note's hand encoding.
    enc = encode(TN1023_UNPACKED)
    assert reference_decode(enc) == TN1023_UNPACKED
    assert len(enc) <= len(TN1023_PACKED)


def test_noop_header_is_skipped():
    assert decode(b"\x80\x01AB\x80") == b"AB"


@pytest.mark.parametrize("n", [0, 1, 2, 3, 127, 128, 129, 130, 256, 257, 1000])
def test_runs_of_every_length(n):
    data = b"\x00" * n
    enc = encode(data)
    assert reference_decode(enc) == data == decode(enc)
    assert len(enc) <= 2 * ((n + 127) // 128) + 1


def test_worst_case_expansion_bound():
    rng = np.random.default_rng(3)
    data = rng.integers(0, 256, 10_000, dtype=np.uint8).tobytes()
    enc = encode(data)
    assert decode(enc) == data
    assert len(enc) <= max_encoded_size(len(data))


def test_bitmap_compresses():
    plane = np.zeros((64, 80), dtype=bool)
    plane[10:20, 5:60] = True
    packed = np.packbits(plane, axis=1).tobytes()
    enc = encode(packed)
    assert decode(enc, expected_size=len(packed)) == packed
    assert len(enc) < len(packed) / 5


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 255), st.integers(1, 300)), max_size=20))
def test_round_trip_runs(runs):
    data = b"".join(bytes([v]) * k for v, k in runs)
    enc = encode(data)
    assert reference_decode(enc) == data
    assert decode(enc, expected_size=len(data)) == data
    assert len(enc) <= max_encoded_size(len(data))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_round_trip_binary(data):
    assert decode(encode(data)) == data


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300), st.one_of(st.none(), st.integers(0, 400)))
def test_decode_random_input_raises_only_packbits_error(data, expected):
    try:
        out = decode(data, expected_size=expected)
    except PackBitsError as exc:
        assert "byte offset" in str(exc)
    else:
        assert out == reference_decode(data)
        assert expected is None or len(out) == expected


def test_malformed_inputs_name_the_offset():
    with pytest.raises(PackBitsError, match="literal packet at byte offset 2 needs 4 bytes"):
        decode(b"\xff\x00\x03AB")
    with pytest.raises(PackBitsError, match="repeat packet at byte offset 3 lacks its byte"):
        decode(b"\x01AB\xfe")
    with pytest.raises(PackBitsError, match="offset 3 decodes past the expected 4"):
        decode(b"\x01AB\xfdC", expected_size=4)
    with pytest.raises(PackBitsError, match="expected 5"):
        decode(b"\x01AB", expected_size=5)


def test_accepts_any_buffer():
    data = bytearray(b"\x00" * 300 + b"xyz")
    assert decode(memoryview(encode(memoryview(data)))) == bytes(data)
    assert decode(bytearray(encode(data))) == bytes(data)
    with pytest.raises(ValueError, match="expected_size"):
        decode(b"", expected_size=-1)


def test_the_driver_loads_numba_only_for_the_first_compressed_band():
    # A fresh interpreter (this one has numba loaded): importing the driver does not import
    # numba; the first encode does, and the kernels then round-trip.
    import subprocess
    import sys

    code = ("import sys, devices.driver\n"
            "before = 'numba' in sys.modules\n"
            "from devices import packbits\n"
            "data = bytes(300) + bytes(range(256))\n"
            "ok = packbits.decode(packbits.encode(data), len(data)) == data\n"
            "print(before, 'numba' in sys.modules, ok)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["False", "True", "True"], out.stdout + out.stderr
