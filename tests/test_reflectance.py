"""Tests of gamut.reflectance: the theta_h grid, check_curves and the analytic models.

The models are checked against BRDFs written out here from explicit vectors (n, l, v, h) at
l = v = h, averaged over each bin by brute-force sampling or scipy's adaptive quadrature:
an independent computation from the module's lobe-variable Gauss-Legendre rule.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from gamut.reflectance import (
    ALPHA_MIN,
    N_THETA,
    check_curves,
    cook_torrance_ggx,
    gltf_metallic_roughness,
    lambert,
    theta_h_edges,
    theta_h_midpoints,
    ward,
)

NORMAL = np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------------------------
# reference BRDFs from vectors


def _directions(theta: np.ndarray) -> np.ndarray:
    """Unit vectors at polar angle theta in the x-z plane, shape (len(theta), 3)."""
    theta = np.asarray(theta, dtype=float)
    return np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=-1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


def _half(l: np.ndarray, v: np.ndarray) -> np.ndarray:
    h = l + v
    return h / np.linalg.norm(h, axis=-1, keepdims=True)


def ward_from_vectors(l, v, rho_d, rho_s, alpha):
    """Ward 1992 isotropic, eq. 5a, from vectors; returns (..., 3)."""
    h = _half(l, v)
    nh = _dot(NORMAL, h)
    tan2 = (1.0 - nh**2) / nh**2
    spec = np.exp(-tan2 / alpha**2) / (4 * np.pi * alpha**2 * np.sqrt(_dot(NORMAL, l) * _dot(NORMAL, v)))
    return np.asarray(rho_d) / np.pi + spec[..., None] * np.asarray(rho_s)


def _ggx_d(nh, alpha):
    return alpha**2 * (nh > 0) / (np.pi * (nh**2 * (alpha**2 - 1) + 1) ** 2)


def _smith_g1(nx, hx, alpha):
    return 2 * np.abs(nx) * (hx > 0) / (np.abs(nx) + np.sqrt(alpha**2 + (1 - alpha**2) * nx**2))


def ggx_from_vectors(l, v, diffuse, f0, alpha):
    """Lambert + F D G / (4 n.l n.v), GGX D, separable Smith G, Schlick F; (..., 3)."""
    h = _half(l, v)
    nl, nv, nh, vh = _dot(NORMAL, l), _dot(NORMAL, v), _dot(NORMAL, h), _dot(v, h)
    g = _smith_g1(nl, _dot(h, l), alpha) * _smith_g1(nv, vh, alpha)
    f0 = np.asarray(f0)
    fresnel = f0 + (1 - f0) * (1 - vh[..., None]) ** 5
    spec = (_ggx_d(nh, alpha) * g / (4 * nl * nv))[..., None]
    return np.asarray(diffuse) / np.pi + fresnel * spec


def gltf_from_vectors(l, v, base, metallic, roughness):
    """glTF 2.0 Appendix B written out literally: mix(dielectric_brdf, metal_brdf, metallic)."""
    base = np.asarray(base, dtype=float)
    alpha = roughness**2
    h = _half(l, v)
    nl, nv, nh, vh = _dot(NORMAL, l), _dot(NORMAL, v), _dot(NORMAL, h), _dot(v, h)
    # V = G / (4 |N.L| |N.V|) with the separable Smith G, as the specification writes it
    vis = (
        (_dot(h, l) > 0)
        * (vh > 0)
        / (np.abs(nl) + np.sqrt(alpha**2 + (1 - alpha**2) * nl**2))
        / (np.abs(nv) + np.sqrt(alpha**2 + (1 - alpha**2) * nv**2))
    )
    specular_brdf = (vis * _ggx_d(nh, alpha))[..., None]
    diffuse_brdf = base / np.pi
    # conductor_fresnel(f0 = baseColor, bsdf = specular_brdf)
    metal_brdf = specular_brdf * (base + (1 - base) * (1 - np.abs(vh[..., None])) ** 5)
    # fresnel_mix(ior = 1.5, base = diffuse_brdf, layer = specular_brdf)
    f0 = ((1 - 1.5) / (1 + 1.5)) ** 2
    fr = f0 + (1 - f0) * (1 - np.abs(vh[..., None])) ** 5
    dielectric_brdf = diffuse_brdf * (1 - fr) + specular_brdf * fr
    return dielectric_brdf * (1 - metallic) + metal_brdf * metallic


def brute_bin_means(brdf, n_theta, samples_per_bin=2000):
    """Mean over each theta_h bin of brdf(l, v) at l = v = h, by the composite midpoint rule."""
    edges = np.linspace(0, np.pi / 2, n_theta + 1)
    u = (np.arange(samples_per_bin) + 0.5) / samples_per_bin
    theta = edges[:-1, None] + (edges[1] - edges[0]) * u[None, :]
    w = _directions(theta.ravel())
    return brdf(w, w).reshape(n_theta, samples_per_bin, 3).mean(axis=1)


def quad_bin_mean(brdf, lo, hi, channel=0, points=None):
    """Mean of one channel of brdf at l = v = h over [lo, hi] by adaptive quadrature."""

    def f(theta):
        w = _directions([theta])
        return float(brdf(w, w)[0, channel])

    val, _ = quad(f, lo, hi, points=points, limit=200, epsabs=0, epsrel=1e-10)
    return val / (hi - lo)


# ----------------------------------------------------------------------------------------------
# grid


def test_grid_edges_and_midpoints():
    edges = theta_h_edges()
    mids = theta_h_midpoints()
    assert edges.shape == (N_THETA + 1,) and mids.shape == (N_THETA,)
    assert edges[0] == 0.0 and edges[-1] == np.pi / 2
    np.testing.assert_allclose(np.diff(edges), np.deg2rad(1.0), rtol=1e-12)
    np.testing.assert_allclose(mids, np.deg2rad(np.arange(90) + 0.5), rtol=1e-12)
    np.testing.assert_allclose(theta_h_midpoints(7), 0.5 * (theta_h_edges(7)[1:] + theta_h_edges(7)[:-1]))


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "90"])
def test_grid_rejects_bad_bin_counts(bad):
    with pytest.raises(ValueError, match="n_theta"):
        theta_h_edges(bad)
    with pytest.raises(ValueError, match="n_theta"):
        lambert([0.5, 0.5, 0.5], n_theta=bad)


# ----------------------------------------------------------------------------------------------
# check_curves


def test_check_curves_returns_float64():
    ints = np.ones((2, 5, 3), dtype=np.int32)
    out = check_curves(ints, n_theta=5)
    assert out.dtype == np.float64 and out.shape == (2, 5, 3)
    f64 = np.full((4, 3), 0.2)
    assert check_curves(f64) is f64


@pytest.mark.parametrize(
    "shape, pattern",
    [((90,), r"got shape \(90,\)"), ((90, 4), r"got shape \(90, 4\)"), ((3,), r"got shape \(3,\)")],
)
def test_check_curves_rejects_shapes(shape, pattern):
    with pytest.raises(ValueError, match=r"ink\.w: expected an array of shape \(\.\.\., n_theta, 3\), " + pattern):
        check_curves(np.zeros(shape), name="ink.w")


def test_check_curves_rejects_empty_and_non_numeric():
    with pytest.raises(ValueError, match="rho: empty array of shape"):
        check_curves(np.zeros((0, 90, 3)), name="rho")
    with pytest.raises(ValueError, match="rho: expected a real numeric array, got dtype"):
        check_curves(np.full((90, 3), "x"), name="rho")
    with pytest.raises(ValueError, match="dtype complex"):
        check_curves(np.zeros((90, 3), dtype=complex), name="rho")


def test_check_curves_rejects_bin_count_mismatch():
    with pytest.raises(ValueError, match=r"doc: 45 theta_h bins \(shape \(2, 45, 3\)\), expected 90"):
        check_curves(np.zeros((2, 45, 3)), name="doc", n_theta=90)


def test_check_curves_reports_non_finite_count_and_first_index():
    rho = np.full((2, 90, 3), 0.1)
    rho[1, 7, 2] = np.nan
    rho[1, 40, 0] = np.inf
    rho[0, 89, 1] = -np.inf
    with pytest.raises(ValueError, match=r"base: 3 non-finite value\(s\) \(NaN or inf\), first at index \(0, 89, 1\)"):
        check_curves(rho, name="base")


def test_check_curves_reports_first_negative_and_its_value():
    rho = np.full((90, 3), 0.1)
    rho[12, 1] = -0.25
    rho[50, 0] = -1.0
    with pytest.raises(ValueError, match=r"x: 2 negative value\(s\), first at index \(12, 1\): -0\.25"):
        check_curves(rho, name="x")


# ----------------------------------------------------------------------------------------------
# Lambert


def test_lambert_is_albedo_over_pi_and_broadcasts():
    albedo = np.random.default_rng(1).uniform(0, 1, (4, 5, 3))
    rho = lambert(albedo, n_theta=30)
    assert rho.shape == (4, 5, 30, 3)
    np.testing.assert_allclose(rho, np.broadcast_to(albedo[:, :, None, :] / np.pi, rho.shape), rtol=1e-15)
    np.testing.assert_allclose(lambert(1.0), 1 / np.pi, rtol=1e-15)
    assert lambert(1.0).shape == (N_THETA, 3)


def test_lambert_rejects_negative_and_bad_shape():
    with pytest.raises(ValueError, match=r"albedo: 1 value\(s\) outside \[0, inf\], first at index \(1,\)"):
        lambert([0.5, -0.1, 0.2])
    with pytest.raises(ValueError, match=r"albedo: expected an RGB array of shape \(\.\.\., 3\), got shape \(4,\)"):
        lambert([0.5, 0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="albedo: 1 non-finite"):
        lambert([0.5, np.nan, 0.2])


# ----------------------------------------------------------------------------------------------
# Ward


@pytest.mark.parametrize("alpha", [0.08, 0.3, 0.7])
def test_ward_matches_brute_force_bin_means(alpha):
    rho_d, rho_s = np.array([0.3, 0.2, 0.1]), np.array([0.05, 0.06, 0.07])
    got = ward(rho_d, rho_s, alpha, n_theta=45)
    want = brute_bin_means(lambda l, v: ward_from_vectors(l, v, rho_d, rho_s, alpha), 45)
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-12)


def test_ward_sharp_lobe_is_bin_mean_not_midpoint_value():
    alpha, rho_s = 0.004, [0.1, 0.1, 0.1]
    got = ward(0.0, rho_s, alpha)
    edges = theta_h_edges()
    brdf = lambda l, v: ward_from_vectors(l, v, 0.0, rho_s, alpha)  # noqa: E731
    for k in range(3):
        want = quad_bin_mean(brdf, edges[k], edges[k + 1], points=[alpha] if k == 0 else None)
        assert got[k, 0] == pytest.approx(want, rel=1e-7, abs=1e-15)
    # the midpoint value of the first bin (0.5 degree, 2 alpha from the peak) is far too small
    mid = ward_from_vectors(*[_directions([theta_h_midpoints()[0]])] * 2, 0.0, rho_s, alpha)[0, 0]
    assert mid < 0.1 * got[0, 0]


def test_ward_alpha_zero_is_clamped_and_finite():
    zero = ward(0.1, 0.1, 0.0)
    np.testing.assert_array_equal(zero, ward(0.1, 0.1, ALPHA_MIN))
    check_curves(zero)
    assert zero[0, 0] > 100 * zero[1, 0]


def test_ward_broadcasts_and_rejects_bad_parameters():
    alpha = np.array([[0.05, 0.2], [0.4, 0.6]])
    rho = ward([0.1, 0.2, 0.3], [[0.04, 0.04, 0.04]], alpha, n_theta=12)
    assert rho.shape == (2, 2, 12, 3)
    np.testing.assert_allclose(rho[1, 0], ward([0.1, 0.2, 0.3], 0.04, 0.4, n_theta=12), rtol=1e-14)
    with pytest.raises(ValueError, match=r"rho_s: 1 value\(s\) outside \[0, inf\], first at index \(2,\): -0\.1"):
        ward(0.1, [0.1, 0.1, -0.1], 0.2)
    with pytest.raises(ValueError, match=r"alpha: 1 value\(s\) outside \[0, inf\]"):
        ward(0.1, 0.1, -0.2)
    with pytest.raises(ValueError, match=r"alpha: 1 non-finite"):
        ward(0.1, 0.1, np.inf)
    with pytest.raises(ValueError, match=r"rho_d: expected real numbers, got dtype"):
        ward("red", 0.1, 0.2)


# ----------------------------------------------------------------------------------------------
# Cook-Torrance GGX


@pytest.mark.parametrize("roughness", [0.25, 0.5, 1.0])
def test_ggx_matches_brute_force_bin_means(roughness):
    diffuse, f0 = np.array([0.5, 0.3, 0.1]), np.array([0.04, 0.5, 0.9])
    got = cook_torrance_ggx(diffuse, f0, roughness, n_theta=45)
    want = brute_bin_means(lambda l, v: ggx_from_vectors(l, v, diffuse, f0, roughness**2), 45)
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-12)


@pytest.mark.parametrize("roughness", [0.0, 0.05, 0.1])
def test_ggx_sharp_lobes_match_adaptive_quadrature(roughness):
    alpha = max(roughness**2, ALPHA_MIN)
    got = cook_torrance_ggx(0.0, 1.0, roughness)
    edges = theta_h_edges()
    brdf = lambda l, v: ggx_from_vectors(l, v, 0.0, 1.0, alpha)  # noqa: E731
    for k in [0, 1, 2, 10, 60, 89]:
        want = quad_bin_mean(brdf, edges[k], edges[k + 1], points=[alpha] if k == 0 else None)
        assert got[k, 0] == pytest.approx(want, rel=1e-7)


def test_ggx_grazing_limit_is_f0_over_pi():
    # separable Smith at l = v: D V -> (alpha^2 / pi) / alpha^2 as theta_h -> pi/2
    rho = cook_torrance_ggx(0.0, [1.0, 0.5, 0.2], 0.6, n_theta=9000)
    np.testing.assert_allclose(rho[-1], np.array([1.0, 0.5, 0.2]) / np.pi, rtol=2e-3)


def test_ggx_n_theta_bins_compose():
    # bin means are averages: two fine bins make one coarse bin
    fine = cook_torrance_ggx([0.2, 0.2, 0.2], 0.04, 0.2, n_theta=90)
    coarse = cook_torrance_ggx([0.2, 0.2, 0.2], 0.04, 0.2, n_theta=45)
    np.testing.assert_allclose(fine.reshape(45, 2, 3).mean(axis=1), coarse, rtol=1e-8)


def test_ggx_rejects_out_of_range():
    with pytest.raises(ValueError, match=r"f0: 1 value\(s\) outside \[0, 1\]"):
        cook_torrance_ggx(0.5, [0.04, 1.2, 0.04], 0.5)
    with pytest.raises(ValueError, match=r"roughness: 1 value\(s\) outside \[0, 1\], first at index \(1,\): -0\.5"):
        cook_torrance_ggx(0.5, 0.04, [0.2, -0.5])
    with pytest.raises(ValueError, match=r"diffuse: 1 value\(s\) outside \[0, inf\]"):
        cook_torrance_ggx([0.5, -1.0, 0.5], 0.04, 0.5)


# ----------------------------------------------------------------------------------------------
# glTF metallic-roughness


@pytest.mark.parametrize(
    "base, metallic, roughness",
    [([0.8, 0.2, 0.1], 0.0, 0.5), ([1.0, 0.766, 0.336], 1.0, 0.3), ([0.3, 0.6, 0.9], 0.4, 0.7)],
)
def test_gltf_matches_the_specification_written_from_vectors(base, metallic, roughness):
    got = gltf_metallic_roughness(base, metallic, roughness, n_theta=30)
    want = brute_bin_means(lambda l, v: gltf_from_vectors(l, v, base, metallic, roughness), 30, 3000)
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-12)


def test_gltf_roughness_zero_is_finite_and_peaks_in_first_bin():
    base = [0.95, 0.64, 0.54]
    rho = check_curves(gltf_metallic_roughness(base, 1.0, 0.0))
    assert np.all(rho[0] > 1e3 * rho[5])
    # the clamped lobe: adaptive quadrature of the specification at alpha = ALPHA_MIN
    edges = theta_h_edges()
    brdf = lambda l, v: gltf_from_vectors(l, v, base, 1.0, np.sqrt(ALPHA_MIN))  # noqa: E731
    assert rho[0, 1] == pytest.approx(quad_bin_mean(brdf, 0, edges[1], channel=1, points=[ALPHA_MIN]), rel=1e-7)


def test_gltf_dielectric_at_full_roughness_is_nearly_diffuse():
    base = np.array([0.7, 0.4, 0.2])
    rho = gltf_metallic_roughness(base, 0.0, 1.0)
    # alpha = 1: D = 1/pi and V <= 1, so the specular part is at most 0.04 / pi
    assert np.all(np.abs(rho - base / np.pi) <= 0.04 / np.pi)
    np.testing.assert_allclose(rho, np.broadcast_to(0.96 * base / np.pi, rho.shape), atol=0.04 / np.pi)


def test_gltf_metal_has_no_diffuse_and_is_tinted_by_base():
    base = np.array([0.9, 0.6, 0.3])
    rho = gltf_metallic_roughness(base, 1.0, 0.4)
    np.testing.assert_allclose(rho / rho[:, :1], np.broadcast_to(base / base[0], rho.shape), rtol=1e-12)
    # and it is the GGX model with no diffuse and F0 = base
    np.testing.assert_allclose(rho, cook_torrance_ggx(0.0, base, 0.4), rtol=1e-14)


def test_gltf_broadcasts_per_pixel_maps():
    rng = np.random.default_rng(7)
    base = rng.uniform(0, 1, (3, 4, 3))
    metallic = rng.uniform(0, 1, (3, 4))
    roughness = rng.uniform(0, 1, (3, 4))
    rho = gltf_metallic_roughness(base, metallic, roughness, n_theta=20)
    assert rho.shape == (3, 4, 20, 3)
    for i, j in [(0, 0), (2, 3), (1, 2)]:
        one = gltf_metallic_roughness(base[i, j], metallic[i, j], roughness[i, j], n_theta=20)
        np.testing.assert_allclose(rho[i, j], one, rtol=1e-13)
    # scalar metallic and roughness over a map of base colours
    assert gltf_metallic_roughness(base, 0.5, 0.5, n_theta=20).shape == (3, 4, 20, 3)
    # a roughness map alone spreads a single colour
    assert gltf_metallic_roughness([0.5, 0.5, 0.5], 0.0, roughness, n_theta=20).shape == (3, 4, 20, 3)


def test_gltf_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"base_color: 1 value\(s\) outside \[0, 1\], first at index \(0, 2\): 1\.5"):
        gltf_metallic_roughness([[0.2, 0.2, 1.5]], 0.0, 0.5)
    with pytest.raises(ValueError, match=r"metallic: 1 value\(s\) outside \[0, 1\]"):
        gltf_metallic_roughness([0.2, 0.2, 0.2], -0.1, 0.5)
    with pytest.raises(ValueError, match=r"roughness: 1 non-finite"):
        gltf_metallic_roughness([0.2, 0.2, 0.2], 0.0, np.nan)
    with pytest.raises(ValueError, match=r"base_color: expected an RGB array"):
        gltf_metallic_roughness(np.zeros((4, 4)), np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match="do not broadcast"):
        gltf_metallic_roughness(np.zeros((4, 5, 3)), np.zeros((4, 5)), np.zeros((5, 4)))


@settings(max_examples=40, deadline=None)
@given(
    base=st.lists(st.floats(0, 1), min_size=3, max_size=3),
    metallic=st.floats(0, 1),
    roughness=st.floats(0, 1),
)
def test_gltf_curves_are_valid_for_every_parameter_in_range(base, metallic, roughness):
    rho = check_curves(gltf_metallic_roughness(base, metallic, roughness, n_theta=18), n_theta=18)
    # never below the diffuse part it contains
    assert np.all(rho >= (1 - metallic) * 0.96 * np.asarray(base) / np.pi * (1 - 1e-12))
