"""The pipeline of one job, as stages: document -> ink weights -> separation folder -> printer.

Each stage takes typed inputs and returns a typed output, reports progress and can be
cancelled between units of work (a mapping step, a halftone band, a printed band):

=================================  =======================================================
:func:`check_document`             read and validate a ``.svbrdf`` file (``DocumentError``)
:func:`map_document`               gamut-map it to composite-ink weights (:class:`Mapped`)
:func:`streamed_mapping`           the same, its weights made band by band as they are read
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

import contextlib
import os
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, Union

import numpy as np

from common.atomic import check_folder_target

if TYPE_CHECKING:  # the heavy imports happen when a stage runs, not on import
    from devices.driver import JobResult, Printer
    from gamut.inks import InkSet

__all__ = [
    "Cancelled", "MapSettings", "HalftoneSettings", "Mapped", "ProgressCallback", "CancelCheck",
    "check_document", "load_inkset", "map_document", "streamed_mapping", "halftone_to_folder", "print_folder",
    "RowStream",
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

    def keywords(self, n_pixels: int | None = None) -> dict[str, Any]:
        """The method's keyword arguments, for a page of ``n_pixels`` pixels if given.

        A printer's cluster count is a default for every page: a page with fewer pixels
        (a 1 x 1 or 3 x 5 px document) gets one cluster per pixel instead of failing, which
        :func:`gamut.svbrdf.map_svbrdf` would do for a count asked of it explicitly.
        """
        kw = dict(self.params)
        if self.method == "cluster":
            kw.setdefault("n_clusters", self.n_clusters)
            if n_pixels is not None and kw["n_clusters"] > n_pixels:
                kw["n_clusters"] = max(int(n_pixels), 1)
        return kw

    def as_dict(self) -> dict[str, Any]:
        return {"method": self.method, "metric": self.metric, "n_clusters": self.n_clusters,
                "seed": self.seed, "params": dict(self.params)}

    def check(self) -> None:
        """Raise ``ValueError`` ``(field, problem)`` for settings a mapping would refuse: an
        unknown method or metric, a keyword the method does not take, a negative seed. The
        daemon checks them when it reads its config, not when a job first uses them."""
        from gamut.metric import METRICS
        from gamut.svbrdf import MAPPING_METHODS, check_mapping_params

        for name, check in (("method", lambda: MAPPING_METHODS.lookup(self.method)),
                            ("metric", lambda: METRICS.lookup(self.metric)),
                            ("params", lambda: check_mapping_params(self.method, dict(self.params)))):
            try:
                check()
            except ValueError as exc:
                raise ValueError(name, str(exc)) from None
        if not 0 <= self.seed < 1 << 63:
            raise ValueError("seed", f"must be an integer in 0..2**63-1, got {self.seed}")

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

    def check(self, inkset: "InkSet | None" = None) -> None:
        """Raise ``ValueError`` ``(field, problem)`` for an unknown method or resampling, or
        (with the printer's ``inkset``) a limit on an ink that is not one of its physical inks."""
        from halftone import DIFFUSION_METHODS
        from halftone.resample import RESAMPLE_METHODS

        for name, registry, value in (("method", DIFFUSION_METHODS, self.method),
                                      ("resample", RESAMPLE_METHODS, self.resample)):
            try:
                registry.lookup(value)
            except ValueError as exc:
                raise ValueError(name, str(exc)) from None
        if inkset is not None:
            physical = list(inkset.physical)
            for ink, _cap in self.limits:
                if ink not in physical:
                    raise ValueError(f"limits.{ink}", f"not a physical ink of the ink set {inkset.name!r} "
                                                      f"({', '.join(physical)})")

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
        return inkset  # type: ignore[return-value] # an InkSet (duck-typed: gamut is imported lazily)
    from gamut.inks import load_inkset as _load

    return _load(inkset)  # type: ignore[arg-type] # a name or a path here, the InkSet case returned above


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
    from gamut.threads import one_blas_thread

    one_blas_thread()  # from the document's reading on: the same sums in every process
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
                            progress=mapping_progress, **settings.keywords(int(doc.width) * int(doc.height)))
        weights = np.asarray(result.weights)
        mapped = Mapped(weights, float(doc.ppi), (int(doc.height), int(doc.width)), tuple(inks.names), settings)
    finally:
        if owned:
            doc.close()
    report("mapping", 1.0, "done")
    return mapped


