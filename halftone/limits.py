"""Ink limits: cap the coverage of physical inks before halftoning.

The coverage of physical ink p at a pixel is the total weight of the composites whose stack
contains p (the fraction of dots that will carry a layer of p). Caps such as
``{"white": 0.8}`` bound it, e.g. for drying, foil transfer or cost.

Rule, applied ink by ink in print order to each pixel whose coverage c exceeds its cap L:

1. every composite containing the ink is scaled by L / c (their proportions are kept, and the
   coverage of the ink becomes exactly L);
2. the removed mass c - L goes to the *fallback*: the empty composite (bare substrate, stack
   ``()``) if the ink set has one; otherwise the *free* composites, those containing none of
   the limited inks, in proportion to their current weights (equally where they all weigh 0).

Both steps only move mass out of composites containing the ink and into composites containing
no limited ink, so no step raises any limited coverage: after the pass every cap holds, and
weights stay convex. A pixel under its caps is unchanged.

References
----------
.. [MMA12] J. Morovic, P. Morovic, J. Arnabat, "HANS -- controlling inkjet print attributes via
   Neugebauer primary area coverages", IEEE TIP 21(2), 688-696, 2012 (coverage per colorant as
   a sum of area coverages of the primaries containing it).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numba import njit

from .inkstacks import InkStacks, empty_composite, stack_membership
from .validate import DEFAULT_TOLERANCE, check_weights

__all__ = ["InkLimiter", "apply_ink_limits", "ink_coverage"]


def ink_coverage(weights: np.ndarray, inkset: InkStacks) -> dict[str, np.ndarray]:
    """Coverage (H, W) of each physical ink, in print order: the sum of the weights of the
    composites whose stack contains it."""
    member = stack_membership(inkset)
    w = np.asarray(weights)
    return {ink: w @ member[p].astype(w.dtype) for p, ink in enumerate(inkset.physical)}


class InkLimiter:
    """Ink-limit rule for one ink set and caps, reusable band after band.

    Parameters
    ----------
    inkset : InkStacks
        Composite names and stacks.
    limits : mapping of str to float
        Cap in [0, 1] on the coverage of each named physical ink.

    Raises
    ------
    ValueError
        Unknown ink, cap outside [0, 1], or no composite free of every limited ink (then a cap
        could not be met while keeping the weights convex).
    """

    def __init__(self, inkset: InkStacks, limits: Mapping[str, float]) -> None:
        member = stack_membership(inkset)
        physical = list(inkset.physical)
        self.n_composites = len(inkset.names)
        self.limits: dict[str, float] = {}
        for ink, cap in limits.items():
            if ink not in physical:
                raise ValueError(f"ink limit for {ink!r}: not a physical ink of the ink set {tuple(physical)}")
            cap = float(cap)
            if not 0.0 <= cap <= 1.0:
                raise ValueError(f"ink limit for {ink!r} must be in [0, 1]; got {cap}")
            self.limits[ink] = cap
        # Print order, so the result does not depend on the mapping's order.
        self._rows = [(physical.index(ink), self.limits[ink]) for ink in physical if ink in self.limits]
        self._member = member
        limited = np.zeros(self.n_composites, dtype=bool)
        for p, _ in self._rows:
            limited |= member[p]
        self.empty = empty_composite(inkset)
        self.free = ~limited
        self._free = np.flatnonzero(self.free)
        self._caps = np.array([cap for _, cap in self._rows], dtype=np.float64)
        self._inside_count = np.array([member[p].sum() for p, _ in self._rows], dtype=np.int64)
        self._inside = np.zeros((len(self._rows), self.n_composites), dtype=np.int64)
        for lim, (p, _) in enumerate(self._rows):
            idx = np.flatnonzero(member[p])
            self._inside[lim, :idx.size] = idx
        if self._rows and not self.free.any():
            raise ValueError(f"ink limits {self.limits}: every composite contains a limited ink, so "
                             "there is nowhere to move the excess")

    def __call__(self, weights: np.ndarray, *, tol: float = DEFAULT_TOLERANCE,
                 row_offset: int = 0) -> np.ndarray:
        """Return limited weights: a new array of the input's float dtype (float32 stays
        float32, halving a band's memory), after validating the input."""
        w = check_weights(weights, self.n_composites, tol=tol, row_offset=row_offset)
        out = np.empty_like(w)
        if not self._rows:
            out[...] = w
            return out
        _limit_pixels(w.reshape(-1, self.n_composites), out.reshape(-1, self.n_composites),
                      self._inside, self._inside_count, self._caps, self._free,
                      -1 if self.empty is None else self.empty)
        return out


@njit(cache=True, nogil=True)
def _limit_pixels(src, dst, inside, inside_count, caps, free, empty):  # pragma: no cover
    """The module's rule, pixel by pixel, from ``src`` (M, N) into ``dst`` (float64 sums).

    ``inside[l, :inside_count[l]]`` lists the composites containing limited ink l; ``free``
    lists the composites containing no limited ink.
    """
    n = src.shape[1]
    n_free = free.shape[0]
    for j in range(src.shape[0]):
        for i in range(n):
            dst[j, i] = src[j, i]
        for lim in range(caps.shape[0]):
            c = 0.0
            for q in range(inside_count[lim]):
                c += dst[j, inside[lim, q]]
            if c <= caps[lim]:
                continue
            scale = caps[lim] / c
            excess = c - caps[lim]
            for q in range(inside_count[lim]):
                i = inside[lim, q]
                dst[j, i] = dst[j, i] * scale
            if empty >= 0:
                dst[j, empty] += excess
                continue
            total = 0.0
            for q in range(n_free):
                total += dst[j, free[q]]
            for q in range(n_free):
                i = free[q]
                share = dst[j, i] / total if total > 0.0 else 1.0 / n_free
                dst[j, i] += excess * share


def apply_ink_limits(weights: np.ndarray, inkset: InkStacks, limits: Mapping[str, float], *,
                     tol: float = DEFAULT_TOLERANCE) -> np.ndarray:
    """Cap physical-ink coverage of composite weights (H, W, N); see the module rule.

    Parameters
    ----------
    weights : ndarray (H, W, N)
        Convex per-pixel composite weights.
    inkset : InkStacks
        The ink set the weights refer to.
    limits : mapping of str to float
        Cap on the coverage of each named physical ink, e.g. ``{"white": 0.8}``.
    tol : float
        Tolerance of the input check.

    Returns
    -------
    ndarray (H, W, N), of the input's float dtype
        Convex weights whose coverage of each limited ink is at most its cap.

    Examples
    --------
    A pixel of pure white under a 0.8 white limit keeps 0.8 white and gets 0.2 bare substrate
    (if the ink set has an empty composite).
    """
    return InkLimiter(inkset, limits)(weights, tol=tol)
