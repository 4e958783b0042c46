"""Resampling composite weights from document resolution to printer resolution, band by band.

A document at, say, 150 ppi is printed at 600 dpi: each output dot takes its weights from the
document pixels around it. Both rules offered keep weights convex, so the halftoner's input
stays on the simplex:

``"bilinear"`` (default)
    Each output dot is a convex combination of the four nearest document pixels, with the
    usual tent weights (non-negative, summing to 1); a convex combination of points of the
    simplex is in the simplex. Smooth, so no 4x4 blocks appear when upsampling 150 -> 600.
``"nearest"``
    Each output dot copies the document pixel whose area contains its centre: exact weights,
    blocky when upsampling.
``"area"``
    Each output dot averages the document pixels its footprint overlaps, weighted by the
    overlap (a box filter; non-negative weights of unit sum, hence convex). The rule for
    downsampling, where bilinear would alias.

Pixel centres are aligned (output dot j sits at input coordinate (j + 0.5) * H_in / H_out -
0.5); samples beyond the border repeat the edge pixel. Any ratio works, in both directions; for
downsampling use ``"area"`` (bilinear then skips pixels and aliases).

References
----------
.. [BB09] W. Burger, M. J. Burge, "Principles of Digital Image Processing: Core Algorithms",
   2009, chapter 10 (interpolation as convolution with non-negative kernels of unit sum).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from functools import partial
from typing import Any

import numpy as np
from numba import njit

from gamut.registry import Registry

__all__ = ["RESAMPLE_METHODS", "printer_shape", "resample_bands", "source_rows"]



def printer_shape(shape: tuple[int, int], document_ppi: float, printer_dpi: float) -> tuple[int, int]:
    """(H, W) in printer dots of a document of ``shape`` pixels at ``document_ppi``."""
    # "not > 0" also refuses NaN; infinities would overflow round() below.
    if not (0 < document_ppi < math.inf and 0 < printer_dpi < math.inf):
        raise ValueError(f"document_ppi and printer_dpi must be finite and > 0; got {document_ppi}, {printer_dpi}")
    scale = printer_dpi / document_ppi
    return max(1, round(shape[0] * scale)), max(1, round(shape[1] * scale))


def _taps(n_in: int, n_out: int, method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per output index: first tap, second tap and the second tap's weight (in [0, 1])."""
    u = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    if method == "nearest":
        i = np.clip(np.floor(u + 0.5).astype(np.int64), 0, n_in - 1)
        return i, i, np.zeros(n_out)
    i0 = np.floor(u).astype(np.int64)
    f = u - i0
    lo = np.clip(i0, 0, n_in - 1)
    hi = np.clip(i0 + 1, 0, n_in - 1)
    return lo, hi, np.where(lo == hi, 0.0, f)


