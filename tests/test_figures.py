"""Figures 10-13 on their restricted gamuts: clipping loses the contrast between the materials,
the cluster method recovers it (measured on the maps); the sheets are labelled and readable."""

import numpy as np
import pytest

from gamut.figures import CLUSTER_PARAMS, build_figure, main, region_contrast, region_delta_e, restricted_case
from gamut.inks import load_inkset
from gamut.metric import get_metric
from gamut.svbrdf import map_svbrdf

SIZE = 16


@pytest.fixture(scope="module")
def metric():
    return get_metric("1/f")


#: The issue's bounds: clipping keeps at most half of the target's contrast, and the cluster
#: method recovers at least half of what clipping lost. Figure 10 on a gamut with both foils:
#: no such gamut makes clipping lose half of the copper / brass contrast (it keeps 63 % at the
#: least, over 128 restrictions scanned; docs/svbrdf-mapping.md, figure 10), so there
#: clipping loses at least a quarter (29 % on the chosen gamut).
CLIP_KEEPS_AT_MOST, CLUSTER_RECOVERS_AT_LEAST = {10: 0.75, 11: 0.5, 13: 0.5}, 0.5


def _measure(number, metric):
    case, bases, text = restricted_case(number, SIZE)
    assert text  # the gamut, stated
    target = case.curves()
    ct = region_contrast(case, target, bases, metric)
    clip_map = map_svbrdf(target, case.inkset, method="clip").mapped_curves()
    cluster_result = map_svbrdf(target, case.inkset, method="cluster", **CLUSTER_PARAMS[number])
    cluster_map = cluster_result.mapped_curves()
    clip, cluster = (region_contrast(case, m, bases, metric) for m in (clip_map, cluster_map))
    assert ct > 5
    regions = [region_delta_e(case, target, m, metric) for m in (clip_map, cluster_map)]
    return ct, clip, cluster, regions, (case, clip_map, cluster_result)


#: Figure 13's black ground is in gamut, and the paper's cluster map keeps it black: the cluster
#: method's Delta E there may exceed clipping's by at most this (alpha 16 turned it blue, 85).
GROUND_DELTA_E_OVER_CLIP = 2.0


@pytest.mark.slow
@pytest.mark.parametrize("number", [10, 11, 13])
def test_clipping_loses_the_contrast_and_cluster_recovers_it(metric, number):
    ct, clip, cluster, (clip_regions, cluster_regions), (case, clip_map, cluster_result) = _measure(number, metric)
    assert clip <= CLIP_KEEPS_AT_MOST[number] * ct, f"clipping keeps {clip / ct:.0%} of the contrast"
    assert cluster - clip >= CLUSTER_RECOVERS_AT_LEAST * (ct - clip), \
        f"cluster recovers {(cluster - clip) / (ct - clip):.0%} of what clipping lost"
    if number == 10:  # the paper's: darker in the red (copper) region, with gold and silver foil
        copper = case.weights[..., 0] > 0.5
        y = np.array([0.2126, 0.7152, 0.0722])

        def luminance(curves):  # the copper region's mean curve, theta_h < 45 degrees
            return float((curves[copper].mean(axis=0)[:45] @ y).mean())
        assert luminance(cluster_result.mapped_curves()) < 0.9 * luminance(clip_map)  # measured 0.82
        w = cluster_result.weights[copper].mean(axis=0)
        for foil in ("silver", "gold"):
            assert w[[foil in stack for stack in case.inkset.stacks]].sum() > 0.1, foil  # 0.32, 0.34
    if number == 13:  # the texture comes back on the ground the target keeps, not a new colour
        assert cluster_regions["black"] <= clip_regions["black"] + GROUND_DELTA_E_OVER_CLIP, \
            f"the black ground: Delta E {cluster_regions['black']:.1f} against clipping's {clip_regions['black']:.1f}"


#: Figure 12's diffuse-only stage: the paper's diffuse inks keep "some specularity"; a residual
#: highlight is a peak above 0 narrower than this half width (the colour filters' path-length
#: fall-off is 42-47 degrees wide) and at most a quarter of the target's.
RESIDUAL_HIGHLIGHT_WIDTH, RESIDUAL_HIGHLIGHT_SHARE = 20.0, 0.25


