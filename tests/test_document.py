"""gamut.document: round trips, band reading, and the curves checked independently."""

from __future__ import annotations

import zipfile

import colour
import numpy as np
import OpenImageIO as oiio
import pytest
from PIL import Image

from gamut import reflectance
from gamut.document import (
    Document,
    DocumentError,
    Manifest,
    MapRef,
    Page,
    SpecularGlossiness,
    basis_document,
    load,
    parse_manifest,
    pbr_document,
    save,
)
from gamut.document.images import srgb_to_linear, write_image

RNG = np.random.default_rng(5)
PAGE = Page.from_pixels(37, 23, 150)  # odd sizes: bands do not divide the page evenly


def _random_weights(h: int, w: int, m: int, dtype=np.float32) -> np.ndarray:
    x = RNG.random((h, w, m))
    x /= x.sum(axis=-1, keepdims=True)
    return x.astype(dtype)


def _brute_basis_curves(weights: np.ndarray, bases: np.ndarray) -> np.ndarray:
    """Sum over materials pixel by pixel, with weights normalised in float64 (no einsum)."""
    h, w, m = weights.shape
    out = np.zeros((h, w) + bases.shape[1:])
    for y in range(h):
        for x in range(w):
            wp = weights[y, x].astype(np.float64)
            wp = wp / wp.sum()
            for k in range(m):
                out[y, x] += wp[k] * bases[k]
    return out


@pytest.fixture
def basis_doc() -> Document:
    gold = reflectance.ward([0.1, 0.08, 0.02], [0.8, 0.6, 0.2], 0.05)
    return basis_document(PAGE, {
        "paper": ("lambert", {"albedo": [0.8, 0.78, 0.75]}),
        "gold": gold,
        "gloss": ("ggx", {"diffuse": 0.05, "f0": 0.04, "roughness": 0.2}),
    }, _random_weights(PAGE.height_px, PAGE.width_px, 3), description="test card")


def test_basis_round_trip_is_exact(tmp_path, basis_doc):
    path = tmp_path / "card.svbrdf"
    save(basis_doc, path)
    with load(path) as doc:
        assert (doc.width, doc.height, doc.ppi, doc.form) == (37, 23, 150.0, "basis")
        assert doc.size_mm == pytest.approx((37 * 25.4 / 150, 23 * 25.4 / 150))
        assert [m.name for m in doc.materials] == ["paper", "gold", "gloss"]
        assert doc.manifest == basis_doc.manifest
        member = "maps/weights.exr"
        stored = doc.image_pixels(member)
        assert stored.dtype == np.float32
        assert np.array_equal(stored, basis_doc.image_pixels(member))
        assert np.array_equal(doc.table("curves/gold.npy"), basis_doc.table("curves/gold.npy"))
        assert np.array_equal(doc.basis_curves, basis_doc.basis_curves)
        assert np.array_equal(doc.curves(), basis_doc.curves())
        # Saving a loaded document copies its members: still exact after a second trip.
        save(doc, tmp_path / "again.svbrdf")
    with load(tmp_path / "again.svbrdf") as again:
        assert np.array_equal(again.image_pixels("maps/weights.exr"), basis_doc.image_pixels("maps/weights.exr"))


def test_save_from_parts(tmp_path, basis_doc):
    member = "maps/weights.exr"
    parts = (basis_doc.manifest, {member: basis_doc.image_pixels(member)},
             {"curves/gold.npy": basis_doc.table("curves/gold.npy")})
    save(parts, tmp_path / "parts.svbrdf")
    with load(tmp_path / "parts.svbrdf") as doc:
        assert np.array_equal(doc.curves(), basis_doc.curves())
    with pytest.raises(DocumentError, match="curves/gold.npy: missing"):
        save(parts[:2], tmp_path / "no-table.svbrdf")
    assert not (tmp_path / "no-table.svbrdf").exists()


