"""Serve the simulated printer on a pseudo-terminal, optionally paced like a serial line.

The simulator holds the pty master; hosts open the slave, a real tty, with pyserial. The
slave is put in raw mode and the simulator keeps a handle on it, so that a host closing and
reopening the port (reconnecting) does not hang up the master. A simulated cable pull closes
the pty (the host's reads fail at once, as when a USB-serial adapter is unplugged) and opens a
new one; a symlink at a stable path always points at the current slave, so the host
reconnects by reopening the same name.
"""

from __future__ import annotations

import hashlib
import os
import select
import socket
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

from devices.transport import Transport, TransportClosed

from .printer import SimPrinter

__all__ = ["PtyTransport", "PtyServer", "LinkPathError"]

# Bytes per paced step: small enough that bytes trickle in as on a real line.
_PACE_PIECE = 256
# A host that stops reading for this long loses what the printer sends, like a UART with
# nobody listening (instead of the printer hanging).
_WRITE_STALL = 2.0
# Lateness of the paced line clock that is caught up (sleep overshoot on a busy machine);
# a longer gap means the line was idle.
_CATCH_UP = 0.02


class LinkPathError(ValueError):
    """The ``--link`` path cannot be used: a file that is not ours, or another server's link."""


class PtyTransport(Transport):
    """The printer's end of a fresh pseudo-terminal (the master side).

    Parameters
    ----------
    baudrate : float, optional
        Pace both directions like an 8N1 line at this rate (10 bits a byte); unpaced if None.
    """

    def __init__(self, baudrate: float | None = None) -> None:
        if baudrate is not None and baudrate <= 0:
            raise ValueError(f"baudrate: {baudrate} must be positive")
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.slave_path = os.ttyname(self._slave)
        self.url = f"pty://{self.slave_path}"
        self._seconds_per_byte = 10.0 / baudrate if baudrate else 0.0
        self._rx_free_at = 0.0
        self._tx_free_at = 0.0
        self._closed = False
        self._lock = threading.Lock()

    def write(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(bytes(data))
        piece = _PACE_PIECE if self._seconds_per_byte else 1 << 16
        while view:
            if self._closed:
                raise TransportClosed(f"{self.url}: closed")
            if self._seconds_per_byte:
                wait = self._tx_free_at - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            try:
                _, ready, _ = select.select([], [self.master], [], _WRITE_STALL)
                if not ready:
                    return  # nobody reads the slave: the rest is lost on the line
                n = os.write(self.master, view[:piece])
            except BlockingIOError:
                continue
            except OSError as exc:
                raise TransportClosed(f"{self.url}: write failed: {exc}") from exc
            if self._seconds_per_byte:
                now = time.monotonic()
                start = self._tx_free_at if now - self._tx_free_at < _CATCH_UP else now
                self._tx_free_at = start + n * self._seconds_per_byte
            view = view[n:]

    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        if self._closed:
            raise TransportClosed(f"{self.url}: closed")
        if self._seconds_per_byte:
            max_bytes = min(max_bytes, _PACE_PIECE)
        try:
            ready, _, _ = select.select([self.master], [], [], timeout)
            if not ready:
                return b""
            data = os.read(self.master, max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except (OSError, ValueError) as exc:
            raise TransportClosed(f"{self.url}: read failed: {exc}") from exc
        if self._seconds_per_byte and data:
            # A byte is there only once its 10 bits have crossed the line. The line clock
            # runs on from where it was (not from now) unless it has been idle, so that
            # oversleeping in time.sleep is caught up instead of lost.
            now = time.monotonic()
            start = self._rx_free_at if now - self._rx_free_at < _CATCH_UP else now
            self._rx_free_at = start + len(data) * self._seconds_per_byte
            if self._rx_free_at > now:
                time.sleep(self._rx_free_at - now)
        return data

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class PtyServer:
    """Run a :class:`SimPrinter` on pseudo-terminals until stopped.

    Parameters
    ----------
    printer : SimPrinter
        The device model (its state survives simulated cable pulls).
    link_path : path, optional
        Where to keep the symlink to the current slave; a private temporary folder if None.
    baudrate : float, optional
        Line rate to pace at.
    replug_after : float
        Seconds between a simulated cable pull and the new pty appearing.
    """

    def __init__(self, printer: SimPrinter, link_path: str | os.PathLike | None = None,
                 baudrate: float | None = None, replug_after: float = 0.3) -> None:
        self.printer = printer
        self.baudrate = baudrate
        self.replug_after = replug_after
        self._own_dir: str | None = None
        if link_path is None:
            self._own_dir = tempfile.mkdtemp(prefix="printerd-sim-")
            link_path = Path(self._own_dir) / "tty"
        self.link_path = Path(link_path)
        self.transport: PtyTransport | None = None
        self.sessions = 0
        self._stop = threading.Event()
        self._claim: socket.socket | None = None
        self._slave_path: str | None = None

    def claim(self) -> None:
        """Take the link path, or raise :class:`LinkPathError` saying why it cannot be taken.

        The path is replaced only if it is absent or a symlink to a pseudo-terminal (a
        server's link, possibly left by one that was killed): a user's file, folder or other
        symlink is never replaced. A live server's link is never taken over: each server
        holds a lock named by the link's path (a Linux abstract socket, which the kernel
        releases when the process dies, so a killed server's link is free again at once).
        """
        if self._claim is not None:
            return
        path = self.link_path
        if path.is_symlink():
            target = os.readlink(path)
            if not target.startswith("/dev/pts/"):
                raise LinkPathError(f"--link {path}: a symlink to {target}, not a simulator's "
                                    "tty link; refusing to replace it")
        elif path.exists():
            raise LinkPathError(f"--link {path}: exists and is not a symlink; refusing to replace it")
        if not path.parent.is_dir():
            raise LinkPathError(f"--link {path}: no folder {path.parent}")
        key = hashlib.sha256(os.fsencode(os.path.realpath(path.parent) + "/" + path.name)).hexdigest()
        lock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            lock.bind(b"\0printerd-sim-link-" + key.encode())
        except OSError:
            lock.close()
            raise LinkPathError(f"--link {path}: another simulator serves this link; "
                                "stop it or choose another path") from None
        self._claim = lock

    def _open(self) -> PtyTransport:
        transport = PtyTransport(self.baudrate)
        # A name of our own next to the link (a user's "NAME.new" is not ours to remove).
        tmp = self.link_path.with_name(f".{self.link_path.name}.{os.getpid()}.new")
        try:
            if tmp.is_symlink():
                tmp.unlink()
            tmp.symlink_to(transport.slave_path)
            os.replace(tmp, self.link_path)  # atomic: a host never sees the name missing
        except BaseException:
            transport.close()
            raise
        self._slave_path = transport.slave_path
        return transport

    def serve(self, ready: Callable[[Path], None] | None = None) -> None:
        """Serve until :meth:`stop`; call ``ready(link_path)`` once the first pty exists.

        Raises
        ------
        LinkPathError
            If the link path cannot be taken (see :meth:`claim`).
        """
        self.claim()
        try:
            while not self._stop.is_set():
                self.transport = self._open()
                self.sessions += 1
                if ready is not None and self.sessions == 1:
                    ready(self.link_path)
                outcome = self.printer.serve(self.transport, self._stop)
                self.transport.close()
                if outcome == "disconnect":
                    self._stop.wait(self.replug_after)
        finally:
            if self.transport is not None:
                self.transport.close()
            self.cleanup()

    def stop(self) -> None:
        """Ask :meth:`serve` to return (thread- and signal-safe)."""
        self._stop.set()

    def cleanup(self) -> None:
        """Remove our symlink (only if it is still ours) and the temporary folder made for it."""
        try:
            if self._slave_path is not None and self.link_path.is_symlink() \
                    and os.readlink(self.link_path) == self._slave_path:
                self.link_path.unlink()
        except OSError:
            pass
        if self._claim is not None:
            self._claim.close()
            self._claim = None
        if self._own_dir is not None:
            try:
                os.rmdir(self._own_dir)
            except OSError:
                pass
