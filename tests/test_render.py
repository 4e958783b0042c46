"""gamut.render: sphere pictures from the metrics' samples, sRGB encoding, PNG files."""

from __future__ import annotations

import colour
import numpy as np
import OpenImageIO as oiio
import pytest

from gamut.envmap import constant_envmap
from gamut.metric import EnvironmentMetric, OneOverFMetric, PointLightMetric
from gamut.reflectance import lambert, ward
from gamut.render import encode_srgb8, sphere_image, write_png

WHITE = lambert([1.0, 1.0, 1.0])


def test_one_over_f_sphere_white_centre_and_black_background():
    img = sphere_image(WHITE, "1/f", size=65)
    assert img.shape == (65, 65, 3)
    np.testing.assert_allclose(img[32, 32], 1.0, rtol=2e-3)  # the white matte centre
    assert np.all(img[0, 0] == 0) and np.all(img[3, 6] == 0)  # outside the silhouette
    assert np.all(img[0, 32] > 0)  # just inside the top
    # radial symmetry: pixels at equal radius agree
    np.testing.assert_allclose(img[32, 10], img[10, 32], rtol=1e-12)
    np.testing.assert_allclose(img[32, 10], img[32, 54], rtol=1e-12)


def test_point_light_sphere_is_pi_rho_cos():
    size = 64
    rho = ward([0.3, 0.2, 0.1], [0.2] * 3, 0.1)
    img = sphere_image(rho, PointLightMetric(), size=size)
    # pixel (row 32, col 48): r = |x| from the centre, theta_o = asin(r)
    x = (48 + 0.5) / size * 2 - 1
    y = 1 - (32 + 0.5) / size * 2
    th = np.arcsin(np.hypot(x, y))
    mids = (np.arange(90) + 0.5) * np.pi / 180
    expected = [np.interp(th, mids, np.pi * rho[:, c] * np.cos(mids)) for c in range(3)]
    np.testing.assert_allclose(img[32, 48], expected, rtol=1e-12)


def test_environment_sphere_uses_the_metric_pixels():
    env = constant_envmap((1.0, 0.5, 0.25), width=64)
    m = EnvironmentMetric(env, size=20, env_width=64, normalise="none")
    img = sphere_image(WHITE, m, size=20)
    np.testing.assert_allclose(img[m.pixels[:, 0], m.pixels[:, 1]], m.image(WHITE), rtol=1e-12)
    inside = np.zeros((20, 20), bool)
    inside[m.pixels[:, 0], m.pixels[:, 1]] = True
    assert np.all(img[~inside] == 0)
    np.testing.assert_allclose(img[inside], np.broadcast_to([1.0, 0.5, 0.25], (inside.sum(), 3)), rtol=5e-3)
    other = sphere_image(WHITE, env, size=12)  # an EnvMap directly, default normalisation
    assert other.shape == (12, 12, 3)


def test_sphere_image_bad_input():
    with pytest.raises(ValueError, match="non-finite"):
        sphere_image(np.full((90, 3), np.nan), "1/f")
    with pytest.raises(ValueError, match="one curve set"):
        sphere_image(np.ones((2, 90, 3)), "1/f")
    with pytest.raises(ValueError, match="metric_or_env"):
        sphere_image(WHITE, 3.5)


def test_encode_srgb8_matches_colour_science():
    x = np.linspace(0, 1, 257)
    ref = np.round(colour.cctf_encoding(x, function="sRGB") * 255).astype(np.uint8)
    np.testing.assert_array_equal(encode_srgb8(x), ref)
    assert encode_srgb8([2.0, -1.0, 0.5], exposure=1.0).tolist() == [255, 0, 188]
    assert encode_srgb8([0.25], exposure=4.0).tolist() == [255]
    with pytest.raises(ValueError, match="NaN"):
        encode_srgb8([np.nan])


def test_write_png_round_trip(tmp_path):
    img = sphere_image(ward([0.4, 0.2, 0.1], [0.3] * 3, 0.08), OneOverFMetric(), size=32)
    path = write_png(tmp_path / "sphere.png", img, exposure=0.8)
    back = oiio.ImageBuf(str(path)).get_pixels(oiio.UINT8)
    np.testing.assert_array_equal(back, encode_srgb8(img, exposure=0.8))
    u8 = np.zeros((4, 6, 3), np.uint8)
    u8[1, 2] = [10, 20, 30]
    back = oiio.ImageBuf(str(write_png(tmp_path / "u8.png", u8))).get_pixels(oiio.UINT8)
    np.testing.assert_array_equal(back, u8)
    with pytest.raises(ValueError, match="shape"):
        write_png(tmp_path / "bad.png", np.zeros((4, 4)))
