"""The job stages as tasks for a Dask cluster: pure functions of bytes and settings.

No filesystem is shared with the daemon: a document goes to a worker as its bytes, the
mapping's weights stay on the worker that made them (Dask moves them only if it schedules a
dependent task elsewhere), and each halftone swath comes back as 1-bit planes packed eight
dots to a byte (:func:`numpy.packbits` along rows), with the error state the next swath
needs. The daemon writes those planes into the job's separation folder in its spool.

Error diffusion is sequential down the page, so the swaths of one page form a chain: swath
k starts from the error rows swath k - 1 left (:class:`halftone.diffuse.Diffuser` with
``error=``), scans the same serpentine rows with the same resampled and ink-limited bands
(``halftone.resample_bands(rows=...)`` gives the page's own band sequence), and so makes
exactly the dots of the one-pass local path. The halftoning's parallelism comes from the
pages: the chains of different jobs run on different workers at once, and a page's planes
stream back to the daemon swath by swath; the cluster mapping's pass over the bands of one
page is parallel too (below).

=============================  ===========================================================
:func:`map_task`               bytes of a ``.svbrdf`` -> :class:`printerd.pipeline.Mapped`
:func:`page_task`              the page's size in dots, print order and manifest metadata
:func:`halftone_swath_task`    rows [y0, y1) of the page -> :class:`Swath`
=============================  ===========================================================

The cluster mapping of one page is split further (:func:`uses_band_tasks`), so that a large
page uses several workers: the map/reduce of :mod:`gamut.svbrdf.cluster` over the bands of
its pass, the global steps each one task.

=============================  ===========================================================
:func:`document_task`          the document's bytes, held on a worker for the band tasks
:func:`fit_task`               validate; features, k-means, cells on the sample -> :class:`ClusterFit`
:func:`plan_task`              the fit's bands and page size (what the daemon fetches)
:func:`band_task`              one band of the pass -> ``gamut``'s ``BandSums`` (sums + cells)
:func:`band_partial`,          the band's partial sums / its pixels' cells (on the worker
:func:`band_cells`             holding the band: the cells never leave it before the swaths)
:func:`solve_task`             the reduce in band order, the coupled solve and the cells'
                               clip -> ``ClusterSolution`` (the cell table)
:func:`cells_swath_task`       the cell table and the bands' cells of rows [y0, y1) ->
                               their weights -> :func:`halftone_swath_task`
=============================  ===========================================================
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .workers import BadDocument

__all__ = ["Swath", "map_task", "page_task", "halftone_swath_task", "unpack_planes",
           "uses_band_tasks", "ClusterFit", "document_task", "fit_task", "plan_task", "band_task", "band_partial", "band_cells",
           "solve_task", "cells_swath_task", "source_rows", "swath_bands"]


@functools.lru_cache(maxsize=8)
def _inkset(name: str) -> Any:
    from printerd.pipeline import load_inkset

    return load_inkset(name)


@dataclass(frozen=True)
class Swath:
    """One halftoned swath of a page, as it travels back to the daemon.

    Attributes
    ----------
    row : int
        Page row of the swath's first row.
    rows : int
        Its rows.
    width : int
        Dots per row.
    planes : dict of str to ndarray (rows, ceil(width / 8)) of uint8
        Each physical ink's dots, packed along rows (``numpy.packbits``, big-endian bits).
    error : ndarray (width, N) of float32
        The diffusion error arriving at row ``row + rows`` (the next swath's start).
    """

    row: int
    rows: int
    width: int
    planes: dict[str, np.ndarray]
    error: np.ndarray

    @property
    def nbytes(self) -> int:
        """Bytes of the packed planes (what the daemon receives for the dots)."""
        return sum(p.nbytes for p in self.planes.values())


def unpack_planes(swath: Swath) -> dict[str, np.ndarray]:
    """``{ink: bool (rows, width)}`` of a :class:`Swath`."""
    return {ink: np.unpackbits(p, axis=1, count=swath.width).astype(bool) for ink, p in swath.planes.items()}


def map_task(document: bytes, title: str, inkset: str, mapping: dict) -> Any:
    """Validate and map a document given as bytes (in a worker); a :class:`~printerd.pipeline.Mapped`.

    Raises
    ------
    BadDocument
        The validator's one line, naming the document by ``title``.
    """
    from gamut.document import DocumentError
    from printerd import pipeline

    fd, path = tempfile.mkstemp(suffix=".svbrdf", prefix="printerd-")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(document)
        try:
            return pipeline.map_document(path, _inkset(inkset), pipeline.MapSettings.from_dict(mapping),
                                         source=title or "document")
        except DocumentError as exc:
            raise BadDocument(str(exc)) from None
    finally:
        os.unlink(path)


def page_task(mapped: Any, inkset: str, dpi: int, halftone: dict, metadata: dict) -> dict[str, Any]:
    """What the daemon needs to open the separation folder: ``shape`` (H, W) in dots,
    ``print_order`` and the manifest's ``metadata`` (as :func:`printerd.pipeline.halftone_to_folder`
    writes it)."""
    import halftone as ht
    from printerd.pipeline import HalftoneSettings

    inks = _inkset(inkset)
    if tuple(inks.names) != tuple(mapped.inks) and mapped.inks:
        raise ValueError(f"weights were mapped to composites {list(mapped.inks)}, ink set has {list(inks.names)}")
    settings = HalftoneSettings.from_dict(halftone)
    shape = ht.printer_shape(mapped.shape, mapped.ppi, float(dpi))
    meta = {"inkset": getattr(inks, "name", ""), "mapping": mapped.settings.as_dict(),
            "halftone": settings.as_dict(), **dict(metadata)}
    return {"shape": [int(shape[0]), int(shape[1])], "print_order": list(inks.physical), "metadata": meta}


def halftone_swath_task(mapped: Any, inkset: str, dpi: int, halftone: dict, rows: tuple[int, int],
                        previous: Swath | None) -> Swath:
    """Halftone page rows [y0, y1) of ``mapped``, continuing the error ``previous`` left.

    ``y0`` is a multiple of the settings' ``band_rows`` (``y1`` too, or the page's height),
    so the bands resampled, limited and diffused are the local path's own, and the dots
    are identical to it.
    """
    import halftone as ht
    from halftone.diffuse import Diffuser
    from halftone.limits import InkLimiter
    from halftone.separate import separations
    from printerd.pipeline import HalftoneSettings

    inks = _inkset(inkset)
    settings = HalftoneSettings.from_dict(halftone)
    shape = ht.printer_shape(mapped.shape, mapped.ppi, float(dpi))
    y0, y1 = int(rows[0]), int(rows[1])
    if previous is not None and previous.row + previous.rows != y0:
        raise ValueError(f"swath at row {y0} does not follow the swath of rows {previous.row}-"
                         f"{previous.row + previous.rows - 1}")
    limits = dict(settings.limits)
    limiter = InkLimiter(inks, limits) if limits else None
    diffuser = Diffuser(len(inks.names), shape[1], settings.method, start_row=y0,
                        error=None if previous is None else previous.error)
    parts: dict[str, list[np.ndarray]] = {ink: [] for ink in inks.physical}
    row = y0
    for band in ht.resample_bands(mapped.weights, shape, band_rows=settings.band_rows, method=settings.resample,
                                  rows=(y0, y1)):
        if limiter is not None:
            band = limiter(band, row_offset=row)
        planes = separations(diffuser.process(band), inks)
        for ink in inks.physical:
            parts[ink].append(np.packbits(planes[ink], axis=1))
        row += band.shape[0]
    packed = {ink: np.concatenate(p, axis=0) for ink, p in parts.items()}
    return Swath(y0, y1 - y0, shape[1], packed, diffuser.error)


# --- the cluster mapping as band tasks --------------------------------------------------------

def uses_band_tasks(mapping: Mapping[str, Any]) -> bool:
    """Whether a job's mapping runs as band tasks: the cluster method with the quantised
    final clip (the exact clip re-reads every band after the solve: one task)."""
    from printerd.pipeline import MapSettings

    settings = MapSettings.from_dict(mapping)
    return settings.method == "cluster" and settings.keywords().get("final_clip", "auto") in ("auto", "quantised")


def _split_params(settings: Any, n_pixels: int) -> tuple[dict, dict]:
    """The cluster parameters of ``settings`` for a page of ``n_pixels``, checked as
    ``stream_svbrdf`` checks them, split into those of the fit and those of the solve."""
    from gamut.svbrdf import check_mapping_params
    from gamut.svbrdf.cluster import fit_cluster_model, solve_cluster_cells

    kw = settings.keywords(n_pixels)
    check_mapping_params("cluster", kw)
    fit = set(inspect.signature(fit_cluster_model).parameters)
    solve = set(inspect.signature(solve_cluster_cells).parameters)
    lost = sorted(set(kw) - fit - solve)
    if lost:  # a parameter of stream_cluster no stage takes: the dots would not be the local path's
        raise ValueError(f"cluster parameters {lost} are taken by no stage of the band tasks")
    return {k: v for k, v in kw.items() if k in fit}, {k: v for k, v in kw.items() if k in solve}


@contextlib.contextmanager
def _context(document: bytes, title: str, inkset: str, mapping: dict) -> Iterator[tuple[Any, Any, Any]]:
    """``(ctx, document, settings)``: the document (bytes) opened and validated in this
    worker, and the mapping's inputs as :func:`gamut.svbrdf.stream_svbrdf` builds them."""
    from gamut.document import DocumentError, load
    from gamut.svbrdf import mapping_context
    from gamut.threads import one_blas_thread
    from printerd.pipeline import MapSettings

    one_blas_thread()  # the products of the local path's (gamut.threads), on any worker
    settings = MapSettings.from_dict(mapping)
    fd, path = tempfile.mkstemp(suffix=".svbrdf", prefix="printerd-")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(document)
        try:
            with load(path, source=title or "document") as doc:
                yield mapping_context(doc, _inkset(inkset), metric=settings.metric, seed=settings.seed), doc, settings
        except DocumentError as exc:
            raise BadDocument(str(exc)) from None
    finally:
        os.unlink(path)