@contextlib.contextmanager
def streamed_mapping(document: "str | os.PathLike", inkset: "InkSet | str", settings: MapSettings = MapSettings(),
                     *, progress: ProgressCallback | None = None, cancel: CancelCheck = None,
                     source: str | None = None, band_rows: int = 16) -> Iterator[Mapped]:
    """:func:`map_document` whose per-pixel weights are made band by band as they are read.

    The document is read and validated and the mapping's global steps run
    (:func:`gamut.svbrdf.stream_svbrdf`: for ``cluster``, features, k-means, the coupled
    optimisation) before the block starts; the yielded :class:`Mapped` has a
    :class:`RowStream` as its ``weights``, so :func:`halftone_to_folder` maps each band of
    ``band_rows`` document rows when it needs it, and halftones band k while band k + 1 is
    not mapped yet. The weights, and so the dots, are those of :func:`map_document` (which
    collects the same stream). The document stays open until the block ends.

    The mapping's progress is reported up to its global steps (then ``mapping`` 1.0); the
    per-band mapping is part of the halftoning stage's time. Cancellation is checked at each
    of the mapping's reports, also those of its bands.

    Raises
    ------
    gamut.document.DocumentError, ValueError, Cancelled
        As :func:`map_document`; a ``DocumentError`` may also come from reading a band
        inside the block.
    """
    from gamut.document import load
    from gamut.svbrdf import stream_svbrdf

    report, check = _reporter(progress), _checker(cancel)
    inks = load_inkset(inkset)
    check()
    report("validating", 0.0, f"reading {source or os.fspath(document)}")
    with load(document, source=source) as doc:
        report("validating", 1.0, f"{doc.width}x{doc.height} pixels at {doc.ppi:g} ppi")
        check()
        global_steps = True

        def mapping_progress(step: str, fraction: float) -> None:
            check()
            if global_steps:  # later reports are of bands, made inside the halftoning
                report("mapping", float(fraction), step)

        report("mapping", 0.0, settings.method)
        stream = stream_svbrdf(doc, inks, method=settings.method, metric=settings.metric, seed=settings.seed,
                               progress=mapping_progress, **settings.keywords(int(doc.width) * int(doc.height)))
        global_steps = False
        report("mapping", 1.0, "global steps done; pixels are mapped band by band while halftoning")
        height, width = (int(s) for s in stream.shape)
        weights = RowStream((band for _, _, band in stream.bands(band_rows)),
                            (height, width, len(inks.names)))
        yield Mapped(weights, float(doc.ppi), (height, width), tuple(inks.names), settings)  # type: ignore[arg-type] # a RowStream stands in for the weights array, band by band


def halftone_to_folder(mapped: Mapped, inkset: "InkSet | str", out_dir: str | os.PathLike, *, dpi: float,
                       settings: HalftoneSettings = HalftoneSettings(),
                       metadata: Mapping[str, Any] | None = None,
                       progress: ProgressCallback | None = None, cancel: CancelCheck = None,
                       overwrite: bool = False, growing: bool = False) -> Path:
    """Resample, error-diffuse and separate ``mapped`` into the separation folder ``out_dir``.

    By default the folder is written under a temporary name beside ``out_dir`` and renamed
    when complete (then the parent directory is fsynced), so a failure, a cancellation or a
    crash leaves either the whole folder or nothing at ``out_dir``. With ``growing`` it is
    written in place as a growing folder (:class:`halftone.folder.GrowingWriter`: its header
    before the first band is halftoned, each band published as it is done, ``job.json``
    last once everything is fsynced), so that a printer can follow it; a failure or a
    cancellation removes it, a crash leaves it without ``job.json``.

    ``mapped.weights`` is read in row order, band by band, so it may be a
    :class:`RowStream` of bands that are still being mapped: the error diffusion carries
    its error rows from band to band, and the dots are those of the whole array.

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
        Replace an existing ``out_dir`` (default: ``FileExistsError``); only an empty folder
        or a separation folder is ever replaced (else :class:`common.atomic.OutputError`).
    growing : bool
        Write a growing folder in place (see above).

    Returns
    -------
    Path
        ``out_dir``.
    """
    import shutil

    import halftone

    report, check = _reporter(progress), _checker(cancel)
    inks = load_inkset(inkset)
    if tuple(inks.names) != tuple(mapped.inks) and mapped.inks:
        raise ValueError(f"weights were mapped to composites {list(mapped.inks)}, ink set has {list(inks.names)}")
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out}: already exists")
    # Only a previous separation folder (or an empty one) is replaced, never a user's.
    check_folder_target(out, halftone.is_separation_folder, "a separation folder")
    shape = halftone.printer_shape(mapped.shape, mapped.ppi, float(dpi))
    n_bands = -(-shape[0] // settings.band_rows)
    meta = {"inkset": getattr(inks, "name", ""), "mapping": mapped.settings.as_dict(),
            "halftone": settings.as_dict(), **dict(metadata or {})}

    def write(folder: Path, writer_type: type) -> None:
        check()
        with writer_type(folder, inks.physical, shape[1], shape[0], dpi=float(dpi), metadata=meta) as writer:
            report("halftoning", 0.0, f"{shape[1]}x{shape[0]} dots, {n_bands} bands")
            bands = halftone.resample_bands(mapped.weights, shape, band_rows=settings.band_rows,
                                            method=settings.resample)
            for k, band in enumerate(halftone.stream_halftone(
                    bands, inks, method=settings.method, limits=dict(settings.limits) or None), 1):
                writer.write_band(band.planes)
                check()
                report("halftoning", k / n_bands, f"band {k} of {n_bands}")

    if not growing:
        with halftone.replacing_folder(out, overwrite=overwrite) as folder:
            write(folder, halftone.SeparationWriter)
        return out
    if out.exists():
        shutil.rmtree(out)
    try:
        write(out, halftone.GrowingWriter)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)  # nothing half-written is left for a reader
        raise
    return out


