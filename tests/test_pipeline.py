"""printerd.pipeline on its own: determinism, progress, cancellation that leaves nothing behind,
bad documents as one line. (The whole flow onto the simulator is tests/test_end_to_end.py.)"""

from __future__ import annotations

import threading

import numpy as np
import pytest

import halftone
from gamut.document import DocumentError, save
from gamut.document.examples import card
from printerd import pipeline

DPI = 100.0
FAST = pipeline.MapSettings(method="clip", seed=0)


@pytest.fixture(scope="module")
def doc_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("doc") / "card.svbrdf"
    save(card(ppi=20.0), path)
    return path


@pytest.fixture(scope="module")
def mapped(doc_path):
    return pipeline.map_document(doc_path, "alps-reference", FAST)


def test_map_document_reports_stages_in_order_and_gives_convex_weights(doc_path):
    seen: list[tuple[str, float]] = []
    m = pipeline.map_document(doc_path, "alps-reference", FAST,
                              progress=lambda s, f, d: seen.append((s, f)))
    assert m.weights.shape == m.shape + (len(m.inks),)
    assert np.allclose(m.weights.sum(-1), 1.0, atol=1e-6) and m.weights.min() >= -1e-9
    stages = [s for s, _ in seen]
    assert stages[0] == "validating" and stages[-1] == "mapping"
    assert set(stages) == {"validating", "mapping"}
    mapping = [f for s, f in seen if s == "mapping"]
    assert mapping == sorted(mapping) and mapping[-1] == 1.0


def test_halftone_to_folder_is_deterministic_and_matches_the_library_stages(mapped, tmp_path):
    inkset = pipeline.load_inkset("alps-reference")
    fractions: list[float] = []
    a = pipeline.halftone_to_folder(mapped, inkset, tmp_path / "a", dpi=DPI,
                                    progress=lambda s, f, d: fractions.append(f))
    b = pipeline.halftone_to_folder(mapped, inkset, tmp_path / "b", dpi=DPI)
    ja, jb = halftone.read_separations(a), halftone.read_separations(b)
    # the same stages run by hand, independently of the pipeline's glue
    shape = halftone.printer_shape(mapped.shape, mapped.ppi, DPI)
    planes = {ink: [] for ink in inkset.physical}
    for band in halftone.stream_halftone(halftone.resample_bands(mapped.weights, shape, band_rows=32), inkset):
        for ink in inkset.physical:
            planes[ink].append(band.planes[ink])
    assert ja.shape == shape and ja.print_order == inkset.physical
    for ink in inkset.physical:
        np.testing.assert_array_equal(ja.planes[ink], jb.planes[ink], err_msg=ink)
        np.testing.assert_array_equal(ja.planes[ink], np.concatenate(planes[ink]), err_msg=ink)
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and len(fractions) > 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]  # no temporary left
    with pytest.raises(FileExistsError):
        pipeline.halftone_to_folder(mapped, inkset, a, dpi=DPI)


def test_cancel_between_bands_leaves_nothing_half_written(mapped, tmp_path):
    stop = threading.Event()

    def progress(stage, fraction, detail):
        if fraction >= 0.3:
            stop.set()

    with pytest.raises(pipeline.Cancelled):
        pipeline.halftone_to_folder(mapped, "alps-reference", tmp_path / "out", dpi=DPI,
                                    progress=progress, cancel=stop)
    assert list(tmp_path.iterdir()) == []


def test_cancel_during_mapping_raises_cancelled(doc_path):
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 2

    with pytest.raises(pipeline.Cancelled):
        pipeline.map_document(doc_path, "alps-reference", FAST, cancel=cancel)


def test_bad_document_is_one_line_naming_the_file(tmp_path):
    bad = tmp_path / "bad.svbrdf"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(DocumentError) as info:
        pipeline.map_document(bad, "alps-reference", FAST, source="bad.svbrdf")
    assert "\n" not in str(info.value) and "bad.svbrdf" in str(info.value)


def test_settings_round_trip_through_plain_dicts():
    m = pipeline.MapSettings(method="cluster", n_clusters=8, seed=3, params=(("alpha", 32.0),))
    h = pipeline.HalftoneSettings(method="floyd-steinberg", band_rows=16, limits=(("black", 0.8),))
    assert pipeline.MapSettings.from_dict(m.as_dict()) == m
    assert pipeline.HalftoneSettings.from_dict(h.as_dict()) == h
    assert m.keywords() == {"alpha": 32.0, "n_clusters": 8}


def test_a_page_smaller_than_the_cluster_count_maps_with_a_cluster_per_pixel(tmp_path):
    """A printer's n_clusters is a default for every page: a 1 x 1 and a 3 x 5 px document
    map (issue 29 case 13: they were accepted, then aborted 'n_clusters = 16 exceeds the
    number of pixels'); each pixel is then its own cluster. Checked against the clip of the
    same pixels, computed separately: with no neighbour to keep a difference to, the
    guarded cluster mapping of a lone pixel is its clip."""
    from printerd.testing import small_document

    settings = pipeline.MapSettings(method="cluster", n_clusters=16)
    assert settings.keywords(1)["n_clusters"] == 1 and settings.keywords(15)["n_clusters"] == 15
    assert settings.keywords(400)["n_clusters"] == 16 and settings.keywords()["n_clusters"] == 16
    clip = pipeline.MapSettings(method="clip")
    for width, height in ((1, 1), (5, 3)):
        path = tmp_path / f"tiny-{width}x{height}.svbrdf"
        path.write_bytes(small_document(width * height, size=(width, height)))
        weights = np.asarray(pipeline.map_document(path, "alps-reference", settings).weights)
        assert weights.shape[:2] == (height, width)
        np.testing.assert_allclose(weights.sum(axis=-1), 1.0, atol=1e-6)
        assert np.all(weights >= -1e-9)
        if width * height == 1:
            clipped = np.asarray(pipeline.map_document(path, "alps-reference", clip).weights)
            np.testing.assert_allclose(weights, clipped, atol=1e-3)
