"""Separations: composite index per dot -> one binary plane per physical ink, in print order.

The separation of physical ink p is the set of dots whose composite's stack contains p; the
printer lays the planes down in the ink set's print order (``inkset.physical``), so a dot of a
metallic-green composite (silver, cyan, yellow, gloss) gets silver first and gloss last.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np
from numba import njit

from .inkstacks import InkStacks, stack_membership

__all__ = ["separations", "iter_separation_bands"]


def _lookup(inkset: InkStacks) -> tuple[list[str], np.ndarray]:
    member = stack_membership(inkset)  # (P, N)
    return list(inkset.physical), member


def _separate(indices: np.ndarray, physical: list[str], member: np.ndarray,
              row_offset: int = 0) -> dict[str, np.ndarray]:
    idx = np.asarray(indices)
    if idx.ndim != 2:
        raise ValueError(f"indices must have shape (H, W); got shape {idx.shape}")
    if not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"indices must be integers; got dtype {idx.dtype}")
    n = member.shape[1]
    if idx.size:
        bad = (idx < 0) | (idx >= n)
        if bad.any():
            y, x = np.argwhere(bad)[0]
            raise ValueError(f"indices[{y + row_offset}, {x}] = {idx[y, x]} is not a composite of "
                             f"the ink set (0..{n - 1})")
    planes = np.empty((len(physical),) + idx.shape, dtype=bool)
    _fill_planes(idx, member, planes)
    return {ink: planes[p] for p, ink in enumerate(physical)}


@njit(cache=True, nogil=True)
def _fill_planes(indices, member, planes):  # pragma: no cover - compiled
    """planes[p, y, x] = member[p, indices[y, x]], all inks in one pass over the indices."""
    for y in range(indices.shape[0]):
        for x in range(indices.shape[1]):
            k = indices[y, x]
            for p in range(member.shape[0]):
                planes[p, y, x] = member[p, k]


def separations(indices: np.ndarray, inkset: InkStacks) -> dict[str, np.ndarray]:
    """Binary plane per physical ink from composite indices.

    Parameters
    ----------
    indices : ndarray (H, W) of int
        Composite index per dot (from ``halftone.diffuse``).
    inkset : InkStacks
        The ink set the indices refer to.

    Returns
    -------
    dict of str to ndarray (H, W) of bool
        ``planes[ink][y, x]`` is True where the composite at (y, x) contains ``ink``; keys in
        print order (``inkset.physical``), every physical ink present (possibly all False).

    Raises
    ------
    ValueError
        Indices not 2-D integers, or out of range for the ink set (naming the first dot).
    """
    physical, member = _lookup(inkset)
    return _separate(indices, physical, member)


def iter_separation_bands(index_bands: Iterable[np.ndarray],
                          inkset: InkStacks) -> Iterator[dict[str, np.ndarray]]:
    """Separate a stream of index bands (e.g. from ``Diffuser.process``) band by band.

    Parameters
    ----------
    index_bands : iterable of ndarray (h, W)
        Consecutive row bands of composite indices of one page.
    inkset : InkStacks
        The ink set.

    Yields
    ------
    dict of str to ndarray (h, W) of bool
        The planes of each band, in print order, as ``separations`` gives them.
    """
    physical, member = _lookup(inkset)
    row = 0
    for band in index_bands:
        planes = _separate(band, physical, member, row_offset=row)
        row += np.asarray(band).shape[0]
        yield planes
