"""gamut.metric: the 1/f operator against brute-force rendering, the metric's algebra, cache."""

from __future__ import annotations

import math
import warnings

import colour
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gamut.colour import XYZN_D50_FROM_LINEAR_SRGB
from gamut.metric import METRICS, OneOverFMetric, get_metric, one_over_f_matrix
from gamut.metric import one_over_f as oof
from gamut.reflectance import lambert, theta_h_edges, theta_h_midpoints, ward

N = 90
DELTA = (np.pi / 2) / N
D50_XY = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D50"]
D65_XY = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]


def brute_force_radiance(rho_of_theta_h, theta_o: float, n_a: int = 2400, n_b: int = 1200) -> float:
    """I(theta_o) = integral rho(theta_h) E(angle(wi, wo)) cos(theta_i) dwi, by dense midpoint
    quadrature over wi in spherical coordinates (a, b) centred on wo (polar angle a = angle
    between wi and wo, where E = 1/tan(a/2) is singular; the Jacobian sin(a) cancels it).
    theta_h is computed from the vectors: h = normalize(wi + wo), theta_h = acos(h_z).
    Normalised by 2 + pi/2 (the white sphere centre)."""
    wo = np.array([math.sin(theta_o), 0.0, math.cos(theta_o)])
    t1 = np.array([math.cos(theta_o), 0.0, -math.sin(theta_o)])
    t2 = np.array([0.0, 1.0, 0.0])
    a = (np.arange(n_a) + 0.5) * (np.pi / n_a)
    b = (np.arange(n_b) + 0.5) * (2 * np.pi / n_b)
    total = 0.0
    for chunk in np.array_split(np.arange(n_a), 8):
        aa = a[chunk][:, None]
        wi = (
            np.cos(aa)[..., None] * wo
            + (np.sin(aa) * np.cos(b)[None, :])[..., None] * t1
            + (np.sin(aa) * np.sin(b)[None, :])[..., None] * t2
        )
        cos_i = wi[..., 2]
        h = wi + wo
        h /= np.linalg.norm(h, axis=-1, keepdims=True)
        th = np.arccos(np.clip(h[..., 2], -1, 1))
        env_times_jacobian = np.sin(aa) / np.tan(aa / 2)
        f = rho_of_theta_h(th) * env_times_jacobian * np.maximum(cos_i, 0.0)
        total += f.sum()
    return total * (np.pi / n_a) * (2 * np.pi / n_b) / (2 + np.pi / 2)


def brute_force_radiance_normal_frame(rho_of_theta_h, theta_o: float, n_t: int = 3000, n_p: int = 3000) -> float:
    """The same integral in the usual spherical coordinates of wi about the normal (the
    singularity at wi = wo is integrable, 1/r in 2-D; convergence is first order)."""
    wo = np.array([math.sin(theta_o), 0.0, math.cos(theta_o)])
    t = (np.arange(n_t) + 0.5) * (np.pi / 2 / n_t)
    p = (np.arange(n_p) + 0.5) * (2 * np.pi / n_p)
    total = 0.0
    for chunk in np.array_split(np.arange(n_t), 8):
        tt = t[chunk][:, None]
        wi = np.stack(
            [np.sin(tt) * np.cos(p)[None, :], np.sin(tt) * np.sin(p)[None, :], np.cos(tt) + 0 * p[None, :]], axis=-1
        )
        cos_view = np.clip(wi @ wo, -1, 1)
        ang = np.arccos(cos_view)
        h = wi + wo
        h /= np.linalg.norm(h, axis=-1, keepdims=True)
        th = np.arccos(np.clip(h[..., 2], -1, 1))
        f = rho_of_theta_h(th) / np.tan(ang / 2) * wi[..., 2] * np.sin(tt)
        total += f.sum()
    return total * (np.pi / 2 / n_t) * (2 * np.pi / n_p) / (2 + np.pi / 2)


@pytest.fixture(scope="module")
def metric() -> OneOverFMetric:
    return OneOverFMetric()


def smooth_rho(th):
    return 0.05 + 0.6 * np.cos(th) ** 12


def bin_average(fn, n=N, m=64):
    x, w = np.polynomial.legendre.leggauss(m)
    e = theta_h_edges(n)
    pts = e[:-1, None] + (e[1:] - e[:-1])[:, None] * 0.5 * (x + 1)
    return (fn(pts) * 0.5 * w).sum(1)


