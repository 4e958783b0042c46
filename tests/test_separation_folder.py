"""The separation folder: 1-bit TIFFs per ink plus job.json, read back bit for bit."""

import json
from dataclasses import dataclass

import numpy as np
import pytest
from PIL import Image

from halftone import (SeparationFolderError, iter_bands, read_job, read_separations,
                      write_separations)


def random_planes(inks, shape, seed=0):
    rng = np.random.default_rng(seed)
    return {ink: rng.random(shape) < rng.uniform(0.05, 0.95) for ink in inks}


@dataclass
class Inks:
    physical: tuple


@pytest.mark.parametrize("shape", [(1, 1), (3, 7), (37, 53), (65, 1029)])
def test_round_trip_is_bit_exact(tmp_path, shape):
    planes = random_planes(["silver", "cyan", "gloss"], shape, seed=shape[1])
    write_separations(planes, tmp_path / "job", dpi=(600, 300), metadata={"job": "t"})
    got = read_separations(tmp_path / "job")
    assert got.print_order == ("silver", "cyan", "gloss")
    assert got.dpi == (600.0, 300.0) and got.metadata == {"job": "t"}
    assert got.shape == shape
    for ink, plane in planes.items():
        assert got.planes[ink].dtype == bool
        np.testing.assert_array_equal(got.planes[ink], plane)


def test_planes_are_real_bilevel_tiffs(tmp_path):
    # An independent reader (Pillow) sees 1-bit images with the same dots.
    planes = random_planes(["black"], (40, 77), seed=3)
    write_separations(planes, tmp_path)
    with Image.open(tmp_path / "black.tif") as img:
        assert img.mode == "1"
        np.testing.assert_array_equal(np.array(img).astype(bool), planes["black"])


def test_print_order_comes_from_the_ink_set(tmp_path):
    planes = random_planes(["yellow", "white", "gold"], (4, 9))
    inks = Inks(physical=("silver", "gold", "white", "cyan", "yellow"))
    write_separations(planes, tmp_path, inks)
    assert read_job(tmp_path).print_order == ("gold", "white", "yellow")
    with pytest.raises(SeparationFolderError, match="not physical inks"):
        write_separations({"magenta": planes["gold"]}, tmp_path / "b", inks)


def test_bands_from_disk_match_planes(tmp_path):
    planes = random_planes(["silver", "cyan"], (100, 33), seed=5)
    write_separations(planes, tmp_path)
    seen = 0
    for y0, band in iter_bands(tmp_path, rows=32):
        assert list(band) == ["silver", "cyan"]
        for ink, rows in band.items():
            np.testing.assert_array_equal(rows, planes[ink][y0:y0 + 32])
        seen += next(iter(band.values())).shape[0]
    assert seen == 100
    in_memory = [y0 for y0, _ in iter_bands(read_separations(tmp_path), rows=32)]
    assert in_memory == [0, 32, 64, 96]


def test_bad_planes_are_refused(tmp_path):
    with pytest.raises(SeparationFolderError, match="no ink planes"):
        write_separations({}, tmp_path)
    with pytest.raises(SeparationFolderError, match=r"planes\['m'\]: shape \(4, 5\)"):
        write_separations({"c": np.zeros((4, 4), bool), "m": np.zeros((4, 5), bool)}, tmp_path)
    with pytest.raises(SeparationFolderError, match="names a file"):
        write_separations({"../evil": np.zeros((2, 2), bool)}, tmp_path)


def _good(tmp_path):
    write_separations(random_planes(["cyan", "black"], (8, 8)), tmp_path)
    return json.loads((tmp_path / "job.json").read_text())


@pytest.mark.parametrize("field,value,message", [
    ("format", "other", "format"),
    ("version", 99, "version: 99"),
    ("width", 0, "width"),
    ("height", "8", "height"),
    ("dpi", [600], "dpi"),
    ("dpi", [float("inf"), 600], "dpi"),  # written as Infinity, which json.loads accepts
    ("dpi", [600, float("nan")], "dpi"),
    ("print_order", ["cyan", "cyan"], "duplicate"),
    ("inks", {"cyan": "cyan.tif"}, "inks"),
    ("inks", {"cyan": "../cyan.tif", "black": "black.tif"}, "plain file name"),
    ("width", 10**6, "exceeds the limit"),
])
def test_bad_manifest_names_field(tmp_path, field, value, message):
    manifest = _good(tmp_path)
    manifest[field] = value
    if field == "width" and value == 10**6:
        manifest["height"] = 10**6
    (tmp_path / "job.json").write_text(json.dumps(manifest))
    with pytest.raises(SeparationFolderError, match=message) as err:
        read_separations(tmp_path)
    assert "job.json" in str(err.value)


def test_missing_manifest_and_wrong_plane_size(tmp_path):
    with pytest.raises(SeparationFolderError, match="job.json: missing"):
        read_job(tmp_path)
    manifest = _good(tmp_path)
    manifest["width"] = 9
    (tmp_path / "job.json").write_text(json.dumps(manifest))
    with pytest.raises(SeparationFolderError, match=r"cyan.tif: 8 x 8 .* expected 9 x 8"):
        read_separations(tmp_path)
    (tmp_path / "job.json").write_text("{not json")
    with pytest.raises(SeparationFolderError, match="not valid JSON"):
        read_separations(tmp_path)


