"""``python -m printerd`` is the ``printerd`` command."""

import sys

from printerd.main import main

sys.exit(main())