def test_figure12_clipping_progression_as_the_paper_shows(metric):
    """The paper's figure 12, "using the clipping method", measured on the clipped maps (the
    dove region's mean curve, :func:`gamut.svbrdf.contrast.highlight`; its contrast to the
    ground; Delta E): the full gamut reproduces the dove (within 1 Delta E, 95 % kept);
    without the foils the finish composites carry the highlight, narrower and dimmer than the
    target's; the 1/f distance never falls as the gamut shrinks (per pixel). The paper's
    third column (no metallic inks, the foils used) has no counterpart: the foils are this ink
    set's only metallics. Diffuse-only: :func:`test_figure12_diffuse_inks_have_no_residual_highlight`."""
    from gamut.svbrdf.contrast import highlight
    from gamut.testcases import figure12_case, restricted_gamuts

    case = figure12_case(8, 8)
    target = case.curves()
    inside = case.weights[..., 0] > 0.5
    ct = region_contrast(case, target, (0, 1), metric)
    peak_t, width_t = highlight(target[inside].mean(axis=0))
    assert peak_t > 1 and width_t > 2  # a highlight, 3.4 degrees wide
    out, previous = {}, None
    for name, inks in restricted_gamuts(case.inkset).items():
        result = map_svbrdf(target, inks, method="clip")
        mapped = result.mapped_curves()
        d = metric.distance(target, mapped)
        if previous is not None:  # a smaller gamut never maps a pixel nearer
            assert np.all(d >= previous - 1e-6), name
        previous = d
        out[name] = (region_contrast(case, mapped, (0, 1), metric) / ct, float(np.mean(d)),
                     *highlight(mapped[inside].mean(axis=0)), result.weights[inside].mean(axis=0), inks)
    kept, de, *_ = out["full"]
    assert kept > 0.95 and de < 1.0  # measured 99 %, 0.4
    kept, _, peak, width, w, inks = out["no-foil"]
    assert kept < 0.5 and 0 < peak < peak_t and 0 < width < width_t  # 37 %, 1.78/sr, 1.7 deg
    finish = np.array(["finish" in stack for stack in inks.stacks])
    carried = (w[finish] @ inks.curves[finish].reshape(finish.sum(), -1)).reshape(inks.curves.shape[1:])
    assert highlight(carried)[0] >= 0.95 * peak  # the finish composites' share of the highlight: 100 %


def test_figure12_diffuse_inks_have_no_residual_highlight(metric):
    """Where ours differs from the paper's figure 12: clipped onto the diffuse inks the dove
    keeps no highlight, and no map onto that gamut can, because the ink model's matte
    composites have none (Lambertian bases under non-scattering filters, no surface
    reflection: gamut.inks.model). Every diffuse composite's peak is at most 0.5 % of the
    dove's and 42 degrees wide or more (the filters' path-length fall-off), so every mix's is
    (the peak is linear in the weights). If the ink model gains a surface reflection for
    unfinished inks, the clipped map's residual highlight must be above 0, narrower than 20
    degrees and at most a quarter of the target's."""
    from gamut.svbrdf.contrast import highlight
    from gamut.testcases import figure12_case, restricted_gamuts

    case = figure12_case(8, 8)
    target = case.curves()
    inside = case.weights[..., 0] > 0.5
    peak_t, _ = highlight(target[inside].mean(axis=0))
    inks = restricted_gamuts(case.inkset)["diffuse-only"]
    peak, width = highlight(map_svbrdf(target, inks, method="clip").mapped_curves()[inside].mean(axis=0))
    composite = [highlight(c) for c in inks.curves]
    if all(w == 0 or w > RESIDUAL_HIGHLIGHT_WIDTH for _, w in composite):  # the model: no surface reflection
        assert max(p for p, _ in composite) < 0.005 * peak_t  # measured 0.021/sr against 4.77
        assert width == 0 or width > RESIDUAL_HIGHLIGHT_WIDTH  # 0.003/sr over 46 degrees
    else:
        assert 0 < peak <= RESIDUAL_HIGHLIGHT_SHARE * peak_t and 0 < width < RESIDUAL_HIGHLIGHT_WIDTH


