"""gamut.document refuses bad documents with one clear message naming the file and the problem.

Archives are assembled here with :mod:`zipfile` directly (not the project's writer), so
each test controls exactly which bytes are wrong.
"""

from __future__ import annotations

import io
import json
import os
import struct
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gamut.document import DocumentError, load
from gamut.document.images import write_image

W, H = 8, 6
PAGE = {"width_px": W, "height_px": H, "ppi": 100.0, "width_mm": W * 0.254, "height_mm": H * 0.254}


def basis_manifest(**changes) -> dict:
    m = {"format": "printerd-svbrdf", "version": 1, "page": dict(PAGE), "n_theta": 90, "form": "basis",
         "materials": [{"name": "paper", "model": "lambert", "params": {"albedo": 0.8}},
                       {"name": "foil", "table": "curves/foil.npy"}],
         "weights": [{"member": "maps/w.exr", "colorspace": "linear", "materials": ["paper", "foil"]}]}
    m.update(changes)
    return m


def pbr_manifest(**pbr) -> dict:
    spec = {"workflow": "metallic-roughness",
            "base_color": {"member": "maps/base.png", "colorspace": "srgb"},
            "metallic_roughness": {"member": "maps/mr.exr", "colorspace": "linear"}}
    spec.update(pbr)
    return {"format": "printerd-svbrdf", "version": 1, "page": dict(PAGE), "form": "pbr", "pbr": spec}


def image_bytes(tmp: Path, name: str, pixels: np.ndarray) -> bytes:
    path = tmp / ("img-" + name.replace("/", "_"))
    write_image(path, pixels)
    return path.read_bytes()


def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def good_weights() -> np.ndarray:
    w = np.zeros((H, W, 2), np.float32)
    w[..., 0] = np.linspace(0, 1, W)
    w[..., 1] = 1 - w[..., 0]
    return w


def basis_members(tmp: Path, weights: np.ndarray | None = None, foil: np.ndarray | None = None) -> dict:
    return {"maps/w.exr": image_bytes(tmp, "maps/w.exr", good_weights() if weights is None else weights),
            "curves/foil.npy": npy_bytes(np.full((90, 3), 0.3) if foil is None else foil)}


def pbr_members(tmp: Path, mr: np.ndarray | None = None) -> dict:
    base = np.full((H, W, 3), 200, np.uint8)
    if mr is None:
        mr = np.zeros((H, W, 3), np.float32)
        mr[..., 1] = 0.4
        mr[..., 2] = 1.0
    return {"maps/base.png": image_bytes(tmp, "maps/base.png", base), "maps/mr.exr": image_bytes(tmp, "mr.exr", mr)}


def write_zip(path: Path, members: list[tuple[str, bytes]] | dict, manifest: dict | bytes | None = None) -> Path:
    items = list(members.items()) if isinstance(members, dict) else list(members)
    if manifest is not None:
        data = manifest if isinstance(manifest, bytes) else json.dumps(manifest).encode()
        items.insert(0, ("manifest.json", data))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns on the duplicate names some tests need
        with zipfile.ZipFile(path, "w") as zf:
            for name, data in items:
                zf.writestr(name, data)
    return path


