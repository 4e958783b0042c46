"""The cluster-based svBRDF mapping of Pereira and Rusinkiewicz (2012, section 5), after Lau,
Heidrich and Mantiuk (2011).

1. **Cluster.** k-means on the features of :mod:`gamut.svbrdf.features` (weighted CIELAB sphere
   images, reduced by principal components, appended with the weighted pixel coordinates);
   fitted on a seeded sample of at most ``n_sample`` pixels, then every pixel is assigned.
2. **Optimise.** The coupled problem of :mod:`gamut.svbrdf.coupled` with ``V`` = the clusters'
   mean BRDFs (mean of their pixels' curves) and ``E`` = pairs of clusters that touch in the
   image (4-neighbourhood), warm-started from each mean's projection.
3. **Interpolate.** ``delta_k = W x_k - y_k`` spread to every pixel with the inverse-distance
   weights of :mod:`gamut.svbrdf.interpolate` (feature-space distances to the cluster
   centres), added to the pixel's curve and clamped at 0.
4. **Clip.** The displaced svBRDF is projected onto the gamut so every pixel is in gamut:
   ``final_clip="exact"`` projects every distinct displaced pixel; ``"quantised"`` (the
   paper's choice, 400 centres on average) quantises the input pixels by k-means on their
   clustering features, within each cluster, to ``n_quantise`` centres in all and projects
   the centres' mean displaced curves (see :func:`_final_quantised`); ``"auto"`` (default)
   is exact up to 16 384 pixels, quantised above.

For a basis document every pixel curve is ``b_p @ B`` and the displaced one
``b_p @ B + u_p @ Delta``: both are handled as coefficient rows over the stacked bases
``[B; Delta]`` (images by linearity, curves formed only for the few centres), so a megapixel
never exists as curves. Then each quantisation centre's curve is the clamped mean of its
members' coefficient rows (the clamp only binds where a displacement removes more than a
pixel has).

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, sections 5-7.
.. [LHM11] C. Lau, W. Heidrich, R. Mantiuk, "Cluster-based color space optimizations",
   ICCV 2011.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gamut.colour import XYZN_D50_FROM_LINEAR_SRGB, lab_from_xyzn

from .base import MappingContext, SvbrdfMapping, project_curves, weights_dtype
from .coupled import CoupledProblem, solve_coupled
from .features import assign, fit_feature_basis, kmeans, pixel_coordinates, squared_distances
from .interpolate import DEFAULT_POWER, inverse_distance_weights

__all__ = ["map_cluster", "cluster_edges", "merge_similar", "FINAL_CLIPS", "EXACT_LIMIT"]

FINAL_CLIPS = ("auto", "exact", "quantised")
#: ``final_clip="auto"`` projects every distinct pixel up to this many pixels.
EXACT_LIMIT = 16384

_XYZN32 = XYZN_D50_FROM_LINEAR_SRGB.T.astype(np.float32)


def _perceptual32(metric, image: NDArray) -> NDArray[np.float32]:
    """``metric.perceptual_from_image`` in float32 (features need no more; half the time)."""
    img = np.asarray(image, dtype=np.float32)
    if metric.colour_space == "rgb":
        return img
    return lab_from_xyzn(img @ _XYZN32)


def merge_similar(means: NDArray, metric, threshold: float) -> NDArray[np.int64]:
    """Group index (K,) joining clusters whose mean curves are within ``threshold`` (metric
    distance) of a group's first member; groups numbered in order of first member.

    Not transitive on purpose: single linkage would chain the clusters of a smooth gradient,
    whose neighbours are all close, into one vertex.
    """
    k = len(means)
    group = np.full(k, -1, dtype=np.int64)
    if threshold <= 0 or k == 1:
        return np.arange(k, dtype=np.int64)
    d = metric.distance(means[:, None], means[None, :])
    representatives: list[int] = []
    for i in range(k):
        for g, r in enumerate(representatives):
            if d[i, r] < threshold:
                group[i] = g
                break
        else:
            group[i] = len(representatives)
            representatives.append(i)
    return group


def cluster_edges(labels: NDArray[np.int64]) -> NDArray[np.int64]:
    """Unordered pairs (E, 2), ``a < b``, of clusters that are 4-neighbours somewhere in ``labels``."""
    pairs = [np.stack([labels[:, :-1].ravel(), labels[:, 1:].ravel()], axis=1),
             np.stack([labels[:-1].ravel(), labels[1:].ravel()], axis=1)]
    p = np.concatenate(pairs)
    p = p[p[:, 0] != p[:, 1]]
    p = np.sort(p, axis=1)
    return np.unique(p, axis=0).astype(np.int64) if len(p) else np.zeros((0, 2), dtype=np.int64)


class _Pixels:
    """Per-band access to the source pixels as images, features and curves."""

    def __init__(self, ctx: MappingContext, ring_step: int = 3) -> None:
        self.ctx = ctx
        self.src = ctx.source
        self.metric = ctx.metric
        self.rows = max(1, min(self.src.height, (1 << 20) // max(self.src.width, 1) // 8))
        # features use every ring_step-th ring of the sphere image, each weighing its group
        s = self.metric.n_samples
        step = max(1, min(int(ring_step), s))
        self.rings = np.arange(step // 2, s, step)[: -(-s // step)]
        groups = np.minimum(np.arange(s) // step, len(self.rings) - 1)
        self.ring_weights = np.bincount(groups, weights=self.metric.sample_weights, minlength=len(self.rings))
        if self.src.has_basis:
            m = self.src.basis_curves.shape[0]
            self.basis_images = self.ring_images(self.src.basis_curves).reshape(m, -1)

    def ring_images(self, curves: NDArray) -> NDArray[np.float32]:
        """Sphere images (P, rings, 3) of curves (P, n_theta, 3); signed curves allowed
        (images are linear; the metric only accepts non-negative curves, so split the signs)."""
        if curves.min() < 0:
            img = self.metric.image(np.maximum(curves, 0)) - self.metric.image(np.maximum(-curves, 0))
        else:
            img = self.metric.image(curves)
        return img[:, self.rings].astype(np.float32)

    def bands(self):
        for row0 in range(0, self.src.height, self.rows):
            yield row0, min(row0 + self.rows, self.src.height)

    def images(self, row0: int, row1: int) -> NDArray[np.float32]:
        """Linear sphere images (P, rings, 3) of rows ``row0:row1``."""
        if self.src.has_basis:
            w = self.src.weights[row0:row1].reshape(-1, self.basis_images.shape[0]).astype(np.float32)
            return (w @ self.basis_images).reshape(-1, len(self.rings), 3)
        curves = self.src.band(row0, row1)
        return self.ring_images(curves.reshape((-1,) + curves.shape[2:]))

    def sample_images(self, flat: NDArray[np.int64]) -> NDArray[np.float32]:
        width = self.src.width
        if self.src.has_basis:
            w = self.src.weights.reshape(-1, self.basis_images.shape[0])[flat].astype(np.float32)
            return (w @ self.basis_images).reshape(len(flat), len(self.rings), 3)
        out = []
        rows = flat // width
        for row0, row1 in self.bands():
            sel = flat[(rows >= row0) & (rows < row1)]
            if len(sel):
                curves = self.src.band(row0, row1).reshape(-1, self.src.n_theta, 3)
                out.append(self.ring_images(curves[sel - row0 * width]))
        return np.concatenate(out)

    def curve_sums(self, labels: NDArray[np.int64], k: int) -> NDArray[np.float64]:
        """Sum of the source curves (k, n_theta * 3) of each label's pixels."""
        if self.src.has_basis:
            m = self.src.basis_curves.shape[0]
            w = self.src.weights.reshape(-1, m)
            wsum = np.stack([np.bincount(labels, weights=w[:, j], minlength=k) for j in range(m)], axis=1)
            return wsum @ self.src.basis_curves.reshape(m, -1)
        sums = np.zeros((k, self.src.n_theta * 3))
        for row0, row1 in self.bands():
            lab = labels[row0 * self.src.width: row1 * self.src.width]
            curves = self.src.band(row0, row1).reshape(len(lab), -1)
            for j in range(curves.shape[1]):
                sums[:, j] += np.bincount(lab, weights=curves[:, j], minlength=k)
        return sums


