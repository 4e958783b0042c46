"""The separation folder: a job's binary separations on disk.

A separation folder is what the halftoner produces, what the device driver sends and what
the simulated printer records, so that the three can be compared bit for bit::

    job/
      job.json        manifest (written last: its presence means the folder is complete)
      silver.tif      one 1-bit TIFF per physical ink, named <ink>.tif
      cyan.tif
      ...

``job.json``::

    {
      "format": "printerd-separations",
      "version": 1,
      "width": 5100, "height": 6600,          # dots
      "dpi": [600, 600],                      # x, y
      "print_order": ["silver", "cyan", ...], # physical inks, first printed first
      "inks": {"silver": "silver.tif", ...},  # file of each ink's plane
      "metadata": {...}                       # free-form (job name, ink set, ...)
    }

Each TIFF is single-channel, 1 bit per sample, MinIsBlack, zip-compressed: a set bit is a
dot of that ink. Planes are read and written through OpenImageIO.

A *growing folder* (:class:`GrowingWriter`, :class:`GrowingReader`) is a separation folder
written in place with a header (``growing.json``) and each band's packed rows
(``rows/<first row>.bits``) published as it is written, so that a reader (the daemon's
printer) can send the first pass while the rest is halftoned; ``job.json``, written last,
still says the folder is complete, and readers of complete folders ignore the extra files.
The contract is in ``docs/halftone.md``, "Growing folders".
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio

from common import atomic

__all__ = [
    "PHYSICAL_INKS",
    "FORMAT",
    "VERSION",
    "SeparationFolderError",
    "SeparationFolder",
    "SeparationWriter",
    "is_separation_folder",
    "write_separations",
    "read_separations",
    "read_job",
    "iter_bands",
    "replacing_folder",
    "GrowingWriter",
    "GrowingReader",
    "GROWING_FORMAT",
]

#: The physical inks of the reference printer, in print order (foils first, the clear finish
#: last): the default ``print_order`` of the simulator and of the test ink sets. Defined here,
#: in the format both sides share, because devices and sim read separation folders but not
#: ink sets; ``gamut.inks.PHYSICAL_INKS`` (names with their layer kinds, which the reflectance
#: model needs) lists the same names, as tests/test_separation_folder.py checks.
PHYSICAL_INKS: tuple[str, ...] = ("silver", "gold", "white", "cyan", "magenta", "yellow", "black", "finish")

FORMAT = "printerd-separations"
VERSION = 1
MANIFEST = "job.json"
_INK_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
# A plane larger than this many dots is refused before anything is allocated (a 1 m wide
# roll at 1200 dpi is ~47,000 dots across; this allows ~5 m of it).
MAX_DOTS = 47_244 * 236_220


class SeparationFolderError(ValueError):
    """A separation folder or its manifest is malformed; the message names file and field."""


@dataclass(frozen=True)
class SeparationFolder:
    """A job's separations: one boolean plane (height, width) per physical ink.

    Attributes
    ----------
    planes
        Physical ink name -> bool array (height, width), in print order.
    dpi
        Resolution (x, y) in dots per inch.
    print_order
        Physical inks in the order they are printed.
    metadata
        Free-form information carried with the job.
    path
        The folder it was read from, if any.
    """

    planes: dict[str, np.ndarray]
    dpi: tuple[float, float]
    print_order: tuple[str, ...]
    metadata: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    @property
    def height(self) -> int:
        return int(next(iter(self.planes.values())).shape[0]) if self.planes else 0

    @property
    def width(self) -> int:
        return int(next(iter(self.planes.values())).shape[1]) if self.planes else 0

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width


@dataclass(frozen=True)
class JobInfo:
    """The manifest of a separation folder, without its planes."""

    path: Path
    width: int
    height: int
    dpi: tuple[float, float]
    print_order: tuple[str, ...]
    files: dict[str, Path]
    metadata: dict[str, Any]


def _check_ink_name(name: object, where: str) -> str:
    if not isinstance(name, str) or not _INK_NAME.match(name):
        raise SeparationFolderError(
            f"{where}: ink name {name!r} must be 1-64 letters, digits, '_' or '-' "
            "(it names a file)")
    return name


def _resolve_order(planes: Mapping[str, np.ndarray], inkset: Any,
                   print_order: Any) -> tuple[str, ...]:
    if print_order is None and inkset is not None:
        print_order = [ink for ink in inkset.physical if ink in planes]
        unknown = sorted(set(planes) - set(inkset.physical))
        if unknown:
            raise SeparationFolderError(
                f"planes: inks {unknown} are not physical inks of the ink set "
                f"({', '.join(inkset.physical)})")
    if print_order is None:
        print_order = list(planes)
    order = tuple(print_order)
    if len(set(order)) != len(order):
        raise SeparationFolderError(f"print_order: duplicate inks in {list(order)}")
    if set(order) != set(planes):
        raise SeparationFolderError(
            f"print_order {list(order)} does not name exactly the planes {sorted(planes)}")
    return order


def _check_dpi(dpi: float | tuple[float, float]) -> tuple[float, float]:
    dpi_xy = (float(dpi), float(dpi)) if np.isscalar(dpi) else tuple(float(d) for d in dpi)
    if len(dpi_xy) != 2 or not all(np.isfinite(d) and d > 0 for d in dpi_xy):
        raise SeparationFolderError(f"dpi: {dpi!r} must be one or two positive numbers")
    return dpi_xy


class SeparationWriter:
    """Write a separation folder band by band, holding no more than one band in memory.

    ``job.json`` is written by :meth:`close` only once every row of every plane has been
    written, so a folder whose writer failed or was abandoned has no manifest and is never
    mistaken for a complete job.

    Parameters
    ----------
    folder
        Destination folder (created; existing ink files in it are replaced).
    print_order
        Physical inks, first printed first; each names its file ``<ink>.tif``.
    width, height
        Plane size in dots.
    dpi, metadata
        As for :func:`write_separations`.

    Examples
    --------
    >>> with SeparationWriter(path, ["cyan", "black"], 5100, 6600) as writer:  # doctest: +SKIP
    ...     for band in bands:            # {ink: bool (rows, 5100)}, top to bottom
    ...         writer.write_band(band)
    """

    def __init__(self, folder: str | os.PathLike, print_order: Any, width: int, height: int,
                 *, dpi: float | tuple[float, float] = (600, 600),
                 metadata: Mapping[str, Any] | None = None) -> None:
        order = tuple(print_order)
        if not order:
            raise SeparationFolderError("print_order: no inks to write")
        for name in order:
            _check_ink_name(name, "print_order")
        if len(set(order)) != len(order):
            raise SeparationFolderError(f"print_order: duplicate inks in {list(order)}")
        if (not all(isinstance(v, (int, np.integer)) for v in (width, height))
                or width <= 0 or height <= 0):
            raise SeparationFolderError(
                f"width x height: {width!r} x {height!r} must be positive integers")
        if int(width) * int(height) > MAX_DOTS:  # read_job would refuse the finished folder
            raise SeparationFolderError(
                f"width x height = {width} x {height} exceeds the limit of {MAX_DOTS} dots")
        self.folder = Path(folder)
        self.print_order = order
        self.width, self.height = int(width), int(height)
        self.dpi = _check_dpi(dpi)
        self.metadata = dict(metadata or {})
        self.rows_written = 0
        atomic.check_folder_target(self.folder, is_separation_folder, "a separation folder")
        self.folder.mkdir(parents=True, exist_ok=True)
        manifest_path = self.folder / MANIFEST
        if manifest_path.exists():  # the folder is incomplete until the new manifest lands
            manifest_path.unlink()
        self._outputs: dict[str, oiio.ImageOutput] = {}
        try:
            for name in order:
                self._outputs[name] = self._open(self.folder / f"{name}.tif")
        except BaseException:
            self._close_outputs()
            raise

    def _open(self, path: Path) -> oiio.ImageOutput:
        spec = oiio.ImageSpec(self.width, self.height, 1, oiio.UINT8)
        spec.attribute("oiio:BitsPerSample", 1)
        spec.attribute("compression", "zip")
        out = oiio.ImageOutput.create(str(path))
        if out is None or not out.open(str(path), spec):
            raise OSError(f"{path}: cannot write: {oiio.geterror()}")
        return out

    def write_band(self, band: Mapping[str, np.ndarray]) -> None:
        """Append the next rows: ``{ink: bool (rows, width)}`` for every ink of the order."""
        rows = self._check_band(band)
        self._write_planes(band, self.rows_written, rows)
        self.rows_written += rows

    def _check_band(self, band: Mapping[str, np.ndarray]) -> int:
        """The band's rows, after checking its inks and shapes fit what is left."""
        if set(band) != set(self.print_order):
            raise SeparationFolderError(
                f"band: inks {sorted(band)} are not exactly the print order "
                f"{list(self.print_order)}")
        shapes = {np.shape(plane) for plane in band.values()}
        shape = next(iter(shapes))
        if len(shapes) != 1 or len(shape) != 2 or shape[1] != self.width:
            raise SeparationFolderError(
                f"band: plane shapes {sorted(shapes)}, expected one shape (rows, {self.width})")
        rows = shape[0]
        if self.rows_written + rows > self.height:
            raise SeparationFolderError(
                f"band: rows {self.rows_written}-{self.rows_written + rows - 1} exceed the "
                f"height of {self.height}")
        return rows

    def _write_planes(self, band: Mapping[str, np.ndarray], y0: int, rows: int) -> None:
        for name in self.print_order:
            out = self._outputs[name]
            dots = np.where(np.asarray(band[name], dtype=bool), np.uint8(255), np.uint8(0))
            # One scanline per call: OpenImageIO 3.x's TIFF writer packs multi-row 1-bit
            # writes wrongly (and can crash on wide images); single rows are packed correctly.
            for i in range(rows):
                if not out.write_scanline(y0 + i, 0, dots[i]):
                    raise OSError(f"{self.folder / (name + '.tif')}: writing row "
                                  f"{y0 + i} failed: {out.geterror()}")

    def _close_outputs(self) -> None:
        for out in self._outputs.values():
            out.close()
        self._outputs = {}

    def close(self) -> Path:
        """Finish the planes and write ``job.json``; refused if rows are missing."""
        if not self._outputs:
            return self.folder
        if self.rows_written != self.height:
            self._close_outputs()
            raise SeparationFolderError(
                f"{self.folder}: {self.rows_written} of {self.height} rows written; "
                "the folder is left without job.json")
        self._close_outputs()
        self._before_manifest()
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "width": self.width,
            "height": self.height,
            "dpi": list(self.dpi),
            "print_order": list(self.print_order),
            "inks": {name: f"{name}.tif" for name in self.print_order},
            "metadata": self.metadata,
        }
        _write_json(self.folder / MANIFEST, manifest, durable=self._durable)
        return self.folder

    #: Whether ``job.json`` is fsynced (with its folder) when written.
    _durable = False

    def _before_manifest(self) -> None:
        """Called when every plane is closed, just before ``job.json`` is written."""

    def __enter__(self) -> SeparationWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # leave no manifest: the folder is visibly incomplete
            self._close_outputs()


