"""Whole-stack throughput: driver -> pty -> simulator in another process; line use at 921600 baud.

``Printer.print_job`` streams a job to ``python -m sim serve --pty`` (no recording) and the
time runs from JOB_BEGIN to the verified JOB_DONE. Cases:

``pty``
    incompressible random planes (so PackBits cannot inflate the number), no line limit;
    ``MB/s`` is raw separation bytes per second (target >= 20 MB/s).
``pty sparse``
    planes PackBits shrinks: ``MB/s`` raw vs ``wire MB/s`` band bytes after compression.
``pty 921600``
    the simulator paces its pty like an 8N1 UART at 921600 baud (92160 bytes/s); ``line %``
    is band data bytes per second over the line's byte rate (target >= 90 %: framing,
    message headers and acknowledgement stalls cost the rest).
``pty ber 1e-4``
    goodput with bit errors at 1e-4 in both directions (the job must still complete, bit
    exact: the driver checks the printer's CRCs); ``retrans`` counts the repairs.

``paced 921600 ber P``
    a 640 x 480 job of 8 incompressible planes (307 KB of band data) on the paced line with
    bit errors at ``P`` (0, 1e-6, 1e-5, 1e-4) in both directions. ``share %`` is its goodput
    over the error-free row's of the same run (targets: >= 85 % at 1e-5, >= 65 % at 1e-4);
    ``limit %`` is the goodput formula's best share for that error rate (``devices.sizing``:
    ``L/(L+H) (1-q)^(L+H)`` at the optimum ``L``, ``H`` = 31 bytes, ``q`` = 1-(1-P)^8 since
    the simulator flips data bits) over its error-free value (bands of 4608 bytes).
``... 1e-4 x20 seeds``
    twenty runs of a 4-plane job (154 KB) at 1e-4, each with its own fault seed: the median
    time and ``worst/formula``, the slowest run's time over the formula's time for the job
    (band bytes over the line rate times the best share); target < 2 (no stall).

``load`` is the 1-minute load average when the row was measured: the machine is shared, so
compare the rows of one run with each other. The raw link alone (no driver, no simulator) is
``python -m benchmarks link_raw``. Times are medians of repeats (``benchmarks.median_time``).
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from benchmarks import median_time
from sim.printer import DEFAULT_INKS as INKS  # the simulator's loaded slots

__all__ = ["run"]

LINE_BYTES_PER_S = 921600 / 10  # 8N1: 10 bits a byte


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
            # A small job first: both processes load their compiled PackBits kernels (numba)
            # and the link's RTO settles, outside the timing.
            printer.print_job(pack_job(_job(64, 256, 0.02, job.print_order[:2])), timeout=600)

            def once() -> None:
                results.append(printer.print_job(packed, timeout=600))

            seconds = median_time(once, repeats=repeats, warmup=1 if repeats > 1 else 0)
            stats = printer.link.stats
    wire = results[-1].wire_bytes
    return {"case": case, "MB": round(packed.byte_count / 1e6, 3), "seconds": seconds,
            "MB/s": packed.byte_count / seconds / 1e6, "wire MB/s": wire / seconds / 1e6,
            "line %": 100 * wire / seconds / line_rate if line_rate else "",
            "share %": "", "limit %": "", "worst/formula": "",
            "frames": stats.data_frames_sent, "retrans": stats.retransmissions,
            "load": round(os.getloadavg()[0], 1)}


def _noisy_once(packed, ber: float, seed: int) -> tuple[float, int, object]:
    """One job on the paced line at ``ber``: (seconds, band bytes sent, link stats)."""
    from devices.driver import Printer, pack_job
    from sim.testing import SimProcess

    with SimProcess("--baud", "921600", "--ber", repr(ber), "--fault", f"seed={seed}") as sim:
        with Printer.connect(sim.path) as printer:
            # As in _driver: a small job first, so that compiling PackBits is not timed.
            printer.print_job(pack_job(_job(64, 256, 0.02, INKS[:2])), timeout=600)
            t0 = time.perf_counter()
            result = printer.print_job(packed, timeout=600)
            seconds = time.perf_counter() - t0
            return seconds, result.wire_bytes, printer.link.stats


def _limit(ber: float) -> float:
    """The formula's best goodput share at ``ber`` (bands of at most 4608 bytes, 50 ms of line)."""
    from devices.sizing import BAND_OVERHEAD, byte_error_rate, goodput_share, optimal_payload

    q = byte_error_rate(ber)
    return goodput_share(min(optimal_payload(BAND_OVERHEAD, q), 4608), BAND_OVERHEAD, q)


