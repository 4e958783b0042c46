"""What every svBRDF mapping method receives and returns."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gamut.project import Projector

from .source import SvbrdfSource

__all__ = ["MappingContext", "SvbrdfMapping", "MappingStream", "Progress", "weights_dtype", "project_curves",
           "PROJECT_MAX_ITER", "DEFAULT_BAND_ROWS"]

#: ``progress(stage, fraction)``: stage name and the fraction of the whole mapping done.
Progress = Callable[[str, float], None]


def weights_dtype(n_pixels: int, n_composites: int) -> type:
    """float64 for small results, float32 above 4 M weights (a 1024 x 1024 page of 57 inks is
    then 228 MiB instead of 456 MiB); rows are convex to float32 rounding."""
    return np.float64 if n_pixels * n_composites <= (4 << 20) else np.float32


@dataclass
class MappingContext:
    """The inputs of one mapping, validated, with the ink images computed once.

    ``projector`` is the mapping's own :class:`gamut.project.Projector` (built from
    ``inkset`` and ``metric`` when not given); every projection of the mapping goes through it.
    """

    source: SvbrdfSource
    inkset: Any
    metric: Any
    seed: int = 0
    progress: Progress | None = None
    timings: dict[str, float] = field(default_factory=dict)
    projector: Projector | None = None
    _basis_images: NDArray | None = None
    _lock: Any = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        if self.projector is None:
            self.projector = Projector(self.inkset, self.metric)

    @property
    def n_composites(self) -> int:
        return len(self.inkset.names)

    @property
    def ink_linear(self) -> NDArray[np.float64]:
        """:func:`gamut.symbolic.precolour_images` of the inks, (N, S, 3)."""
        return self.projector.images.lin

    def perceptual_band(self, row0: int, row1: int) -> NDArray[np.float64]:
        """``phi = metric.perceptual`` of the source pixels of rows ``row0:row1``, (P, S, 3).

        For basis documents through the basis images (images are linear in the curves), so no
        per-pixel curve is formed.
        """
        src = self.source
        if src.has_basis:
            if self._basis_images is None:
                self._basis_images = self.metric.image(src.basis_curves)
            m, s = self._basis_images.shape[:2]
            w = src.weights[row0:row1].reshape(-1, m)
            img = (w @ self._basis_images.reshape(m, -1)).reshape(-1, s, 3)
            return self.metric.perceptual_from_image(img)
        curves = src.band(row0, row1)
        return self.metric.perceptual(curves.reshape((-1,) + curves.shape[2:]))

    def report(self, stage: str, fraction: float) -> None:
        if self.progress is not None:
            self.progress(stage, float(min(max(fraction, 0.0), 1.0)))

    @contextmanager
    def timed(self, name: str):
        """Add the time of the block to stage ``name`` (no progress report: for work done in
        pieces, band by band, possibly on several threads: then the sum of their times)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            with self._lock:
                self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0

    @contextmanager
    def stage(self, name: str, start: float, end: float):
        """Time a stage and report its start and end fractions."""
        self.report(name, start)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
        self.report(name, end)


#: Iteration cap of the batched projection: :meth:`gamut.project.Projector.batched`'s own default.
#: In-gamut targets stop once reached to ``distance_tol``, so the cap is only a safeguard; the
#: former cap of 60 stopped targets of many-ink or nearly-in-gamut pixels short of the optimum
#: (327 of 1222 distinct brass-wheel pixels, by up to 0.7 Delta E) and saved no time.
PROJECT_MAX_ITER = 500


