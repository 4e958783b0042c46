"""Vector error diffusion: exactness against a plain-Python reference, streaming, coverage."""

from __future__ import annotations

import numpy as np
import pytest

import halftone
from halftone import DIFFUSION_METHODS, Diffuser, diffuse
from halftone.diffuse import index_dtype

METHODS = sorted(DIFFUSION_METHODS)


MASK = (1 << 64) - 1


def reference_uniform(seed: int, row: int, column: int, ink: int) -> np.float32:
    """splitmix64 of the mixed coordinates with Python integers, top 24 bits."""
    z = (seed + 0x9E3779B97F4A7C15 + row * 0xD6E8FEB86659FD93 + column * 0xA0761D6478BD642F
         + ink * 0xE7037ED1A0B428DB) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    z ^= z >> 31
    return np.float32(z >> 40) * np.float32(2.0 ** -24)


def reference_diffuse(weights: np.ndarray, method: str, seed: int = 0) -> np.ndarray:
    """Textbook scatter implementation in plain Python on float32 scalars (no numba, no
    vectorisation): serpentine scan, argmax of weight + error (+ s u_i with threshold
    modulation; first on ties, over all composites), the error (value - one-hot) pushed to
    right, down-left, down, down-right of the scan direction."""
    spec = DIFFUSION_METHODS[method]
    table = [[np.float32(c) for c in row] for row in spec.coefficients]
    strength = [np.float32(s) for s in spec.modulation]
    f32 = np.float32
    w32 = np.asarray(weights, dtype=np.float32)
    h, w, n = w32.shape
    out = np.zeros((h, w), dtype=np.int64)
    cur = [[f32(0.0)] * n for _ in range(w)]
    for y in range(h):
        nxt = [[f32(0.0)] * n for _ in range(w)]
        step = 1 if y % 2 == 0 else -1
        xs = range(w) if step == 1 else range(w - 1, -1, -1)
        for x in xs:
            row = 0
            if spec.variable:
                row = min(255, int(max(w32[y, x]) * f32(255.0) + f32(0.5)))
            r, dl, d, dr = table[row]
            v = [w32[y, x, i] + cur[x][i] for i in range(n)]
            s = strength[row]
            score = v if s == 0 else [v[i] + s * reference_uniform(seed, y, x, i) for i in range(n)]
            k = 0
            for i in range(1, n):
                if score[i] > score[k]:
                    k = i
            out[y, x] = k
            e = list(v)
            e[k] = v[k] - f32(1.0)
            for i in range(n):
                if 0 <= x + step < w:
                    cur[x + step][i] = cur[x + step][i] + r * e[i]
                if 0 <= x - step < w:
                    nxt[x - step][i] = nxt[x - step][i] + dl * e[i]
                nxt[x][i] = nxt[x][i] + d * e[i]
                if 0 <= x + step < w:
                    nxt[x + step][i] = nxt[x + step][i] + dr * e[i]
        cur = nxt
    return out


def random_weights(rng: np.random.Generator, shape: tuple[int, int], n: int,
                   sparse: bool = False) -> np.ndarray:
    w = rng.dirichlet(np.full(n, 0.3 if sparse else 1.0), size=shape)
    return w


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed,shape,n", [(0, (7, 9, 3), 3), (1, (6, 11, 8), 8),
                                          (2, (5, 4, 13), 13), (3, (4, 1, 5), 5),
                                          (4, (1, 6, 2), 2), (5, (5, 6, 1), 1)])
def test_numba_equals_plain_python_reference(method, seed, shape, n):
    rng = np.random.default_rng(seed)
    w = random_weights(rng, shape[:2], n, sparse=seed % 2 == 1)
    np.testing.assert_array_equal(diffuse(w, method, seed=seed), reference_diffuse(w, method, seed))


@pytest.mark.parametrize("method", METHODS)
def test_ties_and_exact_fractions_match_reference(method):
    # Uniform weights: every composite ties at the first dot, so tie-breaking is exercised.
    w = np.full((6, 8, 4), 0.25)
    w[3, 2] = [0.5, 0.5, 0.0, 0.0]
    np.testing.assert_array_equal(diffuse(w, method), reference_diffuse(w, method))


@pytest.mark.parametrize("method", METHODS)
def test_band_streaming_equals_whole_page(method):
    rng = np.random.default_rng(7)
    w = random_weights(rng, (37, 23), 6)
    whole = diffuse(w, method, band_rows=1000)
    for bands in ([1] * 37, [5, 1, 8, 3, 20], [2, 0, 35]):
        d = Diffuser(6, 23, method)
        parts, y = [], 0
        for b in bands:
            parts.append(d.process(w[y:y + b]))
            y += b
        np.testing.assert_array_equal(np.concatenate(parts), whole)
        assert d.row == 37


