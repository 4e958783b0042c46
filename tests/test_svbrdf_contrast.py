"""Figure 9, quantitatively: the cluster method keeps the variation that clipping and
compression lose, without the gradient method's halo. Plus the measures themselves."""

import numpy as np
import pytest

from gamut.metric import get_metric
from gamut.svbrdf import map_svbrdf
from gamut.svbrdf import contrast as C
from gamut.testcases import figure9_cases, figure9_inkset, figure9_materials

W, H = 24, 6
METHODS = ("clip", "compress", "gradient", "cluster")


@pytest.fixture(scope="module")
def metric():
    return get_metric("1/f")


@pytest.fixture(scope="module")
def mapped():
    """Mapped curves of the gradient and edge cases by every method (computed once)."""
    inks = figure9_inkset()
    cases = figure9_cases(W, H)
    out = {}
    for name in ("gradient", "edge"):
        target = cases[name].curves()
        out[name] = {"target": target, "edge_column": cases[name].edge_column}
        for method in METHODS:
            out[name][method] = map_svbrdf(target, inks, method=method).mapped_curves()
    return out


def test_gradient_case_contrast(mapped, metric):
    case = mapped["gradient"]
    ratio = {m: C.contrast_ratio(case["target"], case[m], metric, step=W // 8) for m in METHODS}
    assert ratio["clip"] < 0.02 and ratio["compress"] < 0.02  # all variation lost
    assert ratio["cluster"] > 0.15
    # the gradient method's pixel edges each carry 1/W of the variation, and D_diff ~ diff^4
    # makes them negligible against the pixels' own errors: it keeps (almost) none
    assert ratio["gradient"] < ratio["cluster"] / 2


def test_edge_case_contrast_and_halo(mapped, metric):
    case = mapped["edge"]
    e = case["edge_column"]
    target_edge = C.edge_contrast(case["target"], metric, e, gap=2)
    assert target_edge > 20
    kept = {m: C.edge_contrast(case[m], metric, e, gap=2) / target_edge for m in METHODS}
    halo = {m: C.halo(case[m], metric, e, band=3) for m in METHODS}
    assert kept["clip"] < 0.02 and kept["compress"] < 0.02  # the edge is lost
    assert kept["cluster"] > 0.2  # the edge is kept ...
    assert halo["cluster"] < 0.5  # ... without a halo
    assert halo["gradient"] > 2.0  # the gradient method's halo
    assert C.halo(case["target"], metric, e, band=3) < 1e-6


def test_noise_case_keeps_detail_where_clipping_flattens_it(metric):
    inks = figure9_inkset()
    case = figure9_cases(16, 4)["noise"]
    target = case.curves()
    right, left = slice(8, None), slice(0, 8)
    clip = map_svbrdf(target, inks, method="clip").mapped_curves()
    cluster = map_svbrdf(target, inks, method="cluster").mapped_curves()
    detail_target = C.detail(target, metric, right)
    assert C.detail(cluster, metric, right) / detail_target > C.detail(clip, metric, right) / detail_target + 0.15
    # the in-gamut half: clipping is exact there, the cluster method stays close
    assert C.detail(clip, metric, left) / C.detail(target, metric, left) > 0.9
    assert C.detail(cluster, metric, left) / C.detail(target, metric, left) > 0.6


def test_measures_by_hand(metric):
    mats = figure9_materials()
    a, b = mats["diffuse"], mats["specular"]
    img = np.empty((2, 6, 90, 3))
    img[:, :3], img[:, 3:] = a, b
    d = float(metric.distance(a, b))
    assert C.column_contrast(img, metric) == pytest.approx(d)  # one step of d, the rest 0
    assert C.edge_contrast(img, metric, 3, gap=1) == pytest.approx(d)
    assert C.halo(img, metric, 3, band=1) == pytest.approx(0.0, abs=1e-9)
    img2 = img.copy()
    img2[:, 2] = b  # the column next to the edge overshoots to the other side
    assert C.halo(img2, metric, 3, band=1) == pytest.approx(d)
    mid = 0.5 * (a + b)
    expect = 0.5 * (float(metric.distance(a, mid)) + float(metric.distance(b, mid)))
    assert C.detail(img, metric) == pytest.approx(expect)
    with pytest.raises(ValueError, match="edge_column"):
        C.halo(img, metric, 0)
    with pytest.raises(ValueError, match="band"):
        C.halo(img, metric, 3, band=3)
