"""Inverse-distance interpolation of the clusters' displacements to every pixel.

After the coupled optimisation maps each cluster mean ``y_k`` to ``W x_k``, the displacement
``delta_k = W x_k - y_k`` (a theta_h curve, possibly negative) is spread to the pixels. Adding
each pixel its own cluster's displacement leaves seams at cluster boundaries; Lau, Heidrich and
Mantiuk (2011) instead weight every cluster by the inverse distance of the pixel to the cluster
centre, and Pereira and Rusinkiewicz (2012, section 5) follow them.

We measure the distance in the clustering feature space itself (weighted perceptual features
*and* the weighted pixel coordinates), so that

- inside a region of one material a pixel's nearest centres are the clusters of that material
  near it, and its displacement varies smoothly across the boundaries between those clusters
  (no seams);
- across a strong edge the other material's centres are far in feature space however close they
  are in the image, so the edge keeps its own two displacements (no halo).

Weights are ``u_k(p) = (d_k(p)^2 + eps)^(-power / 2)``, normalised to sum 1 over k; ``power``
(default 4, sharper than Shepard's classic 2 because the features have many dimensions and all
distances are large) and ``eps`` (a small fraction of the mean squared cluster radius) keep the
weights finite at a centre.

References
----------
.. [LHM11] C. Lau, W. Heidrich, R. Mantiuk, "Cluster-based color space optimizations",
   ICCV 2011.
.. [She68] D. Shepard, "A two-dimensional interpolation function for irregularly-spaced data",
   ACM National Conference, 1968.
.. [PR12] T. Pereira, S. Rusinkiewicz, EGSR 2012, section 5.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["inverse_distance_weights", "DEFAULT_POWER"]

DEFAULT_POWER = 4.0


def inverse_distance_weights(squared_distances: NDArray, power: float = DEFAULT_POWER,
                             eps: float | None = None) -> NDArray[np.float32]:
    """Normalised inverse-distance weights (P, K) from squared distances to the centres (P, K).

    Parameters
    ----------
    squared_distances : ndarray (P, K)
        Squared feature-space distance of each pixel to each cluster centre.
    power : float
        Exponent on the distance (weights ~ 1 / d^power), > 0.
    eps : float, optional
        Added to the squared distances; default 1e-3 times the mean of each pixel's smallest
        squared distance (the typical cluster radius), at least 1e-12.

    Returns
    -------
    ndarray (P, K), float32, rows summing to 1.
    """
    if not np.isfinite(power) or power <= 0:
        raise ValueError(f"power must be finite and > 0, got {power!r}")
    d2 = np.asarray(squared_distances, dtype=np.float32)
    if d2.ndim != 2 or d2.shape[1] == 0:
        raise ValueError(f"squared_distances: expected shape (P, K), got {d2.shape}")
    nearest = d2.min(axis=1, keepdims=True)
    if eps is None:
        eps = max(1e-3 * float(nearest.mean()), 1e-12)
    # relative to the nearest distance first: avoids float32 overflow of (tiny d)^-power
    ratio = (nearest + eps) / (d2 + eps)
    w = ratio ** np.float32(power / 2.0)
    w /= w.sum(axis=1, keepdims=True)
    return w.astype(np.float32, copy=False)
