"""Document formats of the IPP front: what arrives, and the svBRDF document the engine gets.

- ``application/vnd.printerd.svbrdf+zip``: passed through as it is (the engine validates it);
- ``image/jpeg``, ``image/png`` (read with OpenImageIO) and ``image/pwg-raster`` (PWG 5102.4,
  decoded here): printed as a diffuse material per pixel, the pixel's sRGB colour as its
  base colour, with a finish (``printerd-finish``: ``matte`` or ``gloss``; without it,
  ``print-quality`` high means gloss), built with :func:`gamut.document.pbr_document` so it
  goes through the same mapping and halftoning as any document;
- ``application/octet-stream``: the format is found from the first bytes.

Compression ``gzip`` and ``deflate`` (RFC 1952, RFC 1951 or zlib's RFC 1950 wrapping) are
undone with a bound on the output, so a small bomb cannot fill memory.

A page is sized so that it fits the job's media: an image keeps its own resolution when it
has one and fits, else it is scaled down to the media; its pixels are then box-averaged to
less than twice the printer's dpi (finer detail cannot print). The pages of a multi-page PWG
raster document are printed one below the other on one sheet of the printer's continuous
media (a printerd job is one page).

References
----------
PWG 5102.4-2012, PWG Raster Format.
"""

from __future__ import annotations

import io
import os
import struct
import tempfile
import zipfile
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["FormatError", "SVBRDF", "detect", "decompress", "read_pwg_raster", "image_document", "to_svbrdf",
           "PWG_HEADER_BYTES"]

SVBRDF = "application/vnd.printerd.svbrdf+zip"
PWG_HEADER_BYTES = 1796
_MM_PER_INCH = 25.4


class FormatError(ValueError):
    """A document that is not what it says (or not anything printerd reads); one line."""


def detect(data: bytes) -> str | None:
    """The MIME type of ``data`` from its first bytes, or None."""
    if data.startswith(b"PK\x03\x04"):
        return SVBRDF
    if data.startswith(b"\xff\xd8\xff"):
        return "image/jpeg"
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "image/png"
    if data.startswith(b"RaS2"):
        return "image/pwg-raster"
    return None


def decompress(data: bytes, compression: str, limit: int) -> bytes:
    """``data`` with ``compression`` (``none``, ``gzip``, ``deflate``) undone, at most ``limit`` bytes.

    Raises
    ------
    FormatError
        Not valid compressed data, or more than ``limit`` bytes once decompressed.
    """
    if compression in ("", "none"):
        return data
    if compression == "gzip":
        wbits = 16 + zlib.MAX_WBITS
    elif compression == "deflate":
        # RFC 1951 raw deflate, or zlib-wrapped (RFC 1950) as many clients send it
        zlib_header = len(data) >= 2 and data[0] & 0x0F == 8 and (data[0] << 8 | data[1]) % 31 == 0
        wbits = zlib.MAX_WBITS if zlib_header else -zlib.MAX_WBITS
    else:
        raise FormatError(f"compression {compression!r} is not supported (none, gzip, deflate)")
    d = zlib.decompressobj(wbits)
    try:
        out = d.decompress(data, limit + 1)
    except zlib.error as exc:
        raise FormatError(f"the document is not {compression} data: {exc}") from None
    if len(out) > limit or d.unconsumed_tail:
        raise FormatError(f"the document is over {limit} bytes once decompressed")
    if not d.eof:
        raise FormatError(f"the {compression} data ends early (truncated document)")
    return out


# --------------------------------------------------------------------------- PWG raster


@dataclass(frozen=True)
class RasterPage:
    """One decoded page: sRGB pixels (H, W, 3) uint8 and its resolution."""

    pixels: NDArray[np.uint8]
    dpi: tuple[int, int]


def _u32(header: bytes, offset: int) -> int:
    return struct.unpack_from(">I", header, offset)[0]


