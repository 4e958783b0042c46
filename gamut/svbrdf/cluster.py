"""The cluster-based svBRDF mapping of Pereira and Rusinkiewicz (2012, section 5), after Lau,
Heidrich and Mantiuk (2011), at page scale.

1. **Fit on a sample** (global). Features (:mod:`gamut.svbrdf.features`: weighted CIELAB
   sphere images on every third theta_o ring, reduced by principal components, appended with
   the weighted pixel coordinates) of a seeded sample of ``n_sample`` pixels; k-means on it;
   within each cluster, k-means *quantisation cells* (``n_quantise`` in all, the paper's ~400,
   shared in proportion to the clusters' sample counts, at most a cluster's sample points).
2. **One pass over the bands** (per band, a pure function of the fitted
   :class:`ClusterModel` and the band's input): features, nearest cluster, nearest cell of
   that cluster, inverse-distance weights to the cluster centres
   (:mod:`gamut.svbrdf.interpolate`), and per cell the pixel count and the sums of the source
   rows (curves, or basis weights) and of the inverse-distance weights; cluster adjacency (4-
   neighbourhood, across band boundaries too). Only each pixel's cell (int32) is kept.
3. **Optimise** (global). The coupled problem of :mod:`gamut.svbrdf.coupled` with ``V`` = the
   clusters' mean BRDFs (clusters within ``merge_distance`` merged) and ``E`` = pairs of
   clusters that touch, warm-started from each mean's projection; by default the paper's sums
   of distances, area-weighted (see "Objective").
   Then the per-region guard (:mod:`gamut.svbrdf.guard`, the default): no region farther
   from its target than 1.06 times clipping's distance, nor its hue more than 3 farther, nor
   two touching regions closer than clipping put them.
4. **Final clip** (global, the paper's quantisation). Each cell's displaced mean curve,
   ``max(mean_c(y) + mean_c(u) @ Delta, 0)`` (``u`` the inverse-distance weights, ``Delta``
   the clusters' displacements ``W x_k - y_k``; the sums are linear, so the cell's mean of
   its pixels' displaced curves, clamped once), projected by the batched solver: a few
   hundred projections whatever the page size.
5. **Bands** (streamed, :class:`ClusterState`): each pixel's weights are its cell's.

``final_clip="exact"`` instead projects every distinct displaced pixel of each band as it is
streamed (the reference; ``"auto"`` is ``"quantised"`` at every size). For a basis document
every pixel's curve is ``b_p @ B``: the sums are over basis weights and no per-pixel curve is
formed. For a PBR document, features are computed once per distinct texel curve of a band
(:meth:`gamut.svbrdf.source.SvbrdfSource.band_distinct`) and cell sums through the (cell,
texel) counts.

Objective
---------
``objective="distance"`` (default) minimises the paper's sums of *distances*,
``sum_k c_k d(W x_k, y_k) + alpha sum_(u,v) c_uv d_diff(u, v)``
(:func:`gamut.svbrdf.coupled.solve_distance_sums`), with each vertex weighted by its pixels
(``c_k`` = its pixel count over the mean count) and each edge by the length of the two
clusters' common boundary (4-neighbour pixel pairs, over the mean length). ``"power"`` is
what this module did before: plain sums of ``d^p`` (p = 4), unweighted. That one moved the
demo's business card far from a faithful mapping (mean 1/f Delta E 10.5 against clipping's
1.9; 9.5 against 0.4 on the text lines), for two reasons, measured there:

- ``d^4`` has no slope at its minimum, so an in-gamut cluster has no stiffness: any pull of
  the edge term moves it, by the cube root of the pull. The pull came from the silver logo,
  whose clipped mean is 25 Delta E off (its normal-incidence highlight, L* 334 against the
  gamut's 201, 133 Delta E on that ring) and ``d_diff^4`` rewards any neighbour that copies
  part of that error: the paper (83 % of the card, 0.01 Delta E from the gamut) went 7.2
  Delta E darker at alpha 1, 9.7 at alpha 64, and still 1.4 at alpha 0.001. With distances,
  moving an in-gamut cluster costs about one unit per Delta E from the first Delta E on, so
  it moves only when its edges' pull exceeds that: the paper moves 0.07 Delta E at alpha 4.
- Plain sums weigh the page's paper (60,027 pixels) like a 797-pixel cluster of text edges,
  and the logo's boundary with it (about 220 pixel pairs) like a text outline of thousands.
  Area weighting alone does not help under ``d^4`` (9.4 Delta E: the cube root again), but it
  keeps the threshold of the distance sums at page scale (without it the paper moved 4.4
  Delta E at alpha 8; with it 0.07 at alpha 4, 0.2 at 16).

Neither the inverse-distance interpolation nor the quantised final clip was the cause: at
alpha 0 (the cluster means clipped, their displacements interpolated, the cells clipped) the
card's mean Delta E is 1.98 (clipping 1.92), 0.50 on the text lines (0.41). Nor is gold on
the text lines the cluster method's: clipping itself maps the glossy black 31 % to the dark
gold + cyan + magenta + finish composite and the gold foil to silver + yellow (12.1 Delta E;
the gold composite alone 15.3), so a faithful mapping has no gold ink in the gold title.

Conditioning
------------
The coupled solve used to be chaotic in its inputs: on ``gold_and_plastic(ppi=25)`` and
alps-reference (15 vertices, 89 edges, alpha 64), cluster means that agree to 1e-12 gave
cluster weights up to 0.30 apart and mapped means up to 25.7 Delta E apart, with objectives
8.46e9, 10.6e9 and 12.1e9 for three such perturbations. The cause was non-convergence, not
several minima: IPOPT with L-BFGS stopped at its 200-iteration limit far from the optimum, on
a path that the tiny perturbation changed. Converged, all three reach 3.26673e9, 39 % of what
the 200-iteration solve returned. Three settings kept it from converging: the objective was
divided by the start's *vertex* sum (6.0e7) while the edge term (64 x 2.9e8) dominated, so
IPOPT started at ~300 instead of ~1 and its tolerances meant little; the "acceptable" stop
(1e-3, 5 iterations) ended L-BFGS on plateaus; and L-BFGS itself needs 300-900 iterations on
these fourth powers of cube roots (mapped means still 0.06-0.3 Delta E apart when it stops).
Now (:data:`SOLVER_OPTIONS`): scaled by the whole start objective, the exact Hessian
(:func:`gamut.svbrdf.coupled.objective_hessian`, over the free weights only), ``tol`` 1e-8
with no looser stop: 35 Newton iterations, 2 s on a loaded machine instead of 9-12 s, and the
three perturbed problems give the same objective (3.26673e9) and mapped means within 1.4e-10
Delta E. The objective is the paper's, unchanged (no regulariser is needed); the document
and its curve array map within 0.0075 Delta E.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, sections 5-7.
.. [LHM11] C. Lau, W. Heidrich, R. Mantiuk, "Cluster-based color space optimizations",
   ICCV 2011.
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from gamut.colour import XYZN_D50_FROM_LINEAR_SRGB, lab_from_xyzn

from gamut.symbolic import precolour_images

from .base import MappingContext, MappingStream, SvbrdfMapping, project_curves, weights_dtype
from .coupled import DIFFERENCES, CoupledProblem, solve_coupled, solve_distance_sums
from .features import FeatureBasis, assign, fit_feature_basis, kmeans, pixel_coordinates, squared_distances
from .guard import DEFAULT_HUE, DEFAULT_RATIO, check_guard, guard_edges, guard_vertices
from .interpolate import DEFAULT_POWER, inverse_distance_weights

__all__ = ["map_cluster", "stream_cluster", "ClusterModel", "ClusterState", "cluster_edges", "merge_similar",
           "FINAL_CLIPS", "OBJECTIVES", "SOLVER_OPTIONS", "cluster_boundaries",
           # the staged steps (a map/reduce over the bands, for a caller distributing the pass)
           "fit_cluster_model", "cluster_bands", "cluster_band_sums", "BandSums", "CellSums", "reduce_band_sums",
           "solve_cluster_cells", "ClusterSolution", "cluster_band_weights"]

FINAL_CLIPS = ("auto", "exact", "quantised")

#: The coupled objective over the clusters (module docstring, "Objective"): ``"distance"``,
#: the paper's sums of distances, each vertex weighted by its pixels and each edge by its
#: boundary; ``"power"``, plain sums of the distances to the metric's power (the earlier one).
OBJECTIVES = ("distance", "power")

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
    return cluster_boundaries(labels)[0]


def cluster_boundaries(labels: NDArray[np.int64], across: bool = True,
                       along: bool = True) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """:func:`cluster_edges` and, for each pair, how many 4-neighbour pixel pairs join the two
    clusters in ``labels`` (the length of their common boundary, in pixel edges): pairs of
    horizontal neighbours (``along`` a row) and of vertical ones (``across`` rows). The seam
    between two bands is ``across`` only (each band counted its own rows' horizontal pairs)."""
    labels = np.asarray(labels, dtype=np.int64)
    if labels.size == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    k = int(labels.max()) + 1
    counts = np.zeros(k * k, dtype=np.int64)
    neighbours = ([(labels[:, :-1], labels[:, 1:])] if along else []) + ([(labels[:-1], labels[1:])] if across else [])
    for a, b in neighbours:
        lo, hi = np.minimum(a, b).ravel(), np.maximum(a, b).ravel()
        differ = lo != hi
        counts += np.bincount(lo[differ] * k + hi[differ], minlength=k * k)  # pair codes, sorted as np.unique
    codes = np.flatnonzero(counts)
    return np.stack([codes // k, codes % k], axis=1).astype(np.int64), counts[codes]


class _Pixels:
    """Per-band access to the source pixels as sphere images and features (pure functions of
    the band: no state is kept between bands)."""

    def __init__(self, ctx: MappingContext, ring_step: int = 3, rows: int | None = None) -> None:
        self.src = ctx.source
        self.metric = ctx.metric
        # a basis band: 2^17 pixels (with every weight row distinct, a band's images, features
        # and distances take a few hundred MiB, and up to two bands a thread are in flight:
        # 755 MiB peak for a 1024 x 1024 noise page); a curve band up to 256 MiB of float64
        # curves (a PBR reader holds only its distinct texels' curves)
        if self.src.has_basis:
            self.rows = max(1, min(self.src.height, (1 << 17) // max(self.src.width, 1)))
        else:
            self.rows = self.src.rows_per_band(256 << 20)
        if rows is not None:  # the caller's band height (ClusterModel.band_rows)
            self.rows = max(1, min(self.src.height, int(rows)))
        # features use every ring_step-th ring of the sphere image, each weighing its group
        s = self.metric.n_samples
        step = max(1, min(int(ring_step), s))
        self.rings = np.arange(step // 2, s, step)[: -(-s // step)]
        groups = np.minimum(np.arange(s) // step, len(self.rings) - 1)
        self.ring_weights = np.bincount(groups, weights=self.metric.sample_weights, minlength=len(self.rings))
        # The metric's image operator on the feature rings only, (C, n_theta, rings), float32:
        # features are float32, and the rings not used need not be rendered (3x fewer FLOPs).
        op = np.asarray(self.metric.operator)[:, self.rings]
        self._ring_op = np.ascontiguousarray(np.swapaxes(op, 1, 2), dtype=np.float32)
        if self.src.has_basis:
            m = self.src.basis_curves.shape[0]
            self.basis_images = self.ring_images(self.src.basis_curves).reshape(m, -1)

    def ring_images(self, curves: NDArray) -> NDArray[np.float32]:
        """Sphere images (P, rings, 3) of curves (P, n_theta, 3) on the feature rings, float32:
        ``metric.image(curves)[:, rings]`` by one float32 matrix product (signed curves allowed:
        images are linear)."""
        c = np.asarray(curves, dtype=np.float32)
        p = c.shape[0]
        op = self._ring_op
        if op.shape[0] == 1:
            rows = np.ascontiguousarray(np.swapaxes(c, 1, 2)).reshape(p * 3, -1)  # (3 P, n_theta)
            return np.swapaxes((rows @ op[0]).reshape(p, 3, -1), 1, 2)
        out = np.empty((p, op.shape[2], 3), dtype=np.float32)
        for ch in range(3):
            out[:, :, ch] = c[:, :, ch] @ op[ch]
        return out

    def bands(self):
        for row0 in range(0, self.src.height, self.rows):
            yield row0, min(row0 + self.rows, self.src.height)

    def band_input(self, row0: int, row1: int) -> tuple[NDArray, NDArray[np.int64]]:
        """The distinct source rows of rows ``row0:row1`` and each pixel's row in them:
        basis weights (D, M) or curves (D, n_theta, 3), and ``inverse`` (P,). Per-pixel work
        (sphere images, features, distances to the centres' perceptual parts) is done once per
        distinct row: most documents repeat them (PBR texels, flat basis regions)."""
        if self.src.has_basis:
            m = self.src.basis_curves.shape[0]
            w = np.ascontiguousarray(self.src.weights[row0:row1].reshape(-1, m))
            return _distinct_rows(w)
        return self.src.band_distinct(row0, row1)

    def perceptual(self, rows: NDArray) -> NDArray[np.float32]:
        """Feature-ring perceptual images (D, rings, 3) of distinct source rows."""
        if self.src.has_basis:
            img = (rows.astype(np.float32) @ self.basis_images).reshape(len(rows), len(self.rings), 3)
            return _perceptual32(self.metric, img)
        return _perceptual32(self.metric, self.ring_images(rows))

    def sample_perceptual(self, flat: NDArray[np.int64]) -> NDArray[np.float32]:
        """Feature-ring perceptual images of the pixels ``flat`` (sorted row-major indices)."""
        width = self.src.width
        if self.src.has_basis:
            m = self.basis_images.shape[0]
            return self.perceptual(self.src.weights.reshape(-1, m)[flat])
        out = []
        rows = flat // width
        for row0, row1 in self.bands():
            sel = flat[(rows >= row0) & (rows < row1)]
            if len(sel):
                curves, inverse = self.src.band_distinct(row0, row1)
                idx = inverse[sel - row0 * width]
                out.append(_perceptual32(self.metric, self.ring_images(curves[idx])))
        return np.concatenate(out)


def _distinct_rows(rows: NDArray) -> tuple[NDArray, NDArray[np.int64]]:
    """Distinct rows (D, ...) of a C-contiguous (P, ...) array and each row's index in them;
    the identity when most rows are distinct (the gather would only add a copy)."""
    n = len(rows)
    flat = rows.reshape(n, -1)
    voids = flat.view(np.dtype((np.void, flat.dtype.itemsize * flat.shape[1]))).ravel()
    _, first, inverse = np.unique(voids, return_index=True, return_inverse=True)
    if 2 * len(first) > n:
        return rows, np.arange(n, dtype=np.int64)
    return rows[first], inverse.ravel().astype(np.int64)


def _sample(n: int, n_sample: int, rng: np.random.Generator) -> NDArray[np.int64]:
    if n <= n_sample:
        return np.arange(n, dtype=np.int64)
    return np.sort(rng.choice(n, size=n_sample, replace=False)).astype(np.int64)


@dataclass
class ClusterModel:
    """The fitted per-cluster state the band stages need (pure inputs: with a band's input,
    everything a band stage computes follows from it).

    Attributes
    ----------
    basis : FeatureBasis
        Principal components of the perceptual features.
    spatial_weight : float
    height, width : int
        Of the image (pixel coordinates are relative to its long side).
    centres : ndarray (K, d)
        k-means centres in feature space.
    cell_centres : list of ndarray
        Quantisation centres of each cluster (``Q_k``, d), numbered ``cell_offset[k] +
        j``.
    cell_offset : ndarray (K + 1,)
    idw_power, idw_eps : float
        Of :func:`gamut.svbrdf.interpolate.inverse_distance_weights`.
    ring_step : int
        The features' ring step (:func:`stream_cluster`).
    band_rows : int or None
        Rows of the pass's bands (None: a memory budget; :func:`cluster_bands`).
    iterations : dict
        Iterations of the fit (``kmeans``, ``quantise``).
    """

    basis: FeatureBasis
    spatial_weight: float
    height: int
    width: int
    centres: NDArray[np.float32]
    cell_centres: list
    cell_offset: NDArray[np.int64]
    idw_power: float
    idw_eps: float
    ring_step: int = 3
    band_rows: int | None = None
    iterations: dict = field(default_factory=dict)

    @property
    def n_cells(self) -> int:
        return int(self.cell_offset[-1])

    def coordinates(self, row0: int, row1: int) -> NDArray[np.float32]:
        return pixel_coordinates(self.height, self.width, row0, row1, self.spatial_weight)

    def features(self, perceptual: NDArray[np.float32]) -> NDArray[np.float32]:
        """Perceptual part (D, d) of the clustering features of distinct perceptual images."""
        return self.basis.transform(perceptual)

    @staticmethod
    def _distances(fd: NDArray, inverse: NDArray, coords: NDArray, centres: NDArray) -> NDArray[np.float32]:
        """Squared feature distances (P, C) of pixels to centres (C, d + 2): the perceptual
        part once per distinct row, gathered, plus the coordinate part per pixel."""
        d2 = squared_distances(fd, centres[:, :-2])
        if len(fd) != len(inverse) or np.any(inverse != np.arange(len(inverse))):
            d2 = d2[inverse]
        for j in (-2, -1):
            d2 += (coords[:, j, None] - centres[None, :, j]) ** 2
        return d2

    def centre_distances(self, fd: NDArray, inverse: NDArray, coords: NDArray) -> NDArray[np.float32]:
        """Squared feature distances (P, K) of the band's pixels to the cluster centres."""
        return self._distances(fd, inverse, coords, self.centres)

    def cells(self, fd: NDArray, inverse: NDArray, coords: NDArray, labels: NDArray[np.int64]) -> NDArray[np.int64]:
        """Quantisation cell of each pixel: the nearest centre of its own cluster's."""
        cells = np.empty(len(labels), dtype=np.int64)
        order = np.argsort(labels, kind="stable")
        bounds = np.searchsorted(labels[order], np.arange(len(self.centres) + 1))
        for c in range(len(self.centres)):
            members = order[bounds[c]:bounds[c + 1]]
            if len(members) == 0:
                continue
            cen = self.cell_centres[c]
            if len(fd) <= len(members):  # few distinct rows: their distances once, gathered
                d2 = self._distances(fd, inverse[members], coords[members], cen)
            else:
                idx = inverse[members]
                d2 = self._distances(fd[idx], np.arange(len(idx)), coords[members], cen)
            cells[members] = np.argmin(d2, axis=1) + self.cell_offset[c]
        return cells

    def idw(self, d2: NDArray[np.float32]) -> NDArray[np.float32]:
        """Inverse-distance weights (P, K) from the squared distances to the cluster centres."""
        return inverse_distance_weights(d2, self.idw_power, self.idw_eps)


@dataclass
class BandSums:
    """What one band of the pass contributes to the global state (:func:`cluster_band_sums`;
    summed over the bands in order by :class:`CellSums`).

    ``cells`` is the band's per-pixel output (its pixels' cells, row-major, int32); the rest
    are the band's partial sums. :meth:`sums_only` drops the cells, for a reduction that
    runs elsewhere than the band's final output.
    """

    row0: int
    row1: int
    cells: NDArray[np.int32] | None  # (P,) cell of each pixel
    cell_count: NDArray[np.int64]  # (Q,)
    cell_source: NDArray[np.float64]  # (Q, M) basis weights or (Q, n_theta * 3) curves
    cell_idw: NDArray[np.float64]  # (Q, K)
    edges: NDArray[np.int64]  # cluster pairs touching inside the band
    first_row: NDArray[np.int64]  # cluster labels of the band's first and last rows
    last_row: NDArray[np.int64]

    #: with :meth:`sums_only`: the cells the band has pixels in (``cell_source`` and
    #: ``cell_idw`` then hold only their rows; the other rows are exact zeros)
    present: NDArray[np.int64] | None = None
    #: the boundary length (4-neighbour pixel pairs) of each of ``edges`` inside the band
    edge_lengths: NDArray[np.int64] | None = None

    def sums_only(self) -> "BandSums":
        """This band without its per-pixel cells, its sums kept for the cells it has pixels
        in (what a reduction elsewhere needs: a band covers a few of the page's cells)."""
        present = np.flatnonzero(self.cell_count)
        return dataclasses.replace(self, cells=None, cell_source=self.cell_source[present],
                                   cell_idw=self.cell_idw[present], present=present)

    def dense(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(cell_source, cell_idw)`` over every cell (the rows :meth:`sums_only` dropped
        are zeros, as the band's own sums have them: +0.0, so the fold is unchanged)."""
        if self.present is None:
            return self.cell_source, self.cell_idw
        q = len(self.cell_count)
        source = np.zeros((q,) + self.cell_source.shape[1:])
        idw = np.zeros((q,) + self.cell_idw.shape[1:])
        source[self.present] = self.cell_source
        idw[self.present] = self.cell_idw
        return source, idw


@dataclass
class CellSums:
    """The pass's sums over the bands: per cell the pixel count, the sums of the source rows
    and of the inverse-distance weights, and the cluster pairs that touch.

    Built by :meth:`add` of every band's :class:`BandSums` from the top, in band order: the
    float sums are a left fold in that fixed order (``((b0 + b1) + b2) + ...``), so however
    the bands were computed (threads, processes, a cluster), the same bands give bitwise the
    same sums. A band out of order is refused.
    """

    count: NDArray[np.int64]  # (Q,)
    source: NDArray[np.float64] | None  # (Q, M) or (Q, n_theta * 3); None before the first band
    idw: NDArray[np.float64]  # (Q, K)
    edge_parts: list = field(default_factory=list)
    last_row: NDArray[np.int64] | None = None
    rows: int = 0  # rows summed so far
    edge_length_parts: list = field(default_factory=list)

    @classmethod
    def empty(cls, model: ClusterModel) -> "CellSums":
        return cls(np.zeros(model.n_cells, dtype=np.int64), None, np.zeros((model.n_cells, len(model.centres))))

    def add(self, part: BandSums) -> None:
        """Add the next band's sums (its ``row0`` must be where the last band ended)."""
        if part.row0 != self.rows:
            raise ValueError(f"band rows {part.row0}:{part.row1} added after rows 0:{self.rows}: the bands "
                             "are summed in order")
        cell_source, cell_idw = part.dense()
        self.count += part.cell_count
        self.source = cell_source if self.source is None else self.source + cell_source
        self.idw += cell_idw
        self.edge_parts.append(part.edges)
        self.edge_length_parts.append(part.edge_lengths if part.edge_lengths is not None
                                      else np.ones(len(part.edges), dtype=np.int64))
        if self.last_row is not None:
            pairs, lengths = cluster_boundaries(np.stack([self.last_row, part.first_row]), along=False)
            self.edge_parts.append(pairs)
            self.edge_length_parts.append(lengths)
        self.last_row = part.last_row
        self.rows = part.row1

    @property
    def pairs(self) -> NDArray[np.int64]:
        """Cluster pairs (E, 2) that touch somewhere (with repeats)."""
        return np.concatenate(self.edge_parts) if self.edge_parts else np.zeros((0, 2), np.int64)

    @property
    def pair_lengths(self) -> NDArray[np.int64]:
        """The boundary length (4-neighbour pixel pairs) of each of :attr:`pairs`."""
        return np.concatenate(self.edge_length_parts) if self.edge_length_parts else np.zeros(0, np.int64)


def reduce_band_sums(model: ClusterModel, parts) -> CellSums:
    """The :class:`CellSums` of ``parts``, every band's :class:`BandSums` in band order from
    the top (the reduce of the pass; bitwise what :func:`stream_cluster` sums)."""
    sums = CellSums.empty(model)
    for part in parts:
        sums.add(part)
    if sums.rows != model.height:
        raise ValueError(f"the bands summed cover rows 0:{sums.rows} of {model.height}")
    return sums


def _one_hot(rows: NDArray[np.int64], cols: NDArray[np.int64], shape: tuple[int, int]) -> sparse.csr_matrix:
    """Counts matrix: entry (r, c) = how many pixels have row r and column c."""
    return sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=shape)


def _band_sums(model: ClusterModel, px: _Pixels, ctx: MappingContext, row0: int, row1: int) -> BandSums:
    """Features, assignment, quantisation cell and inverse-distance weights of one band, and
    its sums per cell (a pure function of the model and the band's input)."""
    with ctx.timed("features"):
        rows, inverse = px.band_input(row0, row1)
        fd = model.features(px.perceptual(rows))
        coords = model.coordinates(row0, row1)
    with ctx.timed("k-means"):
        d2 = model.centre_distances(fd, inverse, coords)
        labels = np.argmin(d2, axis=1)
        cells = model.cells(fd, inverse, coords, labels)
    with ctx.timed("interpolate"):
        idw = model.idw(d2)
    del d2, fd
    with ctx.timed("k-means"):
        q = model.n_cells
        n = len(cells)
        count = np.bincount(cells, minlength=q)
        source = _one_hot(cells, inverse, (q, len(rows))) @ rows.reshape(len(rows), -1)
        cell_idw = _one_hot(cells, np.arange(n), (q, n)) @ idw.astype(np.float64)
        grid = labels.reshape(row1 - row0, px.src.width)
        edges, lengths = cluster_boundaries(grid)
    return BandSums(row0, row1, cells.astype(np.int32), count, np.asarray(source), np.asarray(cell_idw), edges,
                    grid[0].copy(), grid[-1].copy(), edge_lengths=lengths)


#: Threads of the pass over the bands (numpy releases the GIL in its loops and products).
BAND_THREADS = max(1, min(2, os.cpu_count() or 1))


def _band_passes(model: ClusterModel, px: _Pixels, ctx: MappingContext):
    """:func:`_band_sums` of every band, in order, on :data:`BAND_THREADS` threads with at most
    two bands per thread in flight (the sums are then added in band order: deterministic)."""
    bands = list(px.bands())
    if BAND_THREADS == 1 or len(bands) == 1:
        for row0, row1 in bands:
            yield _band_sums(model, px, ctx, row0, row1)
        return
    pool = ThreadPoolExecutor(BAND_THREADS, thread_name_prefix="svbrdf-band")
    try:
        pending: deque = deque()
        todo = iter(bands)
        for row0, row1 in todo:
            pending.append(pool.submit(_band_sums, model, px, ctx, row0, row1))
            if len(pending) >= 2 * BAND_THREADS:
                break
        while pending:
            part = pending.popleft().result()
            nxt = next(todo, None)
            if nxt is not None:
                pending.append(pool.submit(_band_sums, model, px, ctx, *nxt))
            yield part
    finally:
        # a cancellation (an exception from a progress report) must not wait for the rest
        pool.shutdown(wait=True, cancel_futures=True)


@dataclass
class ClusterState:
    """The global state of a cluster mapping after the coupled optimisation: the model, each
    cell's ink weights, each pixel's cell (int32, 4 bytes a pixel) and each cell's vertex.

    :meth:`band` is what the streamed output of :func:`stream_cluster` computes per band: a
    pure function of this state and the band rows (``final_clip="exact"`` also reads the
    band's input).
    """

    model: ClusterModel
    cell_weights: NDArray  # (Q, N) in the result dtype
    cell_vertex: NDArray[np.int64]  # (Q,)
    pixel_cells: NDArray[np.int32]  # (H * W,)
    dtype: Any
    exact: Any = None  # (px, ctx, displacement rows per centre, guard, hue_guard) for final_clip="exact"
    #: where the exact clip counts the curves it projects (the stream's diagnostics)
    counters: dict = field(default_factory=dict)

    def band(self, row0: int, row1: int) -> tuple[NDArray, NDArray[np.int64]]:
        width = self.model.width
        cells = self.pixel_cells[row0 * width: row1 * width]
        labels = self.cell_vertex[cells].reshape(row1 - row0, width)
        if self.exact is None:
            weights = self.cell_weights[cells]
        else:
            weights = _exact_band(self, row0, row1)
        return weights.reshape(row1 - row0, width, -1), labels


def _exact_band(state: ClusterState, row0: int, row1: int) -> NDArray:
    """Every distinct displaced pixel of the band projected (``final_clip="exact"``), each
    guarded against its own clipping as the quantised clip guards each cell."""
    px, ctx, delta, guard, hue_guard = state.exact
    model = state.model
    with ctx.timed("final clip"):
        rows, inverse = px.band_input(row0, row1)
        idw = model.idw(model.centre_distances(model.features(px.perceptual(rows)), inverse,
                                               model.coordinates(row0, row1)))
        if px.src.has_basis:
            m = rows.shape[1]
            coeffs = np.concatenate([rows[inverse].astype(np.float32), idw], axis=1)
            uniq, inv = np.unique(coeffs, axis=0, return_inverse=True)
            stacked = np.concatenate([px.src.basis_curves.reshape(m, -1), delta])
            curves = np.maximum(uniq.astype(np.float64) @ stacked, 0.0)
            source = uniq[:, :m].astype(np.float64) @ stacked[:m]
        else:
            flat = rows.reshape(len(rows), -1)[inverse]
            displaced = flat + idw.astype(np.float64) @ delta
            curves, first, inv = np.unique(np.maximum(displaced, 0.0), axis=0, return_index=True,
                                           return_inverse=True)
            source = flat[first]
        shape = (-1, px.src.n_theta, 3)
        w, _ = project_curves(ctx, curves.reshape(shape))
        n = len(curves)
        if guard is not None or hue_guard is not None:
            w_clip, _ = project_curves(ctx, source.reshape(shape))
            w, _ = guard_vertices(ctx.metric, ctx.inkset.curves, source.reshape(shape), w_clip, w, ratio=guard,
                                  hue=hue_guard)
        state.counters["n_projected"] = state.counters.get("n_projected", 0) + n
        return w.astype(state.dtype)[inv.ravel()]


#: IPOPT settings of the cluster method's coupled solve (see "Conditioning" in the module
#: docstring): the objective scaled by the start's whole value, the exact Hessian, converged
#: to ``tol`` (no early "acceptable" stop).
SOLVER_OPTIONS = {"tol": 1e-8, "acceptable_tol": 1e-8, "scale": "total", "hessian": "exact"}


def stream_cluster(ctx: MappingContext, n_clusters: int = 16, alpha: float = 4.0,
                   spatial_weight: float = 10.0, merge_distance: float = 1.0, final_clip: str = "auto",
                   n_quantise: int = 400, n_sample: int = 16384, n_components: int = 24,
                   idw_power: float = DEFAULT_POWER, ring_step: int = 3, max_iter: int = 500,
                   difference: str = "perceptual", band_rows: int | None = None,
                   objective: str = "distance", guard: float | None = DEFAULT_RATIO,
                   hue_guard: float | None = DEFAULT_HUE) -> MappingStream:
    """Cluster-based mapping (see the module docstring), its per-pixel output as a stream.

    The global steps (features, k-means, the pass that assigns every pixel and sums each
    cell, the coupled optimisation, the projection of the cells) run before this returns;
    the returned :class:`MappingStream` makes each band's weights when asked for them.

    Parameters
    ----------
    ctx : MappingContext
    n_clusters : int
        k-means clusters (the paper used 10 to 25), at most the number of pixels.
    alpha : float
        Weight of the difference term between adjacent clusters, >= 0 (see
        :mod:`gamut.svbrdf.coupled` for its scale). The default 4 keeps an in-gamut page in
        place (the card: paper 0.07 Delta E off); the figures use 16 to 1024
        (:data:`gamut.figures.FIGURE9_PARAMS`, :data:`gamut.figures.CLUSTER_PARAMS`).
    spatial_weight : float
        Weight of the pixel coordinates in the features, >= 0 (see
        :mod:`gamut.svbrdf.features`).
    merge_distance : float
        Clusters whose mean BRDFs are closer than this (metric distance, Delta E) are one
        vertex of the optimisation (see :func:`merge_similar`); 0 disables merging.
    final_clip : {"auto", "quantised", "exact"}
        ``"auto"`` is ``"quantised"`` at every size; ``"exact"`` projects every distinct
        displaced pixel, band by band (the reference; slow).
    n_quantise : int
        Quantisation cells of the final clip (at least one per cluster).
    n_sample : int
        Pixels the principal components, the k-means and the quantisation are fitted on.
    n_components : int
        Principal components kept of the perceptual features.
    idw_power : float
        Exponent of the inverse-distance weights.
    ring_step : int
        The features sample every ``ring_step``-th theta_o ring of the sphere image (each
        weighing its group of rings); 1 uses all.
    max_iter : int
        IPOPT iteration limit of the coupled problem.
    difference : {"perceptual", "reflectance"}
        What the difference term compares (:data:`gamut.svbrdf.coupled.DIFFERENCES`): the
        clusters' CIELAB images' differences, or the paper's ``d(W x_u - W x_v, y_u - y_v)``,
        the metric of the BRDF differences. The reflectance one keeps far more of a difference
        the gamut has no matching direction for (figures 10, 13), and nothing of one it can only
        answer with the opposite sign (figure 9's edge); docs/svbrdf-mapping.md.
    band_rows : int, optional
        Rows of the pass's bands (default: as many as a memory budget allows, 2^17 pixels of
        a basis document). The float sums over the bands are a fixed left fold in band order,
        so a band height gives one result wherever its bands are computed; another band
        height rounds the sums differently (the mapped curves then differ by ~1e-4 Delta E).
    objective : {"distance", "power"}
        :data:`OBJECTIVES`: the paper's area-weighted sums of distances (default), or the
        plain sums of their p-th powers (see "Objective" in the module docstring).
    guard, hue_guard : float or None
        The per-region guard after the solve (:mod:`gamut.svbrdf.guard`): a region's distance
        at most ``guard`` times its clipping distance, its a*, b* under the point light and the
        1/f environment at most ``hue_guard`` farther from the target's than clipping's, and
        touching regions no closer than clipping put them; applied to the clusters and again
        to the quantisation cells. None (or infinity) for both: the paper's objective alone.

    The staged functions (:func:`fit_cluster_model`, :func:`cluster_bands`,
    :func:`cluster_band_sums`, :func:`reduce_band_sums`, :func:`solve_cluster_cells`,
    :func:`cluster_band_weights`) are this function's steps, for a caller that runs the
    band pass as tasks elsewhere.
    """
    if difference not in DIFFERENCES:
        raise ValueError(f"difference must be one of {DIFFERENCES}, got {difference!r}")
    if final_clip not in FINAL_CLIPS:
        raise ValueError(f"final_clip must be one of {FINAL_CLIPS}, got {final_clip!r}")
    src = ctx.source
    # 1. features, k-means and quantisation cells, fitted on a sample
    model = fit_cluster_model(ctx, n_clusters=n_clusters, spatial_weight=spatial_weight, n_quantise=n_quantise,
                              n_sample=n_sample, n_components=n_components, idw_power=idw_power,
                              ring_step=ring_step, band_rows=band_rows)
    px = _Pixels(ctx, model.ring_step, model.band_rows)

    # 2. one pass over the bands: assignment, cells, inverse-distance weights, sums
    pixel_cells = np.empty(src.n_pixels, dtype=np.int32)
    sums = CellSums.empty(model)
    for part in _band_passes(model, px, ctx):
        pixel_cells[part.row0 * src.width: part.row1 * src.width] = part.cells
        sums.add(part)
        frac = 0.1 + 0.5 * part.row1 / src.height
        for name in ("features", "k-means", "interpolate"):
            ctx.report(name, frac)

    # 3. and 4. the coupled optimisation, then each cell's displaced mean projected
    sol = solve_cluster_cells(ctx, model, sums, alpha=alpha, merge_distance=merge_distance,
                              final_clip=final_clip, max_iter=max_iter, difference=difference, objective=objective,
                              guard=guard, hue_guard=hue_guard)
    exact = (px, ctx, sol.delta, *check_guard(guard, hue_guard)) if sol.final_clip == "exact" else None
    state = ClusterState(model, sol.cell_weights, sol.cell_vertex, pixel_cells, sol.dtype, exact=exact)
    stream = MappingStream(
        shape=(src.height, src.width), method="cluster", inkset=ctx.inkset, dtype=sol.dtype, band_fn=state.band,
        ctx=ctx, progress_start=0.9, objective=sol.objective, timings=ctx.timings,
        iterations={**model.iterations, **sol.iterations}, diagnostics=sol.diagnostics)
    state.counters = stream.diagnostics
    return stream


def fit_cluster_model(ctx: MappingContext, n_clusters: int = 16, spatial_weight: float = 10.0,
                      n_quantise: int = 400, n_sample: int = 16384, n_components: int = 24,
                      idw_power: float = DEFAULT_POWER, ring_step: int = 3,
                      band_rows: int | None = None) -> ClusterModel:
    """Step 1 of :func:`stream_cluster` (global): principal components of the features,
    k-means and the quantisation cells, fitted on a seeded sample of ``n_sample`` pixels.

    The first of the staged functions by which a caller may run the cluster method's band
    pass elsewhere (a process pool, a cluster): ``model = fit_cluster_model(ctx, ...)``;
    for each of :func:`cluster_bands` ``(row0, row1)``, ``part = cluster_band_sums(ctx,
    model, row0, row1)`` anywhere; ``sums = reduce_band_sums(model, parts)`` in band order;
    ``sol = solve_cluster_cells(ctx, model, sums, ...)``; then each band's weights are
    :func:`cluster_band_weights` of ``sol`` and the band's ``part.cells``. The result is
    bitwise :func:`stream_cluster`'s (same ``ctx`` inputs and seed, same parameters).
    Parameters as :func:`stream_cluster`'s.
    """
    src = ctx.source
    n_pix = src.n_pixels
    if isinstance(n_clusters, bool) or not isinstance(n_clusters, (int, np.integer)) or n_clusters < 1:
        raise ValueError(f"n_clusters must be a positive integer, got {n_clusters!r}")
    if n_clusters > n_pix:
        raise ValueError(f"n_clusters = {n_clusters} exceeds the number of pixels ({src.height} x {src.width} = {n_pix})")
    if not np.isfinite(spatial_weight) or spatial_weight < 0:
        raise ValueError(f"spatial_weight must be finite and >= 0, got {spatial_weight!r}")
    if isinstance(n_quantise, bool) or not isinstance(n_quantise, (int, np.integer)) or n_quantise < 1:
        raise ValueError(f"n_quantise must be a positive integer, got {n_quantise!r}")
    if isinstance(n_components, bool) or not isinstance(n_components, (int, np.integer)) or n_components < 1:
        raise ValueError(f"n_components must be a positive integer, got {n_components!r}")
    if band_rows is not None and (isinstance(band_rows, bool) or not isinstance(band_rows, (int, np.integer))
                                  or band_rows < 1):
        raise ValueError(f"band_rows must be a positive integer or None, got {band_rows!r}")
    rng = np.random.default_rng(ctx.seed)
    px = _Pixels(ctx, ring_step, band_rows)
    iters: dict[str, int] = {}
    # 1. features, k-means and quantisation cells, fitted on a sample ------------------------
    with ctx.stage("features", 0.0, 0.05):
        sample = _sample(n_pix, max(int(n_sample), int(n_clusters)), rng)
        sample_perc = px.sample_perceptual(sample)
        basis = fit_feature_basis(sample_perc, px.ring_weights, n_components)
        sample_feats = np.empty((len(sample), basis.components.shape[0] + 2), dtype=np.float32)
        sample_feats[:, :-2] = basis.transform(sample_perc)
        # pixel_coordinates of the sampled pixels
        scale = np.float32(spatial_weight / max(src.height, src.width))
        sample_feats[:, -2] = ((sample // src.width).astype(np.float32) + 0.5) * scale
        sample_feats[:, -1] = ((sample % src.width).astype(np.float32) + 0.5) * scale
        del sample_perc
    with ctx.stage("k-means", 0.05, 0.1):
        centres, _, iters["kmeans"] = kmeans(sample_feats, int(n_clusters), seed=ctx.seed)
        centres = centres.astype(np.float32)
        slabels, nearest = assign(sample_feats, centres)
        # one eps for every pixel: 1e-3 of the sample's mean squared distance to its nearest
        # centre (inverse_distance_weights' default, estimated on the sample)
        idw_eps = max(1e-3 * float(nearest.mean()), 1e-12)
        cell_centres, offset, iters["quantise"] = _fit_cells(sample_feats, slabels, len(centres), int(n_quantise),
                                                              rng)
        model = ClusterModel(basis, float(spatial_weight), src.height, src.width, centres, cell_centres, offset,
                             float(idw_power), idw_eps, ring_step=int(ring_step),
                             band_rows=None if band_rows is None else int(band_rows), iterations=iters)
        del sample_feats
    return model


def cluster_bands(ctx: MappingContext, model: ClusterModel) -> list[tuple[int, int]]:
    """The bands ``(row0, row1)`` of the pass, from the top (``model.band_rows`` rows, or as
    many as a memory budget allows); the partition :func:`stream_cluster` sums over."""
    return list(_Pixels(ctx, model.ring_step, model.band_rows).bands())


def cluster_band_sums(ctx: MappingContext, model: ClusterModel, row0: int, row1: int) -> BandSums:
    """The pass over one band (step 2 of :func:`stream_cluster`, a map over the bands):
    features, nearest cluster and cell, inverse-distance weights, the band's per-cell sums
    and each pixel's cell (int32). A pure function of the model and the band's input; the
    rows must be one of :func:`cluster_bands` for the sums to be :func:`stream_cluster`'s."""
    return _band_sums(model, _Pixels(ctx, model.ring_step, model.band_rows), ctx, int(row0), int(row1))


@dataclass
class ClusterSolution:
    """Steps 3 and 4 of :func:`stream_cluster` done (:func:`solve_cluster_cells`): each
    cell's ink weights and vertex, the clusters' displacements, and the stream's objective,
    iterations and diagnostics.

    Attributes
    ----------
    cell_weights : ndarray (Q, N)
        In ``dtype``; zero for empty cells (and all of them with ``final_clip="exact"``).
    cell_vertex : ndarray (Q,) of int64
        The optimisation vertex of each cell (the band labels).
    delta : ndarray (K, n_theta * 3)
        Each centre's displacement ``W x_k - y_k`` (the exact clip's input).
    dtype : numpy dtype
        Of the weights (:func:`gamut.svbrdf.base.weights_dtype` of the whole image).
    final_clip : {"quantised", "exact"}
    objective, iterations, diagnostics : dict
    """

    cell_weights: NDArray
    cell_vertex: NDArray[np.int64]
    delta: NDArray[np.float64]
    dtype: Any
    final_clip: str
    objective: dict
    iterations: dict
    diagnostics: dict


def cluster_band_weights(solution: ClusterSolution, cells: NDArray, width: int) -> tuple[NDArray, NDArray[np.int64]]:
    """A band's output (step 5 of :func:`stream_cluster`): its weights (rows, W, N), each
    pixel its cell's, and its vertex labels (rows, W), from the band's ``cells`` (row-major,
    :attr:`BandSums.cells`). Only for ``final_clip="quantised"`` (the exact clip re-reads
    the band)."""
    if solution.final_clip != "quantised":
        raise ValueError("cluster_band_weights needs final_clip='quantised'; the exact clip maps a band from its input")
    cells = np.asarray(cells)
    rows = len(cells) // int(width)
    return (solution.cell_weights[cells].reshape(rows, int(width), -1),
            solution.cell_vertex[cells].reshape(rows, int(width)))


def solve_cluster_cells(ctx: MappingContext, model: ClusterModel, sums: CellSums, alpha: float = 4.0,
                        merge_distance: float = 1.0, final_clip: str = "auto", max_iter: int = 500,
                        difference: str = "perceptual", objective: str = "distance",
                        guard: float | None = DEFAULT_RATIO, hue_guard: float | None = DEFAULT_HUE) -> ClusterSolution:
    """Steps 3 and 4 of :func:`stream_cluster` (global): the clusters (merged) as the
    vertices of the coupled problem, its solve, and each quantisation cell's displaced mean
    curve projected (``final_clip="quantised"``). Parameters as :func:`stream_cluster`'s;
    ``sums`` is :func:`reduce_band_sums` of the pass."""
    if difference not in DIFFERENCES:
        raise ValueError(f"difference must be one of {DIFFERENCES}, got {difference!r}")
    if final_clip not in FINAL_CLIPS:
        raise ValueError(f"final_clip must be one of {FINAL_CLIPS}, got {final_clip!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    guard, hue_guard = check_guard(guard, hue_guard)
    src = ctx.source
    n_pix = src.n_pixels
    metric = ctx.metric
    px = _Pixels(ctx, model.ring_step, model.band_rows)
    iters: dict[str, int] = {}
    mode = "exact" if final_clip == "exact" else "quantised"
    q = model.n_cells
    k0 = len(model.centres)
    offset = model.cell_offset
    cell_count, cell_source, cell_idw = sums.count, sums.source, sums.idw
    cell_cluster = np.repeat(np.arange(k0), np.diff(offset))
    # 3. clusters (merged) as the vertices of the coupled problem ---------------------------
    with ctx.stage("optimise", 0.6, 0.8):
        counts0 = np.bincount(cell_cluster, weights=cell_count, minlength=k0)
        sums0 = np.zeros((k0, cell_source.shape[1]))
        np.add.at(sums0, cell_cluster, cell_source)
        used = np.flatnonzero(counts0 > 0)
        remap = np.full(k0, -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        src_curves = _source_curves(px, sums0[used] / counts0[used, None])
        # clusters of (nearly) the same BRDF are one region: k-means splits a uniform area
        # into spatial pieces when it has clusters to spare, and an edge of zero target
        # difference between two pieces would let the optimisation step between them (halo)
        vertex_of_used = merge_similar(src_curves.reshape(-1, src.n_theta, 3), metric, float(merge_distance))
        k = int(vertex_of_used.max()) + 1
        vertex_of_centre = np.zeros(k0, dtype=np.int64)  # an empty cluster has no pixels: any vertex
        vertex_of_centre[used] = vertex_of_used
        counts = np.bincount(vertex_of_used, weights=counts0[used], minlength=k)
        vsums = np.zeros((k, src_curves.shape[1]))
        np.add.at(vsums, vertex_of_used, src_curves * counts0[used, None])
        means = (vsums / counts[:, None]).reshape(k, src.n_theta, 3)
        vpairs = vertex_of_centre[sums.pairs.reshape(-1, 2)]
        between = vpairs[:, 0] != vpairs[:, 1]
        vpairs, lengths = np.sort(vpairs[between], axis=1), sums.pair_lengths[between]
        if len(vpairs):
            edges, which = np.unique(vpairs, axis=0, return_inverse=True)
            edges = edges.astype(np.int64)
            boundary = np.bincount(which.ravel(), weights=lengths, minlength=len(edges))
        else:
            edges, boundary = np.zeros((0, 2), np.int64), np.zeros(0)
        x0, _ = project_curves(ctx, means)
        problem = CoupledProblem(metric, ctx.ink_linear, metric.perceptual(means), edges, float(alpha),
                                 difference=difference, target_linear=precolour_images(metric, means))
        if objective == "distance":  # each vertex weighs its pixels, each edge its boundary
            problem.vertex_weights = counts / counts.mean()
            problem.edge_weights = boundary / boundary.mean() if len(boundary) else boundary
            sol = solve_distance_sums(problem, x0, max_iter=max_iter, **SOLVER_OPTIONS)
        else:
            sol = solve_coupled(problem, x0, max_iter=max_iter, **SOLVER_OPTIONS)
        iters["ipopt"] = sol.iterations
        vertex_weights, kept_share = guard_vertices(metric, ctx.inkset.curves, means, x0, sol.weights,
                                                    ratio=guard, hue=hue_guard)
        if guard is not None or hue_guard is not None:
            vertex_weights, kept_share = guard_edges(metric, ctx.inkset.curves, means, x0, sol.weights, kept_share,
                                                     edges)
        mapped_means = np.tensordot(vertex_weights, ctx.inkset.curves, axes=(1, 0))
        delta = (mapped_means - means).reshape(k, -1)[vertex_of_centre]  # per centre

    # 4. final clip: each cell's displaced mean curve projected -----------------------------
    dtype = weights_dtype(n_pix, ctx.n_composites)
    with ctx.stage("final clip", 0.8, 0.9):
        nz = cell_count > 0
        cell_weights = np.zeros((q, ctx.n_composites), dtype=dtype)
        n_projected = 0
        cell_kept = np.ones(0)
        if mode == "quantised":
            mean_src = _source_curves(px, cell_source[nz] / cell_count[nz, None])
            curves = np.maximum(mean_src + (cell_idw[nz] / cell_count[nz, None]) @ delta, 0.0)
            w, _ = project_curves(ctx, curves.reshape(-1, src.n_theta, 3))
            n_projected = int(nz.sum())
            if guard is not None or hue_guard is not None:
                # the guard again on what is printed: each cell against its own mean clipped
                mean_src = mean_src.reshape(-1, src.n_theta, 3)
                w_clip, _ = project_curves(ctx, mean_src)
                w, cell_kept = guard_vertices(metric, ctx.inkset.curves, mean_src, w_clip, w, ratio=guard,
                                              hue=hue_guard)
            cell_weights[nz] = w
    terms = {"alpha": float(alpha), "vertex": sol.vertex_term, "edge": sol.edge_term, "total": sol.objective,
             "start_vertex": sol.diagnostics["start_vertex_term"], "start_edge": sol.diagnostics["start_edge_term"],
             "objective": objective}
    diagnostics = {"n_clusters": k, "cluster_sizes": counts.astype(np.int64), "cluster_edges": edges,
                   "cluster_means": means, "cluster_weights": vertex_weights, "solved_weights": sol.weights,
                   "guard_kept": kept_share, "cells_guarded": int(np.sum(cell_kept < 1)),
                   "n_guard_projected": len(cell_kept),  # the cells' own means clipped, for the guard
                   "displacements": (mapped_means - means), "n_centres": len(used),
                   "final_clip": mode, "n_projected": n_projected,
                   "n_cells": int(nz.sum()), "ipopt_status": sol.status,
                   "kept_start": sol.diagnostics["kept_start"], "n_free": sol.diagnostics["n_free"],
                   "feature_variance_kept": model.basis.explained}
    diagnostics["cluster_boundaries"] = boundary
    return ClusterSolution(cell_weights, vertex_of_centre[cell_cluster], delta, dtype, mode, terms, iters,
                           diagnostics)


def map_cluster(ctx: MappingContext, n_clusters: int = 16, alpha: float = 4.0,
                spatial_weight: float = 10.0, merge_distance: float = 1.0, final_clip: str = "auto",
                n_quantise: int = 400, n_sample: int = 16384, n_components: int = 24,
                idw_power: float = DEFAULT_POWER, ring_step: int = 3, max_iter: int = 500,
                difference: str = "perceptual", band_rows: int | None = None,
                objective: str = "distance", guard: float | None = DEFAULT_RATIO,
                hue_guard: float | None = DEFAULT_HUE) -> SvbrdfMapping:
    """:func:`stream_cluster` with every band collected into one :class:`SvbrdfMapping`."""
    stream = stream_cluster(ctx, n_clusters=n_clusters, alpha=alpha, spatial_weight=spatial_weight,
                            merge_distance=merge_distance, final_clip=final_clip, n_quantise=n_quantise,
                            n_sample=n_sample, n_components=n_components, idw_power=idw_power,
                            ring_step=ring_step, max_iter=max_iter, difference=difference, band_rows=band_rows,
                            objective=objective, guard=guard, hue_guard=hue_guard)
    return stream.collect()


def _source_curves(px: _Pixels, rows: NDArray[np.float64]) -> NDArray[np.float64]:
    """Curves (R, n_theta * 3) of mean source rows: basis weights or curves."""
    if px.src.has_basis:
        m = px.src.basis_curves.shape[0]
        return rows @ px.src.basis_curves.reshape(m, -1)
    return rows


def _fit_cells(feats: NDArray[np.float32], labels: NDArray[np.int64], k: int, n_quantise: int,
               rng: np.random.Generator) -> tuple[list, NDArray[np.int64], int]:
    """Quantisation centres of each cluster, fitted on the sample: a cluster gets a share of
    ``n_quantise`` in proportion to its share of the sample, at least one, at most its number
    of sample points (so a small image has a cell per distinct pixel)."""
    sizes = np.bincount(labels, minlength=k)
    n = max(len(labels), 1)
    share = np.maximum(1, np.round(n_quantise * sizes / n).astype(np.int64))
    order = np.argsort(labels, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    cell_centres = []
    iterations = 0
    for c in range(k):
        pts = feats[order[bounds[c]:bounds[c + 1]]]
        if len(pts) == 0:  # an empty cluster keeps one (unused) cell
            cell_centres.append(np.zeros((1, feats.shape[1]), np.float32))
            continue
        n_distinct = len(np.unique(pts, axis=0)) if len(pts) <= 4 * share[c] else len(pts)
        kc = int(min(share[c], n_distinct))
        centres, _, it = kmeans(pts, kc, seed=int(rng.integers(1 << 31)), max_iter=20)
        iterations = max(iterations, it)
        cell_centres.append(centres.astype(np.float32))
    offset = np.concatenate([[0], np.cumsum([len(c) for c in cell_centres])]).astype(np.int64)
    return cell_centres, offset, iterations
