"""Tests of gamut.merl: readers of MERL slices and .binary files, and the curve reduction.

Real slices are read a second time here with a plain ``np.fromfile``; the expected curve values
are written out by hand from MERL's bin edges theta_j = j^2 / 90 degrees. A synthetic
``.binary`` file is written from an analytic BRDF with MERL's index formula, and its expected
curve is computed by brute-force sampling of MERL's own lookup rule (``BRDFRead.cpp``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gamut.merl import (
    MERL_COLOUR_SCALES,
    merl_curves,
    merl_theta_h_edges,
    read_merl_binary,
    read_merl_binary_table,
    read_merl_slice,
    read_merl_slice_table,
    repair_peak_chroma,
    unreliable_peak_bins,
)
from gamut.reflectance import N_THETA

N_H, N_D, N_P = 90, 90, 180
SCALES = np.array([1 / 1500, 1.15 / 1500, 1.66 / 1500])


def _raw_slice(merl_dir: Path, material: str) -> np.ndarray:
    return np.fromfile(merl_dir / f"{material}.slice", dtype="<f4").reshape(90, 90, 3).astype(np.float64)


# ----------------------------------------------------------------------------------------------
# real slices


def test_merl_bin_edges():
    edges_deg = np.rad2deg(merl_theta_h_edges())
    np.testing.assert_allclose(edges_deg, np.arange(91) ** 2 / 90, rtol=1e-13)


def test_slice_table_is_the_file(merl_dir):
    table = read_merl_slice_table(merl_dir / "chrome.slice")
    assert table.shape == (90, 90, 3) and table.dtype == np.float64
    np.testing.assert_array_equal(table, _raw_slice(merl_dir, "chrome"))


@pytest.mark.parametrize("material", ["chrome", "gold-metallic-paint", "beige-fabric"])
def test_slice_curve_matches_hand_computed_bins(merl_dir, material):
    raw = _raw_slice(merl_dir, material)
    v = raw[:2].mean(axis=0)  # theta_d bins 0 and 1, per MERL theta_h bin: (90, 3)
    rho = read_merl_slice(merl_dir / f"{material}.slice", peak_rule=False)
    assert rho.shape == (N_THETA, 3)
    if material != "chrome":  # smooth first bins: the peak rule changes nothing
        np.testing.assert_array_equal(read_merl_slice(merl_dir / f"{material}.slice"), rho)
    # bin 0 = [0, 1] deg: MERL bins j = 0..8 whole (widths (2j+1)/90 deg), then j = 9 from 0.9 deg
    bin0 = (sum((2 * j + 1) * v[j] for j in range(9)) + 9 * v[9]) / 90
    np.testing.assert_allclose(rho[0], bin0, rtol=1e-12)
    # bin 45 = [45, 46] deg: j = 63 covers [44.1, 45.5111], j = 64 covers [45.5111, 46.9444]
    bin45 = (64**2 / 90 - 45) * v[63] + (46 - 64**2 / 90) * v[64]
    np.testing.assert_allclose(rho[45], bin45, rtol=1e-12)
    # bins 88 and 89: j = 89 covers [88.0111, 90] deg
    np.testing.assert_allclose(rho[89], v[89], rtol=1e-12)
    np.testing.assert_allclose(rho[88], (89**2 / 90 - 88) * v[88] + (89 - 89**2 / 90) * v[89], rtol=1e-12)


def test_slice_curve_preserves_the_integral_over_theta_h(merl_dir):
    # bin means of a piecewise-constant function keep its integral over [0, 90] degrees
    raw = _raw_slice(merl_dir, "gray-plastic")
    v = raw[:2].mean(axis=0)
    widths = (2 * np.arange(90) + 1) / 90  # MERL bin widths in degrees
    for n in (90, 45, 30):
        rho = read_merl_slice(merl_dir / "gray-plastic.slice", n_theta=n, peak_rule=False)
        np.testing.assert_allclose(rho.sum(axis=0) * 90 / n, (widths[:, None] * v).sum(axis=0), rtol=1e-12)


def _lobe_chroma_by_hand(v: np.ndarray, n: int) -> np.ndarray:
    """(log R/G, log B/G) of the lobe (value minus the median of bins 40-69) over MERL bins
    n .. n+19 where the lobe is at least a tenth of the value."""
    body = np.median(v[40:70], axis=0)
    lobe = v[n:n + 20] - body
    lobe = lobe[np.all(lobe > 0.1 * v[n:n + 20], axis=1)]
    return np.log(lobe[:, [0, 2]] / lobe[:, [1]])


Y709 = np.array([0.2126, 0.7152, 0.0722])


def test_peak_rule_on_chrome_by_hand(merl_dir):
    """The peak rule recomputed with plain numpy: chrome's MERL bins 0-9 swing in colour from
    bin to bin far beyond the noise of its tail; the chromaticity of its lobe over bins 10-29
    wanders across grey (orange at 1-3 degrees, violet at 4-10), so they keep their luminance
    and become grey."""
    v = _raw_slice(merl_dir, "chrome")[:2].mean(axis=0)
    chroma = np.log(v[:, [0, 2]] / v[:, [1]])
    change = np.abs(np.diff(chroma, axis=0)).max(axis=1)
    sigma = np.median(change[30:])
    assert np.all(change[:9] > 5 * sigma) and change[9] <= 5 * sigma  # the run: bins 0-9
    c = _lobe_chroma_by_hand(v, 10)
    assert len(c) == 20
    lo, hi = np.percentile(c, [10, 90], axis=0)
    assert np.all(lo < 0) and np.all(hi > 0)  # both R/G and B/G on both sides of grey
    assert np.all(np.abs(np.median(c, axis=0)) > 0.04)  # (its median alone is R/G 1.05, B/G 1.09)
    fixed = v.copy()
    fixed[:10] = (v[:10] @ Y709)[:, None]
    expect = merl_curves(fixed[:, None, None, :].transpose(1, 0, 2, 3).repeat(2, axis=0), peak_rule=False)
    rho = read_merl_slice(merl_dir / "chrome.slice")
    np.testing.assert_allclose(rho, expect, rtol=1e-9)
    raw = read_merl_slice(merl_dir / "chrome.slice", peak_rule=False)
    np.testing.assert_allclose(rho[:2] @ Y709, raw[:2] @ Y709, rtol=1e-9)  # luminance kept
    np.testing.assert_array_equal(rho[2:], raw[2:])  # MERL bin 10 on is bin 1's [1, 2] deg: 10-13
    # the raw first bin is far from grey (R/G and B/G ~1.7); repaired, grey
    assert raw[0, 0] / raw[0, 1] > 1.4 and raw[0, 2] / raw[0, 1] > 1.4
    np.testing.assert_allclose(rho[0], rho[0, 1], rtol=1e-9)


@pytest.mark.parametrize("material", ["chrome", "ss440", "aluminium", "silicon-nitrade",
                                      "specular-white-phenolic", "blue-acrylic"])
def test_neutral_speculars_get_grey_peaks(merl_dir, material):
    """Metals with flat Fresnel reflectance (Cr, Al, stainless steel), a grey ceramic and the
    gloss of dielectrics (phenolic, acrylic: n ~ 1.5, flat across the visible): their lobes'
    chromaticity spans grey, and their unreliable first bins come out grey, luminance kept."""
    v = _raw_slice(merl_dir, material)[:2].mean(axis=0)
    n = unreliable_peak_bins(v)
    assert n >= 2
    lo, hi = np.percentile(_lobe_chroma_by_hand(v, n), [10, 90], axis=0)
    assert np.all(lo <= 0) and np.all(hi >= 0)
    out = repair_peak_chroma(v)
    np.testing.assert_allclose(out[:n], np.repeat((v[:n] @ Y709)[:, None], 3, axis=1), rtol=1e-12)
    np.testing.assert_array_equal(out[n:], v[n:])


@pytest.mark.parametrize("material", ["gold-metallic-paint3", "two-layer-gold", "alum-bronze",
                                      "green-metallic-paint2", "white-acrylic", "yellow-phenolic"])
def test_tinted_lobes_keep_their_colour(merl_dir, material):
    """Gold, bronze and a green metallic paint (their tint is real), and two lobes that lie
    on one side of grey as measured (white acrylic's bluish, yellow phenolic's green-blue
    deficit): the unreliable bins take the lobe's median chromaticity (by hand), not grey."""
    v = _raw_slice(merl_dir, material)[:2].mean(axis=0)
    n = unreliable_peak_bins(v)
    assert n >= 2
    c = _lobe_chroma_by_hand(v, n)
    lo, hi = np.percentile(c, [10, 90], axis=0)
    assert np.any((lo > 0) | (hi < 0))
    med = np.median(c, axis=0)
    assert np.abs(med).max() > 0.1  # a tint of more than 10 % in R/G or B/G
    colour = np.array([np.exp(med[0]), 1.0, np.exp(med[1])])
    out = repair_peak_chroma(v)
    np.testing.assert_allclose(out[:n], (v[:n] @ Y709)[:, None] * colour / (colour @ Y709), rtol=1e-12)


