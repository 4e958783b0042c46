"""Figure 9, quantitatively: the cluster method keeps the variation that clipping and
compression lose, without the gradient method's halo. Plus the measures themselves."""

import numpy as np
import pytest

from gamut.metric import get_metric
from gamut.svbrdf import map_svbrdf
from gamut.svbrdf import contrast as C
from gamut.testcases import figure9_cases, figure9_inkset, figure9_materials

W, H = 24, 4
METHODS = ("clip", "compress", "gradient", "cluster")
#: The figure-9 parameters (gamut.figures.FIGURE9_PARAMS).
#: the paper's objective (the per-region guard off): figure 9 is the paper's case for trading
#: accuracy for contrast (mean Delta E 9.3 against clipping's 6.3), which the default's guard
#: does not allow
PARAMS = {"gradient": {"alpha": 3000.0}, "cluster": {"alpha": 64.0, "guard": None, "hue_guard": None}}


@pytest.fixture(scope="module")
def metric():
    return get_metric("1/f")


@pytest.fixture(scope="module")
def mapped():
    """Mapped curves of the gradient and edge cases by every method (computed once), on the
    paper's two-ink gamut (diffuse + specular)."""
    inks = figure9_inkset()
    assert inks.names == ("diffuse", "specular")
    cases = figure9_cases(W, H)
    out = {}
    for name in ("gradient", "edge"):
        target = cases[name].curves()
        out[name] = {"target": target, "edge_column": cases[name].edge_column}
        for method in METHODS:
            out[name][method] = map_svbrdf(target, inks, method=method, **PARAMS.get(method, {})).mapped_curves()
    return out


def _left_right(curves, metric):
    """Distance between the mean of the leftmost and of the rightmost eighth of the columns."""
    cols = C.column_means(curves)
    k = max(len(cols) // 8, 1)
    return float(metric.distance(cols[:k].mean(axis=0), cols[-k:].mean(axis=0)))


@pytest.mark.parametrize("method", METHODS)
def test_gradient_case_left_to_right_contrast(mapped, metric, method):
    """Figure 9, first cylinder: clipping and compression lose the specular -> metallic
    variation (< 10 %), the gradient and cluster methods keep >= 40 % of it (some diffuse ink
    on the left)."""
    case = mapped["gradient"]
    target = _left_right(case["target"], metric)
    assert target > 10
    kept = _left_right(case[method], metric) / target
    steps = C.contrast_ratio(case["target"], case[method], metric, step=W // 8)
    if method in ("clip", "compress"):
        assert kept < 0.10 and steps < 0.10
    else:
        assert kept >= 0.40 and steps >= 0.40
        left = C.column_means(case[method])[0]
        right = C.column_means(case[method])[-1]
        # the variation goes the paper's way: the left end is the more diffuse one
        assert float(metric.distance(left, figure9_materials()["diffuse"])) < \
            float(metric.distance(right, figure9_materials()["diffuse"]))


@pytest.mark.parametrize("method", METHODS)
def test_edge_case_contrast_and_halo(mapped, metric, method):
    """Figure 9, third cylinder: clipping and compression lose the edge; the cluster method
    keeps >= 40 % of it with both sides flat (<= 10 % of the edge); the gradient method keeps
    it with a halo (the columns next to the edge bent away from their side)."""
    case = mapped["edge"]
    e = case["edge_column"]
    target_edge = C.edge_contrast(case["target"], metric, e)
    assert target_edge > 15
    assert C.side_spread(case["target"], metric, e) < 1e-6
    kept = C.edge_contrast(case[method], metric, e) / target_edge
    spread = C.side_spread(case[method], metric, e)
    if method in ("clip", "compress"):
        assert kept < 0.02
    elif method == "cluster":
        assert kept >= 0.40
        assert spread <= 0.10 * target_edge
    else:
        assert kept >= 0.40
        # a measurable halo (half a Delta E and more; about 1 here, 5 % of the edge), which the
        # cluster method has not
        assert spread >= 0.5
        assert spread > 10 * C.side_spread(case["cluster"], metric, e)
        assert C.halo(case[method], metric, e, band=2) >= 0.5  # next to the edge


def test_noise_case_keeps_detail_where_clipping_flattens_it(metric):
    """The paper's second cylinder: clipping reproduces the in-gamut left half and "loses all
    variations in the right half" (its noise is on the metal's share only, which clips to the
    specular ink); the cluster method at its default keeps some of it (measured 8 %; 30 % at
    alpha 1024, the gradient method 34 %: docs/svbrdf-mapping.md, figure 9)."""
    inks = figure9_inkset()
    case = figure9_cases(16, 4)["noise"]
    target = case.curves()
    right, left = slice(8, None), slice(0, 8)
    clip = map_svbrdf(target, inks, method="clip").mapped_curves()
    cluster = map_svbrdf(target, inks, method="cluster", guard=None, hue_guard=None).mapped_curves()  # the paper's
    detail_target = C.detail(target, metric, right)
    assert C.detail(clip, metric, right) < 1e-6 * detail_target
    assert C.detail(cluster, metric, right) / detail_target > 0.05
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


def test_highlight_of_a_ward_lobe_by_hand():
    """Peak and half width against the Ward lobe's closed form (not the binned curve):
    f_s = rho_s exp(-tan^2 t / a^2) / (4 pi a^2 cos t) over the matte rho_d / pi."""
    from scipy.optimize import brentq

    from gamut.reflectance import lambert, ward

    a, rs = 0.2, 0.3
    peak, width = C.highlight(ward([0.4, 0.4, 0.4], [rs] * 3, a, n_theta=900))
    lobe = lambda t: np.exp(-np.tan(t) ** 2 / a ** 2) / np.cos(t)  # noqa: E731 (1 at t = 0)
    half = np.degrees(brentq(lambda t: lobe(t) - 0.5, 0.0, 1.0))
    assert width == pytest.approx(half, abs=0.05)
    assert peak == pytest.approx(rs / (4 * np.pi * a ** 2), rel=0.01)
    assert C.highlight(lambert([0.7, 0.7, 0.7])) == (pytest.approx(0.0, abs=1e-12), 0.0)
    with pytest.raises(ValueError, match="n_theta, 3"):
        C.highlight(np.zeros((4, 4, 3)))
