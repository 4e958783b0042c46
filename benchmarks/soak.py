"""Soak: the whole daemon for many jobs, with everything an installation meets, then its books checked.

``python -m benchmarks soak [--jobs N | --hours H] [--seed S] [--no-cups] [--json]``

One ``printerd serve`` with three simulated printers on stable ``--link`` ttys the harness
runs itself, so that they outlive the daemon and can be faulted, killed and restarted:
``clean`` (150 dpi), ``noisy`` (100 dpi, bit errors on the line: ``--ber``) and ``gallery``
(the paper's ``cluster`` mapping, a few jobs; the others use ``clip`` so that the soak measures
the service, not the mapping). Jobs come from the local API (:mod:`printerd.client`), from a
real private cupsd (:mod:`printerd.cups.testing`) through the backend ``printerd cups install``
writes, and from the IPP front (``[ipp] listen`` on loopback, Print-Job over HTTP encoded with
:mod:`printerd.fronts.ipp.encoding`), in a seeded random mix of tiny good documents and hostile ones
(truncated, not a zip, a missing member, NaN in a curve table) plus 1x1 px documents (valid:
they must print). Between submissions, at random: cancels, holds and releases; device faults
(the printer's simulator restarted with ``--fault paper-out|jam|cover-open|disconnect@pass=0,row=2``,
or SIGKILLed and started again); the daemon SIGTERMed and restarted, or SIGKILLed (its worker
pool ended after it) and restarted. An operator thread resumes stopped printers, re-enables
CUPS queues and samples the daemon's RSS and open descriptors.

Every job's title names its submission (``soak-17``), so a job the daemon accepted while its
client's connection died is still accounted for. At the end, after every held job is released
and every job has ended, the invariants (:func:`check`):

- every submission the daemon acknowledged is a job, and no submission is more than one job;
- every job is terminal, with the state and reason of what was done to it: canceled (a cancel
  answered 200) -> ``canceled`` ``job-canceled-by-user``; hostile -> ``aborted``
  ``document-format-error``; otherwise ``completed``; never ``aborted-by-system``;
- every completed job's recording (the simulator's ``--record`` folder ``job-<printed id>``)
  equals the separations :func:`printerd.pipeline` makes from its document with its printer's
  settings, bit for bit, and every complete recording belongs to exactly one completed job;
- each CUPS job ended, in the state of its daemon job;
- the daemon's memory and descriptors are flat: over the longest daemon lifetime (one process;
  samples once it has run 10 s), the last quarter's median RSS is within 20 % of the second quarter's and
  its median descriptor count at most 8 above it;
- the journal passes ``PRAGMA integrity_check``.

The table gives jobs by origin and outcome, faults injected (and fired, from the simulators'
logs) by kind, restarts, kills, RSS and descriptors (first, last, max) and wall time. Exit
status 1 when an invariant fails (each violation names the job and what was wrong).
"""

from __future__ import annotations

import argparse
import dataclasses
import http.client
import io
import json
import os
import random
import re
import shutil
import signal
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SoakSettings", "Soak", "soak", "check", "format_result", "add_arguments", "run", "exit_status"]

TERMINAL = ("completed", "aborted", "canceled")
FAULT_KINDS = ("paper-out", "jam", "cover-open", "disconnect", "sim-kill")
GOOD_SIZES = ((8, 6), (12, 9), (16, 4), (5, 7), (20, 10))
HOSTILE_KINDS = ("truncated", "not-a-zip", "wrong-member", "nan-curve")
SIMPLE_PRINTERS = ("clean", "noisy")
IPP_PRINT_JOB = 0x0002


@dataclass
class SoakSettings:
    """What a soak does.

    Attributes
    ----------
    jobs : int
        Submissions (besides one warm-up job per printer); ignored when ``hours`` is set.
    hours : float, optional
        Submit until this much time has passed instead.
    seed : int
        Seed of every random choice (documents, origins, actions, fault moments).
    cups : bool
        Submit through a private cupsd too (needs root and Debian's cups; skipped with the
        reason in the result otherwise).
    faults_each, restarts, kills : int, optional
        How many of each device fault, daemon SIGTERM restarts and ``kill -9`` (default:
        one per 40, 100 and 100 jobs, at least one each), spread over the run.
    max_live : int
        Submissions wait while this many jobs are unfinished (the pace is the service's).
    ber : float
        The noisy printer's bit-error rate.
    """

    jobs: int = 200
    hours: float | None = None
    seed: int = 0
    cups: bool = True
    faults_each: int | None = None
    restarts: int | None = None
    kills: int | None = None
    max_live: int = 6
    ber: float = 2e-5
    end_timeout: float = 600.0


