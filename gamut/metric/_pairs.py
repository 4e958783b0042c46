"""Compiled passes of the batched CIELAB pair distance (:meth:`LinearImageMetric.distance`).

The distance of B pairs is four passes over reused buffers, chunk after chunk:

1. :func:`stack_channels` writes both sides' curves channel-first into one buffer
   ``(3, 2B, n)``, mixed by a 3x3 colour matrix on the way (for a channel-shared operator the
   white-normalised XYZ matrix: it commutes with the operator, so the image is XYZ/XYZw);
2. :func:`image_rows`, the image product ``x (R, n) @ operator.T`` over each operator row's
   non-zero range only (the 1/f matrix is a staircase, a quarter zeros), single-threaded
   (per-channel operators: one call per channel, then :func:`mix_channels` in place);
3. ``np.cbrt`` in place (numpy's SIMD cube root is ~5x faster than a compiled scalar one);
4. :func:`lab_lp` reads the cube roots of both sides, applies f's linear segment where the
   cube root is below 6/29 (``f = c^3 / (3 (6/29)^2) + 4/29``, the same value as from t within
   rounding), forms CIE76 dE^2 and the weighted L_p sum per pair, without temporaries.

Why not BLAS for step 2: on the shared 2-core machine (load 8-13) threaded OpenBLAS took 59 ms
wall for one 2048-pair chunk of the 1/f metric, single-threaded OpenBLAS 9.0 ms CPU, this
kernel 6.9 ms CPU and 20 ms wall (a dense operator costs it about what single-threaded BLAS
does). Threads belong to the callers (the daemon's workers, the batched solver), not to one
product. The numpy version of steps 1-4 made about ten full-size temporaries per chunk, whose
page faults and memory passes cost as much as the product.

References
----------
.. [PR12] T. Pereira and S. Rusinkiewicz, Gamut mapping spatially varying reflectance with an
   improved BRDF similarity metric, Computer Graphics Forum 31(4), 2012, section 4, equation 1.
.. [CIE15] CIE 015:2018, Colorimetry, 4th edition, section 8.2.1 (CIELAB).
"""

from __future__ import annotations

import numba
import numpy as np

from gamut.colour import LAB_A_SCALE, LAB_B_SCALE, LAB_EPSILON, LAB_F_OFFSET, LAB_L_SCALE, LAB_SLOPE

__all__ = ["row_ranges", "stack_channels", "image_rows", "mix_channels", "lab_lp"]

# f's junction in terms of the cube root: cbrt((6/29)^3) = 6/29.
_CBRT_EPSILON = float(np.cbrt(LAB_EPSILON))


@numba.njit(cache=True)
def stack_channels(rho_a, rho_b, m, out):  # pragma: no cover - compiled
    """``out[k, i, t] = sum_c m[k, c] rho_a[i, t, c]``; rows ``B + i`` from ``rho_b``.

    rho_a, rho_b : (B, n, 3) float64; m : (3, 3) float64; out : (3, 2B, n), float64 or float32.
    """
    nb = rho_a.shape[0]
    n = rho_a.shape[1]
    for side in range(2):
        rho = rho_a if side == 0 else rho_b
        row0 = side * nb
        for i in range(nb):
            for t in range(n):
                r0 = rho[i, t, 0]
                r1 = rho[i, t, 1]
                r2 = rho[i, t, 2]
                out[0, row0 + i, t] = m[0, 0] * r0 + m[0, 1] * r1 + m[0, 2] * r2
                out[1, row0 + i, t] = m[1, 0] * r0 + m[1, 1] * r1 + m[1, 2] * r2
                out[2, row0 + i, t] = m[2, 0] * r0 + m[2, 1] * r1 + m[2, 2] * r2


