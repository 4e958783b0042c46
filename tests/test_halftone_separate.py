"""Separations: planes against stacks, streaming, and the round trip through the folder."""

from __future__ import annotations

import numpy as np
import pytest

import halftone
from halftone import Diffuser, diffuse, iter_separation_bands, separations
from tests.inkstacks import PHYSICAL, Stacks

INKS = Stacks(
    names=("paper", "metallic-green", "gold+finish", "white+black", "cyan", "magenta+yellow",
           "silver", "finish"),
    stacks=((), ("silver", "cyan", "yellow", "finish"), ("gold", "finish"), ("white", "black"),
            ("cyan",), ("magenta", "yellow"), ("silver",), ("finish",)),
)


def test_planes_follow_stacks_dot_by_dot():
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(INKS.names), size=(9, 13)).astype(np.uint8)
    planes = separations(idx, INKS)
    assert list(planes) == list(PHYSICAL)
    for y in range(9):
        for x in range(13):
            stack = INKS.stacks[idx[y, x]]
            for ink in PHYSICAL:
                assert planes[ink][y, x] == (ink in stack)
    assert all(p.dtype == bool and p.shape == (9, 13) for p in planes.values())


def test_band_iterator_equals_whole_page():
    rng = np.random.default_rng(1)
    w = rng.dirichlet(np.ones(8), size=(30, 17))
    d = Diffuser(8, 17)
    bands = (d.process(w[y:y + 7]) for y in range(0, 30, 7))
    streamed = list(iter_separation_bands(bands, INKS))
    whole = separations(diffuse(w), INKS)
    for ink in PHYSICAL:
        np.testing.assert_array_equal(np.concatenate([b[ink] for b in streamed]), whole[ink])


def test_round_trip_through_separation_folder(tmp_path):
    rng = np.random.default_rng(2)
    w = rng.dirichlet(np.ones(8), size=(20, 33))
    planes = separations(diffuse(w), INKS)
    halftone.write_separations(planes, tmp_path / "job", INKS, dpi=(600, 600))
    back = halftone.read_separations(tmp_path / "job")
    assert back.print_order == PHYSICAL
    for ink in PHYSICAL:
        np.testing.assert_array_equal(back.planes[ink], planes[ink])


def test_bad_indices_and_inksets():
    with pytest.raises(ValueError, match=r"indices\[1, 2\] = 8 is not a composite"):
        idx = np.zeros((3, 4), dtype=np.uint8)
        idx[1, 2] = 8
        separations(idx, INKS)
    with pytest.raises(ValueError, match="integers"):
        separations(np.zeros((2, 2)), INKS)
    with pytest.raises(ValueError, match=r"indices\[5, 0\]"):
        bands = [np.zeros((4, 2), np.uint8), np.array([[0, 0], [9, 0]], np.uint8)]
        list(iter_separation_bands(bands, INKS))
    unordered = Stacks(names=("a",), stacks=(("finish", "cyan"),))
    with pytest.raises(ValueError, match="not in print order"):
        separations(np.zeros((1, 1), np.uint8), unordered)
    unknown = Stacks(names=("a",), stacks=(("blue",),))
    with pytest.raises(ValueError, match="'blue', not in inkset.physical"):
        separations(np.zeros((1, 1), np.uint8), unknown)
    with pytest.raises(ValueError, match="2 entries for 1 names"):
        separations(np.zeros((1, 1), np.uint8), Stacks(names=("a",), stacks=((), ())))


def test_stream_halftone_equals_stages_run_one_after_the_other():
    rng = np.random.default_rng(3)
    doc = rng.dirichlet(np.ones(8), size=(10, 9))
    limits = {"finish": 0.3}
    page = np.concatenate(list(halftone.resample_bands(doc, (40, 36), band_rows=40)))
    expected = diffuse(halftone.apply_ink_limits(page, INKS, limits))
    for prefetch in (0, 1, 3):
        bands = list(halftone.stream_halftone(halftone.resample_bands(doc, (40, 36), band_rows=6),
                                              INKS, limits=limits, prefetch=prefetch))
        assert [b.row for b in bands] == list(range(0, 40, 6))
        np.testing.assert_array_equal(np.concatenate([b.indices for b in bands]), expected)
        for ink in PHYSICAL:
            np.testing.assert_array_equal(np.concatenate([b.planes[ink] for b in bands]),
                                          separations(expected, INKS)[ink])


def test_stream_halftone_raises_a_bad_band_in_the_caller():
    bands = [np.full((4, 5, 8), 1 / 8), np.full((4, 5, 8), 1 / 8)]
    bands[1][2, 3, 0] = np.nan
    stream = halftone.stream_halftone(iter(bands), INKS, limits={"white": 0.5})
    assert next(stream).row == 0
    with pytest.raises(ValueError, match=r"not finite .*row 6, column 3\), ink 0"):
        next(stream)


def test_stream_halftone_stops_its_worker_when_the_consumer_stops():
    import threading

    pulled = []

    def bands():
        for y in range(1000):
            pulled.append(y)
            yield np.full((2, 5, 8), 1 / 8)

    stream = halftone.stream_halftone(bands(), INKS, prefetch=2)
    assert next(stream).row == 0
    stream.close()
    assert not any(t.name == "halftone-prefetch" for t in threading.enumerate())
    assert len(pulled) < 10
