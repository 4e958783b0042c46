"""Numba inner loops of vector error diffusion, and the diffusion coefficient tables.

Error diffusion over composites: at each dot, the composite with the largest
(weight + accumulated error) is printed, and the vector error (weight + error - one-hot) is
passed to unprocessed neighbours. The kernels here do one band of rows with a serpentine
(boustrophedon) scan and keep only two rows of error (the incoming row and the one being
built), so a page streams with bounded memory.

Instead of scattering each dot's error into three cells of the next row (three
read-modify-writes of N values), the errors of the last three dots are kept in a ring and the
next-row cell behind the scan, which has then received everything it will get, is written once:
cell x-1 = (dr*E[x-2] + d*E[x-1]) + dl*E[x]. The additions happen in exactly the order a plain
scatter implementation does them, so results are bit-identical to it (no fast-math on the
arithmetic; only the exact max reduction of the argmax is vectorised with fast-math). State is
float32 with the composite axis zero-padded to a multiple of ``PAD`` so the loops vectorise.

References
----------
Floyd, R. W. and Steinberg, L. (1976). An adaptive algorithm for spatial greyscale.
Proceedings of the Society for Information Display 17(2), 75-77.
Ostromoukhov, V. (2001). A simple and efficient error-diffusion algorithm. SIGGRAPH 2001,
567-572 (the variable-coefficient table below is the paper's, levels 0-127; 128-255 mirror).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .validate import diagnose_pixel

__all__ = ["FLOYD_STEINBERG", "OSTROMOUKHOV", "LEVELS", "PAD", "coefficient_table", "padded",
           "prepare_band", "diffuse_rows"]

#: Number of input levels indexing a variable-coefficient table.
LEVELS = 256

#: Floyd-Steinberg weights (right, down-left, down, down-right) / 16, relative to the scan.
FLOYD_STEINBERG = ((7, 3, 5, 1, 16),)

#: Ostromoukhov (2001), table of (right, down-left, down, sum) for input levels 0-127.
OSTROMOUKHOV = (
    (13, 0, 5, 18), (13, 0, 5, 18), (21, 0, 10, 31), (7, 0, 4, 11),  # 0-3
    (8, 0, 5, 13), (47, 3, 28, 78), (23, 3, 13, 39), (15, 3, 8, 26),  # 4-7
    (22, 6, 11, 39), (43, 15, 20, 78), (7, 3, 3, 13), (501, 224, 211, 936),  # 8-11
    (249, 116, 103, 468), (165, 80, 67, 312), (123, 62, 49, 234), (489, 256, 191, 936),  # 12-15
    (81, 44, 31, 156), (483, 272, 181, 936), (60, 35, 22, 117), (53, 32, 19, 104),  # 16-19
    (237, 148, 83, 468), (471, 304, 161, 936), (3, 2, 1, 6), (459, 304, 161, 924),  # 20-23
    (38, 25, 14, 77), (453, 296, 175, 924), (225, 146, 91, 462), (149, 96, 63, 308),  # 24-27
    (111, 71, 49, 231), (63, 40, 29, 132), (73, 46, 35, 154), (435, 272, 217, 924),  # 28-31
    (108, 67, 56, 231), (13, 8, 7, 28), (213, 130, 119, 462), (423, 256, 245, 924),  # 32-35
    (5, 3, 3, 11), (281, 173, 162, 616), (141, 89, 78, 308), (283, 183, 150, 616),  # 36-39
    (71, 47, 36, 154), (285, 193, 138, 616), (13, 9, 6, 28), (41, 29, 18, 88),  # 40-43
    (36, 26, 15, 77), (289, 213, 114, 616), (145, 109, 54, 308), (291, 223, 102, 616),  # 44-47
    (73, 57, 24, 154), (293, 233, 90, 616), (21, 17, 6, 44), (295, 243, 78, 616),  # 48-51
    (37, 31, 9, 77), (27, 23, 6, 56), (149, 129, 30, 308), (299, 263, 54, 616),  # 52-55
    (75, 67, 12, 154), (43, 39, 6, 88), (151, 139, 18, 308), (303, 283, 30, 616),  # 56-59
    (38, 36, 3, 77), (305, 293, 18, 616), (153, 149, 6, 308), (307, 303, 6, 616),  # 60-63
    (1, 1, 0, 2), (101, 105, 2, 208), (49, 53, 2, 104), (95, 107, 6, 208),  # 64-67
    (23, 27, 2, 52), (89, 109, 10, 208), (43, 55, 6, 104), (83, 111, 14, 208),  # 68-71
    (5, 7, 1, 13), (172, 181, 37, 390), (97, 76, 22, 195), (72, 41, 17, 130),  # 72-75
    (119, 47, 29, 195), (4, 1, 1, 6), (4, 1, 1, 6), (4, 1, 1, 6),  # 76-79
    (4, 1, 1, 6), (4, 1, 1, 6), (4, 1, 1, 6), (4, 1, 1, 6),  # 80-83
    (4, 1, 1, 6), (4, 1, 1, 6), (65, 18, 17, 100), (95, 29, 26, 150),  # 84-87
    (185, 62, 53, 300), (30, 11, 9, 50), (35, 14, 11, 60), (85, 37, 28, 150),  # 88-91
    (55, 26, 19, 100), (80, 41, 29, 150), (155, 86, 59, 300), (5, 3, 2, 10),  # 92-95
    (5, 3, 2, 10), (5, 3, 2, 10), (5, 3, 2, 10), (5, 3, 2, 10),  # 96-99
    (5, 3, 2, 10), (5, 3, 2, 10), (5, 3, 2, 10), (5, 3, 2, 10),  # 100-103
    (5, 3, 2, 10), (5, 3, 2, 10), (5, 3, 2, 10), (5, 3, 2, 10),  # 104-107
    (305, 176, 119, 600), (155, 86, 59, 300), (105, 56, 39, 200), (80, 41, 29, 150),  # 108-111
    (65, 32, 23, 120), (55, 26, 19, 100), (335, 152, 113, 600), (85, 37, 28, 150),  # 112-115
    (115, 48, 37, 200), (35, 14, 11, 60), (355, 136, 109, 600), (30, 11, 9, 50),  # 116-119
    (365, 128, 107, 600), (185, 62, 53, 300), (25, 8, 7, 40), (95, 29, 26, 150),  # 120-123
    (385, 112, 103, 600), (65, 18, 17, 100), (395, 104, 101, 600), (4, 1, 1, 6),  # 124-127
)


def coefficient_table(name: str) -> np.ndarray:
    """Coefficients (right, down-left, down, down-right) per level, shape (256, 4), float32.

    Each row sums to 1 (to float32 rounding) so no error is lost inside the page.
    """
    table = np.zeros((LEVELS, 4))
    if name == "floyd-steinberg":
        r, dl, d, dr, s = FLOYD_STEINBERG[0]
        table[:] = np.array([r, dl, d, dr]) / s
    elif name == "ostromoukhov":
        half = np.array(OSTROMOUKHOV, dtype=np.float64)
        rows = np.zeros((128, 4))
        rows[:, :3] = half[:, :3] / half[:, 3:4]
        table[:128] = rows
        table[128:] = rows[::-1]
    else:
        raise ValueError(f"no coefficient table named {name!r}")
    return table.astype(np.float32)


#: Composite axis padded to a multiple of this (zeros), so the per-dot loops over composites
#: vectorise without scalar remainders (57 composites -> 64 lanes).
PAD = 8


def padded(n_inks: int) -> int:
    """Length of the padded composite axis for ``n_inks`` composites."""
    return -(-n_inks // PAD) * PAD


@njit(cache=True, nogil=True, fastmath={"reassoc", "nsz", "contract"})
def prepare_band(weights, out, tol):  # pragma: no cover - compiled
    """Copy weights (h, W, N) into float32 ``out`` (h, W, P >= N, zero padded), checking them.

    Returns ``validate.first_invalid``'s tuple: code 0 when every pixel is finite, >= -tol and
    sums to 1 within tol, else the first offending pixel (row-major). Fusing the check into the
    copy reads the weights once.
    """
    h, width, n = weights.shape
    p = out.shape[2]
    for y in range(h):
        for x in range(width):
            s = 0.0
            neg = False
            for i in range(n):
                v = weights[y, x, i]
                out[y, x, i] = v
                s += v
                neg |= v < -tol
            for i in range(n, p):
                out[y, x, i] = 0.0
            if neg or not abs(s - 1.0) <= tol:
                return diagnose_pixel(weights[y, x], tol, y, x)
    return 0, -1, -1, -1, 0.0


@njit(cache=True, nogil=True)
def _max_padded(v, lanes):  # pragma: no cover - compiled
    """Largest entry of ``v`` (length a multiple of ``PAD``), using 8 independent lanes.

    max is exact in any order, so splitting the chain changes nothing but speed: it breaks
    the serial dependency that a plain loop has (numba's LLVM does not vectorise float max
    reductions).
    """
    for lane in range(8):
        lanes[lane] = v[lane]
    for b in range(8, v.shape[0], 8):
        for lane in range(8):
            lanes[lane] = max(lanes[lane], v[b + lane])
    m = lanes[0]
    for lane in range(1, 8):
        m = max(m, lanes[lane])
    return m


@njit(cache=True, nogil=True)
def diffuse_rows(weights, carry, scratch, out, first_row, coefs, variable, n):  # pragma: no cover
    """Diffuse one band; return True if the outgoing error ended in ``scratch``.

    Parameters
    ----------
    weights : float32 (h, W, P), C-contiguous
        Weights with the composite axis zero-padded to P >= n (see ``prepare_band``).
    carry : float32 (W, P)
        Error arriving at the band's first row from the row above (zeros on a fresh page).
    scratch : float32 (W, P)
        Second row buffer; receives the error for the row below.
    out : uint8/uint16 (h, W)
        Receives the chosen composite per dot.
    first_row : int
        Page row of ``weights[0]``: even rows scan left to right, odd rows right to left.
    coefs : float32 (256, 4)
        (right, down-left, down, down-right) per level, relative to the scan direction.
    variable : bool
        Pick the row of ``coefs`` by the level round(255 * max_i weight_i) (Ostromoukhov);
        otherwise always row 0.
    n : int
        Number of real composites (the argmax runs over these).
    """
    h, width, p = weights.shape
    zero = np.float32(0.0)
    one = np.float32(1.0)
    # Errors of the current dot and the two before it, in a ring (slot t % 3).
    ring = np.zeros((3, p), dtype=np.float32)
    lanes = np.empty(8, dtype=np.float32)
    cin = carry
    nxt = scratch
    swapped = False
    for r in range(h):
        if (first_row + r) % 2 == 0:
            x = 0
            step = 1
        else:
            x = width - 1
            step = -1
        ring[:] = zero
        # Coefficients of the previous dot (right, down, down-right) and down-right of the one
        # before; zero before the row start, so the first dots add exact zeros.
        r1 = zero
        d1 = zero
        dr1 = zero
        dr2 = zero
        for t in range(width):
            cur = ring[t % 3]
            prev = ring[(t + 2) % 3]
            prev2 = ring[(t + 1) % 3]
            row = 0
            if variable:
                row = int(_max_padded(weights[r, x], lanes) * np.float32(LEVELS - 1) + np.float32(0.5))
                if row > LEVELS - 1:
                    row = LEVELS - 1
            cr = coefs[row, 0]
            cdl = coefs[row, 1]
            cd = coefs[row, 2]
            cdr = coefs[row, 3]
            for i in range(p):
                cur[i] = weights[r, x, i] + (cin[x, i] + r1 * prev[i])
            m = _max_padded(cur, lanes)
            k = -1
            for i in range(n):
                if cur[i] == m:
                    k = i
                    break
            if k < 0:  # only if every real composite is below the zero padding
                k = 0
                for i in range(1, n):
                    if cur[i] > cur[k]:
                        k = i
            out[r, x] = k
            cur[k] -= one
            # cur is now this dot's error E; the next-row cell behind is complete:
            # down-right of two dots back, down of the previous dot, down-left of this one.
            if t > 0:
                xb = x - step
                for i in range(p):
                    nxt[xb, i] = (dr2 * prev2[i] + d1 * prev[i]) + cdl * cur[i]
            r1 = cr
            dr2 = dr1
            d1 = cd
            dr1 = cdr
            x += step
        # The last cell of the row below: down-right of the previous dot, down of the last.
        x -= step
        last = ring[(width - 1) % 3]
        before = ring[(width + 1) % 3]
        for i in range(p):
            nxt[x, i] = dr2 * before[i] + d1 * last[i]
        cin, nxt = nxt, cin
        swapped = not swapped
    return swapped
