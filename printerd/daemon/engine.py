"""The engine: jobs and printers, thread-safe, behind the local API.

:class:`Engine` owns the spool, the journal, the worker pool and one thread per printer.
Every public method is quick (a journal transaction at most) and safe from any thread;
the API calls them through ``asyncio.to_thread``. Authorization (owner or operator) is the
API's business; the engine keeps ``owner_uid`` on every job.

A job's states, reasons and the moves between them are the job model's
(:mod:`printerd.daemon.jobs`); the engine makes those moves, each one journal transaction.

Streaming: a job's printer may claim it while its worker still halftones it, once the
worker has begun its growing separation folder (``docs/daemon.md``, "Streaming"); the job
is then ``processing [job-printing]`` while both run, and only the folder's completion
makes it ``prepared`` in the journal.

Crash safety: the journal is the truth. At start, a job that was being prepared restarts
its preparation (same settings, same seed, same dots); a job whose separation folder is
complete goes to its printer, which continues it where the device says (the same device
job id, so the device answers the repeated ``JOB_BEGIN`` with what it already holds).
Memory stays bounded however many jobs are queued: documents wait in the spool, and only
``prepare-ahead`` jobs per printer are prepared beyond the one printing.
"""

from __future__ import annotations

import errno
import logging
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

from .config import Config, PrinterConfig
from .errors import BadRequest, Conflict, NotFound, SpoolFull, TooLarge, Unavailable
from .jobs import (PROCESSING_TO_STOP_POINT, TERMINAL_STATES, JobSettings, JobState, JobStatus, Next,
                   Preparation, PrepareRequest, after_preparation, check_transition, waits_for_operator)
from .journal import JOB_FIELDS, Journal
from .printers import PrinterRunner
from .spool import Spool
from .executor import Executor, ExecutorUnavailable, WorkerLost
from .executors import make_executor
from .workers import BadDocument

__all__ = ["Engine", "STAGE_SPANS"]

log = logging.getLogger("printerd.engine")

#: Share of a job's whole progress each stage spans.
STAGE_SPANS = {"queued": (0.0, 0.0), "validating": (0.0, 0.05), "mapping": (0.05, 0.45),
               "halftoning": (0.45, 0.6), "printing": (0.6, 1.0), "done": (1.0, 1.0)}
_PROGRESS_EVERY = 0.1   # seconds between progress events of one job
_RETENTION_EVERY = 30.0  # seconds between retention sweeps
#: The states of a job a worker or printer is working on.
_PROCESSING = frozenset({JobState.PROCESSING.value, JobState.PROCESSING_STOPPED.value})
_SPOOL_FREED = 1 << 20  # free bytes gained since the spool was found full that end the wait
_SPOOL_FULL_RETRY = 30.0  # seconds after which a full spool is tried again anyway
_FULL = ("No space left on device", "Disk quota exceeded", "database or disk is full")


def _is_full(exc: BaseException | None) -> bool:
    """Whether ``exc`` (or what caused it) says a filesystem is full: ENOSPC, EDQUOT or SQLite's
    SQLITE_FULL, also from a worker process whose exception kept only the text."""
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if any(text in str(exc) for text in _FULL):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("printerd")
    except Exception:
        return "0.1.0"


