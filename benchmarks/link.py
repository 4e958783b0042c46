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

The raw link alone (no driver, no simulator) is ``python -m benchmarks link_raw``. Times are
medians of repeats (``benchmarks.median_time``); the machine is shared.
"""

from __future__ import annotations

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
            "frames": stats.data_frames_sent, "retrans": stats.retransmissions}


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
    ]