@pytest.mark.parametrize("material", ["gold-metallic-paint", "red-metallic-paint", "blue-metallic-paint",
                                      "dark-red-paint", "purple-paint", "black-obsidian"])
def test_smooth_first_bins_are_left_alone(merl_dir, material):
    """Materials without a run of colour jumps in their first bins, tinted or not: unchanged."""
    v = _raw_slice(merl_dir, material)[:2].mean(axis=0)
    assert unreliable_peak_bins(v) == 0
    np.testing.assert_array_equal(read_merl_slice(merl_dir / f"{material}.slice"),
                                  read_merl_slice(merl_dir / f"{material}.slice", peak_rule=False))


def test_gold_highlight_stays_gold(merl_dir):
    """The rule does not grey a real tint: gold metallic paint 3's highlight keeps b* > 20."""
    for light in ("1/f", "point"):
        ab = _highlight_ab(read_merl_slice(merl_dir / "gold-metallic-paint3.slice"), light)
        raw = _highlight_ab(read_merl_slice(merl_dir / "gold-metallic-paint3.slice", peak_rule=False), light)
        assert ab[1] > 20 and abs(ab[1] - raw[1]) < 3, (light, ab, raw)


def test_chrome_peaks_in_the_first_bin_far_above_its_tail(merl_dir):
    rho = read_merl_slice(merl_dir / "chrome.slice")
    assert np.all(np.argmax(rho, axis=0) == 0)
    assert np.all(rho[0] > 1e4 * rho[-10:].mean(axis=0))


