"""The pipeline of one job, as stages: document -> ink weights -> separation folder -> printer.

Each stage takes typed inputs and returns a typed output, reports progress and can be
cancelled between units of work (a mapping step, a halftone band, a printed band):

=================================  =======================================================
:func:`check_document`             read and validate a ``.svbrdf`` file (``DocumentError``)
:func:`map_document`               gamut-map it to composite-ink weights (:class:`Mapped`)
:func:`halftone_to_folder`         error-diffuse the weights into a separation folder
:func:`print_folder`               stream a separation folder to a connected printer
=================================  =======================================================

The daemon runs the first three in worker processes and the last in a printer thread;
``printerctl proof`` and ``printerd demo`` run them in one process. Every stage is
deterministic given its settings (the mapping's ``seed``), so a job restarted after a crash
prints the same dots.

Callbacks
---------
``progress(stage, fraction, detail)``
    ``stage`` is ``"validating"``, ``"mapping"``, ``"halftoning"`` or ``"printing"``,
    ``fraction`` the share of that stage done (0..1, non-decreasing within a stage),
    ``detail`` one line for humans (``"band 3 of 12"``). Called in the stage's thread;
    it must be quick.
``cancel``
    A ``threading.Event`` (or anything with ``is_set()``) or a function returning True when
    the job should stop; checked between units of work. A cancelled stage raises
    :class:`Cancelled` and leaves nothing half-written.

Example
-------
>>> from printerd import pipeline                                    # doctest: +SKIP
>>> mapped = pipeline.map_document("card.svbrdf", "alps-reference")  # doctest: +SKIP
>>> folder = pipeline.halftone_to_folder(mapped, "alps-reference", "out/card", dpi=150)  # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, Union

import numpy as np

if TYPE_CHECKING:  # the heavy imports happen when a stage runs, not on import
    from devices.driver import JobResult, Printer
    from gamut.inks import InkSet

__all__ = [
    "Cancelled", "MapSettings", "HalftoneSettings", "Mapped", "ProgressCallback", "CancelCheck",
    "check_document", "load_inkset", "map_document", "halftone_to_folder", "print_folder",
    "STAGES",
]

#: The stages, in order, as they appear in ``progress`` and in the daemon's jobs.
STAGES = ("validating", "mapping", "halftoning", "printing")

ProgressCallback = Callable[[str, float, str], None]


class _HasIsSet(Protocol):
    def is_set(self) -> bool: ...


CancelCheck = Union[Callable[[], bool], _HasIsSet, None]


class Cancelled(Exception):
    """The caller's ``cancel`` said stop; the stage left nothing half-written."""


