"""The spool and the journal keep what they hold: a folder that is not a spool is refused
untouched, one daemon per spool (a lock), documents the journal does not know are set aside,
a damaged journal is named and a damaged row sets aside only its own job."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from printerd.daemon.spool import LOCK_FILE, MARKER, Spool, SpoolBusy, SpoolError
from printerd.testing import QUICK_MAPPING, SOURCE_ROOT, DaemonProcess, small_document


def _serve(config: Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """``printerd serve --config`` run to its exit (for a daemon that must refuse to start)."""
    env = {**os.environ, "PYTHONPATH": str(SOURCE_ROOT)}
    return subprocess.run([sys.executable, "-m", "printerd", "serve", "--config", str(config)], env=env,
                          capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


# --- a folder that is not a spool ---------------------------------------------------------

def test_a_folder_that_is_not_a_spool_is_refused_and_left_untouched(tmp_path):
    folder = tmp_path / "Documents"
    (folder / "tmp").mkdir(parents=True)
    (folder / "thesis.tex").write_text("chapter 1")
    (folder / "tmp" / "draft.txt").write_text("keep me")  # Spool.clean emptied tmp/
    folder.chmod(0o755)
    daemon = DaemonProcess(tmp_path / "d")
    daemon.config.write_text(daemon.config.read_text().replace(str(daemon.spool), str(folder)))
    done = _serve(daemon.config)
    assert done.returncode == 1, done.stderr
    (line,) = _lines(done.stderr)
    assert str(folder) in line and "not a printerd spool" in line, line
    assert sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")) == ["thesis.tex", "tmp", "tmp/draft.txt"]
    assert (folder / "tmp" / "draft.txt").read_text() == "keep me"
    assert folder.stat().st_mode & 0o777 == 0o755  # never made private: it is not ours


def test_the_spool_folders_the_daemon_takes(tmp_path):
    # a new folder (and its parents), made private, marked
    spool = Spool(tmp_path / "new" / "spool")
    assert (spool.root / MARKER).is_file() and spool.root.stat().st_mode & 0o777 == 0o700
    spool.close()
    # an empty folder
    empty = tmp_path / "empty"
    empty.mkdir(mode=0o755)
    Spool(empty).close()
    assert (empty / MARKER).is_file() and empty.stat().st_mode & 0o777 == 0o700
    # a spool made before the marker existed (its journal and documents)
    old = tmp_path / "old"
    (old / "documents").mkdir(parents=True)
    (old / "journal.sqlite").write_bytes(b"")
    (old / "printed").mkdir()  # e.g. the simulator's recordings, as docs/daemon.md's example has
    Spool(old).close()
    assert (old / MARKER).is_file() and (old / "printed").is_dir()
    # a marked spool with other things in it stays a spool
    (spool.root / "printed").mkdir()
    Spool(spool.root).close()
    # not a folder
    (tmp_path / "file").write_text("x")
    with pytest.raises(SpoolError, match="not a folder"):
        Spool(tmp_path / "file")


def test_one_spool_one_lock_naming_the_holder(tmp_path):
    first = Spool(tmp_path / "spool")
    with pytest.raises(SpoolBusy) as info:
        Spool(tmp_path / "spool")
    assert str(tmp_path / "spool") in str(info.value) and f"pid {os.getpid()}" in str(info.value)
    assert (tmp_path / "spool" / LOCK_FILE).read_text().strip() == str(os.getpid())
    first.close()
    Spool(tmp_path / "spool").close()  # released


# --- one daemon per spool -----------------------------------------------------------------

def test_a_second_daemon_on_the_same_spool_refuses_and_kill_9_releases_the_lock(tmp_path):
    first = DaemonProcess(tmp_path / "a", extra=QUICK_MAPPING)
    second = DaemonProcess(tmp_path / "b", extra=QUICK_MAPPING)  # its own socket, the first's spool
    second.config.write_text(first.config.read_text().replace(str(first.socket), str(second.socket)))
    first.start(connected=False)
    try:
        client = first.client()
        job = client.submit(small_document(), hold=True)
        done = _serve(second.config)
        assert done.returncode == 1, done.stderr
        (line,) = _lines(done.stderr)
        assert str(first.spool) in line and f"pid {first.process.pid}" in line, line
        # the first daemon's job was not touched (the second never opened the journal)
        assert client.job(job["id"]) == job and first.alive()
        first.kill()  # the kernel drops the lock with the process
        second.start(connected=False)
        assert second.client().job(job["id"]) == job
    finally:
        first.kill()
        second.stop()


# --- documents the journal does not know ---------------------------------------------------

@pytest.mark.parametrize("loss", ["deleted", "emptied"])
def test_a_lost_journal_keeps_every_document_aside_and_says_so(tmp_path, loss):
    daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING)
    docs = [small_document(seed) for seed in (1, 2)]
    with daemon.start(connected=False):
        ids = [daemon.client().submit(d, hold=True)["id"] for d in docs]
    journal = daemon.spool / "journal.sqlite"
    if loss == "deleted":
        for suffix in ("", "-wal", "-shm"):
            Path(f"{journal}{suffix}").unlink(missing_ok=True)
    else:
        db = sqlite3.connect(journal)
        db.execute("DELETE FROM jobs")
        db.execute("DELETE FROM sqlite_sequence")  # as a fresh journal: ids start again at 1
        db.commit()
        db.close()
    with daemon.start(connected=False):
        client = daemon.client()
        assert client.jobs() == []
        orphans = daemon.spool / "orphans"
        for job_id, data in zip(ids, docs):
            kept = orphans / f"{job_id}.svbrdf"
            assert kept.read_bytes() == data
            (line,) = [line for line in daemon.log_text().splitlines() if str(kept) in line]
            assert "printerctl submit" in line and "journal" in line
        # a new job takes id 1 again: the kept document is not overwritten, and resubmits
        new = client.submit((orphans / f"{ids[0]}.svbrdf").read_bytes(), hold=True)
        assert new["id"] == ids[0] and (orphans / f"{ids[0]}.svbrdf").read_bytes() == docs[0]


# --- journal damage -------------------------------------------------------------------------

def test_a_journal_that_is_not_a_database_is_named(tmp_path):
    daemon = DaemonProcess(tmp_path / "d")
    (daemon.spool / "documents").mkdir(parents=True)
    (daemon.spool / "journal.sqlite").write_bytes(b"this is not a database\n" * 100)
    done = _serve(daemon.config)
    assert done.returncode == 1, done.stderr
    (line,) = _lines(done.stderr)
    assert str(daemon.spool / "journal.sqlite") in line and "not a database" in line, line


def test_damaged_rows_set_aside_only_their_own_jobs(tmp_path):
    daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING)
    docs = [small_document(seed) for seed in (1, 2, 3)]
    with daemon.start(connected=False):
        bad_json, bad_state, good = [daemon.client().submit(d, hold=True)["id"] for d in docs]
    db = sqlite3.connect(daemon.spool / "journal.sqlite")
    db.execute("UPDATE jobs SET state_reasons = '[job-hold' WHERE id = ?", (bad_json,))
    db.execute("UPDATE jobs SET state = 'printing' WHERE id = ?", (bad_state,))
    db.commit()
    db.close()
    with daemon.start(connected=False):
        client = daemon.client()
        for job_id, problem in ((bad_json, "state_reasons is not JSON"), (bad_state, "unknown state 'printing'")):
            job = client.job(job_id)
            assert job["state"] == "aborted" and job["state_reasons"] == ["aborted-by-system"], job
            assert f"journal row {job_id}: {problem}" in job["message"], job
            assert (daemon.spool / "orphans" / f"{job_id}.svbrdf").read_bytes() == docs[job_id - 1]
        assert client.job(good)["state"] == "pending-held"
        client.release(good)
        assert client.wait(good)["state"] == "completed"
