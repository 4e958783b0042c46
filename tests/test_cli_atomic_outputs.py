"""A failed or interrupted command leaves its previous output byte-identical (issue 14).

Each case runs a real entry point as a subprocess over a previous good output, makes it fail
(bad input, or SIGINT once it has started writing), and checks the old output, every byte of
every file, and that no temporary file is left beside it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gamut.inks import load_inkset, save_inkset

N = len(load_inkset("alps-reference").names)


def _run(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=300, **kw)


def _snapshot(path: Path) -> dict[str, bytes]:
    if path.is_file():
        return {path.name: path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def _leftovers(parent: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name not in keep)


@pytest.fixture(scope="module")
def good_job(tmp_path_factory) -> Path:
    """A complete separation folder made by ``python -m halftone`` (the thing not to lose)."""
    base = tmp_path_factory.mktemp("good")
    np.save(base / "w.npy", np.random.default_rng(1).dirichlet(np.ones(N), size=(5, 4)))
    proc = _run("halftone", str(base / "w.npy"), str(base / "job"))
    assert proc.returncode == 0, proc.stderr
    assert (base / "job" / "job.json").is_file()
    return base / "job"


def _weights(tmp: Path, kind: str) -> Path:
    path = tmp / f"{kind}.npy"
    w = np.full((4, 4, N), 1.0 / N)
    if kind == "nan":
        w[1, 2, 3] = np.nan
    elif kind == "inks":
        w = np.full((4, 4, 4), 0.25)
    np.save(path, w)
    return path


# (weights kind, extra options, what the one line must name)
HALFTONE_FAILURES = [
    ("nan", [], "not finite"),
    ("inks", [], "the ink set has"),
    ("ok", ["--band-rows", "0"], "--band-rows"),
    ("ok", ["--inkset", "no-such-inkset"], "no-such-inkset"),
]


@pytest.mark.parametrize("kind,options,named", HALFTONE_FAILURES, ids=[c[0] + "".join(c[1]) for c in HALFTONE_FAILURES])
def test_failed_halftone_run_leaves_the_previous_job(good_job, tmp_path, kind, options, named):
    out = tmp_path / "job"
    os.system(f"cp -a {good_job} {out}")  # noqa: S605  (a copy of the good job to fail over)
    before = _snapshot(out)
    proc = _run("halftone", str(_weights(tmp_path, kind)), str(out), *options)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert named in proc.stderr
    assert _snapshot(out) == before
    assert _leftovers(tmp_path, {"job", f"{kind}.npy"}) == []


def test_halftone_interrupted_while_writing_leaves_the_previous_job(good_job, tmp_path):
    out = tmp_path / "job"
    os.system(f"cp -a {good_job} {out}")  # noqa: S605
    before = _snapshot(out)
    # Big enough to be still running when its first plane file appears.
    np.save(tmp_path / "big.npy", np.random.default_rng(2).dirichlet(np.ones(N), size=(400, 300)).astype(np.float32))
    proc = subprocess.Popen([sys.executable, "-m", "halftone", str(tmp_path / "big.npy"), str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".job.*.part/job/*.tif")):  # the new folder is being written
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no partial folder appeared"
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.count("\n") == 1 and "interrupted" in err, err
    assert _snapshot(out) == before
    assert _leftovers(tmp_path, {"job", "big.npy"}) == []


def test_inks_import_refuses_its_own_input(tmp_path):
    csv_path = save_inkset(load_inkset("alps-reference").subset(names=["paper"]), tmp_path / "good.csv")
    before = csv_path.read_bytes()
    for out in ("good.csv", "./good.csv"):
        proc = _run("gamut.inks", "import", "good.csv", out, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
        assert "the output is the input" in proc.stderr
        assert csv_path.read_bytes() == before
    link = tmp_path / "alias.csv"
    link.symlink_to(csv_path)
    proc = _run("gamut.inks", "import", "good.csv", "alias.csv", cwd=tmp_path)
    assert proc.returncode == 2 and csv_path.read_bytes() == before, proc.stderr


def test_inks_import_of_a_bad_table_leaves_the_previous_manifest(tmp_path):
    subset = load_inkset("alps-reference").subset(names=["paper"])
    good_json = save_inkset(subset, tmp_path / "printer.json")
    before = good_json.read_bytes()
    bad = tmp_path / "bad.csv"
    bad.write_text("composite,stack,theta_h_deg,r,g,b\npaper,,0,x,0,0\n")
    proc = _run("gamut.inks", "import", str(bad), str(good_json))
    assert proc.returncode == 2 and "bad.csv" in proc.stderr and "Traceback" not in proc.stderr
    assert good_json.read_bytes() == before
    assert _leftovers(tmp_path, {"printer.json", "bad.csv"}) == []


def test_atomic_file_keeps_the_old_file_when_the_writer_fails(tmp_path):
    from common.atomic import atomic_file

    target = tmp_path / "figure.png"
    target.write_bytes(b"old figure")
    with pytest.raises(KeyboardInterrupt):
        with atomic_file(target) as tmp:
            assert tmp.suffix == ".png" and tmp.parent == tmp_path
            tmp.write_bytes(b"half a fig")
            raise KeyboardInterrupt
    assert target.read_bytes() == b"old figure"
    assert _leftovers(tmp_path, {"figure.png"}) == []
    with atomic_file(target) as tmp:
        tmp.write_bytes(b"new figure")
    assert target.read_bytes() == b"new figure"