@dataclass
class Submission:
    """One job the harness meant to submit (``soak-INDEX``) and what was done to it."""

    index: int
    origin: str  # api, ipp, cups
    printer: str
    document: str  # good-WxH, one-px, or a hostile kind
    hold: bool = False
    acknowledged: bool = False  # 201 / IPP job-id / CUPS request id
    refused: str = ""  # the daemon or CUPS said no at submission (hostile over IPP, 503, ...)
    job_id: int | None = None
    cups_job: int | None = None
    canceled: bool = False  # a cancel was answered 200
    held: int = 0  # holds answered 200
    released: int = 0

    @property
    def title(self) -> str:
        return f"soak-{self.index}"

    @property
    def hostile(self) -> bool:
        return self.document in HOSTILE_KINDS


# -- documents --------------------------------------------------------------------------------

def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def _table_document(folder: Path, foil: np.ndarray, members: str = "curves/foil.npy") -> bytes:
    """A basis document with a curve-table material (``foil``), its table stored as ``members``."""
    from gamut.document.images import write_image

    w, h = 8, 6
    weights = np.zeros((h, w, 2), np.float32)
    weights[..., 0] = np.linspace(0, 1, w)
    weights[..., 1] = 1 - weights[..., 0]
    write_image(folder / "w.exr", weights)
    manifest = {"format": "printerd-svbrdf", "version": 1,
                "page": {"width_px": w, "height_px": h, "ppi": 50.0, "width_mm": w * 0.508, "height_mm": h * 0.508},
                "n_theta": 90, "form": "basis",
                "materials": [{"name": "paper", "model": "lambert", "params": {"albedo": 0.8}},
                              {"name": "foil", "table": "curves/foil.npy"}],
                "weights": [{"member": "maps/w.exr", "colorspace": "linear", "materials": ["paper", "foil"]}]}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("manifest.json", json.dumps(manifest))
        z.writestr("maps/w.exr", (folder / "w.exr").read_bytes())
        z.writestr(members, _npy(foil))
    return buf.getvalue()


