"""Helpers to run the simulator in another process (tests, benchmarks, demos).

:class:`SimProcess` starts ``python -m sim serve --pty`` and reads the tty path it prints;
leaving the ``with`` block stops it (SIGTERM, then SIGKILL after a grace period), so a test
can never leak it. :func:`random_planes` makes a small reproducible job.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["SimProcess", "random_planes"]


def random_planes(inks: Sequence[str], height: int, width: int, density: float = 0.3,
                  seed: int = 0) -> dict[str, np.ndarray]:
    """Independent random planes, one per ink, with dot probability ``density``."""
    rng = np.random.default_rng(seed)
    return {ink: rng.random((height, width)) < density for ink in inks}


class SimProcess:
    """``python -m sim serve --pty [args]`` in a child process.

    Parameters
    ----------
    *args : str
        Extra command-line arguments (``--record DIR``, ``--fault ...``, ``--baud N``).
    startup_timeout : float
        Seconds to wait for the tty path on stdout.

    Attributes
    ----------
    path : str
        The tty (a stable symlink) to open, once started.
    returncode : int or None
        Exit status after :meth:`stop`.
    """

    def __init__(self, *args: str, startup_timeout: float = 20.0) -> None:
        self.args = [str(a) for a in args]
        self.startup_timeout = startup_timeout
        self.proc: subprocess.Popen | None = None
        self.path = ""
        self.returncode: int | None = None
        self._log = tempfile.TemporaryFile(mode="w+")

    def start(self) -> "SimProcess":
        """Start the simulator and wait for its tty path."""
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.proc = subprocess.Popen([sys.executable, "-m", "sim", "serve", "--pty", *self.args],
                                     stdout=subprocess.PIPE, stderr=self._log, env=env)
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], self.startup_timeout)
        line = self.proc.stdout.readline().decode().strip() if ready else ""
        if not line:
            self.stop()
            raise RuntimeError(f"simulator did not print its tty within {self.startup_timeout} s: {self.log()}")
        self.path = line
        return self

    def log(self) -> str:
        """What the simulator wrote to stderr so far."""
        self._log.flush()
        self._log.seek(0)
        text = self._log.read()
        self._log.seek(0, os.SEEK_END)
        return text

    def signal(self, signum: int) -> None:
        """Send ``signum`` to the simulator (SIGUSR1: the operator services the printer)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signum)

    def power_cut(self) -> None:
        """SIGKILL the simulator as a power cut, its tty link removed first.

        The device goes away as an unplugged adapter's node does. Killed with its link in
        place, the link points at a /dev/pts number the kernel hands to the next pty anyone
        opens: a host reconnecting in that moment talks to another process's simulator (on a
        shared machine, another test's) and prints there.
        """
        if self.path and os.path.islink(self.path) and os.readlink(self.path).startswith("/dev/pts/"):
            try:
                os.unlink(self.path)
            except OSError:
                pass
        self.signal(signal.SIGKILL)

    def stop(self, timeout: float = 10.0, *, keep_stale_link: bool = False) -> int:
        """SIGTERM, wait, SIGKILL if it does not exit; return the exit status.

        A link a killed simulator left behind is removed unless ``keep_stale_link`` (a test
        of the next simulator taking it over)."""
        proc = self.proc
        if proc is None:
            return 0
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout)
        if proc.stdout is not None:
            proc.stdout.close()
        if not keep_stale_link:
            self._remove_stale_link()
        self.returncode = proc.returncode
        return proc.returncode

    def _remove_stale_link(self) -> None:
        # A simulator killed with SIGKILL leaves its symlink pointing at a pseudo-terminal
        # number the kernel hands to the next process that opens one (another test's
        # simulator, a terminal): a host reconnecting through the stale link would talk to
        # that device. The simulator is dead here, so the link is no longer anyone's.
        try:
            if self.path and os.path.islink(self.path) and os.readlink(self.path).startswith("/dev/pts/"):
                os.unlink(self.path)
        except OSError:
            pass

    def __enter__(self) -> "SimProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self._log.close()
