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
exactly the dots of the one-pass local path. Parallelism comes from the pages: the chains of
different jobs run on different workers at once, and a page's planes stream back to the
daemon swath by swath.

=============================  ===========================================================
:func:`map_task`               bytes of a ``.svbrdf`` -> :class:`printerd.pipeline.Mapped`
:func:`page_task`              the page's size in dots, print order and manifest metadata
:func:`halftone_swath_task`    rows [y0, y1) of the page -> :class:`Swath`
=============================  ===========================================================
"""

from __future__ import annotations

import functools
import os
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from .workers import BadDocument

__all__ = ["Swath", "map_task", "page_task", "halftone_swath_task", "unpack_planes"]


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
