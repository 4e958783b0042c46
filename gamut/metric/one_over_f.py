"""The 1/f environment metric of Pereira and Rusinkiewicz (2012), section 4.

The sphere is lit by the radially symmetric environment E(theta) = 1 / tan(theta / 2), theta
the angle between the incident direction and the viewer. A sphere point whose normal makes
angle theta_o with the view shows radiance

    I(theta_o) = integral rho(theta_h(wi, wo)) E(angle(wi, wo)) cos(theta_i) dwi
               = sum_t A[o, t] rho_t          (rho piecewise constant over theta_h bins)

``A[o, t]`` is the integral of the paper's kernel A(theta_o, theta_h) over bin t. The kernel
has a logarithmic singularity at theta_h = theta_o (the mirror direction, where E is infinite),
so it is integrated in polar coordinates (a, b) around wo, where the singularity cancels
(E(a) sin(a) = 2 cos^2(a / 2)). With u = a / 2 (the angle between h and wo) and b the azimuth
of h around wo,

    cos(theta_h) = cos(theta_o) cos(u) + sin(theta_o) sin(u) cos(b),
    cos(theta_i) = 2 cos(u) cos(theta_h) - cos(theta_o),
    A[o, t] = 8 * integral_0^{pi/2} cos^2(u) G_t(u) du,
    G_t(u)  = integral over b in [0, pi] with theta_h in bin t and cos(theta_i) > 0
              of cos(theta_i) db   (closed form: the b-range is an interval).

The remaining 1-D integrand in u is smooth between breakpoints where a constraint switches
(computed exactly); each panel is integrated by Gauss-Legendre after a smoothstep change of
variable that removes the square-root behaviour at panel ends. Normalised by 1 / (2 + pi/2) so
that the white Lambertian sphere (rho = 1/pi) has I(0) = 1.

References
----------
.. [PR12] T. Pereira and S. Rusinkiewicz, Gamut mapping spatially varying reflectance with an
   improved BRDF similarity metric, Computer Graphics Forum 31(4), 2012, sections 4.1-4.2.
.. [Rus98] S. Rusinkiewicz, A new change of variables for efficient BRDF representation,
   Eurographics Rendering Workshop, 1998.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gamut.metric.base import LinearImageMetric
from gamut.metric.cache import cache_dir, load_array, save_array
from gamut.reflectance import N_THETA, check_curves, theta_h_edges, theta_h_midpoints

__all__ = [
    "RULE_VERSION",
    "WHITE_CENTRE_UNNORMALISED",
    "STATS",
    "one_over_f_kernel",
    "one_over_f_matrix",
    "clear_memo",
    "OneOverFMetric",
]

#: Version of the integration rule; part of the cache file name (bump when the rule changes).
RULE_VERSION = 1
#: I(0) of rho = 1/pi under E = 1/tan(theta/2) before normalisation: 2 + pi/2.
WHITE_CENTRE_UNNORMALISED = 2.0 + math.pi / 2.0
#: Counters: how many times A was integrated ("builds") or read from disk ("loads").
STATS: dict[str, int] = {"builds": 0, "loads": 0}

_GL_NODES = 24
_ROW_CHUNK = 16
_MEMO: dict[tuple[int, int], NDArray[np.float64]] = {}
_LOCK = threading.Lock()


def _panel_rule(m: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Nodes s in (0, 1) and weights for integral_0^1 g(s) ds after the smoothstep map.

    u = u0 + L (3 s^2 - 2 s^3), du = 6 L s (1 - s) ds: derivatives vanish at both ends, which
    turns a sqrt(u - u0) endpoint behaviour into a smooth one for Gauss-Legendre.
    """
    x, w = np.polynomial.legendre.leggauss(m)
    s = 0.5 * (x + 1.0)
    return 3 * s**2 - 2 * s**3, 0.5 * w * 6 * s * (1 - s)


