"""The engine: jobs and printers, thread-safe, behind the fronts (the local API, IPP).

:class:`Engine` owns the spool, the job table (:mod:`.jobtable`: the journal, cached, with
events), the scheduler (:mod:`.scheduler`: preparations on the worker processes) and one
thread per printer (:mod:`.printers`, which reach the engine through
:class:`~printerd.daemon.printers.PrinterHost`). Every public method is quick (a journal
transaction at most) and safe from any thread; the API calls them through
``asyncio.to_thread``. Authorization (owner or operator) is the fronts' business; the engine
keeps ``owner_uid`` on every job.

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
"""

from __future__ import annotations

import logging
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

from .config import Config, PrinterConfig
from .errors import BadRequest, Conflict, NotFound, SpoolFull, TooLarge, Unavailable
from .executor import Executor
from .jobs import (PROCESSING_TO_STOP_POINT, STAGE_SPANS, TERMINAL_STATES, JobSettings, JobState, JobStatus,
                   waits_for_operator)
from .jobtable import JobTable, one_line
from .journal import Journal
from .printers import PrinterRunner
from .scheduler import Scheduler
from .space import SpoolSpace, is_full
from .spool import Spool

__all__ = ["Engine", "STAGE_SPANS"]

log = logging.getLogger("printerd.engine")