@pytest.mark.parametrize("material", ["pink-fabric", "white-fabric"])
def test_diffuse_fabrics_are_nearly_flat_away_from_grazing(merl_dir, material):
    rho = read_merl_slice(merl_dir / f"{material}.slice")[:60]
    assert np.all(rho.max(axis=0) < 1.25 * rho.min(axis=0))


def test_every_real_slice_reduces_to_valid_curves(merl_dir):
    slices = sorted(merl_dir.glob("*.slice"))
    assert len(slices) >= 10
    for path in slices:
        rho = read_merl_slice(path, n_theta=30)
        assert rho.shape == (30, 3) and np.all(rho > 0), path.name


# ----------------------------------------------------------------------------------------------
# synthetic .binary from an analytic BRDF


def _analytic(theta_h: np.ndarray) -> np.ndarray:
    """Lambert + Gaussian lobe in theta_h (radians), RGB: (..., 3)."""
    lobe = np.exp(-0.5 * (theta_h / np.deg2rad(4.0)) ** 2)[..., None]
    return np.array([0.2, 0.3, 0.1]) / np.pi + np.array([5.0, 3.0, 1.0]) * lobe


def _write_binary(path: Path, physical: np.ndarray, dims=(N_H, N_D, N_P)) -> None:
    """Write a [theta_h][theta_d][phi_d][channel] table of 1/sr values in MERL's format."""
    stored = physical / SCALES  # undo the colour scales
    with open(path, "wb") as f:
        np.asarray(dims, dtype="<i4").tofile(f)
        for c in range(3):
            # C order of [theta_h][theta_d][phi_d] is index phi_d + 180 theta_d + 180 * 90 theta_h
            np.ascontiguousarray(stored[..., c], dtype="<f8").tofile(f)