GROWING_FORMAT = "printerd-growing-separations"
GROWING_VERSION = 1
GROWING_HEADER = "growing.json"
GROWING_ROWS = "rows"


def _write_json(path: Path, data: Any, *, durable: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (:func:`common.atomic.write_text`).

    ``durable=False`` for a folder synced and published as a whole (the module's rule)."""
    atomic.write_text(path, json.dumps(data, indent=2) + "\n", durable=durable)


def _band_name(y0: int) -> str:
    return f"{y0:08d}.bits"


class GrowingWriter(SeparationWriter):
    """Write a separation folder in place so that a reader can follow it band by band.

    A :class:`SeparationWriter` that also writes the growing folder's header
    (``growing.json``, at once) and each band's rows packed like the wire
    (``rows/<first row>.bits``, renamed into place when written), and that fsyncs the
    bands, planes and the folder before ``job.json``, so ``job.json`` present means
    complete also after a crash. See "Growing folders" in ``docs/halftone.md``;
    :class:`GrowingReader` reads one. On an exception inside ``with`` the folder is left
    without ``job.json`` (the caller removes it).

    The planes (TIFF encoding, a quarter of a page's halftoning time) are written by a
    thread of the writer, up to :attr:`PLANE_QUEUE` bands behind the published ones, so the
    band a reader waits for is not delayed by them; an error there is raised by the next
    :meth:`write_band` or by :meth:`close`.

    Parameters
    ----------
    As :class:`SeparationWriter`.
    """

    _durable = True
    #: Bands the plane thread may be behind (each holds one band of dots in memory).
    PLANE_QUEUE = 8

    def __init__(self, folder: str | os.PathLike, print_order: Any, width: int, height: int,
                 *, dpi: float | tuple[float, float] = (600, 600),
                 metadata: Mapping[str, Any] | None = None) -> None:
        import queue
        import threading

        super().__init__(folder, print_order, width, height, dpi=dpi, metadata=metadata)
        self._planes: queue.Queue = queue.Queue(maxsize=self.PLANE_QUEUE)
        self._plane_error: BaseException | None = None
        self._plane_thread = threading.Thread(target=self._plane_worker, name="growing-planes", daemon=True)
        self._plane_thread.start()
        try:
            self._rows = self.folder / GROWING_ROWS
            self._rows.mkdir(exist_ok=True)
            _write_json(self.folder / GROWING_HEADER, {
                "format": GROWING_FORMAT, "version": GROWING_VERSION, "width": self.width,
                "height": self.height, "dpi": list(self.dpi), "print_order": list(self.print_order),
                "metadata": self.metadata})
        except BaseException:
            self._stop_planes()
            self._close_outputs()
            raise

    def _plane_worker(self) -> None:
        while True:
            item = self._planes.get()
            if item is None:
                return
            if self._plane_error is None:
                try:
                    self._write_planes(*item)
                except BaseException as exc:  # raised in the writer's thread
                    self._plane_error = exc

    def _stop_planes(self) -> None:
        if self._plane_thread.is_alive():
            self._planes.put(None)
            self._plane_thread.join()

    def _raise_plane_error(self) -> None:
        if self._plane_error is not None:
            raise self._plane_error

    def write_band(self, band: Mapping[str, np.ndarray]) -> None:
        """Append the next rows (as :meth:`SeparationWriter.write_band`) and publish them."""
        self._raise_plane_error()
        y0 = self.rows_written
        rows = self._check_band(band)
        band = {name: np.array(band[name], dtype=bool) for name in self.print_order}  # the thread's copy
        packed = np.stack([np.packbits(band[name], axis=1) for name in self.print_order])
        # Published for the reader at once; synced with the folder before job.json.
        atomic.write_bytes(self._rows / _band_name(y0), memoryview(np.ascontiguousarray(packed)).cast("B"),
                           durable=False)
        self._planes.put((band, y0, rows))
        self.rows_written += rows

    def close(self) -> Path:
        """Finish the planes (waiting for the plane thread) and write ``job.json``."""
        self._stop_planes()
        if self._plane_error is not None:
            self._close_outputs()
            raise self._plane_error
        return super().close()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._stop_planes()
        super().__exit__(exc_type, exc, tb)

    def _before_manifest(self) -> None:
        # The bands too: a complete growing folder is sent from them (no TIFF decoding), so
        # they must be as durable as the planes when job.json says complete.
        atomic.fsync_tree(self.folder)


class GrowingReader:
    """Follow a growing separation folder (see :class:`GrowingWriter`) band by band.

    Parameters
    ----------
    folder
        A folder with ``growing.json`` (written first by the writer).

    Attributes
    ----------
    width, height, dpi, print_order, metadata
        From the header.
    stride : int
        Bytes of a packed row, ``ceil(width / 8)``.
    rows_available : int
        Rows of every ink read so far (consecutive from row 0).

    Raises
    ------
    SeparationFolderError
        No header yet, or a malformed one (the message names the file and field).
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        where = self.folder / GROWING_HEADER
        try:
            header = json.loads(where.read_text())
        except FileNotFoundError:
            raise SeparationFolderError(f"{where}: missing (not a growing folder, or not begun)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SeparationFolderError(f"{where}: not valid JSON: {exc}") from None
        if not isinstance(header, dict) or header.get("format") != GROWING_FORMAT:
            raise SeparationFolderError(f"{where}: format: expected {GROWING_FORMAT!r}")
        if header.get("version") != GROWING_VERSION:
            raise SeparationFolderError(f"{where}: version: {header.get('version')!r} is not supported "
                                        f"(this reader knows version {GROWING_VERSION})")
        width, height = header.get("width"), header.get("height")
        for key, value in (("width", width), ("height", height)):
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise SeparationFolderError(f"{where}: {key}: {value!r} must be a positive integer")
        if width * height > MAX_DOTS:
            raise SeparationFolderError(f"{where}: width x height = {width} x {height} exceeds the "
                                        f"limit of {MAX_DOTS} dots")
        order = header.get("print_order")
        if not isinstance(order, list) or not order or len(set(map(str, order))) != len(order):
            raise SeparationFolderError(f"{where}: print_order: must be a non-empty list of distinct inks")
        for i, name in enumerate(order):
            _check_ink_name(name, f"{where}: print_order[{i}]")
        try:
            self.dpi = _check_dpi(tuple(header.get("dpi")))
        except (TypeError, SeparationFolderError):
            raise SeparationFolderError(f"{where}: dpi: {header.get('dpi')!r} must be [x, y], "
                                        "finite positive numbers") from None
        self.width, self.height = width, height
        self.print_order = tuple(order)
        self.metadata = header.get("metadata") if isinstance(header.get("metadata"), dict) else {}
        self.stride = (width + 7) // 8
        self.rows_available = 0
        self._packed = np.zeros((len(order), height, self.stride), dtype=np.uint8)
        self._row_bytes = len(order) * self.stride

    def packed(self, ink: int | str) -> np.ndarray:
        """Ink ``ink``'s (index or name) packed rows, uint8 (height, stride); rows from
        :attr:`rows_available` on are not there yet (zero)."""
        i = self.print_order.index(ink) if isinstance(ink, str) else int(ink)
        return self._packed[i]

    @property
    def complete(self) -> bool:
        """Whether the writer has finished (``job.json`` is there) and every row was read."""
        return self.rows_available == self.height and (self.folder / MANIFEST).is_file()

    def poll(self) -> int:
        """Read the band files that have appeared since the last call; return
        :attr:`rows_available`.

        Raises
        ------
        SeparationFolderError
            A band file of a size that is not whole rows, or past the page's height; or
            missing from a complete folder.
        """
        while self.rows_available < self.height:
            path = self.folder / GROWING_ROWS / _band_name(self.rows_available)
            try:
                with open(path, "rb") as fh:
                    data = fh.read()
            except FileNotFoundError:
                # Every band is published before job.json is written: a complete folder
                # missing one will never get it.
                if (self.folder / MANIFEST).is_file() and not path.is_file():
                    raise SeparationFolderError(f"{path}: missing, and the folder is complete "
                                                f"({self.rows_available} of {self.height} rows)") from None
                break
            rows, extra = divmod(len(data), self._row_bytes)
            if extra or rows == 0 or self.rows_available + rows > self.height:
                raise SeparationFolderError(
                    f"{path}: {len(data)} bytes is not whole rows of {self._row_bytes} bytes "
                    f"within the page's {self.height} rows")
            y0 = self.rows_available
            band = np.frombuffer(data, dtype=np.uint8).reshape(len(self.print_order), rows, self.stride)
            self._packed[:, y0:y0 + rows] = band
            self.rows_available = y0 + rows
        return self.rows_available


def write_separations(planes: Mapping[str, np.ndarray], folder: str | os.PathLike,
                      inkset: Any = None, *, dpi: float | tuple[float, float] = (600, 600),
                      print_order: Any = None,
                      metadata: Mapping[str, Any] | None = None) -> Path:
    """Write ``planes`` as a separation folder.

    Parameters
    ----------
    planes
        Physical ink name -> boolean plane (height, width); all the same shape.
    folder
        Destination folder (created; existing ink files in it are replaced).
    inkset
        Optional ink set (anything with ``.physical``): gives the print order.
    dpi
        Resolution, one number or (x, y).
    print_order
        Explicit print order (default: the ink set's, else the mapping's order).
    metadata
        JSON-serialisable extras stored in ``job.json``.

    Returns
    -------
    Path
        The folder.

    See Also
    --------
    SeparationWriter : the same, band by band.
    """
    if not planes:
        raise SeparationFolderError("planes: no ink planes to write")
    for name in planes:
        _check_ink_name(name, "planes")
    order = _resolve_order(planes, inkset, print_order)
    shapes = {name: np.shape(plane) for name, plane in planes.items()}
    first = shapes[order[0]]
    for name, shape in shapes.items():
        if len(shape) != 2 or shape != first or 0 in shape:
            raise SeparationFolderError(
                f"planes[{name!r}]: shape {shape}, expected a non-empty 2-D plane like "
                f"{order[0]!r}'s {first}")
    height, width = first
    with SeparationWriter(folder, order, width, height, dpi=dpi, metadata=metadata) as writer:
        writer.write_band({name: planes[name] for name in order})
    return Path(folder)


def read_job(folder: str | os.PathLike) -> JobInfo:
    """Read and validate ``job.json`` of a separation folder (planes are not read)."""
    folder = Path(folder)
    manifest_path = folder / MANIFEST
    where = str(manifest_path)
    if not folder.is_dir():
        raise SeparationFolderError(f"{folder}: not a folder")
    if not manifest_path.is_file():
        raise SeparationFolderError(f"{where}: missing (an incomplete or foreign folder)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SeparationFolderError(f"{where}: not valid JSON: {exc}") from None
    if not isinstance(manifest, dict):
        raise SeparationFolderError(f"{where}: top level must be an object")
    if manifest.get("format") != FORMAT:
        raise SeparationFolderError(f"{where}: format: {manifest.get('format')!r}, "
                                    f"expected {FORMAT!r}")
    if manifest.get("version") != VERSION:
        raise SeparationFolderError(f"{where}: version: {manifest.get('version')!r} is not "
                                    f"supported (this reader knows version {VERSION})")
    dims = {}
    for key in ("width", "height"):
        value = manifest.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise SeparationFolderError(f"{where}: {key}: {value!r} must be a positive integer")
        dims[key] = value
    if dims["width"] * dims["height"] > MAX_DOTS:
        raise SeparationFolderError(
            f"{where}: width x height = {dims['width']} x {dims['height']} exceeds the "
            f"limit of {MAX_DOTS} dots")
    dpi = manifest.get("dpi")
    if (not isinstance(dpi, list) or len(dpi) != 2
            or not all(isinstance(d, (int, float)) and not isinstance(d, bool)
                       and 0 < d < float("inf") for d in dpi)):  # json.loads takes Infinity
        raise SeparationFolderError(f"{where}: dpi: {dpi!r} must be [x, y], finite positive numbers")
    order = manifest.get("print_order")
    if not isinstance(order, list) or not order:
        raise SeparationFolderError(f"{where}: print_order: must be a non-empty list")
    for i, name in enumerate(order):
        _check_ink_name(name, f"{where}: print_order[{i}]")
    if len(set(order)) != len(order):
        raise SeparationFolderError(f"{where}: print_order: duplicate inks in {order}")
    inks = manifest.get("inks")
    if not isinstance(inks, dict) or set(inks) != set(order):
        raise SeparationFolderError(
            f"{where}: inks: must map exactly the inks of print_order {order} to files")
    files = {}
    for name in order:
        member = inks[name]
        if (not isinstance(member, str) or "/" in member or "\\" in member
                or member.startswith(".")):
            raise SeparationFolderError(
                f"{where}: inks[{name!r}]: {member!r} must be a plain file name in the folder")
        files[name] = folder / member
    metadata = manifest.get("metadata", {})
    if not isinstance(metadata, dict):
        raise SeparationFolderError(f"{where}: metadata: must be an object")
    return JobInfo(path=folder, width=dims["width"], height=dims["height"],
                   dpi=(float(dpi[0]), float(dpi[1])), print_order=tuple(order),
                   files=files, metadata=metadata)


def _open_plane(path: Path, job: JobInfo) -> oiio.ImageInput:
    if not path.is_file():
        raise SeparationFolderError(f"{path}: missing plane file")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise SeparationFolderError(f"{path}: not a readable image: {oiio.geterror()}")
    spec = inp.spec()
    if (spec.width, spec.height) != (job.width, job.height) or spec.nchannels != 1:
        inp.close()
        raise SeparationFolderError(
            f"{path}: {spec.width} x {spec.height} with {spec.nchannels} channel(s), "
            f"expected {job.width} x {job.height} with 1 channel (job.json)")
    return inp


def _read_rows(inp: oiio.ImageInput, path: Path, y0: int, y1: int) -> np.ndarray:
    data = inp.read_scanlines(0, 0, y0, y1, 0, 0, 1, oiio.UINT8)
    if data is None:
        raise SeparationFolderError(f"{path}: rows {y0}-{y1 - 1} unreadable "
                                    f"(truncated?): {inp.geterror()}")
    return np.asarray(data).reshape(y1 - y0, -1) > 127


def read_separations(folder: str | os.PathLike) -> SeparationFolder:
    """Read a whole separation folder into memory."""
    job = read_job(folder)
    planes = {}
    for name in job.print_order:
        inp = _open_plane(job.files[name], job)
        try:
            planes[name] = _read_rows(inp, job.files[name], 0, job.height)
        finally:
            inp.close()
    return SeparationFolder(planes=planes, dpi=job.dpi, print_order=job.print_order,
                            metadata=job.metadata, path=job.path)


def iter_bands(source: SeparationFolder | Mapping[str, np.ndarray] | str | os.PathLike,
               rows: int = 256) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Yield ``(first_row, {ink: bool (n, width)})`` bands of ``rows`` rows, in print order.

    ``source`` is a folder path (read band by band from disk, so memory stays bounded by
    one band of every ink), a :class:`SeparationFolder`, or a mapping of planes.
    """
    if rows <= 0:
        raise ValueError(f"rows: {rows} must be positive")
    if isinstance(source, (str, os.PathLike)):
        job = read_job(source)
        inputs = {name: _open_plane(job.files[name], job) for name in job.print_order}
        try:
            for y0 in range(0, job.height, rows):
                y1 = min(job.height, y0 + rows)
                yield y0, {name: _read_rows(inp, job.files[name], y0, y1)
                           for name, inp in inputs.items()}
        finally:
            for inp in inputs.values():
                inp.close()
        return
    planes = source.planes if isinstance(source, SeparationFolder) else dict(source)
    height = next(iter(planes.values())).shape[0] if planes else 0
    for y0 in range(0, height, rows):
        yield y0, {name: plane[y0:y0 + rows] for name, plane in planes.items()}


def is_separation_folder(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` is a separation folder this package wrote: complete (``job.json``)
    or growing (``growing.json``), by its manifest's ``format``.

    What :func:`replacing_folder` and :class:`SeparationWriter` may replace or write into;
    a folder it does not recognise (a user's) is refused.
    """
    folder = Path(folder)
    for name, fmt in ((MANIFEST, FORMAT), (GROWING_HEADER, GROWING_FORMAT)):
        head = atomic.read_manifest(folder / name)
        if isinstance(head, dict) and head.get("format") == fmt:
            return True
    return False


@contextlib.contextmanager
def replacing_folder(folder: str | os.PathLike, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary folder beside ``folder``; move it to ``folder`` when the block succeeds.

    :func:`common.atomic.replacing_folder` for separation folders: write one into the
    yielded path (it does not exist yet: a :class:`SeparationWriter` creates it). A failure,
    an interrupt or a crash leaves either the previous folder, untouched, or the whole new
    one. An existing ``folder`` is replaced only if it is empty or a separation folder
    (:func:`is_separation_folder`); anything else (a user's folder, a file, a device) is
    refused with :class:`common.atomic.OutputError` naming it, before any work.

    Parameters
    ----------
    folder
        The separation folder to create or replace.
    overwrite
        Replace an existing ``folder`` (else ``FileExistsError``, checked before any work).
    """
    with atomic.replacing_folder(folder, ours=is_separation_folder, what="a separation folder",
                                 overwrite=overwrite) as new:
        yield new
