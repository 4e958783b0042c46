"""Image members through OpenImageIO: headers, band reads, colour decoding, writing.

Pixel types accepted: uint8, uint16, half and float (32-bit). Integer pixels are normalised
to [0, 1] (``v / 255``, ``v / 65535``). A map whose manifest ``colorspace`` is ``"srgb"``
must have integer pixels and is decoded to linear with the IEC 61966-2-1 transfer function;
``"linear"`` maps are taken as they are (float maps are always linear). Channels are read
as stored: alpha is never premultiplied on reading or writing (OpenImageIO's
``oiio:UnassociatedAlpha``), because a fourth channel may be a weight, not an opacity.

Reading is by row bands (scanline images) or by the tile rows covering a band (tiled
images), so a page is never decoded whole unless asked.

References
----------
.. [sRGB] IEC 61966-2-1:1999, section 5.2 (the sRGB electro-optical transfer function).
.. [OIIO] OpenImageIO documentation, "ImageInput" and "ImageOutput" classes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
from numpy.typing import NDArray

from .errors import DocumentError

__all__ = [
    "PIXEL_TYPES",
    "ImageHeader",
    "srgb_to_linear",
    "read_header",
    "BandReader",
    "decode",
    "write_image",
]

#: numpy dtype name -> OpenImageIO type name, for the pixel types a document may use.
PIXEL_TYPES = {"uint8": "uint8", "uint16": "uint16", "float16": "half", "float32": "float"}
_FORMAT_BY_EXTENSION = {".exr": "openexr", ".tif": "tiff", ".tiff": "tiff", ".png": "png"}
_OIIO_TO_NUMPY = {"uint8": np.uint8, "uint16": np.uint16, "half": np.float16, "float": np.float32}


def srgb_to_linear(v: NDArray[np.floating]) -> NDArray[np.float64]:
    """The sRGB EOTF [sRGB]: encoded values in [0, 1] to linear."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


# Integer sRGB maps are decoded through a lookup table: exact per code value, and cheap.
_SRGB_LUT = {np.dtype(np.uint8): srgb_to_linear(np.arange(256) / 255.0)}


def _srgb_lut(dtype: np.dtype) -> NDArray[np.float64]:
    if dtype not in _SRGB_LUT:
        _SRGB_LUT[dtype] = srgb_to_linear(np.arange(65536) / 65535.0)
    return _SRGB_LUT[dtype]


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header says, read before any pixel."""

    width: int
    height: int
    nchannels: int
    dtype: np.dtype
    tile_height: int  # 0 for scanline images
    x: int = 0
    y: int = 0


def _config() -> oiio.ImageSpec:
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    return config


def _oiio_error(inp: oiio.ImageInput | None = None) -> str:
    """Retrieve (and so clear) OpenImageIO's pending error messages, whatever their bytes."""
    parts = []
    for get in ((inp.geterror,) if inp is not None else ()) + (oiio.geterror,):
        try:
            parts.append(get())
        except UnicodeDecodeError:  # a corrupt file's bytes quoted in the message
            parts.append("(error message not decodable)")
    return " ".join(p for p in parts if p)


def _open(path: Path, source: str, member: str) -> oiio.ImageInput:
    inp = oiio.ImageInput.open(str(path), _config())
    if inp is None:
        err = _oiio_error() or "unknown format"
        raise DocumentError(source, member, f"not a readable image: {_short(err, path)}")
    return inp


def _short(err: str, path: Path) -> str:
    # OpenImageIO quotes the temporary file's path; the member name is what the user knows.
    return " ".join(err.replace(str(path), "<member>").split())[:200]


def read_header(path: Path, source: str, member: str) -> ImageHeader:
    """Open an image member's file and read its header only.

    Raises
    ------
    DocumentError
        If the file is not an image OpenImageIO reads, is a deep or volume image, or uses a
        pixel type other than uint8, uint16, half or float.
    """
    inp = _open(path, source, member)
    try:
        # OpenImageIO falls back to sniffing the content; the member's name must not lie.
        expected = _FORMAT_BY_EXTENSION.get(Path(member).suffix.lower())
        if expected is not None and inp.format_name() != expected:
            raise DocumentError(source, member, f"is a {inp.format_name()} image, but its name says {expected}")
        spec = inp.spec()
        if spec.deep or spec.depth > 1:
            raise DocumentError(source, member, "deep and volume images are not supported")
        fmt = str(spec.format)
        if fmt not in _OIIO_TO_NUMPY or any(str(t) != fmt for t in spec.channelformats):
            raise DocumentError(source, member, f"pixel type {fmt} is not one of uint8, uint16, half, float "
                                                "(the same for every channel)")
        return ImageHeader(spec.width, spec.height, spec.nchannels, np.dtype(_OIIO_TO_NUMPY[fmt]),
                           spec.tile_height if spec.tile_width else 0, spec.x, spec.y)
    finally:
        inp.close()


