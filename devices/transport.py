"""Byte transports: the base class, an in-memory loopback pair, a fault injector, URL dispatch.

A transport moves bytes, nothing more: framing and reliability live in
:mod:`devices.frame` and :mod:`devices.link`. The shape follows pyserial's
``serialutil.SerialBase``: one small base class that concrete ports (serial, USB) subclass,
and URLs dispatched by scheme (``serial://``, ``usb://``, ``loop://``; a plain device path
means serial).
"""

from __future__ import annotations

import abc
import importlib
import itertools
import threading
import time
from collections import deque
from dataclasses import dataclass
from types import TracebackType
from typing import Callable

import numpy as np

from .errors import TransportClosed, TransportError  # defined there, re-exported here

__all__ = [
    "Transport",
    "TransportError",
    "TransportClosed",
    "LoopbackTransport",
    "loopback_pair",
    "FaultyTransport",
    "FaultStats",
    "TRANSPORTS",
    "TRANSPORT_MODULES",
    "open_transport",
    "url_scheme",
]


class Transport(abc.ABC):
    """A bidirectional byte stream.

    Attributes
    ----------
    url : str
        Where the transport leads (``"serial:///dev/ttyUSB0"``, ``"loop://a"``, ...).
    """

    url: str = ""

    @abc.abstractmethod
    def write(self, data: bytes | bytearray | memoryview) -> None:
        """Send all of ``data`` (blocking until handed to the OS or the peer).

        Raises
        ------
        TransportClosed
            If this end is closed or the peer is gone.
        """

    @abc.abstractmethod
    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        """Return 1..``max_bytes`` bytes as soon as any are available.

        Returns ``b""`` when ``timeout`` seconds pass without data (``None`` waits forever).

        Raises
        ------
        TransportClosed
            If this end is closed, or the peer is gone and nothing is left to read.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Release the transport; idempotent."""

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has been called (subclasses may refine)."""
        return getattr(self, "_closed", False)

    def __enter__(self) -> "Transport":
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.url!r})"


class _Pipe:
    """One direction of a loopback: bytes in flight, optionally paced at a baud rate."""

    # Paced writes are cut into pieces this long so the reader sees bytes trickle in as on
    # a real line rather than one big write appearing at once after its full duration.
    _PIECE = 512

    def __init__(self, baudrate: float | None) -> None:
        self.cond = threading.Condition()
        self.chunks: deque[tuple[float, bytes]] = deque()  # (time readable, bytes)
        self.closed = False
        self.seconds_per_byte = 10.0 / baudrate if baudrate else 0.0  # 8N1: 10 bits a byte
        self.line_free_at = 0.0

    def put(self, data: bytes) -> None:
        with self.cond:
            if self.closed:
                raise TransportClosed("loopback peer is closed")
            if not self.seconds_per_byte:
                self.chunks.append((0.0, data))
            else:
                t = max(time.monotonic(), self.line_free_at)
                for i in range(0, len(data), self._PIECE):
                    piece = data[i : i + self._PIECE]
                    t += len(piece) * self.seconds_per_byte
                    self.chunks.append((t, piece))
                self.line_free_at = t
            self.cond.notify_all()

    def get(self, max_bytes: int, timeout: float | None) -> bytes:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self.cond:
            while True:
                now = time.monotonic()
                if self.chunks and self.chunks[0][0] <= now:
                    out = bytearray()
                    while self.chunks and self.chunks[0][0] <= now and len(out) < max_bytes:
                        ready, chunk = self.chunks.popleft()
                        take = max_bytes - len(out)
                        if len(chunk) > take:
                            self.chunks.appendleft((ready, chunk[take:]))
                            chunk = chunk[:take]
                        out += chunk
                    return bytes(out)
                if self.closed and not self.chunks:
                    raise TransportClosed("loopback peer is closed")
                if deadline is not None and now >= deadline:
                    return b""
                waits = [deadline - now] if deadline is not None else []
                if self.chunks:
                    waits.append(self.chunks[0][0] - now)
                self.cond.wait(min(waits) if waits else None)

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()


class LoopbackTransport(Transport):
    """One end of an in-memory, thread-safe byte pipe pair; made by :func:`loopback_pair`."""

    def __init__(self, url: str, rx: _Pipe, tx: _Pipe) -> None:
        self.url = url
        self._rx = rx
        self._tx = tx
        self._closed = False

    def write(self, data: bytes | bytearray | memoryview) -> None:
        if self._closed:
            raise TransportClosed(f"{self.url}: closed")
        if data:
            self._tx.put(bytes(data))

    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        if self._closed:
            raise TransportClosed(f"{self.url}: closed")
        if max_bytes <= 0:
            raise ValueError(f"max_bytes: {max_bytes} must be positive")
        return self._rx.get(max_bytes, timeout)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._tx.close()
            self._rx.close()


_loop_ids = itertools.count()


def loopback_pair(name: str | None = None, baudrate: float | None = None) -> tuple[LoopbackTransport, LoopbackTransport]:
    """Two connected in-memory transports: what one writes, the other reads.

    Parameters
    ----------
    name : str, optional
        Used in the urls ``loop://NAME#a`` and ``loop://NAME#b``.
    baudrate : float, optional
        Pace each direction like an 8N1 serial line at this rate (10 bits a byte);
        unpaced when ``None``.
    """
    if baudrate is not None and baudrate <= 0:
        raise ValueError(f"baudrate: {baudrate} must be positive")
    name = name if name is not None else str(next(_loop_ids))
    ab, ba = _Pipe(baudrate), _Pipe(baudrate)
    return (
        LoopbackTransport(f"loop://{name}#a", rx=ba, tx=ab),
        LoopbackTransport(f"loop://{name}#b", rx=ab, tx=ba),
    )


@dataclass(slots=True)
class FaultStats:
    """What a :class:`FaultyTransport` did to the bytes written through it."""

    bytes_written: int = 0
    bits_flipped: int = 0
    bytes_dropped: int = 0
    bytes_duplicated: int = 0


class FaultyTransport(Transport):
    """Wrap a transport and corrupt what is written through it (seeded, deterministic).

    Each written byte is dropped with probability ``drop_rate``, else duplicated with
    probability ``duplicate_rate``; then each bit of the result is flipped with probability
    ``bit_error_rate``. Reads pass through unchanged (wrap both ends to corrupt both
    directions).

    Parameters
    ----------
    inner : Transport
        The transport to wrap; closing the wrapper closes it.
    bit_error_rate, drop_rate, duplicate_rate : float
        Probabilities in [0, 1].
    seed : int
        Seed of the fault generator: the same seed and writes give the same faults.
    """

    def __init__(
        self,
        inner: Transport,
        bit_error_rate: float = 0.0,
        drop_rate: float = 0.0,
        duplicate_rate: float = 0.0,
        seed: int = 0,
    ) -> None:
        for name, p in (("bit_error_rate", bit_error_rate), ("drop_rate", drop_rate), ("duplicate_rate", duplicate_rate)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name}: {p} is not a probability in [0, 1]")
        self.inner = inner
        self.url = inner.url
        self.bit_error_rate = bit_error_rate
        self.drop_rate = drop_rate
        self.duplicate_rate = duplicate_rate
        self.stats = FaultStats()
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()

    def corrupt(self, data: bytes) -> bytes:
        """Apply this transport's faults to ``data`` (advances the generator)."""
        rng = self._rng
        arr = np.frombuffer(data, dtype=np.uint8)
        self.stats.bytes_written += arr.size
        if self.drop_rate or self.duplicate_rate:
            u = rng.random(arr.size)
            counts = np.ones(arr.size, dtype=np.intp)
            counts[u < self.drop_rate] = 0
            counts[(u >= self.drop_rate) & (u < self.drop_rate + self.duplicate_rate)] = 2
            self.stats.bytes_dropped += int(np.count_nonzero(counts == 0))
            self.stats.bytes_duplicated += int(np.count_nonzero(counts == 2))
            arr = np.repeat(arr, counts)
        if self.bit_error_rate and arr.size:
            nflips = int(rng.binomial(arr.size * 8, self.bit_error_rate))
            if nflips:
                arr = arr.copy()
                bits = rng.integers(0, arr.size * 8, size=nflips)
                # XOR by accumulation so two flips of one bit cancel, as on a real line.
                np.bitwise_xor.at(arr, bits >> 3, (1 << (bits & 7)).astype(np.uint8))
                self.stats.bits_flipped += nflips
        return arr.tobytes()

    def write(self, data: bytes | bytearray | memoryview) -> None:
        with self._lock:
            out = self.corrupt(bytes(data))
        if out:
            self.inner.write(out)

    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        return self.inner.read(max_bytes, timeout)

    def close(self) -> None:
        self.inner.close()

    @property
    def closed(self) -> bool:
        return self.inner.closed


