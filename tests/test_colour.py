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


def _xyzn_samples() -> np.ndarray:
    # Both branches of f, the junction, slightly negative values (noisy radiances) and
    # highlights above the white.
    rng = np.random.default_rng(5)
    eps = (6 / 29) ** 3
    around = eps * np.array([0.0, 0.5, 1.0 - 1e-12, 1.0, 1.0 + 1e-12, 2.0])
    values = np.concatenate([around, [-1e-3, -1e-6, 1.0, 3.0], rng.uniform(-0.01, 2.0, 200)])
    return rng.permutation(np.resize(values, 3 * 70)).reshape(70, 3)


def test_colour_core_is_colour_science_cielab():
    from gamut.colour import LAB_FROM_F, LAB_OFFSET, lab_from_xyzn

    xyzn = np.abs(_xyzn_samples())
    ref = colour.XYZ_to_Lab(xyzn * colour.xy_to_XYZ(D50_XY), illuminant=D50_XY)
    np.testing.assert_allclose(lab_from_xyzn(xyzn), ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(lab_f(xyzn) @ LAB_FROM_F.T + LAB_OFFSET, ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(lab_from_xyzn(xyzn.T.astype(np.float32), axis=0).T, ref, rtol=0, atol=2e-3)
    assert lab_from_xyzn(xyzn.astype(np.float32)).dtype == np.float32


def test_numba_and_casadi_twins_agree_with_the_colour_core():
    # The compiled projection kernel (its CIELAB residual with a zero target) and the CasADi
    # expression of gamut.symbolic, each against gamut.colour.lab_from_xyzn; f' of the coupled
    # objective's chain rule against gamut.colour.lab_f_prime and a central difference.
    import casadi as ca

    from gamut.colour import lab_f_prime, lab_from_xyzn
    from gamut.project.objective import _evaluate
    from gamut.svbrdf.coupled import _lab_and_jacobian
    from gamut.symbolic import lab_f_sym, lab_from_xyzn_sym

    xyzn = _xyzn_samples()
    ours = lab_from_xyzn(xyzn)
    s = len(xyzn)
    a3 = np.zeros((s, 3, 3))
    a3[:, [0, 1, 2], [0, 1, 2]] = xyzn  # z_s = diag(xyzn_s) @ ones(3)
    z, r, q = np.empty((s, 3)), np.empty((s, 3)), np.empty(s)
    _evaluate(a3, np.ones(s), 2.0, True, np.zeros((s, 3)), np.ones(3), np.arange(3), 3, z, r, q)
    np.testing.assert_allclose(r, ours, rtol=0, atol=1e-12)
    sym = ca.SX.sym("t", s, 3)
    fn = ca.Function("lab", [sym], [lab_from_xyzn_sym(sym)])
    np.testing.assert_allclose(np.array(fn(xyzn)), ours, rtol=0, atol=1e-12)
    t = ca.SX.sym("t")
    f_sym = ca.Function("f", [t], [lab_f_sym(t)])
    np.testing.assert_allclose([float(f_sym(v)) for v in xyzn.ravel()], lab_f(xyzn).ravel(), rtol=0, atol=1e-15)
    lab, fp = _lab_and_jacobian(xyzn)
    np.testing.assert_allclose(lab, ours, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fp, lab_f_prime(xyzn), rtol=1e-14)
    h = 1e-7
    away = np.abs(xyzn - (6 / 29) ** 3) > 1e-5
    numeric = (lab_f(xyzn + h) - lab_f(xyzn - h)) / (2 * h)
    np.testing.assert_allclose(lab_f_prime(xyzn)[away], numeric[away], rtol=1e-6)
