"""BRDF similarity metrics on theta_h curves, all *linear image metrics*.

A metric renders image samples from curves with a linear operator, maps each sample's colour
to a perceptual space and takes a weighted L_p norm of the differences (see
:class:`LinearImageMetric`). Interface shared by all of them:

- ``.n_theta``; ``.operator`` (C, S, n_theta), C in {1, 3};
  ``image[..., s, c] = sum_t operator[c if C == 3 else 0, s, t] * rho[..., t, c]``;
- ``.sample_weights`` (S,), ``.p``, ``.colour_space`` ("lab" or "rgb");
- ``.image(rho)`` (..., S, 3) linear sRGB; ``.perceptual(rho)`` (..., S, 3);
  ``.distance(rho1, rho2)`` (...) broadcasting over leading axes.

Registry (dispatched by name, as colour-science's ``delta_E(..., method=...)``):

====================== ============================================================
``"1/f"``/``"one-over-f"`` :class:`OneOverFMetric` (Pereira and Rusinkiewicz 2012)
``"point"``              :class:`PointLightMetric` (point light at the camera)
``"theta-h-l2"``         :class:`ThetaHL2Metric` (CIELAB L_2 over theta_h)
``"cosine"``             :class:`CosineMetric` (cosine-weighted L_2 in RGB, PL07)
``"environment"``        :class:`EnvironmentMetric` (sphere under a real HDR map)
====================== ============================================================

Example
-------
>>> from gamut.metric import get_metric
>>> from gamut.reflectance import lambert
>>> m = get_metric("1/f")
>>> float(m.distance(lambert([0.5, 0.5, 0.5]), lambert([0.5, 0.5, 0.5])))
0.0
"""

from __future__ import annotations

from gamut.metric.base import COLOUR_SPACES, LinearImageMetric
from gamut.metric.baselines import CosineMetric, PointLightMetric, ThetaHL2Metric
from gamut.metric.environment import EnvironmentMetric
from gamut.metric.one_over_f import OneOverFMetric, one_over_f_matrix
from gamut.registry import Registry

__all__ = [
    "COLOUR_SPACES",
    "LinearImageMetric",
    "OneOverFMetric",
    "PointLightMetric",
    "ThetaHL2Metric",
    "CosineMetric",
    "EnvironmentMetric",
    "one_over_f_matrix",
    "METRICS",
    "DEFAULT_METRIC",
    "get_metric",
    "resolve_metric",
]

#: Metric classes by registry name.
METRICS: Registry[type[LinearImageMetric]] = Registry("metric", {
    "1/f": OneOverFMetric,
    "one-over-f": OneOverFMetric,
    "point": PointLightMetric,
    "theta-h-l2": ThetaHL2Metric,
    "cosine": CosineMetric,
    "environment": EnvironmentMetric,
})


def get_metric(name: str, **params) -> LinearImageMetric:
    """Construct the metric registered as ``name`` with keyword ``params``.

    Raises
    ------
    ValueError
        For an unknown name (the known ones are listed) or parameters the metric rejects.
    """
    return METRICS.call(name, **params)


#: The metric used when none is given, by projection and svBRDF mapping alike.
DEFAULT_METRIC = "1/f"


def resolve_metric(metric: "LinearImageMetric | str | None" = None, n_theta: int | None = None) -> LinearImageMetric:
    """The metric meant by a ``metric=`` argument: the one default-metric rule of the package.

    ``None`` means :data:`DEFAULT_METRIC` (the 1/f metric, p = 4); a name is built by
    :func:`get_metric` on the grid ``n_theta`` (the ink set's, when given); a metric object is
    returned unchanged (callers check its grid).

    Raises
    ------
    ValueError
        An unknown name or parameters its metric rejects.
    """
    if metric is None:
        metric = DEFAULT_METRIC
    if isinstance(metric, str):
        return get_metric(metric) if n_theta is None else get_metric(metric, n_theta=int(n_theta))
    return metric