def test_save_refuses_what_load_would_refuse(tmp_path):
    w = _random_weights(23, 37, 2)
    w[3, 4, 0] = np.nan
    doc = basis_document(PAGE, {"a": ("lambert", {"albedo": 1.0}), "b": ("lambert", {"albedo": 0.0})}, w)
    with pytest.raises(DocumentError, match=r"pixel \(x=4, y=3\) is nan"):
        save(doc, tmp_path / "nan.svbrdf")
    assert list(tmp_path.iterdir()) == []


def test_hand_built_manifest_is_validated(basis_doc):
    from dataclasses import replace

    bad = replace(basis_doc.manifest, n_theta=0)
    with pytest.raises(DocumentError, match=r"n_theta: 0 is outside \[1, 1024\]"):
        Document(bad, {"maps/weights.exr": basis_doc.image_pixels("maps/weights.exr")})


def test_csv_tables_round_trip_exactly(tmp_path):
    curves = RNG.random((90, 3)) / np.pi  # arbitrary doubles: repr must carry every bit
    doc = basis_document(PAGE, {"a": curves, "b": ("lambert", {"albedo": 0.5})},
                         _random_weights(23, 37, 2), table_format="csv")
    save(doc, tmp_path / "t.svbrdf")
    with zipfile.ZipFile(tmp_path / "t.svbrdf") as zf:
        assert zf.read("curves/a.csv").startswith(b"r,g,b\n")
    with load(tmp_path / "t.svbrdf") as back:
        assert np.array_equal(back.table("curves/a.csv"), curves)


