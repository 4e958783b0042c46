"""PackBits run-length coding (Apple Technical Note TN1023), used for BAND payloads.

A header byte ``h`` read as signed 8-bit: ``0..127`` copies the next ``h + 1`` bytes,
``-127..-1`` repeats the next byte ``1 - h`` times, ``-128`` is a no-op. Worst-case
expansion is one header byte per 128 input bytes. The byte loops are numba kernels
(compiled once, cached), releasing the interpreter lock so the driver can compress one band
while the link sends another.

References
----------
Apple Computer, "Understanding PackBits", Technical Note TN1023 (1996).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["PackBitsError", "encode", "decode", "max_encoded_size"]


class PackBitsError(ValueError):
    """Malformed PackBits data; the message names the byte offset."""


def max_encoded_size(n: int) -> int:
    """Largest possible ``len(encode(data))`` for ``len(data) == n``."""
    return n + (n + 127) // 128


def encode(data: bytes | bytearray | memoryview) -> bytes:
    """PackBits-encode ``data``.

    Runs of 3 or more equal bytes become repeat packets (at most 128 bytes each; a run of
    2 is no cheaper than literal bytes); everything else is cut into literal packets of at
    most 128 bytes.
    """
    src = np.frombuffer(bytes(data), dtype=np.uint8)
    # 2n + 1 bounds any output (every byte a 1-byte literal), so the kernel never overruns.
    out = np.empty(2 * src.size + 1, dtype=np.uint8)
    used = _encode_kernel(src, out)
    return out[:used].tobytes()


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
    src = np.frombuffer(bytes(data), dtype=np.uint8)
    n = src.size
    if expected_size is None:
        status, offset, size = _decode_kernel(src, np.empty(0, dtype=np.uint8), False)
        _raise_for(status, offset, src, None)
    else:
        if expected_size < 0:
            raise ValueError(f"expected_size: {expected_size} is negative")
        size = expected_size
    out = np.empty(size, dtype=np.uint8)
    status, offset, produced = _decode_kernel(src, out, True)
    _raise_for(status, offset, src, expected_size)
    if produced != size:
        raise PackBitsError(
            f"packbits: input ends at byte offset {n} after {produced} decoded bytes, expected {size}"
        )
    return out.tobytes()


_OK, _LITERAL_TRUNCATED, _REPEAT_TRUNCATED, _OVERFLOW = 0, 1, 2, 3


def _raise_for(status: int, offset: int, src: np.ndarray, expected_size: int | None) -> None:
    if status == _OK:
        return
    if status == _LITERAL_TRUNCATED:
        count = int(src[offset]) + 1
        raise PackBitsError(
            f"packbits: literal packet at byte offset {offset} needs {count} bytes, "
            f"only {src.size - offset - 1} remain"
        )
    if status == _REPEAT_TRUNCATED:
        raise PackBitsError(f"packbits: repeat packet at byte offset {offset} lacks its byte")
    raise PackBitsError(f"packbits: packet at byte offset {offset} decodes past the expected {expected_size} bytes")


@njit(cache=True, nogil=True)
def _encode_kernel(src: np.ndarray, out: np.ndarray) -> int:  # pragma: no cover - compiled
    n = src.size
    o = 0
    i = 0
    lit = 0  # start of the pending literal bytes
    while i < n:
        b = src[i]
        j = i + 1
        while j < n and src[j] == b and j - i < 128:
            j += 1
        if j - i >= 3:
            o = _flush_literal(src, lit, i, out, o)
            out[o] = 257 - (j - i)  # header -(run - 1) as an unsigned byte
            out[o + 1] = b
            o += 2
            lit = j
        i = j
    return _flush_literal(src, lit, n, out, o)


@njit(cache=True, nogil=True, inline="always")
def _flush_literal(src: np.ndarray, start: int, end: int, out: np.ndarray, o: int) -> int:  # pragma: no cover
    while start < end:
        m = min(128, end - start)
        out[o] = m - 1
        out[o + 1 : o + 1 + m] = src[start : start + m]
        o += 1 + m
        start += m
    return o


@njit(cache=True, nogil=True)
def _decode_kernel(src: np.ndarray, out: np.ndarray, write: bool) -> tuple[int, int, int]:  # pragma: no cover
    """Decode into ``out`` (or, if not ``write``, only measure); (status, offset, produced)."""
    n = src.size
    limit = out.size
    o = 0
    i = 0
    while i < n:
        h = src[i]
        if h < 128:
            count = h + 1
            if i + 1 + count > n:
                return _LITERAL_TRUNCATED, i, o
            if write:
                if o + count > limit:
                    return _OVERFLOW, i, o
                out[o : o + count] = src[i + 1 : i + 1 + count]
            o += count
            i += 1 + count
        elif h == 128:
            i += 1
        else:
            count = 257 - h
            if i + 1 >= n:
                return _REPEAT_TRUNCATED, i, o
            if write:
                if o + count > limit:
                    return _OVERFLOW, i, o
                out[o : o + count] = src[i + 1]
            o += count
            i += 2
    return _OK, 0, o
