"""Pictures of spheres: the metrics' image samples laid out on pixels, sRGB encoding, PNG.

A metric's image is linear in the curves, so a sphere picture is just its samples placed on
the pixels they stand for: the radially symmetric metrics (1/f environment, point light)
sample rings of constant theta_o, interpolated here to each pixel's theta_o = asin(r); the
environment metric samples pixels directly (see :mod:`gamut.metric.environment` for the
camera). The background is black.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gamut.envmap import EnvMap
from gamut.metric import EnvironmentMetric, LinearImageMetric, OneOverFMetric, PointLightMetric, get_metric
from gamut.reflectance import check_curves

__all__ = ["sphere_image", "encode_srgb8", "write_png"]


def _radial_image(rho: NDArray, metric: LinearImageMetric, size: int) -> NDArray[np.float64]:
    samples = metric.image(rho)  # (n_theta_o, 3) on rings theta_o
    c = (np.arange(size) + 0.5) / size * 2 - 1
    r = np.hypot(c[None, :], c[:, None])
    inside = r < 1.0
    theta = np.arcsin(np.minimum(r[inside], 1.0))
    out = np.zeros((size, size, 3))
    for ch in range(3):
        out[inside, ch] = np.interp(theta, metric.theta_o, samples[:, ch])
    return out


def sphere_image(
    rho: ArrayLike, metric_or_env: str | Path | EnvMap | LinearImageMetric = "1/f", size: int = 256
) -> NDArray[np.float64]:
    """Linear-RGB picture (size, size, 3) of a sphere with curves ``rho``.

    Parameters
    ----------
    rho : array_like, shape (n_theta, 3)
    metric_or_env : str, Path, EnvMap or metric
        ``"1/f"`` (or ``"one-over-f"``), ``"point"``, a :class:`OneOverFMetric`,
        :class:`PointLightMetric` or :class:`EnvironmentMetric`, an :class:`EnvMap`, or the
        path of an HDR lat-long map.
    size : int
        Pixels across; the sphere fills the image.
    """
    size = int(size)
    if size < 2:
        raise ValueError(f"size: expected at least 2 pixels, got {size}")
    arr = check_curves(rho, name="rho")
    if arr.ndim != 2:
        raise ValueError(f"rho: expected one curve set of shape (n_theta, 3), got {arr.shape}")
    n_theta = arr.shape[0]
    m = metric_or_env
    if isinstance(m, str) and m in ("1/f", "one-over-f", "point"):
        m = get_metric(m, n_theta=n_theta)
    elif isinstance(m, (str, Path, EnvMap)):
        m = EnvironmentMetric(m, n_theta=n_theta, size=size)
    if isinstance(m, (OneOverFMetric, PointLightMetric)):
        return _radial_image(arr, m, size)
    if isinstance(m, EnvironmentMetric):
        if m.size != size or m.n_theta != n_theta or m.refine != 1:
            m = EnvironmentMetric(m.envmap, n_theta=n_theta, size=size, p=m.p, normalise=m.normalise)
        out = np.zeros((size, size, 3))
        out[m.pixels[:, 0], m.pixels[:, 1]] = m.image(arr)
        return out
    raise ValueError(
        f"metric_or_env: expected '1/f', 'point', an HDR path, an EnvMap or a 1/f, point or environment metric; got {m!r}"
    )


def encode_srgb8(linear: ArrayLike, exposure: float = 1.0) -> NDArray[np.uint8]:
    """Linear sRGB -> 8-bit sRGB (IEC 61966-2-1 transfer function), clipped to [0, 1].

    ``exposure`` multiplies the linear values first.
    """
    x = np.asarray(linear, dtype=np.float64) * float(exposure)
    if not np.all(np.isfinite(x)):
        raise ValueError("linear: contains NaN or infinite values")
    x = np.clip(x, 0.0, 1.0)
    v = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(v * 255.0).astype(np.uint8)


def write_png(path: str | Path, linear_or_uint8: ArrayLike, exposure: float = 1.0) -> Path:
    """Write an image (H, W, 3) as PNG with OpenImageIO.

    A uint8 array is written as is; anything else is taken as linear sRGB and encoded with
    :func:`encode_srgb8` (``exposure`` applied).
    """
    import OpenImageIO as oiio

    path = Path(path)
    img = np.asarray(linear_or_uint8)
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4):
        raise ValueError(f"{path.name}: expected an image of shape (H, W, 3), got {img.shape}")
    if img.dtype != np.uint8:
        img = encode_srgb8(img, exposure)
    img = np.ascontiguousarray(img)
    h, w, c = img.shape
    from common.atomic import atomic_file

    with atomic_file(path) as tmp:  # a failure or Ctrl-C leaves no truncated PNG at path
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise ValueError(f"{path}: cannot create an image writer: {oiio.geterror()}")
        try:
            if not out.open(str(tmp), oiio.ImageSpec(w, h, c, oiio.UINT8)):
                raise ValueError(f"{path}: cannot open for writing: {out.geterror()}")
            if not out.write_image(img):
                raise ValueError(f"{path}: write failed: {out.geterror()}")
        finally:
            out.close()
    return path
