"""Baseline BRDF metrics the 1/f metric is compared with (Pereira and Rusinkiewicz 2012, 4.4).

All are :class:`~gamut.metric.base.LinearImageMetric` instances, so they share the colour
pipeline, the validation and the batched evaluation:

- :class:`PointLightMetric`: a point light at the camera (Matusik et al. 2009). Light and view
  coincide, so wi = wo = h and theta_h = theta_o: ``I(theta_o) = pi rho(theta_o) cos(theta_o)``
  (intensity pi, so that the white Lambertian sphere's centre is 1 as in the 1/f image);
  CIELAB; L_4 with the projected-area weights of the 1/f metric.
- :class:`ThetaHL2Metric`: the plain L_2 over theta_h of the CIELAB difference of ``pi rho``
  (the paper's figure 4a): samples are the theta_h bins, weights dtheta_h, p = 2.
- :class:`CosineMetric`: the cosine-weighted L_2 distance of Pellacini and Lawrence (2007),
  implemented in linear RGB as Pereira and Rusinkiewicz did. Our reading (their paper is not
  at hand): the L_2 difference of the BRDFs over all pairs of directions, weighted by the
  foreshortening of both, ``d^2 = integral integral |rho1 - rho2|^2 cos(theta_i) cos(theta_o)
  dwi dwo``. For theta_h curves this is a weighted sum over theta_h bins,
  ``d^2 = sum_t W_t |rho1_t - rho2_t|^2`` with ``W_t`` the measure of the (wi, wo) pairs whose
  half vector falls in bin t (:func:`cosine_bin_weights`); we store image ``pi rho`` and
  weights ``W_t / pi^2`` (they sum to 1, since the unrestricted integral is pi^2), so the
  distance of black to white Lambertian is 1.

References
----------
.. [MAG09] W. Matusik, B. Ajdin, J. Gu, J. Lawrence, H. Lensch, F. Pellacini, S. Rusinkiewicz,
   Printing spatially-varying reflectance, ACM Trans. Graph. 28(5), 2009.
.. [PL07] F. Pellacini and J. Lawrence, AppWand: editing measured materials using
   appearance-driven optimization, ACM Trans. Graph. 26(3), 2007.
.. [PR12] T. Pereira and S. Rusinkiewicz, Gamut mapping spatially varying reflectance with an
   improved BRDF similarity metric, Computer Graphics Forum 31(4), 2012.
.. [Rus98] S. Rusinkiewicz, A new change of variables for efficient BRDF representation, 1998
   (dwi dwo = 4 cos(theta_d) dw_h dw_d).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gamut.metric.base import LinearImageMetric
from gamut.reflectance import N_THETA, theta_h_edges, theta_h_midpoints

__all__ = ["PointLightMetric", "ThetaHL2Metric", "CosineMetric", "cosine_bin_weights", "projected_area_weights"]


def projected_area_weights(n_theta: int) -> NDArray[np.float64]:
    """``2 pi sin(theta_o) cos(theta_o) dtheta_o`` at the bin midpoints (sums to ~pi)."""
    th = theta_h_midpoints(n_theta)
    return 2 * np.pi * np.sin(th) * np.cos(th) * (np.pi / 2 / n_theta)


class PointLightMetric(LinearImageMetric):
    """Point light at the camera: ``I(theta_o) = pi rho(theta_o) cos(theta_o)``, CIELAB, L_p.

    Attributes
    ----------
    theta_o : ndarray (n_theta,)
        Ring angles (the theta_h bin midpoints).
    """

    def __init__(self, n_theta: int = N_THETA, p: float = 4.0) -> None:
        self.theta_o = theta_h_midpoints(n_theta)
        op = np.diag(np.pi * np.cos(self.theta_o))[None]
        super().__init__(op, projected_area_weights(n_theta), p, "lab", name="point")


class ThetaHL2Metric(LinearImageMetric):
    """L_2 over theta_h of dE(Lab(pi rho1), Lab(pi rho2)), weights dtheta_h."""

    def __init__(self, n_theta: int = N_THETA, p: float = 2.0) -> None:
        op = (np.pi * np.eye(n_theta))[None]
        w = np.full(n_theta, np.pi / 2 / n_theta)
        super().__init__(op, w, p, "lab", name="theta-h-l2")


def cosine_bin_weights(n_theta: int, nodes: int = 64) -> NDArray[np.float64]:
    """``W_t = integral integral [theta_h in bin t] cos(theta_i) cos(theta_o) dwi dwo``.

    In half/difference coordinates (Rusinkiewicz 1998), dwi dwo = 4 cos(theta_d) dw_h dw_d and
    cos(theta_{i,o}) = cos(theta_d) cos(theta_h) -/+ sin(theta_d) sin(theta_h) cos(phi_d).
    The phi_d integral of their product over the set where both are positive is closed-form;
    theta_h (within each bin) and theta_d are integrated by Gauss-Legendre.
    """
    edges = theta_h_edges(n_theta)
    x, w = np.polynomial.legendre.leggauss(nodes)
    # theta_h nodes within each bin: (T, m)
    lo, hi = edges[:-1, None], edges[1:, None]
    th = lo + (hi - lo) * 0.5 * (x + 1)
    wh = (hi - lo) * 0.5 * w
    # theta_d on [0, pi/2]: the integrand has a kink where K = 1 (theta_d = pi/2 - theta_h);
    # split there so each panel is smooth.
    s = 0.5 * (x + 1)
    kink = np.pi / 2 - th  # (T, m)
    parts = []
    for a, b in ((np.zeros_like(kink), kink), (kink, np.full_like(kink, np.pi / 2))):
        td = a[..., None] + (b - a)[..., None] * s
        wd = (b - a)[..., None] * 0.5 * w
        parts.append((td, wd))
    total = np.zeros(n_theta)
    for td, wd in parts:
        ch, sh = np.cos(th)[..., None], np.sin(th)[..., None]
        cd, sd = np.cos(td), np.sin(td)
        c = cd * ch
        sprod = sd * sh
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(sprod > 0, c / np.where(sprod > 0, sprod, 1.0), np.inf)
        k = np.minimum(k, 1.0)
        asin_k = np.arcsin(k)
        # integral over phi_d in [0, 2 pi) of (c^2 - s^2 cos^2 phi) on |cos phi| < K
        phi_int = c**2 * 4 * asin_k - sprod**2 * 2 * (asin_k - k * np.sqrt(1 - k**2))
        inner = np.sum(wd * 4 * cd * sd * phi_int, axis=-1)  # d(w_d) = sin(theta_d) dtheta_d dphi_d
        total += 2 * np.pi * np.sum(wh * np.sin(th) * inner, axis=-1)  # dw_h = sin dtheta dphi_h
    return total


class CosineMetric(LinearImageMetric):
    """Cosine-weighted L_2 BRDF difference (Pellacini and Lawrence 2007) in linear RGB.

    ``d = sqrt(sum_t (W_t / pi^2) |pi rho1_t - pi rho2_t|^2)``, see :func:`cosine_bin_weights`.
    """

    def __init__(self, n_theta: int = N_THETA, p: float = 2.0) -> None:
        op = (np.pi * np.eye(n_theta))[None]
        w = cosine_bin_weights(n_theta) / np.pi**2
        super().__init__(op, w, p, "rgb", name="cosine")
