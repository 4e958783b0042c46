"""The service manager's end of sd_notify, for tests: the datagram socket ``$NOTIFY_SOCKET`` names."""

from __future__ import annotations

import socket
import struct
import time

__all__ = ["Manager"]


class Manager:
    """The manager's end of the notify protocol: a datagram socket that reports credentials."""

    def __init__(self, address: str) -> None:
        self.address = address  # as in NOTIFY_SOCKET
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self.sock.bind("\0" + address[1:] if address.startswith("@") else address)

    def receive(self, timeout: float = 10.0) -> tuple[list[str], int]:
        """One datagram: its assignments and the sender's pid."""
        self.sock.settimeout(timeout)
        data, ancdata, _, _ = self.sock.recvmsg(4096, socket.CMSG_SPACE(12))
        pid = None
        for level, kind, payload in ancdata:
            if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                pid, _uid, _gid = struct.unpack("3i", payload[:12])
        return data.decode("utf-8").split("\n"), pid

    def pending(self) -> bool:
        self.sock.setblocking(False)
        try:
            self.sock.recv(4096, socket.MSG_PEEK)
            return True
        except BlockingIOError:
            return False
        finally:
            self.sock.setblocking(True)

    def close(self) -> None:
        self.sock.close()

    def wait_for(self, key: str, timeout: float = 120.0, seen: list | None = None) -> tuple[list[str], int]:
        """Read datagrams until one assigns ``key`` (e.g. ``"READY"``); keep all in ``seen``."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {key}= within {timeout} s; got {seen!r}")
            lines, pid = self.receive(left)
            if seen is not None:
                seen.append((lines, pid))
            if any(line.startswith(key + "=") for line in lines):
                return lines, pid
