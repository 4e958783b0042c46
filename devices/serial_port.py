"""Serial transport: any pyserial port or URL (``/dev/ttyUSB0``, ``loop://``, ``spy://...``).

URL forms accepted by :func:`open_serial`:

``serial:///dev/ttyS0?baud=921600&rtscts=1``
    a device path after ``serial://``, options in the query string;
``/dev/ttyUSB0``
    a bare device path;
``spy:///dev/ttyUSB0``, ``socket://host:port``, ``rfc2217://host:port``
    any pyserial URL handler, passed through to :func:`serial.serial_for_url`;
``serial://loop://``
    a pyserial URL whose scheme :data:`~devices.transport.TRANSPORTS` gives to another
    transport (``loop://`` is the in-memory loopback there); :func:`open_serial` also takes
    ``loop://`` directly.

Query options (also accepted as keyword arguments): ``baud`` (or ``baudrate``), ``rtscts``,
``xonxoff``, ``dsrdtr`` (``0/1/true/false/yes/no``), ``exclusive`` (default true: a second
process cannot open the same port, so two daemons never interleave frames on one printer).
"""

from __future__ import annotations

import errno
import os
import select
from dataclasses import dataclass
from urllib.parse import parse_qsl, unquote, urlsplit

import serial

from .frame import MAX_PAYLOAD, OVERHEAD
from .transport import TRANSPORTS, Transport, TransportClosed

__all__ = ["SerialOptions", "SerialTransport", "open_serial", "parse_serial_url",
           "PYSERIAL_URL_SCHEMES", "REGISTERED_SCHEMES"]

#: pyserial's own URL handlers, handed to ``serial.serial_for_url`` unchanged.
PYSERIAL_URL_SCHEMES = ("loop", "spy", "socket", "rfc2217", "alt", "hwgrep", "cp2110")
#: Schemes registered in ``TRANSPORTS`` for this module (``loop`` belongs to the loopback).
REGISTERED_SCHEMES = ("serial", "spy", "socket", "rfc2217", "alt", "hwgrep", "cp2110")

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def _flag(name: str, value: object) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise ValueError(f"serial option {name}={value!r}: expected one of 0/1/true/false/yes/no")


@dataclass(frozen=True)
class SerialOptions:
    """Line settings of a serial port.

    Attributes
    ----------
    baudrate : int
        Line rate in bit/s (ignored by pseudo-terminals and USB CDC-ACM adapters).
    rtscts, xonxoff, dsrdtr : bool
        Hardware (RTS/CTS), software (XON/XOFF) and DSR/DTR flow control.
    exclusive : bool
        Take an exclusive lock (``flock``) so that no second process opens the port.
    """

    baudrate: int = 115200
    rtscts: bool = False
    xonxoff: bool = False
    dsrdtr: bool = False
    exclusive: bool = True

    @classmethod
    def from_mapping(cls, options: dict[str, object]) -> "SerialOptions":
        """Options from query-string or keyword values; ``ValueError`` naming a bad field."""
        known = {"baud", "baudrate", "rtscts", "xonxoff", "dsrdtr", "exclusive"}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown serial option {unknown[0]!r}; known: {', '.join(sorted(known))}")
        baud_text = options.get("baudrate", options.get("baud", cls.baudrate))
        try:
            baudrate = int(baud_text)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ValueError(f"serial option baud={baud_text!r}: not an integer") from None
        if baudrate <= 0:
            raise ValueError(f"serial option baud={baudrate}: must be positive")
        return cls(
            baudrate=baudrate,
            rtscts=_flag("rtscts", options.get("rtscts", False)),
            xonxoff=_flag("xonxoff", options.get("xonxoff", False)),
            dsrdtr=_flag("dsrdtr", options.get("dsrdtr", False)),
            exclusive=_flag("exclusive", options.get("exclusive", True)),
        )


def parse_serial_url(url: str) -> tuple[str, dict[str, str]]:
    """Split a transport URL into the pyserial port string and its query options.

    Parameters
    ----------
    url : str
        ``serial:///dev/ttyS0?baud=921600``, a bare path, or a pyserial URL.

    Returns
    -------
    port : str
        What :func:`serial.serial_for_url` opens.
    options : dict
        The query options (only for ``serial://`` URLs and bare paths with ``?``).
    """
    if not url:
        raise ValueError("serial URL is empty")
    scheme = url.split("://", 1)[0].lower() if "://" in url else ""
    if scheme in PYSERIAL_URL_SCHEMES:
        return url, {}
    if scheme not in ("", "serial"):
        raise ValueError(f"not a serial URL: {url!r} (scheme {scheme!r})")
    if scheme == "serial" and "://" in url[len("serial://"):]:
        # serial://loop:// : a pyserial URL whose scheme is taken in TRANSPORTS by another
        # transport (devices.transport's in-memory loop://).
        return url[len("serial://"):], {}
    if scheme == "serial":
        parts = urlsplit(url)
        path = unquote(parts.netloc + parts.path)
        query = parts.query
    else:
        path, _, query = url.partition("?")
    if not path:
        raise ValueError(f"serial URL {url!r} names no device path")
    options = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=False))
    return path, options