def test_basis_curves_match_brute_force_and_closed_form(basis_doc):
    bases = basis_doc.basis_curves
    assert bases.shape == (3, 90, 3)
    # Lambert in closed form: albedo / pi in every bin.
    assert np.allclose(bases[0], np.array([0.8, 0.78, 0.75]) / np.pi, rtol=0, atol=1e-15)
    weights = basis_doc.image_pixels("maps/weights.exr")
    assert np.allclose(basis_doc.curves(), _brute_basis_curves(weights, bases), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("rows", [1, 5, 23, 100])
def test_bands_cover_the_page_and_agree_with_whole(tmp_path, basis_doc, rows):
    save(basis_doc, tmp_path / "b.svbrdf")
    whole = basis_doc.curves()
    with load(tmp_path / "b.svbrdf") as doc:
        starts = []
        for y0, band in doc.iter_bands(rows):
            starts.append(y0)
            assert band.shape == (min(rows, 23 - y0), 37, 90, 3)
            assert np.array_equal(band, whole[y0:y0 + band.shape[0]])
        assert starts == list(range(0, 23, rows))
        assert np.array_equal(doc.curves_band(7, 9), whole[7:9])
        weights = np.concatenate([w for _, w in doc.iter_weight_bands(rows)])
        assert np.allclose(weights.sum(axis=-1), 1.0, atol=1e-12)
        assert np.array_equal(doc.weights_band(3, 11), weights[3:11])


@pytest.mark.parametrize("form", ["basis", "pbr"])
def test_float32_bands_are_the_float64_curves_rounded(basis_doc, form):
    if form == "basis":
        doc = basis_doc
    else:
        doc = pbr_document(PAGE, base_color=RNG.integers(0, 256, (23, 37, 3), dtype=np.uint8),
                           metallic_roughness=RNG.integers(0, 256, (23, 37, 3), dtype=np.uint8), n_theta=16)
    whole = doc.curves()
    bands = list(doc.iter_bands(6, dtype=np.float32))
    assert all(b.dtype == np.float32 for _, b in bands)
    assert np.allclose(np.concatenate([b for _, b in bands]), whole, rtol=2e-7, atol=1e-30)
    with pytest.raises(ValueError, match="float64 or float32, not int32"):
        doc.curves_band(0, 1, dtype=np.int32)


def test_band_outside_page_is_refused(basis_doc):
    with pytest.raises(ValueError, match=r"row band \[20, 30\)"):
        basis_doc.curves_band(20, 30)


def test_weights_within_tolerance_are_normalised_beyond_refused():
    w = _random_weights(23, 37, 2).astype(np.float64)
    w[4, 6] *= 1.004  # sum 1.004: within the default 0.01
    doc = basis_document(PAGE, {"a": ("lambert", {"albedo": 1.0}), "b": ("lambert", {"albedo": 0.0})},
                         w.astype(np.float32))
    got = doc.weights_band(4, 5)[0, 6]
    assert got.sum() == pytest.approx(1.0, abs=1e-12)
    assert got == pytest.approx(w[4, 6] / w[4, 6].sum(), rel=1e-6)
    w[9, 2] *= 1.02
    bad = basis_document(PAGE, {"a": ("lambert", {"albedo": 1.0}), "b": ("lambert", {"albedo": 0.0})},
                         w.astype(np.float32))
    with pytest.raises(DocumentError, match=r"pixel \(x=2, y=9\) sum to 1\.02"):
        bad.check_pixels()


def test_tiled_tiff_weights_and_uint16_png_read_in_bands(tmp_path):
    # A tiled file is read by tile rows; the band cut must not care.
    w16 = (_random_weights(23, 37, 2, np.float64) * 65535).round().astype(np.uint16)
    path = tmp_path / "w.tif"
    spec = oiio.ImageSpec(37, 23, 2, "uint16")
    spec.tile_width = spec.tile_height = 16
    spec.attribute("oiio:UnassociatedAlpha", 1)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(w16)
    out.close()
    manifest = parse_manifest({
        "format": "printerd-svbrdf", "version": 1, "page": PAGE.to_dict(), "form": "basis",
        "materials": [{"name": "a", "model": "lambert", "params": {"albedo": 1}},
                      {"name": "b", "model": "lambert", "params": {"albedo": 0}}],
        "weights": [{"member": "maps/w.tif", "colorspace": "linear", "materials": ["a", "b"]}],
    })
    from gamut.document.images import read_header
    from gamut.document.model import FileImage

    header = read_header(path, "t", "maps/w.tif")
    assert header.tile_height == 16
    doc = Document(manifest, {"maps/w.tif": FileImage(path, header)})
    bands = np.concatenate([b for _, b in doc.iter_weight_bands(5)])
    expect = w16 / 65535.0
    expect = expect / expect.sum(axis=-1, keepdims=True)
    assert np.allclose(bands, expect, rtol=0, atol=1e-15)


def test_srgb_decode_matches_colour_science():
    v = np.linspace(0, 1, 1001)
    assert np.allclose(srgb_to_linear(v), colour.cctf_decoding(v, function="sRGB"), rtol=0, atol=1e-12)


def _pil_rgb(path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))


def test_pbr_curves_match_independent_decoding(tmp_path):
    """PNG maps read by PIL and decoded by colour-science, fed pixel by pixel to the model."""
    h, w = 9, 11
    page = Page.from_pixels(w, h, 72)
    base = RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)
    mr = RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)
    doc = pbr_document(page, base_color=base, metallic_roughness=mr, base_color_factor=(1.0, 0.9, 0.8),
                       roughness_factor=0.7, n_theta=30)
    save(doc, tmp_path / "p.svbrdf")
    with zipfile.ZipFile(tmp_path / "p.svbrdf") as zf:
        zf.extractall(tmp_path / "x")
    base_px = _pil_rgb(tmp_path / "x/maps/base_color.png")
    mr_px = _pil_rgb(tmp_path / "x/maps/metallic_roughness.png")
    assert np.array_equal(base_px, base) and np.array_equal(mr_px, mr)
    with load(tmp_path / "p.svbrdf") as back:
        got = back.curves()
    for y in range(h):
        for x in range(w):
            lin = colour.cctf_decoding(base_px[y, x] / 255.0, function="sRGB") * [1.0, 0.9, 0.8]
            expect = reflectance.gltf_metallic_roughness(lin, mr_px[y, x, 2] / 255.0,
                                                         0.7 * mr_px[y, x, 1] / 255.0, 30)
            assert np.allclose(got[y, x], expect, rtol=1e-12, atol=0), (x, y)


