"""The fidelity renders and scores (gamut.fidelity) against independent computations, and the
``fidelity`` benchmark's quick run."""

import numpy as np
import pytest
from skimage.color import deltaE_ciede2000, rgb2lab

from gamut.envmap import downsample, read_envmap
from gamut.fidelity import (View, halo, lab_from_linear, render_sheets, ripple, score_sheets, sheet_kernels,
                            sheet_views)
from gamut.reflectance import lambert


@pytest.fixture(scope="module")
def env(envmap_dir):
    return downsample(read_envmap(envmap_dir / "grace.hdr"), 64)


def _brute_force(env, view: View, curve: np.ndarray) -> np.ndarray:
    """The sheet's radiance texel by texel: sum of L rho(theta_h) cos(theta_i) dOmega."""
    v = view.direction()
    n_theta = curve.shape[0]
    total = np.zeros(3)
    dirs, rad, omega = env.directions(), env.radiance, env.solid_angles()
    for i in range(env.height):
        for j in range(env.width):
            l = dirs[i, j]
            if l[1] <= 0:
                continue
            h = (l + v) / np.linalg.norm(l + v)
            t = min(int(np.degrees(np.arccos(min(h[1], 1.0))) / 90.0 * n_theta), n_theta - 1)
            total += rad[i, j] * curve[t] * l[1] * omega[i, j]
    return total


def test_sheet_kernel_is_the_texel_sum_and_white_is_l_star_100(env):
    views = [View(40.0, 30.0), View(70.0, 200.0)]
    kernels = sheet_kernels(env, views, 90)
    rng = np.random.default_rng(1)
    curve = rng.uniform(0.0, 2.0, size=(90, 3))
    white_y = [_brute_force(env, v, lambert([1.0, 1.0, 1.0]))
               @ np.array([0.2126, 0.7152, 0.0722]) for v in views]
    for k, v, wy in zip(kernels, views, white_y):
        np.testing.assert_allclose((curve * k).sum(0), _brute_force(env, v, curve) / wy, rtol=1e-9)
    white = render_sheets(np.broadcast_to(lambert([1.0, 1.0, 1.0]), (1, 1, 90, 3)), kernels)
    np.testing.assert_allclose(lab_from_linear(white)[..., 0], 100.0, atol=1e-6)


def test_views_see_the_brightest_texel_specularly(env):
    views = sheet_views(env, tilts=(20.0, 45.0, 70.0), n_azimuths=8)
    assert len(views) == 24
    dirs = env.directions()
    lum = np.where(dirs[..., 1] > 0, env.radiance @ [0.2126, 0.7152, 0.0722], -1)
    sun = dirs.reshape(-1, 3)[np.argmax(lum)]
    mirror = np.array([-sun[0], sun[1], -sun[2]])  # the view that sees the sun in a mirror
    best = max(float(v.direction() @ mirror) for v in views)
    assert best > np.cos(np.radians(13.0))  # within half the tilt spacing, at azimuth 0


def test_scores_against_independent_computations():
    rng = np.random.default_rng(3)
    labels = np.zeros((12, 12), np.int64)
    labels[:, 6:] = 1
    target = np.where(labels[None, ..., None] == 0, 0.2, 0.6) * np.ones((2, 12, 12, 3))
    mapped = np.clip(target + rng.normal(0, 0.02, target.shape), 0, None)
    s = score_sheets(target, mapped, labels)
    # CIEDE2000 by scikit-image on Lab from scikit-image (sRGB is D65 there too)
    enc = lambda x: np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    ref = deltaE_ciede2000(rgb2lab(enc(target)), rgb2lab(enc(mapped)))
    assert s.delta_e00 == pytest.approx(float(ref.mean()), rel=2e-3)
    same = score_sheets(target, target, labels)
    assert same.ssim == pytest.approx(1.0) and same.contrast_kept == pytest.approx(1.0) and same.delta_e00 == 0
    # halving the difference between the regions' radiances keeps less than all of the contrast
    assert score_sheets(target, 0.5 * (target + 0.4), labels).contrast_kept < 0.8


def test_halo_and_ripple_measure_what_they_say():
    labels = np.zeros((20, 20), np.int64)
    labels[:, 10:] = 1
    err = np.zeros((20, 20))
    err[:, 8:12] = 3.0  # next to the edge on both sides
    assert halo(err, labels, edge_px=2) == pytest.approx(3.0)
    assert halo(np.ones((20, 20)), labels) == pytest.approx(0.0)
    ramp = np.broadcast_to(np.linspace(0, 50, 20), (1, 4, 20))
    assert ripple(ramp) == pytest.approx(0.0, abs=1e-12) and ripple(ramp[..., ::-1]) == pytest.approx(0.0, abs=1e-12)
    wiggly = ramp + np.where(np.arange(20) % 4 == 1, 4.0, 0.0)  # 5 bumps of 4 L*, each up and down
    assert ripple(wiggly) == pytest.approx(5 * (4.0 - 50 / 19), rel=1e-9)


@pytest.mark.slow
def test_fidelity_benchmark_quick(data_dir, monkeypatch):
    monkeypatch.setenv("PRINTERD_DATA", str(data_dir))
    from benchmarks import fidelity

    rows = fidelity.run(quick=True)
    cases = [r for r in rows if not r["document"].startswith("summary")]
    assert {r["method"] for r in cases} == {"clip", "cluster"}
    assert len(cases) == 2 * len(fidelity.QUICK_DOCUMENTS)
    for r in cases:
        assert r["finished"] and 0 < r["ssim"] <= 1 and r["delta_e00"] > 0 and r["contrast_kept"] > 0
    blend = [r for r in cases if "blend" in r["document"]]
    assert blend and all(np.isfinite(r["ripple"]) and r["ripple"] >= 0 for r in blend)
    summary = {r["method"]: r for r in rows if r["document"].startswith("summary")}
    clip = [r for r in cases if r["method"] == "clip"]
    assert summary["clip"]["delta_e00"] == pytest.approx(np.mean([r["delta_e00"] for r in clip]))
    assert summary["clip"]["delta_e00_over_clip"] == pytest.approx(1.0)
