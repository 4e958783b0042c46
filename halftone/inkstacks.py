"""The ink-set interface halftone needs: composite names and their stacks of physical inks.

halftone knows ink sets but not BRDFs, so it asks only for names and stacks. Any object with
``.names``, ``.stacks`` and ``.physical`` (for instance ``gamut.inks.load_inkset(...)``) works.

References
----------
.. [MAG09] W. Matusik et al., "Printing spatially-varying reflectance", ACM TOG 28(5), 128,
   2009 (composite inks as stacks of physical layers at one dot).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["InkStacks", "check_inkset", "stack_membership", "empty_composite"]


@runtime_checkable
class InkStacks(Protocol):
    """What halftone needs of an ink set.

    Attributes
    ----------
    names : sequence of str
        The N composite inks, in weight order (the last axis of the weights).
    stacks : sequence of tuple of str
        Per composite, its physical inks in print order; ``()`` is the bare substrate.
    physical : sequence of str
        All physical inks, in print order (the order of the separations).
    """

    @property
    def names(self) -> Sequence[str]: ...

    @property
    def stacks(self) -> Sequence[tuple[str, ...]]: ...

    @property
    def physical(self) -> Sequence[str]: ...


def check_inkset(inkset: InkStacks) -> None:
    """Raise ``ValueError`` naming the field if ``inkset`` is not a usable ink set.

    Checks: one stack per composite name, at least one composite, every ink of a stack is a
    physical ink, no ink twice in a stack, and each stack lists its inks in print order.
    """
    for field in ("names", "stacks", "physical"):
        if not hasattr(inkset, field):
            raise ValueError(f"inkset has no field {field!r} (needs names, stacks, physical)")
    names, stacks, physical = list(inkset.names), list(inkset.stacks), list(inkset.physical)
    if not names:
        raise ValueError("inkset.names is empty: at least one composite is needed")
    if len(stacks) != len(names):
        raise ValueError(f"inkset.stacks has {len(stacks)} entries for {len(names)} names")
    if len(set(physical)) != len(physical):
        raise ValueError(f"inkset.physical lists an ink twice: {physical}")
    order = {ink: i for i, ink in enumerate(physical)}
    for name, stack in zip(names, stacks):
        for ink in stack:
            if ink not in order:
                raise ValueError(f"inkset.stacks[{name!r}] uses {ink!r}, not in inkset.physical")
        ranks = [order[ink] for ink in stack]
        if len(set(ranks)) != len(ranks):
            raise ValueError(f"inkset.stacks[{name!r}] lists an ink twice: {stack}")
        if ranks != sorted(ranks):
            raise ValueError(f"inkset.stacks[{name!r}] = {stack} is not in print order {tuple(physical)}")


def stack_membership(inkset: InkStacks) -> np.ndarray:
    """Boolean matrix (P, N): entry [p, i] says composite i's stack contains physical ink p.

    Rows follow ``inkset.physical`` (print order), columns ``inkset.names``.
    """
    check_inkset(inkset)
    physical = list(inkset.physical)
    member = np.zeros((len(physical), len(inkset.names)), dtype=bool)
    index = {ink: p for p, ink in enumerate(physical)}
    for i, stack in enumerate(inkset.stacks):
        for ink in stack:
            member[index[ink], i] = True
    return member


def empty_composite(inkset: InkStacks) -> int | None:
    """Index of the first composite with an empty stack (bare substrate), or ``None``."""
    for i, stack in enumerate(inkset.stacks):
        if len(stack) == 0:
            return i
    return None
