"""Whole page through the whole daemon: a letter-size PBR document to the simulated printer.

A letter page (8.5 x 11 in) of the PBR gold-and-plastic example at 150 ppi (1275 x 1650
pixels), the 57-composite reference ink set, a 600 dpi printer (5100 x 6600 dots, 8
passes): ``printerd serve`` runs as a child process on a temporary config whose printer is
``device = "sim"`` (the simulator on a pty, its own process, no line pacing, no recording);
the document goes in through the API (:class:`printerd.client.Client`) and the job is
followed on the event stream. Rows:

``stage``
    seconds in each of the daemon's stages (``validating`` = load and check the document,
    ``mapping``, ``halftoning``, ``printing`` = send), from the first event showing each to
    the next stage's; the printer sends the first pass while the worker halftones
    (``docs/daemon.md``, "Streaming"), so ``halftoning`` is shown to its last report (the
    printing job's ``stage_detail`` carries it) and ``send`` from its first printing event
    to the end, and ``halftoning and send overlap`` is the time both ran;
``to first band``, ``to last band``
    from the submission to the first printing event reporting rows sent (events are the
    daemon's progress reports, so this is an upper bound), and to the job's completion
    (the device's verified JOB_DONE comes right after the last band);
``peak RSS``, ``CPU``
    VmHWM and user + system CPU seconds of every process of the run (the daemon, its
    workers, the simulator, this client), sampled from ``/proc`` every 0.2 s while they
    live. On a loaded machine the CPU seconds say what the wall times would be alone;
    ``CPU workers in STAGE`` splits the workers' CPU seconds by the stage the job showed
    (read at each stage's first event): the mapping's global steps, then the halftoning
    with its per-band mapping (the send runs meanwhile in the daemon and the simulator).

Targets: first band <= 15 s, last band <= 30 s, peak RSS <= 2 GiB in every process. One run
(a page takes tens of seconds); the machine is shared, so read the times as loaded-machine
figures. ``--quick`` prints a 1 x 1.3 in page at 50 ppi on a 150 dpi printer instead.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import threading
import time
from pathlib import Path

from ._daemon import serve

__all__ = ["run", "TARGETS"]

#: Targets of issue 11 (seconds, bytes).
TARGETS = {"first_band_s": 15.0, "last_band_s": 30.0, "peak_rss_bytes": 2 << 30}
_LETTER_MM = (215.9, 279.4)
#: "row N of M" in a printing job's stage_detail (printerd.pipeline.print_folder)
_ROWS = re.compile(r"row (\d+) of \d+")


def _vm_hwm(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of ``pid`` so far (``/proc/PID/stat`` fields 14 and 15)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as fh:
                out += [int(x) for x in fh.read().split()]
    except OSError:
        pass
    return out


def _label(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            args = [a.decode(errors="replace") for a in fh.read().split(b"\0") if a]
    except OSError:
        return f"pid {pid}"
    text = " ".join(args)
    if "-m sim" in text:
        return "simulator"
    if "printerd serve" in text or "-m printerd serve" in text:
        return "daemon"
    if "multiprocessing" in text or "forkserver" in text or "spawn_main" in text:
        return "worker"
    return os.path.basename(args[0]) if args else f"pid {pid}"


class _RssSampler(threading.Thread):
    """Peak VmHWM of ``root`` and all its descendants (and of this process), by label."""

    def __init__(self, root: int) -> None:
        super().__init__(name="rss-sampler", daemon=True)
        self.root = root
        self.peaks: dict[int, tuple[str, int]] = {}
        self.cpu: dict[int, float] = {}
        self.stop = threading.Event()

    def workers_cpu(self) -> float:
        """CPU seconds of the worker processes so far (read now)."""
        total = 0.0
        for p, (label, _) in list(self.peaks.items()):
            if label == "worker":
                total += _cpu_seconds(p) or self.cpu.get(p, 0.0)
        return total

    def sample(self) -> None:
        pids, todo = [], [self.root]
        while todo:
            p = todo.pop()
            pids.append(p)
            todo += _children(p)
        pids.append(os.getpid())
        for p in pids:
            hwm = _vm_hwm(p)
            if hwm is None:
                continue
            label = "client (this benchmark)" if p == os.getpid() else _label(p)
            cpu = _cpu_seconds(p)
            if cpu is not None:
                self.cpu[p] = max(self.cpu.get(p, 0.0), cpu)
            old = self.peaks.get(p, (label, 0))
            self.peaks[p] = (old[0] if old[0] != f"pid {p}" else label, max(old[1], hwm))

    def run(self) -> None:
        while not self.stop.wait(0.2):
            self.sample()


def _config(tmp: Path, dpi: int) -> str:
    q = json.dumps
    return "\n".join([f"spool = {q(str(tmp / 'spool'))}", f"socket = {q(str(tmp / 'printerd.sock'))}",
                      'socket-mode = "0600"', 'socket-group = ""', "", "[printers.sim]", 'device = "sim"',
                      'inkset = "alps-reference"', f"dpi = {dpi}", ""])


def _follow(client, doc_path: Path, sampler: "_RssSampler"):
    """Submit the page and follow its job on the event stream to the end."""
    body = doc_path.read_bytes()
    t0 = time.monotonic()
    job = client.submit(body, printer="sim", title="letter.svbrdf")
    t_accepted = time.monotonic() - t0
    first_seen: dict[str, float] = {}
    stage_cpu: dict[str, float] = {}  # workers' CPU seconds at each stage's first event
    first_band = None
    halftone_end = None

    def on_event(event: dict) -> None:
        nonlocal first_band, halftone_end
        j = event["job"]
        now = time.monotonic() - t0
        if (j.get("stage") or "") not in first_seen:
            first_seen[j.get("stage") or ""] = now
            stage_cpu[j.get("stage") or ""] = sampler.workers_cpu()
        if j.get("stage") == "halftoning" or "; halftoning " in (j.get("stage_detail") or ""):
            halftone_end = now
        m = _ROWS.search(j.get("stage_detail") or "")
        if first_band is None and j.get("stage") == "printing" and m and int(m.group(1)) > 0:
            first_band = now

    final = client.wait(int(job["id"]), on_event=on_event)
    t_done = time.monotonic() - t0
    sampler.sample()
    stage_cpu["done"] = sampler.workers_cpu()
    return final, t_accepted, t_done, first_seen, stage_cpu, first_band, halftone_end


def run(quick: bool = False) -> list[dict]:
    from gamut.document import save
    from gamut.document.examples import gold_and_plastic

    size_mm, ppi, dpi = ((25.4, 33.0), 50.0, 150) if quick else (_LETTER_MM, 150.0, 600)
    tmp = Path(tempfile.mkdtemp(prefix="printerd-bench-"))
    doc_path = tmp / "letter.svbrdf"
    save(gold_and_plastic(ppi=ppi, size_mm=size_mm), doc_path)
    (tmp / "printerd.toml").write_text(_config(tmp, dpi))
    with serve(tmp) as (proc, client):
        sampler = _RssSampler(proc.pid)
        sampler.start()
        try:
            final, t_accepted, t_done, first_seen, stage_cpu, first_band, halftone_end = _follow(
                client, doc_path, sampler)
        finally:
            sampler.stop.set()
    if final.get("state") != "completed":
        raise RuntimeError(f"the job ended {final.get('state')}: {final.get('message')}; see {tmp / 'printerd.log'}")
    shutil.rmtree(tmp, ignore_errors=True)  # the spool holds the page's separations (tens of MB)
    order = ["validating", "mapping", "halftoning", "printing"]
    seen = [(s, first_seen[s]) for s in order if s in first_seen] + [("done", t_done)]
    rows: list[dict] = [{"measure": "page", "value": f"{size_mm[0]:g} x {size_mm[1]:g} mm at {ppi:g} ppi, "
                                                      f"{dpi} dpi", "target": "", "met": ""},
                        {"measure": "submit -> accepted (s)", "value": round(t_accepted, 3), "target": "", "met": ""}]
    ends = {s: t_next for (s, _), (_, t_next) in zip(seen, seen[1:])}
    if "halftoning" in ends and halftone_end is not None:
        ends["halftoning"] = max(ends["halftoning"], halftone_end)
    for s, t in seen[:-1]:
        name = {"validating": "load + validate", "printing": "send"}.get(s, s)
        rows.append({"measure": f"stage {name} (s)", "value": round(ends[s] - t, 2), "target": "", "met": ""})
    if "halftoning" in ends and "printing" in first_seen:
        overlap = max(0.0, ends["halftoning"] - first_seen["printing"])
        rows.append({"measure": "halftoning and send overlap (s)", "value": round(overlap, 2), "target": "",
                     "met": ""})
    # the workers' CPU from the mapping's first event to the halftoning's, and from there to
    # the end (the halftoning, with the per-band mapping; the workers idle once it is done)
    for s, s_next in (("mapping", "halftoning"), ("halftoning", "done")):
        if s in stage_cpu and s_next in stage_cpu:
            rows.append({"measure": f"CPU workers in {s} (s)", "value": round(stage_cpu[s_next] - stage_cpu[s], 1),
                         "target": "", "met": ""})
    fb = first_band if first_band is not None else first_seen.get("printing")
    rows.append({"measure": "submit -> first band (s)", "value": round(fb, 2) if fb is not None else "n/a",
                 "target": TARGETS["first_band_s"], "met": fb is not None and fb <= TARGETS["first_band_s"]})
    rows.append({"measure": "submit -> last band (s)", "value": round(t_done, 2), "target": TARGETS["last_band_s"],
                 "met": t_done <= TARGETS["last_band_s"]})
    for pid, (label, hwm) in sorted(sampler.peaks.items(), key=lambda kv: -kv[1][1]):
        rows.append({"measure": f"peak RSS {label} [{pid}] (MiB)", "value": round(hwm / 2**20, 1),
                     "target": TARGETS["peak_rss_bytes"] // 2**20, "met": hwm <= TARGETS["peak_rss_bytes"]})
    for pid, (label, _) in sorted(sampler.peaks.items(), key=lambda kv: -sampler.cpu.get(kv[0], 0.0)):
        if sampler.cpu.get(pid, 0.0) >= 0.05:
            rows.append({"measure": f"CPU {label} [{pid}] (s)", "value": round(sampler.cpu[pid], 1),
                         "target": "", "met": ""})
    return rows
