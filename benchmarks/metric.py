"""BRDF metrics: batched distance throughput, 1/f operator build and cache-load times."""

from __future__ import annotations

import os
import tempfile

import numpy as np

from benchmarks import median_time

__all__ = ["run"]


def _random_curves(rng: np.random.Generator, n_pairs: int, n_theta: int) -> tuple[np.ndarray, np.ndarray]:
    from gamut.reflectance import ward

    def one():
        rd = rng.uniform(0, 0.9, size=(n_pairs, 3))
        rs = rng.uniform(0, 0.5, size=(n_pairs, 3))
        alpha = rng.uniform(0.02, 0.4, size=n_pairs)
        return ward(rd, rs, alpha, n_theta=n_theta)

    return one(), one()


def _synthetic_env():
    """A sky gradient with a small bright sun (no reference data needed)."""
    from gamut.envmap import EnvMap, texel_directions

    d = texel_directions(128, 256)
    sky = 0.3 + 0.7 * np.clip(d[..., 1], 0, 1)[..., None] * np.array([0.6, 0.8, 1.0])
    sun = np.exp(-((d @ np.array([0.3, 0.8, 0.52]) - 1) / 0.002) ** 2)[..., None] * 200.0
    return EnvMap(sky + sun, name="synthetic-sky")


def _per_pair_loop(metric, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The plain numpy loop the batched distance is measured against: one pair at a time,
    image by a matrix-vector product, CIELAB by gamut.colour, weighted L_p."""
    from gamut.colour import XYZN_D50_FROM_LINEAR_SRGB, lab_from_xyzn

    op, w, p = metric.operator[0], metric.sample_weights, metric.p
    to_xyzn = XYZN_D50_FROM_LINEAR_SRGB.T
    out = np.empty(len(a))
    for i in range(len(a)):
        diff = lab_from_xyzn(op @ a[i] @ to_xyzn) - lab_from_xyzn(op @ b[i] @ to_xyzn)
        out[i] = (w @ np.sum(diff * diff, axis=1) ** (p / 2)) ** (1 / p)
    return out


def run(quick: bool = False) -> list[dict]:
    from gamut.metric import EnvironmentMetric, get_metric
    from gamut.metric import one_over_f as oof

    n_theta = 90
    n_pairs = 5_000 if quick else 100_000
    repeats = 1 if quick else 3
    rng = np.random.default_rng(0)
    a, b = _random_curves(rng, n_pairs, n_theta)
    rows: list[dict] = []

    def row(metric: str, measure: str, value: float, unit: str, notes: str = "") -> None:
        rows.append({"metric": metric, "measure": measure, "value": value, "unit": unit, "notes": notes})

    t = median_time(lambda: oof.one_over_f_matrix(n_theta, use_cache=False), repeats=repeats, warmup=0)
    row("1/f", "A build (cold, no cache)", t * 1e3, "ms", f"n_theta={n_theta}, target < 5000 ms")
    old = os.environ.get("PRINTERD_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["PRINTERD_CACHE"] = tmp
        try:
            oof.clear_memo()
            oof.one_over_f_matrix(n_theta)  # writes the cache file

            def load():
                oof.clear_memo()
                oof.one_over_f_matrix(n_theta)

            t = median_time(load, repeats=5 * repeats, warmup=1)
            row("1/f", "A load (disk cache)", t * 1e3, "ms", "target < 50 ms")
        finally:
            oof.clear_memo()
            if old is None:
                os.environ.pop("PRINTERD_CACHE", None)
            else:
                os.environ["PRINTERD_CACHE"] = old

    metrics = [(name, get_metric(name, n_theta=n_theta)) for name in ("1/f", "point", "theta-h-l2", "cosine")]
    env = _synthetic_env()
    EnvironmentMetric(env, n_theta=n_theta, size=4)  # compile (or load) the numba kernel first
    t = median_time(lambda: EnvironmentMetric(env, n_theta=n_theta), repeats=repeats, warmup=0)
    row("environment", "operator build", t * 1e3, "ms", "256x128 map, 48x48 sphere (1804 samples)")
    refined = EnvironmentMetric(env, n_theta=n_theta, size=64, refine=8, refine_radius=3.0)
    t = median_time(
        lambda: EnvironmentMetric(env, n_theta=n_theta, size=64, refine=8, refine_radius=3.0), repeats=repeats, warmup=0
    )
    row("environment", "operator build, adaptive", t * 1e3, "ms", f"64 px x 8 near the sun ({refined.n_samples} samples)")
    metrics.append(("environment", EnvironmentMetric(env, n_theta=n_theta)))
    # batched vs the per-pair loop, interleaved so that both see the same machine load
    one_over_f = metrics[0][1]
    k_loop = 200 if quick else 2_000
    ref = _per_pair_loop(one_over_f, a[:k_loop], b[:k_loop])
    batched = one_over_f.distance(a[:k_loop], b[:k_loop])
    if not np.allclose(batched, ref, rtol=1e-12, atol=0):
        raise AssertionError(f"batched 1/f distance differs from the loop by {np.max(np.abs(batched / ref - 1)):.3g}")
    ratios = []
    loop_rates = []
    for _ in range(repeats):
        t_loop = median_time(lambda: _per_pair_loop(one_over_f, a[:k_loop], b[:k_loop]), repeats=1, warmup=0)
        t_batch = median_time(lambda: one_over_f.distance(a, b), repeats=1, warmup=1)
        loop_rates.append(k_loop / t_loop)
        ratios.append((n_pairs / t_batch) / (k_loop / t_loop))
    row("1/f", f"distance, per-pair numpy loop ({k_loop} pairs, float64)", float(np.median(loop_rates)), "pairs/s",
        f"S={one_over_f.n_samples}")
    row("1/f", "distance, batched / per-pair loop (float64)", float(np.median(ratios)), "x",
        f"median of {repeats} interleaved runs ({', '.join(f'{r:.1f}' for r in ratios)}), target >= 10")
    for name, m in metrics:
        dtypes = (np.float64, np.float32) if m.colour_space == "lab" else (np.float64,)
        # the environment image has 20x more samples: a tenth of the batch keeps the run short
        k = n_pairs if name != "environment" else n_pairs // 10
        for dt in dtypes:
            t = median_time(lambda: m.distance(a[:k], b[:k], dtype=dt), repeats=repeats, warmup=1)
            row(
                name,
                f"distance, batch of {k} pairs ({np.dtype(dt).name})",
                k / t,
                "pairs/s",
                f"S={m.n_samples}" + (", target >= 200000" if name == "1/f" else ""),
            )
    return rows