def test_pbr_16_bit_srgb_base_colour(tmp_path):
    h, w = 5, 7
    base = RNG.integers(0, 65536, (h, w, 4), dtype=np.uint16)  # RGBA: the alpha is ignored
    doc = pbr_document(Page.from_pixels(w, h, 72), base_color=base, metallic_factor=0.0, roughness_factor=0.5,
                       n_theta=8)
    assert doc.manifest.pbr.base_color.colorspace == "srgb"
    save(doc, tmp_path / "b16.svbrdf")
    with load(tmp_path / "b16.svbrdf") as back:
        assert np.array_equal(back.image_pixels("maps/base_color.png"), base)
        got = back.curves()
    lin = colour.cctf_decoding(base[..., :3] / 65535.0, function="sRGB")
    expect = reflectance.gltf_metallic_roughness(lin, np.zeros((h, w)), np.full((h, w), 0.5), 8)
    assert np.allclose(got, expect, rtol=1e-12, atol=0)


@pytest.mark.parametrize("levels", [2, 256])
def test_distinct_texel_evaluation_equals_per_pixel(levels):
    """Few distinct texels (gathered) and nearly all distinct (direct): both the model's values."""
    from gamut.document.pbr import evaluate_distinct

    base = (RNG.integers(0, levels, (6, 9, 3)) / (levels - 1)).astype(np.float64)
    metallic = RNG.integers(0, levels, (6, 9)) / (levels - 1)
    roughness = RNG.integers(0, levels, (6, 9)) / (levels - 1)
    got = evaluate_distinct(reflectance.gltf_metallic_roughness, (base, metallic, roughness), 10)
    for y in range(6):
        for x in range(9):
            expect = reflectance.gltf_metallic_roughness(base[y, x], metallic[y, x], roughness[y, x], 10)
            assert np.allclose(got[y, x], expect, rtol=1e-12, atol=0)


def test_pbr_separate_maps_with_channel_index_and_float_exr(tmp_path):
    h, w = 6, 8
    page = Page.from_pixels(w, h, 96)
    base = RNG.random((h, w, 3)).astype(np.float32)  # float: linear
    data = RNG.random((h, w, 2)).astype(np.float16)  # metallic in channel 0, roughness in 1
    manifest = Manifest(page, 12, "pbr", pbr=parse_manifest({
        "format": "printerd-svbrdf", "version": 1, "page": page.to_dict(), "form": "pbr", "n_theta": 12,
        "pbr": {"workflow": "metallic-roughness",
                "base_color": {"member": "maps/base.exr", "colorspace": "linear"},
                "metallic": {"member": "maps/data.exr", "colorspace": "linear", "channel": 0},
                "roughness": {"member": "maps/data.exr", "colorspace": "linear", "channel": 1}}}).pbr)
    doc = Document(manifest, {"maps/base.exr": base, "maps/data.exr": data})
    save(doc, tmp_path / "s.svbrdf")
    with load(tmp_path / "s.svbrdf") as back:
        assert back.image_pixels("maps/data.exr").dtype == np.float16
        got = back.curves()
    expect = reflectance.gltf_metallic_roughness(base.astype(np.float64), data[..., 0].astype(np.float64),
                                                 data[..., 1].astype(np.float64), 12)
    assert np.allclose(got, expect, rtol=1e-12, atol=0)


