"""Comparison pictures: target spheres beside their gamut projections under several metrics.

``python -m gamut.compare --materials chrome,gold-metallic-paint --metrics 1/f,point,theta-h-l2
--env ENV.hdr --out DIR`` projects each MERL material onto the ink set with each metric and
renders, for each material, one PNG: columns are the target and its projection under each
metric, rows are the sphere under the 1/f environment, under a point light at the camera, and
under the real HDR map (the paper's figures 4-7, Pereira & Rusinkiewicz 2012, section 4.4).
``--subsets all,no-foil`` repeats it on restricted gamuts (figure 7: aluminium without foil
inks; figure 6: ``diffuse-only``). ``--preset paper`` runs those figures' set. A
``summary.csv`` lists, per material, subset and metric, the distance reached under every
metric.

The data folder (``merl/``, ``envmaps/``) is ``--data``, else ``$PRINTERD_DATA``, else the
``shared/data`` folder beside the repository checkout.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, figures 4-7.
"""

from __future__ import annotations

import csv
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cli import ArgumentParser, atomic_output, run_command
from .inks import InkSet, InkSetError, load_inkset
from .metric import EnvironmentMetric, get_metric
from .project import ProjectionError, project
from .render import encode_srgb8, sphere_image

__all__ = ["ComparisonJob", "PRESETS", "data_folder", "compare_material", "main"]


@dataclass(frozen=True)
class ComparisonJob:
    """One picture: a material projected onto a (sub)gamut under several metrics."""

    material: str
    subset: str
    metrics: tuple[str, ...]


#: Named job lists; "paper" follows the paper's figures 4 (metrics on MERL materials),
#: 6 (diffuse-only gamut) and 7 (aluminium without foils).
PRESETS: dict[str, tuple[ComparisonJob, ...]] = {
    "paper": (
        ComparisonJob("gold-metallic-paint", "all", ("1/f", "theta-h-l2", "point")),
        ComparisonJob("blue-metallic-paint", "all", ("1/f", "theta-h-l2", "point")),
        ComparisonJob("chrome", "all", ("1/f", "theta-h-l2", "point")),
        ComparisonJob("red-plastic", "all", ("1/f", "cosine", "point")),
        ComparisonJob("green-metallic-paint2", "diffuse-only", ("1/f", "point")),
        ComparisonJob("aluminium", "no-foil", ("1/f", "theta-h-l2", "point")),
    ),
}


