"""Colour pipeline: linear sRGB (D65) -> CIE XYZ -> Bradford to D50 -> CIELAB (D50 white).

The metrics compare rendered sphere images in CIELAB with the D50 white, as Pereira and
Rusinkiewicz (2012, section 4.3) do. Every step follows the definitions that colour-science
implements, and the tests check against it:

- linear sRGB to XYZ: the IEC 61966-2-1 matrix (D65 white), no transfer function (the
  radiances are linear);
- chromatic adaptation D65 -> D50: von Kries scaling in the Bradford cone space;
- XYZ to CIELAB with the D50 white of the CIE 1931 2 degree observer, Y_white = 1.

The composed linear part is one 3x3 matrix, ``XYZ_D50_FROM_LINEAR_SRGB``; the white-normalised
variant ``XYZN_D50_FROM_LINEAR_SRGB`` (rows divided by the white) is what the metrics apply,
so that CIELAB is ``lab_from_xyzn(f(XYZ / XYZ_white))``.

References
----------
.. [sRGB] IEC 61966-2-1:1999, Multimedia systems and equipment -- Colour measurement and
   management -- Default RGB colour space -- sRGB.
.. [CIE15] CIE 15:2004, Colorimetry, section 8.2.1 (CIELAB).
.. [Lam85] K. M. Lam, Metamerism and colour constancy, PhD thesis, University of Bradford, 1985
   (the Bradford transform).
.. [PR12] T. Pereira and S. Rusinkiewicz, Gamut mapping spatially varying reflectance with an
   improved BRDF similarity metric, Computer Graphics Forum 31(4), 2012.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SRGB_TO_XYZ_D65",
    "BRADFORD",
    "WHITE_D65_XYZ",
    "WHITE_D50_XYZ",
    "XYZ_D50_FROM_LINEAR_SRGB",
    "XYZN_D50_FROM_LINEAR_SRGB",
    "LAB_EPSILON",
    "LAB_SLOPE",
    "LAB_F_OFFSET",
    "LAB_L_SCALE",
    "LAB_L_OFFSET",
    "LAB_A_SCALE",
    "LAB_B_SCALE",
    "LAB_FROM_F",
    "LAB_OFFSET",
    "lab_f",
    "lab_f_prime",
    "lab_from_f",
    "lab_from_xyzn",
    "xyz_to_lab",
    "linear_srgb_to_xyz_d50",
    "linear_srgb_to_lab",
    "delta_E_76",
]

#: Linear sRGB -> CIE XYZ (D65), IEC 61966-2-1 (the rounded matrix of the standard).
SRGB_TO_XYZ_D65: NDArray[np.float64] = np.array(
    [
        [0.4124, 0.3576, 0.1805],
        [0.2126, 0.7152, 0.0722],
        [0.0193, 0.1192, 0.9505],
    ]
)

#: Bradford cone-response matrix (XYZ -> sharpened RGB).
BRADFORD: NDArray[np.float64] = np.array(
    [
        [0.8951, 0.2664, -0.1614],
        [-0.7502, 1.7135, 0.0367],
        [0.0389, -0.0685, 1.0296],
    ]
)


def _xy_to_XYZ(x: float, y: float) -> NDArray[np.float64]:
    return np.array([x / y, 1.0, (1.0 - x - y) / y])


#: D65 white (CIE 1931 2 degree observer, xy = 0.3127, 0.3290), Y = 1.
WHITE_D65_XYZ: NDArray[np.float64] = _xy_to_XYZ(0.3127, 0.3290)
#: D50 white (CIE 1931 2 degree observer, xy = 0.3457, 0.3585), Y = 1: CIELAB's reference white.
WHITE_D50_XYZ: NDArray[np.float64] = _xy_to_XYZ(0.3457, 0.3585)


def _bradford_d65_to_d50() -> NDArray[np.float64]:
    cone_src = BRADFORD @ WHITE_D65_XYZ
    cone_dst = BRADFORD @ WHITE_D50_XYZ
    return np.linalg.inv(BRADFORD) @ np.diag(cone_dst / cone_src) @ BRADFORD


#: Linear sRGB (D65) -> XYZ adapted to D50 (Bradford): the composed 3x3 matrix.
XYZ_D50_FROM_LINEAR_SRGB: NDArray[np.float64] = _bradford_d65_to_d50() @ SRGB_TO_XYZ_D65
#: Linear sRGB -> XYZ / XYZ_white(D50): rows of ``XYZ_D50_FROM_LINEAR_SRGB`` divided by the white.
XYZN_D50_FROM_LINEAR_SRGB: NDArray[np.float64] = XYZ_D50_FROM_LINEAR_SRGB / WHITE_D50_XYZ[:, None]
for _m in (SRGB_TO_XYZ_D65, BRADFORD, WHITE_D65_XYZ, WHITE_D50_XYZ, XYZ_D50_FROM_LINEAR_SRGB,
           XYZN_D50_FROM_LINEAR_SRGB):
    _m.setflags(write=False)
del _m

# CIELAB (CIE 15:2004, section 8.2.1): with f the CIE function applied to each white-normalised
# tristimulus value, L* = 116 f(Y) - 16, a* = 500 (f(X) - f(Y)), b* = 200 (f(Y) - f(Z)).
# These constants are the package's only copy: the numpy metrics, the CasADi twin
# (gamut.symbolic), the compiled projection kernels and the coupled svBRDF objective import
# them (tests/test_colour.py checks that the twins agree with lab_from_xyzn).

#: The CIE constant (6/29)^3: below it, f is linear.
LAB_EPSILON: float = (6.0 / 29.0) ** 3
#: Slope of f's linear segment, 1 / (3 (6/29)^2).
LAB_SLOPE: float = (29.0 / 6.0) ** 2 / 3.0
#: Offset of f's linear segment, 4/29 (so f is continuous at LAB_EPSILON).
LAB_F_OFFSET: float = 4.0 / 29.0
#: L* = LAB_L_SCALE f(Y) - LAB_L_OFFSET.
LAB_L_SCALE: float = 116.0
LAB_L_OFFSET: float = 16.0
#: a* = LAB_A_SCALE (f(X) - f(Y)).
LAB_A_SCALE: float = 500.0
#: b* = LAB_B_SCALE (f(Y) - f(Z)).
LAB_B_SCALE: float = 200.0
#: The same as a matrix: ``Lab = LAB_FROM_F @ f(xyzn) + LAB_OFFSET``.
LAB_FROM_F: NDArray[np.float64] = np.array(
    [[0.0, LAB_L_SCALE, 0.0], [LAB_A_SCALE, -LAB_A_SCALE, 0.0], [0.0, LAB_B_SCALE, -LAB_B_SCALE]]
)
LAB_OFFSET: NDArray[np.float64] = np.array([-LAB_L_OFFSET, 0.0, 0.0])
LAB_FROM_F.setflags(write=False)
LAB_OFFSET.setflags(write=False)


def lab_f(t: ArrayLike) -> NDArray[np.floating]:
    """CIE f: ``cbrt(t)`` above ``(6/29)^3``, ``t / (3 (6/29)^2) + 4/29`` below.

    Continuous with a continuous first derivative at the junction; defined (linear) for
    negative ``t`` too, so that slightly negative radiances do not produce NaN.

    Parameters
    ----------
    t : array_like
        Tristimulus ratios ``X / X_white`` etc.

    Returns
    -------
    ndarray
        Same shape as ``t`` (float64, or float32 for float32 input).
    """
    t = np.asarray(t)
    if not np.issubdtype(t.dtype, np.floating):
        t = t.astype(np.float64)
    if t.ndim:
        return _lab_f_array(t)
    return np.where(t > LAB_EPSILON, np.cbrt(np.maximum(t, LAB_EPSILON)), t * LAB_SLOPE + LAB_F_OFFSET)


def lab_f_prime(t: ArrayLike) -> NDArray[np.floating]:
    """The derivative of :func:`lab_f`: ``1 / (3 cbrt(t)^2)`` above ``(6/29)^3``, ``LAB_SLOPE`` below."""
    t = np.asarray(t)
    if not np.issubdtype(t.dtype, np.floating):
        t = t.astype(np.float64)
    cb = np.cbrt(np.maximum(t, LAB_EPSILON))
    return np.where(t > LAB_EPSILON, 1.0 / (3.0 * cb * cb), LAB_SLOPE)


def _lab_f_array(t: NDArray) -> NDArray:
    # lab_f for arrays of ndim >= 1, fast path: cbrt everywhere, then the linear segment patched
    # in where t <= (6/29)^3 (usually a small fraction). Same values as lab_f.
    out = np.cbrt(t)
    low = t <= LAB_EPSILON
    if low.any():
        out[low] = t[low] * LAB_SLOPE + LAB_F_OFFSET
    return out


def lab_from_f(f: ArrayLike, axis: int = -1) -> NDArray[np.floating]:
    """CIELAB from ``f(X/Xw), f(Y/Yw), f(Z/Zw)`` along ``axis``."""
    fx, fy, fz = np.moveaxis(np.asarray(f), axis, 0)
    return np.stack([LAB_L_SCALE * fy - LAB_L_OFFSET, LAB_A_SCALE * (fx - fy), LAB_B_SCALE * (fy - fz)], axis=axis)


def lab_from_xyzn(xyzn: ArrayLike, axis: int = -1) -> NDArray[np.floating]:
    """CIELAB from white-normalised XYZ (X/Xw, Y/Yw, Z/Zw) along ``axis`` (float32 stays float32)."""
    return lab_from_f(lab_f(xyzn), axis=axis)


def xyz_to_lab(xyz: ArrayLike, white: ArrayLike = WHITE_D50_XYZ) -> NDArray[np.floating]:
    """CIE XYZ (..., 3) -> CIELAB (..., 3) relative to ``white`` (default D50, Y = 1)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    return lab_from_f(lab_f(xyz / np.asarray(white, dtype=np.float64)))


