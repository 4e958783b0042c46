"""Clipping: every pixel projected onto the gamut alone (alpha = 0 in docs/math.md, section 5).

Identical pixels are projected once: the unique rows of the basis weights for a basis
document, of the curves otherwise (band by band, then across bands), through the batched
projection of :mod:`gamut.project`. Clipping keeps in-gamut pixels exactly, but every region
whose pixels clip to the same in-gamut BRDF loses its detail (Pereira and Rusinkiewicz 2012,
section 5).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .base import MappingContext, SvbrdfMapping, project_curves, weights_dtype

__all__ = ["map_clip", "unique_pixels"]


def _unique_rows(rows: NDArray) -> tuple[NDArray, NDArray[np.int64]]:
    rows = np.ascontiguousarray(rows)
    view = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
    return rows[first], inverse.ravel().astype(np.int64)


def unique_pixels(ctx: MappingContext) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The distinct pixel curves (U, n_theta, 3) and each pixel's index into them (H * W,)."""
    src = ctx.source
    if src.has_basis:
        m = src.weights.shape[-1]
        uniq_w, inverse = _unique_rows(src.weights.reshape(-1, m))
        return uniq_w @ src.basis_curves.reshape(m, -1), inverse
    rows = src.rows_per_band()
    band_uniques, band_inverses = [], []
    for row0, row1, curves in src.iter_bands(rows):
        u, inv = _unique_rows(curves.reshape((row1 - row0) * src.width, -1))
        band_inverses.append(inv + sum(len(b) for b in band_uniques))
        band_uniques.append(u)
    uniq, inv2 = _unique_rows(np.concatenate(band_uniques))
    return uniq, inv2[np.concatenate(band_inverses)]


def map_clip(ctx: MappingContext) -> SvbrdfMapping:
    """Clip every pixel (see the module docstring)."""
    src = ctx.source
    with ctx.stage("dedupe", 0.0, 0.1):
        uniq, inverse = unique_pixels(ctx)
    with ctx.stage("project", 0.1, 1.0):
        w, dist = project_curves(ctx, uniq.reshape(-1, src.n_theta, 3))
    weights = w.astype(weights_dtype(src.n_pixels, ctx.n_composites))[inverse].reshape(src.height, src.width, -1)
    counts = np.bincount(inverse, minlength=len(uniq))
    return SvbrdfMapping(
        weights=weights, method="clip", inkset=ctx.inkset,
        objective={"alpha": 0.0, "mean_distance": float(np.sum(dist * counts) / src.n_pixels),
                   "max_distance": float(dist.max())},
        timings=dict(ctx.timings), diagnostics={"n_unique": int(len(uniq))},
    )
