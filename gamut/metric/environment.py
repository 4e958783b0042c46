"""Environment-map metric: the sphere rendered under a real HDR light probe.

The ground truth the 1/f metric is meant to predict (Pereira and Rusinkiewicz 2012, section
4.1, figure 3; Ngan et al. 2006). Setup, fixed for every map:

- orthographic camera on the horizon, looking at the map's centre (direction -Z of
  :mod:`gamut.envmap`), so the view direction (sphere to camera) is wo = +Z and the sphere
  reflects mostly the half of the map behind the camera; +Y (the zenith) is up in the image;
- image of ``size x size`` pixels spanning the sphere's silhouette; a pixel at (x, y) in
  [-1, 1]^2 inside the unit disk has normal n = (x, y, sqrt(1 - x^2 - y^2)); samples are the
  pixels inside the disk, each weighted by its area (2 / size)^2 (the weights sum to ~pi, the
  projected area, like the 1/f metric's ring weights);
- the map is reduced to ``env_width x env_width / 2`` texels (area-weighted, energy kept);
  each texel j, direction w_j, solid angle dOmega_j and radiance E_j lights the sphere:

      operator[c, s, t] = scale * sum_j E_jc cos(theta_i) dOmega_j [theta_h(j, s) in bin t],
      cos(theta_i) = max(n_s . w_j, 0),  theta_h = angle(n_s, normalize(w_j + wo)).

  No occlusion (the sphere is convex) and no interreflection.
- normalisation (``normalise``): ``"mean"`` (default) scales so that a white Lambertian
  sphere (rho = 1/pi) has mean image luminance Y = 1 over the disk (an exposure rule: the
  1/f image has its white sphere's centre at 1); ``"centre"`` makes that sphere's centre pixel
  Y = 1; ``"none"`` keeps physical radiance (the map's units).

References
----------
.. [PR12] T. Pereira and S. Rusinkiewicz, Gamut mapping spatially varying reflectance with an
   improved BRDF similarity metric, Computer Graphics Forum 31(4), 2012, section 4.1.
.. [NDM06] A. Ngan, F. Durand and W. Matusik, Image-driven navigation of analytical BRDF models,
   EGSR 2006.
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
from numpy.typing import NDArray

from gamut.colour import SRGB_TO_XYZ_D65
from gamut.envmap import EnvMap, downsample, read_envmap
from gamut.metric.base import LinearImageMetric
from gamut.reflectance import N_THETA

__all__ = [
    "NORMALISATIONS",
    "VIEW_DIRECTION",
    "EnvironmentMetric",
    "sphere_pixels",
    "bright_half_vectors",
    "adaptive_sphere_samples",
]

#: Normalisation rules of the environment metric.
NORMALISATIONS = ("mean", "centre", "none")
#: Direction from the sphere to the (orthographic) camera.
VIEW_DIRECTION: NDArray[np.float64] = np.array([0.0, 0.0, 1.0])
_LUMINANCE = SRGB_TO_XYZ_D65[1]


def sphere_pixels(size: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Pixels of a ``size x size`` image inside the sphere's silhouette.

    Returns
    -------
    pixels : ndarray (S, 2) of int
        (row, column) of each sample; row 0 is the top (+Y).
    normals : ndarray (S, 3)
        Unit normals, camera at +Z.
    """
    size = int(size)
    if size < 2:
        raise ValueError(f"size: expected at least 2 pixels, got {size}")
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x = c[None, :]
    y = -c[:, None]
    r2 = x**2 + y**2
    rows, cols = np.nonzero(r2 < 1.0)
    xs, ys = x[0, cols], y[rows, 0]
    normals = np.stack([xs, ys, np.sqrt(1.0 - xs**2 - ys**2)], axis=-1)
    return np.stack([rows, cols], axis=-1), normals