def _analytic_merl_bins() -> np.ndarray:
    """The analytic BRDF's mean over each MERL theta_h bin (a binned measurement), (90, 3)."""
    edges = np.deg2rad(np.arange(N_H + 1) ** 2 / 90)
    u = (np.arange(1000) + 0.5) / 1000
    t = edges[:-1, None] + np.diff(edges)[:, None] * u[None, :]
    return _analytic(t).mean(axis=1)


def _synthetic_table() -> np.ndarray:
    """The analytic BRDF binned on MERL's bins; theta_d >= 2 deg and missing samples marked."""
    table = np.broadcast_to(_analytic_merl_bins()[:, None, None, :], (N_H, N_D, N_P, 3)).copy()
    # phi_d dependence at theta_d bin 1 with zero mean over phi_d
    phi = np.arange(N_P) * np.pi / N_P
    table[:, 1, :, :] *= (1 + 0.3 * np.cos(2 * phi))[None, :, None]
    # theta_d >= 2 degrees must not be used: make it absurd
    table[:, 2:, :, :] = 1e6
    # missing samples (negative): half the phi_d of one bin, and a whole MERL bin (j = 30)
    table[20, 0, ::2, :] = -1.0 * SCALES
    table[30, :2, :, :] = -1.0 * SCALES
    return table


@pytest.fixture(scope="module")
def synthetic_binary(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("merl") / "synthetic.binary"
    _write_binary(path, _synthetic_table())
    return path


def _merl_lookup_mean(n_theta: int, samples_per_bin: int = 4000) -> np.ndarray:
    """Bin means of BRDFRead.cpp's piecewise-constant lookup at theta_d = 0, by sampling.

    MERL's lookup j = floor(sqrt(theta_h / (pi/2)) * 90); its bin 30 is missing, so samples
    falling there are left out, as the reduction rule says.
    """
    values = _analytic_merl_bins()
    edges = np.linspace(0, np.pi / 2, n_theta + 1)
    out = np.empty((n_theta, 3))
    for k in range(n_theta):
        t = edges[k] + (edges[k + 1] - edges[k]) * (np.arange(samples_per_bin) + 0.5) / samples_per_bin
        j = np.clip(np.floor(np.sqrt(t / (np.pi / 2)) * 90).astype(int), 0, 89)
        keep = j != 30
        out[k] = values[j[keep]].mean(axis=0)
    return out


def test_binary_table_layout_and_scales(synthetic_binary):
    table = read_merl_binary_table(synthetic_binary)
    assert table.shape == (90, 90, 180, 3)
    np.testing.assert_allclose(table, _synthetic_table(), rtol=1e-14)
    # the raw bytes, by MERL's index formula, for one sample of the green channel
    raw = np.fromfile(synthetic_binary, dtype="<f8", offset=12)
    i_h, i_d, i_p = 7, 1, 33
    index = i_p + i_d * 180 + i_h * 180 * 90 + 1 * 90 * 90 * 180
    assert table[i_h, i_d, i_p, 1] == pytest.approx(raw[index] * MERL_COLOUR_SCALES[1], rel=1e-15)


def test_binary_is_reduced_to_the_analytic_curve(synthetic_binary):
    rho = read_merl_binary(synthetic_binary)
    assert rho.shape == (N_THETA, 3)
    want = _merl_lookup_mean(N_THETA)
    np.testing.assert_allclose(rho, want, rtol=2e-3)
    # and, up to MERL's binning, the analytic BRDF's own bin means
    theta = np.linspace(0, np.pi / 2, 90 * 200 + 1)
    fine = _analytic(0.5 * (theta[1:] + theta[:-1])).reshape(90, 200, 3).mean(axis=1)
    # (bin 10, [10, 11] degrees, is left out: MERL bin 30, [10, 10.68] degrees, is missing)
    keep = np.arange(90) != 10
    # partial overlaps of MERL bins with ours on the 4-degree lobe's flanks cost up to ~3 %
    np.testing.assert_allclose(rho[keep], fine[keep], rtol=0.04)


def test_slice_and_binary_reduce_alike(tmp_path):
    # one phi_d-independent BRDF written in both formats gives the same curve
    table = np.broadcast_to(_analytic_merl_bins()[:, None, None, :], (N_H, N_D, N_P, 3)).copy()
    table[:, 1] *= 0.9  # theta_d bin 1 differs from bin 0: both are averaged
    _write_binary(tmp_path / "same.binary", table)
    np.swapaxes(table[:, :, 0, :], 0, 1).astype("<f4").tofile(tmp_path / "same.slice")
    from_binary = read_merl_binary(tmp_path / "same.binary")
    np.testing.assert_allclose(read_merl_slice(tmp_path / "same.slice"), from_binary, rtol=1e-6)
    np.testing.assert_allclose(from_binary[0], 0.95 * _merl_lookup_mean(90, 20000)[0], rtol=1e-3)


# ----------------------------------------------------------------------------------------------
# bad files


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"^nothing\.slice: no such file$"):
        read_merl_slice(tmp_path / "nothing.slice")
    with pytest.raises(ValueError, match=r"^nothing\.binary: no such file$"):
        read_merl_binary(tmp_path / "nothing.binary")


