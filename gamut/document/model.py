"""The :class:`Document`: a validated svBRDF document, read band by band.

A document is a manifest plus its image members (in memory, or extracted files read through
OpenImageIO) and curve tables. Every check that needs only headers runs when the document is
built; pixel values are checked as bands are read (and for the whole page by
:meth:`Document.check_pixels`, which :func:`gamut.document.load` runs by default).

Curves are never materialised for the whole page unless :meth:`Document.curves` is asked:
:meth:`Document.iter_bands` decodes the maps a few rows at a time and converts each band.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gamut.reflectance import check_curves

from .errors import DocumentError
from .images import BandReader, ImageHeader, decode
from .manifest import parse_manifest
from .schema import FORMAT_VERSION, Manifest, MapRef, Material
from .materials import material_curves
from .pbr import PBR_ROLE_CHANNELS, pbr_curves, pbr_curves_distinct, pbr_inputs

__all__ = ["BAND_BYTES", "FileImage", "Document"]

#: Target size of one band of float64 curves; :meth:`Document.iter_bands` picks its rows
#: from it so memory stays flat whatever the page size.
BAND_BYTES = 64 << 20
_FLOAT64 = np.dtype(np.float64)


@dataclass(frozen=True)
class FileImage:
    """An image member extracted to ``path``, with its header already read."""

    path: Path
    header: ImageHeader


class _ArrayReader:
    def __init__(self, pixels: NDArray) -> None:
        self.pixels = pixels

    def rows(self, y0: int, y1: int) -> NDArray:
        return self.pixels[y0:y1]

    def close(self) -> None:
        pass


def _array_header(pixels: NDArray) -> ImageHeader:
    return ImageHeader(pixels.shape[1], pixels.shape[0], pixels.shape[2], pixels.dtype, 0)


class Document:
    """A validated svBRDF document.

    Parameters
    ----------
    manifest : Manifest
        The parsed manifest (:func:`gamut.document.manifest.parse_manifest`).
    images : mapping member -> ndarray (H, W, C) or FileImage
        Every image member the manifest names. Arrays are uint8, uint16, float16 or float32
        (a 2-D array is one channel) and are stored as they are by :func:`save`.
    tables : mapping member -> ndarray (n_theta, 3)
        Every curve-table member the manifest names.
    source : str
        Name used in messages (the file name for loaded documents).

    Raises
    ------
    DocumentError
        When a member is missing or an image has the wrong size, channel count, pixel type
        or colour space for its role.
    """

    def __init__(self, manifest: Manifest, images: Mapping[str, NDArray | FileImage],
                 tables: Mapping[str, NDArray] | None = None, source: str = "<memory>") -> None:
        # Re-validated, so a hand-built Manifest obeys exactly the rules a parsed one does.
        self.manifest = parse_manifest(manifest.to_dict(), source)
        self.source = source
        self._tmpdir: Path | None = None
        self._images: dict[str, NDArray | FileImage] = {}
        self._headers: dict[str, ImageHeader] = {}
        manifest = self.manifest
        for member, role in manifest.image_members().items():
            if member not in images:
                raise DocumentError(source, member, f"missing from the archive (needed by {role})")
            img = images[member]
            if isinstance(img, FileImage):
                header = img.header
            else:
                img = np.asarray(img)
                if img.ndim == 2:
                    img = img[:, :, None]
                if img.ndim != 3 or img.dtype.name not in ("uint8", "uint16", "float16", "float32"):
                    raise DocumentError(source, member, f"expected (H, W, C) pixels of uint8, uint16, float16 or "
                                                        f"float32, got shape {img.shape} of {img.dtype}")
                header = _array_header(img)
            self._images[member] = img
            self._headers[member] = header
        for ref, role, channels in self._refs():
            self._check_image(ref, role, channels)
        tables = dict(tables or {})
        self._tables: dict[str, NDArray[np.float64]] = {}
        for member, role in manifest.table_members().items():
            if member not in tables:
                raise DocumentError(source, member, f"missing from the archive (needed by {role})")
            table = np.asarray(tables[member], dtype=np.float64)
            if table.shape != (manifest.n_theta, 3):
                raise DocumentError(source, member, f"shape {table.shape}, expected ({manifest.n_theta}, 3)")
            try:
                check_curves(table, name="curves", n_theta=manifest.n_theta)
            except ValueError as exc:
                raise DocumentError(source, member, str(exc)) from None
            self._tables[member] = table
        self._basis_curves: NDArray[np.float64] | None = None

    # ------------------------------------------------------------------------------------------
    # structure

    def _refs(self) -> list[tuple[MapRef, str, tuple[int, ...]]]:
        """(map, role, allowed channel counts) for every map the manifest uses."""
        m = self.manifest
        out: list[tuple[MapRef, str, tuple[int, ...]]] = []
        if m.basis is not None:
            for i, w in enumerate(m.basis.weights):
                out.append((MapRef(w.member, w.colorspace), f"weights[{i}]", (len(w.materials),)))
        if m.pbr is not None:
            for role, ref in m.pbr.maps().items():
                out.append((ref, f"pbr.{role}", PBR_ROLE_CHANNELS[role]))
        return out

    def _check_image(self, ref: MapRef, role: str, channels: tuple[int, ...]) -> None:
        h = self._headers[ref.member]
        page = self.manifest.page
        fail = lambda what: DocumentError(self.source, ref.member, what)  # noqa: E731
        if (h.width, h.height) != (page.width_px, page.height_px):
            raise fail(f"{h.width} x {h.height} pixels, the page is {page.width_px} x {page.height_px}")
        if channels and h.nchannels not in channels:
            raise fail(f"{h.nchannels} channel(s), {role} needs {' or '.join(map(str, channels))}")
        if not channels:  # a scalar map
            if ref.channel is None and h.nchannels != 1:
                raise fail(f"{h.nchannels} channels, {role} needs 1 (or a 'channel' index in the manifest)")
            if ref.channel is not None and ref.channel >= h.nchannels:
                raise fail(f"{role}.channel {ref.channel} but the image has {h.nchannels} channel(s)")
        if ref.colorspace == "srgb" and h.dtype.kind != "u":
            raise fail(f"{h.dtype} pixels cannot be sRGB-encoded ({role}.colorspace): "
                       "float maps are linear, say 'linear'")

    @property
    def width(self) -> int:
        return self.manifest.page.width_px

    @property
    def height(self) -> int:
        return self.manifest.page.height_px

    @property
    def ppi(self) -> float:
        return self.manifest.page.ppi

    @property
    def size_mm(self) -> tuple[float, float]:
        """(width, height) in millimetres."""
        return (self.manifest.page.width_mm, self.manifest.page.height_mm)

    @property
    def form(self) -> str:
        """``"basis"`` (materials + weight maps) or ``"pbr"`` (texture set)."""
        return self.manifest.form

    @property
    def n_theta(self) -> int:
        return self.manifest.n_theta

    @property
    def materials(self) -> tuple[Material, ...]:
        """Basis materials in weight order (empty for a PBR document)."""
        return self.manifest.basis.materials if self.manifest.basis is not None else ()

    @property
    def basis_curves(self) -> NDArray[np.float64]:
        """Curves of the basis materials, shape (M, n_theta, 3) (basis form only)."""
        if self.manifest.basis is None:
            raise ValueError(f"{self.source}: a {self.form} document has no basis materials")
        if self._basis_curves is None:
            self._basis_curves = np.stack([material_curves(m, self.n_theta, self._tables)
                                           for m in self.manifest.basis.materials])
            self._basis_curves.setflags(write=False)
        return self._basis_curves

    def image_header(self, member: str) -> ImageHeader:
        return self._headers[member]

    def image_pixels(self, member: str) -> NDArray:
        """The stored pixels of an image member, whole, in their own type (H, W, C)."""
        img = self._images[member]
        if isinstance(img, FileImage):
            with BandReader(img.path, img.header, self.source, member) as reader:
                return reader.rows(0, img.header.height)
        return img

    def table(self, member: str) -> NDArray[np.float64]:
        return self._tables[member]

    # ------------------------------------------------------------------------------------------
    # bands

    def default_rows(self) -> int:
        """Rows per band so one band of float64 curves is about :data:`BAND_BYTES`."""
        per_row = self.width * self.n_theta * 3 * 8
        return max(1, min(self.height, BAND_BYTES // per_row))

    def _open_readers(self) -> dict[str, BandReader | _ArrayReader]:
        readers: dict[str, BandReader | _ArrayReader] = {}
        try:
            for member, img in self._images.items():
                readers[member] = (BandReader(img.path, img.header, self.source, member)
                                   if isinstance(img, FileImage) else _ArrayReader(img))
        except BaseException:
            for r in readers.values():
                r.close()
            raise
        return readers

    def _check_band(self, y0: int, y1: int) -> None:
        if not (isinstance(y0, (int, np.integer)) and isinstance(y1, (int, np.integer))
                and 0 <= y0 < y1 <= self.height):
            raise ValueError(f"{self.source}: row band [{y0}, {y1}) is not inside [0, {self.height})")

    def _weights(self, readers: Mapping[str, BandReader | _ArrayReader], y0: int, y1: int) -> NDArray[np.float64]:
        basis = self.manifest.basis
        order = {m.name: i for i, m in enumerate(basis.materials)}
        out = np.empty((y1 - y0, self.width, len(order)), dtype=np.float64)
        for wm in basis.weights:
            values = decode(readers[wm.member].rows(y0, y1), "linear")
            bad = ~(values >= 0.0) | ~np.isfinite(values)
            if bad.any():
                y, x, c = np.unravel_index(int(np.argmax(bad)), bad.shape)
                raise DocumentError(self.source, wm.member, f"weight of {wm.materials[c]!r} at pixel "
                                                            f"(x={x}, y={y0 + y}) is {float(values[y, x, c])!r}: "
                                                            "weights must be finite and non-negative")
            for c, name in enumerate(wm.materials):
                out[..., order[name]] = values[..., c]
        total = out.sum(axis=-1)
        tol = basis.weight_tolerance
        off = np.abs(total - 1.0) > tol
        if off.any():
            y, x = np.unravel_index(int(np.argmax(off)), off.shape)
            members = ", ".join(w.member for w in basis.weights)
            raise DocumentError(self.source, members, f"weights at pixel (x={x}, y={y0 + y}) sum to "
                                                      f"{total[y, x]:.6g}, not 1 within weight_tolerance {tol:g} "
                                                      f"({int(off.sum())} pixel(s) in rows {y0}-{y1 - 1})")
        out /= total[..., None]
        return out

    def _pbr_bands(self, readers: Mapping[str, BandReader | _ArrayReader], y0: int, y1: int
                   ) -> dict[str, NDArray[np.float64]]:
        bands = {}
        for role, ref in self.manifest.pbr.maps().items():
            raw = readers[ref.member].rows(y0, y1)
            if role == "specular_glossiness" and ref.colorspace == "srgb":
                # RGB carries the sRGB-encoded specular colour, A the linear glossiness.
                bands[role] = np.concatenate([decode(raw[..., :3], "srgb"), decode(raw[..., 3:], "linear")], axis=-1)
            else:
                bands[role] = decode(raw, ref.colorspace)
        return bands

    def _curves(self, readers: Mapping[str, BandReader | _ArrayReader], y0: int, y1: int,
                dtype: np.dtype = _FLOAT64) -> NDArray[np.floating]:
        if self.manifest.basis is not None:
            w = self._weights(readers, y0, y1)
            bases = self.basis_curves
            m = bases.shape[0]
            # One (pixels x M) @ (M x n_theta*3) product: the band is memory-bound, not FLOP-bound.
            flat = w.reshape(-1, m).astype(dtype, copy=False) @ bases.reshape(m, -1).astype(dtype, copy=False)
            return flat.reshape(w.shape[:2] + bases.shape[1:])
        return pbr_curves(self.manifest.pbr, self._pbr_bands(readers, y0, y1), (y1 - y0, self.width),
                          self.n_theta, self.source, y0, dtype)

    def weights_band(self, y0: int, y1: int) -> NDArray[np.float64]:
        """Normalised basis weights of rows ``[y0, y1)``, shape (rows, W, M) (basis form only).

        Raises
        ------
        DocumentError
            For a negative or non-finite weight, or weights not summing to 1 within the
            manifest's ``weight_tolerance`` (naming the first such pixel).
        """
        if self.manifest.basis is None:
            raise ValueError(f"{self.source}: a {self.form} document has no weight maps")
        self._check_band(y0, y1)
        readers = self._open_readers()
        try:
            return self._weights(readers, y0, y1)
        finally:
            for r in readers.values():
                r.close()

    def curves_band(self, y0: int, y1: int, dtype: type = np.float64) -> NDArray[np.floating]:
        """theta_h curves of rows ``[y0, y1)``, shape (rows, W, n_theta, 3).

        ``dtype`` float64 (default) or float32, which halves the band's memory traffic and
        agrees with float64 to a few float32 ulps (PBR curves are evaluated in float64 and
        rounded; basis weights and curves are combined in float32).
        """
        self._check_band(y0, y1)
        dtype = _curve_dtype(dtype)
        readers = self._open_readers()
        try:
            return self._curves(readers, y0, y1, dtype)
        finally:
            for r in readers.values():
                r.close()

    def curves_band_distinct(self, y0: int, y1: int,
                             dtype: type = np.float64) -> tuple[NDArray[np.floating], NDArray[np.int64]]:
        """The distinct curves of rows ``[y0, y1)`` and each pixel's row in them.

        ``curves_band(y0, y1)`` is ``curves[inverse]`` reshaped to (rows, W, n_theta, 3):
        a PBR document's texels repeat (8-bit maps), so per-pixel work done on ``curves``
        (D, n_theta, 3) is done once per distinct curve. A basis document returns every
        pixel's curve (``inverse`` the identity).
        """
        self._check_band(y0, y1)
        dtype = _curve_dtype(dtype)
        readers = self._open_readers()
        try:
            if self.manifest.basis is not None:
                curves = self._curves(readers, y0, y1, dtype)
                n = (y1 - y0) * self.width
                return curves.reshape((n,) + curves.shape[2:]), np.arange(n, dtype=np.int64)
            return pbr_curves_distinct(self.manifest.pbr, self._pbr_bands(readers, y0, y1), (y1 - y0, self.width),
                                       self.n_theta, self.source, y0, dtype)
        finally:
            for r in readers.values():
                r.close()

    def _iter(self, what, rows: int | None) -> Iterator[tuple[int, NDArray[np.float64]]]:
        rows = self.default_rows() if rows is None else int(rows)
        if rows < 1:
            raise ValueError(f"rows per band must be positive, got {rows}")
        readers = self._open_readers()
        try:
            for y0 in range(0, self.height, rows):
                y1 = min(y0 + rows, self.height)
                yield y0, what(readers, y0, y1)
        finally:
            for r in readers.values():
                r.close()

    def iter_bands(self, rows: int | None = None, dtype: type = np.float64
                   ) -> Iterator[tuple[int, NDArray[np.floating]]]:
        """Yield ``(y0, curves)`` for consecutive row bands covering the page.

        ``curves`` has shape (rows, W, n_theta, 3) (the last band may be shorter), in
        ``dtype`` (float64 or float32, as :meth:`curves_band`); files stay open between
        bands, so each map is decoded once, in order. ``rows`` defaults to
        :meth:`default_rows` (for float64; twice as many rows fit the same bytes in float32).
        """
        dtype = _curve_dtype(dtype)
        return self._iter(lambda readers, y0, y1: self._curves(readers, y0, y1, dtype), rows)

    def iter_weight_bands(self, rows: int | None = None) -> Iterator[tuple[int, NDArray[np.float64]]]:
        """Yield ``(y0, weights)`` bands (rows, W, M) of a basis document."""
        if self.manifest.basis is None:
            raise ValueError(f"{self.source}: a {self.form} document has no weight maps")
        return self._iter(self._weights, rows)

    def basis_weights(self) -> NDArray[np.float64]:
        """The whole page's normalised weights (H, W, M) (basis form; M values a pixel, not curves)."""
        return self.weights_band(0, self.height)

    def curves(self, dtype: type = np.float64) -> NDArray[np.floating]:
        """The whole page's curves (H, W, n_theta, 3): for small documents only."""
        return self.curves_band(0, self.height, dtype)

    def check_pixels(self, rows: int | None = None) -> None:
        """Read every map once, band by band, and check its values (no curves computed).

        Raises
        ------
        DocumentError
            At the first bad value (see :meth:`weights_band` and :mod:`gamut.document.pbr`).
        """
        if self.manifest.basis is not None:
            check = self._weights
            per_row = self.width * len(self.materials) * 8
        else:
            def check(readers, y0, y1):
                pbr_inputs(self.manifest.pbr, self._pbr_bands(readers, y0, y1), (y1 - y0, self.width),
                           self.source, y0)
            per_row = self.width * 4 * 8 * 4
        rows = rows or max(1, min(self.height, BAND_BYTES // per_row))
        for _ in self._iter(check, rows):
            pass

    # ------------------------------------------------------------------------------------------
    # lifetime

    def close(self) -> None:
        """Delete the extracted members of a loaded document (idempotent)."""
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def __enter__(self) -> "Document":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"Document({self.source!r}, {self.width}x{self.height} px, {self.ppi:g} ppi, "
                f"form={self.form!r}, n_theta={self.n_theta})")

    def info(self) -> dict[str, object]:
        """The summary as plain JSON-able data (for ``printerctl validate --json``, the daemon)."""
        d: dict[str, object] = {
            "file": self.source, "version": FORMAT_VERSION, "width_px": self.width, "height_px": self.height,
            "ppi": self.ppi, "width_mm": self.size_mm[0], "height_mm": self.size_mm[1], "n_theta": self.n_theta,
            "form": self.form, "description": self.manifest.description,
        }
        if self.manifest.basis is not None:
            d["materials"] = [m.to_dict() for m in self.materials]
        else:
            d["workflow"] = self.manifest.pbr.workflow
            d["maps"] = {role: {"member": ref.member, "colorspace": ref.colorspace,
                                "channels": self._headers[ref.member].nchannels,
                                "pixel_type": self._headers[ref.member].dtype.name}
                         for role, ref in self.manifest.pbr.maps().items()}
        return d

    def summary(self) -> list[str]:
        """Human-readable lines: size, resolution, form, materials or maps."""
        w_mm, h_mm = self.size_mm
        lines = [f"{self.source}: svBRDF document, format version {FORMAT_VERSION}",
                 f"  page: {self.width} x {self.height} px, {self.ppi:g} ppi, {w_mm:.2f} x {h_mm:.2f} mm",
                 f"  n_theta: {self.n_theta}"]
        if self.manifest.basis is not None:
            lines.append(f"  form: basis ({len(self.materials)} materials)")
            for m in self.materials:
                how = f"table {m.table}" if m.table else f"{m.model} {_params(m.params)}"
                lines.append(f"    {m.name}: {how}")
        else:
            pbr = self.manifest.pbr
            lines.append(f"  form: pbr ({pbr.workflow})")
            for role, ref in pbr.maps().items():
                h = self._headers[ref.member]
                lines.append(f"    {role}: {ref.member} ({h.width}x{h.height}, {h.nchannels} ch {h.dtype}, "
                             f"{ref.colorspace})")
        return lines


def _curve_dtype(dtype: type) -> np.dtype:
    dt = np.dtype(dtype)
    if dt not in (np.float64, np.float32):
        raise ValueError(f"curves are float64 or float32, not {dt}")
    return dt


def _params(params: Mapping[str, object]) -> str:
    def fmt(v: object) -> str:
        if isinstance(v, tuple):
            return "(" + ", ".join(f"{x:g}" for x in v) + ")"
        return f"{v:g}" if isinstance(v, float) else str(v)

    return ", ".join(f"{k}={fmt(v)}" for k, v in params.items())
