"""Validation of the 1/f metric against real environments (Pereira and Rusinkiewicz 2012, 4.1).

``python -m gamut.validate [--data DIR] [--out DIR]``

For every pair of MERL materials (theta_h curves read with :mod:`gamut.merl`) the distance is
computed under the 1/f metric, the point light, the two analytic baselines (theta_h L_2 and
the cosine metric) and the sphere rendered in each real HDR environment of ``envmaps/``. The
metrics are then compared by the Pearson and Spearman correlations of their pairwise
distances, as in the paper's figure 3: the paper found the 1/f metric to agree with real
environments about as well as they agree with each other, and the point light clearly worse.

Writes ``OUT/validation.md`` (tables and discussion) and ``OUT/figures/validation-scatter.png``.
Default data: ``$PRINTERD_DATA``, else the ``shared/data`` folder beside the checkout; default
output: the repository's ``docs/``.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from common.atomic import atomic_file, check_file_target, write_text
from gamut.merl import read_merl_slice
from gamut.metric import EnvironmentMetric, LinearImageMetric, get_metric
from gamut.reflectance import N_THETA

__all__ = ["ValidationResult", "default_data_dir", "pearson", "spearman", "pairwise_distances", "run_validation", "main"]

REPO = Path(__file__).resolve().parent.parent
#: Analytic metrics compared with the real environments (registry names).
ANALYTIC = ("1/f", "point", "theta-h-l2", "cosine")


@dataclass
class ValidationResult:
    """Pairwise distances and their correlations.

    Attributes
    ----------
    materials : list of str
    metrics : list of str
        Analytic metric names, then ``env:<map>`` for each environment.
    environments : list of str
        The ``env:<map>`` names (real environments).
    pairs : ndarray (P, 2)
        Material index pairs i < j.
    distances : ndarray (M, P)
        ``distances[k, q]`` = metric k on pair q.
    pearson, spearman : ndarray (M, M)
    seconds : float
        Wall time.
    files : list of Path
        Written files.
    """

    materials: list[str]
    metrics: list[str]
    environments: list[str]
    pairs: NDArray[np.int64]
    distances: NDArray[np.float64]
    pearson: NDArray[np.float64]
    spearman: NDArray[np.float64]
    seconds: float = 0.0
    files: list[Path] = field(default_factory=list)
    #: Mean Pearson / Spearman correlation with the real environments when every environment
    #: is exposed by its white matte sphere's *centre* instead of its mean (robustness check).
    centre_exposure: dict[str, tuple[float, float]] = field(default_factory=dict)

    def mean_with_environments(self, which: str = "pearson") -> dict[str, float]:
        """Mean correlation of each metric with the real environments other than itself."""
        corr = getattr(self, which)
        env_idx = [self.metrics.index(e) for e in self.environments]
        out = {}
        for k, name in enumerate(self.metrics):
            others = [j for j in env_idx if j != k]
            out[name] = float(np.mean(corr[k, others])) if others else float("nan")
        return out


def default_data_dir() -> Path:
    """``$PRINTERD_DATA``, else ``shared/data`` beside the checkout (may not exist)."""
    env = os.environ.get("PRINTERD_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def pearson(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pearson correlation matrix of the rows of ``d`` (M, P)."""
    return np.corrcoef(d)


def _ranks(x: NDArray[np.float64]) -> NDArray[np.float64]:
    from scipy.stats import rankdata

    return rankdata(x, axis=-1)


