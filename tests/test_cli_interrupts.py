"""Ctrl-C at several moments of the long commands: exit 130, one line, nothing half-written.

Each case starts the real entry point, waits for an observable event that places it at a
moment of its run (a shared library being mapped while it imports, IPOPT loaded for the
solves, a temporary output appearing while it writes), sends SIGINT once, and checks the
exit status 130, a single line on stderr without a traceback, and no partial output left.
(The issue's three Ctrl-Cs: CasADi swallowed the interrupt inside IPOPT.)
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gamut.inks import load_inkset

N = len(load_inkset("alps-reference").names)


def _mapped(pid: int, library: str) -> bool:
    try:
        return library in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _interrupt_when(argv: list[str], ready: Callable[[subprocess.Popen], bool], timeout: float = 120):
    proc = subprocess.Popen([sys.executable, "-m", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + timeout
    while not ready(proc):
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"{argv[0]} ended (status {proc.returncode}) before the moment came: {err}")
        assert time.monotonic() < deadline, "the moment never came"
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=timeout)  # one SIGINT must be enough
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"{argv[0]} still running {timeout} s after one SIGINT (the interrupt was swallowed)")
    return proc.returncode, out, err


def _weights(tmp: Path, rows: int = 300) -> Path:
    path = tmp / "w.npy"
    np.save(path, np.random.default_rng(0).dirichlet(np.ones(N), size=(rows, 200)).astype(np.float32))
    return path


def _partial_job(tmp: Path) -> Callable[[subprocess.Popen], bool]:
    return lambda proc: bool(list(tmp.glob(".job.*.part/job/*.tif")))


# (id, command line given the temporary folder, the moment, what must not be left behind)
CASES = [
    ("halftone-start-up", lambda t: ["halftone", str(_weights(t)), str(t / "job")],
     lambda t: lambda p: _mapped(p.pid, "_multiarray_umath"), "job"),
    ("halftone-jit-or-writing", lambda t: ["halftone", str(_weights(t)), str(t / "job")],
     _partial_job, "job"),
    ("examples-start-up", lambda t: ["gamut.document.examples", str(t / "ex"), "--ppi", "50"],
     lambda t: lambda p: _mapped(p.pid, "_multiarray_umath"), "ex"),
    ("figures-solving", lambda t: ["gamut.figures", "--out", str(t / "fig"), "--figures", "9",
                                   "--size", "16"],
     lambda t: lambda p: _mapped(p.pid, "libipopt"), None),
]


@pytest.mark.parametrize("make_argv,moment,absent", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_one_sigint_is_exit_130_and_one_line(tmp_path, make_argv, moment, absent):
    status, _, err = _interrupt_when(make_argv(tmp_path), moment(tmp_path))
    assert "Traceback" not in err, err
    assert status == 130, err
    assert err.count("\n") == 1 and "interrupted" in err, err
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".") or p.name == absent]
    assert leftovers == [], leftovers
    if absent is None:  # figures: no truncated PNG
        for png in (tmp_path / "fig").glob("*.png"):
            assert png.read_bytes().startswith(b"\x89PNG") and png.read_bytes().endswith(b"IEND\xaeB`\x82")