def project_curves(ctx: MappingContext, curves: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Batched projection of (K, n_theta, 3) curves: weights (K, N) and distances (K,)."""
    curves = np.ascontiguousarray(curves, dtype=np.float64)
    if len(curves) == 0:
        return np.zeros((0, ctx.n_composites)), np.zeros(0)
    res = ctx.projector.batched(curves, max_iter=PROJECT_MAX_ITER)
    w = np.clip(np.asarray(res.weights, dtype=np.float64), 0.0, None)
    w /= w.sum(axis=1, keepdims=True)
    return w, np.asarray(res.distance, dtype=np.float64)


@dataclass
class SvbrdfMapping:
    """Result of :func:`gamut.svbrdf.map_svbrdf`.

    Attributes
    ----------
    weights : ndarray (H, W, N)
        Convex composite-ink weights per pixel (float64, or float32 for big results; see
        :func:`weights_dtype`).
    method : str
    inkset : InkSet
        The gamut (``inkset.names`` label the last axis of ``weights``).
    labels : ndarray (H, W) of int, optional
        Cluster of each pixel (``cluster``), basis index of largest weight (``compress``).
    objective : dict
        Objective terms (e.g. ``vertex``, ``edge``, ``alpha``, ``mean_distance``).
    timings : dict
        Seconds per stage.
    iterations : dict
        Solver / k-means iterations per stage.
    diagnostics : dict
        Anything else the method reports (cluster means, displacements, sizes...).
    """

    weights: NDArray
    method: str
    inkset: Any
    labels: NDArray[np.int64] | None = None
    objective: dict[str, float] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    iterations: dict[str, int] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.weights.shape[:2]

    def mapped_curves(self, row0: int = 0, row1: int | None = None) -> NDArray[np.float64]:
        """The printed curves ``W x`` of rows ``row0:row1`` (default all), (rows, W, n_theta, 3).

        Computed on demand: a whole 1024 x 1024 page would be 2.3 GiB.
        """
        w = np.asarray(self.weights[row0:row1], dtype=np.float64)
        return np.tensordot(w, self.inkset.curves, axes=(-1, 0))


#: Rows per band of :meth:`MappingStream.bands` by default.
DEFAULT_BAND_ROWS = 64


@dataclass
class MappingStream:
    """A mapping whose global steps are done and whose per-pixel weights come band by band.

    Returned by :func:`gamut.svbrdf.stream_svbrdf`. Iterating it (or :meth:`bands`) yields
    ``(row0, row1, weights)`` with ``weights`` (row1 - row0, W, N) for consecutive bands
    from the top, each computed when asked for: a caller may halftone band ``i`` while band
    ``i + 1`` is not yet mapped, and nothing but the bands it keeps and the mapping's global
    state is held. :meth:`collect` assembles the whole :class:`SvbrdfMapping` (what
    :func:`gamut.svbrdf.map_svbrdf` returns).

    Attributes
    ----------
    shape : (int, int)
        ``(H, W)`` pixels.
    method : str
    inkset : InkSet
    dtype : numpy dtype
        Of the weight bands (:func:`weights_dtype` of the whole image).
    objective, timings, iterations, diagnostics : dict
        As in :class:`SvbrdfMapping`; ``timings`` gains the per-band stages as bands are made.
    """

    shape: tuple[int, int]
    method: str
    inkset: Any
    dtype: Any
    band_fn: Callable[[int, int], tuple[NDArray, NDArray | None]]
    ctx: MappingContext | None = None
    objective: dict[str, float] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    iterations: dict[str, int] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    #: progress fraction at which the bands start (the global steps report up to it)
    progress_start: float = 1.0

    @property
    def n_composites(self) -> int:
        return len(self.inkset.names)

    def band(self, row0: int, row1: int) -> tuple[NDArray, NDArray | None]:
        """Weights (row1 - row0, W, N) and labels (row1 - row0, W) or None of one band."""
        height = self.shape[0]
        if not 0 <= row0 < row1 <= height:
            raise ValueError(f"band rows {row0}:{row1} outside the image's {height} rows")
        return self.band_fn(int(row0), int(row1))

    def bands(self, rows: int = DEFAULT_BAND_ROWS) -> Iterator[tuple[int, int, NDArray]]:
        """Yield ``(row0, row1, weights)`` for consecutive bands of at most ``rows`` rows."""
        if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or rows < 1:
            raise ValueError(f"rows must be a positive integer, got {rows!r}")
        height = self.shape[0]
        for row0 in range(0, height, int(rows)):
            row1 = min(row0 + int(rows), height)
            yield row0, row1, self._timed_band(row0, row1)[0]

    def __iter__(self) -> Iterator[tuple[int, int, NDArray]]:
        return self.bands()

    def _timed_band(self, row0: int, row1: int) -> tuple[NDArray, NDArray | None]:
        t0 = time.perf_counter()
        out = self.band(row0, row1)
        self.timings["bands"] = self.timings.get("bands", 0.0) + time.perf_counter() - t0
        if self.ctx is not None:
            start = self.progress_start
            self.ctx.report("bands", start + (1.0 - start) * row1 / self.shape[0])
        return out

    def collect(self, rows: int = DEFAULT_BAND_ROWS) -> SvbrdfMapping:
        """Every band assembled into one :class:`SvbrdfMapping`."""
        h, w = self.shape
        weights = np.empty((h, w, self.n_composites), dtype=self.dtype)
        labels = None
        for row0 in range(0, h, int(rows)):
            row1 = min(row0 + int(rows), h)
            wb, lb = self._timed_band(row0, row1)
            weights[row0:row1] = wb
            if lb is not None:
                if labels is None:
                    labels = np.empty((h, w), dtype=np.int64)
                labels[row0:row1] = lb
        return SvbrdfMapping(weights=weights, method=self.method, inkset=self.inkset, labels=labels,
                             objective=dict(self.objective), timings=dict(self.timings),
                             iterations=dict(self.iterations), diagnostics=dict(self.diagnostics))

    @classmethod
    def of_mapping(cls, result: SvbrdfMapping, ctx: MappingContext | None = None) -> "MappingStream":
        """The bands of a mapping computed whole (methods without a streamed path)."""
        def band(row0: int, row1: int):
            labels = None if result.labels is None else result.labels[row0:row1]
            return result.weights[row0:row1], labels
        return cls(shape=tuple(result.weights.shape[:2]), method=result.method, inkset=result.inkset,
                   dtype=result.weights.dtype, band_fn=band, ctx=ctx, objective=result.objective,
                   timings=result.timings, iterations=result.iterations, diagnostics=result.diagnostics)