class BandReader:
    """Row bands of one image, in its own pixel type, keeping the file open between bands.

    Parameters
    ----------
    path : Path
        The extracted image file.
    header : ImageHeader
        Its header (from :func:`read_header`).
    source, member : str
        For messages.
    """

    def __init__(self, path: Path, header: ImageHeader, source: str, member: str) -> None:
        self.path, self.header, self.source, self.member = path, header, source, member
        self._inp = _open(path, source, member)
        self._cache: tuple[int, int, NDArray] | None = None  # last tile row band read

    def close(self) -> None:
        if self._inp is not None:
            self._inp.close()
            self._inp = None

    def __enter__(self) -> "BandReader":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def rows(self, y0: int, y1: int) -> NDArray:
        """Rows ``[y0, y1)`` as an array of shape ``(y1 - y0, width, nchannels)``."""
        h = self.header
        if not 0 <= y0 < y1 <= h.height:
            raise ValueError(f"row band [{y0}, {y1}) outside [0, {h.height})")
        if h.tile_height:
            return self._tiled_rows(y0, y1)
        data = self._inp.read_scanlines(0, 0, h.y + y0, h.y + y1, 0, 0, h.nchannels, oiio.UNKNOWN)
        return self._checked(data, y0, y1)

    def _tiled_rows(self, y0: int, y1: int) -> NDArray:
        # Tile reads must start and end on tile boundaries (or the image edge): read the tile
        # rows that cover the band, keep the last one, since consecutive bands share it.
        h = self.header
        th = h.tile_height
        t0 = (y0 // th) * th
        t1 = min(-(-y1 // th) * th, h.height)
        if self._cache is not None and self._cache[0] <= y0 and y1 <= self._cache[1]:
            c0, _, data = self._cache
            return data[y0 - c0:y1 - c0]
        data = self._inp.read_tiles(0, 0, h.x, h.x + h.width, h.y + t0, h.y + t1, 0, 1, 0, h.nchannels,
                                    oiio.UNKNOWN)
        data = self._checked(data, t0, t1)
        self._cache = (t0, t1, data)
        return data[y0 - t0:y1 - t0]

    def _checked(self, data: object, y0: int, y1: int) -> NDArray:
        h = self.header
        if data is None or not isinstance(data, np.ndarray):
            err = _oiio_error(self._inp) or "read failed"
            raise DocumentError(self.source, self.member,
                                f"rows {y0}-{y1 - 1} cannot be read (truncated or corrupt?): {_short(err, self.path)}")
        data = data.reshape(y1 - y0, h.width, h.nchannels)
        if data.dtype != h.dtype:
            raise DocumentError(self.source, self.member, f"read {data.dtype} pixels, header says {h.dtype}")
        return data


def decode(raw: NDArray, colorspace: str) -> NDArray[np.float64]:
    """Stored pixels to linear float64 values.

    Parameters
    ----------
    raw : ndarray
        uint8, uint16, float16 or float32 pixels.
    colorspace : {"srgb", "linear"}
        ``"srgb"`` needs integer pixels.
    """
    if raw.dtype.kind == "u":
        if colorspace == "srgb":
            return _srgb_lut(raw.dtype)[raw]
        return raw / float(np.iinfo(raw.dtype).max)
    if colorspace == "srgb":
        raise ValueError("an sRGB-encoded map must have integer (uint8 or uint16) pixels")
    return raw.astype(np.float64)


def write_image(path: str | os.PathLike, pixels: NDArray, colorspace: str = "linear") -> None:
    """Write ``pixels`` (H, W, C) to ``path`` in the format its extension names, bit-exact.

    EXR (half/float, ZIP compression), TIFF (any accepted type, ZIP) and PNG (uint8/uint16,
    1-4 channels). The colour space is recorded as ``oiio:ColorSpace`` metadata; the manifest
    remains the authority.

    Raises
    ------
    ValueError
        On a pixel type or channel count the format cannot hold exactly.
    """
    path = Path(path)
    arr = np.ascontiguousarray(pixels)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        raise ValueError(f"{path.name}: expected pixels of shape (H, W, C), got {arr.shape}")
    if arr.dtype.name not in PIXEL_TYPES:
        raise ValueError(f"{path.name}: pixel type {arr.dtype} is not one of {', '.join(PIXEL_TYPES)}")
    ext = path.suffix.lower()
    if ext == ".png" and (arr.dtype.kind != "u" or arr.shape[2] > 4):
        raise ValueError(f"{path.name}: PNG holds 1-4 channels of uint8/uint16, got {arr.shape[2]} of {arr.dtype}")
    if ext == ".exr" and arr.dtype.kind == "u":
        raise ValueError(f"{path.name}: EXR holds half or float pixels, got {arr.dtype}")
    h, w, c = arr.shape
    spec = oiio.ImageSpec(w, h, c, PIXEL_TYPES[arr.dtype.name])
    spec.attribute("oiio:UnassociatedAlpha", 1)
    spec.attribute("oiio:ColorSpace", "sRGB" if colorspace == "srgb" else "Linear")
    if ext in (".exr", ".tif", ".tiff"):
        spec.attribute("compression", "zip")
    if c > 4 or ext == ".exr":
        # Name channels neutrally: with "A" a reader could treat the 4th weight as alpha.
        spec.channelnames = tuple(("R", "G", "B")[i] if i < 3 and c <= 3 else f"c{i:02d}" for i in range(c))
        spec.alpha_channel = -1
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise ValueError(f"{path.name}: no image writer: {oiio.geterror()}")
    try:
        if not out.open(str(path), spec) or not out.write_image(arr):
            raise ValueError(f"{path.name}: cannot write: {out.geterror()}")
    finally:
        out.close()