def refused(path: Path, *fragments: str) -> str:
    """Load ``path``; assert a DocumentError naming the file and every fragment."""
    with pytest.raises(DocumentError) as info:
        load(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    assert "\n" not in msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_the_good_documents_load(tmp_path):
    """The fixtures below differ from these only by what each test breaks."""
    with load(write_zip(tmp_path / "b.svbrdf", basis_members(tmp_path), basis_manifest())) as doc:
        assert doc.curves().shape == (H, W, 90, 3)
    with load(write_zip(tmp_path / "p.svbrdf", pbr_members(tmp_path), pbr_manifest())) as doc:
        assert doc.curves().shape == (H, W, 90, 3)


# ------------------------------------------------------------------------------------------------
# the container


def test_not_an_archive(tmp_path):
    p = tmp_path / "x.svbrdf"
    p.write_bytes(b"%PDF-1.4 not a zip at all\n" * 10)
    refused(p, "not a zip archive")


def test_truncated_archive(tmp_path):
    p = write_zip(tmp_path / "t.svbrdf", basis_members(tmp_path), basis_manifest())
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    refused(p, "not a zip archive")


def test_missing_file(tmp_path):
    refused(tmp_path / "none.svbrdf", "no such file")


def test_missing_manifest(tmp_path):
    refused(write_zip(tmp_path / "m.svbrdf", basis_members(tmp_path)), "manifest.json", "missing")


@pytest.mark.parametrize("name", ["/etc/passwd", "../evil.png", "maps/../../evil.png", "maps\\w.exr",
                                  "C:/w.png", "./maps/w.exr", "maps//w.exr"])
def test_unsafe_member_names(tmp_path, name):
    members = basis_members(tmp_path)
    members[name] = b"x"
    msg = refused(write_zip(tmp_path / "u.svbrdf", members, basis_manifest()), "unsafe member name")
    assert name[:10] in msg


def test_duplicate_archive_members(tmp_path):
    items = list(basis_members(tmp_path).items()) + [("maps/w.exr", b"second")]
    refused(write_zip(tmp_path / "d.svbrdf", items, basis_manifest()), "maps/w.exr", "duplicate archive member")


def test_members_differing_only_in_case(tmp_path):
    items = list(basis_members(tmp_path).items()) + [("MAPS/W.exr", b"second")]
    refused(write_zip(tmp_path / "c.svbrdf", items, basis_manifest()), "ignoring case")


@pytest.mark.parametrize("name", ["preview.png\n", "maps/w.exr\n"])
def test_member_name_with_a_trailing_newline(tmp_path, name):
    items = list(basis_members(tmp_path).items()) + [(name, b"x")]
    refused(write_zip(tmp_path / "nl.svbrdf", items, basis_manifest()), "unsafe member name")


def test_material_name_with_a_trailing_newline(tmp_path):
    m = basis_manifest()
    m["materials"][0]["name"] = "paper\n"
    m["weights"][0]["materials"][0] = "paper\n"
    refused(write_zip(tmp_path / "mnl.svbrdf", basis_members(tmp_path), m), "materials[0].name",
            "not a material name")


def test_symlink_member(tmp_path):
    p = write_zip(tmp_path / "s.svbrdf", basis_members(tmp_path), basis_manifest())
    with zipfile.ZipFile(p, "a") as zf:
        info = zipfile.ZipInfo("link")
        info.external_attr = (0o120777) << 16
        zf.writestr(info, "/etc/passwd")
    refused(p, "link", "symbolic links")


def test_too_many_members_refused_from_the_end_record(tmp_path):
    items = list(basis_members(tmp_path).items()) + [(f"junk/{i}", b"") for i in range(1100)]
    refused(write_zip(tmp_path / "many.svbrdf", items, basis_manifest()), "the zip directory lists 1103 members")


def test_forged_end_record_claiming_millions_of_members(tmp_path):
    p = write_zip(tmp_path / "forged.svbrdf", basis_members(tmp_path), basis_manifest())
    data = bytearray(p.read_bytes())
    at = data.rfind(b"PK\x05\x06")
    struct.pack_into("<HH", data, at + 8, 0xFFF0, 0xFFF0)  # entries on disk, total entries
    p.write_bytes(bytes(data))
    refused(p, "lists 65520 members")


def test_forged_zip64_end_record(tmp_path):
    junk = b"junk"
    zip64 = struct.pack("<4sQ2H2L4Q", b"PK\x06\x06", 44, 45, 45, 0, 0, 10**7, 10**7, 10**9, 0)
    locator = struct.pack("<4sLQL", b"PK\x06\x07", 0, len(junk), 1)
    eocd = struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, 0xFFFF, 0xFFFF, 0xFFFFFFFF, 0xFFFFFFFF, 0)
    p = tmp_path / "z64.svbrdf"
    p.write_bytes(junk + zip64 + locator + eocd)
    refused(p, "lists 10000000 members in 1000000000 bytes")