@pytest.mark.parametrize("o", [0, 10, 45, 80, 89])
def test_radiance_smooth_rho_matches_brute_force(metric, o):
    rho = np.repeat(bin_average(smooth_rho)[:, None], 3, axis=1)
    ours = metric.radiance(rho)[o, 0]
    ref = brute_force_radiance(smooth_rho, metric.theta_o[o])
    # rho piecewise constant vs smooth: O(dtheta^2) difference, well below 1e-3 here
    assert ours == pytest.approx(ref, rel=1e-3)


def test_radiance_smooth_rho_normal_frame(metric):
    rho = np.repeat(bin_average(smooth_rho)[:, None], 3, axis=1)
    o = 30
    ref = brute_force_radiance_normal_frame(smooth_rho, metric.theta_o[o], n_t=1500, n_p=1500)
    # first-order convergence near the singular point: 5.6e-4 at 1500^2, 3.8e-4 at 3000^2
    assert metric.radiance(rho)[o, 1] == pytest.approx(ref, rel=2e-3)


@pytest.mark.parametrize("o", [3, 40, 75])
def test_narrow_lobe_on_the_diagonal(metric, o):
    """A 2-bin-wide lobe centred on theta_h = theta_o, where the kernel is singular.

    Compared as the same piecewise-constant function: the brute force looks up the bin of
    its exact theta_h, so only quadrature error remains."""
    centre = metric.theta_o[o]
    lobe_bins = np.exp(-(((theta_h_midpoints(N) - centre) / (2 * DELTA)) ** 2))

    def piecewise(th):
        return lobe_bins[np.minimum((th / DELTA).astype(int), N - 1)]

    ours = metric.A[o] @ lobe_bins
    ref = brute_force_radiance(piecewise, centre, n_a=3000, n_b=800)
    assert ours == pytest.approx(ref, rel=1e-3)  # measured 1e-4 .. 1.5e-4
    # sampling the kernel at bin centres instead of integrating it would be badly wrong there:
    # the diagonal bin alone carries a large share of the lobe's radiance
    assert metric.A[o, o] * lobe_bins[o] > 0.2 * ours


def test_white_sphere_centre_is_one():
    # exactly theta_o = 0, all bins: the normalised value is 1 (unnormalised 2 + pi/2)
    k = oof.one_over_f_kernel([0.0], theta_h_edges(N), normalise=False)
    assert k.sum() / np.pi == pytest.approx(2 + np.pi / 2, rel=1e-10)
    m = OneOverFMetric()
    rad = m.radiance(lambert([1.0, 1.0, 1.0]))
    assert rad[0] == pytest.approx([1.0, 1.0, 1.0], rel=1e-3)
    assert np.all(np.diff(rad[:, 0]) < 0)  # the matte sphere darkens towards the rim


def test_sample_weights_are_the_projected_area(metric):
    assert metric.sample_weights.sum() == pytest.approx(np.pi, rel=1e-3)
    np.testing.assert_allclose(
        metric.sample_weights, 2 * np.pi * np.sin(metric.theta_o) * np.cos(metric.theta_o) * DELTA
    )


def reference_distance(metric, rho1, rho2):
    """Image by einsum, CIELAB by colour-science, weighted L_p: independent of the fast path.

    rho1, rho2 : (..., n, 3), the same leading shape; a channel-shared or per-channel operator.
    """
    op = np.broadcast_to(metric.operator, (3,) + metric.operator.shape[1:])
    img1 = np.einsum("cst,...tc->...sc", op, rho1)
    img2 = np.einsum("cst,...tc->...sc", op, rho2)
    srgb = colour.RGB_COLOURSPACES["sRGB"]

    def lab(img):
        xyz = colour.RGB_to_XYZ(img, srgb, apply_cctf_decoding=False)
        xyz = colour.adaptation.chromatic_adaptation_VonKries(
            xyz, colour.xy_to_XYZ(D65_XY), colour.xy_to_XYZ(D50_XY), transform="Bradford"
        )
        return colour.XYZ_to_Lab(xyz, illuminant=D50_XY)

    de = colour.delta_E(lab(img1), lab(img2), method="CIE 1976")
    return (np.sum(metric.sample_weights * de**metric.p, axis=-1)) ** (1 / metric.p)


def random_curves(rng, shape=()):
    rd = rng.uniform(0, 0.9, size=shape + (3,))
    rs = rng.uniform(0, 0.5, size=shape + (3,))
    alpha = rng.uniform(0.02, 0.4, size=shape)
    return ward(rd, rs, alpha)


