"""The svBRDF test cases of Pereira and Rusinkiewicz (2012), figures 9-13, rebuilt synthetically.

Every case is a set of basis materials (M, n_theta, 3) and weight maps (H, W, M) with a gamut
(an :class:`gamut.inks.InkSet`); ``case.curves()`` gives the (H, W, n_theta, 3) array.

Figure 9 (the paper's own synthetic cases). A gamut of two inks, a *diffuse* one (Lambert,
albedo 0.55) and a *specular* one (Ward, rho_d 0.04, rho_s 0.25, alpha 0.06), and metals outside
it (Ward lobes of the specular ink's width without a diffuse term): *metallic* (rho_s 0.4),
which the 1/f metric maps onto the specular ink alone, as the paper's metallic ink;
*bright-metallic* (rho_s 0.6) and *satin-metallic* (rho_s 0.3), which both clip to the
specular ink alone too. (With sharper metal lobes, alpha 0.03, the one direction this gamut
offers, towards the diffuse ink, is at a cosine of only 0.46 to the specular -> metallic
difference in the metric's CIELAB rings, which caps what any difference-preserving method can
keep near 40 %; docs/svbrdf-mapping.md.) The metals are grey because the gamut is: a chromatic difference
between two materials of an achromatic gamut cannot be kept by any method. Horizontal
variation only (rows are identical unless noise is added), as in the paper's cylinders:

``"gradient"``
    specular -> metallic, left to right: out of gamut everywhere but the first column.
``"noise"``
    diffuse -> specular over the left half (in gamut), specular -> metallic over the right half
    (out of gamut), with uniform noise of +-0.15 added per pixel to the metal's weight on the
    right half only (clamped to [0, 1]; the specular ink takes the rest): "a gradient with
    noise added to the combination weights", half out of gamut. Clipping reproduces the left
    half exactly and maps every pixel of the right half to the specular ink, "losing all
    variations in the right half", as the paper says.
``"edge"``
    bright-metallic on the left half, satin-metallic on the right: a hard edge between two
    out-of-gamut materials that clip to the same ink (target distance 20, clipped 0).

Figures 10-13 (the paper used measured svBRDFs of Lawrence et al. 2006 and a 57-ink printer;
here procedural patterns over the modelled ``alps-reference`` ink set keep the *conditions*):

``"copper-brass"`` (figure 10)
    copper and brass blobs, both out of gamut, on the full ink set.
``"darkened-white"`` (figure 11)
    stripes of three materials with 25 % diffuse white mixed into every pixel, on the ink set
    with all inks scaled by 90 %.
``"dove"`` (figure 12)
    a glossy material clipped with progressively restricted gamuts (``restricted_gamuts``).
``"brass-wheel"`` (figure 13)
    a wheel-like texture of convex combinations of brass, *mapped brass* (brass projected onto
    the gamut) and black: brass and mapped brass clip to the same material.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, section 6 and figures 9-13.
.. [LBAD06] J. Lawrence, A. Ben-Artzi, C. DeCoro, W. Matusik, H. Pfister, R. Ramamoorthi,
   S. Rusinkiewicz, "Inverse shade trees for non-parametric material representation and
   editing", SIGGRAPH 2006.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gamut.inks import InkSet, PhysicalInk, load_inkset
from gamut.reflectance import N_THETA, cook_torrance_ggx, lambert, ward

__all__ = ["SvbrdfCase", "figure9_materials", "figure9_inkset", "figure9_cases", "figure9_ink_pairs",
           "figure9_pair_case", "scaled_inkset", "FIGURE11_MATERIALS",
           "figure10_case", "figure11_case", "figure12_case", "figure13_case", "restricted_gamuts",
           "all_cases"]


@dataclass
class SvbrdfCase:
    """One test svBRDF: basis materials, weight maps, its gamut and where the edge is.

    Attributes
    ----------
    name : str
    basis_curves : ndarray (M, n_theta, 3)
    weights : ndarray (H, W, M)
        Convex per pixel.
    inkset : InkSet
        The gamut it is to be mapped to.
    basis_names : tuple of str
    description : str
    edge_column : int or None
        First column right of a hard vertical edge (``"edge"``), for the halo measure.
    """

    name: str
    basis_curves: NDArray[np.float64]
    weights: NDArray[np.float64]
    inkset: InkSet
    basis_names: tuple[str, ...] = ()
    description: str = ""
    edge_column: int | None = None
    extra: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.weights.shape[:2]

    def curves(self) -> NDArray[np.float64]:
        """The svBRDF as an (H, W, n_theta, 3) array."""
        m = self.basis_curves.shape[0]
        h, w = self.shape
        return (self.weights.reshape(-1, m) @ self.basis_curves.reshape(m, -1)).reshape(h, w, -1, 3)


def figure9_materials(n_theta: int = N_THETA) -> dict[str, NDArray[np.float64]]:
    """The figure-9 materials: ``diffuse`` and ``specular`` (the inks), ``metallic``,
    ``bright-metallic`` and ``satin-metallic`` (outside the gamut)."""
    return {
        "diffuse": lambert([0.55, 0.55, 0.55], n_theta=n_theta),
        "specular": ward([0.04, 0.04, 0.04], [0.25, 0.25, 0.25], 0.06, n_theta=n_theta),
        "metallic": ward([0.0, 0.0, 0.0], [0.4, 0.4, 0.4], 0.06, n_theta=n_theta),
        "bright-metallic": ward([0.0, 0.0, 0.0], [0.6, 0.6, 0.6], 0.06, n_theta=n_theta),
        "satin-metallic": ward([0.0, 0.0, 0.0], [0.3, 0.3, 0.3], 0.06, n_theta=n_theta),
    }


def figure9_inkset(n_theta: int = N_THETA) -> InkSet:
    """The two-ink gamut of figure 9: a diffuse white and a clear gloss over it."""
    mats = figure9_materials(n_theta)
    return InkSet(
        name="figure9", physical_inks=(PhysicalInk("white", "opaque"), PhysicalInk("gloss", "finish")),
        names=("diffuse", "specular"), stacks=(("white",), ("white", "gloss")),
        curves=np.stack([mats["diffuse"], mats["specular"]]),
        description="Pereira and Rusinkiewicz 2012, figure 9: one diffuse and one specular ink",
    )


def _ramp(width: int) -> NDArray[np.float64]:
    return (np.arange(width) + 0.5) / width


def figure9_cases(width: int = 64, height: int = 32, seed: int = 0,
                  n_theta: int = N_THETA) -> dict[str, SvbrdfCase]:
    """The three figure-9 cylinders (see the module docstring), ``height x width`` pixels."""
    if width < 2 or height < 1:
        raise ValueError(f"figure-9 cases need width >= 2 and height >= 1, got {width} x {height}")
    mats = figure9_materials(n_theta)
    inks = figure9_inkset(n_theta)
    t = _ramp(width)

    grad = np.stack([np.broadcast_to(1 - t, (height, width)), np.broadcast_to(t, (height, width))], axis=-1)

    # noise: diffuse -> specular -> metallic, weights on three bases; the noise moves only the
    # metal's share of the right half, so the left half stays in gamut and clipping exact there
    s = np.clip(2 * t, 0, 1)
    rng = np.random.default_rng(seed)
    out_of_gamut = t > 0.5
    g = np.clip(2 * t - 1 + out_of_gamut * rng.uniform(-0.15, 0.15, (height, width)), 0.0, 1.0)
    g = np.where(out_of_gamut, g, 0.0)
    noisy = np.stack([np.broadcast_to(1 - s, g.shape), s - g, g], axis=-1)

    edge_col = width // 2
    edge = np.zeros((height, width, 2))
    edge[:, :edge_col, 0] = 1.0
    edge[:, edge_col:, 1] = 1.0
    return {
        "gradient": SvbrdfCase("gradient", np.stack([mats["specular"], mats["metallic"]]), grad, inks,
                               ("specular", "metallic"), "horizontal gradient specular -> metallic (out of gamut)"),
        "noise": SvbrdfCase("noise", np.stack([mats["diffuse"], mats["specular"], mats["metallic"]]), noisy, inks,
                            ("diffuse", "specular", "metallic"),
                            "gradient diffuse -> specular -> metallic, noisy weights (right half out of gamut)"),
        "edge": SvbrdfCase("edge", np.stack([mats["bright-metallic"], mats["satin-metallic"]]), edge, inks,
                           ("bright-metallic", "satin-metallic"), "hard edge between two out-of-gamut metals",
                           edge_column=edge_col),
    }


def figure9_ink_pairs(inkset: InkSet, metal: str = "silver", metric=None) -> list[tuple[str, str]]:
    """The two-ink gamuts of figure 9's kind in ``inkset``: pairs (diffuse, glossy) of
    composites, the first without foil or finish, the second with a finish and no foil, onto
    which the ``metal`` foil composite projects onto the glossy one alone, as the paper's
    metallic ink projects onto its specular ink. Pairs in the ink set's order.

    A pair's gamut is a segment, so its projection is a one-dimensional search: the metal is
    nearest the glossy end (weight of the diffuse ink under 0.001) when no mix on a grid of
    steps 0.01, nor the mix at 0.001, is nearer (``gamut.project`` agrees, tested)."""
    from gamut.metric import get_metric

    metric = metric if metric is not None else get_metric("1/f", n_theta=inkset.n_theta)
    kinds = inkset.kinds
    comps = inkset.composites()

    def has(c, kind):
        return any(kinds[s] == kind for s in c.stack)

    diffuse = [c.name for c in comps if not has(c, "foil") and not has(c, "finish")]
    glossy = [c.name for c in comps if has(c, "finish") and not has(c, "foil")]
    rho = inkset.curves[inkset.names.index(metal)]
    x = np.concatenate([[0.0, 1e-3], np.linspace(0.01, 1.0, 100)])[:, None, None]
    candidates = [(d, g) for d in diffuse for g in glossy]
    if not candidates:
        return []
    curves = inkset.curves[[inkset.names.index(n) for pair in candidates for n in pair]].reshape(
        len(candidates), 2, 1, *inkset.curves.shape[1:])
    dist = metric.distance((1 - x) * curves[:, 1] + x * curves[:, 0], rho)  # (pairs, mixes), one call
    return [pair for pair, row in zip(candidates, dist) if np.all(row[1:] > row[0])]


def figure9_pair_case(inkset: InkSet, diffuse: str, glossy: str, metal: str = "silver",
                      width: int = 16, height: int = 1) -> SvbrdfCase:
    """Figure 9's first cylinder on a pair of :func:`figure9_ink_pairs`: a horizontal gradient
    from the glossy composite (in gamut) to the ``metal`` foil composite (which clips onto the
    glossy one), on the gamut of the two composites."""
    if width < 2 or height < 1:
        raise ValueError(f"figure-9 cases need width >= 2 and height >= 1, got {width} x {height}")
    pair = inkset.subset(names=[diffuse, glossy], name=f"{diffuse} | {glossy}")
    t = _ramp(width)
    w = np.stack([np.broadcast_to(1 - t, (height, width)), np.broadcast_to(t, (height, width))], axis=-1)
    bases = np.stack([inkset.curves[inkset.names.index(glossy)], inkset.curves[inkset.names.index(metal)]])
    return SvbrdfCase("gradient", bases, w, pair, (glossy, metal),
                      f"horizontal gradient {glossy} -> {metal} on the gamut {diffuse} | {glossy}")


def scaled_inkset(inkset: InkSet, factor: float) -> InkSet:
    """The ink set with every curve scaled by ``factor`` (figure 11: darker inks)."""
    return InkSet(name=f"{inkset.name}-x{factor:g}", physical_inks=inkset.physical_inks, names=inkset.names,
                  stacks=inkset.stacks, curves=inkset.curves * float(factor),
                  description=f"{inkset.description} (curves scaled by {factor:g})")


def _blobs(height: int, width: int, seed: int, scale: float = 0.18) -> NDArray[np.float64]:
    """A smooth random field in [0, 1] (sum of Gaussian bumps), deterministic."""
    rng = np.random.default_rng(seed)
    yy, xx = np.meshgrid(np.linspace(0, 1, height), np.linspace(0, 1, width), indexing="ij")
    field_ = np.zeros((height, width))
    for _ in range(12):
        cy, cx = rng.uniform(0, 1, 2)
        field_ += rng.choice([-1.0, 1.0]) * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * scale ** 2))
    field_ -= field_.min()
    return field_ / max(field_.max(), 1e-12)


def figure10_case(width: int = 64, height: int = 64, seed: int = 0, n_theta: int = N_THETA,
                  inkset: InkSet | None = None) -> SvbrdfCase:
    """Copper and brass blobs (figure 10), both out of gamut, on the reference ink set."""
    inks = inkset if inkset is not None else load_inkset("alps-reference", n_theta=n_theta)
    copper = cook_torrance_ggx([0.02, 0.0, 0.0], [0.95, 0.64, 0.54], 0.3, n_theta=n_theta)
    brass = cook_torrance_ggx([0.02, 0.02, 0.0], [0.91, 0.78, 0.42], 0.3, n_theta=n_theta)
    f = np.clip((_blobs(height, width, seed) - 0.5) * 4 + 0.5, 0, 1)
    w = np.stack([f, 1 - f], axis=-1)
    return SvbrdfCase("copper-brass", np.stack([copper, brass]), w, inks, ("copper", "brass"),
                      "copper and brass blobs, both out of gamut (figure 10)")


#: Figure 11's stripe materials: ``"paper"``, red, blue and gloss plastics (on the paper's gamut
#: clipping keeps 97 % of their contrast); ``"metals"``, the stand-in where clipping loses
#: half there: three grey metals sharper than the foils (GGX roughness 0.15 against silver's
#: 0.25) at F0 1.0, 0.7 and 0.4: the brighter two clip to the same mix of silver foil (0.8) and
#: white, the darkest to silver and white under the finish (clipping keeps 47 %).
FIGURE11_MATERIALS = ("paper", "metals")


def figure11_case(width: int = 64, height: int = 64, n_theta: int = N_THETA,
                  inkset: InkSet | None = None, materials: str = "paper") -> SvbrdfCase:
    """Stripes of three materials + 25 % diffuse white, on inks darkened to 90 % (figure 11:
    "all inks were scaled by 90 % and we also mixed 25 % diffuse white into all pixels");
    ``materials`` one of :data:`FIGURE11_MATERIALS`."""
    inks = scaled_inkset(inkset if inkset is not None else load_inkset("alps-reference", n_theta=n_theta), 0.9)
    if materials == "paper":
        names = ("red", "blue", "gloss")
        bases = (ward([0.5, 0.08, 0.06], [0.08, 0.08, 0.08], 0.08, n_theta=n_theta),
                 ward([0.06, 0.12, 0.5], [0.08, 0.08, 0.08], 0.08, n_theta=n_theta),
                 ward([0.3, 0.3, 0.3], [0.3, 0.3, 0.3], 0.05, n_theta=n_theta))
    elif materials == "metals":
        names = ("bright-metal", "metal", "dark-metal")
        bases = tuple(cook_torrance_ggx([0.02] * 3, [f0] * 3, 0.15, n_theta=n_theta) for f0 in (1.0, 0.7, 0.4))
    else:
        raise ValueError(f"figure 11 materials {materials!r}: not one of {', '.join(FIGURE11_MATERIALS)}")
    white = lambert([1.0, 1.0, 1.0], n_theta=n_theta)
    stripe = (np.arange(width) * 3 // width)[None, :] + (np.arange(height) * 4 // height)[:, None]
    idx = np.asarray(stripe % 3)
    w = np.zeros((height, width, 4))
    for k in range(3):
        w[..., k] = 0.75 * (idx == k)
    w[..., 3] = 0.25
    return SvbrdfCase("darkened-white", np.stack([*bases, white]), w, inks, (*names, "white"),
                      f"stripes of {', '.join(names)} with 25 % diffuse white mixed in, inks at 90 % (figure 11)")


def figure12_case(width: int = 48, height: int = 48, n_theta: int = N_THETA) -> SvbrdfCase:
    """A glossy dove-grey disk on a matte ground (figure 12; map with :func:`restricted_gamuts`).

    The dove differs from its ground mostly by its gloss (a highlight of rho_s 0.3; diffusely
    it is only a little darker), as the paper's progression is about specularity: a gamut
    without glossy inks loses most of the contrast (clipping onto the diffuse inks keeps
    about 40 %; with a dark matte dove it kept 60 %, the diffuse difference). 98 % of the
    contrast's d^4 lies within 15 degrees of the sphere's centre (rings of 7 % of the
    weight), which is why no difference the restricted gamuts can make resembles it
    (docs/svbrdf-mapping.md, figure 12)."""
    inks = load_inkset("alps-reference", n_theta=n_theta)
    dove = ward([0.55, 0.54, 0.52], [0.3, 0.3, 0.3], 0.07, n_theta=n_theta)
    ground = lambert([0.7, 0.68, 0.62], n_theta=n_theta)
    yy, xx = np.meshgrid(np.linspace(-1, 1, height), np.linspace(-1, 1, width), indexing="ij")
    inside = (xx ** 2 + yy ** 2 < 0.6).astype(np.float64)
    w = np.stack([inside, 1 - inside], axis=-1)
    return SvbrdfCase("dove", np.stack([dove, ground]), w, inks, ("dove", "ground"),
                      "a glossy grey shape on a matte ground (figure 12)")


def restricted_gamuts(inkset: InkSet) -> dict[str, InkSet]:
    """Figure 12's progressively restricted gamuts: all inks, no metallic (foil) inks, no foil
    and no finish, diffuse only. In ``alps-reference`` the last two are the same 15
    composites (a composite without foil and finish is diffuse), and the paper's "no
    metallic inks, foils kept" stage has no counterpart (the foils are its only metallics)."""
    return {"full": inkset, "no-foil": inkset.subset(predicate="no-foil"),
            "no-foil-no-finish": inkset.subset(predicate="no-foil").subset(predicate="no-finish"),
            "diffuse-only": inkset.subset(predicate="diffuse-only")}


