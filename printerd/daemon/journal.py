"""The job journal: one SQLite database in the spool, the daemon's memory across crashes.

Durability rules (what makes ``kill -9`` and power loss safe):

- WAL mode with ``synchronous=FULL``: a committed transaction survives power loss;
- one transaction per state change (:meth:`Journal.update` commits before returning);
- job ids are ``INTEGER PRIMARY KEY AUTOINCREMENT``: monotonic, never reused, even after
  the newest jobs are deleted by retention;
- the schema is versioned by ``PRAGMA user_version`` and brought up to date by the
  migrations in :data:`MIGRATIONS`, in order, each in its own transaction.

Progress within a stage (band counts) is not journalled: it changes many times a second
and is recomputed when a job restarts its stage. The columns follow the API's Job object
(``docs/api.md``); ``settings`` holds the mapping and halftone settings the job was accepted
with, so a restarted job prints the same dots even after a config reload.

Damage is reported, never a traceback: a file SQLite cannot read raises :class:`JournalError`
naming it; a row that cannot be read (a JSON column that is not JSON of its type, a state
that is no job state) is listed by :meth:`Journal.load` with what is wrong, for the engine
to set aside (:meth:`Journal.repair`), so the other jobs still run.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .jobs import TERMINAL_STATES, JobState

__all__ = ["Journal", "JournalError", "DamagedRow", "is_disk_full", "MIGRATIONS", "SCHEMA_VERSION", "JOB_FIELDS",
           "JOB_STATES", "TERMINAL_STATES"]

#: Schema migrations: MIGRATIONS[k] takes the schema from version k to k + 1.
MIGRATIONS: tuple[str, ...] = (
    """
    CREATE TABLE jobs (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        printer TEXT NOT NULL,
        title TEXT NOT NULL DEFAULT '',
        owner_uid INTEGER NOT NULL,
        owner TEXT NOT NULL,
        requesting_user TEXT NOT NULL,
        origin TEXT NOT NULL,
        state TEXT NOT NULL,
        state_reasons TEXT NOT NULL DEFAULT '["none"]',
        message TEXT NOT NULL DEFAULT '',
        stage TEXT NOT NULL DEFAULT 'queued',
        stage_detail TEXT NOT NULL DEFAULT '',
        progress REAL NOT NULL DEFAULT 0,
        size INTEGER NOT NULL,
        created REAL NOT NULL,
        started REAL,
        completed REAL,
        printed_job_id INTEGER,
        prepared INTEGER NOT NULL DEFAULT 0,
        settings TEXT NOT NULL DEFAULT '{}'
    );
    CREATE INDEX jobs_by_state ON jobs (state, printer);
    """,
)
SCHEMA_VERSION = len(MIGRATIONS)

#: The Job object's fields (docs/api.md), in order.
JOB_FIELDS = ("id", "printer", "title", "owner_uid", "owner", "requesting_user", "origin", "state",
              "state_reasons", "message", "stage", "stage_detail", "progress", "size", "created",
              "started", "completed", "printed_job_id")
#: Every state a job row may hold (IPP job states, RFC 8011; the job model's).
JOB_STATES = frozenset(s.value for s in JobState)
_INTERNAL = ("prepared", "settings")
_JSON = ("state_reasons", "settings")
#: ``TERMINAL_STATES`` as an SQL list of literals (constants, not user input).
_TERMINAL_SQL = "(" + ", ".join(f"'{s}'" for s in sorted(TERMINAL_STATES)) + ")"
#: What each JSON column holds once decoded, and the value a repair puts in a damaged one.
_JSON_TYPES = {"state_reasons": (list, ["none"]), "settings": (dict, {})}


def is_disk_full(exc: sqlite3.Error) -> bool:
    """Whether SQLite failed for want of disk space (``SQLITE_FULL``)."""
    return getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL or "disk is full" in str(exc)


def _decode(key: str, text: Any) -> Any:
    """The value of JSON column ``key`` (``ValueError`` saying what is wrong with ``text``)."""
    kind, _ = _JSON_TYPES[key]
    try:
        value = json.loads(text)
    except (TypeError, ValueError):
        raise ValueError("is not JSON") from None
    if kind is list and not (isinstance(value, list) and all(isinstance(r, str) for r in value)):
        raise ValueError("is not a JSON array of strings")
    if kind is dict and not isinstance(value, dict):
        raise ValueError("is not a JSON object")
    return value


class JournalError(RuntimeError):
    """A journal file the daemon cannot use; the message (one line) names the file."""


class DamagedRow(ValueError):
    """Row ``job_id`` cannot be read: ``problem`` says which column and why."""

    def __init__(self, job_id: int, problem: str) -> None:
        super().__init__(f"journal row {job_id}: {problem}")
        self.job_id, self.problem = job_id, problem


class Journal:
    """The SQLite job journal at ``path`` (created with its folder if missing).

    Thread-safe: one connection, used under a lock; every method is one transaction.
    Rows are returned as dicts with the API's fields plus ``prepared`` (bool) and
    ``settings`` (dict).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        #: Called when a write finds the disk full; returns True if it freed space, and the
        #: write (:meth:`update`) is tried once more (the engine frees the spool's reserve).
        self.on_full: Callable[[], bool] | None = None
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=30.0)
        except sqlite3.Error as exc:
            raise JournalError(f"{self.path}: cannot open the journal: {exc}") from None
        self._db.row_factory = sqlite3.Row
        try:
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if mode.lower() != "wal":
                raise RuntimeError(f"{self.path}: SQLite refused WAL mode (got {mode})")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._migrate()
        except sqlite3.DatabaseError as exc:
            self._db.close()
            raise self._damaged(exc) from None
        except BaseException:
            self._db.close()
            raise

    def _damaged(self, exc: sqlite3.DatabaseError) -> JournalError:
        return JournalError(f"{self.path}: {exc}: not a printerd journal, or damaged; move it aside to "
                            f"start with an empty queue (the documents of its jobs are then kept in "
                            f"the spool's orphans/ folder)")

    def _migrate(self) -> None:
        with self._lock:
            version = self._db.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                raise RuntimeError(f"{self.path}: journal schema version {version} is newer than this "
                                   f"printerd's {SCHEMA_VERSION}; upgrade printerd")
            for k in range(version, SCHEMA_VERSION):
                try:
                    self._db.executescript(f"BEGIN IMMEDIATE; {MIGRATIONS[k]}; PRAGMA user_version = {k + 1}; COMMIT;")
                except BaseException:
                    if self._db.in_transaction:
                        self._db.execute("ROLLBACK")
                    raise

    @property
    def schema_version(self) -> int:
        with self._lock:
            return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """Hold the lock and run one transaction: committed on leaving, rolled back on error."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    @staticmethod
    def _row(row: sqlite3.Row) -> dict[str, Any]:
        """The row as a dict (:class:`DamagedRow` if a column cannot be read)."""
        d = dict(row)
        for key in _JSON:
            try:
                d[key] = _decode(key, d[key])
            except ValueError as exc:
                raise DamagedRow(d["id"], f"{key} {exc}: {str(d[key])[:60]!r}") from None
        if d["state"] not in JOB_STATES:
            raise DamagedRow(d["id"], f"unknown state {str(d['state'])[:60]!r}")
        d["prepared"] = bool(d["prepared"])
        return d

    def insert(self, fields: Mapping[str, Any], db: sqlite3.Connection | None = None) -> dict[str, Any]:
        """Insert a job (inside ``db``'s open transaction if given) and return its row."""
        values = {k: (json.dumps(v) if k in _JSON else v) for k, v in fields.items()}
        cols = ", ".join(values)
        marks = ", ".join("?" for _ in values)

        def run(c: sqlite3.Connection) -> dict[str, Any]:
            cur = c.execute(f"INSERT INTO jobs ({cols}) VALUES ({marks})", tuple(values.values()))
            return self._row(c.execute("SELECT * FROM jobs WHERE id = ?", (cur.lastrowid,)).fetchone())

        if db is not None:
            return run(db)
        with self.transaction() as c:
            return run(c)

    def update(self, job_id: int, **fields: Any) -> dict[str, Any]:
        """Change fields of job ``job_id`` in one committed transaction; return the new row."""
        values = {k: (json.dumps(v) if k in _JSON else v) for k, v in fields.items()}
        sets = ", ".join(f"{k} = ?" for k in values)
        for attempt in (1, 2):
            try:
                with self.transaction() as c:
                    if values:
                        c.execute(f"UPDATE jobs SET {sets} WHERE id = ?", (*values.values(), job_id))
                    row = c.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
                break
            except sqlite3.OperationalError as exc:
                if attempt == 2 or not is_disk_full(exc) or self.on_full is None or not self.on_full():
                    raise
        if row is None:
            raise KeyError(job_id)
        return self._row(row)

    def get(self, job_id: int) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else self._row(row)

    def all(self, *, active_only: bool = False) -> list[dict[str, Any]]:
        """Every job, in id order (``active_only``: not in a terminal state)."""
        query = "SELECT * FROM jobs"
        if active_only:
            query += f" WHERE state NOT IN {_TERMINAL_SQL}"
        with self._lock:
            rows = self._db.execute(query + " ORDER BY id").fetchall()
        return [self._row(r) for r in rows]

    def load(self) -> tuple[list[dict[str, Any]], list[DamagedRow]]:
        """At start: every readable job, in id order, and the rows that cannot be read.

        Raises
        ------
        JournalError
            SQLite cannot read the file (naming it).
        """
        try:
            with self._lock:
                rows = self._db.execute("SELECT * FROM jobs ORDER BY id").fetchall()
        except sqlite3.DatabaseError as exc:
            raise self._damaged(exc) from None
        good, damaged = [], []
        for r in rows:
            try:
                good.append(self._row(r))
            except DamagedRow as exc:
                damaged.append(exc)
        return good, damaged

    def repair(self, damage: DamagedRow, message: str, when: float) -> dict[str, Any]:
        """Make a damaged row readable: its damaged JSON columns get neutral values, and a job
        not finished (or of an unknown state) is ``aborted [aborted-by-system]`` with
        ``message``; a finished one keeps its state. Returns the row."""
        with self.transaction() as c:
            raw = dict(c.execute("SELECT * FROM jobs WHERE id = ?", (damage.job_id,)).fetchone())
            fields: dict[str, Any] = {}
            for key, (_kind, neutral) in _JSON_TYPES.items():
                try:
                    _decode(key, raw[key])
                except ValueError:
                    fields[key] = json.dumps(neutral)
            if raw["state"] not in TERMINAL_STATES:
                fields.update(state="aborted", state_reasons=json.dumps(["aborted-by-system"]), completed=when)
            fields["message"] = message
            c.execute(f"UPDATE jobs SET {', '.join(f'{k} = ?' for k in fields)} WHERE id = ?",
                      (*fields.values(), damage.job_id))
            return self._row(c.execute("SELECT * FROM jobs WHERE id = ?", (damage.job_id,)).fetchone())

    def delete_finished_before(self, when: float) -> list[int]:
        """Delete terminal jobs completed before ``when``; return their ids."""
        with self.transaction() as c:
            ids = [r[0] for r in c.execute(
                f"SELECT id FROM jobs WHERE state IN {_TERMINAL_SQL} AND completed < ?",
                (when,))]
            c.executemany("DELETE FROM jobs WHERE id = ?", [(i,) for i in ids])
        return ids

    def close(self) -> None:
        with self._lock:
            self._db.close()
