"""CasADi twin of the colour pipeline and of any linear image metric.

Optimisers (the projection of one BRDF onto an ink gamut, and the coupled svBRDF problems of
docs/math.md, section 5) need the metric as a differentiable expression. This module rebuilds, in
CasADi symbols (SX or MX), exactly what :class:`gamut.metric.LinearImageMetric` computes in
numpy:

    image[s, c]  = sum_t operator[c or 0, s, t] * rho[t, c]              (linear)
    xyzn         = image @ XYZN_D50_FROM_LINEAR_SRGB.T                     (linear)
    Lab          = (116 f(Y) - 16, 500 (f(X) - f(Y)), 200 (f(Y) - f(Z)))   (CIE 15:2004)
    D(rho1, rho2) = sum_s w_s * |P1_s - P2_s|_2^p                           (= d^p)

with ``P`` CIELAB (or the image itself for ``colour_space="rgb"``). ``D = d^p`` rather than
``d`` is what optimisers minimise: it is smooth even where ``d = 0`` (for ``p >= 2``), and it
has the same minimisers. ``tests/test_symbolic.py`` checks every function against
colour-science and against the numpy metric.

The builders return :class:`casadi.Function` objects, which compose (call them on symbols)
and can be expanded to SX, mapped over many pixels (``Function.map``) and differentiated.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, sections 4.2-4.4 (equation 1).
.. [CIE15] CIE 15:2004, Colorimetry, section 8.2.1 (CIELAB).
.. [AGHRD19] J. A. E. Andersson, J. Gillis, G. Horn, J. B. Rawlings, M. Diehl, "CasADi: a
   software framework for nonlinear optimization and optimal control", Math. Prog. Comp. 11,
   2019.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .colour import (
    LAB_A_SCALE,
    LAB_B_SCALE,
    LAB_EPSILON,
    LAB_F_OFFSET,
    LAB_L_OFFSET,
    LAB_L_SCALE,
    LAB_SLOPE,
    XYZN_D50_FROM_LINEAR_SRGB,
    lab_from_xyzn,
)
from .reflectance import check_curves

__all__ = [
    "lab_f_sym",
    "lab_from_xyzn_sym",
    "perceptual_from_image_sym",
    "image_sym",
    "power_distance_sym",
    "precolour_images",
    "perceptual_from_precoloured",
    "perceptual_from_precoloured_sym",
    "weights_perceptual",
    "weights_objective",
    "curves_objective",
    "distance_function",
]

Sym = Any  # casadi.SX | casadi.MX | casadi.DM


def lab_f_sym(t: Sym) -> Sym:
    """CIE f, elementwise: ``cbrt(t)`` above ``(6/29)^3``, linear below (as :func:`gamut.colour.lab_f`).

    The cube root is taken of ``fmax(t, eps)`` so neither branch produces NaN (CasADi
    evaluates both branches of ``if_else``).
    """
    return ca.if_else(t > LAB_EPSILON, ca.fmax(t, LAB_EPSILON) ** (1.0 / 3.0), t * LAB_SLOPE + LAB_F_OFFSET)


def lab_from_xyzn_sym(xyzn: Sym) -> Sym:
    """CIELAB (k, 3) from white-normalised XYZ (k, 3)."""
    f = lab_f_sym(xyzn)
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    return ca.horzcat(LAB_L_SCALE * fy - LAB_L_OFFSET, LAB_A_SCALE * (fx - fy), LAB_B_SCALE * (fy - fz))


def perceptual_from_image_sym(colour_space: str, image: Sym) -> Sym:
    """Perceptual coordinates (S, 3) of linear-sRGB image samples (S, 3)."""
    if colour_space == "rgb":
        return image
    if colour_space != "lab":
        raise ValueError(f"colour_space: expected 'lab' or 'rgb', got {colour_space!r}")
    return lab_from_xyzn_sym(ca.mtimes(image, ca.DM(XYZN_D50_FROM_LINEAR_SRGB.T)))


def image_sym(metric, rho: Sym) -> Sym:
    """Linear image (S, 3) of curves ``rho`` (n_theta, 3) through ``metric.operator``."""
    op = np.asarray(metric.operator)
    if op.shape[0] == 1:
        return ca.mtimes(ca.DM(op[0]), rho)
    return ca.horzcat(*[ca.mtimes(ca.DM(op[c]), rho[:, c]) for c in range(3)])


def power_distance_sym(metric, per1: Sym, per2: Sym, p: float | None = None) -> Sym:
    """``D = sum_s w_s |per1_s - per2_s|^p`` (the metric's distance to the power p; ``p``
    overrides the metric's own)."""
    diff = per1 - per2
    d2 = ca.sum2(diff * diff)  # (S, 1)
    w = ca.DM(np.asarray(metric.sample_weights, dtype=np.float64))
    p = float(metric.p if p is None else p)
    if p == 2.0:
        terms = d2
    elif p == 4.0:
        terms = d2 * d2
    else:
        terms = d2 ** (0.5 * p)
    return ca.dot(w, terms)


def precolour_images(metric, curves: ArrayLike) -> NDArray[np.float64]:
    """Each curve's image in the metric's *linear* colour coordinates, (N, S, 3).

    White-normalised XYZ for a CIELAB metric, linear sRGB for an RGB one: the last linear step
    before the non-linearity, so the image of a convex combination ``W x`` is
    ``sum_i x_i images[i]`` (images are linear in the curves).
    """
    c = check_curves(curves, name="curves", n_theta=metric.n_theta)
    c = c.reshape((-1,) + c.shape[-2:])
    img = metric.image(c)
    if metric.colour_space == "lab":
        img = img @ XYZN_D50_FROM_LINEAR_SRGB.T
    return img


def perceptual_from_precoloured(colour_space: str, linear: ArrayLike) -> NDArray[np.float64]:
    """Perceptual coordinates (..., S, 3) from :func:`precolour_images` coordinates, in numpy.

    CIELAB of the white-normalised XYZ for a CIELAB metric, the linear sRGB itself for an RGB
    one: ``metric.perceptual`` without the linear steps already taken.
    """
    return lab_from_xyzn(np.asarray(linear)) if colour_space == "lab" else np.asarray(linear)


def perceptual_from_precoloured_sym(colour_space: str, linear: Sym) -> Sym:
    """Perceptual coordinates from :func:`precolour_images` coordinates (S, 3)."""
    return lab_from_xyzn_sym(linear) if colour_space == "lab" else linear


def weights_perceptual(metric, curves: ArrayLike, name: str = "P_weights") -> ca.Function:
    """``P(x)``: the perceptual image (S, 3) of the ink mix ``W x``.

    The building block of coupled svBRDF objectives (docs/math.md, section 5): the difference term
    compares ``P(x_u) - P(x_v)`` with the targets' ``metric.perceptual(y_u) - metric.perceptual(y_v)``,
    weighted by ``metric.sample_weights`` (:func:`power_distance_sym` on the differences).

    Parameters
    ----------
    metric : LinearImageMetric
    curves : array_like, shape (N, n_theta, 3)

    Returns
    -------
    casadi.Function
        Input ``x`` (N, 1), output ``P`` (S, 3); SX inside.
    """
    lin = precolour_images(metric, curves)
    n = lin.shape[0]
    x = ca.SX.sym("x", n)
    cols = [ca.mtimes(ca.DM(lin[:, :, c].T), x) for c in range(3)]
    per = perceptual_from_precoloured_sym(metric.colour_space, ca.horzcat(*cols))
    return ca.Function(name, [x], [per], ["x"], ["P"])


def weights_objective(metric, curves: ArrayLike, name: str = "D_weights") -> ca.Function:
    """``D(x, target)``: the metric's ``d^p`` between the ink mix ``W x`` and a target.

    Parameters
    ----------
    metric : LinearImageMetric
    curves : array_like, shape (N, n_theta, 3)
        The ink curves (the columns of W).
    name : str

    Returns
    -------
    casadi.Function
        Inputs ``x`` (N, 1) weights and ``target`` (S, 3) the target's *perceptual* image
        (``metric.perceptual(y)``); output ``D`` (1, 1). SX inside (fast to evaluate and to
        differentiate); the ink images are precomputed constants.
    """
    lin = precolour_images(metric, curves)  # (N, S, 3)
    n, s, _ = lin.shape
    x = ca.SX.sym("x", n)
    target = ca.SX.sym("target", s, 3)
    cols = [ca.mtimes(ca.DM(lin[:, :, c].T), x) for c in range(3)]  # each (S, 1)
    per = perceptual_from_precoloured_sym(metric.colour_space, ca.horzcat(*cols))
    return ca.Function(name, [x, target], [power_distance_sym(metric, per, target)], ["x", "target"], ["D"])


def curves_objective(metric, name: str = "D_curves") -> ca.Function:
    """``D(rho, target)``: ``d^p`` between curves ``rho`` (n_theta, 3) and a perceptual target (S, 3)."""
    rho = ca.SX.sym("rho", metric.n_theta, 3)
    target = ca.SX.sym("target", metric.n_samples, 3)
    per = perceptual_from_image_sym(metric.colour_space, image_sym(metric, rho))
    return ca.Function(name, [rho, target], [power_distance_sym(metric, per, target)], ["rho", "target"], ["D"])


def distance_function(metric, name: str = "d") -> ca.Function:
    """``d(rho1, rho2)``: the metric's distance between two curves (n_theta, 3), symbolic.

    Not differentiable where ``d = 0`` (``D^(1/p)``); optimise :func:`curves_objective` there.
    """
    r1 = ca.SX.sym("rho1", metric.n_theta, 3)
    r2 = ca.SX.sym("rho2", metric.n_theta, 3)
    p1 = perceptual_from_image_sym(metric.colour_space, image_sym(metric, r1))
    p2 = perceptual_from_image_sym(metric.colour_space, image_sym(metric, r2))
    d = power_distance_sym(metric, p1, p2) ** (1.0 / float(metric.p))
    return ca.Function(name, [r1, r2], [d], ["rho1", "rho2"], ["d"])
