"""Figures 10-13 on their restricted gamuts: clipping loses the contrast between the materials,
the cluster method recovers it (measured on the maps); the sheets are labelled and readable."""

import numpy as np
import pytest

from gamut.figures import CLUSTER_PARAMS, build_figure, main, region_contrast, restricted_case
from gamut.metric import get_metric
from gamut.svbrdf import map_svbrdf

SIZE = 16


@pytest.fixture(scope="module")
def metric():
    return get_metric("1/f")


#: The issue's bounds: clipping keeps at most half of the target's contrast, and the cluster
#: method recovers at least half of what clipping lost.
CLIP_KEEPS_AT_MOST, CLUSTER_RECOVERS_AT_LEAST = 0.5, 0.5


def _measure(number, metric):
    case, bases, text = restricted_case(number, SIZE)
    assert text and len(case.inkset) < 57  # a restricted gamut, stated
    target = case.curves()
    ct = region_contrast(case, target, bases, metric)
    clip = region_contrast(case, map_svbrdf(target, case.inkset, method="clip").mapped_curves(), bases, metric)
    cluster = region_contrast(case, map_svbrdf(target, case.inkset, method="cluster",
                                               **CLUSTER_PARAMS[number]).mapped_curves(), bases, metric)
    assert ct > 5
    return ct, clip, cluster


@pytest.mark.slow
@pytest.mark.parametrize("number", [
    10, 11,
    pytest.param(12, marks=pytest.mark.xfail(strict=True, reason=(
        "not met: on the diffuse-only gamut the cluster method recovers nothing of the gloss "
        "difference clipping loses (docs/svbrdf-mapping.md, figure 12)"))),
    13])
def test_clipping_loses_the_contrast_and_cluster_recovers_it(metric, number):
    ct, clip, cluster = _measure(number, metric)
    assert clip <= CLIP_KEEPS_AT_MOST * ct, f"clipping keeps {clip / ct:.0%} of the contrast"
    assert cluster - clip >= CLUSTER_RECOVERS_AT_LEAST * (ct - clip), \
        f"cluster recovers {(cluster - clip) / (ct - clip):.0%} of what clipping lost"


def test_the_perceptual_difference_term_does_not_recover_figure_13(metric):
    """Why figures 10, 11 and 13 use the paper's reflectance difference: with the CIELAB-image
    difference term the cluster method recovers little of the brass / mapped-brass contrast
    (it compares difference vectors, and the foil-less gamut has no direction near the lost
    one), at any alpha."""
    case, bases, _ = restricted_case(13, SIZE)
    target = case.curves()
    ct = region_contrast(case, target, bases, metric)
    clip = region_contrast(case, map_svbrdf(target, case.inkset, method="clip").mapped_curves(), bases, metric)
    cluster = region_contrast(case, map_svbrdf(target, case.inkset, method="cluster", alpha=1024.0,
                                               difference="perceptual").mapped_curves(), bases, metric)
    assert (cluster - clip) < 0.3 * (ct - clip)


def test_region_contrast_by_hand(metric):
    case, bases, _ = restricted_case(10, 8)
    img = case.curves()
    labels = np.argmax(case.weights, axis=-1)
    a, b = img[labels == 0].mean(axis=0), img[labels == 1].mean(axis=0)
    assert region_contrast(case, img, bases, metric) == pytest.approx(float(metric.distance(a, b)))
    flat = np.broadcast_to(img.mean(axis=(0, 1)), img.shape)
    assert region_contrast(case, flat, bases, metric) == pytest.approx(0.0, abs=1e-9)


def test_figure_sheet_is_labelled_and_large_enough(tmp_path):
    from gamut.proofsheet import MIN_TILE

    sheet = build_figure(13, 8)
    assert sheet.cols == ["target", "clip", "cluster"] and len(sheet.rows) == 2
    assert any("without foils" in n for n in sheet.notes)
    assert all(min(t.shape) >= MIN_TILE for row in sheet.tiles for t in row)
    path = sheet.write(tmp_path)
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    assert not buf.has_error and buf.spec().width >= 3 * MIN_TILE


def test_cli_rejects_an_unknown_figure(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--figures", "8"]) == 2
    assert "unknown figure" in capsys.readouterr().err