def test_truncated_slice(tmp_path, merl_dir):
    path = tmp_path / "chrome.slice"
    path.write_bytes((merl_dir / "chrome.slice").read_bytes()[:64800])
    with pytest.raises(ValueError, match=r"^chrome\.slice: 64800 bytes, expected 97200 \(90x90x3 float32\)$"):
        read_merl_slice(path)


def test_slice_with_nan_names_index_and_byte_offset(tmp_path):
    table = np.full((90, 90, 3), 0.1, dtype="<f4")
    table[3, 10, 2] = np.nan
    table[50, 0, 0] = np.inf
    path = tmp_path / "garbage.slice"
    table.tofile(path)
    offset = 4 * ((3 * 90 + 10) * 3 + 2)
    with pytest.raises(
        ValueError,
        match=rf"garbage\.slice: 2 non-finite value\(s\), first at \[theta_d, theta_h, channel\] "
        rf"\(3, 10, 2\) \(byte offset {offset}\)",
    ):
        read_merl_slice(path)


def test_binary_with_wrong_header_dims(tmp_path):
    path = tmp_path / "wrong.binary"
    np.asarray([90, 90, 360], dtype="<i4").tofile(path)
    pattern = r"wrong\.binary: header dims \(90, 90, 360\), expected \(90, 90, 180\) \(theta_h, theta_d, phi_d\)"
    with pytest.raises(ValueError, match=pattern):
        read_merl_binary(path)


def test_binary_shorter_than_header(tmp_path):
    path = tmp_path / "short.binary"
    path.write_bytes(b"\x5a\x00\x00\x00\x5a\x00")
    with pytest.raises(ValueError, match=r"short\.binary: 6 bytes, shorter than the 12-byte header"):
        read_merl_binary(path)


def test_truncated_binary(tmp_path, synthetic_binary):
    path = tmp_path / "cut.binary"
    path.write_bytes(synthetic_binary.read_bytes()[:1_000_012])
    pattern = r"cut\.binary: 1000012 bytes, expected 34992012 \(12-byte header \+ 3x90x90x180 float64\)"
    with pytest.raises(ValueError, match=pattern):
        read_merl_binary(path)


def test_binary_with_nan_names_byte_offset(tmp_path):
    table = np.full((N_H, N_D, N_P, 3), 0.1)
    table[5, 6, 7, 2] = np.nan
    path = tmp_path / "nan.binary"
    _write_binary(path, table)
    offset = 12 + 8 * (2 * 90 * 90 * 180 + 5 * 90 * 180 + 6 * 180 + 7)
    with pytest.raises(ValueError, match=rf"nan\.binary: 1 non-finite value\(s\), first at byte offset {offset}$"):
        read_merl_binary(path)


