"""The CasADi twin of the colour pipeline and metrics, against colour-science and the numpy metrics."""

from __future__ import annotations

import casadi as ca
import colour
import numpy as np
import pytest

from gamut.colour import WHITE_D50_XYZ
from gamut.inks import load_inkset
from gamut.metric import get_metric
from gamut.symbolic import (
    curves_objective,
    distance_function,
    lab_from_xyzn_sym,
    perceptual_from_image_sym,
    weights_objective,
    weights_perceptual,
)

D50 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D50"]


@pytest.fixture(scope="module")
def inks():
    return load_inkset("alps-reference").subset(names=["paper", "silver+cyan", "gold+finish", "white+magenta",
                                                       "paper+black", "silver+yellow+finish"])


@pytest.fixture(scope="module", params=["1/f", "point", "theta-h-l2", "cosine"])
def metric(request):
    return get_metric(request.param)


def _eval(expr_fn, arr):
    x = ca.SX.sym("x", *arr.shape)
    return np.array(ca.Function("f", [x], [expr_fn(x)])(arr))


def test_lab_matches_colour_science_including_the_linear_toe():
    rng = np.random.default_rng(1)
    xyz = np.concatenate([rng.uniform(0, 1.5, (40, 3)), rng.uniform(0, 0.008, (10, 3))])  # some below (6/29)^3
    ours = _eval(lab_from_xyzn_sym, xyz / WHITE_D50_XYZ)
    ref = colour.XYZ_to_Lab(xyz, D50)
    np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_perceptual_from_linear_srgb_matches_colour_science():
    rng = np.random.default_rng(2)
    rgb = rng.uniform(0, 2, (30, 3))
    ours = _eval(lambda v: perceptual_from_image_sym("lab", v), rgb)
    xyz = colour.RGB_to_XYZ(rgb, colour.RGB_COLOURSPACES["sRGB"], illuminant=D50,
                            chromatic_adaptation_transform="Bradford", apply_cctf_decoding=False)
    ref = colour.XYZ_to_Lab(xyz, D50)
    # colour-science derives the sRGB matrix from the primaries; the project uses the
    # standard's rounded matrix: they differ in the 4th decimal.
    assert np.max(np.linalg.norm(ours - ref, axis=-1)) < 0.05
    np.testing.assert_array_equal(_eval(lambda v: perceptual_from_image_sym("rgb", v), rgb), rgb)
    with pytest.raises(ValueError, match="colour_space"):
        perceptual_from_image_sym("hsv", ca.SX.sym("v", 2, 3))


def test_weights_objective_is_the_metric_to_the_power_p(inks, metric):
    F = weights_objective(metric, inks.curves)
    rng = np.random.default_rng(3)
    y = load_inkset("alps-reference").curves[[7, 30, 44]] * rng.uniform(0.5, 1.5, (3, 1, 3))
    for k in range(3):
        x = rng.dirichlet(np.ones(len(inks)))
        mix = np.tensordot(x, inks.curves, 1)
        got = float(F(x, metric.perceptual(y[k])))
        expect = float(metric.distance(mix, y[k])) ** metric.p
        assert got == pytest.approx(expect, rel=1e-10)


def test_curves_objective_and_distance_function(inks, metric):
    D = curves_objective(metric)
    d = distance_function(metric)
    a, b = inks.curves[1], inks.curves[4] + 0.01
    assert float(d(a, b)) == pytest.approx(float(metric.distance(a, b)), rel=1e-10)
    assert float(D(a, metric.perceptual(b))) == pytest.approx(float(metric.distance(a, b)) ** metric.p, rel=1e-10)
    # D composes and differentiates (d = D^(1/p) does not at 0): its gradient in rho vanishes
    # at rho = rho2 and matches central differences elsewhere.
    r = ca.SX.sym("r", metric.n_theta, 3)
    grad = ca.Function("g", [r], [ca.gradient(D(r, metric.perceptual(b)), r)])
    assert np.abs(np.array(grad(b))).max() < 1e-9
    g = np.array(grad(a))
    h = 1e-7
    for t, c in ((0, 0), (10, 1), (40, 2)):
        e = np.zeros_like(a)
        e[t, c] = h
        fd = (metric.distance(a + e, b) ** metric.p - metric.distance(a - e, b) ** metric.p) / (2 * h)
        assert g[t, c] == pytest.approx(float(fd), rel=1e-5, abs=1e-9 * abs(g).max())


def test_function_maps_over_many_targets(inks):
    m = get_metric("1/f")
    F = weights_objective(m, inks.curves)
    targets = m.perceptual(inks.curves)  # (6, S, 3)
    x = np.full(len(inks), 1 / len(inks))
    mapped = F.map(len(inks))
    got = np.array(mapped(np.tile(x[:, None], (1, len(inks))), np.hstack(list(targets)))).ravel()
    expect = m.distance(np.tensordot(x, inks.curves, 1)[None], inks.curves) ** 4
    np.testing.assert_allclose(got, expect, rtol=1e-10)


def test_weights_perceptual_for_coupled_problems(inks, metric):
    P = weights_perceptual(metric, inks.curves)
    rng = np.random.default_rng(4)
    xu, xv = rng.dirichlet(np.ones(len(inks)), size=2)
    pu, pv = np.array(P(xu)), np.array(P(xv))
    np.testing.assert_allclose(pu, metric.perceptual(np.tensordot(xu, inks.curves, 1)), rtol=1e-10, atol=1e-10)
    # A difference term built from it: D of the perceptual differences equals the metric's
    # reduction (sum_s w_s |.|^p) written out in numpy.
    u = ca.SX.sym("u", len(inks))
    v = ca.SX.sym("v", len(inks))
    from gamut.symbolic import power_distance_sym

    diff = ca.Function("diff", [u, v], [power_distance_sym(metric, P(u), P(v))])
    expect = np.sum(metric.sample_weights * np.sum((pu - pv) ** 2, axis=1) ** (metric.p / 2))
    assert float(diff(xu, xv)) == pytest.approx(expect, rel=1e-10)
