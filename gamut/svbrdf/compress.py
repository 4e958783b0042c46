"""Convex compression (Matusik et al. 2009): map basis materials, keep the pixels' weights.

Every pixel is a convex combination ``y_p = sum_m c_pm b_m`` of basis materials ``b_m`` near
the hull of the source; the bases are projected onto the gamut (``b_m -> W x_m``) and every
pixel gets ``x_p = sum_m c_pm x_m``, which is convex and in gamut. Because the bases lie near
the source's hull, the whole source is compressed into the gamut; in-gamut pixels move too,
and bases that project to the same place lose the detail between them (Pereira and
Rusinkiewicz 2012, section 5).

- A basis document (``basis_curves`` and weight maps) uses its own bases and weights
  (normalised to sum 1; a pixel whose weights are all zero is black and is clipped).
- A plain curve array gets ``n_bases`` bases chosen among its distinct pixels by farthest-point
  sampling in the clustering feature space (greedy max-min distance, which picks extreme
  points: vertices of the hull first), and each distinct pixel's coefficients by non-negative
  least squares on its sphere image (weighted by ``sqrt(w_s)``), with the sum-to-one condition
  as a heavily weighted extra row.

References
----------
.. [MAG09] W. Matusik, B. Ajdin, J. Gu, J. Lawrence, H. Lensch, F. Pellacini,
   S. Rusinkiewicz, "Printing spatially-varying reflectance", SIGGRAPH Asia 2009.
.. [PR12] T. Pereira, S. Rusinkiewicz, EGSR 2012, section 5.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import nnls

from .base import MappingContext, SvbrdfMapping, project_curves, weights_dtype
from .clip import unique_pixels

__all__ = ["map_compress", "farthest_point_bases", "convex_coefficients"]


def farthest_point_bases(points: NDArray, n_bases: int) -> NDArray[np.int64]:
    """Indices of ``n_bases`` points by greedy max-min distance, starting at the farthest
    point from the mean (deterministic)."""
    pts = np.asarray(points, dtype=np.float64)
    n = min(int(n_bases), len(pts))
    chosen = [int(np.argmax(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1)))]
    closest = np.sum((pts - pts[chosen[0]]) ** 2, axis=1)
    while len(chosen) < n:
        nxt = int(np.argmax(closest))
        if closest[nxt] <= 0:
            break
        chosen.append(nxt)
        closest = np.minimum(closest, np.sum((pts - pts[nxt]) ** 2, axis=1))
    return np.asarray(chosen, dtype=np.int64)


def convex_coefficients(targets: NDArray, bases: NDArray, sum_weight: float = 1e3) -> NDArray[np.float64]:
    """Convex coefficients (P, M) approximating each target row (P, F) by the basis rows (M, F)."""
    t = np.asarray(targets, dtype=np.float64)
    b = np.asarray(bases, dtype=np.float64)
    scale = sum_weight * max(float(np.abs(b).max()), 1e-12)
    a = np.vstack([b.T, np.full((1, len(b)), scale)])
    out = np.empty((len(t), len(b)))
    for i, row in enumerate(t):
        c, _ = nnls(a, np.concatenate([row, [scale]]))
        total = c.sum()
        out[i] = c / total if total > 0 else np.full(len(b), 1.0 / len(b))
    return out


def map_compress(ctx: MappingContext, n_bases: int = 8) -> SvbrdfMapping:
    """Convex compression (see the module docstring).

    Parameters
    ----------
    ctx : MappingContext
    n_bases : int
        Bases chosen for a plain curve array (ignored for a basis document).
    """
    src = ctx.source
    dtype = weights_dtype(src.n_pixels, ctx.n_composites)
    if src.has_basis:
        with ctx.stage("project bases", 0.0, 0.9):
            xb, dist = project_curves(ctx, src.basis_curves)
        with ctx.stage("combine", 0.9, 1.0):
            total = src.weights.sum(axis=-1, keepdims=True)
            c = src.weights / np.where(total > 0, total, 1.0)
            weights = (c.reshape(-1, c.shape[-1]) @ xb).astype(dtype).reshape(src.height, src.width, -1)
            # a pixel of all-zero weights is black, no combination of the bases: clip it
            # (its combination would be all-zero ink weights, not a convex mix)
            black = total[..., 0] <= 0
            if black.any():
                xk, _ = project_curves(ctx, np.zeros((1, src.n_theta, 3)))
                weights[black] = xk[0].astype(dtype)
            labels = np.argmax(src.weights, axis=-1)
        diag = {"n_bases": int(len(xb)), "basis_source": "document", "basis_weights": xb}
    else:
        if isinstance(n_bases, bool) or not isinstance(n_bases, (int, np.integer)) or n_bases < 1:
            raise ValueError(f"n_bases must be a positive integer, got {n_bases!r}")
        with ctx.stage("choose bases", 0.0, 0.3):
            uniq, inverse = unique_pixels(ctx)
            curves = uniq.reshape(-1, src.n_theta, 3)
            image = ctx.metric.image(curves) * np.sqrt(ctx.metric.sample_weights)[:, None]
            feats = ctx.metric.perceptual(curves) * np.sqrt(ctx.metric.sample_weights)[:, None]
            chosen = farthest_point_bases(feats.reshape(len(uniq), -1), n_bases)
            coeffs = convex_coefficients(image.reshape(len(uniq), -1), image[chosen].reshape(len(chosen), -1))
        with ctx.stage("project bases", 0.3, 0.9):
            xb, dist = project_curves(ctx, curves[chosen])
        with ctx.stage("combine", 0.9, 1.0):
            weights = (coeffs @ xb).astype(dtype)[inverse].reshape(src.height, src.width, -1)
            labels = np.argmax(coeffs, axis=1)[inverse].reshape(src.height, src.width)
        diag = {"n_bases": int(len(chosen)), "basis_source": "farthest-point", "basis_weights": xb}
    return SvbrdfMapping(weights=weights, method="compress", inkset=ctx.inkset, labels=labels,
                         objective={"basis_mean_distance": float(dist.mean())},
                         timings=dict(ctx.timings), diagnostics=diag)