def _decode_lines(data: memoryview, pos: int, height: int, bpl: int, bpp_bytes: int, white: int,
                  page: int) -> tuple[NDArray[np.uint8], int]:
    out = np.empty((height, bpl), dtype=np.uint8)
    y = 0
    n = len(data)
    while y < height:
        if pos >= n:
            raise FormatError(f"PWG raster page {page}: the data ends at line {y} of {height} (byte {pos})")
        repeat = data[pos] + 1
        pos += 1
        line = bytearray()
        while len(line) < bpl:
            if pos >= n:
                raise FormatError(f"PWG raster page {page}: the data ends inside line {y} (byte {pos})")
            c = data[pos]
            pos += 1
            if c == 128:  # the rest of the line is white (PWG 5102.4 section 4.3.1.3)
                line += bytes((white,)) * (bpl - len(line))
            elif c < 128:
                pixel = bytes(data[pos:pos + bpp_bytes])
                if len(pixel) < bpp_bytes:
                    raise FormatError(f"PWG raster page {page}: the data ends inside line {y} (byte {pos})")
                pos += bpp_bytes
                line += pixel * (c + 1)
            else:
                count = (257 - c) * bpp_bytes
                chunk = bytes(data[pos:pos + count])
                if len(chunk) < count:
                    raise FormatError(f"PWG raster page {page}: the data ends inside line {y} (byte {pos})")
                pos += count
                line += chunk
        if len(line) != bpl:
            raise FormatError(f"PWG raster page {page}: line {y} has {len(line)} bytes, not {bpl}")
        rows = min(repeat, height - y)
        out[y:y + rows] = np.frombuffer(bytes(line), dtype=np.uint8)
        y += rows
    return out, pos


