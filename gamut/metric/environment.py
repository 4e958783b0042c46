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
.. [1] T. Pereira and S. Rusinkiewicz, Gamut mapping spatially varying reflectance with an
   improved BRDF similarity metric, Computer Graphics Forum 31(4), 2012, section 4.1.
.. [2] A. Ngan, F. Durand and W. Matusik, Image-driven navigation of analytical BRDF models,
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

__all__ = ["NORMALISATIONS", "VIEW_DIRECTION", "EnvironmentMetric", "sphere_pixels"]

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

    Attributes
    ----------
    envmap : EnvMap
        The working-resolution map.
    pixels : ndarray (S, 2)
        (row, column) of each sample in the ``size x size`` image.
    normals : ndarray (S, 3)
    size : int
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
        self.pixels, self.normals = sphere_pixels(self.size)
        op = self._build(env, self.normals, n_theta)
        if normalise == "none":
            scale = 1.0
        else:
            white = op.sum(axis=2) / np.pi  # (3, S): white Lambertian image
            lum = _LUMINANCE @ white
            w = np.full(len(self.pixels), (2.0 / self.size) ** 2)
            if normalise == "mean":
                ref = float(lum @ w / w.sum())
            else:
                ref = float(lum[np.argmax(self.normals[:, 2])])
            if not ref > 0:
                raise ValueError(f"{env.name or 'envmap'}: the map lights the sphere with zero luminance")
            scale = 1.0 / ref
        self.scale = scale
        self.normalise = normalise
        weights = np.full(len(self.pixels), (2.0 / self.size) ** 2)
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