def test_zip64_record_behind_an_ordinary_end_record(tmp_path):
    # zipfile takes the ZIP64 record just before the locator whatever the 32-bit end record
    # says: one that claims 3 members must not hide a ZIP64 record listing 1103.
    items = list(basis_members(tmp_path).items()) + [(f"junk/{i}", b"") for i in range(1100)]
    p = write_zip(tmp_path / "z64hidden.svbrdf", items, basis_manifest())
    data = p.read_bytes()
    at = data.rfind(b"PK\x05\x06")
    eocd = list(struct.unpack_from("<4s4H2LH", data, at))
    entries, cd_size, cd_offset = eocd[4], eocd[5], eocd[6]
    zip64 = struct.pack("<4sQ2H2L4Q", b"PK\x06\x06", 44, 45, 45, 0, 0, entries, entries, cd_size, cd_offset)
    locator = struct.pack("<4sLQL", b"PK\x06\x07", 0, at, 1)
    eocd[3] = eocd[4] = 3
    p.write_bytes(data[:at] + zip64 + locator + struct.pack("<4s4H2LH", *eocd))
    with zipfile.ZipFile(p) as zf:  # the file is one zipfile reads, with every member
        assert len(zf.infolist()) == 1103
    refused(p, "the zip directory lists 1103 members")


def test_end_record_at_the_edge_of_zipfiles_search_window(tmp_path):
    # zipfile looks for the end record in the last 64 KiB + 22 bytes; the check must look
    # in the same window, or a record one byte further from the end goes unchecked.
    items = list(basis_members(tmp_path).items()) + [(f"junk/{i}", b"") for i in range(1100)]
    p = write_zip(tmp_path / "edge.svbrdf", items, basis_manifest())
    p.write_bytes(p.read_bytes() + b"\0" * (1 << 16))
    with zipfile.ZipFile(p) as zf:
        assert len(zf.infolist()) == 1103
    refused(p, "the zip directory lists 1103 members")


@pytest.mark.parametrize("dtype", [">f8", ">f4", "<f4"])
def test_curve_table_in_either_byte_order_loads_exactly(tmp_path, dtype):
    # NPY records the byte order; a big-endian float64 table is a float64 table.
    foil = (np.arange(270).reshape(90, 3) / 7.0).astype(dtype)
    p = write_zip(tmp_path / "be.svbrdf", basis_members(tmp_path, foil=foil), basis_manifest())
    with load(p) as doc:
        table = doc.table("curves/foil.npy")
        assert table.dtype == np.float64 and table.dtype.isnative
        assert np.array_equal(table, foil.astype(np.float64))
        assert np.array_equal(doc.basis_curves[1], foil.astype(np.float64))


def test_curve_table_of_half_floats_refused(tmp_path):
    foil = np.full((90, 3), 0.25, np.float16)
    refused(write_zip(tmp_path / "f2.svbrdf", basis_members(tmp_path, foil=foil), basis_manifest()),
            "curves/foil.npy", "expected a float64 or float32 array")


def test_member_declaring_more_bytes_than_its_role_needs(tmp_path):
    # A zip bomb: a kilobyte of deflate that expands to 100 MB, where the page needs < 1 kB.
    members = basis_members(tmp_path)
    p = tmp_path / "bomb.svbrdf"
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("manifest.json", json.dumps(basis_manifest()))
        zf.writestr("curves/foil.npy", members["curves/foil.npy"])
        zf.writestr("maps/w.exr", b"\0" * (100 << 20))
    refused(p, "maps/w.exr", "declares 104857600 bytes")


# ------------------------------------------------------------------------------------------------
# the manifest


def test_malformed_manifest(tmp_path):
    refused(write_zip(tmp_path / "j.svbrdf", basis_members(tmp_path), b'{"format": "printerd-svbrdf",'),
            "manifest.json", "malformed JSON at line 1")


def test_manifest_not_an_object(tmp_path):
    refused(write_zip(tmp_path / "j.svbrdf", basis_members(tmp_path), b"[1, 2]"), "expected a JSON object")


def test_unknown_version(tmp_path):
    refused(write_zip(tmp_path / "v.svbrdf", basis_members(tmp_path), basis_manifest(version=7)),
            "version", "unknown format version 7")


def test_wrong_format_name(tmp_path):
    refused(write_zip(tmp_path / "f.svbrdf", basis_members(tmp_path), basis_manifest(format="gltf")),
            "format", "not 'printerd-svbrdf'")


def test_duplicate_json_keys(tmp_path):
    text = json.dumps(basis_manifest())[:-1] + ', "form": "pbr"}'
    refused(write_zip(tmp_path / "k.svbrdf", basis_members(tmp_path), text.encode()), "duplicate key 'form'")


def test_json_nan_constant(tmp_path):
    text = json.dumps(basis_manifest()).replace('"ppi": 100.0', '"ppi": NaN')
    refused(write_zip(tmp_path / "n.svbrdf", basis_members(tmp_path), text.encode()), "NaN is not valid JSON")


