"""The scheduler: which jobs are prepared when, and what becomes of them when their worker returns.

One thread starts preparations (validate, map, halftone into the job's separation folder) on
the executor (:mod:`.executor`), within the executor's capacity and ``prepare-ahead`` jobs
per printer beyond the one printing, so memory stays bounded however many jobs are queued;
it also sweeps finished jobs past their ``retention``. When a worker returns, the job model
(:func:`~printerd.daemon.jobs.after_preparation`) says what becomes of the job and
:meth:`Scheduler.prepared` does it.

Streaming: a job's printer may claim it while its worker still halftones it, once the
worker has begun its growing separation folder (``docs/daemon.md``, "Streaming"). Such a job
keeps its state when its worker returns; a lost worker is replaced and the folder made
again (same bits) while the print goes on.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable, Collection, Mapping
from concurrent.futures import Future
from typing import Any

from .config import Config
from .executor import Executor, ExecutorUnavailable, WorkerLost
from .executors import make_executor
from .jobs import (STAGE_SPANS, TERMINAL_STATES, JobSettings, JobState, JobStatus, Next, Preparation,
                   PrepareRequest, after_preparation, waits_for_operator)
from .jobtable import JobTable, one_line
from .printers import PrinterRunner
from .space import SpoolSpace, is_full
from .spool import Spool
from .workers import BadDocument

__all__ = ["Scheduler", "Finish"]

log = logging.getLogger("printerd.engine")

_RETENTION_EVERY = 30.0  # seconds between retention sweeps
#: The states of a job a worker or printer is working on.
_PROCESSING = frozenset({JobState.PROCESSING.value, JobState.PROCESSING_STOPPED.value})

#: ``finish(job_id, status, message)``: the engine ends a job (:meth:`Engine.finish`).
Finish = Callable[[int, JobStatus, str], None]


class Scheduler:
    """Preparations of jobs on the executor (see the module docstring).

    Parameters
    ----------
    table : JobTable
    spool : Spool
    runners : Mapping
        Printer name -> its :class:`~printerd.daemon.printers.PrinterRunner` (the engine's,
        changed by a reload).
    retiring : Mapping
        Printer name -> the runner a reload stopped, finishing its job first (the engine's).
    space : SpoolSpace
        Whether the spool has room: no preparation starts while it is full.
    config : callable
        The config now (a reload replaces it).
    finish : Finish
        Ends a job (an aborted preparation).
    """

    def __init__(self, table: JobTable, spool: Spool, runners: Mapping[str, PrinterRunner],
                 retiring: Mapping[str, PrinterRunner], space: SpoolSpace, config: Callable[[], Config],
                 finish: Finish) -> None:
        self.table = table
        self.spool = spool
        self.runners = runners
        self.retiring = retiring
        self.space = space
        self.config = config
        self.finish = finish
        self.executor: Executor | None = None
        self.stopping = threading.Event()
        self._preparing: dict[int, Future] = {}
        self._deaths: dict[int, int] = {}
        self._halftoning: dict[int, str] = {}  # halftoning detail of jobs printed while prepared
        self._print_detail: dict[int, str] = {}  # the printer's last detail of those jobs
        # streamed jobs (their printer follows the folder) waiting for the executor to take
        # their preparation again (a Dask scheduler gone with fallback = "wait")
        self._stream_waiting: set[int] = set()
        self._wake = threading.Condition()
        self._thread: threading.Thread | None = None

    # --- lifecycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Start the executor's workers, check the config's settings in one of them
        (:meth:`Executor.check_settings <printerd.daemon.executor.Executor.check_settings>`:
        ConfigError), and start the scheduler's thread."""
        self.executor = make_executor(self.config(), self.worker_progress)
        self.executor.start()
        self.executor.check_settings(self.config())
        self._thread = threading.Thread(target=self._run, name="printerd-scheduler", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Start nothing more (the executor keeps running until :meth:`close`)."""
        self.stopping.set()
        self.kick()
        if self._thread is not None:
            self._thread.join(5.0)

    def close(self) -> None:
        """Stop the executor; jobs being prepared are abandoned (prepared again at the next start)."""
        if self.executor is not None:
            self.executor.close()

    def kick(self) -> None:
        """Look at the queue now."""
        with self._wake:
            self._wake.notify_all()

    # --- what the engine asks ---------------------------------------------------------------

    def preparing(self, job_id: int) -> bool:
        return job_id in self._preparing

    def futures_of(self, job_ids: Collection[int]) -> list[Future]:
        """The preparations of jobs ``job_ids`` still running."""
        with self.table.wlock:
            return [f for job_id, f in self._preparing.items() if job_id in job_ids]

    def forget(self, job_id: int) -> None:
        """Job ``job_id`` ended (under the table's ``wlock``): stop its worker, drop its state."""
        if job_id in self._preparing:
            # Its worker is still at it (a cancel, or a streamed job's print ended): the
            # flag stops it at its next check; the spool's forget() removed any flag set
            # before, so it is set after, and removed when the worker's result comes.
            self.spool.set_cancel(job_id)
        self._halftoning.pop(job_id, None)
        self._print_detail.pop(job_id, None)
        self._deaths.pop(job_id, None)
        self._stream_waiting.discard(job_id)

    # --- progress ---------------------------------------------------------------------------

    def print_progress(self, job_id: int, fraction: float, detail: str) -> None:
        """The printer's progress; a streamed job's detail says the halftoning's too."""
        lo, hi = STAGE_SPANS["printing"]
        halftoning = self._halftoning.get(job_id)
        if halftoning:
            self._print_detail[job_id] = detail
            detail = f"{detail}; halftoning {halftoning}"
        self.table.progress(job_id, "printing", lo + (hi - lo) * min(max(fraction, 0.0), 1.0), detail)

    def worker_progress(self, job_id: int, stage: str, fraction: float, detail: str) -> None:
        """The executor's progress of a job (its ``on_progress``)."""
        if stage not in STAGE_SPANS:
            return
        lo, hi = STAGE_SPANS[stage]
        overall = lo + (hi - lo) * min(max(fraction, 0.0), 1.0)
        with self.table.wlock:
            row = self.table.get(job_id)
            if row is None or job_id not in self._preparing or row["state"] not in _PROCESSING:
                return
            if row["stage"] == "printing":  # streaming: the stage is the printer's now; its detail says both
                self._halftoning[job_id] = one_line(detail, 80) if stage == "halftoning" else stage
                base = self._print_detail.get(job_id, row["stage_detail"].split("; halftoning ")[0])
                self.table.progress(job_id, "printing", row["progress"],
                                    f"{base}; halftoning {self._halftoning[job_id]}")
                return
            if row["state"] != JobState.PROCESSING:
                return
            if row["stage"] != stage:  # a stage change is journalled
                self.table.set(job_id, stage=stage, stage_detail=one_line(detail, 200), progress=overall)
                if stage == "halftoning":  # its growing folder has begun: the printer may follow it
                    runner = self.runners.get(row["printer"])
                    if runner is not None:
                        runner.wake()
            else:
                self.table.progress(job_id, stage, overall, detail)

    # --- the thread -------------------------------------------------------------------------

    def _run(self) -> None:
        last_sweep = 0.0
        while not self.stopping.is_set():
            try:
                if time.monotonic() - last_sweep > _RETENTION_EVERY:
                    last_sweep = time.monotonic()
                    self._sweep()
                self.dispatch()
            except Exception:
                log.exception("scheduler")
            with self._wake:
                if not self.stopping.is_set():
                    self._wake.wait(1.0)

    def _sweep(self) -> None:
        self.table.delete(self.table.journal.delete_finished_before(time.time() - self.config().retention))

    def hold_removed(self) -> None:
        """Hold the jobs of printers no longer in the config, and queue them again when it has
        them back (a reload, or a restart with another config).

        A job of a removed printer is ``pending-held [printer-removed]`` once nothing works on
        it (its worker finished, the printer's old thread finished or left its print); its
        separations are dropped (the printer may come back with other settings) and
        ``release`` refuses it while the printer is missing. A job its owner held stays as it is.
        """
        names = {p.name for p in self.config().printers}
        table = self.table
        for job_id, row in sorted(table.rows.items()):
            if row["state"] in TERMINAL_STATES or job_id in self._preparing:
                continue
            printer = row["printer"]
            if printer not in names and row["state"] != JobState.PENDING_HELD:
                retiring = self.retiring.get(printer)
                if retiring is not None and retiring.current_job == job_id:
                    continue  # its old thread finishes (or leaves) its print first
                self.spool.drop_separations(job_id)
                log.warning("job %d held: its printer %r is no longer in the config", job_id, printer)
                table.set(job_id, JobStatus.printer_removed(), stage="queued", stage_detail="", progress=0.0,
                          prepared=0, message=f"its printer {printer!r} is no longer in the config; it prints "
                                              f"once the printer is back (or cancel it)")
            elif printer in names and JobStatus.of(row) == JobStatus.printer_removed():
                table.set(job_id, JobStatus.queued(), message="")

    def dispatch(self) -> None:
        """Start preparing the next jobs, within the workers and the per-printer lookahead."""
        table = self.table
        with table.wlock:
            if not self.stopping.is_set():
                self.hold_removed()
            if self.stopping.is_set() or self.executor is None:
                return
            if not self.space.has_room():
                self.space.wait()
                return
            for job_id in sorted(self._stream_waiting):  # their sheets are in the printers: first
                row = table.get(job_id)
                if row is None or row["state"] in TERMINAL_STATES or row["prepared"] or job_id in self._preparing:
                    self._stream_waiting.discard(job_id)
                elif len(self._preparing) < self.executor.capacity:
                    self._prepare(row, printing=True)
            config = self.config()
            for pc in config.printers:
                runner = self.runners.get(pc.name)
                if runner is not None and runner.mismatch:
                    continue  # its device does not match the config: nothing is prepared for it
                active = [r for i, r in sorted(table.rows.items())
                          if r["printer"] == pc.name and r["state"] not in TERMINAL_STATES]
                current = runner.current_job if runner is not None else None
                ahead = sum(1 for r in active if r["id"] != current
                            and (r["id"] in self._preparing or r["prepared"]))
                room = config.prepare_ahead + 1 - ahead
                for row in active:
                    if room <= 0 or len(self._preparing) >= self.executor.capacity:
                        break
                    if row["prepared"] or row["id"] in self._preparing:
                        continue
                    if row["state"] == JobState.PENDING:
                        self._prepare(row)
                        room -= 1
                    elif waits_for_operator(row):
                        self._prepare(row, printing=True)  # see Engine.start: keeps waiting for resume
                        room -= 1

    def _prepare(self, row: dict[str, Any], *, printing: bool = False) -> None:
        """Start preparing a job in a worker; ``printing``: again, for a job its printer is
        streaming (it keeps its state; the new folder makes the same bits)."""
        job_id = row["id"]
        fields: dict[str, Any] = dict(stage="validating", stage_detail="", progress=0.0, message="")
        if row["started"] is None:
            fields["started"] = time.time()
        self.spool.cancel_flag(job_id).unlink(missing_ok=True)
        self.spool.drop_separations(job_id)
        if printing:
            self._halftoning[job_id] = "starting again (the worker died)"
        else:
            self.table.set(job_id, JobStatus.transforming(), **fields)
        assert self.executor is not None
        request = PrepareRequest(job_id, str(self.spool.document(job_id)), row["title"],
                                 JobSettings.from_dict(row["settings"]), str(self.spool.separation(job_id)),
                                 str(self.spool.cancel_flag(job_id)), printing=printing)
        try:
            future = self.executor.submit(request)
        except ExecutorUnavailable as exc:
            if printing:
                # Its print goes on (the driver waits for the rows it has not sent); it is
                # prepared again as soon as the executor can (dispatch), same bits.
                self._halftoning[job_id] = "waiting for a worker"
                if job_id not in self._stream_waiting:
                    self._stream_waiting.add(job_id)
                    self.table.set(job_id, message=one_line(f"waiting for a worker: {exc}"))
                return
            self.table.set(job_id, JobStatus.queued(), stage="queued",
                           message=one_line(f"waiting for a worker: {exc}"))
            return
        if job_id in self._stream_waiting:
            self._stream_waiting.discard(job_id)
            self.table.set(job_id, message="")
        self._preparing[job_id] = future
        future.add_done_callback(functools.partial(self.prepared, job_id))

    # --- a worker returns -------------------------------------------------------------------

    def _abort(self, job_id: int, message: str, reasons: tuple[str, ...] = ("aborted-by-system",)) -> None:
        """A job's preparation failed for good: abort it, on the device too if it streams."""
        row = self.table.get(job_id)
        runner = self.runners.get(row["printer"]) if row is not None else None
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
            return (Preparation.SPOOL_FULL if is_full(exc) else Preparation.FAILED), exc
        return Preparation.DONE, None

    def prepared(self, job_id: int, future: Future) -> None:
        """A worker finished (pool thread): the job model says what becomes of the job
        (:func:`~printerd.daemon.jobs.after_preparation`), this does it."""
        table = self.table
        with table.wlock:
            self._preparing.pop(job_id, None)
            row = table.get(job_id)
            if row is None or row["state"] in TERMINAL_STATES:
                self.spool.forget(job_id)
                self.kick()
                return
            # its printer follows the growing folder, or (after a restart) it waits for the
            # operator's resume: either way the job keeps its state when prepared
            streaming = row["stage"] == "printing" or waits_for_operator(row)
            outcome, exc = self._outcome(future)
            if outcome is Preparation.WORKER_LOST and not self.stopping.is_set():
                self._deaths[job_id] = self._deaths.get(job_id, 0) + 1
            step = after_preparation(outcome, streaming=streaming, deaths=self._deaths.get(job_id, 0),
                                     stopping=self.stopping.is_set())
            if step is Next.LEAVE:
                return  # journal says processing, unprepared: prepared again at the next start
            if step is Next.ABORT:
                if outcome is Preparation.BAD_DOCUMENT:
                    self._abort(job_id, str(exc), ("document-format-error",))
                elif outcome is Preparation.WORKER_LOST:
                    self._abort(job_id, f"the worker process preparing the job died {self._deaths[job_id]} times "
                                        f"({exc})")
                else:
                    log.warning("job %d: preparation failed: %s: %s", job_id, type(exc).__name__, exc)
                    self._abort(job_id, f"{type(exc).__name__}: {exc}")
            elif step is Next.PREPARE_AGAIN:  # the print goes on; the new folder has the same bits
                self._prepare(row, printing=True)
            elif step is Next.WAIT_FOR_SPACE:  # a condition to wait out: prepared again once space is freed
                self.spool.drop_separations(job_id)  # first: the space it frees is not "freed"
                message = f"waiting for space: {self.space.full(exc)}; prepared again once space is freed"
                log.warning("job %d: %s", job_id, message)
                if streaming:  # its print goes on, waiting for the rows (as for a lost executor)
                    self._halftoning[job_id] = "waiting for space in the spool"
                    self._stream_waiting.add(job_id)
                    table.set(job_id, message=one_line(message))
                else:
                    table.set(job_id, JobStatus.waiting_for_space(), stage="queued", stage_detail="",
                              progress=0.0, message=one_line(message))
            elif step is Next.REQUEUE:
                fields: dict[str, Any] = dict(stage="queued", stage_detail="", progress=0.0)
                if outcome is Preparation.UNAVAILABLE:  # not the job's fault: no death counted
                    fields["message"] = one_line(f"preparing again: {exc}")
                    log.warning("job %d: preparing again: %s", job_id, one_line(str(exc)))
                table.set(job_id, JobStatus.queued(), **fields)
            else:
                self._halftoning.pop(job_id, None)
                base = self._print_detail.pop(job_id, None)
                if step is Next.STREAMED:  # complete now; its printer is sending it
                    table.set(job_id, prepared=1, stage_detail=base or row["stage_detail"].split("; halftoning ")[0])
                else:  # Next.READY
                    table.set(job_id, JobStatus.ready(), prepared=1, stage="halftoning",
                              stage_detail="separations ready; waiting for the printer",
                              progress=STAGE_SPANS["halftoning"][1])
                    runner = self.runners.get(row["printer"])
                    if runner is not None:
                        runner.wake()
        self.kick()
