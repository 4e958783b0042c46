"""The per-region guard of the cluster method: no region mapped much worse than clipping.

The paper's objective trades a region's own error for the differences at its edges at an
exchange rate ``alpha``; on a page whose regions are all far out of gamut that rate decides
everything, and no single ``alpha`` is right for every page (measured on the demo's PBR page:
alpha 4 gives mean 1/f Delta E 25.5 against clipping's 15.0, the stripes' hue turned green).
The guard bounds the trade per region instead: after the coupled solve, a vertex ``k``
whose mapped mean ``W x_k`` is farther from its target than ``ratio`` times its clipping
distance, or whose a*, b* under the point light or the 1/f environment
(:func:`region_ab`) moved more than ``hue`` farther from the target's than clipping's did,
is pulled back along the segment to its clipping weights, ``x_k(s) = (1 - s) x0_k + s x_k``,
to the largest ``s`` in [0, 1] that meets both (bisection). ``s = 0`` is clipping. Then the
contrast guard (:func:`guard_edges`): two touching regions that end closer together than
clipping put them have their shares lowered until they are not (the paper's difference term
compares difference *vectors*, and its optimum can buy a smaller vector error with less
contrast: the demo's PBR stripes, L* range 23 against clipping's 30 under the point light).

Why a bound on the ratio still leaves room to restore contrast: clipping's mapped mean is the
nearest point of the gamut, so moving along the gamut's boundary away from it raises the
distance only to second order, ``d ~ sqrt(d0^2 + t^2)``; a region 20 Delta E out of gamut may
move about 9 Delta E (``sqrt(1.1^2 - 1) = 0.46`` of its clipping distance) within 1.1x.
An in-gamut region (``d0 ~ 0``) does not move at all.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gamut.colour import linear_srgb_to_lab
from gamut.metric import OneOverFMetric

__all__ = ["region_ab", "guard_vertices", "guard_edges", "check_guard", "DEFAULT_RATIO", "DEFAULT_HUE"]

#: A guarded vertex's distance to its target is at most this many times clipping's.
DEFAULT_RATIO = 1.06
#: ... and its a*, b* under each light at most this much farther from the target's than clipping's.
DEFAULT_HUE = 3.0

#: The contrast guard watches pairs of regions whose targets differ by at least this (Delta E):
#: pieces of one region (a gradient's steps, a texture's clusters) may trade their small
#: differences.
EDGE_LEAST = 5.0

_ROWS = 24  # rows of the cylinder render whose mean colour is the region's


def region_ab(curves: NDArray, metric=None) -> NDArray[np.float64]:
    """CIELAB a*, b* (K, 2 lights, 2) of curves (K, n_theta, 3) under the point light at the
    camera and the 1/f environment: the mean linear colour of a cylinder render
    (:func:`gamut.svbrdf.render.render_cylinder`, every orientation of the visible half)."""
    from .render import render_cylinder

    c = np.asarray(curves, dtype=np.float64)[None]
    out = []
    for light in ("point", "1/f"):
        img = render_cylinder(c, light, height=_ROWS, metric=metric if light == "1/f" else None)
        out.append(linear_srgb_to_lab(img.mean(axis=0))[:, 1:])
    return np.stack(out, axis=1)


def check_guard(ratio, hue) -> tuple[float | None, float | None]:
    """The guard's bounds, checked: ``ratio`` >= 1 and ``hue`` >= 0, or None or infinity (that
    bound off); ``ValueError`` otherwise."""
    out = []
    for name, value, least in (("guard", ratio, 1.0), ("hue_guard", hue, 0.0)):
        if value is None:
            out.append(None)
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or np.isnan(value) or value < least:
            raise ValueError(f"{name} must be a number >= {least:g}, infinity or None, got {value!r}")
        out.append(None if np.isinf(value) else float(value))
    return out[0], out[1]


def _violations(metric, ink_curves: NDArray, x: NDArray, targets: NDArray, bound: NDArray,
                target_ab: NDArray | None, ab_bound: NDArray | None, hue_metric) -> NDArray[np.bool_]:
    mapped = np.tensordot(x, ink_curves, axes=(1, 0))
    bad = metric.distance(mapped, targets) > bound
    if target_ab is not None:
        err = np.linalg.norm(region_ab(mapped, hue_metric) - target_ab, axis=-1)  # (K, lights)
        bad |= np.any(err > ab_bound, axis=1)
    return bad


def guard_vertices(metric, ink_curves: NDArray, targets: NDArray, x0: NDArray, x: NDArray,
                   ratio: float | None = DEFAULT_RATIO, hue: float | None = DEFAULT_HUE,
                   steps: int = 12) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weights (K, N) of the guarded vertices and each vertex's kept share ``s`` (K,).

    Parameters
    ----------
    metric : LinearImageMetric
    ink_curves : ndarray (N, n_theta, 3)
    targets : ndarray (K, n_theta, 3)
        The vertices' target mean curves.
    x0, x : ndarray (K, N)
        Clipping's weights and the coupled solve's.
    ratio, hue : float or None
        The bounds (module docstring); None leaves that bound out (both None: ``x``).
    steps : int
        Bisection steps on ``s``.
    """
    x0, x = np.asarray(x0, np.float64), np.asarray(x, np.float64)
    keep = np.ones(len(x))
    ratio = None if ratio is None or not np.isfinite(ratio) else ratio
    hue = None if hue is None or not np.isfinite(hue) else hue
    if ratio is None and hue is None:
        return x, keep
    d0 = metric.distance(np.tensordot(x0, ink_curves, axes=(1, 0)), targets)
    bound = np.full(len(x), np.inf) if ratio is None else float(ratio) * d0 + 1e-9
    target_ab = ab_bound = None
    hue_metric = metric if isinstance(metric, OneOverFMetric) else OneOverFMetric(ink_curves.shape[1])
    if hue is not None:
        target_ab = region_ab(targets, hue_metric)
        ab0 = np.linalg.norm(region_ab(np.tensordot(x0, ink_curves, axes=(1, 0)), hue_metric) - target_ab, axis=-1)
        ab_bound = ab0 + float(hue)

    def bad(s: NDArray) -> NDArray[np.bool_]:
        xs = (1 - s)[:, None] * x0 + s[:, None] * x
        return _violations(metric, ink_curves, xs, targets, bound, target_ab, ab_bound, hue_metric)

    viol = bad(keep)
    if not viol.any():
        return x, keep
    lo, hi = np.zeros(len(x)), np.ones(len(x))
    lo[~viol] = 1.0
    for _ in range(int(steps)):
        mid = np.where(viol, 0.5 * (lo + hi), 1.0)
        ok = ~bad(mid)
        lo = np.where(viol & ok, mid, lo)
        hi = np.where(viol & ~ok, mid, hi)
    keep = np.where(viol, lo, 1.0)
    return (1 - keep)[:, None] * x0 + keep[:, None] * x, keep


