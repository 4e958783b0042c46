"""The default mapping on the example documents: never much worse than clipping under the 1/f
metric, in-gamut pixels kept, and the PBR page's stripes keeping their hue and contrast.

Region colours are computed here independently of the mapping's guard: the region's mean
curve rendered on a cylinder (:func:`gamut.svbrdf.render.render_cylinder`, point light and
1/f environment) and converted to CIELAB by colour-science (D65), not by gamut.colour."""

import numpy as np
import pytest

from gamut.document import examples
from gamut.fidelity import lab_from_linear
from gamut.inks import load_inkset
from gamut.metric import get_metric
from gamut.svbrdf import as_source, map_svbrdf
from gamut.svbrdf.render import render_cylinder

#: five example documents mapped twice each (clip and default; about a minute on a quiet machine)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def inks():
    return load_inkset("alps-reference")


@pytest.fixture(scope="module")
def metric(inks):
    return get_metric("1/f", n_theta=inks.n_theta)


def _documents():
    docs = {"card": examples.card(ppi=25.0), "pbr-gold-plastic": examples.gold_and_plastic(ppi=12.0)}
    docs.update({f"figure9-{k}": v for k, v in examples.figure9(width=48, height=12).items()})
    return docs


@pytest.fixture(scope="module")
def mapped(inks, metric):
    """Per example document: its curves, clipping's and the default's mapped curves."""
    out = {}
    for name, doc in _documents().items():
        src = as_source(doc, n_theta=inks.n_theta)
        target = src.band(0, src.height)
        out[name] = {"target": target,
                     "clip": map_svbrdf(doc, inks, method="clip").mapped_curves(),
                     "default": map_svbrdf(doc, inks).mapped_curves()}
    return out


@pytest.mark.parametrize("name", ["card", "pbr-gold-plastic", "figure9-edge", "figure9-gradient", "figure9-noise"])
def test_default_is_never_much_worse_than_clipping(mapped, metric, name):
    m = mapped[name]
    clip = metric.distance(m["clip"], m["target"])
    default = metric.distance(m["default"], m["target"])
    assert default.mean() <= 1.1 * clip.mean() + 1e-9, (default.mean(), clip.mean())
    near = clip <= 1.0  # pixels clipping maps within 1 Delta E
    if near.any():
        assert np.percentile(default[near], 99) <= 2.0


def _pbr_regions(shape):
    h, w = shape
    x = (np.arange(w) + 0.5) / w
    y = (np.arange(h) + 0.5) / h
    plastic = ((x[None] - 0.72) * w / h) ** 2 + (y[:, None] - 0.5) ** 2 <= 0.31 ** 2
    rough = np.broadcast_to(np.sin(2 * np.pi * 8 * x)[None] > 0, (h, w))
    # a pixel's margin from the stripe edges and the disk (the document is box-free, but the
    # cluster method's regions need not follow the edges to the pixel)
    return {"rough stripes": rough & ~plastic, "smooth stripes": ~rough & ~plastic, "plastic": plastic}


def _region_lab(curves, mask, light):
    mean = curves[mask].mean(axis=0)[None, None]
    return lab_from_linear(render_cylinder(mean, light, height=24).mean(axis=(0, 1)))


def _pbr_labs(m, light):
    regions = _pbr_regions(m["target"].shape[:2])
    return {k: {r: _region_lab(m[k], mask, light) for r, mask in regions.items()} for k in ("target", "clip", "default")}


@pytest.mark.parametrize("light", ["point", "1/f"])
def test_pbr_regions_keep_their_hue(mapped, light):
    """a*, b* of each region no farther from the target's than clipping's plus 3 (the default
    before the guard turned the dark stripes green: a* -6.8 under the point light, target +0.3)."""
    lab = _pbr_labs(mapped["pbr-gold-plastic"], light)
    for r in lab["target"]:
        clip_ab = np.linalg.norm(lab["clip"][r][1:] - lab["target"][r][1:])
        default_ab = np.linalg.norm(lab["default"][r][1:] - lab["target"][r][1:])
        assert default_ab <= clip_ab + 3.0, (r, default_ab, clip_ab)


@pytest.mark.xfail(strict=True, reason="the guard returns every stripe vertex to clipping (the solve's optimum "
                   "narrows the stripes' contrast), and the quantised final clip keeps 2-3 % less than clipping "
                   "pixel by pixel (12 ppi: 29.4 against 30.2 under the point light, 14.8 against 15.1 under 1/f); "
                   "docs/svbrdf-mapping.md, 'The default'")
@pytest.mark.parametrize("light", ["point", "1/f"])
def test_pbr_stripes_keep_clippings_contrast(mapped, light):
    lab = _pbr_labs(mapped["pbr-gold-plastic"], light)
    contrast = {k: float(np.linalg.norm(lab[k]["rough stripes"] - lab[k]["smooth stripes"])) for k in lab}
    assert contrast["default"] >= contrast["clip"], contrast