@dataclass(frozen=True)
class MapSettings:
    """How a document is gamut-mapped (:func:`gamut.svbrdf.map_svbrdf`).

    Attributes
    ----------
    method : str
        ``"cluster"`` (the paper's), ``"clip"``, ``"compress"`` or ``"gradient"``.
    metric : str
        Metric name for :func:`gamut.metric.get_metric` (``"1/f"``: the 1/f environment).
    n_clusters : int
        Clusters of the ``cluster`` method (ignored by the others).
    seed : int
        Seed of every random choice: same seed, same weights.
    params : tuple of (str, value)
        Further keyword parameters of the method (``(("alpha", 64.0),)``).
    """

    method: str = "cluster"
    metric: str = "1/f"
    n_clusters: int = 16
    seed: int = 0
    params: tuple[tuple[str, Any], ...] = ()

    def keywords(self) -> dict[str, Any]:
        """The method's keyword arguments."""
        kw = dict(self.params)
        if self.method == "cluster":
            kw.setdefault("n_clusters", self.n_clusters)
        return kw

    def as_dict(self) -> dict[str, Any]:
        return {"method": self.method, "metric": self.metric, "n_clusters": self.n_clusters,
                "seed": self.seed, "params": dict(self.params)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "MapSettings":
        return cls(d.get("method", "cluster"), d.get("metric", "1/f"), int(d.get("n_clusters", 16)),
                   int(d.get("seed", 0)), tuple(sorted(dict(d.get("params", {})).items())))


@dataclass(frozen=True)
class HalftoneSettings:
    """How weights become dots (:func:`halftone.stream_halftone`).

    Attributes
    ----------
    method : str
        Diffusion method (``halftone.DIFFUSION_METHODS``; default ``"ostromoukhov"``).
    band_rows : int
        Printer rows per band (the unit of progress, cancellation and memory).
    resample : str
        Resampling from document pixels to printer dots (``halftone.resample_bands``).
    limits : tuple of (ink, coverage)
        Coverage caps per physical ink; empty: none.
    """

    method: str = "ostromoukhov"
    band_rows: int = 32
    resample: str = "bilinear"
    limits: tuple[tuple[str, float], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {"method": self.method, "band_rows": self.band_rows, "resample": self.resample,
                "limits": dict(self.limits)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "HalftoneSettings":
        return cls(d.get("method", "ostromoukhov"), int(d.get("band_rows", 32)),
                   d.get("resample", "bilinear"),
                   tuple(sorted((str(k), float(v)) for k, v in dict(d.get("limits", {})).items())))


@dataclass(frozen=True)
class Mapped:
    """A mapped document: composite-ink weights per document pixel.

    Attributes
    ----------
    weights : ndarray (H, W, N)
        Convex weights over the ink set's composites (``inks``).
    ppi : float
        The document's pixels per inch.
    shape : (int, int)
        (height, width) in document pixels.
    inks : tuple of str
        Composite names labelling the last axis.
    settings : MapSettings
        How it was mapped.
    """

    weights: np.ndarray
    ppi: float
    shape: tuple[int, int]
    inks: tuple[str, ...] = ()
    settings: MapSettings = field(default_factory=MapSettings)


def _checker(cancel: CancelCheck) -> Callable[[], None]:
    """A function raising :class:`Cancelled` when ``cancel`` says so."""
    if cancel is None:
        return lambda: None
    test = cancel.is_set if hasattr(cancel, "is_set") else cancel

    def check() -> None:
        if test():
            raise Cancelled("cancelled")

    return check


def _reporter(progress: ProgressCallback | None) -> ProgressCallback:
    return progress if progress is not None else (lambda stage, fraction, detail: None)


def load_inkset(inkset: "InkSet | str | os.PathLike") -> "InkSet":
    """An :class:`~gamut.inks.InkSet` as given, or loaded by shipped name or file path."""
    if hasattr(inkset, "stacks"):
        return inkset  # type: ignore[return-value]
    from gamut.inks import load_inkset as _load

    return _load(inkset)  # type: ignore[arg-type]


def check_document(path: str | os.PathLike, *, source: str | None = None) -> dict[str, Any]:
    """Read and validate the ``.svbrdf`` document at ``path``; return its summary.

    Returns
    -------
    dict
        :meth:`gamut.document.Document.info` (size, ppi, form, materials).

    Raises
    ------
    gamut.document.DocumentError
        One line naming the file (``source`` if given), the member or field, and the problem.
    """
    from gamut.document import load

    with load(path, source=source) as doc:
        return doc.info()


def map_document(document: "str | os.PathLike | Any", inkset: "InkSet | str", settings: MapSettings = MapSettings(),
                 *, progress: ProgressCallback | None = None, cancel: CancelCheck = None,
                 source: str | None = None) -> Mapped:
    """Validate and gamut-map a document to composite-ink weights.

    Parameters
    ----------
    document : path or Document
        A ``.svbrdf`` file (read and validated: stage ``"validating"``), or an open
        :class:`gamut.document.Document`.
    inkset : InkSet or str
        The printer's ink set, or its shipped name / file.
    settings : MapSettings
    progress, cancel
        See the module docstring; cancellation is checked at each of the mapping method's
        progress reports.
    source : str, optional
        Name of the document in messages (default: the path).

    Returns
    -------
    Mapped

    Raises
    ------
    gamut.document.DocumentError
        A bad document (one line).
    ValueError
        Settings the mapping refuses (unknown method, more clusters than pixels, ...).
    Cancelled
    """
    from gamut.document import load
    from gamut.svbrdf import map_svbrdf

    report, check = _reporter(progress), _checker(cancel)
    inks = load_inkset(inkset)
    check()
    if isinstance(document, (str, os.PathLike)):
        report("validating", 0.0, f"reading {source or os.fspath(document)}")
        doc = load(document, source=source)
        owned = True
        report("validating", 1.0, f"{doc.width}x{doc.height} pixels at {doc.ppi:g} ppi")
    else:
        doc, owned = document, False
    try:
        check()

        def mapping_progress(step: str, fraction: float) -> None:
            check()
            report("mapping", float(fraction), step)

        report("mapping", 0.0, settings.method)
        result = map_svbrdf(doc, inks, method=settings.method, metric=settings.metric, seed=settings.seed,
                            progress=mapping_progress, **settings.keywords())
        weights = np.asarray(result.weights)
        mapped = Mapped(weights, float(doc.ppi), (int(doc.height), int(doc.width)), tuple(inks.names), settings)
    finally:
        if owned:
            doc.close()
    report("mapping", 1.0, "done")
    return mapped


def halftone_to_folder(mapped: Mapped, inkset: "InkSet | str", out_dir: str | os.PathLike, *, dpi: float,
                       settings: HalftoneSettings = HalftoneSettings(),
                       metadata: Mapping[str, Any] | None = None,
                       progress: ProgressCallback | None = None, cancel: CancelCheck = None,
                       overwrite: bool = False) -> Path:
    """Resample, error-diffuse and separate ``mapped`` into the separation folder ``out_dir``.

    The folder is written under a temporary name beside ``out_dir`` and renamed when
    complete (then the parent directory is fsynced), so a failure, a cancellation or a
    crash leaves either the whole folder or nothing at ``out_dir``.

    Parameters
    ----------
    mapped : Mapped
    inkset : InkSet or str
        The ink set the weights were mapped to.
    out_dir : path
        The separation folder to create.
    dpi : float
        Printer resolution (dots per inch, both axes).
    settings : HalftoneSettings
    metadata : mapping, optional
        Extra entries for the folder's manifest.
    progress, cancel
        See the module docstring; checked after each band.
    overwrite : bool
        Replace an existing ``out_dir`` (default: ``FileExistsError``).

    Returns
    -------
    Path
        ``out_dir``.
    """
    import halftone

    report, check = _reporter(progress), _checker(cancel)
    inks = load_inkset(inkset)
    if tuple(inks.names) != tuple(mapped.inks) and mapped.inks:
        raise ValueError(f"weights were mapped to composites {list(mapped.inks)}, ink set has {list(inks.names)}")
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out}: already exists")
    shape = halftone.printer_shape(mapped.shape, mapped.ppi, float(dpi))
    n_bands = -(-shape[0] // settings.band_rows)
    meta = {"inkset": getattr(inks, "name", ""), "mapping": mapped.settings.as_dict(),
            "halftone": settings.as_dict(), **dict(metadata or {})}
    with halftone.replacing_folder(out, overwrite=overwrite) as folder:
        check()
        report("halftoning", 0.0, f"{shape[1]}x{shape[0]} dots, {n_bands} bands")
        bands = halftone.resample_bands(mapped.weights, shape, band_rows=settings.band_rows,
                                        method=settings.resample)
        with halftone.SeparationWriter(folder, inks.physical, shape[1], shape[0], dpi=float(dpi),
                                       metadata=meta) as writer:
            for k, band in enumerate(halftone.stream_halftone(
                    bands, inks, method=settings.method, limits=dict(settings.limits) or None), 1):
                writer.write_band(band.planes)
                check()
                report("halftoning", k / n_bands, f"band {k} of {n_bands}")
    return out


def print_folder(folder: str | os.PathLike, printer: "Printer", *, progress: ProgressCallback | None = None,
                 cancel: CancelCheck = None, on_event: Callable[[Any], None] | None = None,
                 **options: Any) -> "JobResult":
    """Print the separation folder on a connected :class:`devices.driver.Printer`.

    Parameters
    ----------
    folder : path
        A complete separation folder.
    printer : devices.driver.Printer
    progress, cancel
        See the module docstring; on cancellation the printer is told to abort the job.
    on_event : callable, optional
        Called with each :class:`devices.driver.Progress` as it comes (paused, resumed,
        reconnecting, ...), for callers that follow the device's state.
    **options
        Passed to :meth:`~devices.driver.Printer.print_job` (``job_id``, ``on_pause``,
        ``timeout``, ``band_rows``, ...).

    Returns
    -------
    devices.driver.JobResult
        The device's confirmed totals.

    Raises
    ------
    Cancelled
        ``cancel`` said stop and the printer dropped the job.
    devices.driver.PrinterError, TimeoutError, ValueError
        As :meth:`~devices.driver.Printer.print_job`.
    """
    from devices.driver import JobFailedError
    from devices.messages import ErrorCode

    report, check = _reporter(progress), _checker(cancel)
    check()
    cancelled = False

    def on_progress(p: Any) -> None:
        nonlocal cancelled
        if on_event is not None:
            on_event(p)
        if not cancelled:
            try:
                check()
            except Cancelled:
                cancelled = True
                printer.abort()
        detail = (f"pass {min(p.pass_index + 1, p.pass_count)} of {p.pass_count} ({p.ink}), "
                  f"row {p.rows_sent} of {p.height}")
        if p.event in ("paused", "resumed", "reconnecting", "reconnected", "waiting", "status") and p.message:
            detail = p.message
        report("printing", p.fraction, detail)

    try:
        result = printer.print_job(folder, progress=on_progress, **options)
    except JobFailedError as exc:
        if cancelled and exc.code == ErrorCode.ABORTED:
            raise Cancelled("cancelled; the printer dropped the job") from None
        raise
    report("printing", 1.0, "done")
    return result

