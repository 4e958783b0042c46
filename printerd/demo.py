"""``printerd demo [--out DIR]``: the whole system on the embedded default, in one command.

Starts ``printerd serve`` as a child process on a temporary config (one simulated printer
on a pseudo-terminal, itself a child of the daemon, recording what it prints; the reference
ink set; spool and socket in a temporary folder), writes the example documents shipped in
the package (:mod:`gamut.document.examples`: the business card and the PBR gold and
plastic), submits them through the local API (:class:`printerd.client.Client`), and while
the daemon maps, halftones and prints them makes their proofs here (``printerctl proof``'s
:func:`printerd.proof.make_proof`, same settings). It leaves in ``DIR``:

``<document>/proof.png``, ``<document>/delta-e.png``, ``<document>/separations/``
    Target | mapped | printed under the 1/f environment and a point light, with clipping
    beside the default, labelled with Delta E; the Delta E (1/f) map; the separations the
    proof made.
``<document>/printed.png``, ``<document>/printed-sweep.png``, ``<document>/printed.json``
    The page the simulated printer recorded, rendered as it looks
    (:func:`printerd.appearance.render_folder`: under a point light at three angles and
    the 1/f environment, and an animated PNG of the light sweeping across it).
``<document>/ink-placement.png``, ``<document>/printed/``
    The simulator's own picture (where each ink landed, in nominal colours: not a colour
    prediction) and its recording of the separations it received (compared bit for bit
    with the proof's).
``documents/``
    The documents submitted.
``report.md``, ``report.json``
    Per document: the daemon's stage timings (from its event stream), the device job,
    Delta E, whether the printed separations equal the proof's; the whole run's time.

It needs no reference data and no network (the daemon listens on a Unix socket only),
shows progress while it runs and ends with one line naming ``DIR``. Exit status: 0 when
every job completed and its recording equals its proof, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common import atomic

__all__ = ["DEMO_DOCUMENTS", "run_demo", "add_parser", "check_demo_target", "is_demo_folder"]

#: Documents of the demo: name -> (example function, keyword arguments). Resolutions are
#: chosen so the whole run stays within three minutes on two cores.
DEMO_DOCUMENTS: dict[str, tuple[str, dict[str, Any]]] = {
    "card": ("card", {"ppi": 100.0}),
    "pbr-gold-plastic": ("gold_and_plastic", {"ppi": 75.0}),
}
_PRINTER = "sim"
_START_TIMEOUT = 90.0
_JOB_TIMEOUT = 600.0


@dataclass
class _JobWatch:
    """What the demo saw of one job through the event stream."""

    name: str
    job_id: int
    submitted: float
    stages: dict[str, float] = field(default_factory=dict)  # stage -> first time seen
    progress: float = 0.0
    detail: str = ""
    final: dict[str, Any] | None = None
    error: str | None = None
    done: threading.Event = field(default_factory=threading.Event)


def _config_text(tmp: Path) -> str:
    q = json.dumps  # TOML basic strings accept JSON string escapes
    return "\n".join([
        f"spool = {q(str(tmp / 'spool'))}",
        f"socket = {q(str(tmp / 'printerd.sock'))}",
        'socket-mode = "0600"',
        'socket-group = ""',
        "",
        f"[printers.{_PRINTER}]",
        'device = "sim"',
        'inkset = "alps-reference"',
        "dpi = 150",
        f"sim-options = [\"--record\", {q(str(tmp / 'printed'))}]",
        "",
    ])


def _wait_for_daemon(client, proc: subprocess.Popen, log: Path, timeout: float) -> dict:
    from printerd.client import ClientError

    deadline = time.monotonic() + timeout
    while True:
        if proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log.exists() else []
            raise RuntimeError(f"printerd serve exited with status {proc.returncode}"
                               + (f": {tail[0]}" if tail else ""))
        try:
            status = client.status()
            printers = status.get("printers", [])
            if printers and all(p.get("connected") for p in printers):
                return status
        except ClientError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"printerd serve did not answer within {timeout:g} s (see {log})")
        time.sleep(0.2)


def _follow(client_factory, watch: _JobWatch) -> None:
    """Follow one job's events until it ends (in a thread)."""
    try:
        client = client_factory()

        def on_event(event: dict) -> None:
            job = event["job"]
            stage = job.get("stage") or ""
            watch.stages.setdefault(stage, time.monotonic())
            watch.progress = float(job.get("progress") or 0.0)
            watch.detail = f"{stage}: {job.get('stage_detail') or ''}".strip(": ")

        watch.final = client.wait(watch.job_id, on_event=on_event)
        watch.stages.setdefault("done", time.monotonic())
    except Exception as exc:  # noqa: BLE001 - reported in the demo's summary
        watch.error = f"{type(exc).__name__}: {exc}"
    finally:
        watch.done.set()