def make_documents(folder: Path) -> dict[str, bytes]:
    """The documents by name: good ones of :data:`GOOD_SIZES`, a 1x1 px one, the hostile ones."""
    from printerd.testing import small_document

    docs = {f"good-{w}x{h}": small_document(k, (w, h)) for k, (w, h) in enumerate(GOOD_SIZES)}
    docs["one-px"] = small_document(99, (1, 1))
    good = docs["good-12x9"]
    docs["truncated"] = good[: len(good) * 2 // 3]
    docs["not-a-zip"] = bytes(random.Random(5).randrange(256) for _ in range(3000))
    foil = np.full((90, 3), 0.3)
    docs["wrong-member"] = _table_document(folder, foil, members="curves/fo1l.npy")
    foil[17, 2] = np.nan
    docs["nan-curve"] = _table_document(folder, foil)
    return docs


def expected_separations(config_path: Path, docs: dict[str, bytes], folder: Path) -> dict[tuple[str, str], object]:
    """(printer, document) -> the separations the pipeline makes, with the daemon's settings."""
    import halftone
    from printerd import pipeline
    from printerd.daemon.config import load_config

    config = load_config(config_path)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for p in config.printers:
        mapping = p.mapping or config.mapping
        settings = p.halftone or config.halftone
        for name, data in docs.items():
            if name in HOSTILE_KINDS:
                continue
            src = folder / f"{name}.svbrdf"
            src.write_bytes(data)
            try:
                mapped = pipeline.map_document(src, p.inkset, mapping)
            except Exception as exc:  # noqa: BLE001 - a valid document the pipeline cannot print: say so
                out[(p.name, name)] = exc
                continue
            sep = pipeline.halftone_to_folder(mapped, p.inkset, folder / f"expected-{p.name}-{name}", dpi=p.dpi,
                                              settings=settings)
            out[(p.name, name)] = halftone.read_separations(sep)
    return out


# -- IPP --------------------------------------------------------------------------------------

def ipp_print_job(port: int, printer: str, document: bytes, title: str, user: str = "soak") -> tuple[int | None, str]:
    """Print-Job over HTTP to the IPP front; ``(job id, "")`` or ``(None, why it was refused)``."""
    from printerd.fronts.ipp.encoding import Message, Tag, decode, encode

    uri = f"ipp://127.0.0.1:{port}/ipp/print/{printer}"
    msg = Message(version=(2, 0), code=IPP_PRINT_JOB, request_id=1, data=document)
    op = msg.new_group(Tag.OPERATION)
    op.add("attributes-charset", Tag.CHARSET, "utf-8")
    op.add("attributes-natural-language", Tag.LANGUAGE, "en")
    op.add("printer-uri", Tag.URI, uri)
    op.add("requesting-user-name", Tag.NAME, user)
    op.add("job-name", Tag.NAME, title)
    op.add("document-format", Tag.MIME_TYPE, "application/vnd.printerd.svbrdf+zip")
    body = encode(msg)
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    try:
        conn.request("POST", f"/ipp/print/{printer}", body=body, headers={"Content-Type": "application/ipp"})
        response = conn.getresponse()
        data = response.read()
    finally:
        conn.close()
    if response.status != 200:
        return None, f"HTTP {response.status}"
    answer = decode(data)
    if answer.code >= 0x0100:
        op = answer.group(Tag.OPERATION)
        message = op.get("status-message") if op is not None else None
        return None, f"IPP status 0x{answer.code:04x}: {message.value if message else ''}"
    job = answer.group(Tag.JOB)
    return int(job.get("job-id").value), ""


# -- process probes ---------------------------------------------------------------------------

def _rss_and_fds(pid: int) -> tuple[int, int] | None:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    m = re.search(r"^VmRSS:\s+(\d+) kB", status, re.M)
    return (int(m.group(1)) * 1024 if m else 0), fds


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the soak ---------------------------------------------------------------------------------

@dataclass
class Soak:
    """The state of one run: what was submitted, done and seen (``result()`` summarises it)."""

    settings: SoakSettings
    root: Path
    submissions: dict[int, Submission] = field(default_factory=dict)
    faults_injected: Counter = field(default_factory=Counter)
    faults_fired: Counter = field(default_factory=Counter)
    actions: Counter = field(default_factory=Counter)
    samples: list[dict] = field(default_factory=list)
    lifetimes: int = 0
    cups_skipped: str = ""
    wrong_device: dict = field(default_factory=dict)  # printer -> the IEEE 1284 id of another device
    notes: list[str] = field(default_factory=list)


class _Harness:
    """Runs a :class:`Soak`: the daemon, the simulators, cupsd, the submitters and the operator."""

    def __init__(self, settings: SoakSettings, root: Path) -> None:
        self.s = settings
        self.root = root
        self.state = Soak(settings, root)
        self.rng = random.Random(settings.seed)
        self.lock = threading.Lock()
        self.sims: dict[str, object] = {}
        self.daemon = None
        self.cupsd = None
        self.ipp_port = _free_port()
        self.stop_operator = threading.Event()
        self.daemon_started = 0.0
        self.armed: list[str] = []  # printers whose simulator has a device fault waiting

    # -- set-up ---------------------------------------------------------------------------
    def sim_args(self, name: str) -> list[str]:
        dpi = {"clean": 150, "noisy": 100, "gallery": 100}[name]
        args = ["--record", str(self.root / f"printed-{name}"), "--dpi", str(dpi), str(dpi), "--serial", self.serial(name),
                "--link", str(self.root / f"{name}.tty"), "--sheets", "100000", "-v", "--fault", "reload=0.3"]
        if name == "noisy":
            args += ["--ber", f"{self.s.ber:g}", "--fault", f"seed={self.s.seed}"]
        return args

    def serial(self, name: str) -> str:
        """The serial number printer ``name``'s simulator reports: this run's own, so that a
        daemon connected to some other simulator (a tty name reused) is seen."""
        return f"SOAK{os.getpid()}{self.printers.index(name)}"

    def start_sim(self, name: str, *faults: str) -> None:
        from sim.testing import SimProcess

        args = self.sim_args(name)
        for f in faults:
            args += ["--fault", f]
        self.sims[name] = SimProcess(*args, startup_timeout=120).start()

    def stop_sim(self, name: str, *, kill: bool = False) -> None:
        sim = self.sims.pop(name)
        if kill:
            sim.power_cut()  # its tty link first: SimProcess.power_cut says why
        self._count_fired(sim.log())
        sim.stop()

    def _count_fired(self, log: str) -> None:
        for m in re.finditer(r"fault: ([\w-]+) at pass", log):
            self.state.faults_fired[m.group(1).replace("_", "-")] += 1

    def config_text(self) -> str:
        printers = "".join(
            f'[printers.{name}]\ndevice = "{self.root / f"{name}.tty"}"\ninkset = "alps-reference"\n'
            f'dpi = {dpi}\nreconnect-timeout = 5\n'
            + ('[printers.gallery.mapping]\nmethod = "cluster"\nclusters = 4\n' if name == "gallery" else "") + "\n"
            for name, dpi in (("clean", 150), ("noisy", 100), ("gallery", 100)))
        return printers

    def start_daemon(self) -> None:
        from printerd.testing import QUICK_MAPPING, DaemonProcess

        if self.daemon is None:
            self.daemon = DaemonProcess(
                self.root / "daemon", socket_group="lp" if self._lp_exists() else "",
                extra=f'socket-mode = "0660"\nretention = "30d"\n{QUICK_MAPPING}\n[ipp]\nlisten = "127.0.0.1:{self.ipp_port}"\n',
                printers=self.config_text(), verbose=True)
        self.daemon.start(timeout=300, connected=False)
        self.daemon_started = time.monotonic()
        self.state.lifetimes += 1

    @staticmethod
    def _lp_exists() -> bool:
        import grp

        try:
            grp.getgrnam("lp")
            return True
        except KeyError:
            return False

    def start_cupsd(self) -> None:
        from printerd.cups.testing import Cupsd, CupsdUnavailable, cupsd_missing_reason, python_for

        reason = cupsd_missing_reason()
        if reason is None:
            try:
                python = python_for("lp")
                self.cupsd = Cupsd().start()
            except (CupsdUnavailable, KeyError) as exc:
                reason = str(exc)
        if reason:
            self.state.cups_skipped = reason
            return
        from printerd.testing import SOURCE_ROOT

        env = dict(self.cupsd.env, PYTHONPATH=str(SOURCE_ROOT))
        for name in self.printers:
            r = subprocess.run([sys.executable, "-m", "printerd", "cups", "install", "--printer", name,
                                "--queue", f"soak-{name}", "--serverbin", str(self.cupsd.serverbin),
                                "--serverroot", str(self.cupsd.serverroot), "--python", python,
                                "--socket", str(self.daemon.socket)],
                               env=env, capture_output=True, text=True, timeout=120)
            if r.returncode != 0:
                raise RuntimeError(f"printerd cups install --printer {name} failed: {r.stderr.strip()}")
        self.cupsd.restart()  # it reads the MIME files at start

    printers = ("clean", "noisy", "gallery")

    # -- the operator ---------------------------------------------------------------------
    def operator(self) -> None:
        """Resume stopped printers, re-enable CUPS queues, sample the daemon's RSS and fds."""
        from printerd.client import Client, ClientError

        last_enable = 0.0
        stopped_since: dict[str, float] = {}
        while not self.stop_operator.wait(0.5):
            daemon = self.daemon
            if daemon is None or not daemon.alive():
                continue
            pid = daemon.process.pid
            probe = _rss_and_fds(pid)
            if probe is not None:
                self.state.samples.append({"t": time.monotonic(), "pid": pid, "lifetime": self.state.lifetimes,
                                           "age": time.monotonic() - self.daemon_started,
                                           "rss": probe[0], "fds": probe[1]})
            client = Client(daemon.socket, timeout=10)
            try:
                for p in client.printers():
                    serial = f"SN:{self.serial(p['name'])};" if p["name"] in self.printers else ""
                    if p["connected"] and serial and serial not in (p.get("ieee1284_id") or ""):
                        self.state.wrong_device.setdefault(p["name"], p.get("ieee1284_id"))
            except ClientError:
                pass
            try:
                # A job stays processing-stopped after its condition cleared until the
                # operator's resume (auto-resume is off); the printer then says "processing".
                stopped = {j["printer"] for j in client.jobs() if j["state"] == "processing-stopped"}
                for name in self.printers:
                    if name not in stopped:
                        stopped_since.pop(name, None)
                    elif time.monotonic() - stopped_since.setdefault(name, time.monotonic()) > 0.8:
                        client.resume(name)
                        self.state.actions["operator resume"] += 1
                        stopped_since.pop(name, None)
            except ClientError:
                pass
            if self.cupsd is not None and time.monotonic() - last_enable > 3:
                last_enable = time.monotonic()
                for name in self.printers:
                    self.cupsd.run("cupsenable", f"soak-{name}", check=False)

    # -- actions --------------------------------------------------------------------------
    def client(self):
        from printerd.client import Client

        return Client(self.daemon.socket, timeout=60)

    def submit(self, sub: Submission, data: bytes) -> None:
        from printerd.client import ApiError, ClientError

        self.state.submissions[sub.index] = sub
        if sub.origin == "api":
            try:
                job = self.client().submit(data, printer=sub.printer, title=sub.title, hold=sub.hold, origin="soak")
                sub.acknowledged, sub.job_id = True, job["id"]
            except ApiError as exc:
                sub.refused = f"{exc.status} {exc.code}: {exc.message}"
            except ClientError as exc:
                sub.refused = f"unreachable: {exc}"
        elif sub.origin == "ipp":
            try:
                job_id, why = ipp_print_job(self.ipp_port, sub.printer, data, sub.title)
            except (OSError, http.client.HTTPException, ValueError) as exc:
                job_id, why = None, f"{type(exc).__name__}: {exc}"
            sub.acknowledged, sub.job_id, sub.refused = job_id is not None, job_id, why
            if job_id is not None and sub.hold:
                self.hold(sub)
        else:
            path = self.root / "docs" / f"{sub.title}.svbrdf"
            path.write_bytes(data)
            path.chmod(0o644)
            r = self.cupsd.run("lp", "-d", f"soak-{sub.printer}", "-t", sub.title, "-U", "soak", str(path), check=False)
            if r.returncode == 0 and r.stdout.startswith("request id is "):
                sub.acknowledged, sub.cups_job = True, int(r.stdout.split()[3].rsplit("-", 1)[1])
            else:
                sub.refused = f"lp exit {r.returncode}: {r.stderr.strip()}"

    def _job_of(self, sub: Submission) -> int | None:
        if sub.job_id is None and sub.cups_job is not None:
            try:
                for j in self.client().jobs(all=True):
                    if j.get("origin") == f"cups:{sub.cups_job}":
                        sub.job_id = j["id"]
            except Exception:  # noqa: BLE001 - the daemon may be restarting
                return None
        return sub.job_id

    def hold(self, sub: Submission) -> None:
        from printerd.client import ClientError

        job_id = self._job_of(sub)
        if job_id is None:
            return
        try:
            self.client().hold(job_id)
            sub.held += 1
            self.state.actions["hold"] += 1
        except ClientError:
            self.state.actions["hold refused"] += 1

    def random_action(self) -> None:
        from printerd.client import ClientError

        live = [s for s in self.state.submissions.values() if s.acknowledged and not s.canceled]
        if not live:
            return
        what = self.rng.choices(("cancel", "hold", "release"), (3, 2, 4))[0]
        if what == "release":  # of a job held at submission or since (the daemon says whether it still is)
            live = [s for s in live if s.hold or s.held > s.released] or live
        sub = self.rng.choice(live)
        job_id = self._job_of(sub)
        if job_id is None:
            return
        try:
            if what == "cancel":
                self.client().cancel(job_id)
                sub.canceled = True
            elif what == "hold":
                self.client().hold(job_id)
                sub.held += 1
            else:
                self.client().release(job_id)
                sub.released += 1
            self.state.actions[what] += 1
        except ClientError:
            self.state.actions[f"{what} refused"] += 1

    def cancel_newest(self) -> None:
        """Cancel the newest unfinished job (most often still pending)."""
        from printerd.client import ClientError

        try:
            jobs = self.client().jobs()
        except ClientError:
            return
        subs = {s.title: s for s in self.state.submissions.values()}
        for job in reversed(jobs):
            sub = subs.get(job["title"])
            if sub is not None and not sub.canceled:
                try:
                    self.client().cancel(job["id"])
                    sub.canceled, sub.job_id = True, job["id"]
                    self.state.actions["cancel"] += 1
                except ClientError:
                    self.state.actions["cancel refused"] += 1
                return

    def fault(self, kind: str) -> None:
        name = self.rng.choice(self.printers[:2] if kind != "sim-kill" else self.printers)
        self.state.faults_injected[kind] += 1
        if kind == "sim-kill":
            self.stop_sim(name, kill=True)
            self.start_sim(name)
        else:
            self.stop_sim(name)
            self.start_sim(name, f"{kind}@pass=0,row=2")
            self.armed.append(name)

    def restart_daemon(self, *, kill: bool) -> None:
        from printerd.testing import descendants

        if kill:
            orphans = descendants(self.daemon.process.pid)
            self.daemon.kill()
            for pid in orphans:  # the worker pool outlives a SIGKILLed daemon
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
            self.state.actions["kill -9"] += 1
        else:
            status = self.daemon.stop(timeout=120)
            self.state.actions["SIGTERM restart"] += 1
            if status not in (0, None):
                self.state.notes.append(f"the daemon exited {status} on SIGTERM")
        self.start_daemon()

    def live_count(self) -> int:
        """Unfinished jobs that will end on their own (held ones wait for a release, which a
        random action or the end gives them: counting them could stop the submissions for good)."""
        try:
            return sum(j["state"] != "pending-held" for j in self.client().jobs())
        except Exception:  # noqa: BLE001
            return 0

    # -- the run --------------------------------------------------------------------------
    def run(self) -> Soak:
        s, rng = self.s, self.rng
        operator = threading.Thread(target=self.operator, name="soak-operator", daemon=True)
        t0 = time.monotonic()
        self.final_jobs, self.cups_jobs = [], {}
        try:
            (self.root / "docs").mkdir(mode=0o755)
            docs = make_documents(self.root)
            for name in self.printers:
                self.start_sim(name)
            self.start_daemon()
            self.expected = expected_separations(self.daemon.config, docs, self.root / "expected")
            if s.cups:
                self.start_cupsd()
            else:
                self.state.cups_skipped = "--no-cups"
            operator.start()
            index = 0
            for name in self.printers:  # warm-up: the workers compile their kernels
                sub = Submission(index, "api", name, "good-8x6")
                self.submit(sub, docs[sub.document])
                index += 1
            self.wait_all(timeout=600)
            n = s.jobs
            events = self.schedule(n)
            origins = ["api", "ipp"] + (["cups"] if self.cupsd is not None else [])
            deadline = t0 + s.hours * 3600 if s.hours else None
            step = 0
            while (step < n) if deadline is None else (time.monotonic() < deadline):
                while self.live_count() >= s.max_live:
                    time.sleep(0.1)
                r = rng.random()
                document = (rng.choice(HOSTILE_KINDS) if r < 0.15 else "one-px" if r < 0.2 else
                            f"good-{'x'.join(map(str, rng.choice(GOOD_SIZES)))}")
                printer = rng.choices(self.printers, (10, 10, 1))[0]
                if self.armed:  # a good job onto the printer whose fault is armed, so that it fires
                    printer, document = self.armed.pop(0), f"good-{'x'.join(map(str, GOOD_SIZES[1]))}"
                origin = rng.choice(origins)
                # held at submission through the API and IPP (a CUPS job is held, if at all, by
                # the random holds at the daemon: a hold in CUPS would keep it from the daemon)
                sub = Submission(index, origin, printer, document, hold=rng.random() < 0.1 and origin != "cups")
                self.submit(sub, docs[document])
                index += 1
                if rng.random() < 0.25:
                    self.random_action()
                for event in (events.get(step, []) if deadline is None else self.random_events()):
                    if event in FAULT_KINDS:
                        self.fault(event)
                    elif event == "cancel":
                        self.cancel_newest()
                    else:
                        self.restart_daemon(kill=event == "kill")
                time.sleep(rng.uniform(0, 0.2))
                step += 1
            self.finish()
        finally:
            self.stop_operator.set()
            if operator.is_alive():
                operator.join(30)
            self.state.wall = time.monotonic() - t0
            if self.daemon is not None and self.daemon.alive():
                self.final_jobs = self.collect()
                self.daemon.stop(timeout=120)
            for name in list(self.sims):
                self.stop_sim(name)
            if self.cupsd is not None:
                self.cups_jobs = self.collect_cups()
                self.cupsd.stop()
        return self.state

    def schedule(self, n: int) -> dict[int, list[str]]:
        """Step -> events: each fault kind, the restarts and the kills spread over the run."""
        s, rng = self.s, self.rng
        counts = {kind: s.faults_each if s.faults_each is not None else max(1, n // 40) for kind in FAULT_KINDS}
        counts["restart"] = s.restarts if s.restarts is not None else max(1, n // 100)
        counts["kill"] = s.kills if s.kills is not None else max(1, n // 100)
        counts["cancel"] = max(1, n // 20)
        events: dict[int, list[str]] = {}
        for kind, count in counts.items():
            for k in range(count):
                lo, hi = int(n * k / count), max(int(n * (k + 1) / count) - 1, int(n * k / count))
                events.setdefault(rng.randint(lo, hi), []).append(kind)
        return events

    def random_events(self) -> list[str]:
        r = self.rng.random()
        if r < 1 / 100:
            return ["kill"]
        if r < 2 / 100:
            return ["restart"]
        if r < 2 / 100 + 5 / 40:
            return [self.rng.choice(FAULT_KINDS)]
        return []

    def wait_all(self, timeout: float) -> None:
        """Release held jobs and wait until the daemon has no unfinished job (and CUPS none)."""
        from printerd.client import ClientError

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                jobs = self.client().jobs()
                for j in jobs:
                    if j["state"] == "pending-held":
                        self.client().release(j["id"])
                        self.state.actions["release (end)"] += 1
            except ClientError:
                jobs = [None]
            cups_busy = bool(self.cupsd is not None and self.cupsd.run("lpstat", "-o", check=False).stdout.strip())
            if not jobs and not cups_busy:
                return
            time.sleep(0.5)
        self.state.notes.append(f"jobs still unfinished after {timeout:g} s")

    def finish(self) -> None:
        self.wait_all(self.s.end_timeout)

    def collect(self) -> list[dict]:
        try:
            return self.client().jobs(all=True)
        except Exception as exc:  # noqa: BLE001
            self.state.notes.append(f"could not list the jobs at the end: {exc}")
            return []

    def collect_cups(self) -> dict[int, str]:
        if self.cupsd is None:
            return {}
        states = {}
        for sub in self.state.submissions.values():
            if sub.cups_job is not None:
                states[sub.cups_job] = self.cupsd.job_state(sub.cups_job).get("job-state", "?")
        return states


# -- the invariants ---------------------------------------------------------------------------

def _recordings(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir() if p.name.startswith("job-") and not p.name.endswith("-failed")} \
        if folder.is_dir() else set()


def flat(samples: list[dict]) -> tuple[bool, str]:
    """The rule on RSS and descriptors over the longest daemon lifetime (module docstring)."""
    by_life: dict[int, list[dict]] = {}
    for x in samples:
        if x["age"] >= 10:
            by_life.setdefault(x["pid"], []).append(x)
    if not by_life:
        return True, "no samples after 10 s of a daemon's life"
    longest = max(by_life.values(), key=len)
    if len(longest) < 8:
        return True, f"too few samples to judge ({len(longest)} in the longest lifetime)"
    q = len(longest) // 4
    second, last = longest[q:2 * q], longest[-q:]
    rss2, rss4 = statistics.median(x["rss"] for x in second), statistics.median(x["rss"] for x in last)
    fd2, fd4 = statistics.median(x["fds"] for x in second), statistics.median(x["fds"] for x in last)
    ok = rss4 <= 1.2 * rss2 and fd4 <= fd2 + 8
    return ok, (f"longest lifetime {len(longest)} samples: RSS median {rss2 / 2**20:.0f} -> {rss4 / 2**20:.0f} MiB "
                f"(limit +20 %), fds {fd2:g} -> {fd4:g} (limit +8)")


def check(h: _Harness) -> list[str]:
    """Every invariant of the module docstring; one line per violation, naming the job."""
    import halftone

    state, violations = h.state, []
    jobs_by_title: dict[str, list[dict]] = {}
    for j in h.final_jobs:
        jobs_by_title.setdefault(j["title"], []).append(j)
    known = {s.title for s in state.submissions.values()}
    for title, js in jobs_by_title.items():
        if title not in known:
            violations.append(f"jobs {[j['id'] for j in js]}: title {title!r} is no submission of the soak")
    recordings = {name: _recordings(h.root / f"printed-{name}") for name in h.printers}
    claimed: Counter = Counter()
    for sub in state.submissions.values():
        js = jobs_by_title.get(sub.title, [])
        where = f"{sub.title} ({sub.origin} -> {sub.printer}, {sub.document})"
        if len(js) > 1:
            violations.append(f"{where}: {len(js)} jobs {[j['id'] for j in js]} for one submission")
        if not js:
            if sub.acknowledged:
                violations.append(f"{where}: acknowledged (job {sub.job_id}, CUPS {sub.cups_job}) but no job")
            continue
        job = js[0]
        where = f"job {job['id']} {where}"
        sub.job_id = job["id"]
        reasons = job["state_reasons"]
        if "aborted-by-system" in reasons:
            violations.append(f"{where}: aborted-by-system: {job['message']}")
        if job["state"] not in TERMINAL:
            violations.append(f"{where}: still {job['state']} {reasons} at the end: {job['message']}")
            continue
        want = "canceled" if sub.canceled else "aborted" if sub.hostile else "completed"
        if job["state"] != want:
            violations.append(f"{where}: {job['state']} {reasons} ({job['message']}), expected {want}")
        elif want == "canceled" and "job-canceled-by-user" not in reasons:
            violations.append(f"{where}: canceled with reasons {reasons}")
        elif want == "aborted" and "document-format-error" not in reasons:
            violations.append(f"{where}: aborted with reasons {reasons}, not document-format-error")
        if job["printed_job_id"] is not None and f"job-{job['printed_job_id']}" in recordings[job["printer"]]:
            claimed[(job["printer"], f"job-{job['printed_job_id']}")] += 1
            if job["state"] != "completed":
                violations.append(f"{where}: {job['state']}, yet the printer recorded job-{job['printed_job_id']} "
                                  "complete")
        if job["state"] == "completed":
            expected = h.expected.get((job["printer"], sub.document))
            folder = h.root / f"printed-{job['printer']}" / f"job-{job['printed_job_id']}"
            if not folder.is_dir():
                violations.append(f"{where}: completed, but no recording {folder.name}")
            elif isinstance(expected, Exception) or expected is None:
                violations.append(f"{where}: completed, but the pipeline could not make it: {expected}")
            else:
                got = halftone.read_separations(folder)
                if got.print_order != expected.print_order or got.shape != expected.shape:
                    violations.append(f"{where}: recording {got.shape} {got.print_order}, expected "
                                      f"{expected.shape} {expected.print_order}")
                else:
                    for ink in expected.print_order:
                        differ = int(np.count_nonzero(got.planes[ink] != expected.planes[ink]))
                        if differ:
                            violations.append(f"{where}: {ink} plane: {differ} of {got.planes[ink].size} dots differ")
        if sub.cups_job is not None:
            cups_state = h.cups_jobs.get(sub.cups_job, "?")
            if cups_state != job["state"]:
                violations.append(f"{where}: CUPS job {sub.cups_job} is {cups_state}, the daemon's {job['state']}")
    for sub in state.submissions.values():
        if sub.cups_job is not None and sub.title not in jobs_by_title:
            violations.append(f"{sub.title}: CUPS job {sub.cups_job} ({h.cups_jobs.get(sub.cups_job)}) never reached "
                              "the daemon")
    for printer, names in recordings.items():
        for name in sorted(names):
            if claimed[(printer, name)] == 0:
                violations.append(f"printer {printer}: recording {name} belongs to no job (printed twice?)")
            elif claimed[(printer, name)] > 1:
                violations.append(f"printer {printer}: recording {name} claimed by {claimed[(printer, name)]} jobs")
    for printer, ident in state.wrong_device.items():
        violations.append(f"printer {printer}: the daemon was connected to another device ({ident}), "
                          f"not its simulator (SN:{h.serial(printer)})")
    ok, why = flat(state.samples)
    state.flat = why
    if not ok:
        violations.append(f"daemon memory or descriptors grew: {why}")
    journal = h.daemon.spool / "journal.sqlite"
    try:
        with sqlite3.connect(f"file:{journal}?mode=ro", uri=True) as db:
            integrity = [r[0] for r in db.execute("PRAGMA integrity_check")]
    except sqlite3.Error as exc:
        integrity = [f"{journal}: {exc}"]
    state.integrity = "; ".join(integrity)
    if integrity != ["ok"]:
        violations.append(f"journal integrity_check: {state.integrity}")
    for kind in FAULT_KINDS[:-1]:
        if state.faults_injected[kind] and not state.faults_fired[kind]:
            state.notes.append(f"{kind} was armed {state.faults_injected[kind]} times and never fired")
    return violations


# -- the result -------------------------------------------------------------------------------

def result(h: _Harness, violations: list[str]) -> dict:
    state = h.state
    jobs = {j["title"]: j for j in h.final_jobs}
    outcomes: dict[str, Counter] = {}
    for sub in state.submissions.values():
        job = jobs.get(sub.title)
        outcome = job["state"] if job else ("refused" if sub.refused else "no job")
        if sub.hostile:
            outcome += " (hostile)"
        outcomes.setdefault(sub.origin, Counter())[outcome] += 1
    rss = [x["rss"] for x in state.samples]
    fds = [x["fds"] for x in state.samples]

    def fmt(values, scale=1):
        return {"first": values[0] / scale, "last": values[-1] / scale, "max": max(values) / scale} if values else {}

    refusals = Counter(s.refused.split(":")[0] for s in state.submissions.values() if s.refused)
    return {
        "settings": dataclasses.asdict(h.s),
        "jobs": {origin: dict(c) for origin, c in sorted(outcomes.items())},
        "refusals": dict(refusals),
        "faults injected": dict(state.faults_injected),
        "faults fired": dict(state.faults_fired),
        "actions": dict(state.actions),
        "daemon lifetimes": state.lifetimes,
        "rss MiB": fmt(rss, 2**20),
        "fds": fmt(fds),
        "samples": len(state.samples),
        "flat": getattr(state, "flat", ""),
        "journal integrity": getattr(state, "integrity", ""),
        "cups": state.cups_skipped or "used",
        "wall s": getattr(state, "wall", 0.0),
        "notes": state.notes,
        "violations": violations,
    }


def soak(settings: SoakSettings, root: Path | None = None, keep: bool = False) -> dict:
    """Run a soak in ``root`` (a fresh temporary folder by default, removed afterwards unless
    ``keep`` or an invariant failed); its :func:`result`."""
    made = root is None
    root = Path(tempfile.mkdtemp(prefix="printerd-soak-")) if made else Path(root)
    root.mkdir(parents=True, exist_ok=True)
    root.chmod(0o755)  # cupsd's lp reaches the daemon's socket and the documents in it
    h = _Harness(settings, root)
    try:
        h.run()
        violations = check(h)
    except BaseException:
        print(f"soak: the run failed; its folder is kept: {root}", file=sys.stderr)
        raise
    out = result(h, violations)
    out["folder"] = str(root)
    if violations:
        out["daemon log tail"] = h.daemon.log_text()[-4000:]
    if made and not keep and not violations:
        shutil.rmtree(root, ignore_errors=True)
        out["folder"] = ""
    return out


def format_result(out: dict) -> str:
    """The result as text tables."""
    from . import format_table

    lines = []
    outcomes = sorted({k for c in out["jobs"].values() for k in c})
    lines.append(format_table([{"origin": o, **{k: c.get(k, 0) for k in outcomes}, "total": sum(c.values())}
                               for o, c in out["jobs"].items()]))
    lines.append("")
    kinds = sorted(set(out["faults injected"]) | set(out["faults fired"]))
    lines.append(format_table([{"fault": k, "injected": out["faults injected"].get(k, 0),
                                "fired": out["faults fired"].get(k, "-" if k == "sim-kill" else 0)} for k in kinds]))
    lines.append("")
    lines.append(format_table([{"action": k, "count": v} for k, v in sorted(out["actions"].items())]))
    lines.append("")
    rows = [{"daemon": "RSS MiB", **out["rss MiB"]}, {"daemon": "fds", **out["fds"]}]
    lines.append(format_table(rows))
    lines.append("")
    lines.append(f"daemon lifetimes {out['daemon lifetimes']}, samples {out['samples']}; {out['flat']}")
    lines.append(f"journal integrity_check: {out['journal integrity']}; CUPS: {out['cups']}; "
                 f"refusals at submission: {out['refusals'] or 'none'}")
    lines.append(f"wall time {out['wall s']:.0f} s")
    for note in out["notes"]:
        lines.append(f"note: {note}")
    if out["violations"]:
        lines.append(f"{len(out['violations'])} INVARIANT VIOLATIONS (folder {out['folder']}):")
        lines += [f"  {v}" for v in out["violations"]]
    else:
        lines.append("all invariants hold")
    return "\n".join(lines)


# -- the benchmark runner's interface ---------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The soak's options for ``python -m benchmarks soak``."""
    parser.add_argument("--jobs", type=int, default=200, help="submissions (default 200)")
    parser.add_argument("--hours", type=float, help="submit for this long instead of --jobs")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    parser.add_argument("--no-cups", action="store_true", help="no private cupsd")
    parser.add_argument("--keep", action="store_true", help="keep the run's folder")


def run(quick: bool = False, jobs: int = 200, hours: float | None = None, seed: int = 0,
        no_cups: bool = False, keep: bool = False) -> dict:
    """One soak (``quick``: 25 jobs, one of each fault, one restart, one kill)."""
    settings = SoakSettings(jobs=25 if quick else jobs, hours=None if quick else hours, seed=seed, cups=not no_cups)
    return soak(settings, keep=keep)


def exit_status(out: dict) -> int:
    """1 when an invariant failed."""
    return 1 if out["violations"] else 0