class SerialTransport(Transport):
    """A :class:`~devices.transport.Transport` over a pyserial port.

    Parameters
    ----------
    port : serial.SerialBase
        An open pyserial port; the transport owns it and closes it.
    url : str
        The URL it was opened from (for messages and reconnection).
    """

    def __init__(self, port: serial.SerialBase, url: str) -> None:
        self._port = port
        self._url = url
        self._timeout: float | None = port.timeout
        # A native POSIX port has a file descriptor: wait on it with select and read what
        # is there in one system call, instead of pyserial's per-call termios reconfiguration
        # when the timeout changes.
        try:
            self._fd: int | None = port.fileno() if type(port) is serial.Serial else None
        except Exception:  # pyserial URL handlers have no descriptor
            self._fd = None
        self._closed = False

    @property
    def url(self) -> str:
        """The URL this transport was opened from."""
        return self._url

    @property
    def port(self) -> serial.SerialBase:
        """The underlying pyserial port."""
        return self._port

    def write(self, data: bytes) -> None:
        """Write all of ``data``; :class:`TransportClosed` when the port is gone."""
        if self._closed:
            raise TransportClosed(f"{self._url}: closed")
        try:
            self._port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise TransportClosed(f"{self._url}: write failed: {exc}") from exc

    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        """Up to ``max_bytes`` bytes; ``b""`` after ``timeout`` seconds without any."""
        if self._closed:
            raise TransportClosed(f"{self._url}: closed")
        if self._fd is not None:
            return self._read_fd(max_bytes, timeout)
        try:
            waiting = self._port.in_waiting
            if waiting:
                return self._port.read(min(waiting, max_bytes))
            if timeout != self._timeout:
                self._port.timeout = timeout
                self._timeout = timeout
            first = self._port.read(1)
            if not first or max_bytes == 1:
                return first
            waiting = self._port.in_waiting
            return first + self._port.read(min(waiting, max_bytes - 1)) if waiting else first
        except (serial.SerialException, OSError) as exc:
            raise TransportClosed(f"{self._url}: read failed: {exc}") from exc

    def _read_fd(self, max_bytes: int, timeout: float | None) -> bytes:
        fd = self._fd
        assert fd is not None
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
            if not ready:
                return b""
            data = os.read(fd, max_bytes)
        except InterruptedError:
            return b""
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return b""
            raise TransportClosed(f"{self._url}: read failed: {exc}") from exc
        if not data:
            # Linux reports a hung-up tty (unplugged adapter, closed pty master) as readable
            # with nothing to read.
            raise TransportClosed(f"{self._url}: device disconnected")
        return data

    def reset_input(self) -> None:
        """Discard bytes received but not yet read (stale output of an earlier session)."""
        try:
            self._port.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise TransportClosed(f"{self._url}: {exc}") from exc

    def close(self) -> None:
        """Close the port (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass


def _write_timeout(baudrate: int) -> float:
    """Seconds one ``write`` may block before the port counts as dead.

    A device that stops reading (hung firmware, RTS/CTS held off, a stopped process on a
    pty) would otherwise block the writer forever, and with it the link's lock, its timers
    and ``close``. The bound allows a few seconds beyond draining two maximal frames at
    ``baudrate`` (8N1), the most a healthy line can hold a write back.
    """
    return 5.0 + 2 * 10 * (MAX_PAYLOAD + OVERHEAD) / baudrate


def open_serial(url: str, **options: object) -> SerialTransport:
    """Open a serial transport from a URL or device path.

    Parameters
    ----------
    url : str
        See the module docstring.
    **options
        ``baud``/``baudrate``, ``rtscts``, ``xonxoff``, ``dsrdtr``, ``exclusive``; they
        override the URL's query options.

    Raises
    ------
    ValueError
        A malformed URL or option (the message names it).
    TransportClosed
        The port cannot be opened (absent, busy, no permission).
    """
    port_name, query = parse_serial_url(url)
    settings = SerialOptions.from_mapping({**query, **options})
    kwargs: dict[str, object] = dict(
        baudrate=settings.baudrate, rtscts=settings.rtscts, xonxoff=settings.xonxoff,
        dsrdtr=settings.dsrdtr, timeout=0, write_timeout=_write_timeout(settings.baudrate),
    )
    if "://" not in port_name:
        kwargs["exclusive"] = settings.exclusive
    try:
        port = serial.serial_for_url(port_name, **kwargs)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise TransportClosed(f"cannot open serial port {port_name!r}: {exc}") from exc
    return SerialTransport(port, url)


for _scheme in REGISTERED_SCHEMES:
    TRANSPORTS[_scheme] = open_serial
