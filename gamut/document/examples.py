"""Example documents: ``python -m gamut.document.examples OUTDIR``.

- ``card.svbrdf`` (basis form): a business card, 85.6 x 54 mm, white paper with text in
  glossy black ink and gold foil and a logo in silver and gold foil;
- ``pbr-gold-plastic.svbrdf`` (PBR form, glTF metallic-roughness): brushed gold with a
  roughness pattern beside a disc of glossy blue plastic;
- ``figure9-<name>.svbrdf`` (basis form): the paper's figure-9 cylinders (horizontal
  gradients between two of its diffuse, specular and metallic materials), when
  :mod:`gamut.testcases` is available.

Every builder takes ``ppi`` so tests can make small copies of the same pictures.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, figure 9.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from skimage.draw import disk, polygon

from ..cli import ArgumentParser, OutputError, check_memory, finite_positive, run_command
from .build import basis_document, pbr_document
from .errors import DocumentError
from .files import save
from .schema import Page
from .model import Document

__all__ = ["FONT_5X7", "text_mask", "card", "gold_and_plastic", "figure9", "memory_need", "main"]

PROG = "python -m gamut.document.examples"

#: A 5 x 7 bitmap font: each glyph is seven rows of five cells, ``#`` = ink.
FONT_5X7: dict[str, tuple[str, ...]] = {
    "A": (" ### ", "#   #", "#   #", "#####", "#   #", "#   #", "#   #"),
    "B": ("#### ", "#   #", "#   #", "#### ", "#   #", "#   #", "#### "),
    "C": (" ####", "#    ", "#    ", "#    ", "#    ", "#    ", " ####"),
    "D": ("#### ", "#   #", "#   #", "#   #", "#   #", "#   #", "#### "),
    "E": ("#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#####"),
    "F": ("#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#    "),
    "G": (" ####", "#    ", "#    ", "#  ##", "#   #", "#   #", " ####"),
    "H": ("#   #", "#   #", "#   #", "#####", "#   #", "#   #", "#   #"),
    "I": ("#####", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", "#####"),
    "J": ("  ###", "   # ", "   # ", "   # ", "#  # ", "#  # ", " ##  "),
    "K": ("#   #", "#  # ", "# #  ", "##   ", "# #  ", "#  # ", "#   #"),
    "L": ("#    ", "#    ", "#    ", "#    ", "#    ", "#    ", "#####"),
    "M": ("#   #", "## ##", "# # #", "# # #", "#   #", "#   #", "#   #"),
    "N": ("#   #", "##  #", "# # #", "#  ##", "#   #", "#   #", "#   #"),
    "O": (" ### ", "#   #", "#   #", "#   #", "#   #", "#   #", " ### "),
    "P": ("#### ", "#   #", "#   #", "#### ", "#    ", "#    ", "#    "),
    "Q": (" ### ", "#   #", "#   #", "#   #", "# # #", "#  # ", " ## #"),
    "R": ("#### ", "#   #", "#   #", "#### ", "# #  ", "#  # ", "#   #"),
    "S": (" ####", "#    ", "#    ", " ### ", "    #", "    #", "#### "),
    "T": ("#####", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  "),
    "U": ("#   #", "#   #", "#   #", "#   #", "#   #", "#   #", " ### "),
    "V": ("#   #", "#   #", "#   #", "#   #", "#   #", " # # ", "  #  "),
    "W": ("#   #", "#   #", "#   #", "# # #", "# # #", "## ##", "#   #"),
    "X": ("#   #", "#   #", " # # ", "  #  ", " # # ", "#   #", "#   #"),
    "Y": ("#   #", "#   #", " # # ", "  #  ", "  #  ", "  #  ", "  #  "),
    "Z": ("#####", "    #", "   # ", "  #  ", " #   ", "#    ", "#####"),
    "0": (" ### ", "#   #", "#  ##", "# # #", "##  #", "#   #", " ### "),
    "1": ("  #  ", " ##  ", "  #  ", "  #  ", "  #  ", "  #  ", " ### "),
    "2": (" ### ", "#   #", "    #", "   # ", "  #  ", " #   ", "#####"),
    "3": ("#####", "   # ", "  #  ", "   # ", "    #", "#   #", " ### "),
    "4": ("   # ", "  ## ", " # # ", "#  # ", "#####", "   # ", "   # "),
    "5": ("#####", "#    ", "#### ", "    #", "    #", "#   #", " ### "),
    "6": ("  ## ", " #   ", "#    ", "#### ", "#   #", "#   #", " ### "),
    "7": ("#####", "    #", "   # ", "  #  ", " #   ", " #   ", " #   "),
    "8": (" ### ", "#   #", "#   #", " ### ", "#   #", "#   #", " ### "),
    "9": (" ### ", "#   #", "#   #", " ####", "    #", "   # ", " ##  "),
    " ": ("     ",) * 7,
    "-": ("     ", "     ", "     ", "#####", "     ", "     ", "     "),
    ".": ("     ", "     ", "     ", "     ", "     ", " ##  ", " ##  "),
    "@": (" ### ", "#   #", "# ###", "# # #", "# ###", "#    ", " ####"),
}


def text_mask(text: str, cell_px: int) -> NDArray[np.bool_]:
    """A boolean mask of ``text`` in :data:`FONT_5X7`, each font cell ``cell_px`` square.

    Glyphs are 5 cells wide with one cell of spacing; unknown characters are refused.
    """
    unknown = sorted(set(text.upper()) - set(FONT_5X7))
    if unknown:
        raise ValueError(f"no glyph for {''.join(unknown)!r} in the 5x7 font")
    cells = np.zeros((7, max(1, 6 * len(text) - 1)), dtype=bool)
    for i, ch in enumerate(text.upper()):
        glyph = np.array([[c == "#" for c in row] for row in FONT_5X7[ch]])
        cells[:, 6 * i:6 * i + 5] = glyph
    return np.kron(cells, np.ones((cell_px, cell_px), dtype=bool))


def _page(width_mm: float, height_mm: float, ppi: float) -> Page:
    return Page.from_pixels(max(1, round(width_mm / 25.4 * ppi)), max(1, round(height_mm / 25.4 * ppi)), ppi)


def _paste(layer: NDArray[np.float64], mask: NDArray[np.bool_], x: int, y: int) -> None:
    h, w = layer.shape
    mh, mw = mask.shape
    ys, xs = slice(max(0, y), min(h, y + mh)), slice(max(0, x), min(w, x + mw))
    sub = mask[ys.start - y:ys.stop - y, xs.start - x:xs.stop - x]
    layer[ys, xs] = np.maximum(layer[ys, xs], sub)


def _star(cx: float, cy: float, r_out: float, r_in: float, shape: tuple[int, int]) -> tuple[NDArray, NDArray]:
    angles = -np.pi / 2 + np.arange(10) * np.pi / 5
    radii = np.where(np.arange(10) % 2 == 0, r_out, r_in)
    return polygon(cy + radii * np.sin(angles), cx + radii * np.cos(angles), shape)


def card(ppi: float = 300.0) -> Document:
    """The business card (basis form): paper, glossy black ink, gold foil, silver foil.

    Drawn at 3x supersampling and box-filtered, so edges carry fractional weights as a
    scanned or rendered document would. Weights are stored as uint16 in one PNG. Each
    supersampled pixel is one material (gold foil over silver foil over black ink over
    paper), so the weights sum to 1 at any ``ppi``: at a few pixels per inch the text, a
    whole pixel per font cell, runs into the logo.
    """
    page = _page(85.6, 54.0, ppi)
    ss = 3
    h, w = page.height_px * ss, page.width_px * ss
    black, gold, silver = (np.zeros((h, w)) for _ in range(3))
    unit = h / 54.0  # supersampled pixels per millimetre
    cell = max(1, round(1.0 * unit))
    title = text_mask("PRINTERD", cell)
    _paste(gold, title, round(8 * unit), round(8 * unit))
    for line, text in enumerate(("APPEARANCE PRINTING", "FOIL - WHITE - CMYK - GLOSS", "PRINTERD.EXAMPLE")):
        _paste(black, text_mask(text, max(1, round(0.45 * unit))), round(8 * unit), round((24 + 5 * line) * unit))
    cx, cy = 71 * unit, 15 * unit
    rr, cc = disk((cy, cx), 9 * unit, shape=(h, w))
    silver[rr, cc] = 1
    rr, cc = _star(cx, cy, 7.5 * unit, 3.2 * unit, (h, w))
    silver[rr, cc] = 0
    gold[rr, cc] = 1
    gold[round(45 * unit):round(46.2 * unit), round(8 * unit):round(77.6 * unit)] = 1  # a foil rule
    silver = np.minimum(silver, 1 - gold)
    black = np.minimum(black, 1 - np.maximum(gold, silver))
    paper = 1 - black - gold - silver
    stack = np.stack([paper, black, gold, silver], axis=-1)
    stack = stack.reshape(page.height_px, ss, page.width_px, ss, 4).mean(axis=(1, 3))
    weights = np.round(stack * 65535).astype(np.uint16)
    # Rounding may leave a sum one code off 65535: within the tolerance, normalised on reading.
    return basis_document(page, {
        "paper": ("lambert", {"albedo": [0.86, 0.85, 0.82]}),
        "gloss_black": ("ggx", {"diffuse": [0.02, 0.02, 0.025], "f0": 0.04, "roughness": 0.12}),
        "gold_foil": ("gltf", {"base_color": [1.0, 0.766, 0.336], "metallic": 1.0, "roughness": 0.18}),
        "silver_foil": ("gltf", {"base_color": [0.972, 0.960, 0.915], "metallic": 1.0, "roughness": 0.12}),
    }, weights, description="Business card: glossy black text, gold and silver foil logo on white paper")


def gold_and_plastic(ppi: float = 150.0, seed: int = 9, size_mm: tuple[float, float] = (100.0, 70.0)) -> Document:
    """Brushed gold with a roughness pattern beside glossy blue plastic (glTF metallic-roughness).

    Base colour is sRGB-encoded 8-bit (glTF's convention); metallic and roughness are packed
    in one linear 8-bit map (G = roughness, B = metallic), R (occlusion) left 255. The layout
    scales with the page: roughness stripes 1/8 of the width apart, the plastic disc centred
    at (0.72 W, 0.5 H) with radius 0.31 H.
    """
    page = _page(size_mm[0], size_mm[1], ppi)
    h, w = page.height_px, page.width_px
    rng = np.random.default_rng(seed)
    y = np.arange(h, dtype=np.float32)[:, None] / h
    x = np.arange(w, dtype=np.float32)[None, :] / w
    # Brushing: streaks along x (noise per row plus a little per pixel), stripes across x.
    streak = rng.normal(size=(h, 1)).astype(np.float32) * 0.04 + rng.normal(size=(h, w)).astype(np.float32) * 0.01
    stripes = 0.5 + 0.5 * np.sign(np.sin(2 * np.pi * 8 * x))
    roughness = np.clip(0.15 + 0.35 * stripes + streak, 0, 1)
    del streak
    aspect = w / h
    plastic = ((x - 0.72) * aspect) ** 2 + (y - 0.5) ** 2 <= 0.31**2
    gold_srgb = _srgb_code(np.array([1.0, 0.766, 0.336]))
    blue_srgb = _srgb_code(np.array([0.03, 0.09, 0.55]))
    base8 = np.where(plastic[..., None], blue_srgb, gold_srgb).astype(np.uint8)
    mr = np.empty((h, w, 3), np.uint8)
    mr[..., 0] = 255
    mr[..., 1] = np.where(plastic, round(0.08 * 255), np.round(roughness * 255)).astype(np.uint8)
    mr[..., 2] = np.where(plastic, 0, 255).astype(np.uint8)
    return pbr_document(page, base_color=base8, metallic_roughness=mr,
                        description="Brushed gold with striped roughness; glossy blue plastic disc")


def _srgb_code(linear: NDArray[np.float64]) -> NDArray[np.uint8]:
    """8-bit sRGB code values of linear values (the inverse EOTF of IEC 61966-2-1)."""
    enc = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    return np.round(enc * 255).astype(np.uint8)


def figure9(ppi: float = 100.0, width: int = 256, height: int = 128) -> dict[str, Document]:
    """The figure-9 cylinders as basis documents, from :func:`gamut.testcases.figure9_cases`.

    Weights are stored as float32 EXR (normalised again on reading); the basis curves as
    float64 tables, exactly.

    Raises
    ------
    ImportError
        When :mod:`gamut.testcases` (the paper's test svBRDFs) is not available.
    """
    testcases = importlib.import_module("gamut.testcases")
    out = {}
    for name, case in testcases.figure9_cases(width=width, height=height).items():
        basis = np.asarray(case.basis_curves, dtype=np.float64)
        page = Page.from_pixels(width, height, ppi)
        out[name] = basis_document(page, dict(zip(case.basis_names, basis)), case.weights.astype(np.float32),
                                   n_theta=basis.shape[1],
                                   description=f"Pereira and Rusinkiewicz 2012, figure 9 '{name}': {case.description}")
    return out


#: Peak bytes per page pixel of the builders (tracemalloc: card 611, gold_and_plastic 20),
#: rounded up for saving, which holds the encoded images too.
_BYTES_PER_PIXEL = {"card": (640, (85.6, 54.0)), "pbr-gold-plastic": (64, (100.0, 70.0))}


def memory_need(ppi: float) -> float:
    """Bytes the largest example needs at ``ppi`` (checked before any is built)."""
    return max(b * (w / 25.4 * ppi) * (h / 25.4 * ppi) for b, (w, h) in _BYTES_PER_PIXEL.values())


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("outdir", type=Path)
    parser.add_argument("--ppi", type=finite_positive, default=None,
                        help="resolution of every example (default: each its own)")
    args = parser.parse_args(argv)
    return run_command(PROG, lambda: _run(args), bad_input=(DocumentError,))


def _run(args) -> int:
    check_memory(memory_need(args.ppi or 300.0), f"--ppi {args.ppi:g}" if args.ppi else "the examples")
    try:
        args.outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(exc.errno, f"cannot create the folder: {exc.strerror}", str(args.outdir)) from None
    kw = {} if args.ppi is None else {"ppi": args.ppi}
    docs = {"card": card(**kw), "pbr-gold-plastic": gold_and_plastic(**kw)}
    try:
        docs.update({f"figure9-{k}": v for k, v in figure9(**kw).items()})
    except (ImportError, AttributeError) as exc:
        print(f"skipping the figure-9 cylinders: gamut.testcases unavailable ({exc})", file=sys.stderr)
    for name, doc in docs.items():
        path = args.outdir / f"{name}.svbrdf"
        try:
            save(doc, path)
        except PermissionError as exc:
            raise OutputError(exc.errno, f"cannot write: {exc.strerror}", str(path)) from None
        print(f"{path}: {doc.width} x {doc.height} px, {doc.form}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
