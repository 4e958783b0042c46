"""printerd.fronts.ipp.formats: PWG raster decoded as Ghostscript rendered it (checked against the same
page rendered to PNG and read with OpenImageIO), images as diffuse documents that load, bounded
decompression, detection of application/octet-stream."""

from __future__ import annotations

import gzip
import struct
import zlib

import numpy as np
import pytest

from gamut.document import load
from printerd.fronts.ipp.formats import PWG_HEADER_BYTES, FormatError, decompress, detect, read_pwg_raster, to_svbrdf

from tests.ipp_util import HAVE_GS, _gs, _page_ps, pwg_raster, write_jpeg


@pytest.mark.skipif(not HAVE_GS, reason="Ghostscript renders the reference pages")
@pytest.mark.parametrize("raster_type, device", [("srgb_8", "png16m"), ("sgray_8", "pnggray")])
def test_pwg_raster_decodes_to_the_pixels_ghostscript_rendered(tmp_path, raster_type, device):
    import OpenImageIO as oiio

    ps = tmp_path / "page.ps"
    ps.write_text(_page_ps("4x6", 2, colour=True))
    raster = read_pwg_raster(pwg_raster(ps, tmp_path / "page.pwg", 72, raster_type).read_bytes())
    assert len(raster) == 2
    _gs([f"-sDEVICE={device}", "-r72", "-sOutputFile=ref-%d.png", str(ps)], tmp_path)
    for n, page in enumerate(raster, start=1):
        ref = oiio.ImageBuf(str(tmp_path / f"ref-{n}.png")).get_pixels(oiio.UINT8)
        ref = np.repeat(ref, 3, axis=2) if ref.shape[2] == 1 else ref
        assert page.dpi == (72, 72) and page.pixels.shape == ref.shape == (432, 288, 3)
        np.testing.assert_array_equal(page.pixels, ref)
        assert len(np.unique(page.pixels.reshape(-1, 3), axis=0)) > 2  # not a blank page


def _pwg(width: int, height: int, lines: bytes, space: int = 18, bpp: int = 8) -> bytes:
    header = bytearray(PWG_HEADER_BYTES)
    header[0:10] = b"PwgRaster\0"
    for offset, value in ((276, 300), (280, 300), (372, width), (376, height), (384, 8), (388, bpp),
                          (392, width * bpp // 8), (396, 0), (400, space)):
        struct.pack_into(">I", header, offset, value)
    return b"RaS2" + bytes(header) + lines


def test_pwg_raster_runs_literals_line_repeats_and_fill_to_white():
    # line 1 (repeated twice): 3 x 0x10 then the literals 0x20 0x30; line 3: 0x40, then white
    lines = b"\x01" + b"\x02\x10" + b"\xff\x20\x30" + b"\x00" + b"\x00\x40\x80"
    page = read_pwg_raster(_pwg(5, 3, lines))[0]
    grey = page.pixels[..., 0]
    np.testing.assert_array_equal(grey, [[16, 16, 16, 32, 48], [16, 16, 16, 32, 48], [64, 255, 255, 255, 255]])


@pytest.mark.parametrize("cut", [PWG_HEADER_BYTES // 2, PWG_HEADER_BYTES + 4 + 3])
def test_a_truncated_pwg_raster_names_the_page_and_byte(cut):
    data = _pwg(5, 3, b"\x01\x02\x10\xff\x20\x30\x00\x00\x40\x80")[:cut]
    with pytest.raises(FormatError, match=r"page 1: .*byte"):
        read_pwg_raster(data)


def test_images_become_diffuse_documents_that_load_with_the_finish(tmp_path):
    jpeg = write_jpeg(tmp_path / "p.jpg", 40, 20).read_bytes()
    for finish in ("matte", "gloss"):
        doc, kind = to_svbrdf(jpeg, "application/octet-stream", media_mm=(100.0, 150.0), printer_dpi=100,
                              finish=finish)
        assert kind == "image/jpeg"
        (tmp_path / f"{finish}.svbrdf").write_bytes(doc)
        loaded = load(tmp_path / f"{finish}.svbrdf")
        m = loaded.manifest
        assert (m.page.width_px, m.page.height_px) == (40, 20) and m.form == "pbr"
        assert m.pbr.metallic_factor == 0.0
        assert m.pbr.roughness_factor == {"matte": 0.8, "gloss": 0.15}[finish]
    # a large image is fitted to the media and box-filtered to below twice the printer's dpi
    big = write_jpeg(tmp_path / "big.jpg", 1200, 600).read_bytes()
    doc, _ = to_svbrdf(big, "image/jpeg", media_mm=(101.6, 152.4), printer_dpi=100)
    (tmp_path / "big.svbrdf").write_bytes(doc)
    page = load(tmp_path / "big.svbrdf").manifest.page
    assert page.width_mm <= 101.6 + 1 and 100 <= page.ppi < 200


def test_an_svbrdf_document_passes_through_unchanged(tmp_path):
    from gamut.document import save
    from gamut.document.examples import card

    save(card(ppi=10.0), tmp_path / "c.svbrdf")
    data = (tmp_path / "c.svbrdf").read_bytes()
    assert detect(data) == "application/vnd.printerd.svbrdf+zip"
    assert to_svbrdf(data, "application/octet-stream", media_mm=(1, 1), printer_dpi=100) == (
        data, "application/vnd.printerd.svbrdf+zip")


def test_unknown_and_mislabelled_documents_are_refused_in_one_line():
    with pytest.raises(FormatError, match="first bytes 25 50 44 46"):
        to_svbrdf(b"%PDF-1.7 ...", "application/octet-stream", media_mm=(1, 1), printer_dpi=100)
    with pytest.raises(FormatError, match="image/png: the data is image/jpeg"):
        to_svbrdf(b"\xff\xd8\xff\xe0rest", "image/png", media_mm=(1, 1), printer_dpi=100)


def test_decompression_undoes_gzip_raw_and_zlib_deflate_within_a_bound():
    data = bytes(range(256)) * 64
    raw = zlib.compressobj(9, zlib.DEFLATED, -15)
    assert decompress(gzip.compress(data), "gzip", len(data)) == data
    assert decompress(raw.compress(data) + raw.flush(), "deflate", len(data)) == data
    assert decompress(zlib.compress(data), "deflate", len(data)) == data
    bomb = gzip.compress(b"\0" * (10 << 20))
    with pytest.raises(FormatError, match="over 1048576 bytes"):
        decompress(bomb, "gzip", 1 << 20)
    with pytest.raises(FormatError, match="truncated"):
        decompress(gzip.compress(data)[:-12], "gzip", len(data))
    with pytest.raises(FormatError, match="not gzip"):
        decompress(b"plain text", "gzip", 100)