def test_binary_with_no_valid_sample(tmp_path):
    path = tmp_path / "empty.binary"
    table = np.full((N_H, N_D, N_P, 3), -1.0)
    table[:, 2:] = 0.5  # valid only where the reduction does not look
    _write_binary(path, table)
    with pytest.raises(ValueError, match=r"empty\.binary: no valid \(non-negative\) sample at theta_d < 2 degrees"):
        read_merl_binary(path)


def test_curve_bin_without_data_is_refused():
    # MERL bin 89 alone covers our bins 88 and 89 ([88.01, 90] degrees)
    table = np.full((2, 90, 4, 3), 0.2)
    table[:, 89, :, 1] = -1.0
    pattern = r"t: no valid sample at theta_d < 2 degrees for theta_h in \[89, 90\] degrees, channel G"
    with pytest.raises(ValueError, match=pattern):
        merl_curves(table, name="t")


def test_merl_curves_rejects_bad_tables():
    with pytest.raises(ValueError, match=r"t: expected a table of shape .*got shape \(90, 90, 3\)"):
        merl_curves(np.zeros((90, 90, 3)), name="t")
    with pytest.raises(ValueError, match=r"t: expected a table of shape .*got shape \(1, 90, 1, 3\)"):
        merl_curves(np.zeros((1, 90, 1, 3)), name="t")
    bad = np.zeros((2, 90, 1, 3))
    bad[1, 4, 0, 0] = np.nan
    pattern = r"t: 1 non-finite value\(s\), first at \[theta_d, theta_h, phi_d, channel\] \(1, 4, 0, 0\)"
    with pytest.raises(ValueError, match=pattern):
        merl_curves(bad, name="t")


def _highlight_ab(rho, light):
    """a*, b* of a sphere's brightest pixel, its colour taken at L* 92 (luminance 0.8), so a
    highlight's tint is judged alike however bright the highlight is."""
    from gamut.colour import linear_srgb_to_lab
    from gamut.proofsheet import render_sphere

    img = render_sphere(rho, light, size=48).image
    y = np.array([0.2126, 0.7152, 0.0722])
    lum = img @ y
    px = img[np.unravel_index(np.argmax(lum), lum.shape)]
    return linear_srgb_to_lab(px / (px @ y) * 0.8)[1:]


def _chrome_and_projection(merl_dir):
    from gamut.inks import load_inkset
    from gamut.project import project

    inks = load_inkset("alps-reference")
    rho = read_merl_slice(merl_dir / "chrome.slice")
    return rho, project(rho, inks).mixed_curves(inks)


def test_real_chrome_renders_neutral(merl_dir):
    """The real MERL chrome: neutral at the highlight under the 1/f environment and the point
    light (|a*|, |b*| <= 3), and so is its projection onto the reference ink set under the 1/f
    environment; without the peak rule the target is pink/blue far beyond that."""
    rho, mapped = _chrome_and_projection(merl_dir)
    for light in ("1/f", "point"):
        ab = _highlight_ab(rho, light)
        assert np.all(np.abs(ab) <= 3), ("target", light, ab)
        raw = _highlight_ab(read_merl_slice(merl_dir / "chrome.slice", peak_rule=False), light)
        assert np.abs(raw).max() > 10
    ab = _highlight_ab(mapped, "1/f")
    assert np.all(np.abs(ab) <= 3), ("mapped", "1/f", ab)


def _sphere_ab(rho, light, size=64):
    """Sphere-average |a*|, |b*| of a sphere's image (pixels covered at least half, weighted by
    coverage; each pixel's colour from its own radiance): a tint over the whole sphere, which
    the one brightest pixel of :func:`_highlight_ab` does not show."""
    from gamut.colour import linear_srgb_to_lab
    from gamut.proofsheet import render_sphere

    tile = render_sphere(rho, light, size=size)
    cov = tile.coverage if tile.coverage is not None else np.ones(tile.image.shape[:2])
    inside = cov >= 0.5
    lab = linear_srgb_to_lab(tile.image[inside] / cov[inside][:, None])
    return np.average(np.abs(lab[:, 1:]), axis=0, weights=cov[inside])


