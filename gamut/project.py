"""Projection of a BRDF onto a printer's gamut: the convex ink mix nearest under a metric.

MATH.md section 4 / Pereira & Rusinkiewicz (2012), section 4.4: with ``W`` the composite inks'
curves, the gamut is ``{W x : x >= 0, sum x = 1}`` and

    project(y) = argmin_x  D(W x, y) = d(W x, y)^p    s.t.  x >= 0,  sum_i x_i = 1.

Every metric is a linear image metric, so the images of the inks are computed once (in the
metric's last *linear* colour coordinates: white-normalised XYZ for CIELAB metrics, linear
sRGB for RGB ones, :func:`gamut.symbolic.precolour_images`), and the image of ``W x`` is
``sum_i x_i`` of them. Minimising ``D = d^p`` instead of ``d`` gives the same minimiser and a
smooth objective. The problem is non-convex through CIELAB (the paper saw no local minima).

Two solvers, a registry dispatched by ``method=`` (:data:`PROJECTION_METHODS`):

``"casadi"``
    IPOPT through CasADi, one problem at a time; the solver is built once per
    (ink set, metric) and cached. The objective, its gradient and its exact Hessian are
    evaluated behind CasADi callbacks (buffer interface) by :class:`InkImages`: compiled
    per-sample kernels and BLAS. The Hessian of ``D`` in the weights is
    ``A^T blockdiag(H_s) A`` with ``A`` the dense (3S, N) ink-image matrix, a single matrix
    product, where an SX expression of it costs over a million instructions per evaluation. IPOPT minimises ``log(D / D(x0))``, invariant to the scale
    of ``D`` (which spans decades), starting next to the nearest single ink. This is the
    path for single projections and the template for coupled problems
    (:mod:`gamut.symbolic` gives the same objective as a CasADi expression).
``"batched"``
    An active-set Newton method of the project's own, compiled with numba and run in
    parallel over many independent problems (a document's pixels or clusters): start at the
    nearest single ink, Newton steps on the current face of the simplex (exact Hessian,
    falling back to its positive semi-definite part when that is not a descent direction),
    ratio test to leave the face, and a Frank-Wolfe step to enter the ink with the most
    negative reduced gradient once the face is optimal. Supports stay small (a handful of
    inks), so an iteration costs ``O(S N + S k^2)`` instead of ``O(S N^2)``.

Both are checked against SciPy's SLSQP from several starts (tests/test_project.py and
``python -m benchmarks project``).

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, sections 4.4 and 7.
.. [WB06] A. Waechter, L. T. Biegler, "On the implementation of an interior-point filter
   line-search algorithm for large-scale nonlinear programming", Math. Prog. 106, 2006 (IPOPT).
.. [NW06] J. Nocedal, S. J. Wright, "Numerical Optimization", 2nd ed., Springer 2006,
   chapter 16 (active-set methods) and 3 (line search).
.. [Jag13] M. Jaggi, "Revisiting Frank-Wolfe: Projection-Free Sparse Convex Optimization",
   ICML 2013.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Callable

import casadi as ca
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .colour import LAB_EPSILON
from .reflectance import check_curves
from .symbolic import precolour_images

__all__ = [
    "ProjectionError",
    "ProjectionResult",
    "InkImages",
    "CasadiProjector",
    "project",
    "project_casadi",
    "project_batched",
    "PROJECTION_METHODS",
    "STATUS",
]


class ProjectionError(ValueError):
    """Bad input to a projection: shapes, values, or an ink set and metric that do not fit."""


#: Status codes of :attr:`ProjectionResult.status`.
STATUS = {0: "converged", 1: "iteration limit", 2: "line search stalled", 3: "solver failed"}

# CIELAB: Lab = K f(xyzn) + LAB_OFFSET, f the CIE function (elementwise).
_K = np.array([[0.0, 116.0, 0.0], [500.0, -500.0, 0.0], [0.0, 200.0, -200.0]])
_LAB_OFFSET = np.array([-16.0, 0.0, 0.0])
_SLOPE = (29.0 / 6.0) ** 2 / 3.0
_F_OFFSET = 4.0 / 29.0
# Floor of D inside log(D): far below any distance that matters (d = D^(1/p) ~ 1e-75).
_TINY = 1e-300


@dataclass(frozen=True)
class ProjectionResult:
    """Result of projecting one curve or a batch.

    Attributes
    ----------
    weights : ndarray, shape (..., N)
        Convex weights of the ink set's composites (``>= 0``, summing to 1).
    distance : ndarray, shape (...)
        ``d(W x, y)`` under the metric.
    iterations : ndarray of int, shape (...)
        Solver iterations.
    status : ndarray of int, shape (...)
        :data:`STATUS` codes (0: converged).
    method : str
    names : tuple of str
        The composites, in weight order.
    """

    weights: NDArray[np.float64]
    distance: NDArray[np.float64]
    iterations: NDArray[np.int64]
    status: NDArray[np.int64]
    method: str
    names: tuple[str, ...] = ()

    @property
    def converged(self) -> NDArray[np.bool_]:
        """Where the solver reported convergence."""
        return self.status == 0

    def mixed_curves(self, inkset) -> NDArray[np.float64]:
        """The gamut curves ``W x`` (..., n_theta, 3)."""
        return np.tensordot(self.weights, inkset.curves, axes=(-1, 0))


# ---------------------------------------------------------------------------------------------
# the objective in numpy (shared by the CasADi callbacks)


@dataclass(eq=False)
class InkImages:
    """The inks' images under a metric, and ``D = d^p`` with its derivatives in the weights.

    Attributes
    ----------
    lin : ndarray, shape (N, S, 3)
        Each ink's image in the metric's linear colour coordinates.
    a3 : ndarray, shape (S, 3, N)
        The same, sample-major (``z_s = a3[s] @ x``).
    a2 : ndarray, shape (3 S, N)
        ``a3`` flattened.
    lab : bool
        CIELAB (True) or linear RGB (False) comparison.
    w : ndarray, shape (S,)
        Sample weights.
    p : float
    per : ndarray, shape (N, S, 3)
        Each ink's perceptual image (for pricing single inks).
    """

    lin: NDArray[np.float64]
    a3: NDArray[np.float64]
    a2: NDArray[np.float64]
    lab: bool
    w: NDArray[np.float64]
    p: float
    n_theta: int
    per: NDArray[np.float64]
    names: tuple[str, ...] = ()
    _work: tuple | None = None

    @classmethod
    def build(cls, inkset, metric) -> "InkImages":
        """Check that ``inkset`` and ``metric`` fit and precompute the ink images."""
        curves = np.asarray(getattr(inkset, "curves", None))
        if curves.ndim != 3 or curves.shape[-1] != 3:
            raise ProjectionError(f"inkset.curves: expected shape (N, n_theta, 3), got {curves.shape}")
        if curves.shape[1] != metric.n_theta:
            raise ProjectionError(
                f"grid mismatch: ink set {getattr(inkset, 'name', '?')!r} has {curves.shape[1]} theta_h bins, "
                f"metric {getattr(metric, 'name', '?')!r} expects {metric.n_theta}"
            )
        lin = precolour_images(metric, curves)
        a3 = np.ascontiguousarray(np.transpose(lin, (1, 2, 0)))
        return cls(lin=lin, a3=a3, a2=a3.reshape(-1, a3.shape[2]), lab=metric.colour_space == "lab",
                   w=np.ascontiguousarray(metric.sample_weights, dtype=np.float64), p=float(metric.p),
                   n_theta=int(metric.n_theta), per=np.ascontiguousarray(metric.perceptual(curves)),
                   names=tuple(getattr(inkset, "names", ())))

    @property
    def n_inks(self) -> int:
        return int(self.a3.shape[2])

    @property
    def n_samples(self) -> int:
        return int(self.a3.shape[0])

    def evaluate(self, x: NDArray[np.float64], target: NDArray[np.float64], order: int = 0):
        """``D`` (order 0), ``(D, grad)`` (1) or ``(D, grad, Hessian)`` (2) at weights ``x``.

        The per-sample work runs in the compiled kernels of the batched solver, the two dense
        products (``A^T g_z`` and ``A^T (H_s A)``) in BLAS; :meth:`evaluate_numpy` is the same
        in plain numpy. Not thread-safe (work buffers are shared).
        """
        if self._work is None:
            s_n, n = self.n_samples, self.n_inks
            self._work = (np.arange(n, dtype=np.int64), np.empty((s_n, 3)), np.empty((s_n, 3)), np.empty(s_n),
                          np.empty((s_n, 3)), np.empty((s_n, 3, 3)), np.empty((s_n, 3, 3)), np.empty((s_n, 3)))
        idx, z, r, q, gz, hz_e, hz_p, jtr = self._work
        xs = np.ascontiguousarray(x, dtype=np.float64)
        t = np.ascontiguousarray(target, dtype=np.float64)
        D = _evaluate(self.a3, self.w, self.p, self.lab, t, xs, idx, self.n_inks, z, r, q)
        if order == 0:
            return D
        _derivatives(self.a3, self.w, self.p, self.lab, z, r, q, gz, hz_e, hz_p, jtr)
        g = gz.reshape(-1) @ self.a2
        if order == 1:
            return D, g
        return D, g, self.a2.T @ np.matmul(hz_e, self.a3).reshape(-1, self.n_inks)

    def evaluate_numpy(self, x: NDArray[np.float64], target: NDArray[np.float64], order: int = 0):
        """:meth:`evaluate` in plain numpy (the reference the compiled path is tested against).

        ``target`` is the target's perceptual image (S, 3). The Hessian is exact: with
        ``z = A x``, ``P = K f(z) + c`` (CIELAB), ``r = P - target``, ``q_s = |r_s|^2``,
        ``D = sum_s w_s q_s^(p/2)`` and ``H = A^T blockdiag(H_s) A``,
        ``H_s = w_s p q^(p/2-1) (J^T J + diag(f''(z) K^T r)) + w_s p (p-2) q^(p/2-2) (J^T r)(J^T r)^T``,
        ``J = K diag(f'(z))``.
        """
        s_n = self.n_samples
        z = (self.a2 @ x).reshape(s_n, 3)
        if self.lab:
            hi = z > LAB_EPSILON
            zc = np.maximum(z, LAB_EPSILON)
            cb = np.cbrt(zc)
            f = np.where(hi, cb, z * _SLOPE + _F_OFFSET)
            r = f @ _K.T + _LAB_OFFSET - target
        else:
            r = z - target
        q = np.einsum("sc,sc->s", r, r)
        half = 0.5 * self.p
        D = float(self.w @ q**half)
        if order == 0:
            return D
        a = self.w * self.p * q ** (half - 1.0) if half != 1.0 else self.w * 2.0
        if self.lab:
            f1 = np.where(hi, cb / (3.0 * zc), _SLOPE)
            ktr = r @ _K
            jtr = ktr * f1
        else:
            jtr = r
        g = (a[:, None] * jtr).reshape(-1) @ self.a2
        if order == 1:
            return D, g
        if self.lab:
            f2 = np.where(hi, -2.0 * cb / (9.0 * zc * zc), 0.0)
            jac = _K[None, :, :] * f1[:, None, :]
            hz = np.matmul(np.swapaxes(jac, 1, 2), jac)
            hz[:, [0, 1, 2], [0, 1, 2]] += ktr * f2
        else:
            hz = np.broadcast_to(np.eye(3), (s_n, 3, 3)).copy()
        hz *= a[:, None, None]
        if self.p != 2.0:
            with np.errstate(divide="ignore", invalid="ignore"):
                b = np.where(q > 0, self.w * self.p * (self.p - 2.0) * q ** (half - 2.0), 0.0)
            hz += b[:, None, None] * jtr[:, :, None] * jtr[:, None, :]
        ha = np.matmul(hz, self.a3).reshape(-1, self.n_inks)
        return D, g, self.a2.T @ ha


# ---------------------------------------------------------------------------------------------
# input checks


def _targets(rho: ArrayLike, n_theta: int) -> NDArray[np.float64]:
    try:
        return check_curves(rho, name="rho", n_theta=n_theta)
    except ValueError as exc:
        raise ProjectionError(str(exc)) from None


def _default_metric(metric):
    if metric is None:
        return _shared_default()
    if isinstance(metric, str):
        from .metric import get_metric

        return get_metric(metric)
    return metric


_DEFAULT: dict[str, Any] = {}


def _shared_default():
    # One OneOverFMetric per process: building it is not free, and the CasADi cache is keyed by
    # the metric object.
    if "metric" not in _DEFAULT:
        from .metric import OneOverFMetric

        _DEFAULT["metric"] = OneOverFMetric()
    return _DEFAULT["metric"]


# ---------------------------------------------------------------------------------------------
# CasADi / IPOPT


class _Callback(ca.Callback):
    """A CasADi callback evaluating ``fn(x, target, scale, *rest)`` in numpy."""

    def __init__(self, name: str, sp_in: list, sp_out: list, fn: Callable, jacobian: Callable | None = None):
        ca.Callback.__init__(self)
        self._sp_in, self._sp_out, self._fn, self._jac_factory = sp_in, sp_out, fn, jacobian
        self._jacs: list = []
        self.construct(name, {})

    def get_n_in(self):
        return len(self._sp_in)

    def get_n_out(self):
        return len(self._sp_out)

    def get_sparsity_in(self, i):
        return self._sp_in[i]

    def get_sparsity_out(self, i):
        return self._sp_out[i]

    def eval(self, arg):
        outs = self._fn(*[np.asarray(a.full()).ravel(order="F") for a in arg])
        return [ca.DM(sp, np.ravel(v, order="F")) for sp, v in zip(self._sp_out, outs)]

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        # Buffers instead of DM conversions: the per-call overhead drops from ~0.1 ms to a few
        # microseconds. Arguments and results are the nonzeros, column-major.
        outs = self._fn(*[np.frombuffer(a, dtype=np.float64) for a in arg])
        for buf, v in zip(res, outs):
            if buf is not None:  # None: the caller does not want this output
                np.frombuffer(buf, dtype=np.float64)[:] = np.ravel(v, order="F")
        return 0

    def has_jacobian(self):
        return self._jac_factory is not None

    def get_jacobian(self, name, inames, onames, opts):
        # CasADi asks for one per derivative function it builds; each must stay alive as long
        # as this callback (CasADi holds no Python reference).
        jac = self._jac_factory()
        self._jacs.append(jac)
        return jac


class CasadiProjector:
    """IPOPT (through CasADi) for one problem at a time, built once per (ink set, metric).

    Parameters
    ----------
    inkset : InkSet
    metric : LinearImageMetric
    tol : float
        IPOPT's convergence tolerance on the scaled problem.
    max_iter : int
    """

    def __init__(self, inkset, metric, tol: float = 1e-10, max_iter: int = 200, objective: str = "log-newton",
                 ipopt_options: dict | None = None) -> None:
        self.inkset, self.metric = inkset, metric
        self.images = InkImages.build(inkset, metric)
        n, s = self.images.n_inks, self.images.n_samples
        self._n, self._s = n, s
        dense = ca.Sparsity.dense
        sp_x, sp_p = dense(n, 1), dense(3 * s + 1, 1)
        img = self.images

        def unpack(p):
            p = p.ravel()
            return p[:-1].reshape(3, s).T, p[-1]

        # The objective IPOPT sees. "log": log(D / D(x0)), invariant to the scale of D, whose
        # optimum ranges over many decades (in-gamut targets reach D ~ 0), so IPOPT's absolute
        # tolerances act as relative ones; derivatives grad = g / D, H / D - g g^T / D^2.
        # "log-newton" (default): the same objective with H / D as its Hessian (20 instead of
        # 22 median iterations, 32 instead of 44 at most, on MERL). "scaled": D / D(x0),
        # which stops up to ~1 % above the optimum at IPOPT's tolerances.
        log = objective in ("log", "log-newton")
        # "log-newton": the Hessian of D / D(x) at x (no -g g^T / D^2 term, which is nearly
        # null on the face at the optimum): no inertia corrections from that term.
        psd_log = objective == "log-newton"
        if objective not in ("log", "log-newton", "scaled"):
            raise ValueError(f"objective: expected 'log' or 'scaled', got {objective!r}")
        rows, cols = np.triu_indices(n)
        order = np.lexsort((rows, cols))  # CasADi stores column-major
        tri_r, tri_c = rows[order], cols[order]

        def value(D, sc):
            return np.log(max(D, _TINY) / sc) if log else D / sc

        # IPOPT asks for the gradient and then the Hessian at the same accepted iterate: the
        # gradient request evaluates both, the Hessian request reuses them.
        last: dict[str, Any] = {"key": None}

        def second_order(x, p):
            key = x.tobytes() + p.tobytes()
            if last["key"] != key:
                t, _ = unpack(p)
                last["value"] = img.evaluate(x.ravel(), t, 2)
                last["key"] = key
            return last["value"]

        def f(x, p):
            t, sc = unpack(p)
            return [value(img.evaluate(x.ravel(), t, 0), sc)]

        def grad(x, p):
            _, sc = unpack(p)
            D, g, _ = second_order(x, p)
            return D, (g / max(D, _TINY) if log else g / sc), sc

        def jac_f(x, p, _out):
            # d/dp is not needed (parameter multipliers are not computed) but must be shaped.
            return [grad(x, p)[1][None, :], np.zeros((1, 3 * s + 1))]

        def grad_f(x, p):
            D, g, sc = grad(x, p)
            return [value(D, sc), g]

        def hess(x, p, lam_f, _lam_g):
            _, sc = unpack(p)
            D, g, h = second_order(x, p)
            if log:
                D = max(D, _TINY)
                h = h / D if psd_log else h / D - np.outer(g / D, g / D)
            else:
                h = h / sc
            h *= float(lam_f[0])
            return [h[tri_r, tri_c]]  # the nonzeros of the upper triangle, column-major

        self._jcb = lambda: _Callback("proj_jac_f", [sp_x, sp_p, dense(1, 1)], [dense(1, n), dense(1, 3 * s + 1)], jac_f)
        self._fcb = _Callback("proj_f", [sp_x, sp_p], [dense(1, 1)], f, jacobian=self._jcb)
        self._gcb = _Callback("proj_grad_f", [sp_x, sp_p], [dense(1, 1), sp_x], grad_f)
        self._hcb = _Callback("proj_hess_l", [sp_x, sp_p, dense(1, 1), dense(1, 1)], [ca.Sparsity.upper(n)], hess)
        x = ca.MX.sym("x", n)
        p = ca.MX.sym("p", 3 * s + 1)
        nlp = {"x": x, "p": p, "f": self._fcb(x, p), "g": ca.sum1(x)}
        opts = {
            "grad_f": self._gcb,
            "hess_lag": self._hcb,
            "calc_lam_p": False,
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": tol,
            "ipopt.max_iter": max_iter,
            # Adaptive barrier updates: ~15 iterations instead of ~22 with the monotone rule.
            "ipopt.mu_strategy": "adaptive",
        }
        opts.update({f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()})
        self.solver = ca.nlpsol("project", "ipopt", nlp, opts)

    def solve_one(self, target: NDArray[np.float64], x0: NDArray[np.float64] | None = None):
        """Weights, D, iterations, status for one perceptual target (S, 3)."""
        n = self._n
        x0 = np.full(n, 1.0 / n) if x0 is None else np.asarray(x0, dtype=np.float64)
        scale = max(self.images.evaluate(x0, target, 0), 1e-300)
        p = np.concatenate([target.T.ravel(), [scale]])
        try:
            sol = self.solver(x0=x0, p=p, lbx=0.0, ubx=1.0, lbg=1.0, ubg=1.0)
        except RuntimeError:
            return x0, self.images.evaluate(x0, target, 0), 0, 3
        stats = self.solver.stats()
        x = np.clip(np.asarray(sol["x"]).ravel(), 0.0, None)
        x /= x.sum()
        ok = stats.get("success", False) or stats.get("return_status") == "Solved_To_Acceptable_Level"
        status = 0 if ok else (1 if stats.get("return_status") == "Maximum_Iterations_Exceeded" else 3)
        return x, self.images.evaluate(x, target, 0), int(stats.get("iter_count", 0)), status


_CACHE: dict[tuple[str, int, int], tuple[Any, Any, Any]] = {}
_CACHE_LOCK = threading.Lock()
_CACHE_MAX = 16


def _cached(kind: str, inkset, metric, factory):
    key = (kind, id(inkset), id(metric))
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
        if hit is not None and hit[0] is inkset and hit[1] is metric:
            return hit[2]
    value = factory()
    with _CACHE_LOCK:
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.pop(next(iter(_CACHE)))
        # The objects are stored too, so their ids cannot be reused while cached.
        _CACHE[key] = (inkset, metric, value)
    return value


def _prepare(rho, inkset, metric):
    metric = _default_metric(metric)
    if getattr(inkset, "n_theta", metric.n_theta) != metric.n_theta:
        raise ProjectionError(
            f"grid mismatch: ink set {getattr(inkset, 'name', '?')!r} has {inkset.n_theta} theta_h bins, "
            f"metric {getattr(metric, 'name', '?')!r} expects {metric.n_theta}"
        )
    y = _targets(rho, metric.n_theta)
    lead = y.shape[:-2]
    flat = y.reshape((-1,) + y.shape[-2:])
    return metric, lead, flat, metric.perceptual(flat)


def project_casadi(rho: ArrayLike, inkset, metric=None, x0: ArrayLike | None = None, start: str = "nearest",
                   tol: float = 1e-10, max_iter: int = 200) -> ProjectionResult:
    """Project with IPOPT through CasADi, one target at a time (see :func:`project`).

    ``start``: ``"nearest"`` (default) starts at 98 % of the single ink nearest the target and
    2 % uniform (IPOPT needs an interior point; from there it takes ~22 iterations instead of
    ~29 from the paper's uniform start), ``"uniform"`` at the paper's uniform weights; an
    explicit ``x0`` overrides both.
    """
    metric, lead, flat, per = _prepare(rho, inkset, metric)
    solver = _cached(f"casadi-{tol}-{max_iter}", inkset, metric, lambda: CasadiProjector(inkset, metric, tol, max_iter))
    img = solver.images
    n = img.n_inks
    starts = _starts(x0, flat.shape[0], n)
    if starts is None:
        if start == "uniform":
            starts = np.full((flat.shape[0], n), 1.0 / n)
        elif start == "nearest":
            starts = 0.98 * _nearest_vertices(img, per) + 0.02 / n
        else:
            raise ProjectionError(f"start: expected 'nearest' or 'uniform', got {start!r}")
    xs = np.empty((flat.shape[0], n))
    D = np.empty(flat.shape[0])
    its = np.empty(flat.shape[0], dtype=np.int64)
    st = np.empty(flat.shape[0], dtype=np.int64)
    for b in range(flat.shape[0]):
        xs[b], D[b], its[b], st[b] = solver.solve_one(per[b], starts[b])
    return _result(xs, D, its, st, lead, metric, "casadi", img.names)


def _nearest_vertices(img: "InkImages", per: NDArray[np.float64]) -> NDArray[np.float64]:
    """One-hot weights (B, N) of each target's nearest single ink (smallest D)."""
    targets = np.ascontiguousarray(per)
    if targets.shape[0] < 64:
        # A parallel region costs more than this whole computation for a few targets.
        d2 = np.sum((img.per[None] - targets[:, None]) ** 2, axis=-1)  # (B, N, S)
        vert = d2 ** (0.5 * img.p) @ img.w
    else:
        vert = np.empty((targets.shape[0], img.n_inks))
        _vertex_objectives(img.per, img.w, img.p, targets, vert)
    out = np.zeros_like(vert)
    out[np.arange(vert.shape[0]), np.argmin(vert, axis=1)] = 1.0
    return out


def _starts(x0, batch: int, n: int) -> NDArray[np.float64] | None:
    if x0 is None:
        return None
    x = np.asarray(x0, dtype=np.float64)
    if x.shape[-1] != n or not np.all(np.isfinite(x)) or np.any(x < 0) or np.any(x.sum(-1) <= 0):
        raise ProjectionError(f"x0: expected non-negative finite weights (..., {n}) with a positive sum, got shape {x.shape}")
    x = x.reshape(-1, n) if x.ndim > 1 else x[None]
    if x.shape[0] not in (1, batch):
        raise ProjectionError(f"x0: {x.shape[0]} start(s) of {n} weights for {batch} target(s); "
                              f"expected one start or one per target")
    x = np.broadcast_to(x, (batch, n))
    return x / x.sum(-1, keepdims=True)


def _result(xs, D, its, st, lead, metric, method, names) -> ProjectionResult:
    n = xs.shape[-1]
    dist = np.maximum(D, 0.0) ** (1.0 / float(metric.p))
    return ProjectionResult(
        weights=xs.reshape(lead + (n,)),
        distance=dist.reshape(lead),
        iterations=its.reshape(lead),
        status=st.reshape(lead),
        method=method,
        names=tuple(names),
    )


# ---------------------------------------------------------------------------------------------
# batched active-set Newton (numba)


@numba.njit(cache=True)
def _evaluate(a3, w, p, lab, target, x, idx, k, z, r, q):
    """D at weights x (support idx[:k]); fills z (image), r (residual), q (|r|^2)."""
    s_n = a3.shape[0]
    half = 0.5 * p
    total = 0.0
    for s in range(s_n):
        for c in range(3):
            acc = 0.0
            for j in range(k):
                i = idx[j]
                acc += a3[s, c, i] * x[i]
            z[s, c] = acc
        if lab:
            fx = _f(z[s, 0])
            fy = _f(z[s, 1])
            fz = _f(z[s, 2])
            r[s, 0] = 116.0 * fy - 16.0 - target[s, 0]
            r[s, 1] = 500.0 * (fx - fy) - target[s, 1]
            r[s, 2] = 200.0 * (fy - fz) - target[s, 2]
        else:
            for c in range(3):
                r[s, c] = z[s, c] - target[s, c]
        qq = r[s, 0] * r[s, 0] + r[s, 1] * r[s, 1] + r[s, 2] * r[s, 2]
        q[s] = qq
        if half == 2.0:
            total += w[s] * qq * qq
        elif half == 1.0:
            total += w[s] * qq
        else:
            total += w[s] * qq**half
    return total


@numba.njit(cache=True)
def _f(t):
    if t > LAB_EPSILON:
        return np.cbrt(t)
    return t * _SLOPE + _F_OFFSET


@numba.njit(cache=True)
def _derivatives(a3, w, p, lab, z, r, q, gz, hz_exact, hz_psd, jtr):
    """Gradient in z, gz (S, 3), and the per-sample Hessians in z (exact and PSD part).

    The gradient in the weights is ``g_i = sum_{s,c} gz[s, c] a3[s, c, i]`` (:func:`_gradient`),
    computed only for the inks that need it.
    """
    s_n, _, n = a3.shape
    half = 0.5 * p
    f1 = np.empty(3)
    f2 = np.empty(3)
    for s in range(s_n):
        qq = q[s]
        a = w[s] * p * (qq ** (half - 1.0) if half != 1.0 else 1.0)
        if half == 1.0:
            a = w[s] * 2.0
        b = 0.0
        if p != 2.0 and qq > 0.0:
            b = w[s] * p * (p - 2.0) * qq ** (half - 2.0)
        if lab:
            for c in range(3):
                t = z[s, c]
                if t > LAB_EPSILON:
                    cb = np.cbrt(t)
                    f1[c] = cb / (3.0 * t)
                    f2[c] = -2.0 * cb / (9.0 * t * t)
                else:
                    f1[c] = _SLOPE
                    f2[c] = 0.0
            ktr0 = 500.0 * r[s, 1]
            ktr1 = 116.0 * r[s, 0] - 500.0 * r[s, 1] + 200.0 * r[s, 2]
            ktr2 = -200.0 * r[s, 2]
            jtr[s, 0] = ktr0 * f1[0]
            jtr[s, 1] = ktr1 * f1[1]
            jtr[s, 2] = ktr2 * f1[2]
            # J^T J with J = K diag(f1): (K^T K)_ab f1_a f1_b
            ktk00 = 500.0 * 500.0
            ktk01 = -500.0 * 500.0
            ktk11 = 116.0 * 116.0 + 500.0 * 500.0 + 200.0 * 200.0
            ktk12 = -200.0 * 200.0
            ktk22 = 200.0 * 200.0
            m00 = ktk00 * f1[0] * f1[0]
            m01 = ktk01 * f1[0] * f1[1]
            m02 = 0.0
            m11 = ktk11 * f1[1] * f1[1]
            m12 = ktk12 * f1[1] * f1[2]
            m22 = ktk22 * f1[2] * f1[2]
            e0 = ktr0 * f2[0]
            e1 = ktr1 * f2[1]
            e2 = ktr2 * f2[2]
        else:
            for c in range(3):
                jtr[s, c] = r[s, c]
            m00 = m11 = m22 = 1.0
            m01 = m02 = m12 = 0.0
            e0 = e1 = e2 = 0.0
        mat = ((m00, m01, m02), (m01, m11, m12), (m02, m12, m22))
        for u in range(3):
            for v in range(3):
                val = a * mat[u][v] + b * jtr[s, u] * jtr[s, v]
                hz_psd[s, u, v] = val
                hz_exact[s, u, v] = val
        hz_exact[s, 0, 0] += a * e0
        hz_exact[s, 1, 1] += a * e1
        hz_exact[s, 2, 2] += a * e2
        for c in range(3):
            gz[s, c] = a * jtr[s, c]


@numba.njit(cache=True)
def _gradient(a3, gz, g, idx, k):
    """g[idx[:k]] = A[:, idx[:k]]^T gz (other entries untouched)."""
    s_n = a3.shape[0]
    for j in range(k):
        i = idx[j]
        acc = 0.0
        for s in range(s_n):
            acc += gz[s, 0] * a3[s, 0, i] + gz[s, 1] * a3[s, 1, i] + gz[s, 2] * a3[s, 2, i]
        g[i] = acc


@numba.njit(cache=True)
def _face_hessian(a3, hz, idx, k, out):
    """out[:k, :k] = sum_s A_s[:, F]^T hz_s A_s[:, F]."""
    s_n = a3.shape[0]
    for j in range(k):
        for l in range(k):
            out[j, l] = 0.0
    ha = np.empty((3, k))
    for s in range(s_n):
        for u in range(3):
            for j in range(k):
                i = idx[j]
                ha[u, j] = hz[s, u, 0] * a3[s, 0, i] + hz[s, u, 1] * a3[s, 1, i] + hz[s, u, 2] * a3[s, 2, i]
        for j in range(k):
            ij = idx[j]
            for l in range(j, k):
                out[j, l] += a3[s, 0, ij] * ha[0, l] + a3[s, 1, ij] * ha[1, l] + a3[s, 2, ij] * ha[2, l]
    for j in range(k):
        for l in range(j):
            out[j, l] = out[l, j]


@numba.njit(cache=True)
def _newton_face(h, g, idx, k):
    """Step d (k,) minimising g.d + d.H.d / 2 subject to sum d = 0, or empty if singular."""
    kkt = np.zeros((k + 1, k + 1))
    rhs = np.zeros(k + 1)
    trace = 0.0
    for j in range(k):
        trace += abs(h[j, j])
    reg = 1e-12 * trace / max(k, 1) + 1e-300
    for j in range(k):
        for l in range(k):
            kkt[j, l] = h[j, l]
        kkt[j, j] += reg
        kkt[j, k] = 1.0
        kkt[k, j] = 1.0
        rhs[j] = -g[idx[j]]
    sol = np.linalg.solve(kkt, rhs)
    return sol[:k]


@numba.njit(cache=True)
def _face_step(a3, w, p, lab, target, x, idx, k, g, hz_e, hz_p, hmat, d_out):
    """Newton direction on the face idx[:k] (exact Hessian, else its PSD part); its slope g.d."""
    slope = 0.0
    for attempt in range(2):
        _face_hessian(a3, hz_e if attempt == 0 else hz_p, idx, k, hmat)
        d = _newton_face(hmat, g, idx, k)
        slope = 0.0
        ok = True
        for j in range(k):
            if not np.isfinite(d[j]):
                ok = False
            slope += g[idx[j]] * d[j]
        if ok and slope < 0.0:
            for j in range(k):
                d_out[j] = d[j]
            return slope
    return 0.0


@numba.njit(cache=True)
def _line_search(a3, w, p, lab, target, x, idx, k, d, slope, D, xt, z, r, q):
    """Armijo backtracking along d on the face, limited by the ratio test; updates x.

    Returns (new D, accepted). Inks that reach zero leave the face (the caller compacts).
    """
    n = x.shape[0]
    tmax = 1.0
    block = -1
    for j in range(k):
        if d[j] < 0.0:
            t = -x[idx[j]] / d[j]
            if t < tmax:
                tmax = t
                block = j
    t = tmax
    for _ in range(60):
        for i in range(n):
            xt[i] = x[i]
        for j in range(k):
            v = x[idx[j]] + t * d[j]
            xt[idx[j]] = v if v > 0.0 else 0.0
        if t == tmax and block >= 0:
            xt[idx[block]] = 0.0
        Dt = _evaluate(a3, w, p, lab, target, xt, idx, k, z, r, q)
        if Dt <= D + 1e-4 * t * slope:
            for i in range(n):
                x[i] = xt[i]
            return Dt, True
        t *= 0.5
    return _evaluate(a3, w, p, lab, target, x, idx, k, z, r, q), False


@numba.njit(cache=True)
def _compact(x, idx, k):
    kk = 0
    for j in range(k):
        if x[idx[j]] > 0.0:
            idx[kk] = idx[j]
            kk += 1
    return kk


@numba.njit(cache=True)
def _solve_one(a3, w, p, lab, target, x, tol, max_iter, D_floor):
    """Active-set Newton for one target; x (N,) is the start (a vertex or any point), updated.

    Converged at once when ``D <= D_floor`` (the target is reached to an imperceptible
    distance; without it an in-gamut target, whose optimum has D = 0, would chase a relative
    tolerance of a vanishing D until max_iter). Tolerances are relative to
    ``max(D, D_floor)``. While the Newton decrement on the current face exceeds it, take a Newton step
    on the face (ratio test: an ink reaching zero leaves it). Once the face is optimal, the ink
    outside it with the most negative reduced gradient ``g_i - x.g`` enters by a Frank-Wolfe
    step (towards its vertex, 1-D Newton length, Armijo backtracking). Converged when no
    reduced gradient is below ``-tol * D``.
    """
    s_n, _, n = a3.shape
    idx = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(n):
        if x[i] > 0.0:
            idx[k] = i
            k += 1
    z = np.empty((s_n, 3))
    r = np.empty((s_n, 3))
    q = np.empty(s_n)
    g = np.empty(n)
    gz = np.empty((s_n, 3))
    everyone = np.arange(n)
    hz_e = np.empty((s_n, 3, 3))
    hz_p = np.empty((s_n, 3, 3))
    jtr = np.empty((s_n, 3))
    hmat = np.empty((n, n))
    xt = np.empty(n)
    d = np.zeros(n)
    D = _evaluate(a3, w, p, lab, target, x, idx, k, z, r, q)
    status = 1
    it = 0
    while it < max_iter:
        if D <= D_floor:
            status = 0
            break
        it += 1
        _derivatives(a3, w, p, lab, z, r, q, gz, hz_e, hz_p, jtr)
        floor = tol * max(D, D_floor) + 1e-300
        _gradient(a3, gz, g, idx, k)
        slope = 0.0
        if k > 1:
            slope = _face_step(a3, w, p, lab, target, x, idx, k, g, hz_e, hz_p, hmat, d)
            if slope < -floor:
                D, ok = _line_search(a3, w, p, lab, target, x, idx, k, d, slope, D, xt, z, r, q)
                if ok:
                    k = _compact(x, idx, k)
                    continue
        # The face is optimal (or Newton stalled): the full gradient prices the other inks.
        _gradient(a3, gz, g, everyone, n)
        # Frank-Wolfe gap of the best ink outside the face: mu - g_i, mu = x.g.
        mu = 0.0
        for j in range(k):
            mu += x[idx[j]] * g[idx[j]]
        best = -1
        gap = 0.0
        for i in range(n):
            if x[i] == 0.0 and mu - g[i] > gap:
                gap = mu - g[i]
                best = i
        if best < 0 or gap <= floor:
            status = 0 if slope >= -floor else 2
            break
        # Frank-Wolfe step towards the vertex: d = e_best - x, 1-D Newton length.
        curv = 0.0
        for s in range(s_n):
            dz0 = a3[s, 0, best] - z[s, 0]
            dz1 = a3[s, 1, best] - z[s, 1]
            dz2 = a3[s, 2, best] - z[s, 2]
            curv += (dz0 * (hz_p[s, 0, 0] * dz0 + hz_p[s, 0, 1] * dz1 + hz_p[s, 0, 2] * dz2)
                     + dz1 * (hz_p[s, 1, 0] * dz0 + hz_p[s, 1, 1] * dz1 + hz_p[s, 1, 2] * dz2)
                     + dz2 * (hz_p[s, 2, 0] * dz0 + hz_p[s, 2, 1] * dz1 + hz_p[s, 2, 2] * dz2))
        t = 1.0 if curv <= 0.0 else min(1.0, gap / curv)
        idx[k] = best
        k_new = k + 1
        accepted = False
        Dt = D
        for _ in range(60):
            for i in range(n):
                xt[i] = (1.0 - t) * x[i]
            xt[best] = t
            Dt = _evaluate(a3, w, p, lab, target, xt, idx, k_new, z, r, q)
            if Dt <= D - 1e-4 * t * gap:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            D = _evaluate(a3, w, p, lab, target, x, idx, k, z, r, q)
            status = 2
            break
        for i in range(n):
            x[i] = xt[i]
        D = Dt
        k = _compact(x, idx, k_new)
    return D, it, status


@numba.njit(cache=True, parallel=True)
def _solve_many(a3, w, p, lab, targets, xs, tol, max_iter, D_floor, D, its, status):
    for b in numba.prange(targets.shape[0]):
        Db, ib, sb = _solve_one(a3, w, p, lab, targets[b], xs[b], tol, max_iter, D_floor)
        D[b] = Db
        its[b] = ib
        status[b] = sb


@numba.njit(cache=True, parallel=True)
def _vertex_objectives(per_inks, w, p, targets, out):
    """D of every single ink for every target, out (B, N), from the inks' perceptual images."""
    n, s_n, _ = per_inks.shape
    half = 0.5 * p
    for b in numba.prange(targets.shape[0]):
        for i in range(n):
            acc = 0.0
            for s in range(s_n):
                d0 = per_inks[i, s, 0] - targets[b, s, 0]
                d1 = per_inks[i, s, 1] - targets[b, s, 1]
                d2 = per_inks[i, s, 2] - targets[b, s, 2]
                qq = d0 * d0 + d1 * d1 + d2 * d2
                acc += w[s] * (qq * qq if half == 2.0 else qq**half)
            out[b, i] = acc


def _batched_images(inkset, metric) -> InkImages:
    return _cached("images", inkset, metric, lambda: InkImages.build(inkset, metric))


def project_batched(rho: ArrayLike, inkset, metric=None, x0: ArrayLike | None = None,
                    tol: float = 1e-8, max_iter: int = 500,
                    distance_tol: float = 1e-6) -> ProjectionResult:
    """Project many targets with the compiled active-set Newton method (see :func:`project`).

    Starts at each target's nearest single ink (smallest ``D``) unless ``x0`` is given.
    ``tol`` is relative to ``D``: the Newton decrement and the most negative reduced gradient
    must fall below ``tol * max(D, distance_tol ** p)``. A target reached to a distance of
    ``distance_tol`` (in the metric's units, e.g. CIE76 Delta E: 1e-6 is six orders of
    magnitude below a just noticeable difference) is converged.
    """
    if not (np.isfinite(distance_tol) and distance_tol >= 0):
        raise ProjectionError(f"distance_tol: {distance_tol!r} must be a finite number >= 0")
    metric, lead, flat, per = _prepare(rho, inkset, metric)
    img = _batched_images(inkset, metric)
    n = img.n_inks
    targets = np.ascontiguousarray(per)
    starts = _starts(x0, flat.shape[0], n)
    if starts is None:
        xs = _nearest_vertices(img, targets)
    else:
        xs = np.ascontiguousarray(starts, dtype=np.float64).copy()
    D = np.empty(flat.shape[0])
    its = np.empty(flat.shape[0], dtype=np.int64)
    st = np.empty(flat.shape[0], dtype=np.int64)
    D_floor = float(distance_tol) ** img.p
    _solve_many(img.a3, img.w, img.p, img.lab, targets, xs, float(tol), int(max_iter), D_floor,
                D, its, st)
    return _result(xs, D, its, st, lead, metric, "batched", img.names)


#: Projection methods by name.
PROJECTION_METHODS: dict[str, Callable[..., ProjectionResult]] = {
    "casadi": project_casadi,
    "batched": project_batched,
}


def project(rho: ArrayLike, inkset, metric=None, method: str | None = None, **options) -> ProjectionResult:
    """Project curves onto the gamut of ``inkset``: the convex ink weights nearest under ``metric``.

    Parameters
    ----------
    rho : array_like, shape (n_theta, 3) or (..., n_theta, 3)
        Target curve(s), non-negative and finite, on the metric's grid.
    inkset : InkSet
        The gamut (``.curves`` (N, n_theta, 3), ``.names``).
    metric : LinearImageMetric or str, optional
        Default: the 1/f metric (:class:`gamut.metric.OneOverFMetric`, p = 4); a string is
        looked up with :func:`gamut.metric.get_metric`.
    method : {"casadi", "batched"}, optional
        Default: ``"casadi"`` for a single curve, ``"batched"`` for a batch.
    **options
        Passed to the method (``x0``, ``tol``, ``max_iter``).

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
    if method is None:
        arr = np.asarray(rho)
        method = "casadi" if arr.ndim == 2 else "batched"
    try:
        fn = PROJECTION_METHODS[method]
    except KeyError:
        raise ProjectionError(f"unknown projection method {method!r}; known: {', '.join(PROJECTION_METHODS)}") from None
    return fn(rho, inkset, metric, **options)