def read_pwg_raster(data: bytes, *, max_pixels: int = 1 << 27) -> list[RasterPage]:
    """The pages of a PWG raster document (``sgray``/``srgb`` 8 or 16 bits, ``black`` 1 or 8
    bits, ``cmyk`` 8 bits, chunky order), as sRGB uint8.

    Raises
    ------
    FormatError
        Naming the page and byte where the stream is wrong.
    """
    view = memoryview(data)
    if bytes(view[:4]) != b"RaS2":
        raise FormatError("not a PWG raster document (no RaS2 sync word)")
    pos, total = 4, 0
    pages: list = []
    while pos < len(view):
        page = len(pages) + 1
        header = bytes(view[pos:pos + PWG_HEADER_BYTES])
        if len(header) < PWG_HEADER_BYTES:
            raise FormatError(f"PWG raster page {page}: the header ends at byte {len(view)} "
                              f"({PWG_HEADER_BYTES} bytes wanted from byte {pos})")
        if not header.startswith(b"PwgRaster\0"):
            raise FormatError(f"PWG raster page {page}: the header at byte {pos} does not start with PwgRaster")
        xdpi, ydpi = _u32(header, 276), _u32(header, 280)
        width, height = _u32(header, 372), _u32(header, 376)
        bpc, bpp, bpl = _u32(header, 384), _u32(header, 388), _u32(header, 392)
        order, space = _u32(header, 396), _u32(header, 400)
        pos += PWG_HEADER_BYTES
        if not (0 < width <= 1 << 16 and 0 < height <= 1 << 17 and 0 < xdpi <= 10000 and 0 < ydpi <= 10000):
            raise FormatError(f"PWG raster page {page}: bad size {width}x{height} at {xdpi}x{ydpi} dpi")
        total += width * height
        if total > max_pixels:
            raise FormatError(f"PWG raster: more than {max_pixels} pixels")
        if order != 0 or bpp not in (1, 8, 16, 24, 32, 48) or bpl != (width * bpp + 7) // 8:
            raise FormatError(f"PWG raster page {page}: {bpp} bits per pixel, order {order}, "
                              f"{bpl} bytes per line are not a chunky layout printerd reads")
        kinds = {(18, 8): "sgray", (18, 16): "sgray", (19, 24): "srgb", (19, 48): "srgb",
                 (3, 1): "black", (3, 8): "black", (6, 32): "cmyk", (1, 24): "srgb", (1, 48): "srgb"}
        kind = kinds.get((space, bpp))
        if kind is None:
            raise FormatError(f"PWG raster page {page}: colour space {space} at {bpp} bits per pixel "
                              "is not supported (sgray_8/16, srgb_8/16, black_1/8, cmyk_8)")
        white = 0 if kind in ("black", "cmyk") else 255
        unit = max(1, bpp // 8)
        raw, pos = _decode_lines(view, pos, height, bpl, unit, white, page)
        if kind == "black" and bpp == 1:
            grey = 255 - 255 * np.unpackbits(raw, axis=1)[:, :width]
            rgb = np.repeat(grey.astype(np.uint8)[:, :, None], 3, axis=2)
        elif kind == "black":
            rgb = np.repeat((255 - raw)[:, :, None], 3, axis=2)
        elif kind == "cmyk":
            c = raw.reshape(height, width, 4).astype(np.float64) / 255
            rgb = np.round(255 * (1 - c[..., :3]) * (1 - c[..., 3:4])).astype(np.uint8)
        else:
            channels = 1 if kind == "sgray" else 3
            if bpc == 16 or bpp in (16, 48):
                v = (raw.reshape(height, width * channels * 2).view(">u2") >> 8).astype(np.uint8)
            else:
                v = raw
            v = v.reshape(height, width, channels)
            rgb = np.repeat(v, 3, axis=2) if channels == 1 else v
        pages.append(RasterPage(np.ascontiguousarray(rgb), (xdpi, ydpi)))
    if not pages:
        raise FormatError("PWG raster: no pages")
    return pages


# --------------------------------------------------------------------------- images
def read_image(data: bytes, kind: str) -> tuple[NDArray[np.uint8], float | None]:
    """A JPEG or PNG as sRGB uint8 (H, W, 3) and its resolution in ppi when it states one."""
    import OpenImageIO as oiio

    suffix = ".jpg" if kind == "image/jpeg" else ".png"
    with tempfile.NamedTemporaryFile(suffix=suffix) as f:
        f.write(data)
        f.flush()
        inp = oiio.ImageInput.open(f.name)
        if inp is None:
            raise FormatError(f"not a readable {kind} image: {oiio.geterror().strip() or 'unknown error'}")
        try:
            spec = inp.spec()
            if spec.width * spec.height > 1 << 27:
                raise FormatError(f"the image is {spec.width}x{spec.height} pixels; at most {1 << 27} are read")
            pixels = inp.read_image(0, 0, 0, min(spec.nchannels, 4), "uint8")
            if pixels is None or not isinstance(pixels, np.ndarray):
                raise FormatError(f"{kind} image: {inp.geterror().strip() or 'cannot read the pixels'}")
            res = spec.get_float_attribute("XResolution", 0.0)
            unit = spec.get_string_attribute("ResolutionUnit", "")
        finally:
            inp.close()
    pixels = pixels.reshape(spec.height, spec.width, -1)
    if pixels.shape[2] in (2, 4):  # alpha: composite over white paper
        alpha = pixels[..., -1:].astype(np.float64) / 255
        colour = pixels[..., :-1].astype(np.float64)
        pixels = np.round(colour * alpha + 255 * (1 - alpha)).astype(np.uint8)
    if pixels.shape[2] == 1:
        pixels = np.repeat(pixels, 3, axis=2)
    ppi = None
    if res > 0:
        ppi = res * 2.54 if unit in ("cm", "centimeter") else res if unit in ("in", "inch", "") else None
    return np.ascontiguousarray(pixels[..., :3]), ppi


def _box_down(pixels: NDArray[np.uint8], k: int) -> NDArray[np.uint8]:
    if k <= 1:
        return pixels
    h, w = (pixels.shape[0] // k) * k, (pixels.shape[1] // k) * k
    if h == 0 or w == 0:
        return pixels
    # k strided additions of whole rows, then of whole columns: many times faster than a
    # reduction over the reshaped axes (1, 3)
    p = pixels[:h, :w]
    rows = p[0::k].astype(np.uint32)
    for i in range(1, k):
        rows += p[i::k]
    block = rows[:, 0::k].copy()
    for j in range(1, k):
        block += rows[:, j::k]
    return ((block + (k * k) // 2) // (k * k)).astype(np.uint8)


def image_document(pixels: NDArray[np.uint8], ppi: float | None, *, media_mm: tuple[float, float],
                   printer_dpi: int, finish: str = "matte", title: str = ""):
    """The svBRDF document printing sRGB ``pixels`` as a diffuse material with ``finish``.

    The page fits ``media_mm`` (width, height): the image's own ``ppi`` when it states one
    and fits, else the resolution that fits it to the media. Pixels are box-averaged down
    to less than twice ``printer_dpi`` (an integer factor, so no pixel is invented).
    """
    from gamut.document import Page, pbr_document

    from .attributes import FINISHES

    if finish not in FINISHES:
        raise FormatError(f"printerd-finish {finish!r}: one of {', '.join(FINISHES)}")
    h, w = pixels.shape[:2]
    fit = max(w / (media_mm[0] / _MM_PER_INCH), h / (media_mm[1] / _MM_PER_INCH))
    ppi = max(float(ppi or 72.0), fit)
    k = int(ppi // printer_dpi)
    if k >= 2:
        pixels = _box_down(pixels, k)
        ppi /= k
    page = Page.from_pixels(pixels.shape[1], pixels.shape[0], ppi)
    return pbr_document(page, base_color=np.ascontiguousarray(pixels), metallic_factor=0.0,
                        roughness_factor=FINISHES[finish],
                        description=(f"{title}: " if title else "") + f"an image printed {finish}")


def _document_bytes(doc) -> bytes:
    from gamut.document import save

    fd, name = tempfile.mkstemp(suffix=".svbrdf")
    os.close(fd)
    try:
        save(doc, name)
        with open(name, "rb") as f:
            return f.read()
    finally:
        os.unlink(name)


def to_svbrdf(data: bytes, document_format: str, *, media_mm: tuple[float, float], printer_dpi: int,
              finish: str = "matte", title: str = "") -> tuple[bytes, str]:
    """``data`` as an svBRDF document's bytes, and the format it was found to be.

    Raises
    ------
    FormatError
        An unsupported format, or a document that is not what its format says.
    """
    kind = document_format
    if kind == "application/octet-stream":
        kind = detect(data) or ""
        if not kind:
            raise FormatError("application/octet-stream: not an svBRDF document, JPEG, PNG or PWG raster "
                              f"(first bytes {data[:8].hex(' ')})")
    if kind == SVBRDF:
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as z:
                z.getinfo("manifest.json")
        except (zipfile.BadZipFile, KeyError, OSError, ValueError) as exc:
            raise FormatError(f"{SVBRDF}: not an svBRDF document ({exc})") from None
        return data, kind
    if kind == "image/pwg-raster":
        pages = read_pwg_raster(data)
        dpi = pages[0].dpi
        width = max(p.pixels.shape[1] for p in pages)
        stack = np.full((sum(p.pixels.shape[0] for p in pages), width, 3), 255, dtype=np.uint8)
        y = 0
        for p in pages:
            stack[y:y + p.pixels.shape[0], :p.pixels.shape[1]] = p.pixels
            y += p.pixels.shape[0]
        media = (media_mm[0], max(media_mm[1], stack.shape[0] / dpi[1] * _MM_PER_INCH))
        doc = image_document(stack, float(dpi[0]), media_mm=media, printer_dpi=printer_dpi, finish=finish,
                             title=title)
    elif kind in ("image/jpeg", "image/png"):
        detected = detect(data)
        if detected != kind:
            raise FormatError(f"{kind}: the data is {detected or 'something else'} "
                              f"(first bytes {data[:8].hex(' ')})")
        pixels, ppi = read_image(data, kind)
        doc = image_document(pixels, ppi, media_mm=media_mm, printer_dpi=printer_dpi, finish=finish, title=title)
    else:
        raise FormatError(f"document-format {document_format!r} is not supported")
    return _document_bytes(doc), kind
