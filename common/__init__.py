"""What every package of printerd shares and none owns: the bottom of the import order.

``common`` imports nothing of the project, so gamut, halftone, devices, sim, printerd and
benchmarks can all use it without an arrow running back up between them.

- :mod:`common.atomic`: outputs that appear whole or not at all, and never over something
  that is not the writer's to replace.
"""

from __future__ import annotations

__all__: list[str] = []