@pytest.mark.parametrize("name", ["1/f", "point", "theta-h-l2"])
def test_distance_matches_independent_evaluation(name):
    m = get_metric(name)
    rng = np.random.default_rng(3)
    a, b = random_curves(rng), random_curves(rng)
    assert float(m.distance(a, b)) == pytest.approx(reference_distance(m, a, b), rel=1e-9)


def _small_environment_metric():
    from gamut.envmap import EnvMap, texel_directions
    from gamut.metric import EnvironmentMetric

    d = texel_directions(32, 64)
    sky = 0.2 + 0.8 * np.clip(d[..., 1], 0, 1)[..., None] * np.array([0.5, 0.8, 1.0])
    sun = np.exp(-((d @ np.array([0.3, 0.8, 0.52]) - 1) / 0.02) ** 2)[..., None] * 50.0
    return EnvironmentMetric(EnvMap(sky + sun, name="test-sky"), size=12, env_width=64)


@pytest.mark.parametrize("name", ["1/f", "point", "theta-h-l2", "environment"])
def test_batched_distance_matches_independent_evaluation(name):
    """Batches longer than one work chunk (2048 pairs of 90 samples), with dark curves (f's
    linear segment), identical pairs and a per-channel operator (environment), against
    colour-science pair by pair: float64 within 1e-12 relative, float32 within 2e-5."""
    m = _small_environment_metric() if name == "environment" else get_metric(name)
    rng = np.random.default_rng(11)
    a, b = random_curves(rng, (2500,)), random_curves(rng, (2500,))
    a[:200] *= 1e-3  # L* below 8: the linear segment of f on one side ...
    b[100:200] *= 1e-3  # ... and on both
    b[-5:] = a[-5:]
    ref = reference_distance(m, a, b)
    assert np.all(ref[-5:] == 0) and np.all(ref[:-5] > 0)
    got = m.distance(a, b)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(m.distance(a, b, dtype=np.float32), ref, rtol=2e-5, atol=1e-6)
    # the dark curves really reach f's linear segment: Y/Yw below (6/29)^3 somewhere
    op = np.broadcast_to(m.operator, (3,) + m.operator.shape[1:])
    y = np.einsum("cst,btc->bsc", op, a[:200]) @ XYZN_D50_FROM_LINEAR_SRGB[1]
    assert np.mean(y < (6 / 29) ** 3) > 0.5


def test_identity_symmetry_triangle_broadcasting(metric):
    rng = np.random.default_rng(4)
    x = random_curves(rng, (5,))
    y = random_curves(rng, (4,))
    z = random_curves(rng, (3,))
    assert np.all(metric.distance(x, x) == 0)
    dxy = metric.distance(x[:, None], y[None, :])
    assert dxy.shape == (5, 4)
    np.testing.assert_allclose(dxy, metric.distance(y[:, None], x[None, :]).T, rtol=1e-12)
    loop = np.array([[metric.distance(xi, yj) for yj in y] for xi in x])
    np.testing.assert_allclose(dxy, loop, rtol=1e-12)
    dyz = metric.distance(y[:, None], z[None, :])
    dxz = metric.distance(x[:, None], z[None, :])
    # weighted L_p of a metric obeys the triangle inequality exactly
    assert np.all(dxz[:, None, :] <= dxy[:, :, None] + dyz[None, :, :] + 1e-9)
    assert np.all(dxy > 0)


def test_image_and_perceptual_shapes(metric):
    rng = np.random.default_rng(5)
    x = random_curves(rng, (2, 3))
    assert metric.image(x).shape == (2, 3, N, 3)
    lab = metric.perceptual(x)
    assert lab.shape == (2, 3, N, 3)
    np.testing.assert_allclose(metric.distance_perceptual(lab[0], lab[1]), metric.distance(x[0], x[1]), rtol=1e-12)
    img = metric.image(x)
    np.testing.assert_allclose(metric.distance_images(img[0], img[1]), metric.distance(x[0], x[1]), rtol=1e-12)


def test_lambertian_albedo_distance_grows(metric):
    grey = [lambert([a, a, a]) for a in (0.2, 0.4, 0.8)]
    d1 = metric.distance(grey[0], grey[1])
    d2 = metric.distance(grey[0], grey[2])
    assert 0 < d1 < d2


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.full((N, 3), np.nan), "non-finite"),
        (-np.ones((N, 3)), "negative"),
        (np.ones((N, 2)), "shape"),
        (np.ones((45, 3)), "bins"),
    ],
)
def test_bad_curves_raise(metric, bad, match):
    with pytest.raises(ValueError, match=match):
        metric.distance(bad, np.ones((N, 3)))
    with pytest.raises(ValueError, match=match):
        metric.image(bad)


