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

from common.atomic import atomic_file, check_file_target

from .cli import ArgumentParser, check_memory, run_command
from .inks import InkSet, InkSetError, load_inkset
from .metric import EnvironmentMetric, get_metric
from .project import ProjectionError, project
from .envmap import EnvMap, read_envmap
from .proofsheet import LIGHT_LABELS, MIN_TILE, EnvironmentView, Tile, render_sphere, write_sheet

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


#: Working width of the HDR maps of the comparison sheets: 128 x 64 texels (a quarter of the
#: proof sheet's default work); the reflection of a mirror-like material is filtered over
#: about 1.4 degrees of half vector instead of 0.7, i.e. slightly softer.
_ENV_WIDTH = 128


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


def compare_material(rho: np.ndarray, inks: InkSet, metrics: tuple[str, ...], env: EnvironmentView | EnvMap | EnvironmentMetric | None,
                     size: int = MIN_TILE) -> tuple[list[list[Tile]], list[str], list[str], dict[str, dict[str, float]],
                                                    dict[str, dict[str, float]]]:
    """Render target and projections; returns (tiles[row][col], row labels, column labels,
    distances, distances under each row's light).

    Tiles are :class:`gamut.proofsheet.Tile` s (antialiased spheres; the environment row
    through a prefiltered :class:`gamut.proofsheet.EnvironmentView`); every projection's tile
    is captioned with its Delta E from the target under the light of its row: the 1/f metric,
    the point-light metric, and for the environment row an
    :class:`gamut.metric.EnvironmentMetric` of the same map (a 48 px sphere, the map at
    :data:`_ENV_WIDTH` texels wide), so each row says which projection is nearer there.
    ``distances[metric_used][metric_measured]`` is the distance of the projection made with
    ``metric_used`` from the target, measured with ``metric_measured``;
    ``under_light[row label][metric_used]`` the captions' values.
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
    views: list[tuple[str, object]] = [(LIGHT_LABELS["1/f"], "1/f"), (LIGHT_LABELS["point"], "point")]
    row_metrics = [get_metric("1/f", n_theta=inks.n_theta), get_metric("point", n_theta=inks.n_theta)]
    if env is not None:
        envmap = getattr(env, "envmap", env)
        if not isinstance(env, EnvironmentView):  # an EnvironmentMetric or the map itself
            env = EnvironmentView(envmap, size=size, n_theta=inks.n_theta, env_width=_ENV_WIDTH)
        views.append((Path(str(env.name)).stem, env))
        row_metrics.append(EnvironmentMetric(envmap, n_theta=inks.n_theta, env_width=_ENV_WIDTH))
    tiles = [[render_sphere(c, view, size) for _, c in curves] for _, view in views]
    under_light: dict[str, dict[str, float]] = {}
    for (label, _), short, metric, row in zip(views, ("1/f", "point", views[-1][0]), row_metrics, tiles):
        under_light[label] = {}
        for (name, c), tile in zip(curves, row):
            if name != "target":
                under_light[label][name] = float(metric.distance(c, rho))
                tile.caption = f"\u0394E {short} {under_light[label][name]:.2f}"
    return (tiles, [v for v, _ in views], [f"{n}" if n == "target" else f"mapped: {n}" for n, _ in curves], distances,
            under_light)


def _figure(path: Path, title: str, tiles, rows, cols, notes=()) -> None:
    write_sheet(path, tiles, rows, cols, title, list(notes))


def _suffix(job: ComparisonJob) -> str:
    return "" if job.subset == "all" else f"-{job.subset}"


def run_jobs(jobs: list[ComparisonJob], data: Path, out: Path, inkset: str = "alps-reference",
             env_path: Path | None = None, size: int = MIN_TILE) -> list[Path]:
    """Render every job into ``out``; returns the PNGs written (and writes ``summary.csv``)."""
    from .merl import read_merl_slice

    for job in jobs:  # fail before any expensive work
        slice_path = data / "merl" / f"{job.material}.slice"
        if not slice_path.is_file():
            raise FileNotFoundError(f"{job.material}: no MERL slice {slice_path.name} in {data / 'merl'}")
        check_file_target(out / f"{job.material}{_suffix(job)}.png")
    check_file_target(out / "summary.csv")
    out.mkdir(parents=True, exist_ok=True)
    inks = load_inkset(inkset)
    # built once (size^2 x n_theta operator), reused by every job
    env = (EnvironmentView(read_envmap(env_path), size=size, n_theta=inks.n_theta, env_width=_ENV_WIDTH)
           if env_path is not None else None)
    written, summary = [], []
    for job in jobs:
        rho = read_merl_slice(data / "merl" / f"{job.material}.slice", inks.n_theta)
        gamut = _gamut(inks, job.subset)
        tiles, rows, cols, dist, _ = compare_material(rho, gamut, job.metrics, env, size)
        path = out / f"{job.material}{_suffix(job)}.png"
        _figure(path, f"{job.material} on {gamut.name} ({len(gamut)} composites)", tiles, rows, cols,
                ["Columns: the MERL target and its projections onto the gamut under each metric; "
                 "\u0394E = distance from the target under the row's light."])
        written.append(path)
        for used, row in dist.items():
            for measured, value in row.items():
                summary.append([job.material, job.subset, used, measured, f"{value:.6g}"])
    with atomic_file(out / "summary.csv") as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["material", "subset", "projected_with", "measured_with", "distance"])
        w.writerows(summary)
    return written


#: Bytes per sphere pixel a comparison needs at most (see :func:`main`'s size check).
MEMORY_PER_PIXEL = 2400


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m gamut.compare", description=__doc__.split("\n\n")[0])
    parser.add_argument("--materials", default="chrome,gold-metallic-paint", help="comma-separated MERL names")
    parser.add_argument("--metrics", default="1/f,point,theta-h-l2", help="comma-separated metric names")
    parser.add_argument("--subsets", default="all", help="comma-separated: all, no-foil, diffuse-only, no-finish")
    parser.add_argument("--preset", choices=sorted(PRESETS), help="a named job list (overrides the three above)")
    parser.add_argument("--env", type=Path, help="HDR lat-long map for the third row (default: envmaps/uffizi.hdr)")
    parser.add_argument("--data", help="reference data folder (merl/, envmaps/)")
    parser.add_argument("--inkset", default="alps-reference", help="shipped ink-set name or file")
    parser.add_argument("--size", type=int, default=MIN_TILE, help=f"sphere size in pixels (at least {MIN_TILE})")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    args = parser.parse_args(argv)
    if args.size < MIN_TILE:
        print(f"python -m gamut.compare: --size {args.size}: proof-sheet tiles are at least {MIN_TILE} pixels",
              file=sys.stderr)
        return 2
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
        # Sphere images, per-pixel metric weights: measured peak ~1.1 kB per pixel of a
        # size x size sphere (tracemalloc, 128 px), doubled for the environment row.
        check_memory(MEMORY_PER_PIXEL * args.size ** 2, f"--size {args.size}")
        for p in run_jobs(jobs, data, args.out, args.inkset, env, args.size):
            print(p)

    return run_command("python -m gamut.compare", body, bad_input=(InkSetError, ProjectionError))

if __name__ == "__main__":
    sys.exit(main())