def test_duplicate_material_names(tmp_path):
    m = basis_manifest()
    m["materials"][1]["name"] = "Paper"
    refused(write_zip(tmp_path / "dm.svbrdf", basis_members(tmp_path), m), "materials[1].name",
            "duplicate material name 'Paper'")


@pytest.mark.parametrize("w, h", [(0, 6), (8, 0), (-3, 6)])
def test_zero_dimensions(tmp_path, w, h):
    m = basis_manifest()
    m["page"].update(width_px=w, height_px=h)
    refused(write_zip(tmp_path / "z.svbrdf", basis_members(tmp_path), m), "page.", "outside [1, 65536]")


def test_huge_page_refused_from_the_manifest(tmp_path):
    m = basis_manifest()
    m["page"].update(width_px=60000, height_px=60000, width_mm=60000 * 0.254, height_mm=60000 * 0.254)
    refused(write_zip(tmp_path / "h.svbrdf", basis_members(tmp_path), m), "page", "3600000000 pixels")


def test_caller_lowers_the_pixel_cap(tmp_path):
    p = write_zip(tmp_path / "cap.svbrdf", basis_members(tmp_path), basis_manifest())
    with pytest.raises(DocumentError, match=r"page: 8 x 6 = 48 pixels, more than the 47 allowed"):
        load(p, max_pixels=47)
    load(p, max_pixels=48).close()


def test_page_size_disagreeing_with_pixels(tmp_path):
    m = basis_manifest()
    m["page"]["width_mm"] = 50.0
    refused(write_zip(tmp_path / "mm.svbrdf", basis_members(tmp_path), m), "page.width_mm", "disagrees")


def test_roughness_factor_outside_unit_range(tmp_path):
    refused(write_zip(tmp_path / "rf.svbrdf", pbr_members(tmp_path), pbr_manifest(roughness_factor=1.5)),
            "pbr.roughness_factor", "outside [0, 1]")


def test_analytic_roughness_outside_unit_range(tmp_path):
    m = basis_manifest()
    m["materials"][0] = {"name": "paper", "model": "ggx", "params": {"diffuse": 0.5, "f0": 0.04, "roughness": -0.1}}
    refused(write_zip(tmp_path / "ar.svbrdf", basis_members(tmp_path), m), "materials[0].params.roughness")


def test_srgb_data_map_refused(tmp_path):
    m = pbr_manifest(metallic_roughness={"member": "maps/mr.exr", "colorspace": "srgb"})
    refused(write_zip(tmp_path / "cs.svbrdf", pbr_members(tmp_path), m), "pbr.metallic_roughness.colorspace",
            "must be 'linear'")


def test_srgb_float_colour_map_refused(tmp_path):
    members = pbr_members(tmp_path)
    members["maps/base.exr"] = image_bytes(tmp_path, "b.exr", np.full((H, W, 3), 0.5, np.float32))
    m = pbr_manifest(base_color={"member": "maps/base.exr", "colorspace": "srgb"})
    refused(write_zip(tmp_path / "cf.svbrdf", members, m), "maps/base.exr", "cannot be sRGB-encoded")


def test_weight_map_for_unknown_material(tmp_path):
    m = basis_manifest()
    m["weights"][0]["materials"] = ["paper", "gold"]
    refused(write_zip(tmp_path / "wm.svbrdf", basis_members(tmp_path), m), "weights[0].materials[1]",
            "no material named 'gold'")


# ------------------------------------------------------------------------------------------------
# members


def test_image_member_missing(tmp_path):
    members = basis_members(tmp_path)
    del members["maps/w.exr"]
    refused(write_zip(tmp_path / "im.svbrdf", members, basis_manifest()), "maps/w.exr", "missing from the archive")


def test_table_member_missing(tmp_path):
    members = basis_members(tmp_path)
    del members["curves/foil.npy"]
    refused(write_zip(tmp_path / "tm.svbrdf", members, basis_manifest()), "curves/foil.npy", "missing")


@pytest.mark.parametrize("keep", [0.3, 0.8])
def test_truncated_image(tmp_path, keep):
    weights = np.random.default_rng(0).random((H, W, 2)).astype(np.float32)
    members = basis_members(tmp_path, weights=weights / weights.sum(-1, keepdims=True))
    data = members["maps/w.exr"]
    members["maps/w.exr"] = data[: int(len(data) * keep)]
    refused(write_zip(tmp_path / "tr.svbrdf", members, basis_manifest()), "maps/w.exr")


