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
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["Journal", "MIGRATIONS", "SCHEMA_VERSION", "JOB_FIELDS", "TERMINAL_STATES"]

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
TERMINAL_STATES = frozenset({"canceled", "aborted", "completed"})
_INTERNAL = ("prepared", "settings")
_JSON = ("state_reasons", "settings")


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
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=30.0)
        self._db.row_factory = sqlite3.Row
        mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode.lower() != "wal":
            raise RuntimeError(f"{self.path}: SQLite refused WAL mode (got {mode})")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._migrate()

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
        d = dict(row)
        for key in _JSON:
            d[key] = json.loads(d[key])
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
        with self.transaction() as c:
            if values:
                c.execute(f"UPDATE jobs SET {sets} WHERE id = ?", (*values.values(), job_id))
            row = c.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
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
            query += " WHERE state NOT IN ('canceled', 'aborted', 'completed')"
        with self._lock:
            rows = self._db.execute(query + " ORDER BY id").fetchall()
        return [self._row(r) for r in rows]

    def delete_finished_before(self, when: float) -> list[int]:
        """Delete terminal jobs completed before ``when``; return their ids."""
        with self.transaction() as c:
            ids = [r[0] for r in c.execute(
                "SELECT id FROM jobs WHERE state IN ('canceled', 'aborted', 'completed') AND completed < ?",
                (when,))]
            c.executemany("DELETE FROM jobs WHERE id = ?", [(i,) for i in ids])
        return ids

    def close(self) -> None:
        with self._lock:
            self._db.close()