def test_figure12_the_lost_contrast_is_a_highlight_the_restricted_gamuts_cannot_express(metric):
    """Why the cluster method recovers nothing on figure 12 (the sheet beyond the paper).
    The dove and the ground are uniform, so the cluster method's problem is two vertices and
    one edge; its difference term compares the difference *vectors* of the two sphere images,
    ring by ring. The target's difference is the highlight (nearly all of d^4 within 15
    degrees of the centre, rings of a few per cent of the weight); the diffuse inks can only
    shift a whole image, the finish adds a narrower, weaker peak. So even the edge term's own
    optimum (alpha 1e5, every ink free, not only the solver's candidates) recovers less than
    half of what clipping lost: no alpha or cluster count can meet the bound on these gamuts."""
    from gamut.project import project
    from gamut.svbrdf.cluster import SOLVER_OPTIONS
    from gamut.svbrdf.coupled import CoupledProblem, solve_coupled
    from gamut.symbolic import precolour_images
    from gamut.testcases import figure12_case, restricted_gamuts

    case = figure12_case(8, 8)
    dove, ground = case.basis_curves
    diff = metric.perceptual(dove) - metric.perceptual(ground)
    share = metric.sample_weights * np.sum(diff ** 2, axis=-1) ** 2
    near = np.degrees(metric.theta_o) < 15
    assert share[near].sum() > 0.95 * share.sum()  # measured 0.98
    assert metric.sample_weights[near].sum() < 0.1 * metric.sample_weights.sum()
    means = np.stack([dove, ground])
    ct = float(metric.distance(dove, ground))
    for name in ("no-foil", "diffuse-only"):
        inks = restricted_gamuts(case.inkset)[name]
        x0 = np.stack([project(y, inks, metric).weights for y in means])
        problem = CoupledProblem(metric, precolour_images(metric, inks.curves), metric.perceptual(means),
                                 np.array([[0, 1]]), 1e5)
        sol = solve_coupled(problem, x0, max_iter=500, **{**SOLVER_OPTIONS, "support_tol": None})
        assert sol.edge_term < sol.diagnostics["start_edge_term"]  # it did optimise

        def contrast(w):
            a, b = (w @ inks.curves.reshape(len(inks), -1)).reshape(2, *dove.shape)
            return float(metric.distance(a, b))
        clip, best = contrast(x0), contrast(sol.weights)
        assert clip <= 0.5 * ct  # clipping loses more than half (37 %, 41 %)
        assert best - clip < 0.5 * (ct - clip), f"{name}: the optimum recovers {(best - clip) / (ct - clip):.0%}"


def test_the_perceptual_difference_term_does_not_recover_figure_13(metric):
    """Why figures 10 and 13 use the paper's reflectance difference: with the CIELAB-image
    difference term the cluster method recovers little of the brass / mapped-brass contrast
    (it compares difference vectors, and the foil-less gamut has no direction near the lost
    one), at any alpha."""
    case, bases, _ = restricted_case(13, SIZE)
    target = case.curves()
    ct = region_contrast(case, target, bases, metric)
    clip = region_contrast(case, map_svbrdf(target, case.inkset, method="clip").mapped_curves(), bases, metric)
    cluster = region_contrast(case, map_svbrdf(target, case.inkset, method="cluster", alpha=1024.0,
                                               difference="perceptual").mapped_curves(), bases, metric)
    assert (cluster - clip) < 0.3 * (ct - clip)


def test_region_contrast_by_hand(metric):
    case, bases, _ = restricted_case(10, 8)
    img = case.curves()
    labels = np.argmax(case.weights, axis=-1)
    a, b = img[labels == 0].mean(axis=0), img[labels == 1].mean(axis=0)
    assert region_contrast(case, img, bases, metric) == pytest.approx(float(metric.distance(a, b)))
    flat = np.broadcast_to(img.mean(axis=(0, 1)), img.shape)
    assert region_contrast(case, flat, bases, metric) == pytest.approx(0.0, abs=1e-9)
    d = metric.distance(img, flat)
    by_region = region_delta_e(case, img, flat, metric)
    assert by_region == pytest.approx({"copper": float(d[labels == 0].mean()), "brass": float(d[labels == 1].mean())})
    assert by_region["copper"] > 1 and region_delta_e(case, img, img, metric)["brass"] == pytest.approx(0.0, abs=1e-9)


def test_figure_sheet_is_labelled_and_large_enough(tmp_path):
    from gamut.proofsheet import MIN_TILE

    sheet = build_figure(13, 8)
    assert sheet.cols == ["target", "clip", "cluster (default)", "cluster (paper's alpha)"] and len(sheet.rows) == 2
    assert any("without foils" in n for n in sheet.notes)
    assert all(min(t.shape) >= MIN_TILE for row in sheet.tiles for t in row)
    path = sheet.write(tmp_path)
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    assert not buf.has_error and buf.spec().width >= 4 * MIN_TILE


