"""Resampling: against scipy's interpolation, convexity, bands and rows read."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from halftone import printer_shape, resample_bands


class RecordingSource:
    """A lazy (H, W, N) source that records which row slices were read."""

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self.shape = data.shape
        self.reads: list[tuple[int, int]] = []

    def __getitem__(self, rows: slice) -> np.ndarray:
        self.reads.append((rows.start, rows.stop))
        return self.data[rows]


def scipy_resample(src: np.ndarray, out_shape: tuple[int, int], order: int) -> np.ndarray:
    """Independent computation: scipy.ndimage.map_coordinates on pixel-centre coordinates."""
    h, w, n = src.shape
    ho, wo = out_shape
    ys = (np.arange(ho) + 0.5) * h / ho - 0.5
    xs = (np.arange(wo) + 0.5) * w / wo - 0.5
    if order == 0:  # scipy rounds half to even; the module rounds half up (floor(u + 0.5))
        ys, xs = np.floor(ys + 0.5), np.floor(xs + 0.5)
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    return np.stack([ndimage.map_coordinates(src[..., i], [yy, xx], order=order, mode="nearest")
                     for i in range(n)], axis=-1)


@pytest.mark.parametrize("method,order", [("bilinear", 1), ("nearest", 0)])
@pytest.mark.parametrize("in_shape,out_shape", [((5, 7), (20, 28)), ((9, 6), (13, 4)),
                                                ((4, 4), (11, 17)), ((1, 3), (3, 7))])
def test_matches_scipy_map_coordinates(method, order, in_shape, out_shape):
    rng = np.random.default_rng(0)
    src = rng.dirichlet(np.ones(4), size=in_shape)
    out = np.concatenate(list(resample_bands(src, out_shape, band_rows=3, method=method)))
    np.testing.assert_allclose(out, scipy_resample(src, out_shape, order), atol=1e-12)


def test_convex_and_reads_only_needed_rows():
    rng = np.random.default_rng(1)
    data = rng.dirichlet(np.full(6, 0.2), size=(40, 30))
    src = RecordingSource(data)
    bands = list(resample_bands(src, (160, 120), band_rows=16))
    out = np.concatenate(bands)
    assert out.shape == (160, 120, 6) and [b.shape[0] for b in bands] == [16] * 10
    assert (out >= 0).all()
    np.testing.assert_allclose(out.sum(-1), 1.0, atol=1e-12)
    # Output rows [16k, 16k+16) at scale 4 have centres in input rows 4k-1 .. 4k+4.
    assert len(src.reads) == 10
    for k, (r0, r1) in enumerate(src.reads):
        assert r0 == max(0, 4 * k - 1) and r1 == min(40, 4 * k + 5)


def test_identity_and_printer_shape():
    rng = np.random.default_rng(2)
    src = rng.dirichlet(np.ones(3), size=(6, 5))
    np.testing.assert_allclose(np.concatenate(list(resample_bands(src, (6, 5)))), src)
    assert printer_shape((1650, 1275), 150, 600) == (6600, 5100)


def test_bad_arguments():
    src = np.full((4, 4, 2), 0.5)
    with pytest.raises(ValueError, match="unknown method 'cubic'"):
        next(resample_bands(src, (8, 8), method="cubic"))
    with pytest.raises(ValueError, match="out_shape must be positive"):
        next(resample_bands(src, (0, 8)))
    with pytest.raises(ValueError, match=r"shape \(H, W, N\)"):
        next(resample_bands(np.zeros((4, 4)), (8, 8)))
    with pytest.raises(ValueError, match="document_ppi"):
        printer_shape((4, 4), 0, 600)


def box_average(src: np.ndarray, out_shape: tuple[int, int]) -> np.ndarray:
    """Independent area average: upsample by nearest to a common multiple grid, then take the
    mean of each output block."""
    h, w, n = src.shape
    ho, wo = out_shape
    ly, lx = np.lcm(h, ho), np.lcm(w, wo)
    fine = src.repeat(ly // h, axis=0).repeat(lx // w, axis=1)
    return fine.reshape(ho, ly // ho, wo, lx // wo, n).mean(axis=(1, 3))


@pytest.mark.parametrize("in_shape,out_shape", [((12, 10), (4, 5)), ((7, 9), (3, 4)),
                                                ((5, 6), (15, 12)), ((9, 8), (6, 8))])
def test_area_matches_block_average_and_reads_only_needed_rows(in_shape, out_shape):
    rng = np.random.default_rng(3)
    data = rng.dirichlet(np.ones(3), size=in_shape)
    src = RecordingSource(data)
    out = np.concatenate(list(resample_bands(src, out_shape, band_rows=2, method="area")))
    np.testing.assert_allclose(out, box_average(data, out_shape), atol=1e-12)
    np.testing.assert_allclose(out.sum(-1), 1.0, atol=1e-12)
    scale = in_shape[0] / out_shape[0]
    for k, (r0, r1) in enumerate(src.reads):
        y0, y1 = 2 * k, min(out_shape[0], 2 * k + 2)
        assert r0 == int(np.floor(y0 * scale)) and r1 == int(np.ceil(y1 * scale - 1e-9))