def test_specular_glossiness_rule(tmp_path):
    h, w = 4, 5
    page = Page.from_pixels(w, h, 96)
    diffuse = RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)
    sg = RNG.integers(0, 256, (h, w, 4), dtype=np.uint8)
    spec = SpecularGlossiness(diffuse=MapRef("maps/d.png", "srgb"), specular_glossiness=MapRef("maps/sg.png", "srgb"),
                              glossiness_factor=0.9)
    doc = Document(parse_manifest(Manifest(page, 20, "pbr", pbr=spec).to_dict()),
                   {"maps/d.png": diffuse, "maps/sg.png": sg})
    save(doc, tmp_path / "sg.svbrdf")
    with load(tmp_path / "sg.svbrdf") as back:
        # The 4th channel is glossiness, not an opacity: stored and read unpremultiplied.
        assert np.array_equal(back.image_pixels("maps/sg.png"), sg)
        got = back.curves()
    dec = lambda v: colour.cctf_decoding(v / 255.0, function="sRGB")  # noqa: E731
    spec_lin = dec(sg[..., :3])
    gloss = 0.9 * sg[..., 3] / 255.0
    c_diff = dec(diffuse) * (1 - spec_lin.max(axis=-1, keepdims=True))
    expect = reflectance.cook_torrance_ggx(c_diff, spec_lin, 1 - gloss, 20)
    assert np.allclose(got, expect, rtol=1e-11, atol=0)


def test_four_channel_png_weights_are_not_premultiplied(tmp_path):
    weights = np.zeros((23, 37, 4), np.uint8)
    weights[..., 0] = 255
    weights[:, 10:, 0] = 0
    weights[:, 10:, 3] = 128  # a "transparent-looking" 4th channel
    weights[:, 10:, 1] = 127
    doc = basis_document(PAGE, {n: ("lambert", {"albedo": a}) for n, a in zip("abcd", (0.1, 0.2, 0.3, 0.4))},
                         weights)
    save(doc, tmp_path / "w.svbrdf")
    with load(tmp_path / "w.svbrdf") as back:
        assert np.array_equal(back.image_pixels("maps/weights.png"), weights)
        wb = back.weights_band(0, 1)[0]
    assert wb[20] == pytest.approx([0, 127 / 255, 0, 128 / 255], abs=1e-12)


@pytest.mark.parametrize("dtype, member", [(np.float32, "maps/weights.exr"), (np.float16, "maps/weights.exr"),
                                           (np.uint16, "maps/weights.tif"), (np.uint8, "maps/weights.tif")])
def test_many_material_weight_maps_keep_channel_order(tmp_path, dtype, member):
    # Channel c is constant c / 15 (+ paper filling the rest): a swapped channel shows at once.
    m = 6
    w = np.zeros((23, 37, m))
    for c in range(1, m):
        w[..., c] = c / 15.0
    w[..., 0] = 1 - w[..., 1:].sum(axis=-1)
    stored = (np.round(w * np.iinfo(dtype).max) if np.dtype(dtype).kind == "u" else w).astype(dtype)
    mats = {f"m{c}": ("lambert", {"albedo": c / 10}) for c in range(m)}
    doc = basis_document(PAGE, mats, stored, weight_tolerance=0.02)
    assert doc.manifest.basis.weights[0].member == member
    save(doc, tmp_path / "six.svbrdf")
    with load(tmp_path / "six.svbrdf") as back:
        assert np.array_equal(back.image_pixels(member), stored)
        got = back.weights_band(0, 1)[0, 0]
    assert got == pytest.approx(w[0, 0], abs=2e-3)


def test_write_image_refuses_inexact_formats(tmp_path):
    with pytest.raises(ValueError, match="PNG holds"):
        write_image(tmp_path / "x.png", np.zeros((2, 2, 1), np.float32))
    with pytest.raises(ValueError, match="pixel type float64"):
        write_image(tmp_path / "x.exr", np.zeros((2, 2, 1)))


def test_file_backed_document_cleans_up(tmp_path, basis_doc):
    save(basis_doc, tmp_path / "c.svbrdf")
    doc = load(tmp_path / "c.svbrdf")
    tmp = doc._tmpdir
    assert tmp is not None and tmp.is_dir()
    doc.close()
    assert not tmp.exists()
