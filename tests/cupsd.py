"""The CUPS tests' daemon beside the private cupsd of :mod:`printerd.cups.testing` (re-exported here).

:class:`PrinterdDaemon` is :class:`printerd.testing.DaemonProcess` with simulated printers the
CUPS backend (run by cupsd as ``lp``) can reach.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from printerd.cups.testing import SYSTEM_SERVERBIN, Cupsd, CupsdUnavailable, cupsd_missing_reason, python_for
from printerd.testing import DaemonProcess, descendants

__all__ = ["Cupsd", "CupsdUnavailable", "PrinterdDaemon", "SYSTEM_SERVERBIN", "cupsd_missing_reason", "python_for"]


class PrinterdDaemon(DaemonProcess):
    """:class:`printerd.testing.DaemonProcess` with simulated printers reachable by ``lp``.

    Parameters
    ----------
    root : Path
        A folder ``lp`` can traverse; the config, spool, socket, log and each printer's
        recordings (``printed-NAME/``) go in it.
    printers : dict
        Printer name -> extra ``python -m sim serve`` options (faults, ``--row-time``).
    mapping : str
        The mapping method (``clip`` keeps a tiny document's job well under a second).

    The socket's group and mode are the shipped config's (``systemd/printerd.toml``, which
    docs/deploy.md installs), so these tests print through the deployment as documented,
    with cupsd running the backend as ``lp`` and no supplementary group; the daemon, like
    cupsd, runs as root.
    """

    def __init__(self, root: Path, printers: dict[str, Sequence[str]], mapping: str = "clip") -> None:
        from printerd.daemon.config import load_config

        root = Path(root)
        root.mkdir(mode=0o755, parents=True, exist_ok=True)
        tables = "".join(
            f'[printers.{name}]\ndevice = "sim"\n'
            f'sim-options = {json.dumps(["--record", str(root / f"printed-{name}"), *options])}\n\n'
            for name, options in printers.items())
        shipped = load_config(Path(__file__).resolve().parent.parent / "systemd" / "printerd.toml")
        super().__init__(root, extra=f'socket-mode = "{shipped.socket_mode:04o}"\n\n[mapping]\nmethod = "{mapping}"\n',
                         printers=tables, socket_group=shipped.socket_group or "")

    def record(self, printer: str) -> Path:
        """Where printer ``printer``'s simulator records what it printed."""
        return self.root / f"printed-{printer}"

    def sim_pid(self, printer: str) -> int:
        """The pid of printer ``printer``'s simulator (found by its record folder)."""
        needle = str(self.record(printer)).encode()
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                cmdline = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"sim" in cmdline and b"serve" in cmdline and needle in cmdline:
                return int(entry.name)
        raise LookupError(f"no simulator process for printer {printer}")

    def descendants(self) -> list[int]:
        """The pids of every process under the daemon (simulators, the worker pool)."""
        return descendants(self.process.pid) if self.process is not None else []