def _area_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Box-filter taps per output index: (start into idx/wt, count, input index, weight).

    Output j covers input [j s, (j + 1) s), s = n_in / n_out; input pixel i gets weight
    |[i, i + 1) & [j s, (j + 1) s)| / s.
    """
    scale = n_in / n_out
    starts, counts, index, weight = [], [], [], []
    for j in range(n_out):
        lo, hi = j * scale, (j + 1) * scale
        first, last = int(np.floor(lo)), min(n_in, int(np.ceil(hi)))
        starts.append(len(index))
        taps = 0
        for i in range(first, last):
            overlap = min(hi, i + 1) - max(lo, i)
            if overlap > 1e-12 * scale:  # not float dust at an exact boundary
                index.append(i)
                weight.append(overlap)
                taps += 1
        counts.append(taps)
        total = sum(weight[starts[-1]:])
        for q in range(starts[-1], len(weight)):
            weight[q] /= total
    return (np.array(starts, dtype=np.int64), np.array(counts, dtype=np.int64),
            np.array(index, dtype=np.int64), np.array(weight))


@njit(cache=True, nogil=True)
def _box(rows, y_start, y_count, y_index, y_weight, x_start, x_count, x_index, x_weight,
         vert, out):  # pragma: no cover - compiled
    """Separable weighted sums: rows (vertical taps) into ``vert``, then columns into out."""
    for y in range(out.shape[0]):
        for xi in range(rows.shape[1]):
            for i in range(rows.shape[2]):
                vert[xi, i] = 0.0
        for q in range(y_start[y], y_start[y] + y_count[y]):
            r = y_index[q]
            wy = y_weight[q]
            for xi in range(rows.shape[1]):
                for i in range(rows.shape[2]):
                    vert[xi, i] += wy * rows[r, xi, i]
        for x in range(out.shape[1]):
            for i in range(out.shape[2]):
                out[y, x, i] = 0.0
            for q in range(x_start[x], x_start[x] + x_count[x]):
                c = x_index[q]
                wx = x_weight[q]
                for i in range(out.shape[2]):
                    out[y, x, i] += wx * vert[c, i]


def source_rows(out_rows: tuple[int, int], n_in: int, n_out: int,
                method: str = "bilinear") -> tuple[int, int]:
    """Input rows [r0, r1) that output rows [y0, y1) need."""
    y0, y1 = out_rows
    if method == "area":
        start, count, index, _ = _area_taps(n_in, n_out)
        used = np.concatenate([index[start[j]:start[j] + count[j]] for j in range(y0, y1)])
        return int(used.min()), int(used.max()) + 1
    lo, hi, _ = _taps(n_in, n_out, method)
    return int(lo[y0:y1].min()), int(hi[y0:y1].max()) + 1


@njit(cache=True, nogil=True)
def _interpolate(rows, ry0, ry1, wy0, wy1, cx0, cx1, wx0, wx1, out):  # pragma: no cover
    """out[y, x] = wx0 (wy0 A00 + wy1 A10) + wx1 (wy0 A01 + wy1 A11): the tent weights of both
    axes (wy0 + wy1 = wx0 + wx1 = 1, both >= 0; nearest: one tap of weight 1). The weights
    come in the output dtype, so float32 output is computed in float32."""
    # Indexing in place, without per-dot views: each numba view costs atomic refcounting.
    for y in range(out.shape[0]):
        top = ry0[y]
        bottom = ry1[y]
        a0 = wy0[y]
        a1 = wy1[y]
        for x in range(out.shape[1]):
            left = cx0[x]
            right = cx1[x]
            b0 = wx0[x]
            b1 = wx1[x]
            for i in range(out.shape[2]):
                vl = a0 * rows[top, left, i] + a1 * rows[bottom, left, i]
                vr = a0 * rows[top, right, i] + a1 * rows[bottom, right, i]
                out[y, x, i] = b0 * vl + b1 * vr


def resample_bands(source: Any, out_shape: tuple[int, int], *, band_rows: int = 64,
                   method: str = "bilinear", dtype: Any = np.float64,
                   rows: tuple[int, int] | None = None) -> Iterator[np.ndarray]:
    """Yield consecutive output row bands (h, W_out, N) of ``source`` resampled to ``out_shape``.

    Parameters
    ----------
    source : array-like (H_in, W_in, N)
        Anything with ``.shape`` whose row slices ``source[r0:r1]`` give arrays: a NumPy array,
        a memory map, or a lazy reader. Only the rows each band needs are sliced.
    out_shape : (int, int)
        Output (H_out, W_out) in printer dots (see ``printer_shape``).
    band_rows : int
        Output rows per band (the last band may be shorter).
    method : {"bilinear", "nearest", "area"}
        Interpolation rule; all keep weights convex.
    dtype : dtype
        Floating dtype of the output bands.
    rows : (int, int), optional
        Only output rows [y0, y1) (multiples of ``band_rows``, or ``y1`` the height): the bands of the whole
        page's sequence that cover them, bit for bit, without computing the others (a swath
        of the page, for a process that halftones only it).

    Yields
    ------
    ndarray (h, W_out, N)
        Bands covering output rows 0, band_rows, 2 * band_rows, ... (from ``y0`` with ``rows``)

    Raises
    ------
    ValueError
        Unknown method, bad shapes or band size.
    """
    RESAMPLE_METHODS.lookup(method)
    shape = tuple(getattr(source, "shape", ()))
    if len(shape) != 3 or shape[0] < 1 or shape[1] < 1 or shape[2] < 1:
        raise ValueError(f"source must have a shape (H, W, N) with H, W, N >= 1; got {shape}")
    h_out, w_out = (int(v) for v in out_shape)
    if h_out < 1 or w_out < 1:
        raise ValueError(f"out_shape must be positive; got {out_shape}")
    if band_rows < 1:
        raise ValueError(f"band_rows must be >= 1; got {band_rows}")
    y0, y1 = (0, h_out) if rows is None else (int(rows[0]), min(int(rows[1]), h_out))
    if not 0 <= y0 < y1 or y0 % band_rows or (y1 < h_out and y1 % band_rows):
        raise ValueError(f"rows must be [y0, y1) within {h_out} rows, ends multiples of band_rows = {band_rows} "
                         f"(or the last row); got {rows}")
    yield from RESAMPLE_METHODS.lookup(method)(source, shape, h_out, w_out, band_rows, dtype, y0, y1)


def _read_rows(source: Any, r0: int, r1: int, shape: tuple, dtype: Any) -> np.ndarray:
    rows = np.asarray(source[r0:r1], dtype=dtype)
    if rows.shape != (r1 - r0,) + tuple(shape[1:]):
        raise ValueError(f"source[{r0}:{r1}] has shape {rows.shape}; expected "
                         f"{(r1 - r0,) + tuple(shape[1:])}")
    return rows


def _area_bands(source: Any, shape: tuple, h_out: int, w_out: int, band_rows: int,
                dtype: Any, first: int = 0, last: int | None = None) -> Iterator[np.ndarray]:
    h_in, w_in, n = shape
    y_start, y_count, y_index, y_weight = _area_taps(h_in, h_out)
    x_start, x_count, x_index, x_weight = _area_taps(w_in, w_out)
    y_weight, x_weight = y_weight.astype(dtype), x_weight.astype(dtype)
    vert = np.empty((w_in, n), dtype=dtype)
    end = h_out if last is None else last
    for y0 in range(first, end, band_rows):
        y1 = min(end, y0 + band_rows)
        lo, hi = y_start[y0], y_start[y1 - 1] + y_count[y1 - 1]
        r0, r1 = int(y_index[lo:hi].min()), int(y_index[lo:hi].max()) + 1
        rows = _read_rows(source, r0, r1, shape, dtype)
        out = np.empty((y1 - y0, w_out, n), dtype=dtype)
        _box(rows, y_start[y0:y1] - lo, y_count[y0:y1], y_index[lo:hi] - r0, y_weight[lo:hi],
             x_start, x_count, x_index, x_weight, vert, out)
        yield out


def _tap_bands(method: str, source: Any, shape: tuple, h_out: int, w_out: int, band_rows: int,
               dtype: Any, first: int = 0, last: int | None = None) -> Iterator[np.ndarray]:
    """Bands of the two-tap rules ("bilinear", "nearest"): separable interpolation."""
    ry0, ry1, fy = _taps(shape[0], h_out, method)
    cx0, cx1, fx = _taps(shape[1], w_out, method)
    wy0, wy1 = (1 - fy).astype(dtype), fy.astype(dtype)
    wx0, wx1 = (1 - fx).astype(dtype), fx.astype(dtype)
    end = h_out if last is None else last
    for y0 in range(first, end, band_rows):
        y1 = min(end, y0 + band_rows)
        r0 = int(ry0[y0:y1].min())
        r1 = int(ry1[y0:y1].max()) + 1
        rows = np.asarray(source[r0:r1], dtype=dtype)
        if rows.shape != (r1 - r0, shape[1], shape[2]):
            raise ValueError(f"source[{r0}:{r1}] has shape {rows.shape}; expected "
                             f"{(r1 - r0, shape[1], shape[2])}")
        out = np.empty((y1 - y0, w_out, shape[2]), dtype=dtype)
        _interpolate(rows, ry0[y0:y1] - r0, ry1[y0:y1] - r0, wy0[y0:y1], wy1[y0:y1], cx0, cx1,
                     wx0, wx1, out)
        yield out


#: Resampling rules by name: ``fn(source, shape, h_out, w_out, band_rows, dtype, first=0, last=None)``
#: yielding the bands of output rows [first, last).
RESAMPLE_METHODS: Registry[Callable[..., Iterator[np.ndarray]]] = Registry("method", {
    "bilinear": partial(_tap_bands, "bilinear"),
    "nearest": partial(_tap_bands, "nearest"),
    "area": _area_bands,
})
