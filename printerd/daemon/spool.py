"""The spool folder: documents, separations and cancel flags of the daemon's jobs, its journal.

Layout (all under the configured ``spool``)::

    .printerd-spool         marks the folder as a spool (written when the daemon first takes it)
    printerd.lock           locked (``flock``) by the one daemon using the spool; holds its pid
    journal.sqlite          the job journal (printerd.daemon.journal)
    documents/<id>.svbrdf   each accepted job's document, exactly the bytes submitted
    separations/<id>/       its separation folder: growing while its worker halftones it
                            (growing.json, rows/), complete once job.json is there
    cancel/<id>             exists while job <id> is asked to stop (read by worker processes)
    orphans/                documents no job of the journal owns, kept for the administrator
    reserve                 space kept free for the journal: released when the disk is full
    tmp/                    uploads and partial work; emptied at every start

A document is durable before its job is accepted: written under ``tmp/``, fsynced, renamed
into ``documents/`` and the directory fsynced (:meth:`Spool.accept`).

The daemon deletes only in a folder that is its own: a new or empty folder, one with the
marker, or one laid out as a spool made before the marker existed (``journal.sqlite`` and
``documents/``). Any other folder is refused (:class:`SpoolError`), neither emptied nor
made private. Two daemons never share a spool: the lock is taken before the journal is
opened and held for the daemon's life; the kernel drops it when the daemon exits, however
it exits (``kill -9`` too), and socket activation changes nothing to it. A document the
journal does not know (the journal lost, emptied or replaced) is never deleted: it is moved
to ``orphans/`` and logged with the command that submits it again.

A full disk is waited out, not a loss: the spool keeps :data:`RESERVE_BYTES` allocated in
``reserve``; when a write finds the disk full the engine releases it, so the journal can
still record what happens (a job waiting for space, a cancel), and takes it again once
space is freed.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import tempfile
from pathlib import Path

from common.atomic import fsync_dir

__all__ = ["Spool", "SpoolError", "SpoolBusy", "MARKER", "LOCK_FILE", "RESERVE_BYTES"]

log = logging.getLogger("printerd.spool")

#: The file that makes a folder recognisably a spool.
MARKER = ".printerd-spool"
#: The lock file (``flock``) of the daemon using the spool.
LOCK_FILE = "printerd.lock"
#: Space kept allocated for the journal's writes while the disk is full (a WAL of 1000
#: pages, SQLite's checkpoint threshold, is 4 MiB).
RESERVE_BYTES = 4 << 20
_MARKER_TEXT = ("This folder is a printerd spool: the documents, separations and job journal of "
                "`printerd serve`.\nThe daemon deletes files here; keep nothing else in it.\n")


class SpoolError(RuntimeError):
    """A spool folder the daemon must not use; the message (one line) names it."""


class SpoolBusy(SpoolError):
    """Another daemon holds the spool's lock."""