@dataclass(frozen=True)
class ClusterFit:
    """The cluster mapping's fitted model and what the daemon needs to plan the page.

    Has the attributes of a :class:`printerd.pipeline.Mapped` that :func:`page_task` reads
    (``ppi``, ``shape``, ``inks``, ``settings``).

    Attributes
    ----------
    model : gamut.svbrdf.cluster.ClusterModel
    bands : list of (int, int)
        The pass's bands, ``(row0, row1)`` from the top (``gamut.svbrdf.cluster.cluster_bands``).
    ppi : float
    shape : (int, int)
        Document pixels (H, W).
    inks : tuple of str
    settings : MapSettings
    """

    model: Any
    bands: list
    ppi: float
    shape: tuple[int, int]
    inks: tuple[str, ...]
    settings: Any

    def plan(self) -> dict[str, Any]:
        """The small part the daemon fetches: ``bands`` and ``shape``."""
        return {"bands": [list(b) for b in self.bands], "shape": list(self.shape)}


def document_task(document: bytes) -> bytes:
    """The document's bytes as a task's result: held on a worker, fetched once by each worker
    that runs a band (and kept in the task itself, so a lost copy is made again)."""
    return document


def fit_task(document: bytes, title: str, inkset: str, mapping: dict) -> ClusterFit:
    """Validate the document and fit the cluster model (``gamut.svbrdf.cluster.fit_cluster_model``)."""
    from gamut.svbrdf.cluster import cluster_bands, fit_cluster_model

    with _context(document, title, inkset, mapping) as (ctx, doc, settings):
        fit_kw, _ = _split_params(settings, int(doc.width) * int(doc.height))
        model = fit_cluster_model(ctx, **fit_kw)
        return ClusterFit(model, cluster_bands(ctx, model), float(doc.ppi), (int(doc.height), int(doc.width)),
                          tuple(_inkset(inkset).names), settings)