def guard_edges(metric, ink_curves: NDArray, targets: NDArray, x0: NDArray, x: NDArray, keep: NDArray,
                edges: NDArray, least: float = EDGE_LEAST, rounds: int = 8) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weights (K, N) and kept shares (K,) after the contrast guard: no pair of touching
    vertices (``edges`` (E, 2)) whose targets differ by at least ``least`` ends closer together (metric distance of their mapped means)
    than clipping put them. ``x`` is the coupled solve's, ``keep`` the shares
    :func:`guard_vertices` left; both ends of a pair that lost contrast have their share
    halved, up to ``rounds`` times, then set to 0 (clipping, which keeps clipping's contrast
    by definition). Shares only fall, so the vertex bounds stay met."""
    x0, x, keep = np.asarray(x0, np.float64), np.asarray(x, np.float64), np.array(keep, np.float64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(edges):  # a page of one region (a 1 x 1 document) has no edge to measure
        edges = edges[metric.distance(targets[edges[:, 0]], targets[edges[:, 1]]) >= least]
    if len(edges) == 0:
        return (1 - keep)[:, None] * x0 + keep[:, None] * x, keep
    clip = np.tensordot(x0, ink_curves, axes=(1, 0))
    c0 = metric.distance(clip[edges[:, 0]], clip[edges[:, 1]])
    for i in range(int(rounds) + 1):
        xs = (1 - keep)[:, None] * x0 + keep[:, None] * x
        mapped = np.tensordot(xs, ink_curves, axes=(1, 0))
        bad = metric.distance(mapped[edges[:, 0]], mapped[edges[:, 1]]) < c0 - 1e-9
        if not bad.any():
            break
        ends = np.unique(edges[bad].ravel())
        keep[ends] = 0.0 if i >= rounds - 1 else 0.5 * keep[ends]
    return (1 - keep)[:, None] * x0 + keep[:, None] * x, keep