class RowStream:
    """Rows of an (H, W, N) array that arrive as consecutive bands from an iterator.

    A lazy row source for :func:`halftone.resample_bands`: ``stream[r0:r1]`` pulls bands
    from ``bands`` until row ``r1`` is there and returns those rows; rows before the last
    slice's start are dropped, so memory stays at the few bands a slice spans. Slices must
    not go back (resampling reads rows in order: each band's start is at or after the
    previous one's), which is checked.

    Parameters
    ----------
    bands : iterable of ndarray (h, W, N)
        Consecutive row bands, e.g. a mapping method's streamed weight bands.
    shape : (int, int, int)
        (H, W, N) of the whole array.

    Raises
    ------
    ValueError
        A band of the wrong width or depth, too few or too many rows, or a slice going back.
    """

    def __init__(self, bands: Any, shape: tuple[int, int, int]) -> None:
        self.shape = tuple(int(s) for s in shape)
        self._bands = iter(bands)
        self._start = 0          # page row of self._rows[0]
        self._rows = np.empty((0,) + self.shape[1:])
        self._ended = False

    def _pull(self) -> bool:
        try:
            band = np.asarray(next(self._bands))
        except StopIteration:
            self._ended = True
            return False
        if band.ndim != 3 or band.shape[1:] != self.shape[1:]:
            raise ValueError(f"weight band of shape {band.shape}; expected (rows,) + {self.shape[1:]}")
        if self._start + len(self._rows) + len(band) > self.shape[0]:
            raise ValueError(f"weight bands give more than the page's {self.shape[0]} rows")
        self._rows = np.concatenate([self._rows, band]) if len(self._rows) else band
        return True

    def __getitem__(self, rows: slice) -> np.ndarray:
        r0, r1, _ = rows.indices(self.shape[0])
        if r0 < self._start:
            raise ValueError(f"rows {r0}:{r1} asked after rows from {self._start} on: a RowStream "
                             "is read in order")
        while self._start + len(self._rows) < r1:
            if not self._pull():
                raise ValueError(f"weight bands ended at row {self._start + len(self._rows)} of "
                                 f"{self.shape[0]}")
        self._rows, self._start = self._rows[r0 - self._start:], r0  # drop rows no slice needs again
        return self._rows[: r1 - r0]


def print_folder(folder: str | os.PathLike, printer: "Printer", *, progress: ProgressCallback | None = None,
                 cancel: CancelCheck = None, on_event: Callable[[Any], None] | None = None,
                 waiting: Callable[[], object] | None = None, **options: Any) -> "JobResult":
    """Print the separation folder on a connected :class:`devices.driver.Printer`.

    Parameters
    ----------
    folder : path
        A complete separation folder, or a growing one (:class:`devices.driver.GrowingJob`
        sends its band files' rows as they appear; complete or not).
    printer : devices.driver.Printer
    progress, cancel
        See the module docstring; on cancellation the printer is told to abort the job.
    on_event : callable, optional
        Called with each :class:`devices.driver.Progress` as it comes (paused, resumed,
        reconnecting, ...), for callers that follow the device's state.
    waiting : callable, optional
        For a growing folder: called while the driver waits for the next rows; an exception
        it raises ends the print (the caller's way to stop waiting for a writer that will
        not finish).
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

    def abort_if_cancelled() -> None:  # a cancel aborts the job on the printer, once
        nonlocal cancelled
        if not cancelled:
            try:
                check()
            except Cancelled:
                cancelled = True
                printer.abort()

    def on_progress(p: Any) -> None:
        if on_event is not None:
            on_event(p)
        abort_if_cancelled()
        detail = (f"pass {min(p.pass_index + 1, p.pass_count)} of {p.pass_count} ({p.ink}), "
                  f"row {p.rows_sent} of {p.height}")
        if p.event in ("paused", "resumed", "reconnecting", "reconnected", "waiting", "status") and p.message:
            detail = p.message
        report("printing", p.fraction, detail)

    job: Any = folder
    path = Path(folder)
    # A growing folder, complete or not, is sent from its band files: packed already, and
    # (when complete) as durable as its planes; other folders are packed from their planes.
    if (path / "growing.json").is_file():
        from devices.driver import GrowingJob

        def wait_check() -> None:
            abort_if_cancelled()
            if waiting is not None:
                waiting()

        job = GrowingJob(path, check=wait_check)
    try:
        result = printer.print_job(job, progress=on_progress, **options)
    except JobFailedError as exc:
        if cancelled and exc.code == ErrorCode.ABORTED:
            raise Cancelled("cancelled; the printer dropped the job") from None
        raise
    report("printing", 1.0, "done")
    return result

