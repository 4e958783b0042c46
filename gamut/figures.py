"""Render every svBRDF test case with every mapping method to PNG.

``python -m gamut.figures --out DIR [--size N] [--methods clip,compress,gradient,cluster]
[--cases gradient,noise,edge,...]`` writes, per case, ``<case>.png``: the target above the
mappings in the order of figure 9 of Pereira and Rusinkiewicz (2012) (compression, clipping,
gradient, cluster), each a cylinder under the 1/f environment above the same under a point
light (:func:`gamut.svbrdf.render.render_comparison`), and ``<case>-<method>.png`` for each
alone. The gradient method is skipped above 64 x 64 pixels (it is too slow there).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from gamut.render import write_png
from gamut.svbrdf import MAPPING_METHODS, map_svbrdf
from gamut.svbrdf.render import render_comparison
from gamut.testcases import all_cases

__all__ = ["FIGURE_ORDER", "render_case", "main"]

#: Methods top to bottom, as in the paper's figure 9.
FIGURE_ORDER = ("compress", "clip", "gradient", "cluster")
_GRADIENT_LIMIT = 64 * 64


def render_case(case, methods=FIGURE_ORDER, seed: int = 0) -> dict[str, np.ndarray]:
    """Linear renderings of the target and of each method's mapping of ``case``."""
    curves = case.curves()
    images = {"target": render_comparison(curves)}
    for method in methods:
        if method == "gradient" and curves.shape[0] * curves.shape[1] > _GRADIENT_LIMIT:
            continue
        result = map_svbrdf(curves, case.inkset, method=method, seed=seed)
        images[method] = render_comparison(result.mapped_curves())
    return images


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gamut.figures", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--size", type=int, default=32, help="case width in pixels (default 32)")
    parser.add_argument("--methods", default=",".join(FIGURE_ORDER))
    parser.add_argument("--cases", default=None, help="comma-separated case names (default all)")
    parser.add_argument("--exposure", type=float, default=0.7)
    args = parser.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in MAPPING_METHODS]
    if unknown:
        print(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(MAPPING_METHODS)}", file=sys.stderr)
        return 2
    if args.size < 4:
        print("--size must be at least 4", file=sys.stderr)
        return 2
    cases = all_cases(args.size)
    if args.cases:
        wanted = args.cases.split(",")
        missing = [c for c in wanted if c not in cases]
        if missing:
            print(f"unknown case(s) {', '.join(missing)}; known: {', '.join(cases)}", file=sys.stderr)
            return 2
        cases = {k: cases[k] for k in wanted}
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file of that name, no permission
        print(f"--out {args.out}: cannot create the folder: {exc.strerror or exc}", file=sys.stderr)
        return 2
    for name, case in cases.items():
        images = render_case(case, methods)
        for label, img in images.items():
            write_png(args.out / f"{name}-{label}.png", img, exposure=args.exposure)
        sep = np.zeros((3,) + next(iter(images.values())).shape[1:])
        sep[..., 1] = 1.0  # the paper's green line below the target
        stacked = [images["target"], sep] + [x for k, v in images.items() if k != "target" for x in (v, sep * 0)]
        write_png(args.out / f"{name}.png", np.concatenate(stacked[:-1]), exposure=args.exposure)
        print(f"{args.out / (name + '.png')}: {', '.join(images)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
