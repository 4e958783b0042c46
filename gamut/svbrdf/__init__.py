"""svBRDF gamut mapping: per-pixel ink weights for a whole spatially varying BRDF.

Four methods (Pereira and Rusinkiewicz 2012, section 5; docs/math.md, section 5), a registry
dispatched by name as colour-science does:

============== ===============================================================================
``"clip"``     every pixel projected alone (:mod:`.clip`)
``"compress"`` convex compression of Matusik et al. 2009 (:mod:`.compress`)
``"gradient"`` coupled problem over pixels and 4-neighbours, Kimmel et al. 2005 (:mod:`.gradient`)
``"cluster"``  the paper's cluster-based method after Lau et al. 2011 (:mod:`.cluster`)
============== ===============================================================================

Example
-------
>>> import numpy as np
>>> from gamut.svbrdf import map_svbrdf
>>> from gamut.testcases import figure9_cases, figure9_inkset
>>> case = figure9_cases(16, 8)["edge"]
>>> result = map_svbrdf(case.curves(), figure9_inkset(), method="clip")
>>> result.weights.shape, bool(np.allclose(result.weights.sum(-1), 1))
((8, 16, 2), True)

See ``docs/svbrdf-mapping.md`` for the objective, its parameters and measured numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from gamut.metric import resolve_metric
from gamut.registry import Registry
from gamut.threads import one_blas_thread

from .base import DEFAULT_BAND_ROWS, MappingContext, MappingStream, Progress, SvbrdfMapping
from .clip import map_clip
from .cluster import map_cluster, stream_cluster
from .compress import map_compress
from .gradient import map_gradient
from .source import SvbrdfSource, as_source

__all__ = ["map_svbrdf", "stream_svbrdf", "mapping_context", "check_mapping_params", "MAPPING_METHODS", "STREAMED_METHODS", "SvbrdfMapping", "MappingStream",
           "SvbrdfSource", "as_source", "DEFAULT_BAND_ROWS"]

#: Mapping methods by name: ``fn(ctx, **params) -> SvbrdfMapping``.
MAPPING_METHODS: Registry[Callable[..., SvbrdfMapping]] = Registry("svBRDF mapping method", {
    "clip": map_clip,
    "compress": map_compress,
    "gradient": map_gradient,
    "cluster": map_cluster,
})

#: Methods with a streamed per-band output: ``fn(ctx, **params) -> MappingStream`` (the
#: others are computed whole and then handed out band by band).
STREAMED_METHODS: dict[str, Callable[..., MappingStream]] = {"cluster": stream_cluster}


def map_svbrdf(curves: Any, inkset: Any, method: str = "cluster", metric: Any = None, seed: int = 0,
               progress: Progress | None = None, **params: Any) -> SvbrdfMapping:
    """Gamut-map an svBRDF to convex ink weights per pixel.

    Parameters
    ----------
    curves : ndarray (H, W, n_theta, 3) or document
        The svBRDF: a curve array (float64 or float32), or a document (basis form: its
        ``basis_curves`` and weight maps are used directly; otherwise read by bands).
    inkset : InkSet
        The gamut (``.curves`` (N, n_theta, 3), ``.names``).
    method : {"clip", "compress", "gradient", "cluster"}
    metric : LinearImageMetric or str, optional
        See :func:`gamut.metric.resolve_metric` (default the 1/f metric with p = 4).
    seed : int
        Seed of every random choice (k-means seeding, pixel samples): same seed, same result.
    progress : callable, optional
        ``progress(stage, fraction)`` with ``fraction`` in [0, 1], non-decreasing.
    **params
        The method's parameters: ``alpha`` (cluster, default 4; gradient, in the units of
        the grid-scaled quadratic difference term, default 3000), ``edge_power`` (gradient,
        default 2), ``n_clusters``
        (16), ``spatial_weight`` (10), ``merge_distance`` (1), ``final_clip`` ("auto"),
        ``n_quantise`` (400), ``guard`` (1.06) and ``hue_guard`` (3; both None: the paper's
        objective, :mod:`gamut.svbrdf.guard`) (cluster), ``n_bases`` (compress, for plain arrays).

    Returns
    -------
    SvbrdfMapping

    Raises
    ------
    ValueError
        An unknown method or parameter, non-finite or negative curves, an empty image, more
        clusters than pixels, ``alpha < 0``, a grid that differs from the ink set's.
    """
    return stream_svbrdf(curves, inkset, method=method, metric=metric, seed=seed, progress=progress,
                         **params).collect()


def stream_svbrdf(curves: Any, inkset: Any, method: str = "cluster", metric: Any = None, seed: int = 0,
                  progress: Progress | None = None, **params: Any) -> MappingStream:
    """:func:`map_svbrdf` with the per-pixel weights handed out band by band.

    The global steps run before this returns (for ``"cluster"``: features, k-means, the pass
    that assigns every pixel, the coupled optimisation and the projection of the quantised
    cells); iterating the returned :class:`MappingStream` yields ``(row0, row1, weights)``
    for consecutive bands (``weights`` (row1 - row0, W, N)), each made when asked for, so a
    consumer can halftone a band while the next is not yet made. ``stream.bands(rows)``
    chooses the band height; ``stream.collect()`` is :func:`map_svbrdf`'s result, which is
    built this way. Same parameters, errors and progress reports as :func:`map_svbrdf`
    (progress ends at 1 when the last band is made).

    Example
    -------
    >>> from gamut.svbrdf import stream_svbrdf
    >>> from gamut.testcases import figure9_cases, figure9_inkset
    >>> stream = stream_svbrdf(figure9_cases(16, 8)["edge"].curves(), figure9_inkset(), method="cluster",
    ...                        n_clusters=4)
    >>> [(row0, row1, band.shape) for row0, row1, band in stream.bands(rows=5)]
    [(0, 5, (5, 16, 2)), (5, 8, (3, 16, 2))]
    """
    fn = MAPPING_METHODS.lookup(method)
    check_mapping_params(method, params)
    ctx = mapping_context(curves, inkset, metric=metric, seed=seed, progress=progress)
    if method in STREAMED_METHODS:
        return STREAMED_METHODS[method](ctx, **params)
    stream = MappingStream.of_mapping(fn(ctx, **params), ctx)
    ctx.report("done", 1.0)
    return stream


def mapping_context(curves: Any, inkset: Any, metric: Any = None, seed: int = 0,
                    progress: Progress | None = None) -> MappingContext:
    """The validated inputs of one mapping (what :func:`stream_svbrdf` builds first): the
    svBRDF as a :class:`SvbrdfSource`, the ink set, the resolved metric and the seed.

    For a caller of a method's staged functions (the cluster method's
    :func:`gamut.svbrdf.cluster.fit_cluster_model` and the band pass that follows it), so
    that each stage, wherever it runs, sees the inputs :func:`stream_svbrdf` would.

    Raises
    ------
    ValueError
        A metric whose grid differs from the ink set's; bad curves (see :func:`as_source`).
    """
    one_blas_thread()  # the same sums in every process (gamut.threads)
    metric = resolve_metric(metric, n_theta=inkset.n_theta)
    if metric.n_theta != inkset.n_theta:
        raise ValueError(f"metric has {metric.n_theta} theta_h bins, ink set {inkset.n_theta}")
    return MappingContext(as_source(curves, n_theta=inkset.n_theta), inkset, metric, seed=int(seed),
                          progress=progress)


def check_mapping_params(method: str, params: dict[str, Any]) -> None:
    """Raise ``ValueError`` for an unknown method, a keyword it does not take, or a bad
    ``alpha`` (what :func:`stream_svbrdf` checks before it maps)."""
    MAPPING_METHODS.check_params(method, params, n_positional=1)
    if "alpha" in params:
        alpha = params["alpha"]
        if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.floating, np.integer)) \
                or not np.isfinite(alpha) or alpha < 0:
            raise ValueError(f"alpha must be a finite number >= 0, got {alpha!r}")
