"""Helpers of the daemon tests: a config on disk, ``printerd serve`` as a real child process,
waiting on the API (never on the clock alone)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from printerd.client import Client

ROOT = Path(__file__).resolve().parent.parent


def write_config(folder: Path, *, device: str = "sim", dpi: int = 100, sim_options: list[str] | None = None,
                 method: str = "clip", extra: str = "", printer_extra: str = "") -> Path:
    """A config for one printer ``p`` with its spool and socket in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    opts = ", ".join(f'"{o}"' for o in (sim_options or []))
    text = (f'spool = "{folder / "spool"}"\nsocket = "{folder / "p.sock"}"\n{extra}\n'
            f'[mapping]\nmethod = "{method}"\nclusters = 4\nseed = 0\n'
            f'[printers.p]\ndevice = "{device}"\ninkset = "alps-reference"\ndpi = {dpi}\n'
            + (f"sim-options = [{opts}]\n" if device == "sim" else "") + printer_extra)
    path = folder / "printerd.toml"
    path.write_text(text)
    return path


class Daemon:
    """``python -m printerd serve --config FILE`` in a child process."""

    def __init__(self, config: Path) -> None:
        self.config = config
        self.socket = config.parent / "p.sock"
        self.log = config.parent / "daemon.log"
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 60.0) -> "Daemon":
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen([sys.executable, "-m", "printerd", "serve", "--config", str(self.config), "-v"],
                                         stdout=log, stderr=log, env=env, cwd=ROOT)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"printerd serve exited with {self.proc.returncode}: {self.log.read_text()[-2000:]}")
            try:
                Client(self.socket, timeout=5).status()
                return self
            except Exception:
                time.sleep(0.05)
        raise RuntimeError(f"printerd serve did not answer within {timeout} s: {self.log.read_text()[-2000:]}")

    def client(self) -> Client:
        return Client(self.socket, timeout=30)

    def kill9(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def terminate(self, timeout: float = 60.0) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        return self.proc.returncode

    def __enter__(self) -> "Daemon":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.terminate()


def wait_until(what: Callable[[], object], timeout: float = 60.0, every: float = 0.05, message: str = "") -> object:
    """Poll ``what()`` until it returns something true; its value."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = what()
        if last:
            return last
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s: {message} (last: {last!r})")