def test_real_chrome_projection_is_neutral_over_the_sphere(merl_dir, envmap_dir):
    """The 1/f projection of chrome: sphere-average |a*|, |b*| <= 3 under the 1/f environment,
    the point light and Uffizi, and no more tinted than the point metric's projection (measured
    0.37 / 0.39, 0.43 / 0.94, 1.74 / 1.67 against 1.18 / 2.51, 1.01 / 2.60, 2.58 / 4.10; the
    target under Uffizi 1.44 / 0.93, the map's own colour). Its brightest pixel under the
    point light is warm (b* 4.6, the gold lobe's: docs/projection.md, figure 4), but that is
    one ring of the sphere."""
    from gamut.envmap import read_envmap
    from gamut.inks import load_inkset
    from gamut.metric import get_metric
    from gamut.project import project
    from gamut.proofsheet import EnvironmentView

    rho, mapped = _chrome_and_projection(merl_dir)
    inks = load_inkset("alps-reference")
    by_point = project(rho, inks, get_metric("point")).mixed_curves(inks)
    uffizi = EnvironmentView(read_envmap(envmap_dir / "uffizi.hdr"), size=64, n_theta=inks.n_theta, env_width=128)
    for light in ("1/f", "point", uffizi):
        ab, ab_point = _sphere_ab(mapped, light), _sphere_ab(by_point, light)
        assert np.all(ab <= 3), (str(light), ab)
        assert np.all(ab <= ab_point), (str(light), ab, ab_point)


def test_real_chrome_gamut_holds_a_neutral_mix_nearly_as_near(merl_dir):
    """Why the 1/f projection's brightest point-light pixel is warm: not for want of a neutral
    mix. SLSQP, with the point-light
    highlight's |a*|, |b*| <= 3 as a constraint, finds a mix of the reference composites whose
    1/f distance to chrome is within 0.5 % of the projection's (measured 0.25 %), and none
    nearer than the projection (which would be a solver's miss)."""
    from scipy.optimize import minimize

    from gamut.colour import linear_srgb_to_lab
    from gamut.inks import load_inkset
    from gamut.metric import get_metric
    from gamut.project import InkImages
    from gamut.proofsheet import render_sphere

    inks = load_inkset("alps-reference")
    rho, mapped = _chrome_and_projection(merl_dir)
    metric = get_metric("1/f")
    images = InkImages.build(inks, metric)
    target = metric.perceptual(rho)
    n = len(inks.names)
    # The highlight is the brightest pixel of the target's point-light sphere (the mixes' too,
    # checked below); the render is linear in the curves, so its colour is linear in the weights.
    img = render_sphere(rho, "point", size=48).image
    y = np.array([0.2126, 0.7152, 0.0722])
    at = np.unravel_index(np.argmax(img @ y), img.shape[:2])
    pixels = np.stack([render_sphere(c, "point", size=48).image[at] for c in inks.curves])

    def tint(x):
        px = x @ pixels
        return linear_srgb_to_lab(px / (px @ y) * 0.8)[1:]

    d_opt = float(metric.distance(mapped, rho))
    scale = d_opt**4
    x0 = np.full(n, 1.0 / n)
    res = minimize(lambda x: images.evaluate(x, target) / scale, x0,
                   jac=lambda x: images.evaluate(x, target, order=1)[1] / scale, method="SLSQP",
                   bounds=[(0, 1)] * n,
                   constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1, "jac": lambda x: np.ones(n)},
                                {"type": "ineq", "fun": lambda x: np.concatenate([3 - tint(x), 3 + tint(x)])}],
                   options={"maxiter": 500, "ftol": 1e-12})
    x = np.clip(res.x, 0, None)
    neutral = np.tensordot(x / x.sum(), inks.curves, axes=1)
    ab = _highlight_ab(neutral, "point")
    assert np.all(np.abs(ab) <= 3.01), ab
    d_neutral = float(metric.distance(neutral, rho))
    assert d_opt <= d_neutral * (1 + 1e-6) and d_neutral <= 1.005 * d_opt, (d_opt, d_neutral)