def _as_rgb(rgb: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(rgb, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., 3), got {arr.shape}")
    return arr


def linear_srgb_to_xyz_d50(rgb: ArrayLike) -> NDArray[np.float64]:
    """Linear sRGB (..., 3) -> CIE XYZ adapted to D50 with Bradford (..., 3)."""
    return _as_rgb(rgb, "rgb") @ XYZ_D50_FROM_LINEAR_SRGB.T


def linear_srgb_to_lab(rgb: ArrayLike) -> NDArray[np.float64]:
    """Linear sRGB (D65, any scale: 1 is the white) (..., 3) -> CIELAB with the D50 white.

    Values above 1 (highlights) give L* > 100; no clipping is done.

    Parameters
    ----------
    rgb : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
        L*, a*, b*.

    Examples
    --------
    >>> [round(float(v), 2) for v in linear_srgb_to_lab([1.0, 1.0, 1.0])]
    [100.0, 0.01, 0.0]
    """
    xyzn = _as_rgb(rgb, "rgb") @ XYZN_D50_FROM_LINEAR_SRGB.T
    return lab_from_f(lab_f(xyzn))


def delta_E_76(lab1: ArrayLike, lab2: ArrayLike) -> NDArray[np.float64]:
    """CIE 1976 colour difference: Euclidean distance in CIELAB over the last axis."""
    a = _as_rgb(lab1, "lab1")
    b = _as_rgb(lab2, "lab2")
    return np.sqrt(np.sum((a - b) ** 2, axis=-1))
