"""Room in the spool: a full filesystem is a condition the daemon waits out, not a loss.

When a write finds the spool's filesystem full (ENOSPC, EDQUOT, SQLite's SQLITE_FULL), the
spool's reserve is released so that the journal keeps working, no preparation starts, and
pending jobs say why they wait (``pending [spool-full]``); new documents are refused
(:class:`~printerd.daemon.errors.SpoolFull`, HTTP 507). The spool has room again once its
free space grew by :data:`SPOOL_FREED` and the reserve is taken again, or after
:data:`SPOOL_FULL_RETRY` seconds (a job that finds it full again marks it full again).
``docs/daemon.md``, "The spool".
"""

from __future__ import annotations

import errno
import logging
import time

from .jobs import JobStatus
from .jobtable import JobTable
from .spool import Spool

__all__ = ["SpoolSpace", "is_full", "SPOOL_FREED", "SPOOL_FULL_RETRY"]

log = logging.getLogger("printerd.engine")

SPOOL_FREED = 1 << 20  # free bytes gained since the spool was found full that end the wait
SPOOL_FULL_RETRY = 30.0  # seconds after which a full spool is tried again anyway
_FULL = ("No space left on device", "Disk quota exceeded", "database or disk is full")


def is_full(exc: BaseException | None) -> bool:
    """Whether ``exc`` (or what caused it) says a filesystem is full: ENOSPC, EDQUOT or SQLite's
    SQLITE_FULL, also from a worker process whose exception kept only the text."""
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if any(text in str(exc) for text in _FULL):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


class SpoolSpace:
    """Whether the spool has room (see the module docstring).

    Parameters
    ----------
    spool : Spool
    table : JobTable
        Its pending jobs say why they wait.
    """

    def __init__(self, spool: Spool, table: JobTable) -> None:
        self.spool = spool
        self.table = table
        self._full: tuple[float, int] | None = None  # (when, free bytes) the spool was found full

    def full(self, exc: BaseException | None = None) -> str:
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

    def journal_full(self) -> bool:
        """The journal found the disk full (its ``on_full``): release the reserve; True if that
        freed space."""
        freed = self.spool.release_reserve()
        self.full()
        return freed

    def has_room(self) -> bool:
        """False while the spool is full; when it has room again, the jobs that waited for
        space are queued (they wait for their turn, no longer for space)."""
        table = self.table
        with table.wlock:
            if self._full is None:
                return True
            since, free = self._full
            try:
                grown = self.spool.free_bytes() >= free + SPOOL_FREED
            except OSError:
                grown = False
            if not (grown and self.spool.keep_reserve()) and time.monotonic() - since < SPOOL_FULL_RETRY:
                return False
            self._full = None
            log.warning("the spool %s has room again: preparing the jobs that waited", self.spool.root)
            for job_id, row in sorted(table.rows.items()):
                if JobStatus.of(row) == JobStatus.waiting_for_space():
                    table.set(job_id, JobStatus.queued(), message="")
            return True

    def wait(self) -> None:
        """While the spool is full: pending jobs say why they wait."""
        message = f"waiting for space: the spool {self.spool.root} is full; prepared once space is freed"
        table = self.table
        with table.wlock:
            for job_id, row in sorted(table.rows.items()):
                if row["state"] == "pending" and row["state_reasons"] != ["spool-full"]:
                    table.set(job_id, JobStatus.waiting_for_space(), message=message)
