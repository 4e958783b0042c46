"""Command line: ``python -m devices send|status|abort|list`` (see :mod:`devices.cli`)."""

from __future__ import annotations

import signal
import sys


def _run() -> int:
    try:
        from .cli import main  # numpy, pyserial: a Ctrl-C can come while they load
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("python -m devices: interrupted; nothing was sent", file=sys.stderr)
        return 130
    return main()


if __name__ == "__main__":
    sys.exit(_run())
