"""A minimal ink set for the halftone tests: anything with names, stacks and physical inks.

halftone knows ink sets only through that protocol (``halftone.InkStacks``); the tests build
small ones from this dataclass instead of the 57-composite reference set.
"""

from __future__ import annotations

from dataclasses import dataclass

from halftone.folder import PHYSICAL_INKS as PHYSICAL


@dataclass(frozen=True)
class Stacks:
    names: tuple[str, ...]
    stacks: tuple[tuple[str, ...], ...]
    physical: tuple[str, ...] = PHYSICAL
