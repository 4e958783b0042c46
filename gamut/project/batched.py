"""The batched solver: an active-set Newton method, compiled with numba, over many problems.

Independent problems (a document's pixels or clusters) are solved in parallel: start at the
nearest single composite, Newton steps on the current face of the simplex (exact Hessian,
falling back to its positive semi-definite part when that is not a descent direction), ratio
test to leave the face, and a Frank-Wolfe step to enter the composite with the most negative
reduced gradient once the face is optimal. Supports stay small (a handful of composites), so
an iteration costs ``O(S N + S k^2)`` instead of ``O(S N^2)``.

Every call allocates its own buffers: :func:`solve_batched` may run in several threads on
one :class:`~gamut.project.objective.InkImages`.

References
----------
.. [NW06] J. Nocedal, S. J. Wright, "Numerical Optimization", 2nd ed., Springer 2006,
   chapter 16 (active-set methods) and 3 (line search).
.. [GVL13] G. H. Golub, C. F. Van Loan, "Matrix Computations", 4th ed., Johns Hopkins
   University Press 2013, section 3.4 (Gaussian elimination with partial pivoting).
.. [Jag13] M. Jaggi, "Revisiting Frank-Wolfe: Projection-Free Sparse Convex Optimization",
   ICML 2013.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from .objective import InkImages, _derivatives, _evaluate

__all__ = ["solve_batched"]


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
def _solve_small(m, v):
    """Solve m y = v in place (m, v destroyed; y left in v) by LU with partial pivoting.

    The systems are tiny (a face of a handful of inks plus one multiplier), where a loop
    beats a LAPACK call, and ``np.linalg.solve`` alone costs several seconds of numba
    compilation. A zero pivot (a singular system) leaves non-finite entries in v, which the
    caller rejects, instead of raising. Partial pivoting as in LAPACK's ``gesv``
    ([GVL13]_, algorithm 3.4.1).
    """
    n = v.shape[0]
    for c in range(n):
        piv = c
        big = abs(m[c, c])
        for i in range(c + 1, n):
            if abs(m[i, c]) > big:
                big = abs(m[i, c])
                piv = i
        if piv != c:
            for j in range(c, n):
                tmp = m[c, j]
                m[c, j] = m[piv, j]
                m[piv, j] = tmp
            tmp = v[c]
            v[c] = v[piv]
            v[piv] = tmp
        for i in range(c + 1, n):
            f = m[i, c] / m[c, c]
            if f != 0.0:
                for j in range(c + 1, n):
                    m[i, j] -= f * m[c, j]
                v[i] -= f * v[c]
    for c in range(n - 1, -1, -1):
        acc = v[c]
        for j in range(c + 1, n):
            acc -= m[c, j] * v[j]
        v[c] = acc / m[c, c]


@numba.njit(cache=True)
def _newton_face(h, g, idx, k):
    """Step d (k,) minimising g.d + d.H.d / 2 subject to sum d = 0 (non-finite if singular)."""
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
    _solve_small(kkt, rhs)
    return rhs[:k]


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
    # Not ``k = 0``: numba would type the first calls with k as the literal 0 and compile
    # every helper twice (once for Literal[int](0), once for int64).
    k = np.int64(0)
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


def solve_batched(images: InkImages, targets: NDArray[np.float64], xs: NDArray[np.float64], tol: float,
                  max_iter: int, D_floor: float) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """Solve every target (B, S, 3) from the starts ``xs`` (B, N), updated in place.

    Returns ``D`` (B,), iterations (B,) and :data:`~gamut.project.objective.STATUS` codes (B,).
    """
    b = targets.shape[0]
    D = np.empty(b)
    its = np.empty(b, dtype=np.int64)
    st = np.empty(b, dtype=np.int64)
    _solve_many(images.a3, images.w, images.p, images.lab, np.ascontiguousarray(targets), xs, float(tol),
                int(max_iter), float(D_floor), D, its, st)
    return D, its, st
