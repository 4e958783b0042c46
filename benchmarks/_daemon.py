"""A ``printerd serve`` child for the benchmarks that go through the whole daemon.

``pipeline`` and ``scaleout`` both start the daemon on a config of their own in a temporary
folder, wait until it answers with its printers connected (and whatever else the benchmark
needs ready), and stop it with SIGTERM (the clean drain), so this is the one copy.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

__all__ = ["serve"]


@contextlib.contextmanager
def serve(tmp: Path, *, timeout: float = 120.0,
          ready: Callable[[dict], bool] = lambda status: True) -> Iterator[tuple[subprocess.Popen, object]]:
    """Run ``printerd serve --config tmp/printerd.toml``; yield ``(process, client)`` once
    ``GET /v1/status`` shows every printer connected and ``ready(status)`` holds.

    The daemon's output goes to ``tmp/printerd.log`` (named in every error). The child runs
    this checkout's code (``PYTHONPATH``), without the caller's socket or systemd variables.
    """
    from printerd.client import Client, ClientError

    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    for k in ("PRINTERD_SOCKET", "NOTIFY_SOCKET", "LISTEN_FDS"):
        env.pop(k, None)
    with open(tmp / "printerd.log", "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "printerd", "serve", "--config", str(tmp / "printerd.toml")],
                                stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env, start_new_session=True)
    client = Client(tmp / "printerd.sock", timeout=600.0)
    try:
        deadline = time.monotonic() + timeout
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"printerd serve exited with {proc.returncode}; see {tmp / 'printerd.log'}")
            try:
                st = client.status()
                if st["printers"] and all(p.get("connected") for p in st["printers"]) and ready(st):
                    break
            except ClientError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"printerd serve did not come up within {timeout:g} s; see {tmp / 'printerd.log'}")
            time.sleep(0.2)
        yield proc, client
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