def plan_task(fit: ClusterFit) -> dict[str, Any]:
    """:meth:`ClusterFit.plan` (what the daemon gathers of the fit)."""
    return fit.plan()


def band_task(document: bytes, fit: ClusterFit, title: str, inkset: str, mapping: dict, rows: tuple[int, int]) -> Any:
    """One band of the pass (``gamut.svbrdf.cluster.cluster_band_sums``): its sums and cells."""
    from gamut.svbrdf.cluster import cluster_band_sums

    with _context(document, title, inkset, mapping) as (ctx, _, _settings):
        return cluster_band_sums(ctx, fit.model, int(rows[0]), int(rows[1]))


def band_partial(part: Any) -> Any:
    """The band's partial sums without its cells (what the reduce needs)."""
    return part.sums_only()


def band_cells(part: Any) -> np.ndarray:
    """The band's pixels' cells, int32 row-major (what its swaths need)."""
    return part.cells


def solve_task(document: bytes, fit: ClusterFit, title: str, inkset: str, mapping: dict, *partials: Any) -> Any:
    """The reduce of the bands' sums in band order and the global steps after it
    (``gamut.svbrdf.cluster.reduce_band_sums``, ``solve_cluster_cells``): the cell table."""
    from gamut.svbrdf.cluster import reduce_band_sums, solve_cluster_cells

    with _context(document, title, inkset, mapping) as (ctx, doc, settings):
        _, solve_kw = _split_params(settings, int(doc.width) * int(doc.height))
        return solve_cluster_cells(ctx, fit.model, reduce_band_sums(fit.model, partials), **solve_kw)