def test_registry():
    assert set(METRICS) >= {"1/f", "one-over-f", "point", "theta-h-l2", "cosine", "environment"}
    assert METRICS["1/f"] is METRICS["one-over-f"]
    assert get_metric("one-over-f", p=2).p == 2
    with pytest.raises(ValueError, match="unknown metric"):
        get_metric("nope")
    with pytest.raises(ValueError, match="p"):
        get_metric("1/f", p=0.5)


# ---------------------------------------------------------------------------------- cache


def test_cache_second_construction_loads_from_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("PRINTERD_CACHE", str(tmp_path))
    oof.clear_memo()
    builds, loads = oof.STATS["builds"], oof.STATS["loads"]
    m1 = OneOverFMetric(n_theta=30)
    assert oof.STATS["builds"] == builds + 1
    files = list(tmp_path.glob("*n30*"))
    assert len(files) == 1
    m2 = OneOverFMetric(n_theta=30)  # memoised in-process: nothing happens
    assert (oof.STATS["builds"], oof.STATS["loads"]) == (builds + 1, loads)
    oof.clear_memo()
    m3 = OneOverFMetric(n_theta=30)  # from disk, no integration
    assert (oof.STATS["builds"], oof.STATS["loads"]) == (builds + 1, loads + 1)
    np.testing.assert_array_equal(m1.A, m3.A)
    assert m2.A is m1.A
    np.testing.assert_allclose(one_over_f_matrix(30, use_cache=False), m1.A, rtol=0, atol=0)
    oof.clear_memo()


@pytest.mark.parametrize("damage", ["truncate", "garbage", "flip"])
def test_corrupt_cache_is_rebuilt(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("PRINTERD_CACHE", str(tmp_path))
    oof.clear_memo()
    good = OneOverFMetric(n_theta=20).A.copy()
    (path,) = tmp_path.glob("*n20*")
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    elif damage == "garbage":
        path.write_bytes(b"not a cache file")
    else:  # valid archive, one array byte changed: only the checksum can tell
        import io

        with np.load(io.BytesIO(bytes(data))) as npz:
            arr, digest = npz["array"].copy(), npz["sha256"]
        arr[3, 4] *= 1.5
        with open(path, "wb") as fh:
            np.savez(fh, array=arr, sha256=digest)
    oof.clear_memo()
    builds = oof.STATS["builds"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        again = OneOverFMetric(n_theta=20).A
    assert oof.STATS["builds"] == builds + 1
    assert any("cache file" in str(w.message) for w in caught)
    np.testing.assert_array_equal(again, good)
    oof.clear_memo()
    loads = oof.STATS["loads"]
    np.testing.assert_array_equal(OneOverFMetric(n_theta=20).A, good)  # rewritten, now trusted
    assert oof.STATS["loads"] == loads + 1
    oof.clear_memo()


def test_cache_directory_resolution(tmp_path, monkeypatch):
    from gamut.metric.cache import cache_dir

    monkeypatch.delenv("PRINTERD_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_dir() == tmp_path / "printerd"
    monkeypatch.setenv("PRINTERD_CACHE", str(tmp_path / "x"))
    assert cache_dir() == tmp_path / "x"


# ---------------------------------------------------------------------------------- properties

_unit = st.floats(0.0, 1.0, allow_nan=False)
_ward_params = st.tuples(
    st.tuples(_unit, _unit, _unit), st.floats(0.0, 0.6), st.floats(0.02, 0.5)
)


@settings(max_examples=25, deadline=None)
@given(_ward_params, _ward_params)
def test_distance_properties_on_ward_curves(pa, pb):
    m = get_metric("1/f")
    a = ward([0.9 * c for c in pa[0]], [pa[1]] * 3, pa[2])
    b = ward([0.9 * c for c in pb[0]], [pb[1]] * 3, pb[2])
    dab = float(m.distance(a, b))
    assert dab >= 0
    assert dab == pytest.approx(float(m.distance(b, a)), rel=1e-12, abs=1e-12)
    assert float(m.distance(a, a)) == 0.0
    d32 = float(m.distance(a, b, dtype=np.float32))
    assert d32 == pytest.approx(dab, rel=1e-3, abs=1e-3)
