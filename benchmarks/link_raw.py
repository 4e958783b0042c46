"""Raw link throughput (no driver, no simulator): payload MB/s over an in-memory loopback and a pty, line efficiency at 921600 baud."""

from __future__ import annotations

import multiprocessing
import os
import select
import statistics
import time
import tty

__all__ = ["run"]

BAND_OVERHEAD = 13  # BAND message header bytes in front of the row data


class _FdTransport:
    """A raw file descriptor as a transport (the pty master side)."""

    url = "pty-master"
    closed = False

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            select.select([], [self.fd], [], 1.0)
            n = os.write(self.fd, view)
            view = view[n:]

    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], timeout)
        return os.read(self.fd, max_bytes) if ready else b""

    def close(self) -> None:
        pass


def _send_bands(host, total_bytes: int, payload: int) -> tuple[float, int]:
    from devices.messages import Band, Compression

    data = bytes(range(256)) * ((payload - BAND_OVERHEAD) // 256) + bytes((payload - BAND_OVERHEAD) % 256)
    n = max(1, total_bytes // len(data))
    t0 = time.perf_counter()
    for i in range(n):
        host.send(Band(1, 0, i, 1, Compression.NONE, data), timeout=30)
    host.flush(timeout=60)
    return time.perf_counter() - t0, n * len(data)


def _loopback(payload: int, window: int, total: int, baudrate: float | None) -> dict:
    from devices.link import Link
    from devices.transport import loopback_pair

    a, b = loopback_pair(baudrate=baudrate)
    device = Link(b, role="device", window=window, on_message=lambda m: None).start()
    host = Link(a, role="host").start()
    try:
        host.connect(timeout=10)
        seconds, sent = _send_bands(host, total, payload)
        retrans = host.stats.retransmissions
    finally:
        host.close()
        device.close()
    return {"seconds": seconds, "bytes": sent, "retransmissions": retrans}


def _pty_device(fd: int, window: int, ready) -> None:
    from devices.link import Link

    device = Link(_FdTransport(fd), role="device", window=window, on_message=lambda m: None).start()
    ready.set()
    while device.state != "failed":
        time.sleep(0.05)


def _pty(payload: int, window: int, total: int) -> dict:
    from devices.link import Link
    from devices.serial_port import open_serial

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    ctx = multiprocessing.get_context("fork")
    ready = ctx.Event()
    # The device runs in its own process (its own interpreter lock), as a simulator would.
    proc = ctx.Process(target=_pty_device, args=(master, window, ready), daemon=True)
    proc.start()
    ready.wait(10)
    host = Link(open_serial(os.ttyname(slave)), role="host").start()
    try:
        host.connect(timeout=10)
        seconds, sent = _send_bands(host, total, payload)
        retrans = host.stats.retransmissions
    finally:
        host.close()
        proc.terminate()
        proc.join(5)
        os.close(master)
        os.close(slave)
    return {"seconds": seconds, "bytes": sent, "retransmissions": retrans}


def _median(fn, repeats: int) -> dict:
    results = [fn() for _ in range(repeats)]
    seconds = statistics.median(r["seconds"] for r in results)
    return {"seconds": seconds, "bytes": results[0]["bytes"],
            "retransmissions": max(r["retransmissions"] for r in results)}


def run(quick: bool = False) -> list[dict]:
    repeats = 1 if quick else 3
    total = 4_000_000 if quick else 40_000_000
    rows = []
    for payload, window in [(8192, 8), (32768, 8)]:
        r = _median(lambda: _loopback(payload, window, total, None), repeats)
        rows.append({"case": "loopback", "payload": payload, "window": window,
                     "MB/s": r["bytes"] / r["seconds"] / 1e6, "line %": "", "retrans": r["retransmissions"]})
    for payload, window in [(8192, 8), (32768, 8)]:
        r = _median(lambda: _pty(payload, window, total), repeats)
        rows.append({"case": "pty", "payload": payload, "window": window,
                     "MB/s": r["bytes"] / r["seconds"] / 1e6, "line %": "", "retrans": r["retransmissions"]})
    baud = 921600
    line_bytes_per_s = baud / 10  # 8N1
    for payload, window in [(1024, 8), (4096, 4), (8192, 4)]:
        seconds_of_line = 0.5 if quick else 2.0
        r = _median(lambda: _loopback(payload, window, int(line_bytes_per_s * seconds_of_line), baud), 1)
        rate = r["bytes"] / r["seconds"]
        rows.append({"case": "paced 921600", "payload": payload, "window": window,
                     "MB/s": rate / 1e6, "line %": 100 * rate / line_bytes_per_s, "retrans": r["retransmissions"]})
    return rows