@pytest.mark.parametrize("method", METHODS)
def test_deterministic_and_float32_input_same_as_float64(method):
    rng = np.random.default_rng(8)
    w = random_weights(rng, (20, 30), 5)
    a = diffuse(w, method)
    np.testing.assert_array_equal(a, diffuse(w.copy(), method))
    np.testing.assert_array_equal(a, diffuse(w.astype(np.float32), method))


def test_modulation_seed_changes_the_pattern_not_the_coverage():
    w = np.broadcast_to(np.array([0.3, 0.45, 0.25]), (64, 64, 3))
    a, b = diffuse(w, "zhou-fang", seed=1), diffuse(w, "zhou-fang", seed=2)
    assert (a != b).mean() > 0.1
    for idx in (a, b):
        assert np.abs(np.bincount(idx[4:].ravel(), minlength=3) / idx[4:].size
                      - [0.3, 0.45, 0.25]).max() < 0.01
    with pytest.raises(ValueError, match="seed"):
        Diffuser(3, 4, "zhou-fang", seed=-1)


def test_methods_differ_and_pure_composites_print_exactly():
    rng = np.random.default_rng(9)
    w = random_weights(rng, (16, 16), 4)
    assert (diffuse(w, "floyd-steinberg") != diffuse(w, "ostromoukhov")).any()
    idx = rng.integers(0, 4, size=(12, 10))
    onehot = np.eye(4)[idx]
    for method in METHODS:
        np.testing.assert_array_equal(diffuse(onehot, method), idx)


def test_output_dtype():
    assert diffuse(np.full((2, 2, 3), 1 / 3)).dtype == np.uint8
    assert index_dtype(256) == np.uint8 and index_dtype(257) == np.uint16
    assert diffuse(np.full((1, 3, 300), 1 / 300)).dtype == np.uint16


# Rows at the top left out of the coverage windows (start-up of the error state). Measured
# worst deviations are below 0.75/64 even with no margin; 4 rows keeps the test about
# steady state, not the first row.
BURN_IN = 4


def window_fractions(idx: np.ndarray, n: int, size: int = 32) -> np.ndarray:
    """Dot fraction of each composite over every size x size window: (H-size+1, W-size+1, n)."""
    onehot = (idx[..., None] == np.arange(n)).astype(np.int64)
    c = np.zeros((idx.shape[0] + 1, idx.shape[1] + 1, n), dtype=np.int64)
    c[1:, 1:] = onehot.cumsum(0).cumsum(1)
    counts = c[size:, size:] - c[:-size, size:] - c[size:, :-size] + c[:-size, :-size]
    return counts / (size * size)


CONSTANT_CASES = [(seed, 8) for seed in range(4)] + [(10, 57)]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed,n", CONSTANT_CASES)
def test_coverage_of_every_window_of_a_constant_page(method, seed, n):
    rng = np.random.default_rng(seed)
    weights = rng.dirichlet(np.ones(n))
    page = np.broadcast_to(weights, (256, 256, n))
    idx = diffuse(page, method)
    frac = window_fractions(idx[BURN_IN:], n)
    worst = np.abs(frac - weights).max()
    assert worst <= 1 / 64, f"worst window deviation {worst:.4f} > 1/64"


def test_coverage_reference_inkset():
    from gamut.inks import load_inkset

    inkset = load_inkset("alps-reference")
    assert isinstance(inkset, halftone.InkStacks)
    n = len(inkset.names)
    assert n == 57
    rng = np.random.default_rng(57)
    weights = rng.dirichlet(np.full(n, 0.5))
    idx = diffuse(np.broadcast_to(weights, (256, 256, n)), "ostromoukhov")
    assert np.abs(window_fractions(idx[BURN_IN:], n) - weights).max() <= 1 / 64
    planes = halftone.separations(idx, inkset)
    assert tuple(planes) == tuple(inkset.physical)
    member = halftone.stack_membership(inkset).astype(float)
    for p, ink in enumerate(inkset.physical):
        assert abs(planes[ink].mean() - member[p] @ weights) < 0.01


@pytest.mark.parametrize("bad,message", [
    (lambda w: w.__setitem__((3, 4, 1), np.nan), r"not finite .*row 3, column 4\), ink 1"),
    (lambda w: w.__setitem__((2, 5, 0), -0.1), r"negative at pixel \(row 2, column 5\), ink 0"),
    (lambda w: w.__setitem__((1, 2), w[1, 2] * 1.1), r"do not sum to 1 at pixel \(row 1, column 2\)"),
    (lambda w: w.__setitem__((4, 0, 2), np.inf), r"not finite .*row 4, column 0\)"),
])
def test_bad_weights_name_the_first_pixel(bad, message):
    w = np.full((6, 7, 3), 1 / 3)
    bad(w)
    with pytest.raises(ValueError, match=message):
        diffuse(w)