def spearman(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Spearman rank correlation matrix of the rows of ``d`` (Pearson of the ranks, ties averaged)."""
    return np.corrcoef(_ranks(d))


def _load_materials(merl_dir: Path, limit: int | None, n_theta: int) -> tuple[list[str], NDArray]:
    files = sorted(merl_dir.glob("*.slice"))
    if not files:
        raise FileNotFoundError(f"no MERL .slice files in {merl_dir}")
    if limit is not None:
        files = files[:limit]
    return [f.stem for f in files], np.stack([read_merl_slice(f, n_theta) for f in files])


def run_validation(
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    max_materials: int | None = None,
    max_maps: int | None = None,
    size: int = 64,
    env_width: int = 256,
    n_theta: int = N_THETA,
    log=print,
    refine: int = 8,
    refine_radius: float = 3.0,
) -> ValidationResult:
    """Compute distances and correlations, write the report and the scatter plot.

    Parameters
    ----------
    data_dir : path, optional
        Folder holding ``merl/`` and ``envmaps/`` (default :func:`default_data_dir`).
    out_dir : path, optional
        Where ``validation.md`` and ``figures/validation-scatter.png`` go (default ``docs/``).
    max_materials, max_maps : int, optional
        Use only the first materials / maps (alphabetically), for quick runs.
    size, env_width : int
        Environment metric image size and map working width.
    refine, refine_radius : int, float
        Adaptive sampling of the environment images near bright sources' highlights (see
        :class:`~gamut.metric.EnvironmentMetric`).
    """
    t0 = time.perf_counter()
    data = Path(data_dir) if data_dir is not None else default_data_dir()
    if not (data / "merl").is_dir() or not (data / "envmaps").is_dir():
        raise FileNotFoundError(
            f"reference data folder {data} must contain merl/ and envmaps/ "
            "(pass --data DIR or set PRINTERD_DATA)"
        )
    out = Path(out_dir) if out_dir is not None else REPO / "docs"
    for path in (out / "validation.md", out / "figures" / "validation-scatter.png"):
        check_file_target(path)  # before the long computation
    names, rho = _load_materials(data / "merl", max_materials, n_theta)
    if len(names) < 3:
        raise ValueError(f"need at least 3 materials for correlations, got {len(names)}")
    maps = sorted((data / "envmaps").glob("*.hdr"))
    if max_maps is not None:
        maps = maps[:max_maps]
    if not maps:
        raise FileNotFoundError(f"no .hdr maps in {data / 'envmaps'}")
    log(f"{len(names)} materials, {len(maps)} environments")
    metrics: list[tuple[str, LinearImageMetric]] = [(n, get_metric(n, n_theta=n_theta)) for n in ANALYTIC]
    for path in maps:
        t = time.perf_counter()
        m = EnvironmentMetric(
            path, n_theta=n_theta, size=size, env_width=env_width, refine=refine, refine_radius=refine_radius
        )
        metrics.append((m.name, m))
        log(f"  {m.name}: {m.n_samples} samples, operator in {time.perf_counter() - t:.1f} s")
    i, j = np.triu_indices(len(names), k=1)
    pairs = np.stack([i, j], axis=1)
    dist = np.stack([pairwise_distances(m, rho, i, j) for _, m in metrics])
    # Robustness to the exposure rule: the same environment operators rescaled so the white
    # matte sphere's centre pixel (not its mean) has luminance 1; only a scalar changes.
    alt = [pairwise_distances(_centre_exposed(m), rho, i, j) for _, m in metrics if isinstance(m, EnvironmentMetric)]
    result = ValidationResult(
        materials=names,
        metrics=[n for n, _ in metrics],
        environments=[n for n, _ in metrics if n.startswith("env:")],
        pairs=pairs,
        distances=dist,
        pearson=pearson(dist),
        spearman=spearman(dist),
    )
    result.centre_exposure = _alt_means(dist[: len(ANALYTIC)], np.array(alt), result.metrics)
    fig = out / "figures" / "validation-scatter.png"
    _scatter(result, fig)
    md = out / "validation.md"
    result.seconds = time.perf_counter() - t0
    write_text(md, _report(result, size=size, env_width=env_width, n_theta=n_theta, refine=refine, radius=refine_radius))
    result.files = [md, fig]
    log(f"wrote {md} and {fig} in {result.seconds:.1f} s")
    return result


def pairwise_distances(
    metric: LinearImageMetric, rho: NDArray[np.float64], i: NDArray[np.int64], j: NDArray[np.int64], chunk: int = 64
) -> NDArray[np.float64]:
    """``metric.distance(rho[i], rho[j])``, rendering each material's image only once."""
    per = metric.perceptual(rho)  # (M, S, 3)
    out = np.empty(len(i))
    for k in range(0, len(i), chunk):
        out[k : k + chunk] = metric.distance_perceptual(per[i[k : k + chunk]], per[j[k : k + chunk]])
    return out


