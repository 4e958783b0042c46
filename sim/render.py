"""A preview of what the simulated printer laid down: the planes composited into an RGB PNG.

This is a picture for people checking a job, not a colour prediction: each physical ink gets
a nominal sRGB colour by name, and the planes are laid down in print order on white paper.
Process inks (C, M, Y, K) and the clear finish are transparent, so they multiply what is
under them; white and the foils are opaque, so they cover it.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

__all__ = ["InkLook", "NOMINAL_INKS", "DESCRIPTION", "ink_look", "composite", "write_png"]

#: What the picture is, in its PNG description: the simulator knows where ink lands, not
#: how it reflects (``printerctl render`` shows that, from the same recording).
DESCRIPTION = "ink placement: each ink in a nominal colour on white paper; not a colour prediction"


@dataclass(frozen=True)
class InkLook:
    """How one ink shows in the preview.

    Attributes
    ----------
    rgb : tuple of float
        Nominal sRGB colour in [0, 1].
    opaque : bool
        Opaque inks cover what is below; transparent ones multiply it.
    """

    rgb: tuple[float, float, float]
    opaque: bool


NOMINAL_INKS: dict[str, InkLook] = {
    "cyan": InkLook((0.0, 0.63, 0.89), False),
    "magenta": InkLook((0.85, 0.0, 0.55), False),
    "yellow": InkLook((1.0, 0.93, 0.0), False),
    "black": InkLook((0.1, 0.1, 0.1), False),
    "white": InkLook((1.0, 1.0, 1.0), True),
    "silver": InkLook((0.75, 0.76, 0.78), True),
    "gold": InkLook((0.83, 0.69, 0.22), True),
    "clear": InkLook((0.97, 0.97, 0.97), False),
}
"""Preview look of each ink by its canonical name."""

_ALIASES = {
    "c": "cyan", "m": "magenta", "y": "yellow", "k": "black", "w": "white",
    "s": "silver", "g": "gold", "gloss": "clear", "varnish": "clear", "finish": "clear",
    "clear_gloss": "clear", "gloss_finish": "clear", "silver_foil": "silver", "gold_foil": "gold",
}


def ink_look(name: str) -> InkLook:
    """The preview look of ink ``name`` (case-insensitive, common aliases accepted).

    An ink the table does not know gets a stable mid-tone colour derived from its name, so
    that it stays visible and distinguishable instead of failing a preview.
    """
    key = name.strip().lower().replace("-", "_").replace(" ", "_")
    key = _ALIASES.get(key, key)
    if key in NOMINAL_INKS:
        return NOMINAL_INKS[key]
    h = zlib.crc32(key.encode())
    return InkLook(tuple(0.3 + 0.5 * ((h >> s) & 0xFF) / 255 for s in (0, 8, 16)), False)  # type: ignore[arg-type]


def composite(planes: Mapping[str, np.ndarray], print_order: Sequence[str] | None = None) -> np.ndarray:
    """Composite binary planes into a float RGB image (H, W, 3) in [0, 1].

    Parameters
    ----------
    planes : mapping of str to bool ndarray (H, W)
        One plane per physical ink.
    print_order : sequence of str, optional
        Order the inks are laid down (first is nearest the paper); default the mapping's.
    """
    order = list(planes) if print_order is None else list(print_order)
    missing = [ink for ink in order if ink not in planes]
    if missing:
        raise ValueError(f"print_order names ink {missing[0]!r} that has no plane")
    shapes = {np.shape(planes[ink]) for ink in order}
    if len(shapes) > 1:
        raise ValueError(f"planes differ in shape: {sorted(shapes)}")
    if not order:
        raise ValueError("no planes to composite")
    (shape,) = shapes
    if len(shape) != 2:
        raise ValueError(f"planes must be 2-D (H, W), got shape {shape}")
    image = np.ones(shape + (3,), dtype=np.float32)
    for ink in order:
        dots = np.asarray(planes[ink], dtype=bool)
        look = ink_look(ink)
        rgb = np.asarray(look.rgb, dtype=np.float32)
        if look.opaque:
            image[dots] = rgb
        else:
            image[dots] *= rgb
    return image


def write_png(path: str | Path, planes: Mapping[str, np.ndarray],
              print_order: Sequence[str] | None = None) -> Path:
    """Write the composite of ``planes`` as an 8-bit sRGB PNG at ``path``; return the path."""
    image = composite(planes, print_order)
    pixels = np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
    path = Path(path)
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise OSError(f"{path}: OpenImageIO cannot write this format: {oiio.geterror()}")
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 3, "uint8")
    spec.attribute("ImageDescription", DESCRIPTION)
    try:
        if not out.open(str(path), spec) or not out.write_image(pixels):
            raise OSError(f"{path}: {out.geterror()}")
    finally:
        out.close()
    return path