def test_figure11_sheet_shows_the_papers_stripes_and_the_stand_in():
    sheet = build_figure(11, 8)
    assert len(sheet.rows) == 4 and sheet.rows[0].startswith("paper's") and sheet.rows[2].startswith("stand-in")
    assert "(57 composites)" in sheet.notes[0]
    clip_kept = {k: sheet.measures[k]["clip"]["contrast"] / sheet.measures[k]["target_contrast"] for k in ("paper", "metals")}
    assert clip_kept["paper"] > 0.9 and clip_kept["metals"] < 0.5  # on the paper's gamut: 97 % and 47 %


def test_cli_rejects_an_unknown_figure(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--figures", "8"]) == 2
    assert "unknown figure" in capsys.readouterr().err


@pytest.fixture(scope="module")
def pair_rows():
    from gamut.figures import figure9_pair_rows

    return figure9_pair_rows(width=16, height=1)


@pytest.mark.slow
def test_figure9_on_every_two_ink_gamut_of_its_kind(pair_rows, metric):
    """Figure 9's first cylinder (glossy -> silver foil) on every pair of a diffuse and a
    glossy shipped composite onto which silver foil projects alone: clipping keeps under 10 %;
    the gradient and cluster methods keep at least 40 % wherever the pair's geometry allows it
    (:func:`gamut.figures.pair_geometry`: a gradient across the whole gamut carries at least
    40 % of the lost contrast, at a cosine of at least 0.4 to it). Where it does not, the
    methods keep under 40 % as docs/svbrdf-mapping.md's table says (27 pairs: the finish
    layer's highlight is 6-27 % of silver's; one: a yellow-vs-grey gamut at a cosine of 0.04)."""
    from gamut.figures import PAIR_CLIP_KEEPS_UNDER, PAIR_COUPLED_KEEP
    from gamut.project import project

    assert len(pair_rows) >= 10
    inks = load_inkset("alps-reference")
    silver = inks.curves[inks.names.index("silver")]
    for row in pair_rows:
        assert "finish" in row["glossy"] and not {"silver", "gold", "finish"} & set(row["diffuse"].split("+"))
        # silver's projection onto the pair (the solver, not the listing's grid) is the glossy ink alone
        assert project(silver, inks.subset(names=[row["diffuse"], row["glossy"]]), metric).weights[1] > 0.999, row
        assert row["clip"] < PAIR_CLIP_KEEPS_UNDER, row
        possible = row["span"] >= PAIR_COUPLED_KEEP and row["cosine"] >= PAIR_COUPLED_KEEP
        for method in ("gradient", "cluster"):
            assert (row[method] >= PAIR_COUPLED_KEEP) == possible, (method, row)


def test_pair_geometry_on_figure9s_own_gamut(metric):
    """The paper's own two-ink gamut allows it (span 3.7, cosine 0.55), and there the gradient
    method keeps over 40 % at the pair test's size, as on the figure-9 sheet."""
    from gamut.figures import FIGURE9_PARAMS, PAIR_COUPLED_KEEP, pair_geometry
    from gamut.svbrdf import contrast as C
    from gamut.testcases import figure9_cases

    case = figure9_cases(16, 1)["gradient"]
    geometry = pair_geometry(case, metric, step=2)
    assert geometry["span"] > 3 and 0.5 < geometry["cosine"] < 0.6
    target = case.curves()
    mapped = map_svbrdf(target, case.inkset, method="gradient", **FIGURE9_PARAMS["gradient"]).mapped_curves()
    assert C.contrast_ratio(target, mapped, metric, step=2) >= PAIR_COUPLED_KEEP


def test_figure12_sheets_clipping_only_then_beyond_the_paper():
    from gamut.figures import figure_sheets

    paper, beyond = figure_sheets(12, 8)
    assert paper.name == "figure12" and all(c == "target" or c.startswith("clip:") for c in paper.cols)
    assert beyond.name == "figure12-beyond-the-paper" and "beyond the paper" in beyond.title
    assert any(c.startswith("cluster:") for c in beyond.cols)
    # the beyond sheet's clip columns are the paper sheet's maps
    assert beyond.measures[("clip", "no-foil")]["delta_e"] == pytest.approx(paper.measures[("clip", "no-foil")]["delta_e"])
