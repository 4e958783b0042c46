"""Link and driver throughput over a pty to a device in another process; line use at 921600 baud.

Two layers are measured, so that a shortfall can be placed:

``layer = link`` (raw :class:`devices.link.Link`, BAND messages of fixed size, no driver)
    ``loopback``: in-memory pair; ``pty``: a real pseudo-terminal to a device Link in its own
    process; ``paced 921600``: loopback paced like an 8N1 UART at 921600 baud.
``layer = driver`` (``Printer.print_job`` to ``python -m sim serve`` in another process)
    ``pty``: incompressible random planes (so PackBits cannot inflate the number), no line
    limit; target >= 20 MB/s of payload (``MBps``: raw separation bytes from JOB_BEGIN to
    the verified JOB_DONE). ``pty sparse``: planes PackBits shrinks; ``MBps`` raw vs
    ``wire_MBps`` band bytes after compression. ``pty 921600``: the simulator paces its pty
    at 921600 baud; ``line %`` is band data bytes per second over the line's 92160 bytes/s
    (target >= 90 %).

Times are medians of repeats; the machine is shared, so compare rows within one run.
"""

from __future__ import annotations

import multiprocessing
import os
import select
import statistics
import time
import tty

import numpy as np

from benchmarks import median_time

__all__ = ["run"]

INKS = ("silver", "gold", "white", "cyan", "magenta", "yellow", "black", "gloss")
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



# --- driver layer: Printer -> python -m sim serve ------------------------------------------


def _job(height: int, width: int, density: float, inks: tuple[str, ...], seed: int = 0):
    from halftone.folder import SeparationFolder

    rng = np.random.default_rng(seed)
    planes = {ink: rng.random((height, width)) < density for ink in inks}
    return SeparationFolder(planes=planes, dpi=(600.0, 600.0), print_order=inks)


def _driver(case: str, job, sim_args: list[str], repeats: int, line_rate: float | None = None) -> dict:
    from devices.driver import Printer, pack_job
    from sim.testing import SimProcess

    packed = pack_job(job)
    results = []
    with SimProcess(*sim_args) as sim:
        with Printer.connect(sim.path) as printer:
            def once() -> None:
                results.append(printer.print_job(packed, timeout=600))

            seconds = median_time(once, repeats=repeats, warmup=1 if repeats > 1 else 0)
            retrans = printer.link.stats.retransmissions
    wire = results[-1].wire_bytes
    return {"layer": "driver", "case": case, "payload": "", "window": "",
            "MB/s": packed.byte_count / seconds / 1e6, "wire MB/s": wire / seconds / 1e6,
            "line %": 100 * wire / seconds / line_rate if line_rate else "",
            "retrans": retrans, "MB": round(packed.byte_count / 1e6, 3)}


def run(quick: bool = False) -> list[dict]:
    """Measure both layers; ``quick`` shrinks every case to a smoke test."""
    repeats = 1 if quick else 3
    total = 4_000_000 if quick else 40_000_000
    rows = []
    for payload, window in [(8192, 8), (32768, 8)]:
        r = _median(lambda: _loopback(payload, window, total, None), repeats)
        rows.append({"layer": "link", "case": "loopback", "payload": payload, "window": window,
                     "MB/s": r["bytes"] / r["seconds"] / 1e6, "wire MB/s": "", "line %": "",
                     "retrans": r["retransmissions"], "MB": round(r["bytes"] / 1e6, 3)})
    for payload, window in [(8192, 8), (32768, 8)]:
        r = _median(lambda: _pty(payload, window, total), repeats)
        rows.append({"layer": "link", "case": "pty", "payload": payload, "window": window,
                     "MB/s": r["bytes"] / r["seconds"] / 1e6, "wire MB/s": "", "line %": "",
                     "retrans": r["retransmissions"], "MB": round(r["bytes"] / 1e6, 3)})
    baud = 921600
    line_bytes_per_s = baud / 10  # 8N1
    for payload, window in [(1024, 8), (4096, 4), (8192, 4)]:
        seconds_of_line = 0.5 if quick else 2.0
        r = _median(lambda: _loopback(payload, window, int(line_bytes_per_s * seconds_of_line), baud), 1)
        rate = r["bytes"] / r["seconds"]
        rows.append({"layer": "link", "case": "paced 921600", "payload": payload, "window": window,
                     "MB/s": rate / 1e6, "wire MB/s": "", "line %": 100 * rate / line_bytes_per_s,
                     "retrans": r["retransmissions"], "MB": round(r["bytes"] / 1e6, 3)})
    if quick:
        dense, sparse = _job(256, 1024, 0.5, INKS[:4]), _job(256, 1024, 0.02, INKS[:4])
        paced = _job(64, 1024, 0.5, INKS[:2])
    else:
        dense, sparse = _job(2048, 4096, 0.5, INKS), _job(2048, 4096, 0.02, INKS)  # 8 MiB raw each
        paced = _job(256, 4096, 0.5, INKS[:4])  # 512 KiB raw: 5.7 s of line at 921600 baud
    rows.append(_driver("pty", dense, [], repeats))
    rows.append(_driver("pty sparse", sparse, [], repeats))
    rows.append(_driver("pty 921600", paced, ["--baud", "921600"], 1, line_rate=line_bytes_per_s))
    return rows