def test_truncated_png(tmp_path):
    members = pbr_members(tmp_path)
    members["maps/base.png"] = image_bytes(tmp_path, "n.png", np.random.default_rng(1).integers(
        0, 256, (H, W, 3), dtype=np.uint8))[:-40]
    refused(write_zip(tmp_path / "tp.svbrdf", members, pbr_manifest()), "maps/base.png")


def test_not_an_image(tmp_path):
    members = basis_members(tmp_path)
    members["maps/w.exr"] = b"definitely not OpenEXR" * 4
    refused(write_zip(tmp_path / "ni.svbrdf", members, basis_manifest()), "maps/w.exr", "not a readable image")


def test_image_whose_content_is_not_its_extension(tmp_path):
    members = basis_members(tmp_path)
    members["maps/w.exr"] = image_bytes(tmp_path, "w.tif", good_weights())  # a TIFF named .exr
    refused(write_zip(tmp_path / "ext.svbrdf", members, basis_manifest()), "maps/w.exr",
            "is a tiff image, but its name says openexr")


def test_image_of_the_wrong_size(tmp_path):
    members = basis_members(tmp_path, weights=np.full((H, W + 1, 2), 0.5, np.float32))
    refused(write_zip(tmp_path / "ws.svbrdf", members, basis_manifest()), "maps/w.exr", "9 x 6 pixels, the page is 8 x 6")


def test_image_of_the_wrong_channel_count(tmp_path):
    members = basis_members(tmp_path, weights=np.full((H, W, 3), 1 / 3, np.float32))
    refused(write_zip(tmp_path / "wc.svbrdf", members, basis_manifest()), "maps/w.exr", "3 channel(s)", "needs 2")


def test_base_colour_with_two_channels(tmp_path):
    members = pbr_members(tmp_path)
    members["maps/base.png"] = image_bytes(tmp_path, "g.png", np.full((H, W, 2), 9, np.uint8))
    refused(write_zip(tmp_path / "b2.svbrdf", members, pbr_manifest()), "maps/base.png", "needs 3 or 4")


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width x height`` grey pixels, with almost no data."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


@pytest.mark.parametrize("side, fragment", [
    (3000, "3000 x 3000 pixels, the page is 8 x 6"),  # our header check
    (50000, "probably a corrupt or malicious header"),  # 2.5 G pixels: OpenImageIO's own guard
])
def test_decompression_bomb_refused_from_the_image_header(tmp_path, side, fragment):
    members = pbr_members(tmp_path)
    members["maps/base.png"] = _png_header_only(side, side)  # claimed in under 100 bytes
    refused(write_zip(tmp_path / "pb.svbrdf", members, pbr_manifest()), "maps/base.png", fragment)


@pytest.mark.parametrize("value, what", [(np.nan, "nan"), (np.inf, "inf"), (-0.25, "-0.25")])
def test_bad_weight_values(tmp_path, value, what):
    w = good_weights()
    w[2, 5, 1] = value
    msg = refused(write_zip(tmp_path / "bw.svbrdf", basis_members(tmp_path, weights=w), basis_manifest()),
                  "maps/w.exr", "'foil' at pixel (x=5, y=2)", "finite and non-negative")
    assert what in msg


def test_weights_not_summing_to_one(tmp_path):
    w = good_weights()
    w[4, 1] *= 0.5
    refused(write_zip(tmp_path / "ws1.svbrdf", basis_members(tmp_path, weights=w), basis_manifest()),
            "pixel (x=1, y=4) sum to 0.5", "weight_tolerance 0.01")


@pytest.mark.parametrize("value", [np.nan, np.inf, -1e-3])
def test_bad_curve_table_values(tmp_path, value):
    foil = np.full((90, 3), 0.3)
    foil[17, 2] = value
    refused(write_zip(tmp_path / "bc.svbrdf", basis_members(tmp_path, foil=foil), basis_manifest()),
            "curves/foil.npy", "(17, 2)")


def test_curve_table_of_the_wrong_shape(tmp_path):
    refused(write_zip(tmp_path / "cs.svbrdf", basis_members(tmp_path, foil=np.full((45, 3), 0.3)), basis_manifest()),
            "curves/foil.npy", "shape (45, 3), expected (90, 3)")