def bright_half_vectors(env: EnvMap, bright: float = 20.0, limit: int = 512) -> NDArray[np.float64]:
    """Half vectors normalize(w_j + wo) of the texels brighter than ``bright`` times the map's
    mean luminance (at most ``limit``, brightest first), for those facing the camera (z > 0).

    A glossy sphere's highlight of such a source is centred where the normal equals its half
    vector; that is where :func:`adaptive_sphere_samples` refines.
    """
    lum = env.radiance @ _LUMINANCE
    mean = float((lum * env.solid_angles()).sum() / (4 * np.pi))
    flat = lum.reshape(-1)
    idx = np.flatnonzero(flat > bright * mean)
    idx = idx[np.argsort(flat[idx])[::-1][:limit]]
    h = env.directions().reshape(-1, 3)[idx] + VIEW_DIRECTION
    norm = np.linalg.norm(h, axis=1)
    h = h[norm > 1e-12] / norm[norm > 1e-12, None]
    return h[h[:, 2] > 0]


def adaptive_sphere_samples(
    size: int, targets: NDArray[np.float64], factor: int, radius: float
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Pixel samples of a ``size x size`` sphere image, each pixel within ``radius`` (radians,
    in normal direction) of one of the unit vectors ``targets`` split into ``factor x factor``
    sub-pixel samples.

    Returns
    -------
    pixels : ndarray (S, 2) of int
        (row, column) of the pixel each sample lies in.
    normals : ndarray (S, 3)
    weights : ndarray (S,)
        Image-plane area of each sample: (2 / size)^2, or that / factor^2 when refined.
    """
    pixels, normals = sphere_pixels(size)
    h = 2.0 / size
    weights = np.full(len(pixels), h * h)
    factor = int(factor)
    if factor < 1:
        raise ValueError(f"refine: expected a subdivision factor >= 1, got {factor}")
    if factor == 1 or len(targets) == 0:
        return pixels, normals, weights
    # angular half-extent of a pixel in normal direction (grows towards the silhouette)
    r = np.hypot(normals[:, 0], normals[:, 1])
    extent = np.minimum(h / np.sqrt(np.maximum(1 - r * r, 1e-4)), 0.5)
    cos_to_target = np.clip(normals @ np.asarray(targets, dtype=np.float64).T, -1, 1).max(axis=1)
    refine = np.arccos(cos_to_target) < radius + extent
    if not refine.any():
        return pixels, normals, weights
    sub = ((np.arange(factor) + 0.5) / factor - 0.5) * h
    ox, oy = np.meshgrid(sub, -sub)
    ref_pix = pixels[refine]
    cx = normals[refine, 0][:, None] + ox.reshape(1, -1)
    cy = normals[refine, 1][:, None] + oy.reshape(1, -1)
    inside = cx * cx + cy * cy < 1.0
    cx, cy = cx[inside], cy[inside]
    sub_pix = np.repeat(ref_pix, factor * factor, axis=0)[inside.reshape(-1)]
    sub_n = np.stack([cx, cy, np.sqrt(1 - cx * cx - cy * cy)], axis=-1)
    keep = ~refine
    return (
        np.concatenate([pixels[keep], sub_pix]),
        np.concatenate([normals[keep], sub_n]),
        np.concatenate([weights[keep], np.full(len(sub_n), (h / factor) ** 2)]),
    )


class EnvironmentMetric(LinearImageMetric):
    """Sphere under a real HDR lat-long map, CIELAB, L_p over pixels (see module docstring).

    Parameters
    ----------
    path : str, Path or EnvMap
        HDR file (read with OpenImageIO) or an already loaded map.
    n_theta : int
        theta_h bins of the curves.
    size : int
        Image size in pixels (the sphere spans the image).
    env_width : int
        Working width of the map (height = width / 2); larger maps are downsampled.
    p : float
        Exponent (4 as for the 1/f metric).
    normalise : {"mean", "centre", "none"}
    refine : int
        Adaptive sampling: pixels within ``refine_radius`` degrees (in normal direction, plus
        the pixel's own extent) of the highlight centre of a bright texel (luminance above
        ``bright`` times the map's mean, see :func:`bright_half_vectors`) are split into
        ``refine x refine`` samples. 1 (default) keeps the plain pixel grid. Small intense
        sources (lamps, the sun) make glossy highlights only a pixel or two wide; point-sampled
        pixels then hit or miss them depending on the grid, which makes the L_4 integral, and
        correlations built on it, jump with ``size``.
    refine_radius, bright : float

    Attributes
    ----------
    envmap : EnvMap
        The working-resolution map.
    pixels : ndarray (S, 2)
        (row, column) of the pixel of each sample in the ``size x size`` image (with
        ``refine > 1`` several samples share a pixel).
    normals : ndarray (S, 3)
    size, refine : int
    scale : float
        Factor applied to physical radiance by the normalisation.
    """

    def __init__(
        self,
        path: str | Path | EnvMap,
        n_theta: int = N_THETA,
        size: int = 48,
        env_width: int = 256,
        p: float = 4.0,
        normalise: str = "mean",
        refine: int = 1,
        refine_radius: float = 5.0,
        bright: float = 20.0,
    ) -> None:
        if normalise not in NORMALISATIONS:
            raise ValueError(f"normalise: expected one of {NORMALISATIONS}, got {normalise!r}")
        n_theta = int(n_theta)
        if n_theta < 1:
            raise ValueError(f"n_theta: expected a positive number of bins, got {n_theta}")
        env = path if isinstance(path, EnvMap) else read_envmap(path)
        env = downsample(env, env_width)
        self.envmap = env
        self.size = int(size)
        self.refine = int(refine)
        targets = bright_half_vectors(env, bright) if self.refine > 1 else np.zeros((0, 3))
        self.pixels, self.normals, weights = adaptive_sphere_samples(
            self.size, targets, self.refine, np.radians(refine_radius)
        )
        op = self._build(env, self.normals, n_theta)
        if normalise == "none":
            scale = 1.0
        else:
            white = op.sum(axis=2) / np.pi  # (3, S): white Lambertian image
            lum = _LUMINANCE @ white
            if normalise == "mean":
                ref = float(lum @ weights / weights.sum())
            else:
                ref = float(lum[np.argmax(self.normals[:, 2])])
            if not ref > 0:
                raise ValueError(f"{env.name or 'envmap'}: the map lights the sphere with zero luminance")
            scale = 1.0 / ref
        self.scale = scale
        self.normalise = normalise
        super().__init__(op * scale, weights, p, "lab", name=f"env:{env.name}" if env.name else "environment")

    @staticmethod
    def _build(env: EnvMap, normals: NDArray[np.float64], n_theta: int) -> NDArray[np.float64]:
        dirs = env.directions().reshape(-1, 3)
        power = (env.radiance * env.solid_angles()[..., None]).reshape(-1, 3)  # E_j dOmega_j
        keep = power.sum(axis=1) > 0
        dirs, power = dirs[keep], power[keep]
        half = dirs + VIEW_DIRECTION
        norm = np.linalg.norm(half, axis=1)
        ok = norm > 1e-12  # the direction exactly opposite the viewer has no half vector
        half = half[ok] / norm[ok, None]
        dirs, power = dirs[ok], power[ok]
        op = np.zeros((3, len(normals), n_theta))
        _accumulate(
            np.ascontiguousarray(normals),
            np.ascontiguousarray(dirs),
            np.ascontiguousarray(half),
            np.ascontiguousarray(power),
            (np.pi / 2) / n_theta,
            op,
        )
        return op


@numba.njit(parallel=True, cache=True)
def _accumulate(normals, dirs, half, power, dtheta, op):  # pragma: no cover - compiled
    """op[c, s, t] += power[j, c] cos(theta_i) for every texel j lighting pixel s, with
    t = floor(theta_h / dtheta); one pixel per parallel iteration (no write conflicts)."""
    n_theta = op.shape[2]
    for s in numba.prange(normals.shape[0]):
        nx, ny, nz = normals[s, 0], normals[s, 1], normals[s, 2]
        for j in range(dirs.shape[0]):
            ci = nx * dirs[j, 0] + ny * dirs[j, 1] + nz * dirs[j, 2]
            if ci <= 0.0:
                continue
            ch = nx * half[j, 0] + ny * half[j, 1] + nz * half[j, 2]
            ch = min(max(ch, -1.0), 1.0)
            t = int(np.arccos(ch) / dtheta)
            if t >= n_theta:
                t = n_theta - 1
            op[0, s, t] += ci * power[j, 0]
            op[1, s, t] += ci * power[j, 1]
            op[2, s, t] += ci * power[j, 2]
