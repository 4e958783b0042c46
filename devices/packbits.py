"""PackBits run-length coding (Apple Technical Note TN1023), used for BAND payloads.

A header byte ``h`` read as signed 8-bit: ``0..127`` copies the next ``h + 1`` bytes,
``-127..-1`` repeats the next byte ``1 - h`` times, ``-128`` is a no-op. Worst-case
expansion is one header byte per 128 input bytes.

References
----------
Apple Computer, "Understanding PackBits", Technical Note TN1023 (1996).
"""

from __future__ import annotations

import numpy as np

__all__ = ["PackBitsError", "encode", "decode", "max_encoded_size"]


class PackBitsError(ValueError):
    """Malformed PackBits data; the message names the byte offset."""


def max_encoded_size(n: int) -> int:
    """Largest possible ``len(encode(data))`` for ``len(data) == n``."""
    return n + (n + 127) // 128


def encode(data: bytes | bytearray | memoryview) -> bytes:
    """PackBits-encode ``data``.

    Runs of 3 or more equal bytes become repeat packets (a run of 2 is no cheaper than
    literal bytes); everything else is cut into literal packets of at most 128 bytes.
    """
    src = bytes(data)
    n = len(src)
    if n == 0:
        return b""
    arr = np.frombuffer(src, dtype=np.uint8)
    # Run boundaries found by numpy, so the Python loop below runs once per repeat run and
    # once per 128 literal bytes, not once per byte.
    starts = np.concatenate(([0], np.flatnonzero(arr[1:] != arr[:-1]) + 1))
    lengths = np.diff(np.concatenate((starts, [n])))
    repeat = lengths >= 3
    out = bytearray()
    lit_start = 0
    for start, length in zip(starts[repeat].tolist(), lengths[repeat].tolist()):
        _flush_literal(out, src, lit_start, start)
        value = src[start]
        left = length
        while left >= 2:
            m = min(left, 128)
            out.append(257 - m)  # header -(m - 1) as an unsigned byte
            out.append(value)
            left -= m
        # A single byte left over from splitting a long run opens the next literal.
        lit_start = start + length - left
    _flush_literal(out, src, lit_start, n)
    return bytes(out)


def _flush_literal(out: bytearray, src: bytes, start: int, end: int) -> None:
    while start < end:
        m = min(128, end - start)
        out.append(m - 1)
        out += src[start : start + m]
        start += m


def decode(data: bytes | bytearray | memoryview, expected_size: int | None = None) -> bytes:
    """Decode PackBits ``data``.

    Parameters
    ----------
    data : bytes
        Encoded bytes.
    expected_size : int, optional
        If given, the decoded length must be exactly this; decoding stops with an error as
        soon as the output would exceed it.

    Raises
    ------
    PackBitsError
        On a truncated packet or a length mismatch, naming the byte offset in ``data``.
    """
    src = bytes(data)
    n = len(src)
    out = bytearray()
    i = 0
    while i < n:
        packet = i
        h = src[i]
        if h < 128:
            count = h + 1
            if i + 1 + count > n:
                raise PackBitsError(
                    f"packbits: literal packet at byte offset {packet} needs {count} bytes, "
                    f"only {n - i - 1} remain"
                )
            out += src[i + 1 : i + 1 + count]
            i += 1 + count
        elif h == 128:
            i += 1
            continue
        else:
            if i + 1 >= n:
                raise PackBitsError(f"packbits: repeat packet at byte offset {packet} lacks its byte")
            out += src[i + 1 : i + 2] * (257 - h)
            i += 2
        if expected_size is not None and len(out) > expected_size:
            raise PackBitsError(
                f"packbits: packet at byte offset {packet} decodes past the expected {expected_size} bytes"
            )
    if expected_size is not None and len(out) != expected_size:
        raise PackBitsError(
            f"packbits: input ends at byte offset {n} after {len(out)} decoded bytes, expected {expected_size}"
        )
    return bytes(out)
