"""Pixel features for clustering svBRDFs, and a deterministic k-means.

The cluster-based method (Pereira and Rusinkiewicz 2012, section 5) clusters pixels by "the
I(theta_o) curves in CIELAB space weighted by sqrt(cos theta_o sin theta_o)", appended with
the two pixel coordinates. We use ``sqrt(w_s)`` with ``w_s = metric.sample_weights`` (for the
1/f metric ``2 pi sin cos dtheta_o``: the same weighting, with the quadrature step), so the
squared Euclidean distance between two pixels' features is the metric's L2 distance squared
(the metric itself uses L4; k-means needs L2).

The perceptual part has 3 S = 270 dimensions that are strongly correlated across theta_o; a
principal-component basis fitted on a pixel sample reduces it to ``n_components`` (default 24)
without visible change to the clustering, which makes assignment and inverse-distance
interpolation of a megapixel affordable.

Pixel coordinates are ``(row, col) / max(H, W)`` (so 1 spans the image's long side) times
``spatial_weight``: with the default 40, crossing the whole image weighs like a Delta E of about
40 / sqrt(pi) ~ 23 over the whole sphere.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, EGSR 2012, section 5.
.. [AV07] D. Arthur, S. Vassilvitskii, "k-means++: the advantages of careful seeding",
   SODA 2007.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["FeatureBasis", "fit_feature_basis", "pixel_coordinates", "kmeans", "assign",
           "squared_distances"]


@dataclass
class FeatureBasis:
    """Affine map from weighted perceptual images (P, 3 S) to reduced features (P, d)."""

    sqrt_weights: NDArray[np.float32]  # (S,)
    mean: NDArray[np.float32]  # (3 S,)
    components: NDArray[np.float32]  # (d, 3 S), orthonormal rows
    explained: float  # fraction of the sample's variance kept

    def transform(self, perceptual: NDArray) -> NDArray[np.float32]:
        """Reduced features (P, d) of perceptual images (P, S, 3)."""
        p = np.asarray(perceptual, dtype=np.float32)
        flat = (p * self.sqrt_weights[:, None]).reshape(p.shape[0], -1)
        return (flat - self.mean) @ self.components.T


def fit_feature_basis(perceptual_sample: NDArray, sample_weights: NDArray,
                      n_components: int = 24) -> FeatureBasis:
    """Fit the principal-component basis on a sample of perceptual images (P, S, 3)."""
    sw = np.sqrt(np.asarray(sample_weights, dtype=np.float64)).astype(np.float32)
    p = np.asarray(perceptual_sample, dtype=np.float32)
    flat = (p * sw[:, None]).reshape(p.shape[0], -1).astype(np.float64)
    mean = flat.mean(axis=0)
    centred = flat - mean
    # eigenvectors of the (3S x 3S) scatter matrix are the principal axes; far cheaper than
    # an SVD of the (P x 3S) sample
    evals, evecs = np.linalg.eigh(centred.T @ centred)
    evals, evecs = evals[::-1].clip(0), evecs[:, ::-1]
    d = int(min(n_components, len(evals)))
    total = float(np.sum(evals))
    explained = float(np.sum(evals[:d]) / total) if total > 0 else 1.0
    return FeatureBasis(sw, mean.astype(np.float32), np.ascontiguousarray(evecs[:, :d].T).astype(np.float32),
                        explained)


def pixel_coordinates(height: int, width: int, row0: int = 0, row1: int | None = None,
                      spatial_weight: float = 10.0) -> NDArray[np.float32]:
    """Weighted ``(row, col) / max(H, W)`` of the pixels of rows ``row0:row1``, (P, 2)."""
    row1 = height if row1 is None else row1
    scale = spatial_weight / max(height, width)
    rr, cc = np.meshgrid(np.arange(row0, row1, dtype=np.float32) + 0.5,
                         np.arange(width, dtype=np.float32) + 0.5, indexing="ij")
    return (np.stack([rr.ravel(), cc.ravel()], axis=1) * np.float32(scale)).astype(np.float32)


def squared_distances(points: NDArray, centres: NDArray) -> NDArray[np.float32]:
    """Squared Euclidean distances (P, K), by one matrix product, clamped at 0."""
    pts = np.asarray(points, dtype=np.float32)
    cen = np.asarray(centres, dtype=np.float32)
    d2 = np.einsum("pd,pd->p", pts, pts)[:, None] - 2.0 * (pts @ cen.T) + np.einsum("kd,kd->k", cen, cen)
    return np.maximum(d2, 0.0, out=d2)


def assign(points: NDArray, centres: NDArray, chunk: int = 65536) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
    """Nearest centre of each point and the squared distance to it, in chunks."""
    n = len(points)
    labels = np.empty(n, dtype=np.int64)
    best = np.empty(n, dtype=np.float32)
    for i in range(0, n, chunk):
        d2 = squared_distances(points[i:i + chunk], centres)
        labels[i:i + chunk] = np.argmin(d2, axis=1)
        best[i:i + chunk] = d2[np.arange(len(d2)), labels[i:i + chunk]]
    return labels, best


def _kmeans_pp(points: NDArray[np.float64], k: int, rng: np.random.Generator) -> NDArray[np.float64]:
    n = len(points)
    centres = np.empty((k, points.shape[1]))
    centres[0] = points[rng.integers(n)]
    closest = np.sum((points - centres[0]) ** 2, axis=1)
    for j in range(1, k):
        total = closest.sum()
        if total <= 0:  # fewer distinct points than k: duplicate centres, resolved below
            idx = rng.integers(n)
        else:
            idx = int(np.searchsorted(np.cumsum(closest), rng.random() * total))
            idx = min(idx, n - 1)
        centres[j] = points[idx]
        closest = np.minimum(closest, np.sum((points - centres[j]) ** 2, axis=1))
    return centres


def kmeans(points: NDArray, k: int, seed: int = 0, max_iter: int = 50,
           tol: float = 1e-6) -> tuple[NDArray[np.float64], NDArray[np.int64], int]:
    """Lloyd's k-means with k-means++ seeding: deterministic given ``seed``.

    Parameters
    ----------
    points : ndarray (P, d)
    k : int
        Number of clusters, ``1 <= k <= P``.
    seed : int
    max_iter : int
    tol : float
        Stop when no centre moves more than ``tol`` times the points' RMS spread.

    Returns
    -------
    centres : ndarray (k, d)
    labels : ndarray (P,)
    iterations : int

    Raises
    ------
    ValueError
        If ``k`` is not in ``[1, P]``.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= n:
        raise ValueError(f"number of clusters must be an integer in [1, {n}] (the number of points), got {k!r}")
    rng = np.random.default_rng(seed)
    centres = _kmeans_pp(pts, int(k), rng)
    spread = float(np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1)))) or 1.0
    labels = np.zeros(n, dtype=np.int64)
    it = 0
    for it in range(1, max_iter + 1):
        labels, best = assign(pts, centres)
        counts = np.bincount(labels, minlength=k)
        sums = np.stack([np.bincount(labels, weights=pts[:, j], minlength=k) for j in range(pts.shape[1])], axis=1)
        new = centres.copy()
        nz = counts > 0
        new[nz] = sums[nz] / counts[nz, None]
        # an empty cluster takes the point farthest from its centre (deterministic)
        for j in np.flatnonzero(~nz):
            far = int(np.argmax(best))
            new[j] = pts[far]
            best[far] = 0.0
        shift = float(np.max(np.sqrt(np.sum((new - centres) ** 2, axis=1))))
        centres = new
        if shift <= tol * spread:
            break
    labels, _ = assign(pts, centres)
    return centres, labels, it
