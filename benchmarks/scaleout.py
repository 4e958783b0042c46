"""Scale-out: pages per minute for a queue of letter pages, local workers vs a 2-worker LocalCluster.

A queue of letter pages (8.5 x 11 in, the PBR gold-and-plastic example at 50 ppi, the
daemon's default cluster mapping, the 57-composite reference ink set, a 150 dpi printer:
1275 x 1650 dots, 8 passes) goes through ``printerd serve`` on a simulated printer three
times: with one local worker process, with two, and with ``[workers] dask = "local:2"`` (a
``LocalCluster`` of two worker processes the daemon starts, TCP on loopback).
``prepare-ahead`` is the queue's length, so the executor, not the lookahead, bounds the
work in flight. Rows:

``cost``
    The cost model's inputs, measured in this process on one page: CPU seconds of the
    mapping and of the halftoning (all swaths), of writing the growing separation folder from
    the planes (what the daemon does for a Dask job), and the bytes that would move per page:
    the document (daemon -> cluster), the packed planes (cluster -> daemon), the error rows
    a swath hands the next one, and the weights (which stay on their worker unless Dask
    moves a swath elsewhere).
``run``
    Per executor: pages per minute from the first submission to the last completion, the
    CPU seconds per page of the daemon and all its descendants (workers, scheduler, nannies,
    simulator) over the run, the
    model's prediction ``60 * min(workers, cores) / (map + halftone + write)`` seconds per
    page beside it, and the bytes the daemon sent to and received from the cluster per page
    (``GET /v1/status`` ``executor.bytes_sent`` / ``bytes_received``), and what the workers
    sent one another (``bytes_between_workers``, polled every 5 s: read after a pause).

The machine is shared (2 cores, other work running): read the ratio of rows of one run, not
the absolute rates. ``--quick``: 4 pages of 1 x 1.3 in at 50 ppi with the clip mapping.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from ._daemon import serve

__all__ = ["run"]

_LETTER_MM = (215.9, 279.4)


def _config(tmp: Path, dpi: int, workers: str, pages: int, method: str) -> str:
    q = json.dumps
    return "\n".join([f"spool = {q(str(tmp / 'spool'))}", f"socket = {q(str(tmp / 'printerd.sock'))}",
                      'socket-mode = "0600"', 'socket-group = ""', f"prepare-ahead = {pages}", workers, "",
                      "[mapping]", f"method = {q(method)}", "",
                      "[printers.sim]", 'device = "sim"', 'inkset = "alps-reference"', f"dpi = {dpi}", ""])


def _cost(doc: bytes, dpi: int, method: str, swath_rows: int) -> dict:
    """CPU seconds and bytes of one page, stage by stage (in this process)."""
    from halftone.folder import GrowingWriter
    from printerd.daemon import tasks
    from printerd.pipeline import HalftoneSettings, MapSettings

    half = HalftoneSettings().as_dict()
    c0 = time.process_time()
    mapped = tasks.map_task(doc, "letter", "alps-reference", MapSettings(method=method).as_dict())
    c1 = time.process_time()
    page = tasks.page_task(mapped, "alps-reference", dpi, half, {})
    height, width = page["shape"]
    step = -(-swath_rows // half["band_rows"]) * half["band_rows"]
    swaths, previous = [], None
    for y0 in range(0, height, step):
        previous = tasks.halftone_swath_task(mapped, "alps-reference", dpi, half, (y0, min(height, y0 + step)),
                                             previous)
        swaths.append(previous)
    c2 = time.process_time()
    with tempfile.TemporaryDirectory() as d:
        with GrowingWriter(Path(d) / "sep", page["print_order"], width, height, dpi=float(dpi)) as w:
            for s in swaths:
                w.write_band(tasks.unpack_planes(s))
    c3 = time.process_time()
    return {"map_s": c1 - c0, "halftone_s": c2 - c1, "write_s": c3 - c2, "document_bytes": len(doc),
            "planes_bytes": sum(s.nbytes for s in swaths), "error_bytes": swaths[0].error.nbytes,
            "swaths": len(swaths), "weights_bytes": int(mapped.weights.nbytes), "dots": f"{width} x {height}"}


def _tree_cpu(root: int) -> float:
    """User + system CPU seconds of process ``root`` and every live descendant (and what they
    reaped), from ``/proc``."""
    tick = os.sysconf("SC_CLK_TCK")
    stats: dict[int, tuple[int, float]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        # fields[1] is ppid; [11..14] utime, stime, cutime, cstime (after the command's ")")
        stats[int(entry)] = (int(fields[1]), sum(int(v) for v in fields[11:15]) / tick)
    tree, todo = set(), [root]
    while todo:
        pid = todo.pop()
        if pid in stats and pid not in tree:
            tree.add(pid)
            todo.extend(p for p, (ppid, _) in stats.items() if ppid == pid)
    return sum(stats[p][1] for p in tree)


def _run_queue(tmp: Path, docs: list[bytes], dpi: int, workers: str, method: str) -> dict:
    tmp.mkdir(parents=True)
    (tmp / "printerd.toml").write_text(_config(tmp, dpi, workers, len(docs), method))

    def cluster_up(status: dict) -> bool:
        ex = status.get("executor") or {}
        return ex.get("kind") != "dask" or len(ex.get("workers") or []) >= 2

    with serve(tmp, timeout=180.0, ready=cluster_up) as (proc, client):
        time.sleep(2.0)  # let the workers finish importing (warm start, as a running daemon is)
        cpu0 = _tree_cpu(proc.pid)
        t0 = time.monotonic()
        jobs = [client.submit(d, title=f"page {i}") for i, d in enumerate(docs)]
        finals = [client.wait(int(j["id"])) for j in jobs]
        wall = time.monotonic() - t0
        cpu = _tree_cpu(proc.pid) - cpu0
        time.sleep(6.0)  # the executor polls the workers' transfer counters every 5 s
        ex = client.status().get("executor") or {}
    bad = [f for f in finals if f.get("state") != "completed"]
    if bad:
        raise RuntimeError(f"a job ended {bad[0].get('state')}: {bad[0].get('message')}; see {tmp / 'printerd.log'}")
    return {"wall_s": wall, "cpu_s": cpu, "executor": ex}


def run(quick: bool = False) -> list[dict]:
    from gamut.document import save
    from gamut.document.examples import gold_and_plastic

    size_mm, ppi, dpi, method, pages = ((25.4, 33.0), 50.0, 150, "clip", 4) if quick \
        else (_LETTER_MM, 50.0, 150, "cluster", 4)
    swath_rows = 512
    tmp = Path(tempfile.mkdtemp(prefix="printerd-scaleout-"))
    try:
        docs = []
        for i in range(pages):
            path = tmp / f"page-{i}.svbrdf"
            save(gold_and_plastic(ppi=ppi, size_mm=size_mm, seed=9 + i), path)
            docs.append(path.read_bytes())
        _cost(docs[0], dpi, method, swath_rows)  # imports and numba's first calls, as a warm worker has them
        cost = _cost(docs[0], dpi, method, swath_rows)
        per_page = cost["map_s"] + cost["halftone_s"] + cost["write_s"]
        cores = os.cpu_count() or 1
        rows: list[dict] = [
            {"row": "cost", "executor": "one page, this process", "pages/min": "", "predicted": "",
             "CPU s/page": round(per_page, 2),
             "detail": f"{size_mm[0]:g} x {size_mm[1]:g} mm at {ppi:g} ppi -> {cost['dots']} dots, {method}; "
                       f"CPU s: map {cost['map_s']:.2f}, halftone {cost['halftone_s']:.2f} ({cost['swaths']} swaths), "
                       f"write {cost['write_s']:.2f}; bytes: document {cost['document_bytes']}, "
                       f"planes {cost['planes_bytes']}, error rows {cost['error_bytes']} per swath, "
                       f"weights {cost['weights_bytes']}",
             "sent/page": cost["document_bytes"], "received/page": cost["planes_bytes"],
             "worker-to-worker/page": ""},
        ]
        for label, workers, n in (("local, 1 process", "workers = 1", 1), ("local, 2 processes", "workers = 2", 2),
                                  ("dask local:2", f'[workers]\ndask = "local:2"\nswath-rows = {swath_rows}', 2)):
            result = _run_queue(tmp / label.replace(" ", "").replace(",", "-").replace(":", ""), docs, dpi,
                                workers, method)
            ex = result["executor"]
            rows.append({"row": "run", "executor": label,
                         "pages/min": round(60.0 * pages / result["wall_s"], 2),
                         "predicted": round(60.0 * min(n, cores) / per_page, 2),
                         "CPU s/page": round(result["cpu_s"] / pages, 2),
                         "detail": f"{pages} pages in {result['wall_s']:.1f} s",
                         "sent/page": round(ex.get("bytes_sent", 0) / pages) if ex.get("kind") == "dask" else "",
                         "received/page": round(ex.get("bytes_received", 0) / pages)
                         if ex.get("kind") == "dask" else "",
                         "worker-to-worker/page": round(ex.get("bytes_between_workers", 0) / pages)
                         if ex.get("kind") == "dask" else ""})
        return rows
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