#: The states of a job a worker or printer is working on.
_PROCESSING = frozenset({JobState.PROCESSING.value, JobState.PROCESSING_STOPPED.value})


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("printerd")
    except Exception:
        return "0.1.0"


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
            journal = Journal(config.journal)
        except BaseException:
            self.spool.close()
            raise
        self.table = JobTable(journal)
        self.space = SpoolSpace(self.spool, self.table)
        journal.on_full = self.space.journal_full
        self._runners: dict[str, PrinterRunner] = {}
        # printers whose old thread finishes its job first (removed or changed by a reload)
        self._replacing: dict[str, PrinterRunner] = {}
        self.scheduler = Scheduler(self.table, self.spool, self._runners, self._replacing, self.space,
                                   lambda: self.config, self.finish)
        self._accepting = False
        self._started = time.time()
        self._started_mono = time.monotonic()

    @property
    def journal(self) -> Journal:
        return self.table.journal

    @property
    def executor(self) -> Executor | None:
        """Where jobs are prepared (None before :meth:`start`)."""
        return self.scheduler.executor

    # --- lifecycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Recover the journal, start the workers, the printers and the scheduler."""
        with self.table.wlock:
            rows, damaged = self.journal.load()
            for damage in damaged:  # set aside: the other jobs run, this one's document is kept
                document = self.spool.document(damage.job_id)
                kept = self.spool.set_aside(document, f"{damage}") if document.exists() else None
                message = f"{damage}" + (f"; its document is kept as {kept}" if kept else "")
                log.warning("job %d set aside: %s", damage.job_id, message)
                rows.append(self.journal.repair(damage, one_line(message), time.time()))
            self.table.load(rows)
            for job_id, row in list(self.table.rows.items()):
                if row["state"] in TERMINAL_STATES or row["state"] in (JobState.PENDING, JobState.PENDING_HELD):
                    continue
                if row["prepared"] and self.spool.separations_complete(job_id):
                    if waits_for_operator(row):
                        continue  # still waits for the operator's resume
                    if row["stage"] == "printing":  # its printer continues it where the device says
                        self.table.set(job_id, JobStatus.printing(), message="continuing after a restart")
                    else:
                        self.table.set(job_id, JobStatus.ready(), stage="halftoning",
                                       stage_detail="separations ready; waiting for the printer",
                                       progress=STAGE_SPANS["halftoning"][1], message="")
                elif waits_for_operator(row):
                    # Stopped on a failed sheet while it streamed (its folder not complete at
                    # the crash): it still waits for the operator's resume, and is prepared
                    # again meanwhile (Scheduler.dispatch), keeping that state.
                    self.table.set(job_id, prepared=0)
                else:  # its preparation was cut short: do it again (same settings, same dots)
                    self.table.set(job_id, JobStatus.queued(), stage="queued", stage_detail="", progress=0.0,
                                   prepared=0, message="")
            active = {i for i, r in self.table.rows.items() if r["state"] not in TERMINAL_STATES}
            orphans = self.spool.clean(active, set(self.table.rows))
            if orphans:
                log.warning("%d document%s that no job of the journal owns kept in %s", len(orphans),
                            "" if len(orphans) == 1 else "s", self.spool.orphans)
        for pc in self.config.printers:
            self._start_runner(pc)
        # The settings' checks that need the pipeline's libraries run in a worker that has
        # them loaded, while the printers connect (ConfigError: serve stops and exits 2).
        self.scheduler.start()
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
        self.scheduler.stop()
        runners = list(self._runners.values())
        deadline = time.monotonic() + (timeout if drain else 0.0)
        # A job printing while its worker halftones it (streaming) is a job printing now:
        # its worker finishes it (within the drain) before the workers are stopped.
        streamed = self.scheduler.futures_of({r.current_job for r in runners if r.current_job is not None})
        if streamed:
            from concurrent.futures import wait

            wait(streamed, timeout=max(0.0, deadline - time.monotonic()))
        self.scheduler.close()
        for r in runners:
            r.stop()
        # Wait for the jobs printing now, but not for one stopped on a device condition (it
        # may wait for the operator for hours): the device keeps it, the next start resumes it.
        for r in runners:
            while not r.join(0.1) and time.monotonic() < deadline:
                job = self.table.rows.get(r.current_job) if r.current_job is not None else None
                if job is not None and job["state"] == JobState.PROCESSING_STOPPED:
                    break
        # A printer thread still running from here on changes nothing: the journal keeps the
        # job as it was, with its device job id, for the next start.
        self.table.close()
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
        (``pending-held [printer-removed]``, :meth:`Scheduler.hold_removed
        <printerd.daemon.scheduler.Scheduler.hold_removed>`) until it comes back. The spool
        and the socket are kept (they need a restart).
        """
        with self.table.wlock:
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
        self.scheduler.kick()

    def _replace_runner(self, runner: PrinterRunner) -> None:
        runner.join(None)
        runner.close_child()
        with self.table.wlock:
            self._replacing.pop(runner.name, None)
            pc = next((p for p in self.config.printers if p.name == runner.name), None)
            if pc is not None and not self.scheduler.stopping.is_set() and runner.name not in self._runners:
                self._start_runner(pc)
        self.printer_changed(runner.name)
        self.scheduler.kick()

    # --- events -----------------------------------------------------------------------------

    def subscribe(self, callback: Callable[[dict], None]) -> Callable[[], None]:
        """Call ``callback(event)`` on every change (from engine threads; it must not block).

        Events are ``{"type": "job", "job": Job}`` and ``{"type": "printer", "printer": Printer}``.
        Returns the function that unsubscribes.
        """
        return self.table.subscribe(callback)

    def printer_changed(self, name: str) -> None:
        """The printer's description changed: an event."""
        runner = self._runners.get(name)
        if runner is not None:
            with self.table.rlock:
                event = {"type": "printer", "printer": self._describe(runner)}
            self.table.emit(event)

    # --- the printer threads' interface (PrinterHost; each move one journal transaction) -----

    def finish(self, job_id: int, status: JobStatus, message: str, *, result: Any = None) -> None:
        """End job ``job_id`` in the terminal ``status`` (no-op if it has ended already)."""
        with self.table.wlock:
            row = self.table.rows.get(job_id)
            if row is None or row["state"] in TERMINAL_STATES:
                return
            fields: dict[str, Any] = dict(message=one_line(message), completed=time.time())
            if status.state == JobState.COMPLETED:
                fields.update(stage="done", stage_detail="", progress=1.0)
                if result is not None:
                    fields["printed_job_id"] = result.job_id
            if self.table.closed:
                return
            if status.state == JobState.ABORTED:
                log.warning("job %d aborted (%s): %s", job_id, ", ".join(status.reasons), one_line(message))
            self.table.set(job_id, status, **fields)
            self.spool.forget(job_id)
            self.scheduler.forget(job_id)
            self.table.ended(job_id)
        runner = self._runners.get(self.table.rows[job_id]["printer"])
        if runner is not None:
            self.printer_changed(runner.name)
        self.scheduler.kick()

    def streamable(self, job_id: int) -> bool:
        """Whether job ``job_id`` is being prepared and its printer may follow it: its growing
        folder has begun, or it is printing already (a preparation started again)."""
        row = self.table.rows.get(job_id)
        if row is None or not self.scheduler.preparing(job_id) or row["state"] not in _PROCESSING:
            return False
        return row["stage"] == "printing" or (row["stage"] == "halftoning"
                                              and self.spool.separations_growing(job_id))

    def preparation_abandoned(self, job_id: int) -> bool:
        """Whether the daemon stops with job ``job_id``'s worker gone and its folder incomplete."""
        return (self.scheduler.stopping.is_set() and not self.scheduler.preparing(job_id)
                and not self.spool.separations_complete(job_id))

    def claim(self, printer: str) -> dict[str, Any] | None:
        """The next job ready to print on ``printer`` (called by its thread), or None: a
        prepared one, or one whose separations are growing (streaming)."""
        with self.table.rlock:
            ready = [r for i, r in sorted(self.table.rows.items())
                     if r["printer"] == printer and r["state"] in _PROCESSING
                     and (r["prepared"] or self.streamable(i))]
            # A job the device may hold already (it has a device job id: the daemon restarted
            # mid-print) goes first: the device refuses any other job until it is finished.
            ready.sort(key=lambda r: (r["printed_job_id"] is None, r["id"]))
            return dict(ready[0]) if ready else None

    def device_job_known(self, device_id: int) -> bool:
        """Whether an active job has ``device_id`` as its device job id."""
        with self.table.rlock:
            return any(r["printed_job_id"] == device_id and r["state"] not in TERMINAL_STATES
                       for r in self.table.rows.values())

    def device_job_of(self, job_id: int) -> int | None:
        """The device job id the journal has for ``job_id`` (None: none, or no such job)."""
        with self.table.rlock:
            row = self.table.rows.get(job_id)
            return None if row is None else row["printed_job_id"]

    def device_job_owner(self, device_id: int) -> dict[str, Any] | None:
        """The journal's job (in any state, the latest) whose device job id is ``device_id``;
        None if the journal knows no such job (another host's, or an earlier journal's)."""
        with self.table.rlock:
            rows = [r for r in self.table.rows.values() if r["printed_job_id"] == device_id]
            return dict(max(rows, key=lambda r: r["id"])) if rows else None

    def start_printing(self, job_id: int, device_id: int) -> dict[str, Any] | None:
        """The printer thread starts (or restarts) printing the job; None if it has ended."""
        with self.table.wlock:
            row = self.table.rows.get(job_id)
            if row is None or row["state"] in TERMINAL_STATES:
                return None
            fields: dict[str, Any] = dict(stage="printing", message="", printed_job_id=device_id)
            if row["stage"] != "printing":
                fields.update(progress=STAGE_SPANS["printing"][0], stage_detail="starting")
            return dict(self.table.set(job_id, JobStatus.printing(), **fields))

    def job_stopped(self, job_id: int, reasons: list[str], message: str, *, clear_device_job: bool = False) -> None:
        with self.table.wlock:
            row = self.table.rows.get(job_id)
            if row is None or row["state"] in TERMINAL_STATES:
                return
            fields: dict[str, Any] = {}
            if clear_device_job:
                fields["printed_job_id"] = None
            if row["state"] != JobState.PROCESSING_STOPPED or row["state_reasons"] != reasons \
                    or row["message"] != message or fields:
                self.table.set(job_id, JobStatus.stopped(reasons), message=one_line(message), **fields)

    def job_resumed(self, job_id: int) -> None:
        with self.table.wlock:
            row = self.table.rows.get(job_id)
            if row is not None and row["state"] == JobState.PROCESSING_STOPPED:
                self.table.set(job_id, JobStatus.printing(), message="")

    def separations_missing(self, job_id: int) -> None:
        """The job's separations are missing: back to the queue, to be prepared again."""
        with self.table.wlock:
            if self.table.rows.get(job_id, {}).get("state") not in TERMINAL_STATES:
                self.table.set(job_id, JobStatus.queued(), stage="queued", prepared=0, stage_detail="",
                               progress=0.0, message="separations missing; preparing again")
        self.scheduler.kick()

    def job_lost(self, job_id: int, message: str) -> None:
        with self.table.wlock:
            if self.table.rows.get(job_id, {}).get("state") not in TERMINAL_STATES:
                self.table.set(job_id, printed_job_id=None, message=one_line(f"printing again from the start: {message}"))

    def print_progress(self, job_id: int, fraction: float, detail: str) -> None:
        self.scheduler.print_progress(job_id, fraction, detail)

    # --- the public API ---------------------------------------------------------------------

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
        upload = self._upload(document, "the job was not accepted; submit it again")
        try:
            with self.table.wlock, self._full_refused():
                with self.journal.transaction() as db:
                    row = self.journal.insert(dict(
                        printer=name, title=title, owner_uid=int(owner_uid), owner=str(owner),
                        requesting_user=str(requesting_user or owner), origin=str(origin),
                        **(JobStatus.held() if hold else JobStatus.queued()).fields(), stage="queued",
                        size=size, created=time.time(), settings=settings.as_dict()), db)
                    self.spool.accept(upload, row["id"])
                public = self.table.public(self.table.add(row))  # committed with its document
        finally:
            upload.unlink(missing_ok=True)
        if runner is not None:
            self.printer_changed(name)
        self.scheduler.kick()
        return public

    def _refused_if_full(self, exc: BaseException) -> None:
        """Raise :class:`SpoolFull` for a submission the full spool could not take."""
        if is_full(exc):
            raise SpoolFull(f"{self.space.full(exc)}: the job was not accepted; submit it again once "
                            f"space is freed") from None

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
        row = self.table.insert(dict(
            printer=name, title=title, owner_uid=int(owner_uid), owner=str(owner),
            requesting_user=str(requesting_user or owner), origin=str(origin),
            **JobStatus.incoming().fields(), stage="queued", size=0,
            created=time.time(), settings=settings.as_dict()))
        return self.table.public(row)

    def _upload(self, document: bytes, refused: str):
        """``document`` written durably in the spool's uploads (its path), or SpoolFull saying
        ``refused`` when the disk is full (the reserve is the journal's, not a new document's)."""
        if not self.space.has_room():
            raise SpoolFull(f"the spool {self.spool.root} is full: {refused} once space is freed")
        try:
            return self.spool.write_upload(document)
        except OSError as exc:
            self._refused_if_full(exc)
            raise

    def add_document(self, job_id: int, document: bytes) -> dict:
        """The document of a job made by :meth:`create`: durable in the spool, then the job
        is ``pending [job-queued]`` (Conflict if the job is not waiting for its document)."""
        size = len(document)
        self._check_size(size)
        with self.table.wlock:
            row = self.table.row(job_id)
            if JobStatus.of(row) != JobStatus.incoming():
                raise Conflict(f"job {row['id']} is {row['state']}; it is not waiting for a document")
        upload = self._upload(document, "the document was not accepted; send it again")
        try:
            with self.table.wlock, self._full_refused():
                row = self.table.row(job_id)
                if JobStatus.of(row) != JobStatus.incoming():
                    raise Conflict(f"job {row['id']} is {row['state']}; it is not waiting for a document")
                self.spool.accept(upload, row["id"])
                self.table.set(row["id"], JobStatus.queued(), size=size)
                public = self.table.public(self.table.rows[row["id"]])
        finally:
            upload.unlink(missing_ok=True)
        self.printer_changed(public["printer"])
        self.scheduler.kick()
        return public

    def jobs(self, all: bool = False, printer: str | None = None) -> list[dict]:  # noqa: A002 - the API's name
        """Jobs in id order: active ones, or (``all``) the finished ones kept too."""
        with self.table.rlock:
            return [self.table.public(r) for i, r in sorted(self.table.rows.items())
                    if (all or r["state"] not in TERMINAL_STATES) and (printer is None or r["printer"] == printer)]

    def job(self, job_id: int) -> dict:
        with self.table.rlock:
            return self.table.public(self.table.row(job_id))

    def cancel(self, job_id: int) -> dict:
        """Cancel a job that has not finished (Conflict otherwise)."""
        with self.table.wlock:
            row = self.table.row(job_id)
            job_id = row["id"]
            if row["state"] in TERMINAL_STATES:
                raise Conflict(f"job {job_id} is already {row['state']}")
            runner = self._runners.get(row["printer"])
            if self.scheduler.preparing(job_id):  # also a streamed job: its worker stops
                self.spool.set_cancel(job_id)
            if runner is not None and runner.current_job == job_id:
                runner.cancel_current()
                if PROCESSING_TO_STOP_POINT not in row["state_reasons"]:
                    self.table.set(job_id, state_reasons=row["state_reasons"] + [PROCESSING_TO_STOP_POINT])
            else:
                self.finish(job_id, JobStatus.canceled(), "canceled")
            return self.table.public(self.table.rows[job_id])

    def hold(self, job_id: int) -> dict:
        """pending -> pending-held (Conflict from any state but pending and pending-held)."""
        with self.table.wlock:
            row = self.table.row(job_id)
            if row["state"] == JobState.PENDING:
                self.table.set(row["id"], JobStatus.held(), message="held")
            elif row["state"] != JobState.PENDING_HELD:
                raise Conflict(f"job {row['id']} is {row['state']}; only a pending job can be held")
            return self.table.public(self.table.rows[row["id"]])

    def release(self, job_id: int) -> dict:
        """pending-held -> pending (Conflict if the job is not held)."""
        with self.table.wlock:
            row = self.table.row(job_id)
            if row["state"] != JobState.PENDING_HELD:
                raise Conflict(f"job {row['id']} is {row['state']}, not held")
            if "job-incoming" in row["state_reasons"]:
                raise Conflict(f"job {row['id']} has no document yet")
            if row["printer"] not in {p.name for p in self.config.printers}:
                raise Conflict(f"job {row['id']}'s printer {row['printer']!r} is not in the config; it is "
                               f"released when the printer is back")
            self.table.set(row["id"], JobStatus.queued(), message="")
            public = self.table.public(self.table.rows[row["id"]])
        self.scheduler.kick()
        return public

    def _describe(self, runner: PrinterRunner) -> dict:
        queued = sum(1 for r in self.table.rows.values()
                     if r["printer"] == runner.name and r["state"] not in TERMINAL_STATES
                     and r["id"] != runner.current_job)
        return runner.describe(queued)

    def printers(self) -> list[dict]:
        with self.table.rlock:
            return [self._describe(r) for r in self._runners.values()]

    def printer(self, name: str) -> dict:
        with self.table.rlock:
            return self._describe(self._runner(name))

    def pause(self, name: str) -> dict:
        """Start no new job on ``name`` (the one printing finishes)."""
        with self.table.wlock:
            runner = self._runner(name)
            runner.paused = True
        self.printer_changed(name)
        return self.printer(name)

    def resume(self, name: str) -> dict:
        """Clear a pause and continue a processing-stopped job (now, or when its condition clears)."""
        with self.table.wlock:
            runner = self._runner(name)
        runner.resume()
        self.printer_changed(name)
        self.scheduler.kick()
        return self.printer(name)

    def status(self) -> dict:
        with self.table.rlock:
            return {"version": _version(), "pid": os.getpid(),
                    "uptime": round(time.monotonic() - self._started_mono, 3),
                    "queue_length": sum(1 for r in self.table.rows.values() if r["state"] not in TERMINAL_STATES),
                    "printers": [self._describe(r) for r in self._runners.values()],
                    "executor": self.executor.describe() if self.executor is not None else None}