def data_folder(given: str | Path | None = None) -> Path:
    """The reference data folder: ``given``, else ``$PRINTERD_DATA``, else ``shared/data`` beside the checkout."""
    if given:
        return Path(given)
    env = os.environ.get("PRINTERD_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "shared" / "data"


def _gamut(inks: InkSet, subset: str) -> InkSet:
    if subset == "all":
        return inks
    if subset == "no-foil":
        return inks.without("silver", "gold")
    return inks.subset(predicate=subset)


def compare_material(rho: np.ndarray, inks: InkSet, metrics: tuple[str, ...], env: EnvironmentMetric | None,
                     size: int = 128) -> tuple[list[list[np.ndarray]], list[str], list[str], dict[str, dict[str, float]]]:
    """Render target and projections; returns (tiles[row][col], row labels, column labels, distances).

    ``distances[metric_used][metric_measured]`` is the distance of the projection made with
    ``metric_used`` from the target, measured with ``metric_measured``.
    """
    # on the ink set's theta_h grid (a measured or resampled set need not have 90 bins)
    metric_objs = {name: get_metric(name, n_theta=inks.n_theta) for name in metrics}
    curves = [("target", rho)]
    distances: dict[str, dict[str, float]] = {}
    for name, m in metric_objs.items():
        res = project(rho, inks, m, method="batched")
        mixed = res.mixed_curves(inks)
        curves.append((name, mixed))
        distances[name] = {k: float(mm.distance(mixed, rho)) for k, mm in metric_objs.items()}
    views: list[tuple[str, object]] = [("1/f environment", "1/f"), ("point light", "point")]
    if env is not None:
        views.append((f"{Path(getattr(env.envmap, 'name', 'environment')).name}", env))
    tiles = [[sphere_image(c, view, size) for _, c in curves] for _, view in views]
    return tiles, [v for v, _ in views], [f"{n}" if n == "target" else f"mapped: {n}" for n, _ in curves], distances


def _figure(path: Path, title: str, tiles, rows, cols) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), len(cols), figsize=(2.0 * len(cols), 2.0 * len(rows) + 0.4), squeeze=False)
    for i, row in enumerate(tiles):
        for j, tile in enumerate(row):
            ax = axes[i][j]
            ax.imshow(encode_srgb8(tile))
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(cols[j], fontsize=8)
            if j == 0:
                ax.set_ylabel(rows[i], fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_output(path) as tmp:  # a failure or Ctrl-C leaves no truncated PNG at path
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def run_jobs(jobs: list[ComparisonJob], data: Path, out: Path, inkset: str = "alps-reference",
             env_path: Path | None = None, size: int = 128) -> list[Path]:
    """Render every job into ``out``; returns the PNGs written (and writes ``summary.csv``)."""
    from .merl import read_merl_slice

    for job in jobs:  # fail before any expensive work
        slice_path = data / "merl" / f"{job.material}.slice"
        if not slice_path.is_file():
            raise FileNotFoundError(f"{job.material}: no MERL slice {slice_path.name} in {data / 'merl'}")
    out.mkdir(parents=True, exist_ok=True)
    inks = load_inkset(inkset)
    env = EnvironmentMetric(env_path, n_theta=inks.n_theta, size=size) if env_path is not None else None
    written, summary = [], []
    for job in jobs:
        rho = read_merl_slice(data / "merl" / f"{job.material}.slice", inks.n_theta)
        gamut = _gamut(inks, job.subset)
        tiles, rows, cols, dist = compare_material(rho, gamut, job.metrics, env, size)
        suffix = "" if job.subset == "all" else f"-{job.subset}"
        path = out / f"{job.material}{suffix}.png"
        _figure(path, f"{job.material} on {gamut.name} ({len(gamut)} inks)", tiles, rows, cols)
        written.append(path)
        for used, row in dist.items():
            for measured, value in row.items():
                summary.append([job.material, job.subset, used, measured, f"{value:.6g}"])
    with atomic_output(out / "summary.csv") as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["material", "subset", "projected_with", "measured_with", "distance"])
        w.writerows(summary)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m gamut.compare", description=__doc__.split("\n\n")[0])
    parser.add_argument("--materials", default="chrome,gold-metallic-paint", help="comma-separated MERL names")
    parser.add_argument("--metrics", default="1/f,point,theta-h-l2", help="comma-separated metric names")
    parser.add_argument("--subsets", default="all", help="comma-separated: all, no-foil, diffuse-only, no-finish")
    parser.add_argument("--preset", choices=sorted(PRESETS), help="a named job list (overrides the three above)")
    parser.add_argument("--env", type=Path, help="HDR lat-long map for the third row (default: envmaps/uffizi.hdr)")
    parser.add_argument("--data", help="reference data folder (merl/, envmaps/)")
    parser.add_argument("--inkset", default="alps-reference", help="shipped ink-set name or file")
    parser.add_argument("--size", type=int, default=128, help="sphere size in pixels")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    args = parser.parse_args(argv)
    data = data_folder(args.data)
    if args.preset:
        jobs = list(PRESETS[args.preset])
    else:
        metrics = tuple(m for m in args.metrics.split(",") if m)
        jobs = [ComparisonJob(mat, sub, metrics) for mat in args.materials.split(",") if mat
                for sub in args.subsets.split(",") if sub]
    env = args.env
    if env is None and (data / "envmaps" / "uffizi.hdr").is_file():
        env = data / "envmaps" / "uffizi.hdr"

    def body() -> None:
        for p in run_jobs(jobs, data, args.out, args.inkset, env, args.size):
            print(p)

    return run_command("python -m gamut.compare", body, bad_input=(InkSetError, ProjectionError))

if __name__ == "__main__":
    sys.exit(main())
