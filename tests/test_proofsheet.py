"""Proof sheets (gamut.proofsheet): measured properties of the pictures, not their looks.

Sizes and layout (every label drawn where the layout says, nothing drawn elsewhere), tiles
placed pixel-exact, antialiased silhouettes, highlights not clipped and diffuse parts not
dark under the per-sheet tone curve (with the old fixed exposure failing the same checks),
and environment renders free of moire: their high-frequency energy is compared with a
reference rendered from a 3x finer map at 3x the pixels.
"""

from __future__ import annotations

import numpy as np
import pytest

from gamut import proofsheet as ps
from gamut.envmap import EnvMap
from gamut.metric import OneOverFMetric
from gamut.reflectance import cook_torrance_ggx, lambert
from gamut.render import encode_srgb8

LUM = np.array([0.2126, 0.7152, 0.0722])


def _l_star(img8: np.ndarray) -> np.ndarray:
    v = img8.astype(np.float64) / 255.0
    y = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4) @ LUM
    return np.where(y > (6 / 29) ** 3, 116 * np.cbrt(y) - 16, y * (29 / 3) ** 3)


def test_area_average_matches_a_loop_including_partial_blocks():
    rng = np.random.default_rng(1)
    a = rng.random((7, 10, 2, 3))
    got = ps.area_average(a, 3)
    assert got.shape == (3, 4, 2, 3)
    for i in range(3):
        for j in range(4):
            np.testing.assert_allclose(got[i, j], a[3 * i:3 * i + 3, 3 * j:3 * j + 3].mean(axis=(0, 1)))
    with pytest.raises(ValueError, match="factor"):
        ps.area_average(a, 0)


