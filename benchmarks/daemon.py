"""The daemon under load, through its API: a real ``printerd serve`` with a simulated printer.

Cases (each row: ``n`` samples, median and 99th percentile in milliseconds, the target):

``accept 10 MB``
    submit-to-accepted latency of a 10 MB document (the 201 comes after the document is
    fsynced in the spool and the job committed to the journal) while 200 jobs are queued
    (held, so they stay queued) and ``status`` is polled; target p99 <= 100 ms.
``status under load``
    ``GET /v1/status`` latency, polled from another client during those uploads;
    target p99 <= 20 ms. ``status, 200 queued, no uploads`` is the same without the
    uploads, for comparison.
``small jobs``
    ``jobs/s``: small documents (8 x 6 px) submitted together and followed to
    ``completed``: validation, mapping, halftoning and printing on the simulator over its
    pty, the whole daemon. Mapped with the ``clip`` method, so that the row measures the
    daemon (the paper's ``cluster`` costs seconds per document whatever its size: see the
    ``svbrdf`` benchmark).

Where an acceptance's time goes is in the daemon's log (``printerd serve -v``): ``read``
(the body off the socket), ``queued`` (waiting for the submission pool) and ``spooled`` (the
engine's fsynced write and journal commit, which dominates on an ordinary disk).

With few samples the 99th percentile is close to the maximum (numpy's linear
interpolation). The machine is shared: compare within one run.
"""

from __future__ import annotations

import shutil
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

__all__ = ["run"]

QUEUED = 200
BIG_BYTES = 10_000_000


def _big_document(target_bytes: int) -> bytes:
    """A valid ``.svbrdf`` of about ``target_bytes``: two materials, noise weights (incompressible)."""
    from gamut.document import Page, basis_document, save

    side = int(np.sqrt(target_bytes / 8))  # float32, two channels: 8 bytes a pixel
    rng = np.random.default_rng(0)
    a = rng.random((side, side), dtype=np.float32)
    weights = np.stack([a, 1 - a], axis=-1)
    doc = basis_document(Page.from_pixels(side, side, 300),
                         {"paper": ("lambert", {"albedo": 0.85}), "ink": ("lambert", {"albedo": 0.1})}, weights)
    with tempfile.TemporaryDirectory() as d:
        save(doc, Path(d) / "big.svbrdf")
        return (Path(d) / "big.svbrdf").read_bytes()


def _row(case: str, samples: list[float], target: str, rate: float | str = "") -> dict:
    ms = np.asarray(samples) * 1000
    return {"case": case, "n": len(samples), "median ms": float(np.median(ms)),
            "p99 ms": float(np.percentile(ms, 99)), "target": target, "jobs/s": rate}


def run(quick: bool = False) -> list[dict]:
    """Measure the three cases; ``quick`` shrinks the queue and the sample counts."""
    from printerd.client import Client
    from printerd.testing import QUICK_MAPPING, DaemonProcess, small_document

    queued, uploads, small_jobs = (20, 3, 3) if quick else (QUEUED, 30, 20)
    big = _big_document(2_000_000 if quick else BIG_BYTES)
    small = [small_document(seed) for seed in range(4)]
    root = Path(tempfile.mkdtemp(prefix="pdbench-"))
    printers = ('[printers.sim]\ndevice = "sim"\ninkset = "alps-reference"\ndpi = 150\n'
                'sim-options = ["--sheets", "100000"]\n')  # no recording; paper for every job
    try:
        with DaemonProcess(root, extra='max-document-size = "64M"\n' + QUICK_MAPPING, printers=printers) as daemon:
            client = daemon.client()

            def queue_one(i: int) -> dict:
                return Client(daemon.socket).submit(small[i % len(small)], hold=True, title=f"queued-{i}")

            with ThreadPoolExecutor(20) as pool:
                held = list(pool.map(queue_one, range(queued)))

            idle_times = []  # the same queue, no uploads: what the uploads cost status
            for _ in range(20 if quick else 100):
                t0 = time.perf_counter()
                client.status()
                idle_times.append(time.perf_counter() - t0)
                time.sleep(0.01)

            status_times: list[float] = []
            stop = threading.Event()

            def poll_status() -> None:
                poller = Client(daemon.socket)
                while not stop.is_set():
                    t0 = time.perf_counter()
                    poller.status()
                    status_times.append(time.perf_counter() - t0)
                    time.sleep(0.01)

            thread = threading.Thread(target=poll_status, daemon=True)
            thread.start()
            accept_times = []
            try:
                client.submit(big, hold=True, title="warm-up")
                for i in range(uploads):
                    t0 = time.perf_counter()
                    held.append(client.submit(big, hold=True, title=f"big-{i}"))
                    accept_times.append(time.perf_counter() - t0)
            finally:
                stop.set()
                thread.join()
            for job in client.jobs():
                client.cancel(job["id"])

            t0 = time.perf_counter()
            ids = {client.submit(small[i % len(small)], title=f"small-{i}")["id"] for i in range(small_jobs)}
            while True:
                states = {j["id"]: j["state"] for j in client.jobs(all=True) if j["id"] in ids}
                if all(s in ("completed", "aborted", "canceled") for s in states.values()):
                    break
                time.sleep(0.05)
            seconds = time.perf_counter() - t0
            failed = [i for i, s in states.items() if s != "completed"]
            if failed:
                raise RuntimeError(f"small jobs did not complete: {failed}")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    size = f"{len(big) / 1e6:.0f} MB"
    return [
        _row(f"accept {size}, {queued} queued", accept_times, "p99 <= 100 ms"),
        _row("status under load", status_times, "p99 <= 20 ms"),
        _row(f"status, {queued} queued, no uploads", idle_times, ""),
        {"case": f"small jobs x{small_jobs}", "n": small_jobs, "median ms": seconds / small_jobs * 1000,
         "p99 ms": "", "target": "", "jobs/s": small_jobs / seconds},
    ]