def _one_line(text: str, limit: int = 500) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class Engine:
    """The daemon's jobs and printers (see the module docstring).

    Parameters
    ----------
    config : Config
    """

    def __init__(self, config: Config) -> None:
        self.config = config
        # The spool's lock first: a second daemon on this spool stops here, before it
        # reads or changes the journal.
        self.spool = Spool(config.spool)
        try:
            self.journal = Journal(config.journal)
        except BaseException:
            self.spool.close()
            raise
        self.journal.on_full = self._journal_full
        # Two locks, so that reads never wait for a journal commit (fsync): _wlock orders
        # every state change (journal write, then cache, then event); _rlock guards the
        # in-memory cache (_jobs) and is held only for dict operations.
        self._wlock = threading.RLock()
        self._rlock = threading.RLock()
        self._jobs: dict[int, dict[str, Any]] = {}
        self._subscribers: list[Callable[[dict], None]] = []
        self._runners: dict[str, PrinterRunner] = {}
        # printers whose old thread finishes its job first (removed or changed by a reload)
        self._replacing: dict[str, PrinterRunner] = {}
        self._preparing: dict[int, Future] = {}
        self._deaths: dict[int, int] = {}
        self._last_progress: dict[int, float] = {}
        self.executor: Executor | None = None
        self._halftoning: dict[int, str] = {}  # halftoning detail of jobs printed while prepared
        self._print_detail: dict[int, str] = {}  # the printer's last detail of those jobs
        # streamed jobs (their printer follows the folder) waiting for the executor to take
        # their preparation again (a Dask scheduler gone with fallback = "wait")
        self._stream_waiting: set[int] = set()
        # (when, free bytes) the spool was found full; no preparation starts meanwhile
        self._full: tuple[float, int] | None = None
        self._wake = threading.Condition()
        self._scheduler: threading.Thread | None = None
        self._stopping = threading.Event()
        self._accepting = False
        self._closed = False
        self._started = time.time()
        self._started_mono = time.monotonic()

    # --- lifecycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Recover the journal, start the workers, the printers and the scheduler."""
        with self._wlock:
            rows, damaged = self.journal.load()
            for damage in damaged:  # set aside: the other jobs run, this one's document is kept
                document = self.spool.document(damage.job_id)
                kept = self.spool.set_aside(document, f"{damage}") if document.exists() else None
                message = f"{damage}" + (f"; its document is kept as {kept}" if kept else "")
                log.warning("job %d set aside: %s", damage.job_id, message)
                rows.append(self.journal.repair(damage, _one_line(message), time.time()))
            rows.sort(key=lambda row: row["id"])
            with self._rlock:
                self._jobs.update((row["id"], row) for row in rows)
            for job_id, row in list(self._jobs.items()):
                if row["state"] in TERMINAL_STATES or row["state"] in (JobState.PENDING, JobState.PENDING_HELD):
                    continue
                if row["prepared"] and self.spool.separations_complete(job_id):
                    if waits_for_operator(row):
                        continue  # still waits for the operator's resume
                    if row["stage"] == "printing":  # its printer continues it where the device says
                        self._set(job_id, JobStatus.printing(),
                                  message="continuing after a restart")
                    else:
                        self._set(job_id, JobStatus.ready(),
                                  stage="halftoning", stage_detail="separations ready; waiting for the printer",
                                  progress=STAGE_SPANS["halftoning"][1], message="")
                elif waits_for_operator(row):
                    # Stopped on a failed sheet while it streamed (its folder not complete at
                    # the crash): it still waits for the operator's resume, and is prepared
                    # again meanwhile (_dispatch), keeping that state.
                    self._set(job_id, prepared=0)
                else:  # its preparation was cut short: do it again (same settings, same dots)
                    self._set(job_id, JobStatus.queued(), stage="queued",
                              stage_detail="", progress=0.0, prepared=0, message="")
            active = {i for i, r in self._jobs.items() if r["state"] not in TERMINAL_STATES}
            orphans = self.spool.clean(active, set(self._jobs))
            if orphans:
                log.warning("%d document%s that no job of the journal owns kept in %s", len(orphans),
                            "" if len(orphans) == 1 else "s", self.spool.orphans)
        self.executor = make_executor(self.config, self._worker_progress)
        self.executor.start()
        for pc in self.config.printers:
            self._start_runner(pc)
        # The settings' checks that need the pipeline's libraries, in a worker that has them
        # loaded, while the printers connect (ConfigError: serve stops and exits 2).
        self.executor.check_settings(self.config)
        self._scheduler = threading.Thread(target=self._schedule, name="printerd-scheduler", daemon=True)
        self._scheduler.start()
        self._accepting = True
        log.info("engine started: %d printers, %d active jobs", len(self._runners), len(active))

    def _start_runner(self, pc: PrinterConfig) -> None:
        runner = PrinterRunner(self, pc)
        self._runners[pc.name] = runner
        runner.start()

    def stop(self, drain: bool = True, timeout: float = 30.0) -> None:
        """Stop accepting jobs and shut down.

        With ``drain`` the jobs printing now are finished first (up to ``timeout`` seconds);
        every other job stays in the journal and is taken up at the next start. Jobs being
        prepared are abandoned and prepared again then.
        """
        self._accepting = False
        self._stopping.set()
        with self._wake:
            self._wake.notify_all()
        if self._scheduler is not None:
            self._scheduler.join(5.0)
        runners = list(self._runners.values())
        deadline = time.monotonic() + (timeout if drain else 0.0)
        # A job printing while its worker halftones it (streaming) is a job printing now:
        # its worker finishes it (within the drain) before the workers are stopped.
        with self._wlock:
            streamed = [f for job_id, f in self._preparing.items() if any(r.current_job == job_id for r in runners)]
        if streamed:
            from concurrent.futures import wait

            wait(streamed, timeout=max(0.0, deadline - time.monotonic()))
        if self.executor is not None:
            self.executor.close()
        for r in runners:
            r.stop()
        # Wait for the jobs printing now, but not for one stopped on a device condition (it
        # may wait for the operator for hours): the device keeps it, the next start resumes it.
        for r in runners:
            while not r.join(0.1) and time.monotonic() < deadline:
                job = self._jobs.get(r.current_job) if r.current_job is not None else None
                if job is not None and job["state"] == JobState.PROCESSING_STOPPED:
                    break
        with self._wlock:
            # A printer thread still running from here on changes nothing: the journal
            # keeps the job as it was, with its device job id, for the next start.
            self._closed = True
        for r in runners:
            r.close_child()
        self.journal.close()
        self.spool.close()
        log.info("engine stopped")

    def reload(self, new_config: Config) -> None:
        """Take a new config (SIGHUP) without losing a job.

        New jobs get the new mapping and halftone defaults (accepted jobs keep theirs).
        Added printers start; removed or changed printers stop after the job they print, and
        changed ones start again with their new settings. Jobs of a removed printer are held
        (``pending-held [printer-removed]``, :meth:`_hold_removed`) until it comes back. The
        spool and the socket are kept (they need a restart).
        """
        with self._wlock:
            old = self.config
            self.config = replace(new_config, spool=old.spool, socket=old.socket)
            new = {p.name: p for p in self.config.printers}
            for name, runner in list(self._runners.items()):
                if new.get(name) != runner.config:
                    runner.stop()
                    del self._runners[name]
                    self._replacing[name] = runner
                    threading.Thread(target=self._replace_runner, args=(runner,), daemon=True,
                                     name=f"printerd-reload-{name}").start()
            for name, pc in new.items():
                if name not in self._runners and name not in self._replacing:
                    self._start_runner(pc)
        self._kick()

    def _replace_runner(self, runner: PrinterRunner) -> None:
        runner.join(None)
        runner.close_child()
        with self._wlock:
            self._replacing.pop(runner.name, None)
            pc = next((p for p in self.config.printers if p.name == runner.name), None)
            if pc is not None and not self._stopping.is_set() and runner.name not in self._runners:
                self._start_runner(pc)
        self.printer_changed(runner.name)
        self._kick()

    # --- events -----------------------------------------------------------------------------

    def subscribe(self, callback: Callable[[dict], None]) -> Callable[[], None]:
        """Call ``callback(event)`` on every change (from engine threads; it must not block).

        Events are ``{"type": "job", "job": Job}`` and ``{"type": "printer", "printer": Printer}``.
        Returns the function that unsubscribes.
        """
        with self._wlock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._wlock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def _emit(self, event: dict) -> None:
        for cb in list(self._subscribers):
            try:
                cb(event)
            except Exception:  # a subscriber's failure is its own
                log.exception("event subscriber failed")

    def _job_event(self, job_id: int) -> None:
        with self._rlock:
            event = {"type": "job", "job": self._public(self._jobs[job_id])}
        self._emit(event)

    def printer_changed(self, name: str) -> None:
        runner = self._runners.get(name)
        if runner is not None:
            with self._rlock:
                event = {"type": "printer", "printer": self._describe(runner)}
            self._emit(event)

    # --- state changes (under _wlock; each is one journal transaction) -----------------------

    def _set(self, job_id: int, status: JobStatus | None = None, **fields: Any) -> dict[str, Any]:
        """Change job ``job_id``'s fields and, with ``status``, its state (a move of the job
        model: :func:`~printerd.daemon.jobs.check_transition` refuses an illegal one)."""
        with self._wlock:
            if self._closed:
                return self._jobs[job_id]
            if status is not None:
                check_transition(self._jobs[job_id]["state"], status.state)
                fields.update(status.fields())
            row = self.journal.update(job_id, **fields)
            with self._rlock:
                self._jobs[job_id] = row
            self._job_event(job_id)
            return row

    def _kick(self) -> None:
        with self._wake:
            self._wake.notify_all()

    def finish(self, job_id: int, status: JobStatus, message: str, *, result: Any = None) -> None:
        """End job ``job_id`` in the terminal ``status`` (no-op if it has ended already)."""
        with self._wlock:
            row = self._jobs.get(job_id)
            if row is None or row["state"] in TERMINAL_STATES:
                return
            fields: dict[str, Any] = dict(message=_one_line(message), completed=time.time())
            if status.state == JobState.COMPLETED:
                fields.update(stage="done", stage_detail="", progress=1.0)
                if result is not None:
                    fields["printed_job_id"] = result.job_id
            if self._closed:
                return
            if status.state == JobState.ABORTED:
                log.warning("job %d aborted (%s): %s", job_id, ", ".join(status.reasons), _one_line(message))
            self._set(job_id, status, **fields)
            self.spool.forget(job_id)
            if job_id in self._preparing:
                # Its worker is still at it (a cancel, or a streamed job's print ended): the
                # flag stops it at its next check; forget() removed any flag set before, so it
                # is set after, and removed when the worker's result comes (_prepared).
                self.spool.set_cancel(job_id)
            self._last_progress.pop(job_id, None)
            self._halftoning.pop(job_id, None)
            self._print_detail.pop(job_id, None)
            self._deaths.pop(job_id, None)
            self._stream_waiting.discard(job_id)
        runner = self._runners.get(self._jobs[job_id]["printer"])
        if runner is not None:
            self.printer_changed(runner.name)
        self._kick()

    def streamable(self, job_id: int) -> bool:
        """Whether job ``job_id`` is being prepared and its printer may follow it: its growing
        folder has begun, or it is printing already (a preparation started again)."""
        row = self._jobs.get(job_id)
        if row is None or job_id not in self._preparing or row["state"] not in _PROCESSING:
            return False
        return row["stage"] == "printing" or (row["stage"] == "halftoning"
                                              and self.spool.separations_growing(job_id))

    def preparation_abandoned(self, job_id: int) -> bool:
        """Whether the daemon stops with job ``job_id``'s worker gone and its folder incomplete."""
        return (self._stopping.is_set() and job_id not in self._preparing
                and not self.spool.separations_complete(job_id))

    def claim(self, printer: str) -> dict[str, Any] | None:
        """The next job ready to print on ``printer`` (called by its thread), or None: a
        prepared one, or one whose separations are growing (streaming)."""
        with self._rlock:
            ready = [r for i, r in sorted(self._jobs.items())
                     if r["printer"] == printer and r["state"] in _PROCESSING
                     and (r["prepared"] or self.streamable(i))]
            # A job the device may hold already (it has a device job id: the daemon restarted
            # mid-print) goes first: the device refuses any other job until it is finished.
            ready.sort(key=lambda r: (r["printed_job_id"] is None, r["id"]))
            return dict(ready[0]) if ready else None

    def device_job_known(self, device_id: int) -> bool:
        """Whether an active job has ``device_id`` as its device job id."""
        with self._rlock:
            return any(r["printed_job_id"] == device_id and r["state"] not in TERMINAL_STATES
                       for r in self._jobs.values())

    def device_job_of(self, job_id: int) -> int | None:
        """The device job id the journal has for ``job_id`` (None: none, or no such job)."""
        with self._rlock:
            row = self._jobs.get(job_id)
            return None if row is None else row["printed_job_id"]

    def device_job_owner(self, device_id: int) -> dict[str, Any] | None:
        """The journal's job (in any state, the latest) whose device job id is ``device_id``;
        None if the journal knows no such job (another host's, or an earlier journal's)."""
        with self._rlock:
            rows = [r for r in self._jobs.values() if r["printed_job_id"] == device_id]
            return dict(max(rows, key=lambda r: r["id"])) if rows else None

    def start_printing(self, job_id: int, device_id: int) -> dict[str, Any] | None:
        """The printer thread starts (or restarts) printing the job; None if it has ended."""
        with self._wlock:
            row = self._jobs.get(job_id)
            if row is None or row["state"] in TERMINAL_STATES:
                return None
            fields: dict[str, Any] = dict(stage="printing", message="", printed_job_id=device_id)
            if row["stage"] != "printing":
                fields.update(progress=STAGE_SPANS["printing"][0], stage_detail="starting")
            return dict(self._set(job_id, JobStatus.printing(), **fields))

    def job_stopped(self, job_id: int, reasons: list[str], message: str, *, clear_device_job: bool = False) -> None:
        with self._wlock:
            row = self._jobs.get(job_id)
            if row is None or row["state"] in TERMINAL_STATES:
                return
            fields: dict[str, Any] = {}
            if clear_device_job:
                fields["printed_job_id"] = None
            if row["state"] != JobState.PROCESSING_STOPPED or row["state_reasons"] != reasons \
                    or row["message"] != message or fields:
                self._set(job_id, JobStatus.stopped(reasons),
                          message=_one_line(message), **fields)

    def job_resumed(self, job_id: int) -> None:
        with self._wlock:
            row = self._jobs.get(job_id)
            if row is not None and row["state"] == JobState.PROCESSING_STOPPED:
                self._set(job_id, JobStatus.printing(), message="")

    def separations_missing(self, job_id: int) -> None:
        """The job's separations are missing: back to the queue, to be prepared again."""
        with self._wlock:
            if self._jobs.get(job_id, {}).get("state") not in TERMINAL_STATES:
                self._set(job_id, JobStatus.queued(), stage="queued", prepared=0,
                          stage_detail="", progress=0.0, message="separations missing; preparing again")
        self._kick()

    def job_lost(self, job_id: int, message: str) -> None:
        with self._wlock:
            if self._jobs.get(job_id, {}).get("state") not in TERMINAL_STATES:
                self._set(job_id, printed_job_id=None, message=_one_line(f"printing again from the start: {message}"))

    def print_progress(self, job_id: int, fraction: float, detail: str) -> None:
        lo, hi = STAGE_SPANS["printing"]
        halftoning = self._halftoning.get(job_id)
        if halftoning:
            self._print_detail[job_id] = detail
            detail = f"{detail}; halftoning {halftoning}"
        self._progress(job_id, "printing", lo + (hi - lo) * min(max(fraction, 0.0), 1.0), detail)

    def _progress(self, job_id: int, stage: str, overall: float, detail: str) -> None:
        """In-memory progress (not journalled), with a throttled event."""
        with self._wlock:
            with self._rlock:
                row = self._jobs.get(job_id)
                if row is None or row["state"] in TERMINAL_STATES:
                    return
                row["stage_detail"] = _one_line(detail, 200)
                row["progress"] = max(row["progress"], overall) if row["stage"] == stage else overall
                now = time.monotonic()
                due = now - self._last_progress.get(job_id, 0.0) >= _PROGRESS_EVERY or overall >= STAGE_SPANS[stage][1]
                if due:
                    self._last_progress[job_id] = now
            if due:
                self._job_event(job_id)

    def _worker_progress(self, job_id: int, stage: str, fraction: float, detail: str) -> None:
        if stage not in STAGE_SPANS:
            return
        lo, hi = STAGE_SPANS[stage]
        overall = lo + (hi - lo) * min(max(fraction, 0.0), 1.0)
        with self._wlock:
            row = self._jobs.get(job_id)
            if row is None or job_id not in self._preparing or row["state"] not in _PROCESSING:
                return
            if row["stage"] == "printing":  # streaming: the stage is the printer's now; its detail says both
                self._halftoning[job_id] = _one_line(detail, 80) if stage == "halftoning" else stage
                base = self._print_detail.get(job_id, row["stage_detail"].split("; halftoning ")[0])
                self._progress(job_id, "printing", row["progress"], f"{base}; halftoning {self._halftoning[job_id]}")
                return
            if row["state"] != JobState.PROCESSING:
                return
            if row["stage"] != stage:  # a stage change is journalled
                self._set(job_id, stage=stage, stage_detail=_one_line(detail, 200), progress=overall)
                if stage == "halftoning":  # its growing folder has begun: the printer may follow it
                    runner = self._runners.get(row["printer"])
                    if runner is not None:
                        runner.wake()
            else:
                self._progress(job_id, stage, overall, detail)

    # --- preparation (worker processes) ------------------------------------------------------

    def _schedule(self) -> None:
        last_sweep = 0.0
        while not self._stopping.is_set():
            try:
                if time.monotonic() - last_sweep > _RETENTION_EVERY:
                    last_sweep = time.monotonic()
                    self._sweep()
                self._dispatch()
            except Exception:
                log.exception("scheduler")
            with self._wake:
                if not self._stopping.is_set():
                    self._wake.wait(1.0)

    def _sweep(self) -> None:
        ids = self.journal.delete_finished_before(time.time() - self.config.retention)
        with self._wlock, self._rlock:
            for i in ids:
                self._jobs.pop(i, None)

    def _hold_removed(self) -> None:
        """Hold the jobs of printers no longer in the config, and queue them again when it has
        them back (a reload, or a restart with another config).

        A job of a removed printer is ``pending-held [printer-removed]`` once nothing works on
        it (its worker finished, the printer's old thread finished or left its print); its
        separations are dropped (the printer may come back with other settings) and
        ``release`` refuses it while the printer is missing. A job its owner held stays as it is.
        """
        names = {p.name for p in self.config.printers}
        for job_id, row in sorted(self._jobs.items()):
            if row["state"] in TERMINAL_STATES or job_id in self._preparing:
                continue
            printer, reasons = row["printer"], row["state_reasons"]
            if printer not in names and row["state"] != "pending-held":
                retiring = self._replacing.get(printer)
                if retiring is not None and retiring.current_job == job_id:
                    continue  # its old thread finishes (or leaves) its print first
                self.spool.drop_separations(job_id)
                log.warning("job %d held: its printer %r is no longer in the config", job_id, printer)
                self._set(job_id, JobStatus.printer_removed(), stage="queued",
                          stage_detail="", progress=0.0, prepared=0,
                          message=f"its printer {printer!r} is no longer in the config; it prints once the "
                                  f"printer is back (or cancel it)")
            elif printer in names and row["state"] == "pending-held" and reasons == ["printer-removed"]:
                self._set(job_id, JobStatus.queued(), message="")

    def _dispatch(self) -> None:
        """Start preparing the next jobs, within the workers and the per-printer lookahead."""
        with self._wlock:
            if not self._stopping.is_set():
                self._hold_removed()
            if self._stopping.is_set() or self.executor is None:
                return
            if not self._spool_has_room():
                self._wait_for_space()
                return
            for job_id in sorted(self._stream_waiting):  # their sheets are in the printers: first
                row = self._jobs.get(job_id)
                if row is None or row["state"] in TERMINAL_STATES or row["prepared"] or job_id in self._preparing:
                    self._stream_waiting.discard(job_id)
                elif len(self._preparing) < self.executor.capacity:
                    self._prepare(row, printing=True)
            for pc in self.config.printers:
                runner = self._runners.get(pc.name)
                active = [r for i, r in sorted(self._jobs.items())
                          if r["printer"] == pc.name and r["state"] not in TERMINAL_STATES]
                if runner is not None and runner.mismatch:
                    continue  # its device does not match the config: nothing is prepared for it
                current = runner.current_job if runner is not None else None
                ahead = sum(1 for r in active if r["id"] != current
                            and (r["id"] in self._preparing or r["prepared"]))
                room = self.config.prepare_ahead + 1 - ahead
                for row in active:
                    if room <= 0 or len(self._preparing) >= self.executor.capacity:
                        break
                    if row["prepared"] or row["id"] in self._preparing:
                        continue
                    if row["state"] == JobState.PENDING:
                        self._prepare(row)
                        room -= 1
                    elif waits_for_operator(row):
                        self._prepare(row, printing=True)  # see start(): keeps waiting for resume
                        room -= 1

    def _spool_full(self, exc: BaseException | None = None) -> str:
        """Note that the spool is full: its reserve is released (the journal keeps working) and
        no preparation starts until space is freed. Returns the one line saying so."""
        if self._full is None:
            log.warning("the spool %s is full: jobs wait until space is freed", self.spool.root)
        self.spool.release_reserve()
        try:
            free = self.spool.free_bytes()
        except OSError:
            free = 0
        self._full = (time.monotonic(), free)
        why = next((text for text in _FULL if text in str(exc)), "No space left on device")
        return f"the spool {self.spool.root} is full ({why})"

    def _journal_full(self) -> bool:
        """The journal found the disk full: release the reserve; True if that freed space."""
        freed = self.spool.release_reserve()
        self._spool_full()
        return freed

    def _spool_has_room(self) -> bool:
        """False while the spool is full: until its free space grew by :data:`_SPOOL_FREED` and
        the reserve is taken again, or :data:`_SPOOL_FULL_RETRY` seconds passed (a job that
        finds it full again marks it full again)."""
        with self._wlock:
            if self._full is None:
                return True
            since, free = self._full
            try:
                grown = self.spool.free_bytes() >= free + _SPOOL_FREED
            except OSError:
                grown = False
            if not (grown and self.spool.keep_reserve()) and time.monotonic() - since < _SPOOL_FULL_RETRY:
                return False
            self._full = None
            log.warning("the spool %s has room again: preparing the jobs that waited", self.spool.root)
            for job_id, row in sorted(self._jobs.items()):  # they wait for their turn, no longer for space
                if row["state"] == "pending" and row["state_reasons"] == ["spool-full"]:
                    self._set(job_id, JobStatus.queued(), message="")
            return True

    def _wait_for_space(self) -> None:
        """While the spool is full: pending jobs say why they wait."""
        message = f"waiting for space: the spool {self.spool.root} is full; prepared once space is freed"
        for job_id, row in sorted(self._jobs.items()):
            if row["state"] == "pending" and row["state_reasons"] != ["spool-full"]:
                self._set(job_id, JobStatus.waiting_for_space(), message=message)

    def _refused_if_full(self, exc: BaseException) -> None:
        """Raise :class:`SpoolFull` for a submission the full spool could not take."""
        if _is_full(exc):
            raise SpoolFull(f"{self._spool_full(exc)}: the job was not accepted; submit it again once "
                            f"space is freed") from None

    def _prepare(self, row: dict[str, Any], *, printing: bool = False) -> None:
        """Start preparing a job in a worker; ``printing``: again, for a job its printer is
        streaming (it keeps its state; the new folder makes the same bits)."""
        job_id = row["id"]
        s = row["settings"]
        fields: dict[str, Any] = dict(stage="validating", stage_detail="", progress=0.0, message="")
        if row["started"] is None:
            fields["started"] = time.time()
        self.spool.cancel_flag(job_id).unlink(missing_ok=True)
        self.spool.drop_separations(job_id)
        if printing:
            self._halftoning[job_id] = "starting again (the worker died)"
        else:
            self._set(job_id, JobStatus.transforming(), **fields)
        assert self.executor is not None
        request = PrepareRequest(job_id, str(self.spool.document(job_id)), row["title"], JobSettings.from_dict(s),
                                 str(self.spool.separation(job_id)), str(self.spool.cancel_flag(job_id)),
                                 printing=printing)
        try:
            future = self.executor.submit(request)
        except ExecutorUnavailable as exc:
            if printing:
                # Its print goes on (the driver waits for the rows it has not sent); it is
                # prepared again as soon as the executor can (_dispatch), same bits.
                self._halftoning[job_id] = "waiting for a worker"
                if job_id not in self._stream_waiting:
                    self._stream_waiting.add(job_id)
                    self._set(job_id, message=_one_line(f"waiting for a worker: {exc}"))
                return
            self._set(job_id, JobStatus.queued(), stage="queued",
                      message=_one_line(f"waiting for a worker: {exc}"))
            return
        if job_id in self._stream_waiting:
            self._stream_waiting.discard(job_id)
            self._set(job_id, message="")
        self._preparing[job_id] = future
        future.add_done_callback(lambda f, job_id=job_id: self._prepared(job_id, f))

    def _stop_streaming(self, job_id: int, message: str, reasons: tuple[str, ...] = ("aborted-by-system",)) -> None:
        """A job's preparation failed for good: abort it, on the device too if it streams."""
        row = self._jobs.get(job_id)
        runner = self._runners.get(row["printer"]) if row is not None else None
        self.finish(job_id, JobStatus.aborted(reasons), message)
        if runner is not None and runner.current_job == job_id:
            runner.cancel_current()  # its thread then finds the job ended

    @staticmethod
    def _outcome(future: Future) -> tuple[Preparation, BaseException | None]:
        """How a worker's preparation ended (the outcomes of :mod:`.executor`)."""
        from printerd.pipeline import Cancelled

        try:
            future.result()
        except BadDocument as exc:
            return Preparation.BAD_DOCUMENT, exc
        except WorkerLost as exc:
            return Preparation.WORKER_LOST, exc
        except ExecutorUnavailable as exc:
            return Preparation.UNAVAILABLE, exc
        except Cancelled as exc:
            return Preparation.CANCELLED, exc
        except Exception as exc:  # noqa: BLE001 - the job fails, the daemon stays up
            return (Preparation.SPOOL_FULL if _is_full(exc) else Preparation.FAILED), exc
        return Preparation.DONE, None

    def _prepared(self, job_id: int, future: Future) -> None:
        """A worker finished (pool thread): the job model says what becomes of the job
        (:func:`~printerd.daemon.jobs.after_preparation`), this does it."""
        with self._wlock:
            self._preparing.pop(job_id, None)
            row = self._jobs.get(job_id)
            if row is None or row["state"] in TERMINAL_STATES:
                self.spool.forget(job_id)
                self._kick()
                return
            # its printer follows the growing folder, or (after a restart) it waits for the
            # operator's resume: either way the job keeps its state when prepared
            streaming = row["stage"] == "printing" or waits_for_operator(row)
            outcome, exc = self._outcome(future)
            if outcome is Preparation.WORKER_LOST and not self._stopping.is_set():
                self._deaths[job_id] = self._deaths.get(job_id, 0) + 1
            step = after_preparation(outcome, streaming=streaming, deaths=self._deaths.get(job_id, 0),
                                     stopping=self._stopping.is_set())
            if step is Next.LEAVE:
                return  # journal says processing, unprepared: prepared again at the next start
            if step is Next.ABORT:
                if outcome is Preparation.BAD_DOCUMENT:
                    self._stop_streaming(job_id, str(exc), ("document-format-error",))
                elif outcome is Preparation.WORKER_LOST:
                    self._stop_streaming(job_id, f"the worker process preparing the job died "
                                                 f"{self._deaths[job_id]} times ({exc})")
                else:
                    log.warning("job %d: preparation failed: %s: %s", job_id, type(exc).__name__, exc)
                    self._stop_streaming(job_id, f"{type(exc).__name__}: {exc}")
            elif step is Next.PREPARE_AGAIN:  # the print goes on; the new folder has the same bits
                self._prepare(row, printing=True)
            elif step is Next.WAIT_FOR_SPACE:  # a condition to wait out: prepared again once space is freed
                self.spool.drop_separations(job_id)  # first: the space it frees is not "freed"
                message = f"waiting for space: {self._spool_full(exc)}; prepared again once space is freed"
                log.warning("job %d: %s", job_id, message)
                if streaming:  # its print goes on, waiting for the rows (as for a lost executor)
                    self._halftoning[job_id] = "waiting for space in the spool"
                    self._stream_waiting.add(job_id)
                    self._set(job_id, message=_one_line(message))
                else:
                    self._set(job_id, JobStatus.waiting_for_space(), stage="queued", stage_detail="",
                              progress=0.0, message=_one_line(message))
            elif step is Next.REQUEUE:
                fields: dict[str, Any] = dict(stage="queued", stage_detail="", progress=0.0)
                if outcome is Preparation.UNAVAILABLE:  # not the job's fault: no death counted
                    fields["message"] = _one_line(f"preparing again: {exc}")
                self._set(job_id, JobStatus.queued(), **fields)
            else:
                self._halftoning.pop(job_id, None)
                base = self._print_detail.pop(job_id, None)
                if step is Next.STREAMED:  # complete now; its printer is sending it
                    self._set(job_id, prepared=1, stage_detail=base or row["stage_detail"].split("; halftoning ")[0])
                else:  # Next.READY
                    self._set(job_id, JobStatus.ready(), prepared=1, stage="halftoning",
                              stage_detail="separations ready; waiting for the printer",
                              progress=STAGE_SPANS["halftoning"][1])
                    runner = self._runners.get(row["printer"])
                    if runner is not None:
                        runner.wake()
        self._kick()

    # --- the public API ---------------------------------------------------------------------

    @staticmethod
    def _public(row: dict[str, Any]) -> dict[str, Any]:
        job = {k: row[k] for k in JOB_FIELDS}
        job["state_reasons"] = list(job["state_reasons"])
        return job

    def _row(self, job_id: int) -> dict[str, Any]:
        try:
            return self._jobs[int(job_id)]
        except (KeyError, TypeError, ValueError):
            raise NotFound(f"no job {job_id}") from None

    def _runner(self, name: str) -> PrinterRunner:
        runner = self._runners.get(name)
        if runner is None:
            raise NotFound(f"no printer {name!r}")
        return runner

    def _check_size(self, size: int) -> None:
        """A document's size against ``max-document-size`` (TooLarge) and zero (BadRequest)."""
        limit = self.config.max_document_bytes
        if size > limit:
            raise TooLarge(f"the document is {size} bytes; max-document-size is {limit}")
        if size == 0:
            raise BadRequest("the document is empty")

    def _admit(self, printer: str | None, title: str, *,
               size: int | None = None) -> tuple[str, str, PrinterRunner | None, JobSettings]:
        """The checks a new job passes before it gets a journal row, in the order its errors
        take precedence: the daemon accepting, the document's size (``None``: the document
        comes later), the title, the printer existing and accepting.

        Returns the printer's name, the title with unprintable characters blanked, the
        printer's runner (``None`` if it has none) and the job's settings, frozen from the
        configuration now so a reload does not change a queued job.
        """
        if not self._accepting:
            raise Unavailable("printerd is not accepting jobs (starting or shutting down)")
        if size is not None:
            self._check_size(size)
        if not isinstance(title, str) or len(title) > 1024:
            raise BadRequest("title: at most 1024 characters")
        title = "".join(c if c.isprintable() else " " for c in title)
        cfg = self.config
        name = printer if printer is not None else cfg.printers[0].name
        try:
            pc = cfg.printer(name)
        except KeyError:
            raise NotFound(f"no printer {name!r}") from None
        runner = self._runners.get(name)
        if runner is not None and not runner.accepting:
            raise Unavailable(f"printer {name!r} is not accepting jobs")
        settings = JobSettings(inkset=pc.inkset, dpi=pc.dpi, mapping=cfg.mapping_for(pc).as_dict(),
                               halftone=cfg.halftone_for(pc).as_dict())
        return name, title, runner, settings

    def submit(self, document: bytes, *, printer: str | None = None, title: str = "", hold: bool = False,
               owner_uid: int, owner: str, requesting_user: str | None = None, origin: str = "api") -> dict:
        """Accept a job: returns the Job once its document is durable in the spool and its row
        committed.

        Raises
        ------
        Unavailable
            Shutting down, or the printer is not accepting.
        TooLarge
            Over ``max-document-size``.
        BadRequest
            An empty document or a bad title.
        NotFound
            No such printer.
        """
        size = len(document)
        name, title, runner, settings = self._admit(printer, title, size=size)
        if not self._spool_has_room():  # the reserve is the journal's, not a new document's
            raise SpoolFull(f"the spool {self.spool.root} is full: the job was not accepted; submit it again "
                            f"once space is freed")
        try:
            upload = self.spool.write_upload(document)
        except OSError as exc:
            self._refused_if_full(exc)
            raise
        try:
            with self._wlock, self._full_refused():
                with self.journal.transaction() as db:
                    row = self.journal.insert(dict(
                        printer=name, title=title, owner_uid=int(owner_uid), owner=str(owner),
                        requesting_user=str(requesting_user or owner), origin=str(origin),
                        **(JobStatus.held() if hold else JobStatus.queued()).fields(), stage="queued", size=size, created=time.time(), settings=settings.as_dict()), db)
                    self.spool.accept(upload, row["id"])
                with self._rlock:
                    self._jobs[row["id"]] = row
                self._job_event(row["id"])
                public = self._public(row)
        finally:
            upload.unlink(missing_ok=True)
        if runner is not None:
            self.printer_changed(name)
        self._kick()
        return public

    @contextmanager
    def _full_refused(self) -> Iterator[None]:
        """Turn a full spool's error (an fsync, a rename, SQLite's commit) into :class:`SpoolFull`."""
        try:
            yield
        except (OSError, sqlite3.OperationalError) as exc:
            self._refused_if_full(exc)
            raise

    def create(self, *, printer: str | None = None, title: str = "", owner_uid: int, owner: str,
               requesting_user: str | None = None, origin: str = "ipp") -> dict:
        """A job whose document comes later (IPP Create-Job): ``pending-held [job-incoming]``
        until :meth:`add_document` gives it one; it is a journal row like any other job.

        Raises what :meth:`submit` raises, but for the document's checks.
        """
        name, title, _runner, settings = self._admit(printer, title)
        with self._wlock:
            row = self.journal.insert(dict(
                printer=name, title=title, owner_uid=int(owner_uid), owner=str(owner),
                requesting_user=str(requesting_user or owner), origin=str(origin),
                **JobStatus.incoming().fields(), stage="queued", size=0,
                created=time.time(), settings=settings.as_dict()))
            with self._rlock:  # readers iterate the cache under this lock
                self._jobs[row["id"]] = row
            self._job_event(row["id"])
            return self._public(row)

    def add_document(self, job_id: int, document: bytes) -> dict:
        """The document of a job made by :meth:`create`: durable in the spool, then the job
        is ``pending [job-queued]`` (Conflict if the job is not waiting for its document)."""
        size = len(document)
        self._check_size(size)
        with self._wlock:
            row = self._row(job_id)
            if JobStatus.of(row) != JobStatus.incoming():
                raise Conflict(f"job {row['id']} is {row['state']}; it is not waiting for a document")
        if not self._spool_has_room():
            raise SpoolFull(f"the spool {self.spool.root} is full: the document was not accepted; send it again "
                            f"once space is freed")
        try:
            upload = self.spool.write_upload(document)
        except OSError as exc:
            self._refused_if_full(exc)
            raise
        try:
            with self._wlock, self._full_refused():
                row = self._row(job_id)
                if JobStatus.of(row) != JobStatus.incoming():
                    raise Conflict(f"job {row['id']} is {row['state']}; it is not waiting for a document")
                self.spool.accept(upload, row["id"])
                self._set(row["id"], JobStatus.queued(), size=size)
                public = self._public(self._jobs[row["id"]])
        finally:
            upload.unlink(missing_ok=True)
        self.printer_changed(public["printer"])
        self._kick()
        return public

    def jobs(self, all: bool = False, printer: str | None = None) -> list[dict]:  # noqa: A002 - the API's name
        """Jobs in id order: active ones, or (``all``) the finished ones kept too."""
        with self._rlock:
            return [self._public(r) for i, r in sorted(self._jobs.items())
                    if (all or r["state"] not in TERMINAL_STATES) and (printer is None or r["printer"] == printer)]

    def job(self, job_id: int) -> dict:
        with self._rlock:
            return self._public(self._row(job_id))

    def cancel(self, job_id: int) -> dict:
        """Cancel a job that has not finished (Conflict otherwise)."""
        with self._wlock:
            row = self._row(job_id)
            job_id = row["id"]
            if row["state"] in TERMINAL_STATES:
                raise Conflict(f"job {job_id} is already {row['state']}")
            runner = self._runners.get(row["printer"])
            if job_id in self._preparing:  # also a streamed job: its worker stops
                self.spool.set_cancel(job_id)
            if runner is not None and runner.current_job == job_id:
                runner.cancel_current()
                if PROCESSING_TO_STOP_POINT not in row["state_reasons"]:
                    self._set(job_id, state_reasons=row["state_reasons"] + [PROCESSING_TO_STOP_POINT])
            else:
                self.finish(job_id, JobStatus.canceled(), "canceled")
            return self._public(self._jobs[job_id])

    def hold(self, job_id: int) -> dict:
        """pending -> pending-held (Conflict from any state but pending and pending-held)."""
        with self._wlock:
            row = self._row(job_id)
            if row["state"] == JobState.PENDING:
                self._set(row["id"], JobStatus.held(),
                          message="held")
            elif row["state"] != JobState.PENDING_HELD:
                raise Conflict(f"job {row['id']} is {row['state']}; only a pending job can be held")
            return self._public(self._jobs[row["id"]])

    def release(self, job_id: int) -> dict:
        """pending-held -> pending (Conflict if the job is not held)."""
        with self._wlock:
            row = self._row(job_id)
            if row["state"] != JobState.PENDING_HELD:
                raise Conflict(f"job {row['id']} is {row['state']}, not held")
            if "job-incoming" in row["state_reasons"]:
                raise Conflict(f"job {row['id']} has no document yet")
            if row["printer"] not in {p.name for p in self.config.printers}:
                raise Conflict(f"job {row['id']}'s printer {row['printer']!r} is not in the config; it is "
                               f"released when the printer is back")
            self._set(row["id"], JobStatus.queued(), message="")
            public = self._public(self._jobs[row["id"]])
        self._kick()
        return public

    def _describe(self, runner: PrinterRunner) -> dict:
        queued = sum(1 for r in self._jobs.values()
                     if r["printer"] == runner.name and r["state"] not in TERMINAL_STATES
                     and r["id"] != runner.current_job)
        return runner.describe(queued)

    def printers(self) -> list[dict]:
        with self._rlock:
            return [self._describe(r) for r in self._runners.values()]

    def printer(self, name: str) -> dict:
        with self._rlock:
            return self._describe(self._runner(name))

    def pause(self, name: str) -> dict:
        """Start no new job on ``name`` (the one printing finishes)."""
        with self._wlock:
            runner = self._runner(name)
            runner.paused = True
        self.printer_changed(name)
        return self.printer(name)

    def resume(self, name: str) -> dict:
        """Clear a pause and continue a processing-stopped job (now, or when its condition clears)."""
        with self._wlock:
            runner = self._runner(name)
        runner.resume()
        self.printer_changed(name)
        self._kick()
        return self.printer(name)

    def status(self) -> dict:
        with self._rlock:
            return {"version": _version(), "pid": os.getpid(),
                    "uptime": round(time.monotonic() - self._started_mono, 3),
                    "queue_length": sum(1 for r in self._jobs.values() if r["state"] not in TERMINAL_STATES),
                    "printers": [self._describe(r) for r in self._runners.values()],
                    "executor": self.executor.describe() if self.executor is not None else None}
