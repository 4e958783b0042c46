"""PackBits run-length coding (Apple Technical Note TN1023), used for BAND payloads.

A header byte ``h`` read as signed 8-bit: ``0..127`` copies the next ``h + 1`` bytes,
``-127..-1`` repeats the next byte ``1 - h`` times, ``-128`` is a no-op. Worst-case
expansion is one header byte per 128 input bytes. The byte loops are numba kernels
(:mod:`devices._packbits_kernels`, compiled once, cached), releasing the interpreter lock so
the driver can compress one band while the link sends another. They are imported at the first
:func:`encode` or :func:`decode` (or :func:`load_kernels`), not with this module: importing
the driver does not load numba, which a host that sends uncompressed bands never needs.

References
----------
Apple Computer, "Understanding PackBits", Technical Note TN1023 (1996).
"""

from __future__ import annotations

import importlib
from types import ModuleType

import numpy as np

__all__ = ["PackBitsError", "encode", "decode", "max_encoded_size", "load_kernels"]


def load_kernels() -> ModuleType:
    """Import (and on first use compile or load from cache) the numba kernels; they are returned.

    Called by :func:`encode` and :func:`decode`; call it first where the import must happen
    at a known moment (the devices CLI, while Ctrl-C is held: numba's native modules must not
    be interrupted halfway through their initialisation).
    """
    global _KERNELS
    if _KERNELS is None:  # the import lock makes a concurrent first call wait, not import twice
        _KERNELS = importlib.import_module("devices._packbits_kernels")
    return _KERNELS


_KERNELS: ModuleType | None = None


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
    used = load_kernels().encode_kernel(src, out)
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
    kernels = load_kernels()
    if expected_size is None:
        status, offset, size = kernels.decode_kernel(src, np.empty(0, dtype=np.uint8), False)
        _raise_for(status, offset, src, None)
    else:
        if expected_size < 0:
            raise ValueError(f"expected_size: {expected_size} is negative")
        size = expected_size
    out = np.empty(size, dtype=np.uint8)
    status, offset, produced = kernels.decode_kernel(src, out, True)
    _raise_for(status, offset, src, expected_size)
    if produced != size:
        raise PackBitsError(
            f"packbits: input ends at byte offset {n} after {produced} decoded bytes, expected {size}"
        )
    return out.tobytes()


def _raise_for(status: int, offset: int, src: np.ndarray, expected_size: int | None) -> None:
    k = load_kernels()  # its status codes
    if status == k.OK:
        return
    if status == k.LITERAL_TRUNCATED:
        count = int(src[offset]) + 1
        raise PackBitsError(
            f"packbits: literal packet at byte offset {offset} needs {count} bytes, "
            f"only {src.size - offset - 1} remain"
        )
    if status == k.REPEAT_TRUNCATED:
        raise PackBitsError(f"packbits: repeat packet at byte offset {offset} lacks its byte")
    raise PackBitsError(f"packbits: packet at byte offset {offset} decodes past the expected {expected_size} bytes")