def one_over_f_kernel(
    theta_o: ArrayLike, edges: ArrayLike, nodes: int = _GL_NODES, normalise: bool = True
) -> NDArray[np.float64]:
    """Bin integrals of the 1/f kernel: ``K[o, t] = integral over bin t of A(theta_o, theta_h)``.

    Parameters
    ----------
    theta_o : array_like, shape (O,)
        View angles in [0, pi/2) (radians).
    edges : array_like, shape (T + 1,)
        Increasing theta_h bin edges in [0, pi/2].
    nodes : int
        Gauss-Legendre nodes per smooth panel.
    normalise : bool
        Divide by 2 + pi/2 (white Lambertian sphere centre = 1).

    Returns
    -------
    ndarray, shape (O, T)
    """
    th_o = np.asarray(theta_o, dtype=np.float64).reshape(-1)
    # theta_o = 0 is the limit of the formulas below; a tiny positive angle keeps beta > 0.
    th_o = np.maximum(th_o, 1e-12)
    e = np.asarray(edges, dtype=np.float64).reshape(-1)
    if np.any(th_o < 0) or np.any(th_o >= np.pi / 2):
        raise ValueError("theta_o: values must lie in [0, pi/2)")
    if e.size < 2 or np.any(np.diff(e) <= 0) or e[0] < 0 or e[-1] > np.pi / 2 + 1e-12:
        raise ValueError("edges: expected increasing bin edges within [0, pi/2]")
    if th_o.size > _ROW_CHUNK:  # bound the (O, T, panels, nodes) temporaries
        return np.concatenate(
            [one_over_f_kernel(th_o[i : i + _ROW_CHUNK], e, nodes, normalise) for i in range(0, th_o.size, _ROW_CHUNK)]
        )
    half_pi = np.pi / 2
    to = th_o[:, None, None]  # (O, 1, 1)
    ta = e[None, :-1, None]  # (1, T, 1) lower bin edge
    tb = e[None, 1:, None]  # upper bin edge
    co = np.cos(to)
    # Breakpoints in u where one of the constraints of G_t switches (see module docstring).
    with np.errstate(invalid="ignore", divide="ignore"):
        bps = [
            np.zeros_like(to + ta),
            np.full_like(to + ta, half_pi),
            np.abs(to - ta) + 0 * ta,
            np.abs(to - tb) + 0 * tb,
            to + ta,
            to + tb,
            np.arccos(np.clip(co / (2 * np.cos(ta)), -1, 1)),
            np.arccos(np.clip(co / (2 * np.cos(tb)), -1, 1)),
            (half_pi - to) / 2 + 0 * ta,
            (half_pi + to) / 2 + 0 * ta,
        ]
    bp = np.sort(np.clip(np.concatenate(bps, axis=2), 0.0, half_pi), axis=2)  # (O, T, K)
    u0 = bp[..., :-1, None]
    length = (bp[..., 1:] - bp[..., :-1])[..., None]
    s, ws = _panel_rule(nodes)
    u = u0 + length * s  # (O, T, K-1, m)
    wu = length * ws
    to4, ta4, tb4 = to[..., None], ta[..., None], tb[..., None]
    co4, so4 = np.cos(to4), np.sin(to4)
    cu, su = np.cos(u), np.sin(u)
    beta = so4 * su  # cos(theta_h) = co cu + beta cos(b)
    # Constraints on x = cos(b) = (cos(theta_h) - co cu) / beta, in cancellation-free forms:
    # theta_h >= edge  <=>  x <= x_edge,  x_edge = 1 - 2 sin((e + to - u)/2) sin((e - to + u)/2) / beta;
    # cos(theta_i) > 0  <=>  x > x_min = -co cos(2u) / (2 cu beta).
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_beta = 1.0 / beta
        x_a = 1.0 - 2.0 * np.sin(0.5 * (ta4 + to4 - u)) * np.sin(0.5 * (ta4 - to4 + u)) * inv_beta
        x_b = 1.0 - 2.0 * np.sin(0.5 * (tb4 + to4 - u)) * np.sin(0.5 * (tb4 - to4 + u)) * inv_beta
        x_min = -co4 * np.cos(2.0 * u) * (0.5 * inv_beta / cu)
    x_lo = np.maximum(np.maximum(x_b, x_min), -1.0)
    x_hi = np.minimum(x_a, 1.0)
    valid = x_hi > x_lo
    x_lo = np.where(valid, x_lo, 0.0)
    x_hi = np.where(valid, x_hi, 0.0)
    # integral over b in [b1, b2] of cos(theta_i) = 2 cu (co cu + beta cos b) - co
    b1, b2 = np.arccos(x_hi), np.arccos(x_lo)
    g = (2.0 * cu * cu * co4 - co4) * (b2 - b1) + 2.0 * cu * beta * (
        np.sqrt(1.0 - x_lo * x_lo) - np.sqrt(1.0 - x_hi * x_hi)
    )
    g = np.where(valid, g, 0.0)
    k = 8.0 * np.sum(wu * cu**2 * g, axis=(2, 3))
    if normalise:
        k /= WHITE_CENTRE_UNNORMALISED
    return k


