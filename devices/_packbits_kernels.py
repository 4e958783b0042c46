"""The compiled byte loops of :mod:`devices.packbits` (numba; imported at the first use).

Status codes of :func:`decode_kernel`: ``OK``, ``LITERAL_TRUNCATED``, ``REPEAT_TRUNCATED``,
``OVERFLOW``, with the byte offset of the packet; :mod:`devices.packbits` turns them into
messages.

References
----------
Apple Computer, "Understanding PackBits", Technical Note TN1023 (1996).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["encode_kernel", "decode_kernel", "OK", "LITERAL_TRUNCATED", "REPEAT_TRUNCATED", "OVERFLOW"]

OK, LITERAL_TRUNCATED, REPEAT_TRUNCATED, OVERFLOW = 0, 1, 2, 3


@njit(cache=True, nogil=True)
def encode_kernel(src: np.ndarray, out: np.ndarray) -> int:  # pragma: no cover - compiled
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
def decode_kernel(src: np.ndarray, out: np.ndarray, write: bool) -> tuple[int, int, int]:  # pragma: no cover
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
                return LITERAL_TRUNCATED, i, o
            if write:
                if o + count > limit:
                    return OVERFLOW, i, o
                out[o : o + count] = src[i + 1 : i + 1 + count]
            o += count
            i += 1 + count
        elif h == 128:
            i += 1
        else:
            count = 257 - h
            if i + 1 >= n:
                return REPEAT_TRUNCATED, i, o
            if write:
                if o + count > limit:
                    return OVERFLOW, i, o
                out[o : o + count] = src[i + 1]
            o += count
            i += 2
    return OK, 0, o