def row_ranges(op: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and one-past-last non-zero column of each row of ``op`` (..., S, n); (0, 0) for zero rows.

    Returns
    -------
    lo, hi : ndarray of uint64, shape (..., S)
    """
    nz = op != 0
    n = op.shape[-1]
    any_nz = nz.any(axis=-1)
    lo = np.where(any_nz, np.argmax(nz, axis=-1), 0)
    hi = np.where(any_nz, n - np.argmax(nz[..., ::-1], axis=-1), 0)
    # unsigned: numba then knows the indices are non-negative and emits no wraparound code,
    # which would keep image_rows from vectorising (14x slower with int64 ranges)
    return lo.astype(np.uint64), hi.astype(np.uint64)


_RB = 3  # rows per block of image_rows
_SB = 4  # samples per block: 12 accumulators, each a SIMD vector over t


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def image_rows(x, op, t_lo, t_hi, zero, out):  # pragma: no cover - compiled
    """``out[r, s] = sum_{t_lo[s] <= t < t_hi[s]} x[r, t] op[s, t]``.

    x : (R, n); op : (S, n), the same dtype; t_lo, t_hi : (S,) uint64, op's non-zero columns;
    zero : 0 of that dtype (the accumulators' type); out : (R, S). Blocks of 3 rows x 4
    samples keep 12 sums in registers while t runs over the block's union of ranges.
    """
    n_rows = x.shape[0]
    s_n = op.shape[0]
    r_full = n_rows - n_rows % _RB
    s_full = s_n - s_n % _SB
    for r0 in range(0, r_full, _RB):
        for s0 in range(0, s_full, _SB):
            lo = min(min(t_lo[s0], t_lo[s0 + 1]), min(t_lo[s0 + 2], t_lo[s0 + 3]))
            hi = max(max(t_hi[s0], t_hi[s0 + 1]), max(t_hi[s0 + 2], t_hi[s0 + 3]))
            c00 = c01 = c02 = c03 = zero
            c10 = c11 = c12 = c13 = zero
            c20 = c21 = c22 = c23 = zero
            for t in range(lo, hi):
                a0 = op[s0, t]
                a1 = op[s0 + 1, t]
                a2 = op[s0 + 2, t]
                a3 = op[s0 + 3, t]
                x0 = x[r0, t]
                x1 = x[r0 + 1, t]
                x2 = x[r0 + 2, t]
                c00 += x0 * a0
                c01 += x0 * a1
                c02 += x0 * a2
                c03 += x0 * a3
                c10 += x1 * a0
                c11 += x1 * a1
                c12 += x1 * a2
                c13 += x1 * a3
                c20 += x2 * a0
                c21 += x2 * a1
                c22 += x2 * a2
                c23 += x2 * a3
            out[r0, s0] = c00
            out[r0, s0 + 1] = c01
            out[r0, s0 + 2] = c02
            out[r0, s0 + 3] = c03
            out[r0 + 1, s0] = c10
            out[r0 + 1, s0 + 1] = c11
            out[r0 + 1, s0 + 2] = c12
            out[r0 + 1, s0 + 3] = c13
            out[r0 + 2, s0] = c20
            out[r0 + 2, s0 + 1] = c21
            out[r0 + 2, s0 + 2] = c22
            out[r0 + 2, s0 + 3] = c23
    # the remainders: samples past the last full block (all rows), rows past the last full block
    for r in range(n_rows):
        s_start = s_full if r < r_full else 0
        for s in range(s_start, s_n):
            acc = zero
            for t in range(t_lo[s], t_hi[s]):
                acc += x[r, t] * op[s, t]
            out[r, s] = acc


@numba.njit(cache=True)
def mix_channels(img, m):  # pragma: no cover - compiled
    """In place: ``img[k, r, s] <- sum_c m[k, c] img[c, r, s]`` (img (3, R, S), m (3, 3) float64)."""
    for r in range(img.shape[1]):
        for s in range(img.shape[2]):
            v0 = img[0, r, s]
            v1 = img[1, r, s]
            v2 = img[2, r, s]
            img[0, r, s] = m[0, 0] * v0 + m[0, 1] * v1 + m[0, 2] * v2
            img[1, r, s] = m[1, 0] * v0 + m[1, 1] * v1 + m[1, 2] * v2
            img[2, r, s] = m[2, 0] * v0 + m[2, 1] * v1 + m[2, 2] * v2


@numba.njit(inline="always")
def _f_from_cbrt(c):  # pragma: no cover - compiled
    # CIE f given c = cbrt(t): c itself above the junction, the linear segment below it
    return c if c > _CBRT_EPSILON else c * c * c * LAB_SLOPE + LAB_F_OFFSET


@numba.njit(inline="always")
def _d2(cb, i, j, s):  # pragma: no cover - compiled
    # CIE76 dE^2 between sample s of images i and j from the cube roots of X/Xw, Y/Yw, Z/Zw
    fxa = _f_from_cbrt(np.float64(cb[0, i, s]))
    fya = _f_from_cbrt(np.float64(cb[1, i, s]))
    fza = _f_from_cbrt(np.float64(cb[2, i, s]))
    fxb = _f_from_cbrt(np.float64(cb[0, j, s]))
    fyb = _f_from_cbrt(np.float64(cb[1, j, s]))
    fzb = _f_from_cbrt(np.float64(cb[2, j, s]))
    dy = fya - fyb
    d_l = LAB_L_SCALE * dy
    d_a = LAB_A_SCALE * ((fxa - fxb) - dy)
    d_b = LAB_B_SCALE * (dy - (fza - fzb))
    return d_l * d_l + d_a * d_a + d_b * d_b


# reassoc lets the per-pair sums over samples vectorise (summation order only: ~1e-16 relative)
@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def lab_lp(cb, nb, w, p, out):  # pragma: no cover - compiled
    """``out[i] = (sum_s w_s dE_s^p)^(1/p)`` for pairs ``(i, nb + i)`` of cube roots ``cb``.

    cb : (3, 2 nb, S), cube roots of white-normalised X, Y, Z (float64 or float32; f, the
    differences and the sum are formed in float64); w : (S,) float64; p >= 1.
    """
    s_n = cb.shape[2]
    half_p = 0.5 * p
    for i in range(nb):
        j = nb + i
        acc = 0.0
        if p == 4.0:
            for s in range(s_n):
                d2 = _d2(cb, i, j, s)
                acc += w[s] * (d2 * d2)
            out[i] = np.sqrt(np.sqrt(acc))
        elif p == 2.0:
            for s in range(s_n):
                acc += w[s] * _d2(cb, i, j, s)
            out[i] = np.sqrt(acc)
        else:
            for s in range(s_n):
                acc += w[s] * _d2(cb, i, j, s) ** half_p
            out[i] = acc ** (1.0 / p)
