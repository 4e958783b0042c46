"""gamut.colour against colour-science, the reference implementation of every step."""

from __future__ import annotations

import colour
import numpy as np
import pytest

from gamut.colour import (
    WHITE_D50_XYZ,
    XYZ_D50_FROM_LINEAR_SRGB,
    delta_E_76,
    lab_f,
    linear_srgb_to_lab,
    linear_srgb_to_xyz_d50,
)

D50_XY = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D50"]
D65_XY = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]


def reference_lab(rgb: np.ndarray) -> np.ndarray:
    """colour-science: sRGB (linear) -> XYZ -> Bradford D65->D50 -> Lab (D50)."""
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    xyz = colour.RGB_to_XYZ(rgb, srgb, apply_cctf_decoding=False)
    xyz50 = colour.adaptation.chromatic_adaptation_VonKries(
        xyz, colour.xy_to_XYZ(D65_XY), colour.xy_to_XYZ(D50_XY), transform="Bradford"
    )
    return colour.XYZ_to_Lab(xyz50, illuminant=D50_XY)


EDGE_VALUES = np.array(
    [
        [0.0, 0.0, 0.0],  # black
        [1.0, 1.0, 1.0],  # white
        [1e-6, 1e-6, 1e-6],  # deep in the linear segment
        [0.008, 0.008, 0.008],  # close to (6/29)^3
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
        [5.0, 5.0, 5.0],  # above-white highlight
        [40.0, 12.0, 3.0],  # coloured highlight
    ]
)


def test_white_point_matches_colour_science():
    np.testing.assert_allclose(WHITE_D50_XYZ, colour.xy_to_XYZ(D50_XY), rtol=1e-12)


def test_composed_matrix_matches_colour_science():
    rgb = np.eye(3)
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    xyz = colour.RGB_to_XYZ(rgb, srgb, apply_cctf_decoding=False)
    xyz50 = colour.adaptation.chromatic_adaptation_VonKries(
        xyz, colour.xy_to_XYZ(D65_XY), colour.xy_to_XYZ(D50_XY), transform="Bradford"
    )
    np.testing.assert_allclose(XYZ_D50_FROM_LINEAR_SRGB, xyz50.T, atol=1e-12)
    np.testing.assert_allclose(linear_srgb_to_xyz_d50(rgb), xyz50, atol=1e-12)


def test_lab_edge_values():
    np.testing.assert_allclose(linear_srgb_to_lab(EDGE_VALUES), reference_lab(EDGE_VALUES), atol=1e-9)


def test_lab_random_values_and_shape():
    rng = np.random.default_rng(1)
    rgb = rng.uniform(0, 3, size=(4, 50, 3)) ** 2
    lab = linear_srgb_to_lab(rgb)
    assert lab.shape == rgb.shape
    np.testing.assert_allclose(lab, reference_lab(rgb), atol=1e-9)


def test_white_is_l100_and_highlights_exceed_it():
    # the IEC matrix is rounded to 4 digits, so sRGB white misses the D65 white by ~1e-4
    lab = linear_srgb_to_lab([1.0, 1.0, 1.0])
    assert lab[0] == pytest.approx(100.0, abs=1e-3)
    assert np.hypot(lab[1], lab[2]) < 0.02
    assert linear_srgb_to_lab([2.0, 2.0, 2.0])[0] > 100.0


def test_lab_f_is_continuous_and_linear_below_epsilon():
    eps = (6 / 29) ** 3
    assert lab_f(eps * (1 - 1e-12)) == pytest.approx(lab_f(eps * (1 + 1e-12)), abs=1e-9)
    assert lab_f(eps) == pytest.approx(6 / 29, rel=1e-12)
    assert lab_f(0.0) == pytest.approx(4 / 29, rel=1e-12)
    # colour-science's own f, the intermediate_lightness_function_CIE1976 equivalent
    t = np.array([0.0, 1e-4, eps / 2, eps, 0.1, 1.0, 8.0])
    expected = np.where(t > eps, np.cbrt(t), t / (3 * (6 / 29) ** 2) + 4 / 29)
    np.testing.assert_allclose(lab_f(t), expected, rtol=1e-12)
    assert np.isfinite(lab_f(-0.01))


def test_delta_e_76_against_colour_science():
    rng = np.random.default_rng(2)
    a = rng.normal(50, 30, size=(20, 3))
    b = rng.normal(50, 30, size=(20, 3))
    np.testing.assert_allclose(delta_E_76(a, b), colour.delta_E(a, b, method="CIE 1976"), rtol=1e-12)
    assert delta_E_76(a, a).max() == 0.0


def test_bad_shape_raises():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        linear_srgb_to_lab(np.ones((4, 2)))
