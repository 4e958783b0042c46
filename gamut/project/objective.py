"""The projection objective ``D(x) = d(W x, y)^p`` in the composite weights, and its derivatives.

Every metric is a linear image metric, so the images of the composites are computed once (in
the metric's last *linear* colour coordinates: white-normalised XYZ for CIELAB metrics, linear
sRGB for RGB ones, :func:`gamut.symbolic.precolour_images`), and the image of ``W x`` is
``sum_i x_i`` of them (docs/math.md, "Projection onto the gamut"). :class:`InkImages` holds
those images and evaluates ``D`` with its gradient and exact Hessian; both solvers
(:mod:`gamut.project.casadi`, :mod:`gamut.project.batched`) use it.

:class:`InkImages` is immutable after :meth:`InkImages.build`: every evaluation takes its
work buffers from the caller (:meth:`InkImages.workspace`) or allocates them, so one instance
may be shared by threads.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, section 4.4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..colour import (
    LAB_A_SCALE,
    LAB_B_SCALE,
    LAB_EPSILON,
    LAB_F_OFFSET,
    LAB_FROM_F,
    LAB_L_OFFSET,
    LAB_L_SCALE,
    LAB_OFFSET,
    LAB_SLOPE,
)
from ..reflectance import check_curves
from ..symbolic import precolour_images

__all__ = ["ProjectionError", "ProjectionResult", "InkImages", "STATUS"]


class ProjectionError(ValueError):
    """Bad input to a projection: shapes, values, or an ink set and metric that do not fit."""


#: Status codes of :attr:`ProjectionResult.status`.
STATUS = {0: "converged", 1: "iteration limit", 2: "line search stalled", 3: "solver failed"}

# CIELAB: Lab = K f(xyzn) + LAB_OFFSET, f the CIE function (elementwise); gamut.colour's
# constants, which the compiled kernels below read as compile-time constants.
_K = LAB_FROM_F
_LAB_OFFSET = LAB_OFFSET
_SLOPE = LAB_SLOPE
_F_OFFSET = LAB_F_OFFSET
_L = LAB_L_SCALE
_L0 = LAB_L_OFFSET
_A = LAB_A_SCALE
_B = LAB_B_SCALE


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
    def n_composites(self) -> int:
        return int(self.a3.shape[2])

    @property
    def n_samples(self) -> int:
        return int(self.a3.shape[0])

    def workspace(self) -> tuple:
        """Work buffers for :meth:`evaluate`: one per thread (or per solver) that evaluates."""
        s_n, n = self.n_samples, self.n_composites
        return (np.arange(n, dtype=np.int64), np.empty((s_n, 3)), np.empty((s_n, 3)), np.empty(s_n),
                np.empty((s_n, 3)), np.empty((s_n, 3, 3)), np.empty((s_n, 3, 3)), np.empty((s_n, 3)))

    def evaluate(self, x: NDArray[np.float64], target: NDArray[np.float64], order: int = 0,
                 work: tuple | None = None):
        """``D`` (order 0), ``(D, grad)`` (1) or ``(D, grad, Hessian)`` (2) at weights ``x``.

        The per-sample work runs in the compiled kernels of the batched solver, the two dense
        products (``A^T g_z`` and ``A^T (H_s A)``) in BLAS; :meth:`evaluate_numpy` is the same
        in plain numpy. ``work`` is a :meth:`workspace` owned by the calling thread (allocated
        per call when omitted): evaluations with distinct workspaces may run concurrently.
        """
        if work is None:
            work = self.workspace()
        idx, z, r, q, gz, hz_e, hz_p, jtr = work
        xs = np.ascontiguousarray(x, dtype=np.float64)
        t = np.ascontiguousarray(target, dtype=np.float64)
        D = _evaluate(self.a3, self.w, self.p, self.lab, t, xs, idx, self.n_composites, z, r, q)
        if order == 0:
            return D
        _derivatives(self.a3, self.w, self.p, self.lab, z, r, q, gz, hz_e, hz_p, jtr)
        g = gz.reshape(-1) @ self.a2
        if order == 1:
            return D, g
        return D, g, self.a2.T @ np.matmul(hz_e, self.a3).reshape(-1, self.n_composites)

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
        ha = np.matmul(hz, self.a3).reshape(-1, self.n_composites)
        return D, g, self.a2.T @ ha


# ---------------------------------------------------------------------------------------------
# inputs and results shared by the solvers


def check_targets(rho: ArrayLike, n_theta: int) -> NDArray[np.float64]:
    """``rho`` checked as curves (..., n_theta, 3); :class:`ProjectionError` naming the fault."""
    try:
        return check_curves(rho, name="rho", n_theta=n_theta)
    except ValueError as exc:
        raise ProjectionError(str(exc)) from None


def nearest_vertices(img: InkImages, per: NDArray[np.float64]) -> NDArray[np.float64]:
    """One-hot weights (B, N) of each target's nearest single ink (smallest D)."""
    targets = np.ascontiguousarray(per)
    if targets.shape[0] < 64:
        # A parallel region costs more than this whole computation for a few targets.
        d2 = np.sum((img.per[None] - targets[:, None]) ** 2, axis=-1)  # (B, N, S)
        vert = d2 ** (0.5 * img.p) @ img.w
    else:
        vert = np.empty((targets.shape[0], img.n_composites))
        _vertex_objectives(img.per, img.w, img.p, targets, vert)
    out = np.zeros_like(vert)
    out[np.arange(vert.shape[0]), np.argmin(vert, axis=1)] = 1.0
    return out


def check_starts(x0, batch: int, n: int) -> NDArray[np.float64] | None:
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


def make_result(xs, D, its, st, lead, metric, method, names) -> ProjectionResult:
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
# compiled kernels of the objective (shared with the batched solver)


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
            r[s, 0] = _L * fy - _L0 - target[s, 0]
            r[s, 1] = _A * (fx - fy) - target[s, 1]
            r[s, 2] = _B * (fy - fz) - target[s, 2]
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

    The gradient in the weights is ``g_i = sum_{s,c} gz[s, c] a3[s, c, i]`` (:func:`gamut.project.batched._gradient`),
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
            ktr0 = _A * r[s, 1]
            ktr1 = _L * r[s, 0] - _A * r[s, 1] + _B * r[s, 2]
            ktr2 = -_B * r[s, 2]
            jtr[s, 0] = ktr0 * f1[0]
            jtr[s, 1] = ktr1 * f1[1]
            jtr[s, 2] = ktr2 * f1[2]
            # J^T J with J = K diag(f1): (K^T K)_ab f1_a f1_b
            ktk00 = _A * _A
            ktk01 = -_A * _A
            ktk11 = _L * _L + _A * _A + _B * _B
            ktk12 = -_B * _B
            ktk22 = _B * _B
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
