"""printerd.daemon.journal: durability settings, schema versions, ids never reused."""

from __future__ import annotations

import sqlite3

import pytest

from printerd.daemon.journal import SCHEMA_VERSION, Journal


def _job(**kw):
    base = dict(printer="p", owner_uid=1000, owner="alice", requesting_user="alice", origin="api",
                state="pending", size=1, created=1.0)
    return {**base, **kw}


def test_wal_full_sync_and_schema_version(tmp_path):
    j = Journal(tmp_path / "j.sqlite")
    assert j.schema_version == SCHEMA_VERSION
    db = sqlite3.connect(tmp_path / "j.sqlite")
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert j._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    j.close()


def test_ids_are_monotonic_and_never_reused_after_deletion(tmp_path):
    j = Journal(tmp_path / "j.sqlite")
    ids = [j.insert(_job())["id"] for _ in range(3)]
    assert ids == [1, 2, 3]
    for i in ids:
        j.update(i, state="completed", completed=5.0)
    assert j.delete_finished_before(10.0) == ids
    j.close()
    j = Journal(tmp_path / "j.sqlite")  # and across a restart
    assert j.insert(_job())["id"] == 4
    assert [r["id"] for r in j.all()] == [4]


def test_a_rolled_back_transaction_leaves_nothing(tmp_path):
    j = Journal(tmp_path / "j.sqlite")
    with pytest.raises(RuntimeError):
        with j.transaction() as db:
            j.insert(_job(), db)
            raise RuntimeError("rename failed")
    assert j.all() == []


def test_json_columns_round_trip_and_update_returns_the_row(tmp_path):
    j = Journal(tmp_path / "j.sqlite")
    row = j.insert(_job(state_reasons=["job-queued"], settings={"dpi": 150}))
    assert row["state_reasons"] == ["job-queued"] and row["settings"] == {"dpi": 150} and row["prepared"] is False
    row = j.update(row["id"], state="processing-stopped", state_reasons=["media-empty"], prepared=1)
    assert row["state_reasons"] == ["media-empty"] and row["prepared"] is True
    assert [r["id"] for r in j.all(active_only=True)] == [row["id"]]


def test_a_journal_from_a_newer_printerd_is_refused(tmp_path):
    db = sqlite3.connect(tmp_path / "j.sqlite")
    db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    db.close()
    with pytest.raises(RuntimeError, match="newer"):
        Journal(tmp_path / "j.sqlite")