def _centre_exposed(m: EnvironmentMetric) -> LinearImageMetric:
    from gamut.colour import SRGB_TO_XYZ_D65

    lum = SRGB_TO_XYZ_D65[1] @ (m.operator.sum(axis=2) / np.pi)  # white matte sphere, (S,)
    factor = 1.0 / lum[int(np.argmax(m.normals[:, 2]))]
    return LinearImageMetric(m.operator * factor, m.sample_weights, m.p, m.colour_space, name=m.name + "@centre")


def _alt_means(analytic: NDArray, envs: NDArray, names: list[str]) -> dict[str, tuple[float, float]]:
    """Mean Pearson and Spearman of each analytic metric (and each environment) with the
    centre-exposed environments (an environment against the others only)."""
    allm = np.concatenate([analytic, envs])
    pe, sp = pearson(allm), spearman(allm)
    na, ne = len(analytic), len(envs)
    out = {}
    for k in range(na + ne):
        cols = [na + e for e in range(ne) if na + e != k]
        key = names[k]
        out[key] = (float(np.mean(pe[k, cols])), float(np.mean(sp[k, cols])))
    return out


def _short(name: str) -> str:
    return name[4:] if name.startswith("env:") else name


def _scatter(res: ValidationResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = ["1/f", "point"]
    envs = res.environments
    fig, axes = plt.subplots(
        len(rows), len(envs), figsize=(1.45 * len(envs) + 0.6, 1.5 * len(rows) + 0.5), squeeze=False
    )
    d = res.distances / res.distances.mean(axis=1, keepdims=True)  # each metric scaled to mean 1
    lo, hi = max(d[d > 0].min(), 1e-3), d.max()
    for r, row in enumerate(rows):
        k = res.metrics.index(row)
        for c, env in enumerate(envs):
            e = res.metrics.index(env)
            ax = axes[r, c]
            ax.loglog(d[e], d[k], ".", ms=1.5, alpha=0.5, color="C0" if r == 0 else "C3", rasterized=True)
            ax.plot([lo, hi], [lo, hi], "k-", lw=0.5)
            ax.set_xlim(lo, hi)
            ax.set_ylim(lo, hi)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.minorticks_off()
            ax.text(0.04, 0.96, f"r={res.pearson[k, e]:.2f}\nρ={res.spearman[k, e]:.2f}", transform=ax.transAxes,
                    va="top", fontsize=6)
            if r == len(rows) - 1:
                ax.set_xlabel(_short(env), fontsize=6)
            if c == 0:
                ax.set_ylabel(row, fontsize=7)
    fig.suptitle("Pairwise MERL distances (each metric / its mean, log-log): analytic metric (y) vs real environment (x)",
                 fontsize=7)
    fig.tight_layout(pad=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _table(res: ValidationResult, corr: NDArray[np.float64]) -> str:
    names = [_short(n) for n in res.metrics]
    lines = ["| | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for k, n in enumerate(names):
        lines.append(f"| **{n}** | " + " | ".join(f"{v:.2f}" for v in corr[k]) + " |")
    return "\n".join(lines)


def _report(res: ValidationResult, size: int, env_width: int, n_theta: int, refine: int, radius: float) -> str:
    mp = res.mean_with_environments("pearson")
    ms = res.mean_with_environments("spearman")
    envs = res.environments
    env_p = np.array([mp[e] for e in envs])
    env_s = np.array([ms[e] for e in envs])
    summary = [
        "| metric | mean Pearson with real environments | mean Spearman | Pearson, centre exposure | Spearman, centre exposure |",
        "|---|---|---|---|---|",
    ]
    for n in res.metrics:
        cp, cs = res.centre_exposure.get(n, (float("nan"), float("nan")))
        summary.append(f"| {_short(n)} | {mp[n]:.3f} | {ms[n]:.3f} | {cp:.3f} | {cs:.3f} |")
    typical = envs[int(np.argmax(env_p))] if len(envs) else ""
    atypical = envs[int(np.argmin(env_p))] if len(envs) else ""
    rank_1f = int(np.sum(env_p > mp["1/f"]))
    verdict_1f = (
        f"The 1/f metric's mean Pearson correlation with the real environments is {mp['1/f']:.3f} "
        f"(Spearman {ms['1/f']:.3f}); the real environments agree with the other real environments "
        f"at {env_p.min():.3f} to {env_p.max():.3f} (median {np.median(env_p):.3f}; Spearman "
        f"{env_s.min():.3f} to {env_s.max():.3f}). {rank_1f} of the {len(envs)} real environments "
        f"agree with the others better than 1/f does."
    )
    verdict_pt = (
        f"The point light reaches {mp['point']:.3f} (Spearman {ms['point']:.3f}), "
        + ("below" if mp["point"] < mp["1/f"] else "above")
        + f" the 1/f metric and {'below' if mp['point'] < env_p.min() else 'within the range of'} "
        "the real environments."
    )
    k_f, k_p = res.metrics.index("1/f"), res.metrics.index("point")
    closer_point = [_short(e) for e in envs if res.pearson[k_p, res.metrics.index(e)] > res.pearson[k_f, res.metrics.index(e)]]
    closer = (
        f"Environments that agree better with the point light than with 1/f: {', '.join(closer_point)} "
        f"({len(closer_point)} of {len(envs)}); the others agree better with 1/f."
        if closer_point
        else f"Every one of the {len(envs)} real environments agrees better with 1/f than with the point light."
    )
    sunny = (
        " The paper reported beach (a sunny environment) agreeing well with 1/f; here the sunny"
        " `rooitou_park_1k` agrees better with the point light, so that observation is not"
        " reproduced with this map."
        if "rooitou_park_1k" in closer_point
        else ""
    )
    return f"""# Validation: the 1/f metric against real environments

Generated by `python -m gamut.validate` (do not edit by hand; rerun it). Paper: Pereira and
Rusinkiewicz, EGSR 2012, section 4.1 and figure 3.

## Setup

- **Materials**: {len(res.materials)} MERL BRDFs (theta_h curves from `gamut.merl.read_merl_slice`,
  {n_theta} bins), all {len(res.pairs)} unordered pairs.
- **Analytic metrics**: `1/f` (sphere in the 1/f environment, CIELAB, L4), `point` (point light
  at the camera, CIELAB, L4), `theta-h-l2` (CIELAB L2 over theta_h) and `cosine` (cosine-weighted
  L2 in RGB); see [metric.md](metric.md).
- **Real environments**: {len(envs)} HDR lat-long maps from the reference data's `envmaps/`
  ({', '.join(_short(e) for e in envs)}), each rendered as a {size}x{size} orthographic sphere
  image from the horizon, looking at the map's centre, with pixels within {radius:g} degrees of a
  bright source's highlight centre split into {refine}x{refine} samples (adaptive sampling, see
  the discussion), the map reduced to {env_width} x {env_width // 2} texels (area-weighted,
  energy kept); exposure set so that a white Lambertian sphere has mean luminance 1; CIELAB
  (D50), L4 over the image.
- **Correlations**: Pearson and Spearman of the pairwise distances between every two metrics.
  Run time {res.seconds:.0f} s.

![scatter](figures/validation-scatter.png)

Each panel: one point per material pair; x = distance in a real environment, y = distance under
the 1/f metric (top row) or the point light (bottom row), each metric divided by its mean
distance; log-log axes, the diagonal is perfect agreement; r = Pearson, ρ = Spearman.

## Summary

{chr(10).join(summary)}

(For a real environment the mean is over the *other* real environments. The last two columns
repeat the comparison with every environment exposed so that the white matte sphere's *centre*,
rather than its mean, has luminance 1: a check of how much the exposure rule matters.)

{verdict_1f}

{verdict_pt}

{closer}

Most typical real environment (best mean agreement with the others): `{_short(typical)}`;
most atypical: `{_short(atypical)}`.

## Pearson correlation

{_table(res, res.pearson)}

## Spearman correlation

{_table(res, res.spearman)}

## Discussion

The paper's claim is that the 1/f environment predicts real environments about as well as they
predict each other, and that the point light is clearly worse. The numbers above are what this
implementation measures on this data; compare the 1/f row with the spread among the real
environments, and the point-light row with both. Where an environment is dominated by a few
small intense sources (a sharp sun, studio lamps, grace's bright windows and lamps), its sphere
images behave like point-light images and its distances follow the point light more closely;
diffuse skies and interiors follow 1/f.{sunny}

Caveats that could move these numbers:

- The MERL data here are single slices at a fixed phi_d, reduced to theta_h curves at the
  smallest theta_d bins (see `gamut.merl`); grazing-angle and retro-reflective behaviour is lost,
  for every metric alike (the curves model only what the theta_h representation can).
- Image sampling matters for maps with small, intense sources (the sun, lamps). A glossy
  sphere's highlight of such a source is a few pixels wide, and under L4 those pixels dominate
  the distances of glossy and metallic pairs. On a plain point-sampled pixel grid the
  highlight is hit or missed depending on where the grid falls: for `rooitou_park_1k` (a sharp
  sun) the correlation with the 1/f metric was 0.967 at 48 px, 0.975 at 64, 0.705 at 96,
  0.756 at 160, 0.815 at 192 and 0.766 at 256 px, and `grace` went from 0.71 (48 px) to 0.84
  (128 px). The validation therefore refines adaptively: pixels near the highlight centre
  (normal = half vector) of any texel brighter than 20x the map's mean luminance are split
  into sub-pixel samples. With 64 px and 8x8, 16x16 or 24x24 splitting (radius 3 or 6 degrees,
  or 96 px), rooitou's distances agree with each other to a correlation >= 0.9998 (1/f
  correlation 0.759 .. 0.770), grace's to 1.0000 (0.825 .. 0.826): converged, unlike the plain
  grid. (Measured when the defaults were chosen.)
- The maps are reduced to {env_width} x {env_width // 2} texels: a sharp sun becomes a texel of
  {360 / env_width:.1f} degrees, which softens the highlights of mirror-like materials (chrome,
  metals) compared with a full-resolution render. Going from 256 to 512 texels wide (plain 64 px
  images) changed the mean correlations by less than 0.01.
- Exposure matters (CIELAB is non-linear): every environment is normalised by the same rule
  (white Lambertian mean luminance 1), the 1/f image by its white-sphere centre (= 1); other
  rules change the distances and somewhat the correlations.
- The paper used other probes (beach, kitchen, St Peter's...) and also Ward BRDFs and printer
  inks; only MERL materials and the maps in the reference folder are used here.
"""


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit status."""
    from .cli import ArgumentParser

    parser = ArgumentParser(prog="python -m gamut.validate", description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="reference data folder (merl/, envmaps/)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: docs/)")
    parser.add_argument("--materials", type=int, default=None, help="use only the first N materials")
    parser.add_argument("--maps", type=int, default=None, help="use only the first N environment maps")
    parser.add_argument("--size", type=int, default=64, help="environment sphere image size (pixels)")
    parser.add_argument("--refine", type=int, default=8, help="sub-pixel split near bright highlights (1: off)")
    parser.add_argument("--env-width", type=int, default=256, help="environment map working width")
    args = parser.parse_args(argv)
    from .cli import run_command

    def body() -> None:
        run_validation(args.data, args.out, args.materials, args.maps, args.size, args.env_width,
                       refine=args.refine)

    return run_command("python -m gamut.validate", body)


if __name__ == "__main__":
    sys.exit(main())
