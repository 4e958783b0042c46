"""Numba inner loops of vector error diffusion, and the diffusion coefficient tables.

Error diffusion over composites: at each dot, the composite with the largest
(weight + accumulated error) is printed, and the vector error (weight + error - one-hot) is
passed to unprocessed neighbours. The kernels here do one band of rows with a serpentine
(boustrophedon) scan and keep only two rows of error (the incoming row and the one being
built), so a page streams with bounded memory.

Instead of scattering each dot's error into three cells of the next row (three
read-modify-writes of N values), the errors of the last dots are kept in a ring and the
next-row cell two dots behind the scan, which has then received everything it will get, is
written once: cell x-2 = (dr*E[x-3] + d*E[x-2]) + dl*E[x-1]. The additions happen in exactly
the order a plain scatter implementation does them, so results are bit-identical to it (no
fast-math on the arithmetic). The error state is float32; weights are converted as they are read, after a
vectorised check of each row.

References
----------
.. [FS76] R. W. Floyd, L. Steinberg, "An adaptive algorithm for spatial greyscale",
   Proceedings of the Society for Information Display 17(2), 75-77, 1976.
.. [Ost01] V. Ostromoukhov, "A simple and efficient error-diffusion algorithm", SIGGRAPH 2001,
   567-572 (the variable-coefficient table below is the paper's, levels 0-127; 128-255 mirror).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["FLOYD_STEINBERG", "OSTROMOUKHOV", "ZHOU_FANG_KEYS", "ZHOU_FANG_STRENGTH", "LEVELS",
           "INVALID", "coefficient_table", "modulation_table", "uniform", "check_row",
           "diffuse_rows"]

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


#: Zhou and Fang (2003), key levels of their optimised variable coefficients
#: (level, right, down-left, down); levels between keys are interpolated linearly after
#: normalising each key, 128-255 mirror 127-0.
ZHOU_FANG_KEYS = (
    (0, 13, 0, 5), (1, 1300249, 0, 499250), (2, 214114, 287, 99357), (3, 351854, 0, 199965),
    (4, 801100, 0, 490999), (10, 704075, 297466, 303694), (22, 46613, 31917, 21469),
    (32, 47482, 30617, 21900), (44, 43024, 42131, 14826), (64, 36411, 43219, 20369),
    (72, 38477, 53843, 7678), (77, 40503, 51547, 7948), (85, 35865, 34108, 30026),
    (95, 34117, 36899, 28983), (102, 35132, 36059, 28807), (107, 16477, 18810, 14712),
    (112, 33360, 37954, 28685), (127, 35269, 36066, 28664),
)

#: Zhou and Fang (2003), threshold-modulation strength at key levels (level, strength),
#: read off the authors' interpolated table; linear in between, 128-255 mirror 127-0.
ZHOU_FANG_STRENGTH = ((0, 0.0), (64, 0.50), (80, 1.00), (85, 1.00), (95, 0.17), (102, 0.50),
                      (107, 0.70), (112, 0.79), (127, 1.00))


def _mirrored(half: np.ndarray) -> np.ndarray:
    return np.concatenate([half, half[::-1]])


def modulation_table(name: str) -> np.ndarray:
    """Per-composite modulation amplitude a per level, shape (256,), float32 (zeros: none).

    Zhou and Fang jitter the binary threshold over [1/2, 1/2 + s/2) in intensity, i.e. the
    comparison v_0 - v_1 against an offset spread over a width s. With a bonus in [0, a) on
    each of two candidates the offset spreads over (-a, a); a = s / 2 gives the same width.
    """
    if name == "zhou-fang":
        keys = np.array(ZHOU_FANG_STRENGTH)
        half = np.interp(np.arange(128), keys[:, 0], keys[:, 1]) / 2
        return _mirrored(half).astype(np.float32)
    if name in ("floyd-steinberg", "ostromoukhov"):
        return np.zeros(LEVELS, dtype=np.float32)
    raise ValueError(f"no modulation table named {name!r}")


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
        table[:] = _mirrored(rows)
    elif name == "zhou-fang":
        keys = np.array(ZHOU_FANG_KEYS, dtype=np.float64)
        shares = keys[:, 1:] / keys[:, 1:].sum(axis=1, keepdims=True)
        rows = np.zeros((128, 4))
        for j in range(3):
            rows[:, j] = np.interp(np.arange(128), keys[:, 0], shares[:, j])
        table[:] = _mirrored(rows)
    else:
        raise ValueError(f"no coefficient table named {name!r}")
    return table.astype(np.float32)


@njit(cache=True, nogil=True, fastmath={"reassoc", "nsz", "contract"})
def check_row(weights, r, tol, largest, lanes):  # pragma: no cover - compiled
    """Check row ``r`` of ``weights`` (h, W, N); store each pixel's largest weight.

    Returns the first column whose weights do not sum to 1 within ``tol`` or have one below
    ``-tol``, or -1. The sum is reassociated (vectorised): NaN and infinities make it
    non-finite, so they fail without a test per weight. Done once per row, before the row is
    diffused, so the per-dot loop carries no check.
    """
    width = weights.shape[1]
    n = weights.shape[2]
    for x in range(width):
        s = 0.0
        negative = 0
        for i in range(n):
            v = weights[r, x, i]
            s += v
            negative += v < -tol
        if negative or not abs(s - 1.0) <= tol:
            return x
        largest[x] = _max_of_pixel(weights, r, x, lanes)
    return -1


@njit(cache=True, nogil=True, inline="always")
def _max_of_pixel(a, r, x, lanes):  # pragma: no cover - compiled
    # Exact max (in any order) of a[r, x, :] as float32, over 8 independent lanes: numba's
    # LLVM does not vectorise float max reductions, and one serial chain of 57 dependent
    # max operations costs more than the rest of a dot.
    n = a.shape[2]
    whole = n - n % 8
    if whole:
        for lane in range(8):
            lanes[lane] = a[r, x, lane]
        for b in range(8, whole, 8):
            for lane in range(8):
                lanes[lane] = max(lanes[lane], np.float32(a[r, x, b + lane]))
        m = max(max(max(lanes[0], lanes[1]), max(lanes[2], lanes[3])),
                max(max(lanes[4], lanes[5]), max(lanes[6], lanes[7])))
    else:
        m = np.float32(a[r, x, 0])
    for i in range(whole, n):
        m = max(m, np.float32(a[r, x, i]))
    return m


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_ROW = np.uint64(0xD6E8FEB86659FD93)
_COLUMN = np.uint64(0xA0761D6478BD642F)
_INK = np.uint64(0xE7037ED1A0B428DB)


@njit(cache=True, nogil=True, inline="always")
def uniform(seed, row, column, ink):  # pragma: no cover - compiled
    """Deterministic uniform float32 in [0, 1) for one (page row, column, ink): splitmix64
    (Steele et al. 2014) of the mixed coordinates, top 24 bits. Counter-based, so a page
    gives the same numbers whatever its band split."""
    z = (np.uint64(seed) + _GOLDEN + np.uint64(row) * _ROW + np.uint64(column) * _COLUMN
         + np.uint64(ink) * _INK)
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    z = z ^ (z >> np.uint64(31))
    return np.float32(z >> np.uint64(40)) * np.float32(1.0 / 16777216.0)


#: Returned by ``diffuse_rows`` when a pixel fails the weight check.
INVALID = -1


@njit(cache=True, nogil=True)
def diffuse_rows(weights, carry, scratch, out, first_row, coefs, variable, tol, where,
                 strength, seed):  # pragma: no cover
    """Diffuse one band; return 1 if the outgoing error ended in ``scratch``, 0 if in
    ``carry``, or ``INVALID`` (buffers then undefined) if a row holds a non-convex pixel,
    whose (row, column) in the band is then stored in ``where``. Rows are checked in order
    and each from column 0, so that is the first bad pixel in row-major order.

    Parameters
    ----------
    weights : float32 or float64 (h, W, N), C-contiguous
        Weights; converted to float32 as they are read.
    carry : float32 (W, N)
        Error arriving at the band's first row from the row above (zeros on a fresh page).
    scratch : float32 (W, N)
        Second row buffer.
    out : uint8/uint16 (h, W)
        Receives the chosen composite per dot.
    first_row : int
        Page row of ``weights[0]``: even rows scan left to right, odd rows right to left.
    coefs : float32 (256, 4)
        (right, down-left, down, down-right) per level, relative to the scan direction.
    variable : bool
        Pick the row of ``coefs`` by the level round(255 * max_i weight_i) (Ostromoukhov);
        otherwise always row 0.
    tol : float
        A pixel whose weights sum to 1 +- tol with none below -tol passes the check.
    where : int64 (2,)
        Receives the bad pixel's position.
    strength : float32 (256,)
        Threshold-modulation amplitude a per level (all zero: none). With a > 0 the printed
        composite is argmax_i (v_i + a u_i), u_i = ``uniform(seed, row, column, i)``; only
        composites with v_i > max v - a can win, so only those draw a number.
    seed : int
        Seed of the modulation.

    Notes
    -----
    No array views are taken per dot (each would cost two atomic reference-count updates) and
    no function is called per dot; all arrays are indexed in place.
    """
    h, width, n = weights.shape
    zero = np.float32(0.0)
    one = np.float32(1.0)
    # Errors of the current dot and the three before it, in a ring (slot t % 4).
    ring = np.zeros((4, n), dtype=np.float32)
    lanes = np.empty(8, dtype=np.float32)
    largest = np.empty(width, dtype=np.float32)
    whole = n - n % 8
    swapped = 0
    for r in range(h):
        cin = carry if swapped == 0 else scratch
        nxt = scratch if swapped == 0 else carry
        bad = check_row(weights, r, tol, largest, lanes)
        if bad >= 0:
            where[0] = r
            where[1] = bad
            return INVALID
        if (first_row + r) % 2 == 0:
            x = 0
            step = 1
        else:
            x = width - 1
            step = -1
        for slot in range(4):
            for i in range(n):
                ring[slot, i] = zero
        # Coefficients of earlier dots of this row (the digit is how many dots back); zero
        # before the row start, so the first dots add exact zeros.
        r1 = zero
        dl1 = zero
        d1 = zero
        d2 = zero
        dr1 = zero
        dr2 = zero
        dr3 = zero
        for t in range(width):
            row = 0
            if variable:
                row = int(largest[x] * np.float32(LEVELS - 1) + np.float32(0.5))
                if row > LEVELS - 1:
                    row = LEVELS - 1
            s0 = t % 4
            s1 = (t + 3) % 4
            s2 = (t + 2) % 4
            s3 = (t + 1) % 4
            if t >= 2:
                # The next-row cell two dots back is complete (down-right of three dots back,
                # down of two back, down-left of the last one): write it once.
                xb = x - 2 * step
                for i in range(n):
                    nxt[xb, i] = (dr3 * ring[s3, i] + d2 * ring[s2, i]) + dl1 * ring[s1, i]
            for i in range(n):
                ring[s0, i] = np.float32(weights[r, x, i]) + (cin[x, i] + r1 * ring[s1, i])
            # argmax: exact 8-lane max, then the first index holding it (ties: lowest).
            if whole:
                for lane in range(8):
                    lanes[lane] = ring[s0, lane]
                for b in range(8, whole, 8):
                    for lane in range(8):
                        lanes[lane] = max(lanes[lane], ring[s0, b + lane])
                m = max(max(max(lanes[0], lanes[1]), max(lanes[2], lanes[3])),
                        max(max(lanes[4], lanes[5]), max(lanes[6], lanes[7])))
            else:
                m = ring[s0, 0]
            for i in range(whole, n):
                m = max(m, ring[s0, i])
            k = 0
            for i in range(n):
                if ring[s0, i] == m:
                    k = i
                    break
            amplitude = strength[row]
            if amplitude > zero:
                # Threshold modulation (Zhou and Fang 2003), for vectors: random bonuses in
                # [0, s) per candidate; below max - s none can catch up with the maximum.
                floor = m - amplitude
                top = k
                best = m + amplitude * uniform(seed, first_row + r, x, top)
                for i in range(n):
                    if i != top and ring[s0, i] > floor:
                        value = ring[s0, i] + amplitude * uniform(seed, first_row + r, x, i)
                        if value > best or (value == best and i < k):
                            best = value
                            k = i
            out[r, x] = k
            ring[s0, k] -= one  # slot s0 now holds this dot's error E
            r1 = coefs[row, 0]
            dl1 = coefs[row, 1]
            d2 = d1
            d1 = coefs[row, 2]
            dr3 = dr2
            dr2 = dr1
            dr1 = coefs[row, 3]
            x += step
        # The last two cells of the row below.
        x -= step
        last = (width - 1) % 4
        before = (width + 2) % 4
        before2 = (width + 1) % 4
        if width >= 2:
            xb = x - step
            for i in range(n):
                nxt[xb, i] = (dr3 * ring[before2, i] + d2 * ring[before, i]) + dl1 * ring[last, i]
        for i in range(n):
            nxt[x, i] = dr2 * ring[before, i] + d1 * ring[last, i]
        swapped = 1 - swapped
    return swapped