def _stage_timings(watch: _JobWatch) -> dict[str, float]:
    """Seconds in each stage, from the first time each was seen on the event stream."""
    order = ["queued", "validating", "mapping", "halftoning", "printing", "done"]
    seen = [(s, watch.stages[s]) for s in order if s in watch.stages]
    out = {"submit_to_done": round((watch.stages.get("done", time.monotonic()) - watch.submitted), 3)}
    for (s, t), (_, t_next) in zip(seen, seen[1:]):
        out[s] = round(t_next - t, 3)
    return out


def _same_separations(a: Path, b: Path) -> bool:
    import numpy as np

    import halftone

    ja, jb = halftone.read_separations(a), halftone.read_separations(b)
    if ja.print_order != jb.print_order or ja.shape != jb.shape:
        return False
    return all(np.array_equal(ja.planes[k], jb.planes[k]) for k in ja.print_order)


class _Display:
    """Progress lines: a rich live table on a terminal, a line per stage change otherwise."""

    def __init__(self, tty: bool) -> None:
        self.tty = tty
        self._progress: Any = None  # a rich Progress once entered on a terminal
        self._tasks: dict[str, Any] = {}
        self._last: dict[str, str] = {}
        self._lock = threading.Lock()

    def __enter__(self) -> "_Display":
        if self.tty:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(TextColumn("{task.description:<24}"), BarColumn(),
                                      TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                                      TextColumn("{task.fields[detail]}"))
            self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()

    def update(self, key: str, fraction: float, detail: str) -> None:
        with self._lock:
            if self._progress is not None:
                task = self._tasks.get(key)
                if task is None:
                    task = self._tasks[key] = self._progress.add_task(key, total=1.0, detail="")
                self._progress.update(task, completed=max(0.0, min(1.0, fraction)), detail=detail[:50])
                return
            stage = detail.split(":")[0]
            if self._last.get(key) != stage:
                self._last[key] = stage
                print(f"printerd demo: {key}: {stage}", flush=True)


def _stop(proc: subprocess.Popen, timeout: float = 30.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10.0)