def test_sphere_tile_is_antialiased_and_keeps_the_metric_image():
    rho = lambert([0.8, 0.8, 0.8])
    tile = ps.render_sphere(rho, "1/f", size=ps.MIN_TILE, supersample=4)
    assert tile.shape == (ps.MIN_TILE, ps.MIN_TILE)
    cov = tile.coverage
    # partial coverage along the silhouette, and the covered area is the disk's
    edge = (cov > 0) & (cov < 1)
    assert edge.sum() > 2 * np.pi * ps.MIN_TILE / 2 * 0.5
    assert cov.sum() == pytest.approx(np.pi * (ps.MIN_TILE / 2) ** 2, rel=2e-3)
    # the centre pixel shows the 1/f image at theta_o ~ 0 (0.8 of the white sphere's 1)
    centre = tile.image[ps.MIN_TILE // 2, ps.MIN_TILE // 2]
    ring0 = OneOverFMetric(90).image(rho)[0]
    np.testing.assert_allclose(centre, ring0, rtol=2e-3)
    # a silhouette pixel's colour is premultiplied by its coverage
    i, j = np.argwhere(edge & (cov < 0.5))[0]
    assert tile.image[i, j].max() < tile.image[ps.MIN_TILE // 2, ps.MIN_TILE // 2].max()


def _sheet():
    gloss = cook_torrance_ggx([0.05, 0.05, 0.3], 0.9, 0.08)
    paper = lambert([0.7, 0.6, 0.5])
    tiles = [[ps.render_sphere(r, light, ps.MIN_TILE, 2) for r in (paper, gloss)] for light in ("1/f", "point")]
    tiles[0][1].caption = "\u0394E 1/f 3.2"
    de = np.linspace(0, 7.3, 40 * 60).reshape(40, 60)
    tiles[0].append(ps.scalar_tile(de, "per pixel"))
    tiles[1].append(None)
    return tiles, ["1/f environment", "point light"], ["paper", "gloss", "\u0394E"]


def test_layout_draws_every_label_where_it_says_and_nothing_elsewhere():
    tiles, rows, cols = _sheet()
    img, lay, tone = ps.compose_sheet(tiles, rows, cols, title="a sheet", notes=["gamut: all inks"])
    assert img.shape == (lay.height, lay.width, 3) and img.dtype == np.uint8
    assert {t for t, _ in lay.boxes("column")} == set(cols)
    assert {t for t, _ in lay.boxes("row")} == set(rows)
    assert [t for t, _ in lay.boxes("title")] == ["a sheet"]
    assert [t for t, _ in lay.boxes("caption")] == ["\u0394E 1/f 3.2", "per pixel"]
    assert len(lay.boxes("tick")) >= 5 and lay.colour_bar is not None
    drawn = np.zeros(img.shape[:2], bool)
    for (i, j), (x, y, w, h) in lay.tiles.items():
        assert min(w, h) >= ps.MIN_TILE
        drawn[y:y + h, x:x + w] = True
    x, y, w, h = lay.colour_bar
    drawn[y:y + h, x:x + w] = True
    for role, text, (x, y, w, h) in lay.texts:
        region = img[y:y + h, x:x + w]
        assert region.size and region.min() < 100, f"{role} {text!r}: nothing drawn in its box"
        assert not drawn[y:y + h, x:x + w].any(), f"{role} {text!r} overlaps a tile or another label"
        drawn[y:y + h, x:x + w] = True
    assert (img[~drawn] == 255).all(), "pixels drawn outside every tile and label box"


def test_tiles_are_placed_pixel_exact_with_the_sheet_tone():
    tiles, rows, cols = _sheet()
    img, lay, tone = ps.compose_sheet(tiles, rows, cols)
    x, y, w, h = lay.tiles[(1, 1)]
    np.testing.assert_array_equal(img[y:y + h, x:x + w], tone.encode(tiles[1][1].image))
    # the Delta E map's largest value, 7.3, on a scale rounded up to 10: the bar's colour
    # 73 % of the way up is the map's corner colour; the bar's top is viridis' yellow
    x, y, w, h = lay.tiles[(0, 2)]
    corner = img[y + h - 1, x + w - 1].astype(int)
    bx, by, bw, bh = lay.colour_bar
    assert [t for t, _ in lay.boxes("tick")][:5] == ["0", "2.5", "5", "7.5", "10"]
    at = img[by + round((1 - 0.73) * (bh - 1)), bx + bw // 2].astype(int)
    assert np.abs(at - corner).max() <= 6
    top = img[by, bx + bw // 2].astype(int)
    assert top[0] > 200 and top[1] > 200 and top[2] < 80


def test_small_tiles_are_refused():
    small = ps.render_sphere(lambert([0.5] * 3), "1/f", size=64)
    with pytest.raises(ValueError, match="192"):
        ps.layout_sheet([[small]], ["r"], ["c"])
    assert min(ps.scalar_tile(np.ones((5, 9))).shape) >= ps.MIN_TILE


def test_tone_curve_neither_clips_highlights_nor_darkens_diffuse_parts():
    # a point-lit glossy sphere: its highlight is tens of times the diffuse level
    tiles, rows, cols = _sheet()
    flat = [t for row in tiles for t in row if t is not None and t.kind == "linear"]
    tone = ps.choose_tone(flat)
    lightness = []
    for t in flat:
        enc = tone.encode(t.image)
        mask = t.object_mask()
        clipped = (enc[mask] == 255).any(axis=-1).mean()
        assert clipped < 0.001
        lightness.append(_l_star(enc)[mask])
    # the paper-coloured spheres (column 0) read as light, the sheet as a whole is not dim
    assert lightness[0].mean() >= 60 and lightness[2].mean() >= 55
    assert 50 <= np.median(np.concatenate(lightness)) <= 85
    # the highlight keeps its shape: the brightest pixel stays brighter than its surroundings
    gloss = tiles[1][1]
    enc = tone.encode(gloss.image)
    c = ps.MIN_TILE // 2
    assert _l_star(enc[c, c]) > _l_star(enc[c, c + 30]) + 5
    # the checks can fail: the fixed exposure (0.7, the old figures') clips the highlight
    old = encode_srgb8(gloss.image, exposure=0.7)
    assert (old[gloss.object_mask()] == 255).any(axis=-1).mean() > 0.002


def _checker_env(height: int, check: int, repeat: int = 1) -> EnvMap:
    yy, xx = np.mgrid[0:height, 0:2 * height]
    rad = np.where(((yy // check + xx // check) % 2)[..., None] == 0, 1.0, 0.1) * np.ones(3)
    rad = np.repeat(np.repeat(rad, repeat, 0), repeat, 1)
    return EnvMap(rad, f"checker x{repeat}")


def _high_frequency_share(img: np.ndarray) -> float:
    """Share of the luminance spectrum above half the Nyquist frequency, inside the disk
    (a smooth window keeps the silhouette out)."""
    size = img.shape[0]
    c = (np.arange(size) + 0.5) / size * 2 - 1
    r = np.hypot(c[None, :], c[:, None])
    power = np.abs(np.fft.fft2((img @ LUM) * np.clip((0.8 - r) / 0.1, 0, 1))) ** 2
    k = np.fft.fftfreq(size)
    return float(power[np.hypot(k[None, :], k[:, None]) > 0.25].sum() / power.sum())


@pytest.mark.slow
def test_environment_view_has_no_moire_against_a_supersampled_reference():
    size, factor = 32, 3
    env = _checker_env(16, 2)
    chrome = cook_torrance_ggx([0.02] * 3, 0.9, 0.05)
    filtered = ps.EnvironmentView(env, size=size).render(chrome)
    point = ps.EnvironmentView(env, size=size, prefilter=False).render(chrome)
    # reference: the same piecewise-constant map on a 3x finer grid, 3x the pixels, box-filtered
    fine = ps.EnvironmentView(_checker_env(16, 2, factor), size=size * factor, env_width=4096).render(chrome)
    ref = fine.image.reshape(size, factor, size, factor, 3).mean(axis=(1, 3))
    hf_ref, hf_f, hf_p = (_high_frequency_share(x) for x in (ref, filtered.image, point.image))
    assert hf_f < 1.5 * hf_ref + 0.01, (hf_f, hf_ref)
    assert hf_p > 5 * hf_ref, (hf_p, hf_ref)  # point-sampled bins: the lattice the check catches
    err_f = np.abs(filtered.image - ref).mean() / ref.mean()
    err_p = np.abs(point.image - ref).mean() / ref.mean()
    assert err_f < 0.35 and err_f < err_p / 2, (err_f, err_p)
    # energy: the filter moves light between bins, it neither makes nor loses any
    lam = lambert([0.8] * 3)
    white_f = ps.EnvironmentView(env, size=size).render(lam).image.sum()
    white_p = ps.EnvironmentView(env, size=size, prefilter=False).render(lam).image.sum()
    assert white_f == pytest.approx(white_p, rel=1e-9)


def test_environment_view_tabulated_disks_match_the_exact_kernel():
    """The default operator (disk shares tabulated per radius level and distance step,
    interpolated) against the one computed for every pixel's own radius and distance: the
    same to 1 % of its largest entry, 0.2 % in sum, with exactly the same energy."""
    rng = np.random.default_rng(5)
    env = EnvMap(rng.uniform(0.05, 2.0, (24, 48, 3)), "noise")
    fast = ps.EnvironmentView(env, size=32)
    exact = ps.EnvironmentView(env, size=32, exact=True)
    diff = np.abs(fast.operator - exact.operator)
    assert diff.max() <= 0.01 * exact.operator.max()
    assert diff.sum() <= 0.002 * exact.operator.sum()
    assert fast.operator.sum() == pytest.approx(exact.operator.sum(), rel=1e-9)
    assert diff.max() > 0  # two computations, not one


def test_document_sheet_has_both_lights_and_a_delta_e_map():
    rng = np.random.default_rng(3)
    target = np.broadcast_to(lambert([0.6, 0.5, 0.4]), (20, 30, 90, 3)).copy()
    target[5:15, 10:20] = cook_torrance_ggx([0.1, 0.1, 0.1], 0.5, 0.2)
    mapped = target * (1 + 0.05 * rng.random((20, 30, 1, 1)))
    tiles, rows, cols, de = ps.document_sheet(target, mapped, "mapped: clip")
    assert rows == ["1/f environment", "point light"] and cols[1] == "mapped: clip"
    np.testing.assert_allclose(de, OneOverFMetric(90).distance(target, mapped))
    assert tiles[0][2].kind == "scalar" and tiles[1][2] is None
    assert all(min(t.shape) >= ps.MIN_TILE for row in tiles for t in row if t is not None)
    img, lay, _ = ps.compose_sheet(tiles, rows, cols)
    assert lay.colour_bar is not None