def _cache_path(n_theta: int):
    return cache_dir() / f"one_over_f_A_n{n_theta}_rule{RULE_VERSION}.npz"


def build_one_over_f_matrix(n_theta: int) -> NDArray[np.float64]:
    """Integrate A for ``n_theta`` bins (theta_o at the bin midpoints), bypassing every cache."""
    STATS["builds"] += 1
    return one_over_f_kernel(theta_h_midpoints(n_theta), theta_h_edges(n_theta))


def one_over_f_matrix(n_theta: int = N_THETA, use_cache: bool = True) -> NDArray[np.float64]:
    """The normalised 1/f matrix A (n_theta_o = n_theta, n_theta), read-only.

    Memoised in-process and cached on disk (see :mod:`gamut.metric.cache`); ``use_cache=False``
    integrates afresh and touches neither.
    """
    n_theta = int(n_theta)
    if n_theta < 1:
        raise ValueError(f"n_theta: expected a positive number of bins, got {n_theta}")
    if not use_cache:
        return build_one_over_f_matrix(n_theta)
    key = (n_theta, RULE_VERSION)
    with _LOCK:
        a = _MEMO.get(key)
        if a is not None:
            return a
        path = _cache_path(n_theta)
        a = load_array(path, (n_theta, n_theta))
        if a is None:
            a = build_one_over_f_matrix(n_theta)
            save_array(path, a)
        else:
            STATS["loads"] += 1
        a.setflags(write=False)
        _MEMO[key] = a
        return a


def clear_memo() -> None:
    """Forget the in-process copies (the next construction reads the disk cache)."""
    with _LOCK:
        _MEMO.clear()


class OneOverFMetric(LinearImageMetric):
    """The 1/f metric: sphere under E = 1/tan(theta/2), CIELAB, L_p over the projected sphere.

    Parameters
    ----------
    n_theta : int
        theta_h bins of the curves (default 90); the image has the same number of theta_o rings.
    p : float
        Exponent (the paper's choice 4).

    Attributes
    ----------
    theta_h, theta_o : ndarray, shape (n_theta,)
        Bin midpoints (radians).
    A : ndarray, shape (n_theta, n_theta)
        ``radiance(rho) = A @ rho`` per channel; rho = 1/pi gives ~1 at theta_o ~ 0.
    sample_weights : ndarray
        ``2 pi sin(theta_o) cos(theta_o) dtheta_o`` (projected area of each ring; sums to ~pi).
    """

    def __init__(self, n_theta: int = N_THETA, p: float = 4.0) -> None:
        a = one_over_f_matrix(n_theta)
        self.theta_h = theta_h_midpoints(n_theta)
        self.theta_o = self.theta_h.copy()
        self.A = a
        d_o = (np.pi / 2) / n_theta
        w = 2 * np.pi * np.sin(self.theta_o) * np.cos(self.theta_o) * d_o
        super().__init__(a[None], w, p, "lab", name="1/f")

    def radiance(self, rho: ArrayLike) -> NDArray[np.float64]:
        """Sphere radiance I(theta_o) (..., n_theta_o, 3), linear sRGB: ``A @ rho`` per channel."""
        return self.image(check_curves(rho, name="rho", n_theta=self.n_theta))