def test_pickled_table_refused(tmp_path):
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    members = basis_members(tmp_path)
    members["curves/foil.npy"] = buf.getvalue()
    refused(write_zip(tmp_path / "pk.svbrdf", members, basis_manifest()), "curves/foil.npy", "not a readable .npy")


def test_csv_table_with_a_bad_line(tmp_path):
    m = basis_manifest()
    m["materials"][1]["table"] = "curves/foil.csv"
    members = basis_members(tmp_path)
    del members["curves/foil.npy"]
    members["curves/foil.csv"] = ("r,g,b\n" + "0.1,0.1,0.1\n" * 40 + "0.1,zero,0.1\n").encode()
    refused(write_zip(tmp_path / "csv.svbrdf", members, m), "curves/foil.csv", "line 42")


@pytest.mark.parametrize("channel, value", [(1, 1.5), (1, np.nan), (2, -0.5)])
def test_roughness_and_metallic_maps_outside_unit_range(tmp_path, channel, value):
    mr = np.zeros((H, W, 3), np.float32)
    mr[3, 4, channel] = value
    what = "roughness" if channel == 1 else "metallic"
    refused(write_zip(tmp_path / "rm.svbrdf", pbr_members(tmp_path, mr=mr), pbr_manifest()),
            "maps/mr.exr", f"{what} at pixel (x=4, y=3)")


def test_lazy_load_refuses_at_the_band(tmp_path):
    w = good_weights()
    w[5, 0] = -1
    doc = load(write_zip(tmp_path / "lz.svbrdf", basis_members(tmp_path, weights=w), basis_manifest()),
               check_pixels=False)
    with doc:
        assert doc.curves_band(0, 5).shape == (5, W, 90, 3)
        with pytest.raises(DocumentError, match=r"pixel \(x=0, y=5\)"):
            doc.curves_band(4, 6)


def test_no_temporary_files_left_after_a_refusal(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    os.mkdir(tmp_path / "tmp")
    monkeypatch.setattr(tempfile, "tempdir", None)
    w = good_weights()
    w[0, 0] = np.nan
    with pytest.raises(DocumentError):
        load(write_zip(tmp_path / "tf.svbrdf", basis_members(tmp_path, weights=w), basis_manifest()))
    assert os.listdir(tmp_path / "tmp") == []


# ------------------------------------------------------------------------------------------------
# fuzz: corrupted image members inside a well-formed archive reach the image decoders


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pristine")
    rng = np.random.default_rng(3)
    w = rng.random((H, W, 2)).astype(np.float32)
    return tmp, basis_members(tmp, weights=w / w.sum(-1, keepdims=True)), pbr_members(tmp)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_corrupt_image_members(pristine, data):
    tmp, basis, pbr = pristine
    if data.draw(st.booleans()):
        members, manifest, key = dict(basis), basis_manifest(), "maps/w.exr"
    else:
        members, manifest = dict(pbr), pbr_manifest()
        key = data.draw(st.sampled_from(["maps/base.png", "maps/mr.exr"]))
    blob = bytearray(members[key])
    for _ in range(data.draw(st.integers(1, 8))):
        blob[data.draw(st.integers(0, len(blob) - 1))] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        blob = blob[: data.draw(st.integers(0, len(blob)))]
    members[key] = bytes(blob)
    path = write_zip(tmp / "fuzz.svbrdf", members, manifest)
    try:
        with load(path) as doc:
            curves = doc.curves()
        assert np.isfinite(curves).all() and (curves >= 0).all()  # accepted means valid
    except DocumentError as exc:
        assert str(exc).startswith(str(path))


@pytest.mark.parametrize("cell", ["0_5", "nan", "infinity", "0x1p-2", "1e5_0"])
def test_csv_table_cell_that_is_not_a_decimal_number(tmp_path, cell):
    m = basis_manifest()
    m["materials"][1]["table"] = "curves/foil.csv"
    members = basis_members(tmp_path)
    del members["curves/foil.npy"]
    members["curves/foil.csv"] = ("r,g,b\n" + "0.1,0.1,0.1\n" * 40 + f"0.1,{cell},0.1\n"
                                  + "0.1,0.1,0.1\n" * 49).encode()
    refused(write_zip(tmp_path / "csv.svbrdf", members, m), "curves/foil.csv", "line 42",
            "not three decimal numbers")
