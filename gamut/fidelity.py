"""Fidelity of a mapped svBRDF under real light, measured without the mapping's own metric.

A mapping is chosen by the 1/f metric; whether the print looks like the document is another
question. This module renders the target and a mapping as *flat printed sheets* under
measured HDR environments (lat-long maps, :mod:`gamut.envmap`) from several view directions,
and scores the images with image measures that know nothing of the 1/f metric:

- **SSIM of L*** (Wang et al. 2004, :func:`skimage.metrics.structural_similarity`);
- **CIEDE2000** per pixel (:func:`colour.delta_E`);
- **region contrast kept**: the CIEDE2000 between the regions' mean colours in the mapping
  over the target's, summed over region pairs and views;
- **halo**: per region, the mean CIEDE2000 next to its boundary (within ``edge_px`` pixels)
  minus the mean in its interior (at least ``2 edge_px`` away), the largest over regions;
- **ripple** (blends): the up-and-down wiggle of a row's L*, the L* it travels against its
  own end-to-end direction, the mean over rows, the largest over views (a monotone target has
  none).

Rendering. A flat sheet with normal +Y (the map's up), seen from a distant viewer in
direction ``v`` (tilt from the normal, azimuth) and lit by every texel ``l`` of the upper
hemisphere: ``L_o = sum_l L(l) rho(theta_h(l, v)) (n . l) dOmega_l``. The curves are
piecewise constant in theta_h, so for each view the sheet's radiance is a fixed linear
function of the curve, ``L_o = sum_t K_v[t] rho[t]`` (channel by channel): the view's
*kernel* ``K_v`` (n_theta, 3) is built once per map and view (:func:`sheet_kernels`) and a
whole image is one product. Exposure: a white Lambertian sheet (``1/pi``) has Y = 1, i.e.
L* = 100, in each view. Colour: the maps' linear RGB read as linear sRGB (D65), CIELAB
relative to D65 (colour-science).

Views (:func:`sheet_views`): ``tilts`` x ``n_azimuths`` azimuths counted from the mirror
direction of the map's brightest upper-hemisphere texel, so that the view at azimuth 0 and
the tilt nearest that texel's zenith angle sees its specular reflection.

References
----------
.. [WBSS04] Z. Wang, A. C. Bovik, H. R. Sheikh, E. P. Simoncelli, "Image quality assessment:
   from error visibility to structural similarity", IEEE TIP 13(4), 2004.
.. [SWD05] G. Sharma, W. Wu, E. N. Dalal, "The CIEDE2000 color-difference formula", Color
   Research & Application 30(1), 2005.
.. [PR12] T. Pereira, S. Rusinkiewicz, EGSR 2012, section 6 (renders under real environments).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import colour
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from skimage.metrics import structural_similarity

from gamut.envmap import EnvMap

__all__ = ["View", "sheet_views", "sheet_kernels", "render_sheets", "lab_from_linear", "SheetScores",
           "score_sheets", "ripple", "halo", "region_contrast_kept", "DEFAULT_TILTS", "DEFAULT_AZIMUTHS"]

#: View tilts from the sheet's normal, degrees.
DEFAULT_TILTS = (20.0, 45.0, 70.0)
#: Azimuths per tilt (evenly spaced from the brightest texel's mirror direction).
DEFAULT_AZIMUTHS = 8

_SRGB = colour.models.RGB_COLOURSPACE_sRGB
_XYZ_FROM_RGB = np.asarray(_SRGB.matrix_RGB_to_XYZ)
_WHITE_XY = np.asarray(_SRGB.whitepoint)


@dataclass(frozen=True)
class View:
    """A view of the flat sheet: ``tilt`` from the normal and ``azimuth`` (degrees, the
    lat-long map's convention, :func:`gamut.envmap.texel_directions`)."""

    tilt: float
    azimuth: float

    def direction(self) -> NDArray[np.float64]:
        t, p = np.radians(self.tilt), np.radians(self.azimuth)
        return np.array([np.sin(t) * np.sin(p), np.cos(t), -np.sin(t) * np.cos(p)])


def sheet_views(env: EnvMap, tilts=DEFAULT_TILTS, n_azimuths: int = DEFAULT_AZIMUTHS) -> list[View]:
    """``tilts`` x ``n_azimuths`` views, azimuths counted from the mirror direction of the
    brightest texel of the upper hemisphere (see the module docstring)."""
    dirs = env.directions()
    lum = env.radiance @ _XYZ_FROM_RGB[1]
    lum = np.where(dirs[..., 1] > 0, lum, -1.0)
    d = dirs.reshape(-1, 3)[int(np.argmax(lum))]
    sun_azimuth = np.degrees(np.arctan2(d[0], -d[2]))
    mirror = sun_azimuth + 180.0
    return [View(float(t), float((mirror + 360.0 * j / n_azimuths) % 360.0))
            for t in tilts for j in range(int(n_azimuths))]


def sheet_kernels(env: EnvMap, views: list[View], n_theta: int) -> NDArray[np.float64]:
    """Per view, the linear map from a theta_h curve to the sheet's radiance, (V, n_theta, 3).

    ``K[v, t, c] = sum over upper-hemisphere texels l whose half vector with view v falls in
    bin t of L_c(l) (n . l) dOmega_l``; the exposure is applied (a white Lambertian, 1/pi,
    has luminance 1 in every view).
    """
    dirs = env.directions().reshape(-1, 3)
    rad = env.radiance.reshape(-1, 3)
    omega = env.solid_angles().reshape(-1)
    up = dirs[:, 1] > 0
    dirs, rad, omega = dirs[up], rad[up], omega[up]
    lit = rad * (dirs[:, 1] * omega)[:, None]  # L (n . l) dOmega
    out = np.zeros((len(views), n_theta, 3))
    for i, view in enumerate(views):
        h = dirs + view.direction()
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        theta_h = np.arccos(np.clip(h[:, 1], -1.0, 1.0))
        bins = np.minimum((theta_h / (np.pi / 2) * n_theta).astype(np.int64), n_theta - 1)
        for c in range(3):
            out[i, :, c] = np.bincount(bins, weights=lit[:, c], minlength=n_theta)
        white = (out[i].sum(axis=0) / np.pi) @ _XYZ_FROM_RGB[1]
        out[i] /= white
    return out


def render_sheets(curves: NDArray, kernels: NDArray) -> NDArray[np.float64]:
    """Linear RGB images (V, H, W, 3) of curves (H, W, n_theta, 3) under each kernel."""
    return np.einsum("hwtc,vtc->vhwc", np.asarray(curves, dtype=np.float64), kernels, optimize=True)


def lab_from_linear(rgb: NDArray) -> NDArray[np.float64]:
    """CIELAB (D65) of linear sRGB values (..., 3), through colour-science."""
    xyz = np.asarray(rgb, dtype=np.float64) @ _XYZ_FROM_RGB.T
    return colour.XYZ_to_Lab(np.maximum(xyz, 0.0), _WHITE_XY)


def region_contrast_kept(target_lab_means: NDArray, mapped_lab_means: NDArray) -> float:
    """Sum over views and region pairs of the mapping's CIEDE2000 between region means over
    the target's (``*_lab_means`` (V, R, 3))."""
    pairs = list(itertools.combinations(range(target_lab_means.shape[1]), 2))
    if not pairs:
        return float("nan")
    a, b = (np.array(i) for i in zip(*pairs))
    t = colour.delta_E(target_lab_means[:, a], target_lab_means[:, b], method="CIE 2000")
    m = colour.delta_E(mapped_lab_means[:, a], mapped_lab_means[:, b], method="CIE 2000")
    return float(m.sum() / t.sum()) if t.sum() > 0 else float("nan")


def halo(error: NDArray, labels: NDArray[np.int64], edge_px: int = 2) -> float:
    """Largest, over regions, of the mean of ``error`` (H, W) within ``edge_px`` pixels of the
    region's boundary minus its mean at least ``2 edge_px`` away (NaN without two regions)."""
    worst = float("nan")
    for r in np.unique(labels):
        inside = labels == r
        if inside.all():
            continue
        depth = ndimage.distance_transform_cdt(inside, metric="taxicab")  # 1 on the boundary
        near, far = inside & (depth <= edge_px), inside & (depth > 2 * edge_px)
        if near.any() and far.any():
            value = float(error[near].mean() - error[far].mean())
            worst = value if np.isnan(worst) else max(worst, value)
    return worst


def ripple(lightness: NDArray) -> float:
    """Up-and-down wiggle of the rows of ``lightness`` (V, H, W): the L* a row travels against
    its own end-to-end direction, ``(sum |dL*| - |L*_end - L*_start|) / 2``, averaged over the
    rows, the largest over views. A monotone row has none (a trend the wrong way is an error,
    not a ripple: CIEDE2000 sees it)."""
    rows = np.asarray(lightness, dtype=np.float64)
    travel = np.abs(np.diff(rows, axis=-1)).sum(axis=-1)
    net = np.abs(rows[..., -1] - rows[..., 0])
    return float((0.5 * (travel - net)).mean(axis=1).max())


@dataclass
class SheetScores:
    """Scores of one mapping against its target, over every view (see the module docstring)."""

    ssim: float
    contrast_kept: float
    delta_e00: float
    halo: float
    ripple: float
    target_ripple: float

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def score_sheets(target_rgb: NDArray, mapped_rgb: NDArray, labels: NDArray[np.int64], blend: bool = False,
                 edge_px: int = 2) -> SheetScores:
    """Scores of linear renders ``mapped_rgb`` against ``target_rgb`` (both (V, H, W, 3)) with
    regions ``labels`` (H, W); ``blend`` also measures the ripple of the column profiles."""
    t_lab, m_lab = lab_from_linear(target_rgb), lab_from_linear(mapped_rgb)
    ssim = float(np.mean([structural_similarity(t[..., 0], m[..., 0], data_range=100.0)
                          for t, m in zip(t_lab, m_lab)]))
    de = colour.delta_E(t_lab, m_lab, method="CIE 2000")  # (V, H, W)
    regions = np.unique(labels)
    t_means = lab_from_linear(np.stack([target_rgb[:, labels == r].mean(axis=1) for r in regions], axis=1))
    m_means = lab_from_linear(np.stack([mapped_rgb[:, labels == r].mean(axis=1) for r in regions], axis=1))
    return SheetScores(
        ssim=ssim, contrast_kept=region_contrast_kept(t_means, m_means), delta_e00=float(de.mean()),
        halo=halo(de.mean(axis=0), labels, edge_px) if len(regions) > 1 and not blend else float("nan"),
        ripple=ripple(m_lab[..., 0]) if blend else float("nan"),
        target_ripple=ripple(t_lab[..., 0]) if blend else float("nan"))
