"""Projection of a BRDF onto a printer's gamut: the convex composite mix nearest under a metric.

With ``W`` the composites' curves, the gamut is ``{W x : x >= 0, sum x = 1}`` and (docs/math.md,
"Projection onto the gamut"; [PR12]_ section 4.4)

    project(y) = argmin_x  D(W x, y) = d(W x, y)^p    s.t.  x >= 0,  sum_i x_i = 1.

Minimising ``D = d^p`` instead of ``d`` gives the same minimiser and a smooth objective
(:mod:`.objective`). The problem is non-convex through CIELAB (the paper saw no local minima).

A :class:`Projector` is the solver for one ink set under one metric: the caller creates it,
keeps it, and may share it between threads. Two methods, a registry dispatched by
``method=`` (:data:`PROJECTION_METHODS`):

``"casadi"``
    IPOPT through CasADi, one problem at a time (:mod:`.casadi`); this is the path for single
    projections and the template for coupled problems (:mod:`gamut.symbolic` gives the same
    objective as a CasADi expression).
``"batched"``
    An active-set Newton method of the project's own, compiled with numba and run in parallel
    over many independent problems (:mod:`.batched`).

Both are checked against SciPy's SLSQP from several starts (tests/test_project.py and
``python -m benchmarks project``). :func:`project` is the one-call form for existing callers.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, sections 4.4 and 7.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from ..metric import resolve_metric
from ..registry import Registry
from .batched import solve_batched
from .casadi import CasadiProjector
from .objective import (
    STATUS,
    InkImages,
    ProjectionError,
    ProjectionResult,
    check_starts,
    check_targets,
    make_result,
    nearest_vertices,
)

__all__ = [
    "ProjectionError",
    "ProjectionResult",
    "Projector",
    "InkImages",
    "CasadiProjector",
    "project",
    "project_casadi",
    "project_batched",
    "PROJECTION_METHODS",
    "STATUS",
]


class Projector:
    """Projection onto the gamut of one ink set under one metric, owned by the caller.

    Built once, used for any number of projections: the composites' images are computed here,
    the IPOPT solver of the ``"casadi"`` method on first use. Safe to share between threads:
    the images are immutable, the batched solver allocates per call, and each thread gets its
    own IPOPT solver (a CasADi function and its callbacks are not re-entrant), built the first
    time that thread projects with ``"casadi"``.

    Parameters
    ----------
    inkset : InkSet
        The gamut (``.curves`` (N, n_theta, 3), ``.names``).
    metric : LinearImageMetric or str, optional
        Resolved once by :func:`gamut.metric.resolve_metric` on the ink set's grid (default
        the 1/f metric, p = 4).

    Raises
    ------
    ProjectionError
        Curves not shaped (N, n_theta, 3), or an ink set whose grid differs from the metric's.

    Examples
    --------
    >>> from gamut.inks import load_inkset
    >>> inks = load_inkset("alps-reference")
    >>> projector = Projector(inks)
    >>> r = projector.project(inks.curves[[5, 9]])
    >>> r.method, [int(i) for i in r.weights.argmax(-1)]
    ('batched', [5, 9])
    """

    def __init__(self, inkset, metric=None) -> None:
        curves = np.asarray(getattr(inkset, "curves", None))
        if curves.ndim != 3 or curves.shape[-1] != 3:
            raise ProjectionError(f"inkset.curves: expected shape (N, n_theta, 3), got {curves.shape}")
        try:
            metric = resolve_metric(metric, n_theta=int(getattr(inkset, "n_theta", curves.shape[1])))
        except ValueError as exc:
            raise ProjectionError(str(exc)) from None
        if getattr(inkset, "n_theta", metric.n_theta) != metric.n_theta:
            raise ProjectionError(
                f"grid mismatch: ink set {getattr(inkset, 'name', '?')!r} has {inkset.n_theta} theta_h bins, "
                f"metric {getattr(metric, 'name', '?')!r} expects {metric.n_theta}"
            )
        self.inkset, self.metric = inkset, metric
        self.images = InkImages.build(inkset, metric)
        self._local = threading.local()
        self._build_lock = threading.Lock()

    @property
    def names(self) -> tuple[str, ...]:
        """The composites, in weight order."""
        return self.images.names

    @property
    def n_composites(self) -> int:
        return self.images.n_composites

    def _prepare(self, rho):
        y = check_targets(rho, self.metric.n_theta)
        lead = y.shape[:-2]
        flat = y.reshape((-1,) + y.shape[-2:])
        return lead, flat, self.metric.perceptual(flat)

    def _casadi_solver(self, tol: float, max_iter: int) -> CasadiProjector:
        solvers = getattr(self._local, "solvers", None)
        if solvers is None:
            solvers = self._local.solvers = {}
        key = (float(tol), int(max_iter))
        solver = solvers.get(key)
        if solver is None:
            # One build at a time: IPOPT's plugin loading is not known to be re-entrant.
            with self._build_lock:
                solver = solvers[key] = CasadiProjector(self.images, tol, max_iter)
        return solver

    def project(self, rho: ArrayLike, method: str | None = None, **options) -> ProjectionResult:
        """Project curves (``(n_theta, 3)`` or ``(..., n_theta, 3)``) with ``method``.

        ``method``: ``"casadi"`` (default for a single curve) or ``"batched"`` (default for a
        batch); ``options`` go to :meth:`casadi` or :meth:`batched`.
        """
        if method is None:
            method = "casadi" if np.ndim(rho) == 2 else "batched"
        return PROJECTION_METHODS.call(method, self, rho, **options)

    def casadi(self, rho: ArrayLike, x0: ArrayLike | None = None, start: str = "nearest", tol: float = 1e-10,
               max_iter: int = 200) -> ProjectionResult:
        """Project with IPOPT through CasADi, one target at a time.

        ``start``: ``"nearest"`` (default) starts at 98 % of the single composite nearest the
        target and 2 % uniform (IPOPT needs an interior point; from there it takes ~22
        iterations instead of ~29 from the paper's uniform start), ``"uniform"`` at the paper's
        uniform weights; an explicit ``x0`` overrides both.
        """
        lead, flat, per = self._prepare(rho)
        img = self.images
        n = img.n_composites
        starts = check_starts(x0, flat.shape[0], n)
        if starts is None:
            if start == "uniform":
                starts = np.full((flat.shape[0], n), 1.0 / n)
            elif start == "nearest":
                starts = 0.98 * nearest_vertices(img, per) + 0.02 / n
            else:
                raise ProjectionError(f"start: expected 'nearest' or 'uniform', got {start!r}")
        solver = self._casadi_solver(tol, max_iter)
        xs = np.empty((flat.shape[0], n))
        D = np.empty(flat.shape[0])
        its = np.empty(flat.shape[0], dtype=np.int64)
        st = np.empty(flat.shape[0], dtype=np.int64)
        for b in range(flat.shape[0]):
            xs[b], D[b], its[b], st[b] = solver.solve_one(per[b], starts[b])
        return make_result(xs, D, its, st, lead, self.metric, "casadi", img.names)

    def batched(self, rho: ArrayLike, x0: ArrayLike | None = None, tol: float = 1e-8, max_iter: int = 500,
                distance_tol: float = 1e-6) -> ProjectionResult:
        """Project many targets with the compiled active-set Newton method.

        Starts at each target's nearest single composite (smallest ``D``) unless ``x0`` is
        given. ``tol`` is relative to ``D``: the Newton decrement and the most negative reduced
        gradient must fall below ``tol * max(D, distance_tol ** p)``. A target reached to a
        distance of ``distance_tol`` (in the metric's units, e.g. CIE76 Delta E: 1e-6 is six
        orders of magnitude below a just noticeable difference) is converged.
        """
        if not (np.isfinite(distance_tol) and distance_tol >= 0):
            raise ProjectionError(f"distance_tol: {distance_tol!r} must be a finite number >= 0")
        lead, flat, per = self._prepare(rho)
        img = self.images
        targets = np.ascontiguousarray(per)
        starts = check_starts(x0, flat.shape[0], img.n_composites)
        if starts is None:
            xs = nearest_vertices(img, targets)
        else:
            xs = np.ascontiguousarray(starts, dtype=np.float64).copy()
        D, its, st = solve_batched(img, targets, xs, tol, max_iter, float(distance_tol) ** img.p)
        return make_result(xs, D, its, st, lead, self.metric, "batched", img.names)


#: Projection methods by name: ``fn(projector, rho, **options) -> ProjectionResult``.
PROJECTION_METHODS: Registry[Callable[..., ProjectionResult]] = Registry("projection method", {
    "casadi": Projector.casadi,
    "batched": Projector.batched,
}, error=ProjectionError)


# The one-call functions keep the Projectors of the last few (ink set, metric) pairs, so that
# repeated calls do not rebuild IPOPT. Entries are matched by identity of the objects, which
# the entries hold (so no id() is reused while cached), and a Projector is safe to share.
# A metric given by name is matched by the name.
_SHARED: list[tuple[object, object, Projector]] = []
_SHARED_MAX = 8
_SHARED_LOCK = threading.Lock()


def _shared_projector(inkset, metric) -> Projector:
    with _SHARED_LOCK:
        for i, (ink, met, projector) in enumerate(_SHARED):
            if ink is inkset and (met is metric or (isinstance(met, str) and met == metric)):
                if i:
                    _SHARED.insert(0, _SHARED.pop(i))
                return projector
    projector = Projector(inkset, metric)
    with _SHARED_LOCK:
        _SHARED.insert(0, (inkset, metric, projector))
        del _SHARED[_SHARED_MAX:]
    return projector


def project(rho: ArrayLike, inkset, metric=None, method: str | None = None, **options) -> ProjectionResult:
    """Project curves onto the gamut of ``inkset``: the convex composite weights nearest under ``metric``.

    The one-call form of :meth:`Projector.project`: it reuses the :class:`Projector` of
    the last few (ink set, metric) pairs it saw. Callers that project repeatedly
    (services, mappings) should create and keep their own :class:`Projector`.

    Parameters
    ----------
    rho : array_like, shape (n_theta, 3) or (..., n_theta, 3)
        Target curve(s), non-negative and finite, on the metric's grid.
    inkset : InkSet
        The gamut (``.curves`` (N, n_theta, 3), ``.names``).
    metric : LinearImageMetric or str, optional
        See :func:`gamut.metric.resolve_metric` (default the 1/f metric, p = 4).
    method : {"casadi", "batched"}, optional
        Default: ``"casadi"`` for a single curve, ``"batched"`` for a batch.
    **options
        Passed to the method (``x0``, ``tol``, ``max_iter``; ``start`` for casadi,
        ``distance_tol`` for batched).

    Returns
    -------
    ProjectionResult
        ``.weights`` (..., N), ``.distance`` (...), ``.iterations``, ``.status``.

    Raises
    ------
    ProjectionError
        Wrong shapes, NaN or negative curves, an ink set whose grid differs from the metric's,
        an unknown method.

    Examples
    --------
    >>> from gamut.inks import load_inkset
    >>> inks = load_inkset("alps-reference")
    >>> r = project(inks.curves[5], inks)
    >>> int(r.weights.argmax()) == 5 and float(r.distance) < 1e-3
    True
    """
    return _shared_projector(inkset, metric).project(rho, method, **options)


def project_casadi(rho: ArrayLike, inkset, metric=None, **options) -> ProjectionResult:
    """:func:`project` with ``method="casadi"`` (options of :meth:`Projector.casadi`)."""
    return _shared_projector(inkset, metric).casadi(rho, **options)


def project_batched(rho: ArrayLike, inkset, metric=None, **options) -> ProjectionResult:
    """:func:`project` with ``method="batched"`` (options of :meth:`Projector.batched`)."""
    return _shared_projector(inkset, metric).batched(rho, **options)
