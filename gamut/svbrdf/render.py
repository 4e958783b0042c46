"""Cylinder renderings of an svBRDF under the 1/f environment and a point light at the camera.

Pereira and Rusinkiewicz (2012, section 6) show each svBRDF wrapped around a cylinder "because
they are isometric to the document plane, but let us see multiple orientations in one single
image": with the cylinder's axis horizontal, left-to-right variation is material and top-to-
bottom variation is illumination. The document's columns run along the axis; its rows wrap
around the visible half, so the image row at height ``y`` in [-1, 1] shows the document row at
surface angle ``phi = asin(y)``, whose normal makes ``theta_o = |phi|`` with the view direction
(``axis="vertical"`` gives the transposed arrangement: column ``x`` at ``theta_o = asin(|x|)``).

- Under the 1/f environment centred on the viewer, a point's radiance depends only on
  ``theta_o`` and is the sphere image ``OneOverFMetric.radiance(rho)`` at that ``theta_o``
  (interpolated linearly between the metric's rings).
- Under a point light at the camera, ``I = pi rho(theta_h = theta_o) cos(theta_o)`` (the
  half vector is the normal's view direction), normalised like the 1/f image: a white
  Lambertian (1/pi) shows 1 at the centre.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, EGSR 2012, sections 4.2 and 6, figures 9-11.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gamut.metric import OneOverFMetric
from gamut.reflectance import check_curves, theta_h_midpoints

__all__ = ["cylinder_angles", "render_cylinder", "render_comparison", "LIGHTS"]

LIGHTS = ("1/f", "point")


def cylinder_angles(n_out: int, n_rows: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """For ``n_out`` image rows: ``theta_o`` of each and the document row (of ``n_rows``) shown."""
    y = (np.arange(n_out) + 0.5) / n_out * 2.0 - 1.0
    phi = np.arcsin(y)
    rows = np.clip(((phi + np.pi / 2) / np.pi * n_rows).astype(np.int64), 0, n_rows - 1)
    return np.abs(phi), rows


def _interp_rings(samples: NDArray, grid: NDArray, theta: float) -> NDArray:
    """``samples`` (..., S, 3) on ``grid`` (S,) evaluated at ``theta`` (linear, clamped)."""
    j = int(np.clip(np.searchsorted(grid, theta) - 1, 0, len(grid) - 2))
    t = float(np.clip((theta - grid[j]) / (grid[j + 1] - grid[j]), 0.0, 1.0))
    return (1 - t) * samples[..., j, :] + t * samples[..., j + 1, :]


def render_cylinder(curves: NDArray, light: str = "1/f", height: int | None = None,
                    metric: OneOverFMetric | None = None, axis: str = "horizontal") -> NDArray[np.float64]:
    """Linear-sRGB image of the svBRDF ``curves`` (H, W, n_theta, 3) on a cylinder.

    Parameters
    ----------
    curves : ndarray (H, W, n_theta, 3)
    light : {"1/f", "point"}
    height : int, optional
        Image rows (default ``max(H, W // 2, 16)``); the image is ``height x W``.
    metric : OneOverFMetric, optional
        For the 1/f radiance (default ``OneOverFMetric(n_theta)``).
    axis : {"horizontal", "vertical"}

    Returns
    -------
    ndarray (height, W, 3) (or (W, height, 3) for ``axis="vertical"``)
    """
    if light not in LIGHTS:
        raise ValueError(f"light must be one of {LIGHTS}, got {light!r}")
    if axis not in ("horizontal", "vertical"):
        raise ValueError(f"axis must be 'horizontal' or 'vertical', got {axis!r}")
    c = check_curves(curves, name="curves")
    if c.ndim != 4:
        raise ValueError(f"curves: expected shape (H, W, n_theta, 3), got {c.shape}")
    if axis == "vertical":
        c = np.swapaxes(c, 0, 1)
    h, w, n = c.shape[:3]
    out_h = int(height) if height is not None else max(h, w // 2, 16)
    theta_o, rows = cylinder_angles(out_h, h)
    grid = theta_h_midpoints(n)
    out = np.empty((out_h, w, 3))
    if light == "1/f":
        m = metric if metric is not None else OneOverFMetric(n)
        cache: dict[int, NDArray] = {}
        for i, (th, r) in enumerate(zip(theta_o, rows)):
            if r not in cache:
                cache[int(r)] = m.radiance(c[r])  # (W, S, 3)
            out[i] = _interp_rings(cache[int(r)], m.theta_o, th)
    else:
        for i, (th, r) in enumerate(zip(theta_o, rows)):
            out[i] = np.pi * _interp_rings(c[r], grid, th) * np.cos(th)
    return np.swapaxes(out, 0, 1) if axis == "vertical" else out


def render_comparison(curves: NDArray, height: int | None = None, gap: int = 2,
                      metric: OneOverFMetric | None = None) -> NDArray[np.float64]:
    """The 1/f rendering above the point-light one, ``gap`` black rows between."""
    top = render_cylinder(curves, "1/f", height, metric)
    bottom = render_cylinder(curves, "point", height, metric)
    return np.concatenate([top, np.zeros((gap,) + top.shape[1:]), bottom])