def test_bad_shapes_and_methods():
    with pytest.raises(ValueError, match="shape"):
        diffuse(np.full((4, 4), 1.0))
    with pytest.raises(ValueError, match="unknown method 'blue-noise'"):
        diffuse(np.full((2, 2, 2), 0.5), method="blue-noise")
    d = Diffuser(3, 5)
    with pytest.raises(ValueError, match="4 inks on its last axis; the ink set has 3"):
        d.process(np.full((2, 5, 4), 0.25))
    with pytest.raises(ValueError, match=r"shape \(h, 5, 3\)"):
        d.process(np.full((2, 6, 3), 1 / 3))


def test_band_error_names_page_row():
    d = Diffuser(2, 4)
    d.process(np.full((10, 4, 2), 0.5))
    band = np.full((3, 4, 2), 0.5)
    band[2, 1] = [0.7, 0.7]
    with pytest.raises(ValueError, match=r"row 12, column 1"):
        d.process(band)


def test_state_is_kept_when_a_band_is_refused():
    rng = np.random.default_rng(11)
    w = random_weights(rng, (12, 9), 4)
    d = Diffuser(4, 9, "ostromoukhov")
    first = d.process(w[:5])
    bad = w[5:].copy()
    bad[4, 2] = [2.0, -1.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"negative at pixel \(row 9, column 2\), ink 1"):
        d.process(bad)
    assert d.row == 5
    rest = d.process(w[5:])
    np.testing.assert_array_equal(np.concatenate([first, rest]), diffuse(w, "ostromoukhov"))


def test_coefficient_tables_against_the_published_values():
    from halftone.kernels import coefficient_table, modulation_table

    ost = coefficient_table("ostromoukhov").astype(np.float64)
    np.testing.assert_allclose(ost[0], [13 / 18, 0, 5 / 18, 0], atol=1e-7)
    np.testing.assert_allclose(ost[127], [4 / 6, 1 / 6, 1 / 6, 0], atol=1e-7)
    np.testing.assert_allclose(ost[255 - 11], [501 / 936, 224 / 936, 211 / 936, 0], atol=1e-7)
    zf = coefficient_table("zhou-fang").astype(np.float64)
    # Zhou and Fang's own interpolated table lists level 5 as 0.606570, 0.037983, 0.355447
    # and level 90 as 0.349914, 0.355039, 0.295048.
    np.testing.assert_allclose(zf[5, :3], [0.606570, 0.037983, 0.355447], atol=2e-6)
    np.testing.assert_allclose(zf[255 - 90, :3], [0.349914, 0.355039, 0.295048], atol=2e-6)
    fs = coefficient_table("floyd-steinberg")
    for table in (ost, zf, fs):
        np.testing.assert_allclose(table.sum(axis=1), 1.0, atol=1e-6)
        assert (table >= 0).all()
    # Their modulation strengths (in %) at levels 44, 72, 90, 110: 34, 75, 58, 75; the
    # per-candidate amplitude is half the strength.
    mod = modulation_table("zhou-fang").astype(np.float64)
    np.testing.assert_allclose(2 * mod[[44, 72, 90, 110]], [0.34, 0.75, 0.585, 0.754], atol=0.006)
    np.testing.assert_array_equal(mod, mod[::-1])


def test_ostromoukhov_is_less_visible_than_floyd_steinberg_on_a_ramp():
    t = np.linspace(0, 1, 256)[None, :].repeat(96, 0)
    ramp = np.stack([t, 1 - t], axis=-1)
    fs = halftone.hvs_error(diffuse(ramp, "floyd-steinberg"), ramp)
    ost = halftone.hvs_error(diffuse(ramp, "ostromoukhov"), ramp)
    assert ost < 0.85 * fs


@pytest.mark.parametrize("method", METHODS)
def test_two_swaths_are_two_fresh_pages(method):
    # swaths=2 diffuses the halves concurrently; each half is exactly the page it would be
    # on its own (split at an even row, so the serpentine starts the same way).
    weights = random_weights(np.random.default_rng(5), (40, 23), 8)
    both = diffuse(weights, method, swaths=2)
    np.testing.assert_array_equal(both[:20], diffuse(weights[:20], method))
    if method != "zhou-fang":  # its noise is keyed by page row, so only the top half matches
        np.testing.assert_array_equal(both[20:], diffuse(weights[20:], method))
    assert not np.array_equal(both, diffuse(weights, method))  # the seam is real


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed,n", [(1, 8), (10, 57)])
def test_coverage_holds_across_the_swath_seam(method, seed, n):
    rng = np.random.default_rng(seed)
    weights = rng.dirichlet(np.ones(n))
    idx = diffuse(np.broadcast_to(weights, (256, 256, n)), method, swaths=2)
    worst = np.abs(window_fractions(idx[BURN_IN:], n) - weights).max()
    assert worst <= 1 / 64, f"worst window deviation {worst:.4f} > 1/64"


def test_swath_errors_name_page_rows():
    weights = np.full((30, 4, 2), 0.5)
    weights[25, 3] = (0.9, 0.3)
    with pytest.raises(ValueError, match=r"row 25"):
        diffuse(weights, swaths=2)
    with pytest.raises(ValueError, match="swaths must be >= 1"):
        diffuse(weights, swaths=0)