def test_missing_or_garbage_plane_file(tmp_path):
    _good(tmp_path)
    (tmp_path / "black.tif").write_bytes(b"this is not a tiff")
    with pytest.raises(SeparationFolderError, match="black.tif"):
        read_separations(tmp_path)
    (tmp_path / "black.tif").unlink()
    with pytest.raises(SeparationFolderError, match="black.tif: missing plane file"):
        read_separations(tmp_path)


def test_band_writer_equals_whole_page_writer(tmp_path):
    from halftone import SeparationWriter
    planes = random_planes(["gold", "magenta", "gloss"], (70, 45), seed=11)
    with SeparationWriter(tmp_path / "bands", list(planes), 45, 70, dpi=300) as writer:
        for y0 in range(0, 70, 16):
            writer.write_band({ink: p[y0:y0 + 16] for ink, p in planes.items()})
    got = read_separations(tmp_path / "bands")
    assert got.dpi == (300.0, 300.0) and got.print_order == ("gold", "magenta", "gloss")
    for ink, plane in planes.items():
        np.testing.assert_array_equal(got.planes[ink], plane)


def test_band_writer_leaves_no_manifest_when_short_or_failed(tmp_path):
    from halftone import SeparationWriter
    planes = random_planes(["cyan"], (10, 8))
    writer = SeparationWriter(tmp_path / "short", ["cyan"], 8, 10)
    writer.write_band({"cyan": planes["cyan"][:4]})
    with pytest.raises(SeparationFolderError, match="4 of 10 rows written"):
        writer.close()
    assert not (tmp_path / "short" / "job.json").exists()
    with pytest.raises(RuntimeError):
        with SeparationWriter(tmp_path / "failed", ["cyan"], 8, 10) as writer:
            writer.write_band({"cyan": planes["cyan"][:5]})
            raise RuntimeError("the halftoner died")
    assert not (tmp_path / "failed" / "job.json").exists()


def test_band_writer_refuses_bad_bands(tmp_path):
    from halftone import SeparationWriter
    with SeparationWriter(tmp_path, ["cyan", "black"], 8, 4) as writer:
        with pytest.raises(SeparationFolderError, match="not exactly the print order"):
            writer.write_band({"cyan": np.zeros((2, 8), bool)})
        with pytest.raises(SeparationFolderError, match=r"expected one shape \(rows, 8\)"):
            writer.write_band({"cyan": np.zeros((2, 8), bool), "black": np.zeros((2, 7), bool)})
        with pytest.raises(SeparationFolderError, match="exceed the height of 4"):
            writer.write_band({"cyan": np.zeros((5, 8), bool), "black": np.zeros((5, 8), bool)})
        writer.write_band({"cyan": np.ones((4, 8), bool), "black": np.zeros((4, 8), bool)})
    assert read_separations(tmp_path).planes["cyan"].all()


def test_writer_refuses_a_plane_that_read_job_would_refuse(tmp_path):
    from halftone.folder import MAX_DOTS, SeparationWriter

    width = 50_000
    height = MAX_DOTS // width + 1
    with pytest.raises(SeparationFolderError, match="exceeds the limit"):
        SeparationWriter(tmp_path / "big", ["cyan"], width, height)
    assert not (tmp_path / "big" / "cyan.tif").exists()
    # the largest plane the writer takes is one read_job takes
    write_separations({"cyan": np.zeros((2, 3), bool)}, tmp_path / "job")
    manifest = json.loads((tmp_path / "job" / "job.json").read_text())
    manifest["width"], manifest["height"] = width, MAX_DOTS // width
    (tmp_path / "job" / "job.json").write_text(json.dumps(manifest))
    assert read_job(tmp_path / "job").height == MAX_DOTS // width


def test_one_physical_ink_list():
    # The folder module holds the names (devices and sim read folders, not ink sets); gamut
    # sits below halftone and keeps the names with their layer kinds: they must be the same.
    from gamut.inks import load_inkset
    from gamut.inks.model import PHYSICAL_INKS as MODEL_INKS
    from halftone.folder import PHYSICAL_INKS
    from sim.printer import DEFAULT_INKS

    assert tuple(ink.name for ink in MODEL_INKS) == PHYSICAL_INKS
    assert DEFAULT_INKS == PHYSICAL_INKS
    assert tuple(load_inkset("alps-reference").physical) == PHYSICAL_INKS


def test_device_side_imports_do_not_load_numba():
    # devices and sim read and write separation folders; importing the format must not load
    # halftone's compiled kernels (numba takes seconds to import and compile). Run in a fresh
    # interpreter: this one has numba loaded already.
    import subprocess
    import sys

    # devices.driver and its PackBits module too: the compiled kernels load at the first
    # compressed band (devices.packbits.load_kernels), not with the driver.
    code = ("import sys, devices, sim, halftone, halftone.folder, sim.printer, sim.__main__, devices.messages, "
            "devices.link, devices.transport, devices.driver, devices.packbits, devices.cli\n"
            "heavy = sorted(m for m in ('numba', 'scipy', 'halftone.kernels', 'halftone.diffuse') if m in sys.modules)\n"
            "print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "", f"imported: {out.stdout.strip()}"
    # The lazy names still resolve, to the real objects.
    import halftone
    from halftone.diffuse import Diffuser

    assert halftone.Diffuser is Diffuser and "Diffuser" in dir(halftone)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        halftone.nope  # noqa: B018 - the attribute's lookup is what is tested
