"""Command line: ``python -m devices send --port PORT FOLDER`` and ``python -m devices list``."""

from __future__ import annotations

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
