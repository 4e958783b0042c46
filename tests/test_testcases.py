"""The paper's test svBRDFs: shapes, convexity, and the gamut relations each case is built on."""

import numpy as np
import pytest

from gamut.metric import get_metric
from gamut.project import project
from gamut.testcases import (all_cases, figure9_cases, figure9_inkset, figure9_materials, figure11_case,
                             figure12_case, figure13_case, restricted_gamuts, scaled_inkset)


@pytest.fixture(scope="module")
def metric():
    return get_metric("1/f")


def test_figure9_cases_are_convex_basis_documents():
    cases = figure9_cases(20, 5)
    assert set(cases) == {"gradient", "noise", "edge"}
    for case in cases.values():
        assert case.weights.shape[:2] == (5, 20)
        assert case.weights.shape[2] == case.basis_curves.shape[0] == len(case.basis_names)
        np.testing.assert_allclose(case.weights.sum(-1), 1.0)
        assert case.weights.min() >= 0
        curves = case.curves()
        assert curves.shape == (5, 20, 90, 3)
        expect = sum(w * c for w, c in zip(case.weights[2, 7], case.basis_curves))
        np.testing.assert_allclose(curves[2, 7], expect)


def test_figure9_gamut_relations(metric):
    inks = figure9_inkset()
    mats = figure9_materials()
    metals = np.stack([mats["metallic"], mats["bright-metallic"], mats["satin-metallic"]])
    r = project(metals, inks, metric, method="batched")
    # the metals are out of gamut and all map onto the specular ink alone (as in the paper)
    assert np.all(r.distance > 10)
    np.testing.assert_allclose(r.weights[:, 1], 1.0, atol=0.01)
    inside = project(np.stack([mats["diffuse"], mats["specular"]]), inks, metric, method="batched")
    assert np.all(inside.distance < 1e-3)


def test_figure9_case_layouts(metric):
    cases = figure9_cases(16, 4, seed=2)
    edge = cases["edge"]
    assert edge.edge_column == 8
    np.testing.assert_array_equal(edge.weights[:, :8, 0], 1.0)
    np.testing.assert_array_equal(edge.weights[:, 8:, 1], 1.0)
    grad = cases["gradient"].weights
    assert np.all(np.diff(grad[0, :, 1]) > 0) and np.all(grad[0] == grad[-1])
    noise = cases["noise"]
    # noisy: rows differ; left half mixes diffuse and specular, right half reaches the metal
    assert not np.allclose(noise.weights[0], noise.weights[1])
    assert noise.weights[:, :4, 2].max() < 0.2 < noise.weights[:, 12:, 2].min()
    np.testing.assert_array_equal(figure9_cases(16, 4, seed=2)["noise"].weights, noise.weights)


def test_figure9_rejects_tiny_sizes():
    with pytest.raises(ValueError, match="width"):
        figure9_cases(1, 4)


def test_harder_cases(metric):
    base = figure9_inkset()
    dark = scaled_inkset(base, 0.9)
    np.testing.assert_allclose(dark.curves, 0.9 * base.curves)
    c11 = figure11_case(12, 8, inkset=base)
    np.testing.assert_allclose(c11.weights[..., 3], 0.25)  # 25 % white everywhere
    np.testing.assert_allclose(c11.inkset.curves, 0.9 * base.curves)
    c13 = figure13_case(16, 16, inkset=base)
    # mapped brass is in the gamut, brass itself is not
    r = project(c13.basis_curves[:2], base, metric, method="batched")
    assert r.distance[1] < 0.5 < r.distance[0]
    np.testing.assert_allclose(c13.weights.sum(-1), 1.0)
    c12 = figure12_case(8, 8)
    gamuts = restricted_gamuts(c12.inkset)
    sizes = [len(g) for g in gamuts.values()]
    assert sizes[0] > sizes[1] > sizes[3] and sizes[1] >= sizes[2] >= sizes[3]


def test_all_cases_names():
    cases = all_cases(8)
    assert set(cases) == {"gradient", "noise", "edge", "copper-brass", "darkened-white", "dove", "brass-wheel"}
    for case in cases.values():
        assert case.inkset.n_theta == case.basis_curves.shape[1]


def test_all_cases_on_a_coarser_grid():
    # figure 13's mapped brass was projected with the 90-bin default metric: "grid mismatch"
    cases = all_cases(8, n_theta=45)
    assert all(c.curves().shape[2] == 45 for c in cases.values())
    wheel = cases["brass-wheel"]
    metric45 = get_metric("1/f", n_theta=45)
    brass, mapped = wheel.basis_curves[0], wheel.basis_curves[1]
    # the mapped basis is the projection of brass: as near as the batched solver gets
    ref = project(brass[None], wheel.inkset, metric45, method="batched")
    assert float(metric45.distance(mapped, brass)) == pytest.approx(float(ref.distance[0]), abs=1e-3)
