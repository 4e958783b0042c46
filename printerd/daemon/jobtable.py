"""The jobs as the engine holds them: the journal's rows, cached in memory, and their events.

Every change of a job is one journal transaction, then the cache, then an event to the
subscribers (the API's event streams), in that order, under one lock (``wlock``); reads take
only the cache's lock (``rlock``, held for dict operations), so that they never wait for a
journal commit (an fsync). A change of state is a move of the job model
(:func:`~printerd.daemon.jobs.check_transition` refuses an illegal one). Progress within a
stage is kept in memory only, and its events are throttled.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from .errors import NotFound
from .jobs import STAGE_SPANS, TERMINAL_STATES, JobStatus, check_transition
from .journal import JOB_FIELDS, Journal

__all__ = ["JobTable", "one_line"]

log = logging.getLogger("printerd.engine")

_PROGRESS_EVERY = 0.1   # seconds between progress events of one job


def one_line(text: str, limit: int = 500) -> str:
    """``text`` on one line, at most ``limit`` characters (a job's message)."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class JobTable:
    """The journal's jobs, cached, with events (see the module docstring).

    Parameters
    ----------
    journal : Journal

    Attributes
    ----------
    rows : dict
        Job id -> row (the API's Job fields, ``prepared``, ``settings``); read it under
        ``rlock``, change it only through this class.
    wlock, rlock : threading.RLock
        The order of changes, and the cache's guard.
    """

    def __init__(self, journal: Journal) -> None:
        self.journal = journal
        self.wlock = threading.RLock()
        self.rlock = threading.RLock()
        self.rows: dict[int, dict[str, Any]] = {}
        self._subscribers: list[Callable[[dict], None]] = []
        self._last_progress: dict[int, float] = {}
        self._closed = False

    def load(self, rows: Iterable[dict[str, Any]]) -> None:
        """Cache the journal's rows (``Journal.load``, damaged ones repaired), in id order."""
        with self.wlock, self.rlock:
            self.rows.update((row["id"], row) for row in sorted(rows, key=lambda row: row["id"]))

    def close(self) -> None:
        """No change is written from now on (the journal keeps every job as it is)."""
        with self.wlock:
            self._closed = True

    @property
    def closed(self) -> bool:
        return self._closed

    # --- reads ------------------------------------------------------------------------------

    def get(self, job_id: int) -> dict[str, Any] | None:
        return self.rows.get(job_id)

    def row(self, job_id: Any) -> dict[str, Any]:
        """The row of ``job_id`` (NotFound if none)."""
        try:
            return self.rows[int(job_id)]
        except (KeyError, TypeError, ValueError):
            raise NotFound(f"no job {job_id}") from None

    @staticmethod
    def public(row: dict[str, Any]) -> dict[str, Any]:
        """The API's Job object of ``row``."""
        job = {k: row[k] for k in JOB_FIELDS}
        job["state_reasons"] = list(job["state_reasons"])
        return job

    # --- changes ----------------------------------------------------------------------------

    def insert(self, fields: dict[str, Any]) -> dict[str, Any]:
        """A new job, committed: its row, cached and announced."""
        with self.wlock:
            return self.add(self.journal.insert(fields))

    def add(self, row: dict[str, Any]) -> dict[str, Any]:
        """Cache and announce a job the journal has committed (``journal.insert`` in a
        transaction of the caller's)."""
        with self.wlock:
            with self.rlock:
                self.rows[row["id"]] = row
            self.job_event(row["id"])
            return row

    def set(self, job_id: int, status: JobStatus | None = None, **fields: Any) -> dict[str, Any]:
        """Change job ``job_id``'s fields and, with ``status``, its state (a move of the job
        model: :func:`~printerd.daemon.jobs.check_transition` refuses an illegal one)."""
        with self.wlock:
            if self._closed:
                return self.rows[job_id]
            if status is not None:
                check_transition(self.rows[job_id]["state"], status.state)
                fields.update(status.fields())
            row = self.journal.update(job_id, **fields)
            with self.rlock:
                self.rows[job_id] = row
            self.job_event(job_id)
            return row

    def progress(self, job_id: int, stage: str, overall: float, detail: str) -> None:
        """In-memory progress of ``stage`` (not journalled), with a throttled event."""
        with self.wlock:
            with self.rlock:
                row = self.rows.get(job_id)
                if row is None or row["state"] in TERMINAL_STATES:
                    return
                row["stage_detail"] = one_line(detail, 200)
                row["progress"] = max(row["progress"], overall) if row["stage"] == stage else overall
                now = time.monotonic()
                due = now - self._last_progress.get(job_id, 0.0) >= _PROGRESS_EVERY or overall >= STAGE_SPANS[stage][1]
                if due:
                    self._last_progress[job_id] = now
            if due:
                self.job_event(job_id)

    def ended(self, job_id: int) -> None:
        """Job ``job_id`` finished: forget its progress throttle."""
        self._last_progress.pop(job_id, None)

    def delete(self, ids: Iterable[int]) -> None:
        """Drop jobs the journal deleted (retention) from the cache."""
        with self.wlock, self.rlock:
            for i in ids:
                self.rows.pop(i, None)

    # --- events -----------------------------------------------------------------------------

    def subscribe(self, callback: Callable[[dict], None]) -> Callable[[], None]:
        """Call ``callback(event)`` on every change; returns the function that unsubscribes."""
        with self.wlock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self.wlock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def emit(self, event: dict) -> None:
        for cb in list(self._subscribers):
            try:
                cb(event)
            except Exception:  # a subscriber's failure is its own
                log.exception("event subscriber failed")

    def job_event(self, job_id: int) -> None:
        with self.rlock:
            event = {"type": "job", "job": self.public(self.rows[job_id])}
        self.emit(event)
