"""svBRDF documents: the ``.svbrdf`` container the daemon takes, read band by band.

A document is one zip archive with a ``manifest.json`` and image/curve members, describing
a page (pixel grid, ppi, millimetres) and its reflectance in one of two forms:

- ``"basis"``: named basis materials (curve tables or analytic models) blended per pixel by
  weight maps (Lawrence et al. 2006);
- ``"pbr"``: a glTF 2.0 metallic-roughness (or specular-glossiness) texture set, converted
  to theta_h curves per pixel by the rule of :mod:`gamut.document.pbr`.

The format is specified in ``docs/document-format.md``.

>>> doc = load("card.svbrdf")                     # doctest: +SKIP
>>> for y0, curves in doc.iter_bands():           # doctest: +SKIP
...     ...                                       # curves: (rows, W, n_theta, 3)
"""

from .build import basis_document, image_member, pbr_document
from .errors import DocumentError
from .files import load, save
from .manifest import parse_manifest, parse_manifest_bytes
from .schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MAX_PIXELS,
    BasisSpec,
    Manifest,
    MapRef,
    Material,
    MetallicRoughness,
    Page,
    SpecularGlossiness,
    WeightMap,
)
from .model import Document

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MAX_PIXELS",
    "DocumentError",
    "Document",
    "Manifest",
    "Page",
    "Material",
    "MapRef",
    "WeightMap",
    "BasisSpec",
    "MetallicRoughness",
    "SpecularGlossiness",
    "parse_manifest",
    "parse_manifest_bytes",
    "load",
    "save",
    "basis_document",
    "pbr_document",
    "image_member",
]
