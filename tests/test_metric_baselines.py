"""Baseline metrics: point light, theta_h L2 and the cosine metric, against direct formulas."""

from __future__ import annotations

import numpy as np
import pytest

from gamut.colour import linear_srgb_to_lab
from gamut.metric import CosineMetric, PointLightMetric, ThetaHL2Metric
from gamut.metric.baselines import cosine_bin_weights
from gamut.reflectance import lambert, theta_h_midpoints, ward

N = 90


def test_point_light_image_is_pi_rho_cos():
    m = PointLightMetric()
    rho = ward([0.3, 0.2, 0.1], [0.2] * 3, 0.1)
    th = theta_h_midpoints(N)
    np.testing.assert_allclose(m.image(rho), np.pi * rho * np.cos(th)[:, None], rtol=1e-12)
    assert m.image(lambert([1, 1, 1]))[0] == pytest.approx([1, 1, 1], rel=1e-4)


def test_theta_h_l2_formula():
    m = ThetaHL2Metric()
    a = ward([0.3, 0.2, 0.1], [0.2] * 3, 0.1)
    b = ward([0.1, 0.2, 0.3], [0.4] * 3, 0.3)
    de = np.linalg.norm(linear_srgb_to_lab(np.pi * a) - linear_srgb_to_lab(np.pi * b), axis=-1)
    ref = np.sqrt(np.sum(de**2) * (np.pi / 2 / N))
    assert float(m.distance(a, b)) == pytest.approx(ref, rel=1e-10)
    assert m.p == 2


def test_cosine_weights_total_is_pi_squared():
    # integral over both hemispheres of cos(theta_i) cos(theta_o) = pi * pi
    assert cosine_bin_weights(N).sum() == pytest.approx(np.pi**2, rel=1e-8)


def test_cosine_weights_against_monte_carlo():
    """Uniform random (wi, wo) pairs on the hemisphere, histogram of theta_h weighted by
    cos(theta_i) cos(theta_o) (2 pi)^2 / samples."""
    rng = np.random.default_rng(11)
    n = 2_000_000

    def hemisphere(k):
        z = rng.uniform(0, 1, k)
        phi = rng.uniform(0, 2 * np.pi, k)
        r = np.sqrt(1 - z**2)
        return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)

    wi, wo = hemisphere(n), hemisphere(n)
    h = wi + wo
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    th = np.arccos(np.clip(h[:, 2], -1, 1))
    nb = 6
    idx = np.minimum((th / (np.pi / 2 / nb)).astype(int), nb - 1)
    mc = np.bincount(idx, weights=wi[:, 2] * wo[:, 2], minlength=nb) * (2 * np.pi) ** 2 / n
    np.testing.assert_allclose(cosine_bin_weights(nb), mc, rtol=0.01, atol=0.01)


def test_cosine_metric_is_weighted_rgb_l2():
    m = CosineMetric()
    assert m.colour_space == "rgb" and m.p == 2
    black = np.zeros((N, 3))
    white = lambert([1, 1, 1])
    # black vs white Lambertian: weights sum to 1, per-channel difference 1 -> sqrt(3)
    assert float(m.distance(black, white)) == pytest.approx(np.sqrt(3), rel=1e-8)
    a = ward([0.3, 0.2, 0.1], [0.2] * 3, 0.1)
    b = ward([0.1, 0.2, 0.3], [0.4] * 3, 0.3)
    w = cosine_bin_weights(N)
    ref = np.sqrt(np.sum(w[:, None] * (a - b) ** 2))
    assert float(m.distance(a, b)) == pytest.approx(ref, rel=1e-10)