class Spool:
    """Paths and durable file operations of the spool at ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.documents = self.root / "documents"
        self.separations = self.root / "separations"
        self.cancels = self.root / "cancel"
        self.orphans = self.root / "orphans"
        self.tmp = self.root / "tmp"
        self._lock_fd: int | None = None
        self._claim()
        self._lock()
        try:
            for d in (self.documents, self.separations, self.cancels, self.tmp):
                d.mkdir(exist_ok=True)
            marker = self.root / MARKER
            if not marker.is_file():
                marker.write_text(_MARKER_TEXT)
            os.chmod(self.root, 0o700)  # documents are private to the daemon (the folder is ours)
            if not self.keep_reserve():
                log.warning("%s: less than %d bytes free: the spool is full", self.root, RESERVE_BYTES)
        except BaseException:
            self.close()
            raise

    def _claim(self) -> None:
        """Make the folder (and its parents) if missing; refuse one that is not a spool."""
        root = self.root
        try:
            root.mkdir(parents=True, mode=0o700)
            return
        except FileExistsError:
            pass
        except OSError as exc:
            raise SpoolError(f"{root}: cannot make the spool folder: {exc.strerror or exc}") from None
        if not root.is_dir():
            raise SpoolError(f"{root}: the spool is not a folder")
        if (root / MARKER).is_file():
            return
        try:
            entries = sorted(os.listdir(root))
        except OSError as exc:
            raise SpoolError(f"{root}: cannot read the spool folder: {exc.strerror or exc}") from None
        if not entries:
            return  # an empty folder becomes the spool
        if (root / "journal.sqlite").is_file() and (root / "documents").is_dir():
            return  # a spool made before the marker
        raise SpoolError(f"{root}: not a printerd spool (no {MARKER}) and not empty ({len(entries)} "
                         f"entries, e.g. {entries[0]!r}): the daemon would delete files in it; set "
                         f"`spool` to a new or empty folder")

    def _lock(self) -> None:
        """Take the spool's lock (:class:`SpoolBusy` naming the holder's pid if another has it)."""
        path = self.root / LOCK_FILE
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        except OSError as exc:
            raise SpoolError(f"{path}: cannot open the spool's lock: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            os.close(fd)
            who = f"pid {holder}" if holder.isdigit() else "pid unknown"
            raise SpoolBusy(f"{self.root}: the spool is in use by another printerd serve ({who}); "
                            f"one daemon per spool") from None
        except OSError as exc:
            os.close(fd)
            raise SpoolError(f"{path}: cannot lock the spool: {exc.strerror or exc}") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd

    def close(self) -> None:
        """Release the spool's lock (the daemon stops using the spool)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def keep_reserve(self) -> bool:
        """Allocate the ``reserve`` file if it is missing; False if the disk has no room for it."""
        path = self.root / "reserve"
        if path.is_file() and path.stat().st_size >= RESERVE_BYTES:
            return True
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o600)
            try:
                os.posix_fallocate(fd, 0, RESERVE_BYTES)  # blocks really allocated, not a sparse file
            finally:
                os.close(fd)
        except OSError:
            path.unlink(missing_ok=True)
            return False
        return True

    def release_reserve(self) -> bool:
        """Delete the ``reserve`` file (the disk is full); True if there was one."""
        try:
            (self.root / "reserve").unlink()
        except FileNotFoundError:
            return False
        return True

    def free_bytes(self) -> int:
        """Bytes free for the daemon on the spool's filesystem."""
        st = os.statvfs(self.root)
        return st.f_bavail * st.f_frsize

    def document(self, job_id: int) -> Path:
        return self.documents / f"{job_id}.svbrdf"

    def separation(self, job_id: int) -> Path:
        return self.separations / str(job_id)

    def cancel_flag(self, job_id: int) -> Path:
        return self.cancels / str(job_id)

    def write_upload(self, data: bytes) -> Path:
        """Write ``data`` to a new file under ``tmp/`` and fsync it; return its path."""
        fd, name = tempfile.mkstemp(prefix="upload-", dir=self.tmp)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        except BaseException:
            os.close(fd)
            os.unlink(name)
            raise
        os.close(fd)
        return Path(name)

    def accept(self, upload: Path, job_id: int) -> Path:
        """Rename an fsynced upload to job ``job_id``'s document and fsync the directory."""
        dest = self.document(job_id)
        os.replace(upload, dest)
        fsync_dir(self.documents)
        return dest

    def separations_complete(self, job_id: int) -> bool:
        """Whether job ``job_id``'s separation folder is complete (``job.json`` is written last,
        after everything else is fsynced)."""
        return (self.separation(job_id) / "job.json").is_file()

    def separations_growing(self, job_id: int) -> bool:
        """Whether job ``job_id``'s separation folder has begun (its growing header is written)."""
        return (self.separation(job_id) / "growing.json").is_file()

    def set_cancel(self, job_id: int) -> None:
        self.cancel_flag(job_id).touch()

    def forget(self, job_id: int, *, document: bool = True) -> None:
        """Remove a job's separations, cancel flag and (``document``) its document."""
        shutil.rmtree(self.separation(job_id), ignore_errors=True)
        self.cancel_flag(job_id).unlink(missing_ok=True)
        if document:
            self.document(job_id).unlink(missing_ok=True)

    def drop_separations(self, job_id: int) -> None:
        shutil.rmtree(self.separation(job_id), ignore_errors=True)

    def set_aside(self, path: Path, why: str) -> Path:
        """Move a document out of ``documents/`` into ``orphans/`` (never overwriting one kept
        before) and log where it is and how to submit it again; return its new path."""
        self.orphans.mkdir(exist_ok=True)
        stem, dot, suffix = path.name.partition(".")
        dest, n = self.orphans / path.name, 1
        while dest.exists():
            dest, n = self.orphans / f"{stem}-{n}{dot}{suffix}", n + 1
        os.replace(path, dest)
        fsync_dir(self.orphans)
        fsync_dir(path.parent)
        log.warning("%s: %s; kept as %s (submit it again with `printerctl submit %s`, or delete it)",
                    path, why, dest, dest)
        return dest

    def clean(self, active: set[int], known: set[int]) -> list[Path]:
        """At start: empty ``tmp/``; drop the documents of finished jobs and the separations
        and cancel flags of jobs no longer active; set aside (:meth:`set_aside`) every document
        no job of the journal (``known``) owns, and return their new paths."""
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir(parents=True, exist_ok=True)
        kept = []
        for path in sorted(self.documents.iterdir()):
            stem = path.name.split(".", 1)[0]
            job_id = int(stem) if stem.isdigit() else None
            if job_id in active:
                continue
            if job_id in known:  # its job finished; only a crash left the file behind
                path.unlink(missing_ok=True)
            else:
                kept.append(self.set_aside(path, "no job of the journal owns this document "
                                                 "(journal.sqlite lost, emptied or replaced?)"))
        for path in list(self.separations.iterdir()):
            if not path.name.isdigit() or int(path.name) not in active:
                shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
        for path in self.cancels.iterdir():
            if not path.name.isdigit() or int(path.name) not in active:
                path.unlink(missing_ok=True)
        return kept