def is_demo_folder(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a previous demo: its ``report.json`` has the demo's
    ``printer`` and ``documents``. What ``--out`` may name when it is not empty."""
    report = atomic.read_manifest(Path(folder) / "report.json")
    return isinstance(report, dict) and isinstance(report.get("printer"), dict) \
        and isinstance(report.get("documents"), list)


def check_demo_target(out: str | os.PathLike, documents: dict | None = None) -> None:
    """Refuse, before the daemon starts, a ``--out`` that is not ours to write into.

    ``out`` must be missing, empty or a previous demo (:func:`is_demo_folder`); the files
    and folders it would replace (the reports, the documents, each document's proof,
    recording and picture) must be absent or of their kind.

    Raises
    ------
    common.atomic.OutputError
        Naming the folder or file refused.
    """
    from halftone.folder import is_separation_folder
    from printerd.proof import check_proof_target

    from printerd.appearance import render_files

    names = list(documents or DEMO_DOCUMENTS)
    per_document = ["ink-placement.png", *render_files("printed")]
    atomic.check_output_folder(
        out, is_demo_folder, "a demo folder (printerd demo's report.json)",
        files=["report.json", "report.md", *(f"documents/{n}.svbrdf" for n in names),
               *(f"{n}/{f}" for n in names for f in per_document)],
        folders=[(f"{n}/printed", is_separation_folder, "a separation folder") for n in names])
    for name in names:
        check_proof_target(Path(out) / name)


def run_demo(out: str | os.PathLike, *, tty: bool = False, documents: dict | None = None) -> dict[str, Any]:
    """Run the demo into ``out`` (created); return the report (also ``out/report.json``)."""
    from gamut.document import examples, save
    from printerd.client import Client
    from printerd.proof import ProofSettings, make_proof

    t_start = time.monotonic()
    out = Path(out)
    documents = documents or DEMO_DOCUMENTS
    check_demo_target(out, documents)
    out.mkdir(parents=True, exist_ok=True)
    docs_dir = out / "documents"
    docs_dir.mkdir(exist_ok=True)
    timings: dict[str, float] = {}

    t0 = time.monotonic()
    paths: dict[str, Path] = {}
    for name, (fn, kw) in documents.items():
        paths[name] = docs_dir / f"{name}.svbrdf"
        save(getattr(examples, fn)(**kw), paths[name])  # atomic (common.atomic)
    timings["write_documents"] = time.monotonic() - t0

    tmp = Path(tempfile.mkdtemp(prefix="printerd-demo-"))
    log = tmp / "printerd.log"
    (tmp / "printerd.toml").write_text(_config_text(tmp))
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("PRINTERD_SOCKET", None)
    env.pop("NOTIFY_SOCKET", None)
    env.pop("LISTEN_FDS", None)
    t0 = time.monotonic()
    with open(log, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "printerd", "serve", "--config", str(tmp / "printerd.toml")],
                                stdin=subprocess.DEVNULL, stdout=err, stderr=err, env=env, start_new_session=True)
    socket = tmp / "printerd.sock"
    watches: dict[str, _JobWatch] = {}
    proofs: dict[str, Any] = {}
    proof_errors: dict[str, str] = {}
    try:
        with _Display(tty) as display:
            display.update("daemon", 0.0, "starting printerd serve")
            client = Client(socket, timeout=120.0)
            status = _wait_for_daemon(client, proc, log, _START_TIMEOUT)
            timings["daemon_start"] = time.monotonic() - t0
            display.update("daemon", 1.0, f"ready, pid {status.get('pid')}")
            for name, path in paths.items():
                submitted = time.monotonic()
                job = client.submit(path.read_bytes(), printer=_PRINTER, title=path.name, origin="api")
                w = _JobWatch(name, int(job["id"]), submitted)
                w.stages["queued"] = submitted
                watches[name] = w
                threading.Thread(target=_follow, args=(lambda: Client(socket, timeout=120.0), w),
                                 name=f"follow-{name}", daemon=True).start()

            stop_display = threading.Event()

            def refresh() -> None:
                while not stop_display.wait(0.25):
                    for name, w in watches.items():
                        display.update(f"print {name}", w.progress, w.detail or "queued")

            ticker = threading.Thread(target=refresh, name="display", daemon=True)
            ticker.start()
            # the proofs, here, while the daemon works on the jobs (the other core)
            t0 = time.monotonic()
            for name, path in paths.items():
                key = f"proof {name}"
                try:
                    proofs[name] = make_proof(path, out / name, ProofSettings(),
                                              progress=lambda s, f, d, key=key: display.update(key, _overall(s, f), f"{s}: {d}"),  # type: ignore[misc] # key bound per page
                                              title=path.name)
                    display.update(key, 1.0, "done")
                except Exception as exc:  # noqa: BLE001 - reported, the rest of the demo goes on
                    proof_errors[name] = f"{type(exc).__name__}: {exc}"
            timings["proofs"] = time.monotonic() - t0
            deadline = time.monotonic() + _JOB_TIMEOUT
            for w in watches.values():
                if not w.done.wait(max(0.0, deadline - time.monotonic())):
                    w.error = w.error or f"did not finish within {_JOB_TIMEOUT:g} s"
            stop_display.set()
            ticker.join()
            for name, w in watches.items():
                display.update(f"print {name}", w.progress if w.error else 1.0,
                               (w.final or {}).get("state", w.error or ""))
    finally:
        _stop(proc)
        timings["total"] = time.monotonic() - t_start

    report = _collect(out, tmp, paths, watches, proofs, proof_errors, timings)
    atomic.write_text(out / "report.json", json.dumps(report, indent=2) + "\n")
    atomic.write_text(out / "report.md", _markdown(report))
    if report["ok"]:
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        report["daemon_log"] = str(log)
    return report


_STAGE_SPAN = {"validating": (0.0, 0.05), "mapping": (0.05, 0.6), "halftoning": (0.6, 0.85),
               "rendering": (0.85, 1.0)}


def _overall(stage: str, fraction: float) -> float:
    lo, hi = _STAGE_SPAN.get(stage, (0.0, 1.0))
    return lo + (hi - lo) * max(0.0, min(1.0, fraction))


def _collect(out: Path, tmp: Path, paths: dict[str, Path], watches: dict[str, _JobWatch],
             proofs: dict[str, Any], proof_errors: dict[str, str], timings: dict[str, float]) -> dict[str, Any]:
    docs = []
    ok = True
    for name, path in paths.items():
        w = watches.get(name)
        final = (w.final if w else None) or {}
        entry: dict[str, Any] = {
            "name": name, "file": f"documents/{path.name}", "job_id": w.job_id if w else None,
            "state": final.get("state"), "state_reasons": final.get("state_reasons"),
            "message": final.get("message") or (w.error if w else "not submitted"),
            "printed_job_id": final.get("printed_job_id"),
            "daemon_timings_s": _stage_timings(w) if w else {},
        }
        proof = proofs.get(name)
        if proof is not None:
            rep = proof.report
            entry.update(document=rep["document"], delta_e=rep["delta_e"], proof_timings_s=rep["timings_s"],
                         separations=rep["separations"],
                         proof=f"{name}/proof.png", delta_e_map=f"{name}/delta-e.png")
        else:
            entry["proof_error"] = proof_errors.get(name, "not made")
        recorded = tmp / "printed" / f"job-{final.get('printed_job_id')}"
        same = None
        if final.get("state") == "completed" and recorded.is_dir():
            from halftone.folder import is_separation_folder

            dest = out / name / "printed"
            (out / name).mkdir(parents=True, exist_ok=True)
            with atomic.replacing_folder(dest, ours=is_separation_folder, what="a separation folder") as new:
                shutil.copytree(recorded, new)
            if (dest / "page.png").is_file():  # the simulator's picture: where each ink landed
                with atomic.atomic_file(out / name / "ink-placement.png") as picture:
                    shutil.copyfile(dest / "page.png", picture)
                entry["ink_placement"] = f"{name}/ink-placement.png"
            try:  # how the printed page looks: rendered here, from the recorded dots
                from printerd import appearance, pipeline

                render = appearance.render_folder(dest, out / name, pipeline.load_inkset("alps-reference"),
                                                  title=f"{name} as printed", prefix="printed")
                entry["printed_picture"] = f"{name}/{render['files']['sheet']}"
                entry["printed_animation"] = f"{name}/{render['files']['animation']}"
            except (ValueError, OSError) as exc:  # a stack the ink set lacks, an unreadable plane
                entry["printed_picture_error"] = f"{type(exc).__name__}: {exc}"
            entry["recording"] = f"{name}/printed"
            if proof is not None:
                same = _same_separations(out / name / "separations", dest)
        entry["printed_equals_proof"] = same
        ok = ok and entry["state"] == "completed" and same is True
        docs.append(entry)
    return {"ok": ok, "printer": {"name": _PRINTER, "device": "sim (python -m sim serve --pty)",
                                  "inkset": "alps-reference", "dpi": 150},
            "documents": docs, "timings_s": {k: round(v, 3) for k, v in timings.items()}}


def _markdown(report: dict[str, Any]) -> str:
    lines = ["# printerd demo", "",
             f"Printer `{report['printer']['name']}`: {report['printer']['device']}, ink set "
             f"{report['printer']['inkset']}, {report['printer']['dpi']} dpi. "
             f"Result: {'every job printed, and each printed page equals its proof' if report['ok'] else 'FAILED'}.",
             ""]
    for d in report["documents"]:
        lines.append(f"## {d['name']}")
        lines.append("")
        doc = d.get("document")
        if doc:
            lines.append(f"- document: `{d['file']}`, {doc['width']} x {doc['height']} px at {doc['ppi']:g} ppi, "
                         f"{doc['form']} form")
        lines.append(f"- job {d['job_id']}: {d['state']}" + (f" ({d['message']})" if d.get("message") else "")
                     + (f", device job {d['printed_job_id']}" if d.get("printed_job_id") is not None else ""))
        if d.get("delta_e"):
            de = d["delta_e"]
            lines.append(f"- Delta E (1/f): mean {de['mean']:.2f}, 95th percentile {de['p95']:.2f}, max {de['max']:.2f}")
        if d.get("separations"):
            s = d["separations"]
            lines.append(f"- printed: {s['width_dots']} x {s['height_dots']} dots, {len(s['print_order'])} passes "
                         f"({', '.join(s['print_order'])})")
        lines.append(f"- printed separations equal the proof's: {d['printed_equals_proof']}")
        pics = [d[k] for k in ("proof", "delta_e_map", "printed_picture", "printed_animation", "ink_placement")
                if d.get(k)]
        if pics:
            lines.append("- pictures: " + ", ".join(f"`{p}`" for p in pics))
        t = d.get("daemon_timings_s", {})
        if t:
            lines += ["", "| daemon stage | seconds |", "| --- | --- |"] + [f"| {k} | {v:.2f} |" for k, v in t.items()]
        lines.append("")
    lines += ["| demo step | seconds |", "| --- | --- |"] + [f"| {k} | {v:.2f} |" for k, v in report["timings_s"].items()]
    return "\n".join(lines) + "\n"


def _main(args: argparse.Namespace) -> int:
    try:
        check_demo_target(args.out)  # the path as given, so the message names it
        out = args.out.resolve()
        out.mkdir(parents=True, exist_ok=True)
    except atomic.OutputError as exc:  # refused before the daemon started: nothing written
        print(f"printerd demo: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"printerd demo: error: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        report = run_demo(out, tty=sys.stdout.isatty())
    except atomic.OutputError as exc:
        print(f"printerd demo: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 1
    for d in report["documents"]:
        if d["state"] != "completed" or d.get("printed_equals_proof") is not True:
            print(f"printerd demo: {d['name']}: job {d['state']}: {d.get('message') or d.get('proof_error') or ''}"
                  f" (printed equals proof: {d.get('printed_equals_proof')})", file=sys.stderr)
    if not report["ok"] and report.get("daemon_log"):
        print(f"printerd demo: the daemon's log: {report['daemon_log']}", file=sys.stderr)
    print(f"printerd demo: {'done' if report['ok'] else 'FAILED'} in {report['timings_s']['total']:.0f} s; "
          f"proofs, printed pages and report in {out}")
    return 0 if report["ok"] else 1


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``printerd demo``."""
    p = sub.add_parser("demo", help="run the daemon on a simulated printer and print the example documents",
                       description="Run the whole system on the embedded default: the daemon prints the example "
                                   "documents on a simulated printer; proofs, printed pages and a report go to --out.")
    p.add_argument("--out", type=Path, default=Path("printerd-demo"),
                   help="folder for the proofs, printed pages and report (default ./printerd-demo)")
    p.set_defaults(func=_main)