TRANSPORTS: dict[str, Callable[..., Transport]] = {}
"""URL scheme -> factory ``f(url, **options) -> Transport``. Transport modules register here."""

TRANSPORT_MODULES: tuple[str, ...] = ("devices.serial_port", "devices.usb_port")
"""Modules that register schemes in ``TRANSPORTS`` when imported; :func:`open_transport`
imports them on the first unknown scheme, so callers need not import them themselves."""

_named_loops: dict[str, LoopbackTransport] = {}
_named_loops_lock = threading.Lock()


def _open_loop(url: str, **options: object) -> Transport:
    """``loop://NAME``: the first open makes a pair and returns one end, the second the other."""
    name = url[len("loop://") :]
    if not name:
        raise ValueError(f"url {url!r}: loop:// needs a name, e.g. loop://printer")
    with _named_loops_lock:
        other = _named_loops.pop(name, None)
        if other is not None:
            return other
        a, b = loopback_pair(name, **options)  # type: ignore[arg-type]
        _named_loops[name] = b
        return a


TRANSPORTS["loop"] = _open_loop


def url_scheme(url: str) -> str:
    """The scheme of ``url``; a plain path (``/dev/ttyUSB0``, ``COM3``) means ``"serial"``."""
    head, sep, _ = url.partition("://")
    return head.lower() if sep else "serial"


def open_transport(url: str, **options: object) -> Transport:
    """Open the transport ``url`` names, dispatching on its scheme through ``TRANSPORTS``.

    Raises
    ------
    ValueError
        If no transport is registered for the scheme.
    """
    scheme = url_scheme(url)
    missing: dict[str, ImportError] = {}
    if scheme not in TRANSPORTS:
        for module in TRANSPORT_MODULES:
            try:
                importlib.import_module(module)
            except ImportError as exc:  # an optional backend (pyusb) missing: its schemes stay unknown
                missing[module] = exc
    if scheme == "usb" and "usb" not in TRANSPORTS and "devices.usb_port" in missing:
        raise TransportError(f"url {url!r}: USB needs pyusb, which is not installed "
                             f"({missing['devices.usb_port']})")
    try:
        factory = TRANSPORTS[scheme]
    except KeyError:
        known = ", ".join(sorted(TRANSPORTS)) or "none"
        raise ValueError(f"url {url!r}: no transport for scheme {scheme!r} (registered: {known})") from None
    return factory(url, **options)
