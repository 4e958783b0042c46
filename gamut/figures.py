"""The paper's svBRDF figures (Pereira and Rusinkiewicz 2012, figures 9-13) as proof sheets.

``python -m gamut.figures --out DIR [--figures 9,10,11,12,13] [--size N]`` maps each test case
of :mod:`gamut.testcases` with the methods the paper shows and writes one labelled sheet per
figure (:mod:`gamut.proofsheet`: rows = method and lighting, columns = case or gamut, each
tile the svBRDF on a cylinder, captions with the mean Delta E under the 1/f metric and the
share of the target's contrast kept; the gamut is stated under the grid):

``figure9.png``
    the three figure-9 cylinders on the paper's two-ink gamut (diffuse + specular), mapped by
    compression, clipping, the gradient method and the cluster method (:data:`FIGURE9_PARAMS`).
``figure10.png``, ``figure11.png``, ``figure13.png``
    target, clipping and the cluster method (the daemon's default, and the paper's parameters)
    on the figure's gamut (:data:`RESTRICTED`, stated in the sheet): figure 10 one that keeps
    both foils, figure 11 the paper's (every ink at 90 %) with a stand-in case where clipping
    loses half the contrast there, figure 13 the foil-less one.
``figure4-<material>.png`` ... ``figure7.png``
    the MERL comparisons of :mod:`gamut.compare` (figures 4-7: metrics, natural lighting, the
    diffuse-only gamut, aluminium without foils), when the reference data folder is there
    (``--data``, else as :func:`gamut.compare.data_folder`); skipped with a message if not.
``figure12.png``
    the dove clipped onto the progressively restricted gamuts of
    :func:`gamut.testcases.restricted_gamuts` (the paper's progression, which shows clipping
    only).
``figure12-beyond-the-paper.png``
    the cluster method on the restricted stages (:data:`FIGURE12_CLUSTER_GAMUTS`), which the
    paper does not show.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, section 6, figures 9-13.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.atomic import check_file_target
from gamut.cli import ArgumentParser, check_memory, run_command
from gamut.inks import InkSet, load_inkset
from gamut.metric import get_metric
from gamut.proofsheet import LIGHT_LABELS, MIN_TILE, Tile, render_cylinder_tile, write_sheet
from gamut.svbrdf import map_svbrdf
from gamut.svbrdf import contrast as C
from gamut.testcases import (SvbrdfCase, figure9_cases, figure10_case, figure11_case, figure12_case,
                             figure13_case, restricted_gamuts)

__all__ = ["FIGURE_ORDER", "FIGURE9_PARAMS", "CLUSTER_PARAMS", "PAPER_CLUSTER_PARAMS", "PAPER_OBJECTIVE", "RESTRICTED", "FigureSheet", "region_contrast", "region_delta_e",
           "restricted_case", "MERL_FIGURES", "merl_sheets", "figure9_sheet", "restricted_sheet", "FIGURE12_CLUSTER_GAMUTS", "figure12_sheet", "figure12_beyond_sheet", "figure_sheets", "PAIR_CLIP_KEEPS_UNDER", "PAIR_COUPLED_KEEP", "pair_geometry",
           "figure9_pair_rows", "build_figure", "main"]

#: Methods top to bottom, as in the paper's figure 9, then the cluster method at the figure's
#: own alpha (:data:`FIGURE9_PARAMS`) below the daemon's default.
FIGURE_ORDER = ("compress", "clip", "gradient", "cluster", "cluster-figure9")
#: The paper's objective: the cluster method without the default's per-region guard
#: (:mod:`gamut.svbrdf.guard`).
PAPER_OBJECTIVE = {"guard": None, "hue_guard": None}
#: Parameters of the coupled methods on figure 9 (docs/svbrdf-mapping.md: what alpha means).
FIGURE9_PARAMS = {"gradient": {"alpha": 3000.0}, "cluster": {"alpha": 64.0, **PAPER_OBJECTIVE}}
#: Parameters of the cluster method the figure tests use (the paper's objective): figures 10
#: and 11 the method's parameter defaults (alpha 4, 16 clusters, the CIELAB-image difference
#: term); figure 13 the paper's difference term, the metric of the BRDF differences
#: (``difference="reflectance"``), alpha 2, 16 clusters, chosen from a scan under the sums of
#: distances (docs/svbrdf-mapping.md; with the CIELAB-image differences clipping's loss is
#: barely recovered there, 6-12 % at alpha 1-256). The sheets show the daemon's default and
#: the paper's parameters (:data:`PAPER_CLUSTER_PARAMS`).
CLUSTER_PARAMS: dict[int, dict] = {
    10: {**PAPER_OBJECTIVE},
    11: {**PAPER_OBJECTIVE},
    13: {"alpha": 2.0, "n_clusters": 16, "difference": "reflectance", **PAPER_OBJECTIVE},
}

#: The paper's stated cluster parameters (figure captions: alpha and cluster count) with its
#: difference term, for a second cluster column on the sheets; its alphas are for its own
#: cluster sizes and gamuts, not calibrated to ours.
PAPER_CLUSTER_PARAMS: dict[int, dict] = {
    10: {"alpha": 50.0, "n_clusters": 25, "difference": "reflectance", **PAPER_OBJECTIVE},
    11: {"alpha": 250.0, "n_clusters": 10, "difference": "reflectance", **PAPER_OBJECTIVE},
    13: {"alpha": 1.25, "n_clusters": 25, "difference": "reflectance", **PAPER_OBJECTIVE},
}


def _params_note(params: dict) -> str:
    term = ("the paper's difference term d(Wx_u - Wx_v, y_u - y_v)" if params.get("difference") == "reflectance"
            else "difference term on the CIELAB images")
    return f"alpha {params['alpha']:g}, {term}, {params.get('n_clusters', 16)} clusters"


_LIGHTS = ("1/f", "point")


#: Figures 10-13: the gamut of each (a function of the reference ink set) and what it is, in
#: words for the sheet.
RESTRICTED: dict[int, tuple] = {
    10: (lambda inks: inks.without("magenta"),
         "alps-reference without magenta (silver and gold foil, cyan, yellow, black, white, finish)"),
    11: (lambda inks: inks, "all of alps-reference, every ink at 90 % (the paper's)"),
    12: (lambda inks: inks.subset(predicate="diffuse-only"), "alps-reference, diffuse inks only"),
    13: (lambda inks: inks.subset(predicate="no-foil"), "alps-reference without foils (silver, gold)"),
}


def restricted_case(number: int, size: int = 32, materials: str = "metals") -> tuple[SvbrdfCase, tuple[int, ...], str]:
    """Figure ``number`` (10-13)'s case on its gamut, the bases whose regions' contrast is
    measured, and the gamut's description. Figure 11: ``materials`` of
    :func:`gamut.testcases.figure11_case` (default the stand-in where clipping loses half)."""
    make, text = RESTRICTED[number]
    inks = make(load_inkset("alps-reference"))
    if number == 10:
        return figure10_case(size, size, inkset=inks), (0, 1), text
    if number == 11:
        return figure11_case(size, size, inkset=inks, materials=materials), (0, 1, 2), text
    if number == 12:
        case = figure12_case(size, size)
        return SvbrdfCase(case.name, case.basis_curves, case.weights, inks, case.basis_names,
                          case.description), (0, 1), text
    if number == 13:
        return figure13_case(size, size, inkset=inks), (0, 1), text
    raise KeyError(f"figure {number}: not one of {sorted(RESTRICTED)}")


def region_contrast(case: SvbrdfCase, curves: np.ndarray, bases=None, metric=None) -> float:
    """Mean distance between the mean curves of the regions where each of ``bases`` dominates
    the weights (regions under 5 % of the pixels left out): the contrast between materials."""
    metric = metric if metric is not None else get_metric("1/f")
    labels = np.argmax(case.weights, axis=-1)
    bases = range(case.weights.shape[-1]) if bases is None else bases
    means = [curves[labels == b].mean(axis=0) for b in bases if (labels == b).mean() > 0.05]
    if len(means) < 2:
        raise ValueError(f"{case.name}: fewer than two regions of the bases {tuple(bases)}")
    return float(np.mean([metric.distance(a, b) for a, b in itertools.combinations(means, 2)]))


def region_delta_e(case: SvbrdfCase, target: np.ndarray, mapped: np.ndarray, metric=None) -> dict[str, float]:
    """Mean per-pixel 1/f Delta E between ``target`` and ``mapped`` over the region where each
    basis dominates the weights (regions under 5 % of the pixels left out), by basis name: a
    region the mapping should keep (figure 13's black ground) changing colour shows here."""
    metric = metric if metric is not None else get_metric("1/f")
    labels = np.argmax(case.weights, axis=-1)
    d = metric.distance(target, mapped)
    return {case.basis_names[b]: float(d[labels == b].mean())
            for b in range(case.weights.shape[-1]) if (labels == b).mean() > 0.05}


@dataclass
class FigureSheet:
    """One figure: the grid for :func:`gamut.proofsheet.write_sheet` and what was measured."""

    name: str
    tiles: list
    rows: list
    cols: list
    title: str
    notes: list = field(default_factory=list)
    measures: dict = field(default_factory=dict)

    def write(self, folder: Path) -> Path:
        path = Path(folder) / f"{self.name}.png"
        write_sheet(path, self.tiles, self.rows, self.cols, self.title, self.notes)
        return path


def _tiles(curves: np.ndarray, caption: str = "") -> list[Tile]:
    """The (1/f, point) cylinder tiles of ``curves``, columns repeated to the minimum width."""
    k = max(1, -(-MIN_TILE // curves.shape[1]))
    wide = np.repeat(curves, k, axis=1)
    tiles = [render_cylinder_tile(wide, light, MIN_TILE) for light in _LIGHTS]
    tiles[0].caption = caption
    return tiles


def _mean_de(target, mapped, metric) -> float:
    return float(np.mean(metric.distance(target, mapped)))


def figure9_sheet(width: int = 32, height: int = 8, seed: int = 0) -> FigureSheet:
    """Figure 9: the three cylinders, every method, on the two-ink gamut."""
    metric = get_metric("1/f")
    cases = figure9_cases(width, height, seed=seed)
    rows_by: dict[str, list] = {}
    measures: dict = {}
    for cname, case in cases.items():
        target = case.curves()
        rows_by.setdefault("target", []).append(_tiles(target, "target"))
        for row in FIGURE_ORDER:
            method = "cluster" if row.startswith("cluster") else row
            params = FIGURE9_PARAMS[method] if row in ("gradient", "cluster-figure9") else {}
            mapped = map_svbrdf(target, case.inkset, method=method, seed=seed, **params).mapped_curves()
            if cname == "edge":
                e = case.edge_column
                kept = C.edge_contrast(mapped, metric, e) / C.edge_contrast(target, metric, e)
                extra = f", edge {100 * kept:.0f} %, halo {C.side_spread(mapped, metric, e):.1f}"
            else:
                kept = C.contrast_ratio(target, mapped, metric, step=max(width // 8, 1))
                extra = f", contrast {100 * kept:.0f} %"
            if cname == "noise":  # the out-of-gamut half's noise, which clipping loses entirely
                right = slice(width // 2, None)
                noise_kept = C.detail(mapped, metric, right) / C.detail(target, metric, right)
                extra += f", right-half noise {100 * noise_kept:.0f} %"
            de = _mean_de(target, mapped, metric)
            measures[(cname, row)] = {"delta_e": de, "kept": kept}
            if cname == "noise":
                measures[(cname, row)]["right_half_noise_kept"] = noise_kept
            rows_by.setdefault(row, []).append(_tiles(mapped, f"\u0394E {de:.1f}{extra}"))
    tiles, rows = [], []
    for key in ("target",) + FIGURE_ORDER:
        for li, light in enumerate(_LIGHTS):
            tiles.append([pair[li] for pair in rows_by[key]])
            label = {"cluster": "cluster (default)",
                     "cluster-figure9": f"cluster (alpha {FIGURE9_PARAMS['cluster']['alpha']:g})"}.get(key, key)
            rows.append(f"{label} \u00b7 {LIGHT_LABELS[light]}")
    notes = ["Gamut: convex combinations of a diffuse ink (Lambert 0.55) and a specular ink (Ward 0.04/0.25/0.06); "
             "the metals are out of it.",
             f"gradient alpha {FIGURE9_PARAMS['gradient']['alpha']:g} (quadratic difference term, grid-scaled); "
             f"cluster: the daemon's default, then alpha {FIGURE9_PARAMS['cluster']['alpha']:g}, 16 clusters; "
             "\u0394E = mean per pixel under the 1/f metric."]
    cols = ["specular \u2192 metallic", "noisy diffuse \u2192 specular \u2192 metallic", "bright | satin metal"]
    return FigureSheet("figure9", tiles, rows, cols, "Figure 9: four svBRDF mappings on the two-ink gamut",
                       notes, measures)


#: Figure 9 on the two-ink gamuts of its kind (:func:`figure9_pair_rows`): clipping keeps under
#: this share of the first cylinder's contrast, the gradient and cluster methods at least
#: :data:`PAIR_COUPLED_KEEP` of it, unless the pair's geometry cannot (:func:`pair_geometry`).
PAIR_CLIP_KEEPS_UNDER, PAIR_COUPLED_KEEP = 0.10, 0.40


def pair_geometry(case: SvbrdfCase, metric=None, step: int = 1) -> dict[str, float]:
    """What a two-ink gamut (diffuse, glossy) can keep of figure 9's first cylinder (glossy ->
    metal, clipped wholly onto the glossy ink).

    ``span``: the column contrast of a gradient across the whole gamut (glossy -> diffuse)
    over the target's: the most a map that crosses the gamut once can keep (more needs the
    map to go back and forth). ``cosine``: between the gamut's one direction (glossy - diffuse,
    as the paper's maps use diffuse ink on the left) and the lost difference (metal - glossy)
    in the metric's CIELAB rings, area-weighted: the share of the lost difference a
    difference-preserving term can follow along the gamut (none if <= 0)."""
    metric = metric if metric is not None else get_metric("1/f")
    glossy, metal = case.basis_curves
    diffuse = case.inkset.curves[0]
    t = (np.arange(case.shape[1]) + 0.5) / case.shape[1]
    across = ((1 - t)[:, None, None] * glossy + t[:, None, None] * diffuse)[None]
    span = C.column_contrast(across, metric, step) / C.column_contrast(case.curves()[:1], metric, step)
    pg, pd, pm = (metric.perceptual(x) for x in (glossy, diffuse, metal))
    w = metric.sample_weights[:, None]
    a, b = pg - pd, pm - pg
    cosine = float(np.sum(w * a * b) / np.sqrt(np.sum(w * a * a) * np.sum(w * b * b)))
    return {"span": float(span), "cosine": cosine}


def figure9_pair_rows(inkset: str | InkSet = "alps-reference", width: int = 16, height: int = 1,
                      seed: int = 0) -> list[dict]:
    """Figure 9's first cylinder on every pair of :func:`gamut.testcases.figure9_ink_pairs`:
    the contrast kept by clipping, the gradient method (:data:`FIGURE9_PARAMS`) and the cluster
    method (the daemon's default), with :func:`pair_geometry`, one dict per pair."""
    from gamut.testcases import figure9_ink_pairs, figure9_pair_case

    inks = load_inkset(inkset) if isinstance(inkset, str) else inkset
    metric = get_metric("1/f", n_theta=inks.n_theta)
    step = max(width // 8, 1)
    rows = []
    for diffuse, glossy in figure9_ink_pairs(inks, metric=metric):
        case = figure9_pair_case(inks, diffuse, glossy, width=width, height=height)
        target = case.curves()
        row = {"diffuse": diffuse, "glossy": glossy, **pair_geometry(case, metric, step)}
        for method in ("clip", "gradient", "cluster"):
            # the cluster method: the paper's objective at the default alpha (the guard would keep
            # the contrast of a region no more than 1.06x its clipping distance allows)
            params = {"clip": {}, "gradient": FIGURE9_PARAMS["gradient"], "cluster": PAPER_OBJECTIVE}[method]
            mapped = map_svbrdf(target, case.inkset, method=method, metric=metric, seed=seed,
                                **params).mapped_curves()
            row[method] = C.contrast_ratio(target, mapped, metric, step=step)
        rows.append(row)
    return rows


def _restricted_columns(number: int, case: SvbrdfCase, bases, metric, seed: int) -> tuple[list, dict]:
    target = case.curves()
    ct = region_contrast(case, target, bases, metric)
    maps = {"clip": map_svbrdf(target, case.inkset, method="clip", seed=seed),
            "cluster": map_svbrdf(target, case.inkset, method="cluster", seed=seed)}
    if number in PAPER_CLUSTER_PARAMS:
        maps["cluster-paper"] = map_svbrdf(target, case.inkset, method="cluster", seed=seed,
                                           **PAPER_CLUSTER_PARAMS[number])
    cols, measures = [_tiles(target, f"contrast {ct:.1f}")], {"target_contrast": ct}
    for name, result in maps.items():
        mapped = result.mapped_curves()
        c = region_contrast(case, mapped, bases, metric)
        de = _mean_de(target, mapped, metric)
        measures[name] = {"contrast": c, "delta_e": de, "region_delta_e": region_delta_e(case, target, mapped, metric),
                          "weights": result.weights}
        cols.append(_tiles(mapped, f"\u0394E {de:.1f}, contrast {100 * c / ct:.0f} %"))
    return cols, measures


_TITLES = {10: "Figure 10: copper and brass", 11: "Figure 11: darker inks, 25 % white mixed in",
           12: "Figure 12: a glossy dove on restricted gamuts", 13: "Figure 13: brass, mapped brass and black"}
_COLUMNS = {"clip": "clip", "cluster": "cluster (default)", "cluster-paper": "cluster (paper's alpha)"}


def restricted_sheet(number: int, size: int = 32, seed: int = 0) -> FigureSheet:
    """Figures 10, 11, 13: target, clipping, the cluster method with the daemon's default and
    with the paper's parameters (:data:`PAPER_CLUSTER_PARAMS`) on the figure's gamut; figure
    11 with both its materials (rows), the paper's stripes and the stand-in."""
    metric = get_metric("1/f")
    variants = [("paper", "paper's stripes"), ("metals", "stand-in: sharp metals")] if number == 11 else [(None, "")]
    tiles, rows, measures = [], [], {}
    for materials, label in variants:
        case, bases, text = (restricted_case(number, size, materials) if materials else restricted_case(number, size))
        cols, measures[materials] = _restricted_columns(number, case, bases, metric, seed)
        for li, light in enumerate(_LIGHTS):
            tiles.append([c[li] for c in cols])
            rows.append(f"{label} \u00b7 {LIGHT_LABELS[light]}" if label else LIGHT_LABELS[light])
    if number != 11:
        measures = measures[None]
    notes = [f"Gamut: {text} ({len(case.inkset)} composites).",
             f"Contrast = mean 1/f distance between the regions of "
             f"{'the three stripe materials' if number == 11 else ', '.join(case.basis_names[b] for b in bases)}; "
             f"cluster (default) = the daemon's default parameters; cluster (paper's alpha) = "
             f"{_params_note(PAPER_CLUSTER_PARAMS[number])}."]
    if number == 11:
        notes.append("On the paper's gamut clipping keeps most of the paper's stripes' contrast; the stand-in's "
                     "sharp metals (GGX 0.15, F0 1.0 / 0.7 / 0.4) clip to nearly one mix of silver foil and white.")
    if number == 13:  # the ground the target keeps black: does the mapping keep it?
        notes.append("\u0394E on the black ground: clip {:.1f}, cluster {:.1f}, paper's {:.1f}.".format(
            *(measures[m]["region_delta_e"]["black"] for m in ("clip", "cluster", "cluster-paper"))))
    cols = ["target"] + [_COLUMNS[k] for k in ("clip", "cluster", "cluster-paper")]
    return FigureSheet(f"figure{number}", tiles, rows, cols, _TITLES[number], notes, measures)


def _highlight_caption(curves: np.ndarray, inside: np.ndarray) -> str:
    # a half width of ~45 degrees is the colour filters' path-length fall-off, not a highlight
    peak, width = C.highlight(curves[inside].mean(axis=0))
    return f"peak {peak:.2f}/sr, half width {width:.1f}\u00b0" if width > 0 else "no peak"


#: Figure 12's gamuts the cluster method is run on, on the sheet beyond the paper (the paper
#: shows clipping only): the progression's restricted stages.
FIGURE12_CLUSTER_GAMUTS = ("no-foil", "diffuse-only")


def _figure12_base(size: int):
    base = figure12_case(size, size)
    return base, base.curves(), base.weights[..., 0] > 0.5


def _figure12_column(base, target, inside, inks, method, ct, metric, seed, **params):
    mapped = map_svbrdf(target, inks, method=method, seed=seed, **params).mapped_curves()
    c, de = region_contrast(base, mapped, (0, 1), metric), _mean_de(target, mapped, metric)
    col = _tiles(mapped, f"\u0394E {de:.1f}, contrast {100 * c / ct:.0f} %")
    col[1].caption = _highlight_caption(mapped, inside)
    return col, {"contrast": c, "delta_e": de, "highlight": C.highlight(mapped[inside].mean(axis=0))}


def _figure12_target(base, target, inside, metric):
    ct = region_contrast(base, target, (0, 1), metric)
    col = _tiles(target, f"contrast {ct:.1f}")
    col[1].caption = _highlight_caption(target, inside)
    return ct, col


def figure12_sheet(size: int = 32, seed: int = 0) -> FigureSheet:
    """Figure 12: the dove clipped onto each gamut of the progression, as the paper shows it
    ("using the clipping method"); the cluster method is on :func:`figure12_beyond_sheet`.

    Gamuts with the same composites (in ``alps-reference`` no-foil-no-finish is
    diffuse-only) share one column. Captions: mean Delta E and the dove/ground contrast kept
    (1/f environment row), the dove's highlight (:func:`gamut.svbrdf.contrast.highlight`:
    height over the matte floor and half width; point-light row)."""
    metric = get_metric("1/f")
    base, target, inside = _figure12_base(size)
    ct, first = _figure12_target(base, target, inside, metric)
    cols, names = [first], ["target"]
    measures: dict = {"target_contrast": ct, "target_highlight": C.highlight(target[inside].mean(axis=0))}
    gamuts = restricted_gamuts(load_inkset("alps-reference"))
    previous = None
    for gname, inks in gamuts.items():
        if previous is not None and inks.names == gamuts[previous].names:
            names[-1] = names[-1].replace(f"{previous} (", f"{previous} = {gname} (")
            measures[("clip", gname)] = measures[("clip", previous)]
            continue
        col, measures[("clip", gname)] = _figure12_column(base, target, inside, inks, "clip", ct, metric, seed)
        cols.append(col)
        names.append(f"clip: {gname} ({len(inks)})")
        previous = gname
    tiles = [[col[li] for col in cols] for li in range(len(_LIGHTS))]
    notes = ["Clipping only, as the paper's figure 12. Gamuts (composites): full alps-reference; no-foil = without "
             "silver and gold (the finish composites carry the highlight); no-foil-no-finish = also without the "
             "gloss finish, here the same composites as diffuse-only.",
             "Contrast = 1/f distance between the dove's and the ground's mean; peak = the dove's mean curve "
             "over its matte floor at theta_h 0 (luminance), half width where it halves.",
             "The paper's third column (no metallic inks, the foils used) has no counterpart: the foils are this "
             "ink set's only metallics. Its diffuse inks keep some specularity; the modelled matte composites "
             "have no surface reflection (docs/svbrdf-mapping.md, figure 12)."]
    return FigureSheet("figure12", tiles, [LIGHT_LABELS[light] for light in _LIGHTS], names, _TITLES[12], notes,
                       measures)


def figure12_beyond_sheet(size: int = 32, seed: int = 0) -> FigureSheet:
    """Beyond the paper: the cluster method (the daemon's default) on figure 12's restricted
    stages (:data:`FIGURE12_CLUSTER_GAMUTS`), beside clipping there."""
    metric = get_metric("1/f")
    base, target, inside = _figure12_base(size)
    ct, first = _figure12_target(base, target, inside, metric)
    cols, names, measures = [first], ["target"], {"target_contrast": ct}
    gamuts = restricted_gamuts(load_inkset("alps-reference"))
    for gname in FIGURE12_CLUSTER_GAMUTS:
        for method in ("clip", "cluster"):
            col, measures[(method, gname)] = _figure12_column(base, target, inside, gamuts[gname], method, ct,
                                                              metric, seed)
            cols.append(col)
            names.append(f"{method}: {gname}")
    tiles = [[col[li] for col in cols] for li in range(len(_LIGHTS))]
    notes = ["Beyond the paper, which shows clipping only on figure 12: the cluster method with the daemon's "
             "default parameters on the restricted gamuts.",
             "It cannot recover the lost contrast here: it is a highlight, and no difference the restricted "
             "gamuts can make has its shape (docs/svbrdf-mapping.md, figure 12)."]
    return FigureSheet("figure12-beyond-the-paper", tiles, [LIGHT_LABELS[light] for light in _LIGHTS], names,
                       "Figure 12, beyond the paper: the cluster method on the restricted gamuts", notes, measures)


#: Figures 4-7: (MERL material, gamut subset, metrics, environment map or None) per sheet.
MERL_FIGURES: dict[int, tuple] = {
    4: (("gold-metallic-paint", "all", ("1/f", "theta-h-l2", "point"), None),
        ("chrome", "all", ("1/f", "theta-h-l2", "point"), None),
        ("red-plastic", "all", ("1/f", "cosine", "point"), None)),
    5: (("blue-metallic-paint", "all", ("1/f", "point"), "uffizi.hdr"),
        ("gold-metallic-paint", "all", ("1/f", "point"), "grace.hdr")),
    6: (("green-metallic-paint2", "diffuse-only", ("1/f", "point"), None),),
    7: (("aluminium", "no-foil", ("1/f", "theta-h-l2", "point"), None),),
}


def merl_sheets(number: int, data: Path, inkset: str = "alps-reference") -> list[FigureSheet]:
    """The sheets of figure ``number`` (4-7): MERL targets and their projections (one per
    material), through :func:`gamut.compare.compare_material`."""
    from gamut.compare import _gamut, compare_material
    from gamut.envmap import read_envmap
    from gamut.merl import read_merl_slice

    inks = load_inkset(inkset)
    jobs = MERL_FIGURES[number]
    sheets = []
    for material, subset, metrics, env_name in jobs:
        rho = read_merl_slice(Path(data) / "merl" / f"{material}.slice", inks.n_theta)
        gamut = _gamut(inks, subset)
        env = read_envmap(Path(data) / "envmaps" / env_name) if env_name else None
        tiles, rows, cols, _, under_light = compare_material(rho, gamut, metrics, env)
        name = f"figure{number}" if len(jobs) == 1 else f"figure{number}-{material}"
        notes = [f"Gamut: {gamut.name} ({len(gamut)} composites); columns: the MERL target and its projection "
                 f"under each metric; \u0394E = distance from the target under the row's light (the 1/f "
                 f"metric, the point-light metric, the environment map's metric)."]
        sheets.append(FigureSheet(name, tiles, rows, cols, f"Figure {number}: {material}", notes,
                                  {"under_light": under_light}))
    return sheets


def build_figure(number: int, size: int = 32, seed: int = 0) -> FigureSheet:
    """The sheet of figure ``number`` (9-13)."""
    if number == 9:
        return figure9_sheet(size, max(size // 4, 2), seed)
    if number == 12:
        return figure12_sheet(size, seed)
    if number in RESTRICTED:
        return restricted_sheet(number, size, seed)
    raise KeyError(f"figure {number}: not one of 9, 10, 11, 12, 13")


def figure_sheets(number: int, size: int = 32, seed: int = 0) -> list[FigureSheet]:
    """Every sheet of figure ``number`` (9-13): the paper's, then any beyond it (figure 12's
    cluster columns)."""
    sheets = [build_figure(number, size, seed)]
    if number == 12:
        sheets.append(figure12_beyond_sheet(size, seed))
    return sheets


#: Bytes per case pixel (``--size`` squared) a figure needs at most: the peak RSS of figures 9
#: and 12 grew by 13.5 and 18.3 kB a pixel from 16 to 48 px (above ~100 MB of solvers and
#: sheets), doubled as :data:`gamut.compare.MEMORY_PER_PIXEL` is.
MEMORY_PER_PIXEL = 40_000


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m gamut.figures", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--size", type=int, default=32, help="case width in pixels (default 32)")
    parser.add_argument("--figures", default="4,5,6,7,9,10,11,12,13", help="comma-separated figure numbers")
    parser.add_argument("--data", help="reference data folder (merl/, envmaps/) for figures 4-7")
    args = parser.parse_args(argv)
    try:
        numbers = [int(x) for x in args.figures.split(",") if x]
    except ValueError:
        print(f"--figures {args.figures!r}: expected comma-separated numbers among 4-7 and 9-13", file=sys.stderr)
        return 2
    unknown = [n for n in numbers if n not in MERL_FIGURES and n not in (9, 10, 11, 12, 13)]
    if unknown:
        print(f"unknown figure(s) {', '.join(map(str, unknown))}; known: 4-7, 9-13", file=sys.stderr)
        return 2
    if args.size < 8:
        print("--size must be at least 8", file=sys.stderr)
        return 2
    if any(n not in MERL_FIGURES for n in numbers):  # figures 4-7 do not use --size
        status = run_command("python -m gamut.figures",
                             lambda: check_memory(MEMORY_PER_PIXEL * args.size ** 2, f"--size {args.size}"))
        if status:
            return status
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file of that name, no permission
        print(f"--out {args.out}: cannot create the folder: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return run_command("python -m gamut.figures", lambda: _build(args, numbers))


def _build(args: argparse.Namespace, numbers: list[int]) -> int:
    from gamut.compare import data_folder

    data = data_folder(args.data)
    for n in numbers:  # the sheets of figures 9-13 are named by their number: refused before any work
        if n not in MERL_FIGURES:
            check_file_target(args.out / f"figure{n}.png")
    for n in numbers:
        t0 = time.perf_counter()
        if n in MERL_FIGURES:
            if not (data / "merl").is_dir():
                print(f"figure {n}: skipped, no MERL data in {data / 'merl'} (give --data)", file=sys.stderr)
                continue
            paths = [sheet.write(args.out) for sheet in merl_sheets(n, data)]
        else:
            paths = [sheet.write(args.out) for sheet in figure_sheets(n, args.size)]
        print(f"{', '.join(map(str, paths))} ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