def _noisy_rows(quick: bool) -> list[dict]:
    from devices.driver import pack_job

    height, width, seeds = (96, 640, 2) if quick else (480, 640, 20)
    packed = pack_job(_job(height, width, 0.5, INKS, seed=1))
    rows, clean = [], None
    for ber in (0.0, 1e-6, 1e-5, 1e-4):
        seconds, wire, stats = _noisy_once(packed, ber, seed=1)
        rate = wire / seconds
        clean = clean or rate
        rows.append({"case": f"paced 921600 ber {ber:g}", "MB": round(packed.byte_count / 1e6, 3),
                     "seconds": seconds, "MB/s": packed.byte_count / seconds / 1e6, "wire MB/s": rate / 1e6,
                     "line %": 100 * rate / LINE_BYTES_PER_S, "share %": 100 * rate / clean,
                     "limit %": 100 * _limit(ber) / _limit(0.0), "worst/formula": "",
                     "frames": stats.data_frames_sent, "retrans": stats.retransmissions,
                     "load": round(os.getloadavg()[0], 1)})
    half = pack_job(_job(height, width, 0.5, INKS[:4], seed=2))
    runs = [_noisy_once(half, 1e-4, seed) for seed in range(100, 100 + seeds)]
    formula = half.byte_count / (LINE_BYTES_PER_S * _limit(1e-4))
    times = [r[0] for r in runs]
    median = statistics.median(times)
    rate = half.byte_count / median
    rows.append({"case": f"paced 921600 ber 1e-4 x{seeds} seeds", "MB": round(half.byte_count / 1e6, 3),
                 "seconds": median, "MB/s": rate / 1e6, "wire MB/s": rate / 1e6,
                 "line %": 100 * rate / LINE_BYTES_PER_S, "share %": 100 * rate / clean,
                 "limit %": 100 * _limit(1e-4) / _limit(0.0), "worst/formula": max(times) / formula,
                 "frames": statistics.median(r[2].data_frames_sent for r in runs),
                 "retrans": statistics.median(r[2].retransmissions for r in runs),
                 "load": round(os.getloadavg()[0], 1)})
    return rows


def run(quick: bool = False) -> list[dict]:
    """Measure the four cases; ``quick`` shrinks the jobs to a smoke test."""
    if quick:
        dense, sparse = _job(256, 1024, 0.5, INKS[:4]), _job(256, 1024, 0.02, INKS[:4])
        paced = _job(64, 1024, 0.5, INKS[:2])
        noisy = _job(64, 1024, 0.5, INKS[:2])
        repeats = 1
    else:
        dense, sparse = _job(2048, 4096, 0.5, INKS), _job(2048, 4096, 0.02, INKS)  # 8 MiB raw each
        paced = _job(256, 4096, 0.5, INKS[:4])  # 512 KiB raw: 5.7 s of line at 921600 baud
        noisy = _job(512, 2048, 0.5, INKS[:4])  # 512 KiB raw
        repeats = 3
    return [
        _driver("pty", dense, [], repeats),
        _driver("pty sparse", sparse, [], repeats),
        _driver("pty 921600", paced, ["--baud", "921600"], 1, line_rate=LINE_BYTES_PER_S),
        _driver("pty ber 1e-4", noisy, ["--ber", "1e-4"], 1),
        *_noisy_rows(quick),
    ]
