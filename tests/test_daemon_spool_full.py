"""A full spool is a condition to wait out, not a loss: on a small tmpfs filled for real, a
released job waits (pending, ``spool-full``, the spool named) and prints once space is freed,
``submit`` is refused with 507 naming the spool, ``cancel`` and ``release`` still work."""

from __future__ import annotations

import errno
import subprocess
from pathlib import Path

import pytest

from printerd.client import ApiError
from printerd.testing import QUICK_MAPPING, DaemonProcess, small_document, wait_until


@pytest.fixture
def small_fs(tmp_path):
    """A 16 MiB tmpfs of the test's own (mounting needs root: skipped, saying so, otherwise)."""
    mnt = tmp_path / "fs"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mnt)], capture_output=True,
                          text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs to fill (mount exited {done.returncode}: {done.stderr.strip()}); "
                    "this test needs root")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _fill(folder: Path, leave: int = 0) -> Path:
    """Write a file in ``folder`` until its filesystem has no byte left, then give back
    ``leave`` bytes; return the file."""
    filler = folder / "filler"
    with open(filler, "wb", buffering=0) as f:
        for chunk in (1 << 20, 1 << 12, 1):
            try:
                while True:
                    f.write(b"\xff" * chunk)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc
        f.truncate(max(0, f.tell() - leave))
    return filler


# "journal": not a byte left, the release's own commit finds the disk full; "worker": room
# for the journal's commits but not for the job's separations (the worker finds it full)
@pytest.mark.parametrize("left", [0, 128 << 10], ids=["journal", "worker"])
def test_a_full_spool_is_waited_out_and_nothing_is_lost(tmp_path, small_fs, left):
    daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, verbose=True)
    spool = small_fs / "spool"
    daemon.config.write_text(daemon.config.read_text().replace(str(daemon.spool), str(spool)))
    with daemon:
        client = daemon.client()
        # about 1 MB of separations at 150 dpi: more than the room left
        waiting, canceled = (client.submit(small_document(seed, size=(300, 200)), hold=True)["id"]
                             for seed in (1, 2))
        filler = _fill(small_fs, leave=left)
        client.release(waiting)
        # pending [spool-full]; or, if its printer was already following its growing folder
        # (streaming), still printing, the device waiting for the rows
        job = wait_until(lambda: (lambda j: j if "waiting for space" in j["message"] else None)(client.job(waiting)),
                         message="the released job waits for space")
        assert str(spool) in job["message"] and (job["state"], job["state_reasons"]) in (
            ("pending", ["spool-full"]), ("processing", ["job-printing"])), job
        assert (spool / "documents" / f"{waiting}.svbrdf").is_file()
        with pytest.raises(ApiError) as refused:
            client.submit(small_document(3))
        assert refused.value.status == 507 and str(spool) in refused.value.message, refused.value
        assert client.cancel(canceled)["state"] == "canceled"
        assert client.job(waiting)["state"] == job["state"]  # still waiting: nothing was aborted
        filler.unlink()
        done = client.wait(waiting)
        assert done["state"] == "completed", done
        assert [j["state"] for j in client.jobs(all=True)] == ["completed", "canceled"]
    assert "aborted" not in daemon.log_text()
