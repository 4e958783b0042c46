"""Helpers to run ``printerd serve`` in another process (tests, benchmarks, demos).

:class:`DaemonProcess` writes a TOML config (spool and socket in a folder of its own, a ``sim``
printer the daemon starts on a pty), starts ``python -m printerd serve --config FILE``,
and waits until the socket answers ``GET /v1/status``. The daemon's log is kept in the
folder and shown when it fails to start. Leaving the ``with`` block stops it (SIGTERM,
then SIGKILL after a grace period); :meth:`DaemonProcess.kill` is a crash instead.
:func:`printer_table` writes a printer of the config (a simulator the daemon starts, or a
device path such as a simulator's pty or ``--link``), :func:`small_document` makes a small
valid document, :func:`descendants` lists the processes under a pid, and :func:`wait_until`
polls a condition (a test waits on what the daemon says, never on the clock alone).
"""

from __future__ import annotations

import grp
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from printerd.client import Client, ClientError

#: The source tree this module was imported from: the daemon's child runs the same code.
SOURCE_ROOT = Path(__file__).resolve().parent.parent

__all__ = ["DaemonProcess", "printer_table", "small_document", "wait_until", "descendants", "SOURCE_ROOT",
           "QUICK_MAPPING"]

#: Config lines for tests of the daemon rather than of the mapping: the ``clip`` method maps a
#: small document in milliseconds (the paper's ``cluster`` takes seconds whatever the size).
QUICK_MAPPING = '[mapping]\nmethod = "clip"\n'


def printer_table(name: str = "sim", device: str = "sim", *, inkset: str = "alps-reference", dpi: int = 150,
                  sim_options: Sequence[str] = (), extra: str = "") -> str:
    """The ``[printers.NAME]`` table of a config, for :class:`DaemonProcess`'s ``printers``.

    Parameters
    ----------
    name
        The printer's name (the API's ``/v1/printers/NAME``).
    device
        ``"sim"``: a simulator the daemon starts on a pty of its own, with ``sim_options``
        (``python -m sim serve`` arguments); else a device path (a simulator's pty or
        ``--link`` that the test runs, so it can outlive the daemon).
    inkset, dpi
        The printer's ink set and resolution.
    extra
        More TOML lines of the table (``reconnect-timeout = 2``).
    """
    table = f'[printers.{name}]\ndevice = {json.dumps(str(device))}\ninkset = {json.dumps(inkset)}\ndpi = {int(dpi)}\n'
    if device == "sim":
        table += f"sim-options = {json.dumps([str(o) for o in sim_options])}\n"
    return table + extra + ("" if not extra or extra.endswith("\n") else "\n")


def wait_until(what: Callable[[], object], timeout: float = 60.0, every: float = 0.05, message: str = "") -> object:
    """Call ``what()`` every ``every`` seconds until it returns something true, and return that.

    Raises
    ------
    AssertionError
        ``what()`` was still false after ``timeout`` seconds; names ``message`` and its last value.
    """
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = what()
        if last:
            return last
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s: {message} (last: {last!r})")


def descendants(pid: int) -> list[int]:
    """The pids of every process under ``pid`` (children first found, then theirs), from ``/proc``.

    A daemon killed with SIGKILL leaves its simulators and its worker pool running; a caller
    lists them before the kill to end them after it.
    """
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def small_document(seed: int = 0, size: tuple[int, int] = (8, 6)) -> bytes:
    """The bytes of a small valid ``.svbrdf`` (paper and a dark ink in a seeded pattern)."""
    from gamut.document import Page, basis_document, save

    width, height = size
    rng = np.random.default_rng(seed)
    ink = (rng.random((height, width)) < 0.5).astype(np.float32)
    weights = np.stack([1 - ink, ink], axis=-1)
    doc = basis_document(Page.from_pixels(width, height, 50),
                         {"paper": ("lambert", {"albedo": 0.85}), "ink": ("lambert", {"albedo": 0.1})}, weights)
    with tempfile.TemporaryDirectory() as d:
        save(doc, Path(d) / "doc.svbrdf")
        return (Path(d) / "doc.svbrdf").read_bytes()