def _sample(n: int, n_sample: int, rng: np.random.Generator) -> NDArray[np.int64]:
    if n <= n_sample:
        return np.arange(n, dtype=np.int64)
    return np.sort(rng.choice(n, size=n_sample, replace=False)).astype(np.int64)


def map_cluster(ctx: MappingContext, n_clusters: int = 16, alpha: float = 64.0,
                spatial_weight: float = 10.0, merge_distance: float = 1.0, final_clip: str = "auto", n_quantise: int = 400,
                n_sample: int = 16384, n_components: int = 24, idw_power: float = DEFAULT_POWER,
                ring_step: int = 3, max_iter: int = 200) -> SvbrdfMapping:
    """Cluster-based mapping (see the module docstring).

    Parameters
    ----------
    ctx : MappingContext
    n_clusters : int
        k-means clusters (the paper used 10 to 25), at most the number of pixels.
    alpha : float
        Weight of the difference term between adjacent clusters, >= 0 (see
        :mod:`gamut.svbrdf.coupled` for its scale).
    spatial_weight : float
        Weight of the pixel coordinates in the features, >= 0 (see
        :mod:`gamut.svbrdf.features`).
    merge_distance : float
        Clusters whose mean BRDFs are closer than this (metric distance, Delta E) are one
        vertex of the optimisation (see :func:`merge_similar`); 0 disables merging.
    final_clip : {"auto", "exact", "quantised"}
    n_quantise : int
        Centres of the quantised final clip.
    n_sample : int
        Pixels the k-means and principal components are fitted on.
    n_components : int
        Principal components kept of the perceptual features.
    idw_power : float
        Exponent of the inverse-distance weights.
    ring_step : int
        The features sample every ``ring_step``-th theta_o ring of the sphere image (each
        weighing its group of rings); 1 uses all.
    max_iter : int
        IPOPT iteration limit of the coupled problem.
    """
    src = ctx.source
    n_pix = src.n_pixels
    if isinstance(n_clusters, bool) or not isinstance(n_clusters, (int, np.integer)) or n_clusters < 1:
        raise ValueError(f"n_clusters must be a positive integer, got {n_clusters!r}")
    if n_clusters > n_pix:
        raise ValueError(f"n_clusters = {n_clusters} exceeds the number of pixels ({src.height} x {src.width} = {n_pix})")
    if final_clip not in FINAL_CLIPS:
        raise ValueError(f"final_clip must be one of {FINAL_CLIPS}, got {final_clip!r}")
    if not np.isfinite(spatial_weight) or spatial_weight < 0:
        raise ValueError(f"spatial_weight must be finite and >= 0, got {spatial_weight!r}")
    if isinstance(n_quantise, bool) or not isinstance(n_quantise, (int, np.integer)) or n_quantise < 1:
        raise ValueError(f"n_quantise must be a positive integer, got {n_quantise!r}")
    if isinstance(n_components, bool) or not isinstance(n_components, (int, np.integer)) or n_components < 1:
        raise ValueError(f"n_components must be a positive integer, got {n_components!r}")
    rng = np.random.default_rng(ctx.seed)
    px = _Pixels(ctx, ring_step)
    metric = ctx.metric
    iters: dict[str, int] = {}

    # 1. features and k-means ------------------------------------------------------------
    with ctx.stage("features", 0.0, 0.25):
        sample = _sample(n_pix, max(int(n_sample), int(n_clusters)), rng)
        basis = fit_feature_basis(_perceptual32(metric, px.sample_images(sample)), px.ring_weights,
                                  n_components)
        dim = basis.components.shape[0] + 2
        feats = np.empty((n_pix, dim), dtype=np.float32)
        for row0, row1 in px.bands():
            a, b = row0 * src.width, row1 * src.width
            feats[a:b, :-2] = basis.transform(_perceptual32(metric, px.images(row0, row1)))
            feats[a:b, -2:] = pixel_coordinates(src.height, src.width, row0, row1, spatial_weight)
    with ctx.stage("k-means", 0.25, 0.35):
        centres, _, iters["kmeans"] = kmeans(feats[sample], int(n_clusters), seed=ctx.seed)
        labels, nearest = assign(feats, centres)
        # one eps for every pixel (the interpolation runs in chunks): 1e-3 of the mean squared
        # distance to the nearest centre, inverse_distance_weights' default over the whole image
        idw_eps = max(1e-3 * float(nearest.mean()), 1e-12)
        del nearest
        used = np.flatnonzero(np.bincount(labels, minlength=len(centres)))
        remap = np.full(len(centres), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        labels = remap[labels]
        centres = centres[used]
        sums = px.curve_sums(labels, len(centres))
        counts = np.bincount(labels, minlength=len(centres))
        # clusters of (nearly) the same BRDF are one region: k-means splits a uniform area
        # into spatial pieces when it has clusters to spare, and an edge of zero target
        # difference between two pieces would let the optimisation step between them (halo)
        vertex_of_centre = merge_similar((sums / counts[:, None]).reshape(-1, src.n_theta, 3), metric,
                                         float(merge_distance))
        k = int(vertex_of_centre.max()) + 1
        vlabels = vertex_of_centre[labels]
        counts = np.bincount(vlabels, minlength=k)
        vsums = np.zeros((k, sums.shape[1]))
        np.add.at(vsums, vertex_of_centre, sums)
        means = (vsums / counts[:, None]).reshape(k, src.n_theta, 3)
        edges = cluster_edges(vlabels.reshape(src.height, src.width))

    # 2. coupled optimisation over the clusters --------------------------------------------
    with ctx.stage("optimise", 0.35, 0.5):
        x0, _ = project_curves(ctx, means)
        problem = CoupledProblem(metric, ctx.ink_linear, metric.perceptual(means), edges, float(alpha))
        sol = solve_coupled(problem, x0, max_iter=max_iter)
        iters["ipopt"] = sol.iterations
        mapped_means = np.tensordot(sol.weights, ctx.inkset.curves, axes=(1, 0))
        delta = (mapped_means - means).reshape(k, -1)[vertex_of_centre]  # per centre

    # 3. inverse-distance interpolation of the displacements --------------------------------
    with ctx.stage("interpolate", 0.5, 0.6):
        idw = np.empty((n_pix, len(centres)), dtype=np.float32)
        chunk = 1 << 16
        for i in range(0, n_pix, chunk):
            idw[i:i + chunk] = inverse_distance_weights(squared_distances(feats[i:i + chunk], centres), idw_power,
                                                         idw_eps)

    # 4. final clip --------------------------------------------------------------------------
    mode = final_clip if final_clip != "auto" else ("exact" if n_pix <= EXACT_LIMIT else "quantised")
    with ctx.stage("final clip", 0.6, 1.0):
        if mode == "exact":
            pixel_weights, n_projected = _final_exact(ctx, px, idw, delta)
        else:
            pixel_weights, n_projected, iters["quantise"] = _final_quantised(
                ctx, px, idw, delta, feats, vlabels, rng, int(n_quantise), int(n_sample))
    del feats
    weights = pixel_weights.reshape(src.height, src.width, -1)
    return SvbrdfMapping(
        weights=weights, method="cluster", inkset=ctx.inkset, labels=vlabels.reshape(src.height, src.width),
        objective={"alpha": float(alpha), "vertex": sol.vertex_term, "edge": sol.edge_term, "total": sol.objective,
                   "start_vertex": sol.diagnostics["start_vertex_term"],
                   "start_edge": sol.diagnostics["start_edge_term"]},
        timings=dict(ctx.timings), iterations=iters,
        diagnostics={"n_clusters": k, "cluster_sizes": counts, "cluster_edges": edges, "cluster_means": means,
                     "cluster_weights": sol.weights,
                     "displacements": (mapped_means - means), "n_centres": len(centres),
                     "final_clip": mode, "n_projected": n_projected, "ipopt_status": sol.status,
                     "kept_start": sol.diagnostics["kept_start"], "n_free": sol.diagnostics["n_free"],
                     "feature_variance_kept": basis.explained},
    )


def _displaced_band(px: _Pixels, idw: NDArray, delta: NDArray, row0: int, row1: int) -> NDArray[np.float64]:
    """Clamped displaced curves (P, n_theta * 3) of rows ``row0:row1``."""
    src = px.src
    a, b = row0 * src.width, row1 * src.width
    # A new array, never in place: a band may be a view of the caller's own curves.
    curves = src.band(row0, row1).reshape(b - a, -1) + idw[a:b].astype(np.float64) @ delta
    return np.maximum(curves, 0.0, out=curves)


def _coefficients(px: _Pixels, idw: NDArray, a: int, b: int) -> NDArray[np.float32]:
    m = px.src.basis_curves.shape[0]
    return np.concatenate([px.src.weights.reshape(-1, m)[a:b].astype(np.float32), idw[a:b]], axis=1)


def _final_exact(ctx: MappingContext, px: _Pixels, idw: NDArray, delta: NDArray):
    src = px.src
    if src.has_basis:
        stacked = np.concatenate([src.basis_curves.reshape(len(src.basis_curves), -1), delta])
        coeffs = _coefficients(px, idw, 0, src.n_pixels)
        uniq, inverse = np.unique(coeffs, axis=0, return_inverse=True)
        curves = np.maximum(uniq.astype(np.float64) @ stacked, 0.0)
    else:
        rows = [_displaced_band(px, idw, delta, r0, r1) for r0, r1 in px.bands()]
        uniq, inverse = np.unique(np.concatenate(rows), axis=0, return_inverse=True)
        curves = uniq
    w, _ = project_curves(ctx, curves.reshape(-1, src.n_theta, 3))
    return w.astype(weights_dtype(src.n_pixels, ctx.n_composites))[inverse.ravel()], len(uniq)


def _final_quantised(ctx: MappingContext, px: _Pixels, idw: NDArray, delta: NDArray, feats: NDArray,
                     labels: NDArray[np.int64], rng: np.random.Generator, n_quantise: int, n_sample: int):
    """Quantise the pixels cluster by cluster and project the centres' displaced curves.

    As the paper does, the *input* svBRDF is quantised: k-means on the clustering features
    (perceptual features and weighted coordinates). The inverse-distance weights, hence the
    displacements, are functions of those same features, so pixels of one cell have nearly the
    same displaced curve, and no second pass over the pixels' images is needed. A cluster gets
    a share of ``n_quantise`` centres in proportion to its size, and its pixels search only its
    own centres: ~K times cheaper than one k-means over all pixels, and a cell never mixes
    pixels of two regions. Each centre's curve is the clamped mean of its members' displaced
    curves (for basis documents: of their coefficient rows)."""
    src = px.src
    n_pix = src.n_pixels
    qlabels = np.empty(n_pix, dtype=np.int64)
    order = np.argsort(labels, kind="stable")
    sizes = np.bincount(labels)
    share = np.maximum(1, np.round(n_quantise * sizes / n_pix).astype(np.int64))
    iterations = 0
    offset = 0
    start = 0
    per_cluster_sample = max(1, n_sample // max(len(sizes), 1))
    for c, size in enumerate(sizes):
        members = order[start:start + size]
        start += size
        if size == 0:
            continue
        pts = feats[members]
        sample = _sample(size, max(per_cluster_sample, int(share[c])), rng)
        k = int(min(share[c], len(sample)))
        centres, _, it = kmeans(pts[sample], k, seed=int(rng.integers(1 << 31)), max_iter=20)
        iterations = max(iterations, it)
        qlabels[members] = assign(pts, centres)[0] + offset
        offset += k
    del feats
    k = offset
    counts = np.bincount(qlabels, minlength=k)
    used = counts > 0
    if src.has_basis:
        m = src.basis_curves.shape[0]
        stacked = np.concatenate([src.basis_curves.reshape(m, -1), delta])
        coeffs = _coefficients(px, idw, 0, n_pix)
        csum = np.stack([np.bincount(qlabels, weights=coeffs[:, j], minlength=k) for j in range(coeffs.shape[1])],
                        axis=1)
        curves = np.maximum((csum[used] / counts[used, None]) @ stacked, 0.0)
    else:
        sums = np.zeros((k, src.n_theta * 3))
        for row0, row1 in px.bands():
            a, b = row0 * src.width, row1 * src.width
            band = _displaced_band(px, idw, delta, row0, row1)
            for j in range(band.shape[1]):
                sums[:, j] += np.bincount(qlabels[a:b], weights=band[:, j], minlength=k)
        curves = sums[used] / counts[used, None]
    w, _ = project_curves(ctx, curves.reshape(-1, src.n_theta, 3))
    full = np.zeros((k, ctx.n_composites))
    full[used] = w
    return full.astype(weights_dtype(n_pix, ctx.n_composites))[qlabels], int(used.sum()), iterations
