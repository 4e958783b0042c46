"""The spool folder: documents, separation folders, cancel flags, the journal.

Layout (all under the configured ``spool``)::

    journal.sqlite          the job journal (printerd.daemon.journal)
    documents/<id>.svbrdf   each accepted job's document, exactly the bytes submitted
    separations/<id>/       its separation folder: growing while its worker halftones it
                            (growing.json, rows/), complete once job.json is there
    cancel/<id>             exists while job <id> is asked to stop (read by worker processes)
    tmp/                    uploads and partial work; emptied at every start

A document is durable before its job is accepted: written under ``tmp/``, fsynced, renamed
into ``documents/`` and the directory fsynced (:meth:`Spool.accept`).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from halftone.folder import fsync_dir

__all__ = ["Spool"]


class Spool:
    """Paths and durable file operations of the spool at ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.documents = self.root / "documents"
        self.separations = self.root / "separations"
        self.cancels = self.root / "cancel"
        self.tmp = self.root / "tmp"
        for d in (self.root, self.documents, self.separations, self.cancels, self.tmp):
            d.mkdir(parents=True, exist_ok=True)
        os.chmod(self.root, 0o700)  # documents are private to the daemon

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

    def clean(self, active: set[int], known: set[int]) -> None:
        """At start: empty ``tmp/``; drop files of jobs not in the journal (``known``) and the
        separations and cancel flags of jobs no longer active."""
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir(parents=True, exist_ok=True)
        for path in self.documents.iterdir():
            stem = path.name.split(".", 1)[0]
            if not stem.isdigit() or int(stem) not in known or int(stem) not in active:
                path.unlink(missing_ok=True)
        for path in list(self.separations.iterdir()):
            if not path.name.isdigit() or int(path.name) not in active:
                shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
        for path in self.cancels.iterdir():
            if not path.name.isdigit() or int(path.name) not in active:
                path.unlink(missing_ok=True)
