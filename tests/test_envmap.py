"""gamut.envmap and the environment metric: real HDR maps, energy, furnace tests, bad files."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from gamut.envmap import EnvMap, EnvMapError, constant_envmap, downsample, read_envmap, texel_directions
from gamut.metric import EnvironmentMetric, OneOverFMetric
from gamut.reflectance import lambert, ward


def write_image(path, pixels: np.ndarray) -> None:
    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(w, h, c, oiio.FLOAT))
    assert out.write_image(np.ascontiguousarray(pixels, dtype=np.float32))
    out.close()


@pytest.fixture(scope="module")
def small_map(envmap_dir):
    maps = sorted(p for p in envmap_dir.glob("*.hdr") if "_1k" not in p.name)
    if not maps:
        pytest.skip("no small HDR maps in the reference data")
    return maps[0]


def test_read_real_map(small_map):
    env = read_envmap(small_map)
    assert env.width == 2 * env.height
    assert env.radiance.dtype == np.float64
    assert np.all(env.radiance >= 0) and env.radiance.max() > 1.0  # HDR: above-white values
    # the same pixels as OpenImageIO's own ImageBuf reading
    ref = oiio.ImageBuf(str(small_map)).get_pixels(oiio.FLOAT)[..., :3]
    np.testing.assert_array_equal(env.radiance, ref.astype(np.float64))


def test_envmap_neither_freezes_nor_aliases_the_callers_array():
    radiance = np.ones((4, 8, 3))
    env = EnvMap(radiance, name="ones")
    radiance[0, 0] = 5.0  # the caller's array stays writable
    assert env.radiance[0, 0, 0] == 1.0  # and the map keeps what it was given
    assert not env.radiance.flags.writeable


def test_solid_angles_and_directions():
    env = constant_envmap(width=64)
    assert env.solid_angles().sum() == pytest.approx(4 * np.pi, rel=1e-12)
    d = texel_directions(32, 64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, rtol=1e-12)
    assert d[0, 0, 1] > 0.99 and d[-1, 0, 1] < -0.99  # top row zenith, bottom nadir
    # the map centre looks along -Z
    centre = (d[15, 31] + d[16, 32]) / 2
    assert centre[2] < -0.99


def test_downsample_keeps_energy(small_map):
    env = read_envmap(small_map)
    # energy by a plain loop over rows with the textbook solid angle of a lat-long texel
    h, w = env.height, env.width
    ref = np.zeros(3)
    for y in range(h):
        t0, t1 = np.pi * y / h, np.pi * (y + 1) / h
        ref += env.radiance[y].sum(axis=0) * (2 * np.pi / w) * (np.cos(t0) - np.cos(t1))
    for width in (128, 96, 20):
        small = downsample(env, width)
        assert small.radiance.shape == (width // 2, width, 3)
        np.testing.assert_allclose(small.energy(), ref, rtol=1e-10)
    assert downsample(env, env.width) is env


def test_downsample_integer_factor_is_an_area_weighted_mean():
    rng = np.random.default_rng(0)
    env = EnvMap(rng.uniform(0, 5, size=(8, 16, 3)))
    small = downsample(env, 8)
    sa = env.solid_angles()
    block = env.radiance[0:2, 2:4]
    expected = (block * sa[0:2, 2:4, None]).sum((0, 1)) / sa[0:2, 2:4].sum()
    np.testing.assert_allclose(small.radiance[0, 1], expected, rtol=1e-12)


def test_truncated_file_raises_naming_it(small_map, tmp_path):
    data = small_map.read_bytes()
    bad = tmp_path / "cut.hdr"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(EnvMapError, match="cut.hdr"):
        read_envmap(bad)
    with pytest.raises(ValueError, match="cut.hdr"):  # EnvMapError is a ValueError
        EnvironmentMetric(bad)


@pytest.mark.parametrize("content", [b"", b"#?RADIANCE\nnot really\n", b"\x00" * 100])
def test_garbage_file_raises(tmp_path, content):
    bad = tmp_path / "junk.hdr"
    bad.write_bytes(content)
    with pytest.raises(EnvMapError, match="junk.hdr"):
        read_envmap(bad)


def test_missing_file_raises(tmp_path):
    with pytest.raises(EnvMapError, match="nothere.hdr"):
        read_envmap(tmp_path / "nothere.hdr")


def test_non_latlong_and_bad_values_raise(tmp_path):
    square = tmp_path / "square.exr"
    write_image(square, np.ones((16, 16, 3)))
    with pytest.raises(EnvMapError, match="twice as wide"):
        read_envmap(square)
    nan = np.ones((8, 16, 3))
    nan[2, 3, 1] = np.nan
    write_image(tmp_path / "nan.exr", nan)
    with pytest.raises(EnvMapError, match="NaN"):
        read_envmap(tmp_path / "nan.exr")
    neg = np.ones((8, 16, 3))
    neg[1, 1, 0] = -2
    write_image(tmp_path / "neg.exr", neg)
    with pytest.raises(EnvMapError, match="negative"):
        read_envmap(tmp_path / "neg.exr")
    with pytest.raises(EnvMapError, match="shape"):
        EnvMap(np.ones((4, 8)))


# ------------------------------------------------------------------ environment metric


def test_white_furnace_lambertian_radiance_is_analytic():
    """Constant radiance L: a Lambertian sphere of albedo a shows a L everywhere."""
    env = constant_envmap((2.0, 1.0, 0.5), width=256)
    m = EnvironmentMetric(env, size=24, normalise="none")
    img = m.image(lambert([0.8, 0.8, 0.8]))
    np.testing.assert_allclose(img, np.broadcast_to([1.6, 0.8, 0.4], img.shape), rtol=2e-3)


def test_sky_hemisphere_lambertian_is_analytic():
    """Radiance 1 above the horizon, 0 below: irradiance pi (1 + n_y) / 2, so a white
    Lambertian sphere shows (1 + n_y) / 2 (n_y: the normal's upward component)."""
    d = texel_directions(128, 256)
    env = EnvMap(np.repeat((d[..., 1:2] > 0).astype(float), 3, axis=2))
    m = EnvironmentMetric(env, size=24, normalise="none")
    img = m.image(lambert([1.0, 1.0, 1.0]))[:, 1]
    expected = (1 + m.normals[:, 1]) / 2
    np.testing.assert_allclose(img, expected, atol=4e-3)


def test_furnace_glossy_centre_pixel_is_analytic():
    """Constant radiance 1, glossy Ward curve: at the centre pixel (n = wo) theta_h = theta_i / 2,
    so the radiance is 2 pi * integral_0^{pi/2} rho(theta_i / 2) cos(theta_i) sin(theta_i) dtheta_i
    (a 1-D integral, done by scipy with rho looked up per bin)."""
    from scipy.integrate import quad

    env = constant_envmap((1.0, 1.0, 1.0), width=256)
    m = EnvironmentMetric(env, size=15, env_width=256, normalise="none")
    rho = ward([0.05] * 3, [0.5] * 3, 0.15)
    centre = int(np.argmax(m.normals[:, 2]))
    assert m.normals[centre, 2] == pytest.approx(1.0, abs=1e-12)
    curve = rho[:, 0]
    edges = np.radians(np.arange(0, 46)) * 2  # theta_i at the theta_h bin edges (1 degree bins)
    ref = 2 * np.pi * sum(
        quad(lambda t, v=curve[k]: v * np.cos(t) * np.sin(t), edges[k], min(edges[k + 1], np.pi / 2))[0]
        for k in range(45)
    )
    img = m.image(rho)
    assert img[centre, 0] == pytest.approx(ref, rel=2e-3)  # measured 3e-4
    np.testing.assert_allclose(img[:, 0], img[:, 2], rtol=1e-12)  # white light, grey curve


def test_normalisation_rules():
    env = constant_envmap((1.0, 1.0, 1.0), width=64)
    white = lambert([1.0, 1.0, 1.0])
    m = EnvironmentMetric(env, size=16, env_width=64)
    lum = m.image(white) @ np.array([0.2126, 0.7152, 0.0722])
    assert lum @ m.sample_weights / m.sample_weights.sum() == pytest.approx(1.0, rel=1e-12)
    mc = EnvironmentMetric(env, size=16, env_width=64, normalise="centre")
    lum = mc.image(white) @ np.array([0.2126, 0.7152, 0.0722])
    assert lum[np.argmax(mc.normals[:, 2])] == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(ValueError, match="normalise"):
        EnvironmentMetric(env, normalise="bogus")
    with pytest.raises(ValueError, match="zero luminance"):
        EnvironmentMetric(constant_envmap((0.0, 0.0, 0.0), width=16))


def test_real_map_metric(small_map):
    m = EnvironmentMetric(small_map, size=32, env_width=128)
    assert m.operator.shape[0] == 3 and m.operator.shape[2] == 90
    assert m.sample_weights.sum() == pytest.approx(np.pi, rel=0.05)
    red = ward([0.5, 0.1, 0.1], [0.1] * 3, 0.05)
    blue = ward([0.1, 0.1, 0.5], [0.1] * 3, 0.05)
    matte_red = lambert([0.6, 0.12, 0.12])
    d_colour = float(m.distance(red, blue))
    d_gloss = float(m.distance(red, matte_red))
    assert d_colour > 0 and d_gloss > 0
    assert float(m.distance(red, red)) == 0.0
    # agrees in ordering with the 1/f metric on these clear-cut pairs
    f = OneOverFMetric()
    assert (d_colour > d_gloss) == (float(f.distance(red, blue)) > float(f.distance(red, matte_red)))


def test_env_operator_matches_direct_render():
    """The operator for one pixel equals a direct sum over texels of E cos(theta_i) dOmega
    rho(theta_h), computed here with explicit vectors and the curve looked up by angle."""
    rng = np.random.default_rng(7)
    env = EnvMap(rng.uniform(0, 2, size=(16, 32, 3)))
    m = EnvironmentMetric(env, size=8, normalise="none")
    rho = ward([0.2, 0.3, 0.4], [0.3] * 3, 0.2)
    img = m.image(rho)
    k = 5
    n = m.normals[k]
    wo = np.array([0.0, 0.0, 1.0])
    total = np.zeros(3)
    sa = env.solid_angles()
    for y in range(16):
        for x in range(32):
            wi = env.directions()[y, x]
            ci = float(n @ wi)
            if ci <= 0:
                continue
            h = (wi + wo) / np.linalg.norm(wi + wo)
            th = np.degrees(np.arccos(np.clip(n @ h, -1, 1)))
            total += env.radiance[y, x] * ci * sa[y, x] * rho[min(int(th), 89)]
    np.testing.assert_allclose(img[k], total, rtol=1e-10)


# ------------------------------------------------------------------ adaptive sampling


def sun_env(width: int = 128) -> EnvMap:
    """Dim sky plus one very bright texel (a sun) in front of the sphere, up and to the right."""
    d = texel_directions(width // 2, width)
    rad = 0.2 + 0.3 * np.clip(d[..., 1:2], 0, 1) * np.ones(3)
    sun = np.array([0.35, 0.45, 0.82])
    j = np.unravel_index(np.argmax(d @ (sun / np.linalg.norm(sun))), d.shape[:2])
    rad[j] = 5000.0
    return EnvMap(rad, name="sun")


def test_adaptive_samples_cover_the_disk_and_refine_only_near_the_sun():
    from gamut.metric.environment import adaptive_sphere_samples, bright_half_vectors, sphere_pixels

    env = sun_env()
    targets = bright_half_vectors(env)
    assert len(targets) == 1
    plain_pix, plain_n = sphere_pixels(32)
    pix, normals, w = adaptive_sphere_samples(32, targets, 6, np.radians(3))
    assert len(pix) > len(plain_pix)
    # the sample areas add up to the disk's area as the plain grid's do (both ~pi)
    assert w.sum() == pytest.approx(np.pi, rel=0.01)
    assert w.sum() == pytest.approx(len(plain_pix) * (2 / 32) ** 2, rel=0.01)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-12)
    fine = w < (2 / 32) ** 2
    # every refined sample is near the sun's highlight centre
    ang = np.degrees(np.arccos(np.clip(normals[fine] @ targets[0], -1, 1)))
    assert ang.max() < 3 + 15
    # no bright texel (a constant map): nothing is refined, the operator is the plain one
    flat = constant_envmap(width=64)
    a = EnvironmentMetric(flat, size=16, env_width=64, refine=6)
    b = EnvironmentMetric(flat, size=16, env_width=64)
    np.testing.assert_array_equal(a.operator, b.operator)


def test_adaptive_sampling_converges_to_the_fine_grid():
    """Chrome-like curve under a sun: the distance needs the highlight resolved. The adaptive
    32 px x 8 metric matches a plain 256 px grid; a plain 32 px grid does not (it misses or
    overweights the few-pixel highlight)."""
    env = sun_env()
    chrome = ward([0.01] * 3, [0.9] * 3, 0.02)
    grey = ward([0.2] * 3, [0.05] * 3, 0.3)
    fine = float(EnvironmentMetric(env, size=256, env_width=128).distance(chrome, grey))
    adaptive = float(EnvironmentMetric(env, size=32, env_width=128, refine=8).distance(chrome, grey))
    plain = float(EnvironmentMetric(env, size=32, env_width=128).distance(chrome, grey))
    assert adaptive == pytest.approx(fine, rel=0.03)
    assert abs(plain / fine - 1) > abs(adaptive / fine - 1)