def figure13_case(width: int = 64, height: int = 64, n_theta: int = N_THETA,
                  inkset: InkSet | None = None) -> SvbrdfCase:
    """A wheel texture of brass, mapped brass and black (figure 13)."""
    from gamut.metric import get_metric
    from gamut.project import project

    inks = inkset if inkset is not None else load_inkset("alps-reference", n_theta=n_theta)
    brass = cook_torrance_ggx([0.02, 0.02, 0.0], [0.91, 0.78, 0.42], 0.3, n_theta=n_theta)
    # the 1/f metric on the ink set's grid (project's default metric has N_THETA bins)
    metric = None if inks.n_theta == N_THETA else get_metric("1/f", n_theta=inks.n_theta)
    mapped = project(brass, inks, metric).mixed_curves(inks)
    black = lambert([0.0, 0.0, 0.0], n_theta=n_theta)
    yy, xx = np.meshgrid(np.linspace(-1, 1, height), np.linspace(-1, 1, width), indexing="ij")
    r = np.hypot(xx, yy)
    spokes = 0.5 + 0.5 * np.cos(8 * np.arctan2(yy, xx))
    rim = np.clip(1 - np.abs(r - 0.8) / 0.12, 0, 1)
    a = np.clip(spokes * (r < 0.8) + rim, 0, 1)  # brass vs mapped brass
    dark = np.clip((r - 0.95) / 0.05, 0, 1)  # black outside the wheel
    w = np.stack([a * (1 - dark), (1 - a) * (1 - dark), dark], axis=-1)
    return SvbrdfCase("brass-wheel", np.stack([brass, mapped, black]), w, inks, ("brass", "mapped-brass", "black"),
                      "wheel texture of brass, mapped brass and black (figure 13)")


def all_cases(size: int = 64, n_theta: int = N_THETA) -> dict[str, SvbrdfCase]:
    """Every case at about ``size`` pixels wide (figure 9 at half the height)."""
    out = dict(figure9_cases(size, max(size // 2, 1), n_theta=n_theta))
    out["copper-brass"] = figure10_case(size, size, n_theta=n_theta)
    out["darkened-white"] = figure11_case(size, size, n_theta=n_theta)
    out["dove"] = figure12_case(size, size, n_theta=n_theta)
    out["brass-wheel"] = figure13_case(size, size, n_theta=n_theta)
    return out
