"""Checks on per-pixel composite-ink weights, with the first offending pixel in the message.

The weights coming out of gamut mapping are convex per pixel (>= 0, summing to 1). One pass in
numba finds the first pixel (row-major) that is NaN, infinite, negative or off the simplex, so
a bad page fails before any dot is printed, naming where.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["DEFAULT_TOLERANCE", "check_weights", "raise_invalid"]

#: Allowed |sum - 1| per pixel and allowed negative excursion per weight (float round-off of
#: upstream solvers and of resampling).
DEFAULT_TOLERANCE = 1e-6

OK, NOT_FINITE, NEGATIVE, NOT_NORMALISED = 0, 1, 2, 3


@njit(cache=True)
def diagnose_pixel(w, tol, y, x):  # pragma: no cover - compiled
    """(code, y, x, ink, value) for one pixel ``w`` known or suspected to be invalid."""
    s = 0.0
    for i in range(w.shape[0]):
        v = w[i]
        if not np.isfinite(v):
            return NOT_FINITE, y, x, i, float(v)
        if v < -tol:
            return NEGATIVE, y, x, i, float(v)
        s += v
    if abs(s - 1.0) > tol:
        return NOT_NORMALISED, y, x, -1, s
    return OK, -1, -1, -1, 0.0


@njit(cache=True, nogil=True, fastmath={"reassoc", "nsz", "contract"})
def first_invalid(weights, tol):  # pragma: no cover - compiled
    """(code, row, column, ink, value) of the first invalid pixel of (h, W, N), code 0 if none.

    NaN and infinities make the (reassociated, hence vectorised) per-pixel sum non-finite, so
    they need no test per weight here; a suspect pixel is diagnosed by a plain loop.
    """
    h, width, n = weights.shape
    for y in range(h):
        for x in range(width):
            s = 0.0
            neg = False
            for i in range(n):
                v = weights[y, x, i]
                s += v
                neg |= v < -tol
            if neg or not abs(s - 1.0) <= tol:
                return diagnose_pixel(weights[y, x], tol, y, x)
    return OK, -1, -1, -1, 0.0


def raise_invalid(code: int, y: int, x: int, ink: int, value: float, *, tol: float,
                  row_offset: int = 0, name: str = "weights") -> None:
    """Raise the ``ValueError`` for a result of ``first_invalid`` (nothing if code is OK)."""
    where = f"pixel (row {y + row_offset}, column {x})"
    if code == NOT_FINITE:
        raise ValueError(f"{name} is not finite (NaN or infinite) at {where}, ink {ink}: {value}")
    if code == NEGATIVE:
        raise ValueError(f"{name} is negative at {where}, ink {ink}: {value!r}")
    if code == NOT_NORMALISED:
        raise ValueError(f"{name} do not sum to 1 at {where}: sum {value!r} (tolerance {tol})")


def check_shape(weights: np.ndarray, n_composites: int, name: str = "weights") -> np.ndarray:
    """Return ``weights`` as an array, raising ``ValueError`` unless it is float (H, W, n_composites)."""
    arr = np.asarray(weights)
    if arr.ndim != 3:
        raise ValueError(f"{name} must have shape (H, W, N); got shape {arr.shape}")
    if arr.shape[2] != n_composites:
        raise ValueError(f"{name} has {arr.shape[2]} inks on its last axis; the ink set has {n_composites}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{name} must be floating point; got dtype {arr.dtype}")
    return arr


def check_weights(weights: np.ndarray, n_composites: int, *, tol: float = DEFAULT_TOLERANCE,
                  row_offset: int = 0, name: str = "weights") -> np.ndarray:
    """Validate weights of shape (H, W, n_composites); return them as a C-contiguous float array.

    Parameters
    ----------
    weights : array_like, shape (H, W, N)
        Per-pixel composite-ink weights.
    n_composites : int
        Number of composites of the ink set (N must equal it).
    tol : float
        Allowed |sum - 1| per pixel and allowed negative value per weight.
    row_offset : int
        Page row of ``weights[0]`` (for bands), so messages name page coordinates.
    name : str
        What to call the array in messages.

    Raises
    ------
    ValueError
        Wrong shape, ink count or dtype; a NaN/infinite, negative, or not-summing-to-1 pixel
        (the first one in row-major order, as ``(row, column)`` and, where it applies, the ink).
    """
    arr = np.ascontiguousarray(check_shape(weights, n_composites, name))
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    raise_invalid(*first_invalid(arr, float(tol)), tol=tol, row_offset=row_offset, name=name)
    return arr