class DaemonProcess:
    """``printerd serve`` on a config of its own under ``root``.

    Parameters
    ----------
    root
        A folder for the config, spool, socket and log (short: a socket path is at most
        107 bytes).
    socket_group, operator_group
        The config's ``socket-group`` and ``operator-group``. By default the socket gets
        the daemon's own group and that group is the operator group: the user running the
        tests may pause and resume printers, root or not, whatever groups the machine has.
    extra
        More top-level TOML lines (``socket-mode = "0600"``, ``max-document-size = "1M"``).
    printers
        The ``[printers.*]`` tables (:func:`printer_table`); default one simulated printer
        ``sim`` recording what it prints under ``root/printed``.
    sim_options
        More ``python -m sim serve`` arguments of that default printer (``--sheets 1000``).
    verbose
        Log at INFO level (``printerd serve -v``): a test's failure message shows what ran.
    env
        More environment variables of the daemon (``PYTHONPATH`` given here comes before the
        source tree: a folder of stand-in packages, e.g. to make one unimportable).

    The config is written when the object is made, so a test may also load it in-process
    (``Engine(load_config(DaemonProcess(root, ...).config))``) without starting a daemon.
    """

    def __init__(self, root: Path, *, extra: str = "", printers: str | None = None,
                 sim_options: tuple[str, ...] = (), socket_group: str = "",
                 operator_group: str | None = None, verbose: bool = False,
                 env: dict[str, str] | None = None) -> None:
        if operator_group is None:
            operator_group = grp.getgrgid(os.getgid()).gr_name
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.socket = self.root / "printerd.sock"
        self.spool = self.root / "spool"
        self.printed = self.root / "printed"
        self.log = self.root / "daemon.log"
        self.config = self.root / "printerd.toml"
        if printers is None:
            printers = printer_table("sim", sim_options=("--record", str(self.printed), *sim_options))
        self.config.write_text(f'spool = "{self.spool}"\nsocket = "{self.socket}"\n'
                               f'socket-group = {json.dumps(socket_group)}\n'
                               f'operator-group = {json.dumps(operator_group)}\n{extra}\n{printers}')
        self.verbose = verbose
        self.env = dict(env or {})
        self.process: subprocess.Popen | None = None

    def client(self, **kwargs) -> Client:
        return Client(self.socket, **kwargs)

    def start(self, timeout: float = 120.0, *, connected: bool = True) -> DaemonProcess:
        """Start the daemon; return once its API answers and (``connected``) every printer is connected."""
        path = os.pathsep.join(p for p in (self.env.get("PYTHONPATH"), str(SOURCE_ROOT)) if p)
        env = {**os.environ, **self.env, "PYTHONPATH": path, "PYTHONUNBUFFERED": "1"}
        env.pop("PRINTERD_SOCKET", None)
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen([sys.executable, "-m", "printerd", "serve", "--config", str(self.config),
                                             *(["-v"] if self.verbose else [])],
                                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                            env=env, cwd=self.root)
        deadline = time.monotonic() + timeout
        client = self.client(timeout=10)
        while True:
            if self.process.poll() is not None:
                raise RuntimeError(f"printerd serve exited with {self.process.returncode}:\n{self.log_text()[-3000:]}")
            try:
                status = client.status()
            except ClientError:
                status = None
            if status is not None and (not connected or all(p.get("connected") for p in status["printers"])):
                return self
            if time.monotonic() > deadline:
                self.stop()
                what = "answer" if status is None else "connect its printers"
                raise RuntimeError(f"printerd serve did not {what} within {timeout} s:\n{self.log_text()[-3000:]}")
            time.sleep(0.1)

    def log_text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def stop(self, timeout: float = 30.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout``; the exit status."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode

    def kill(self) -> int | None:
        """SIGKILL: a crash (no clean-up, the journal and spool as the kernel leaves them); the exit status."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.kill()
        return self.process.wait(30)

    def __enter__(self) -> DaemonProcess:
        return self if self.alive() else self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