def source_rows(y0: int, y1: int, out_height: int, in_height: int) -> tuple[int, int]:
    """Document rows ``[r0, r1)`` that printer rows ``[y0, y1)`` may read when resampled
    (every ``halftone.resample_bands`` method reads within a row of the rows a dot covers;
    two rows of margin)."""
    scale = in_height / out_height
    return max(0, math.floor(y0 * scale) - 2), min(in_height, math.ceil(y1 * scale) + 2)


def swath_bands(bands: list, rows: tuple[int, int], out_height: int, in_height: int) -> tuple[list[int], tuple[int, int]]:
    """The pass's bands a swath of printer rows ``rows`` reads (their indices, in order) and
    the document rows they cover: what :func:`cells_swath_task` is given."""
    r0, r1 = source_rows(rows[0], rows[1], out_height, in_height)
    mine = [k for k, (b0, b1) in enumerate(bands) if b0 < r1 and b1 > r0]
    return mine, (bands[mine[0]][0], bands[mine[-1]][1])


class _CellRows:
    """Weights of document rows ``[row0, row1)`` made from the cell table as they are sliced,
    for :func:`halftone.resample_bands` (a slice outside them is an error, not a guess)."""

    def __init__(self, solution: Any, cells: np.ndarray, row0: int, row1: int, shape: tuple[int, int, int]) -> None:
        self.solution, self.cells, self.row0, self.row1 = solution, cells, int(row0), int(row1)
        self.shape = tuple(shape)

    def __getitem__(self, rows: slice) -> np.ndarray:
        from gamut.svbrdf.cluster import cluster_band_weights

        r0, r1, _ = rows.indices(self.shape[0])
        if r0 < self.row0 or r1 > self.row1:
            raise ValueError(f"document rows {r0}:{r1} asked of a swath holding rows {self.row0}:{self.row1}")
        width = self.shape[1]
        weights, _ = cluster_band_weights(self.solution, self.cells[(r0 - self.row0) * width:(r1 - self.row0) * width],
                                          width)
        return weights


def cells_swath_task(solution: Any, fit: ClusterFit, inkset: str, dpi: int, halftone: dict, rows: tuple[int, int],
                     previous: Swath | None, cell_rows: tuple[int, int], *cells: np.ndarray) -> Swath:
    """:func:`halftone_swath_task` of page rows [y0, y1), its weights made from the cell table
    (``gamut.svbrdf.cluster.cluster_band_weights``) and the cells of the bands that cover
    document rows ``cell_rows`` (at least :func:`source_rows` of the swath), in order."""
    from printerd.pipeline import Mapped

    height, width = fit.shape
    weights = _CellRows(solution, np.concatenate(cells), cell_rows[0], cell_rows[1],
                        (height, width, len(fit.inks)))
    mapped = Mapped(weights, fit.ppi, fit.shape, fit.inks, fit.settings)  # type: ignore[arg-type] # _CellRows stands in for the weights array, swath by swath
    return halftone_swath_task(mapped, inkset, dpi, halftone, rows, previous)
