"""The svBRDF document schema: format constants, limits, and the manifest as dataclasses.

:mod:`gamut.document.manifest` parses and validates JSON into these; they serialise back
with ``to_dict``/``to_json``. The format is described in full in ``docs/document-format.md``.

References
----------
.. [glTF] The Khronos Group, "glTF 2.0 Specification", section 3.9 (materials) and
   Appendix B; KHR_materials_pbrSpecularGlossiness (archived extension).
.. [LBAD06] J. Lawrence, A. Ben-Artzi, C. DeCoro, W. Matusik, H. Pfister, R. Ramamoorthi,
   S. Rusinkiewicz, "Inverse Shade Trees for Non-Parametric Material Representation and
   Editing", SIGGRAPH 2006 (basis materials and per-pixel blending weights).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MANIFEST_MEMBER",
    "MAX_MANIFEST_BYTES",
    "MAX_SIDE_PX",
    "MAX_PIXELS",
    "MAX_MATERIALS",
    "MAX_N_THETA",
    "DEFAULT_WEIGHT_TOLERANCE",
    "MAX_WEIGHT_TOLERANCE",
    "IMAGE_EXTENSIONS",
    "TABLE_EXTENSIONS",
    "COLORSPACES",
    "MM_PER_INCH",
    "MODEL_PARAMETERS",
    "MATERIAL_NAME_RE",
    "Page",
    "MapRef",
    "Material",
    "WeightMap",
    "BasisSpec",
    "MetallicRoughness",
    "SpecularGlossiness",
    "Manifest",
    "check_member_name",
]

FORMAT_NAME = "printerd-svbrdf"
FORMAT_VERSION = 1
MANIFEST_MEMBER = "manifest.json"
#: A manifest is a few kilobytes; a megabyte is generous and bounds the JSON parser's work.
MAX_MANIFEST_BYTES = 1 << 20
MAX_SIDE_PX = 65536
#: 2^28 pixels (16384 x 16384): a large poster at 300 ppi; beyond it is refused as a bomb.
MAX_PIXELS = 1 << 28
MAX_MATERIALS = 64
MAX_N_THETA = 1024
#: Weight sums within this of 1 are normalised; beyond it the document is refused.
DEFAULT_WEIGHT_TOLERANCE = 0.01
MAX_WEIGHT_TOLERANCE = 0.1
IMAGE_EXTENSIONS = (".exr", ".tif", ".tiff", ".png")
TABLE_EXTENSIONS = (".npy", ".csv")
COLORSPACES = ("srgb", "linear")
MM_PER_INCH = 25.4
# \Z, not $: "$" also matches before a trailing newline, which would let "paper\n" through.
MATERIAL_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z")
_MEMBER_RE = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*\Z")

#: Analytic models a basis material may name, with each parameter's kind and range.
#: ``rgb`` parameters are three numbers (or one, meaning grey); ranges are closed.
#: The curves are computed by :mod:`gamut.reflectance` (``lambert``, ``ward``,
#: ``cook_torrance_ggx``, ``gltf_metallic_roughness``).
MODEL_PARAMETERS: dict[str, dict[str, tuple[str, float, float]]] = {
    "lambert": {"albedo": ("rgb", 0.0, 1.0)},
    "ward": {"rho_d": ("rgb", 0.0, 1.0), "rho_s": ("rgb", 0.0, 1.0), "alpha": ("scalar", 0.0, 1.0)},
    "ggx": {"diffuse": ("rgb", 0.0, 1.0), "f0": ("rgb", 0.0, 1.0), "roughness": ("scalar", 0.0, 1.0)},
    "gltf": {"base_color": ("rgb", 0.0, 1.0), "metallic": ("scalar", 0.0, 1.0),
             "roughness": ("scalar", 0.0, 1.0)},
}


# ----------------------------------------------------------------------------------------------
# the schema as dataclasses


@dataclass(frozen=True)
class Page:
    """The printed page: pixel grid and physical size.

    ``width_mm`` must agree with ``width_px * 25.4 / ppi`` to within one pixel (likewise the
    height): the size is stated for people and spoolers, the pixel grid is what prints.
    """

    width_px: int
    height_px: int
    ppi: float
    width_mm: float
    height_mm: float

    @classmethod
    def from_pixels(cls, width_px: int, height_px: int, ppi: float) -> "Page":
        """A page whose millimetre size follows from its pixels and resolution."""
        return cls(int(width_px), int(height_px), float(ppi),
                   width_px * MM_PER_INCH / ppi, height_px * MM_PER_INCH / ppi)

    def to_dict(self) -> dict[str, Any]:
        return {"width_px": self.width_px, "height_px": self.height_px, "ppi": self.ppi,
                "width_mm": self.width_mm, "height_mm": self.height_mm}


@dataclass(frozen=True)
class MapRef:
    """One image member used as a map.

    ``colorspace`` is ``"srgb"`` (8/16-bit integer pixels with the sRGB transfer function,
    decoded to linear on reading) or ``"linear"``. ``channel`` picks one channel of a
    multi-channel image for a scalar map (``None``: the image must have exactly one).
    """

    member: str
    colorspace: str = "linear"
    channel: int | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"member": self.member, "colorspace": self.colorspace}
        if self.channel is not None:
            d["channel"] = self.channel
        return d


@dataclass(frozen=True)
class Material:
    """A basis material: a curve table member, or an analytic model with parameters."""

    name: str
    table: str | None = None
    model: str | None = None
    params: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        if self.table is not None:
            return {"name": self.name, "table": self.table}
        return {"name": self.name, "model": self.model,
                "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.params.items()}}


@dataclass(frozen=True)
class WeightMap:
    """A linear image whose channels are the weights of ``materials``, in order."""

    member: str
    materials: tuple[str, ...]
    colorspace: str = "linear"

    def to_dict(self) -> dict[str, Any]:
        return {"member": self.member, "colorspace": self.colorspace, "materials": list(self.materials)}


@dataclass(frozen=True)
class BasisSpec:
    """Form 1: basis materials blended per pixel by weight maps [LBAD06]."""

    materials: tuple[Material, ...]
    weights: tuple[WeightMap, ...]
    weight_tolerance: float = DEFAULT_WEIGHT_TOLERANCE

    def to_dict(self) -> dict[str, Any]:
        return {"materials": [m.to_dict() for m in self.materials],
                "weights": [w.to_dict() for w in self.weights],
                "weight_tolerance": self.weight_tolerance}


@dataclass(frozen=True)
class MetallicRoughness:
    """Form 2a: a glTF 2.0 metallic-roughness texture set [glTF].

    Every map is optional; an absent map counts as 1 and its factor gives the value, as in
    glTF. ``metallic_roughness`` is glTF's packed texture (G = roughness, B = metallic);
    it excludes the separate ``metallic`` and ``roughness`` maps.
    """

    base_color: MapRef | None = None
    base_color_factor: tuple[float, float, float] = (1.0, 1.0, 1.0)
    metallic_roughness: MapRef | None = None
    metallic: MapRef | None = None
    roughness: MapRef | None = None
    metallic_factor: float = 1.0
    roughness_factor: float = 1.0

    workflow = "metallic-roughness"

    def maps(self) -> dict[str, MapRef]:
        """The present maps by role."""
        roles = ("base_color", "metallic_roughness", "metallic", "roughness")
        return {r: getattr(self, r) for r in roles if getattr(self, r) is not None}

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"workflow": self.workflow}
        for role, ref in self.maps().items():
            d[role] = ref.to_dict()
        d.update(base_color_factor=list(self.base_color_factor), metallic_factor=self.metallic_factor,
                 roughness_factor=self.roughness_factor)
        return d


@dataclass(frozen=True)
class SpecularGlossiness:
    """Form 2b: KHR_materials_pbrSpecularGlossiness maps [glTF].

    ``diffuse`` is an RGB(A) colour map; ``specular_glossiness`` is RGBA with the specular
    colour in RGB (encoded as its ``colorspace`` says) and the glossiness in A (always
    linear, as the extension specifies). Absent maps count as 1 times their factor.
    """

    diffuse: MapRef | None = None
    diffuse_factor: tuple[float, float, float] = (1.0, 1.0, 1.0)
    specular_glossiness: MapRef | None = None
    specular_factor: tuple[float, float, float] = (1.0, 1.0, 1.0)
    glossiness_factor: float = 1.0

    workflow = "specular-glossiness"

    def maps(self) -> dict[str, MapRef]:
        roles = ("diffuse", "specular_glossiness")
        return {r: getattr(self, r) for r in roles if getattr(self, r) is not None}

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"workflow": self.workflow}
        for role, ref in self.maps().items():
            d[role] = ref.to_dict()
        d.update(diffuse_factor=list(self.diffuse_factor), specular_factor=list(self.specular_factor),
                 glossiness_factor=self.glossiness_factor)
        return d


@dataclass(frozen=True)
class Manifest:
    """A parsed, validated manifest (``form`` is ``"basis"`` or ``"pbr"``)."""

    page: Page
    n_theta: int
    form: str
    basis: BasisSpec | None = None
    pbr: MetallicRoughness | SpecularGlossiness | None = None
    description: str = ""

    def image_members(self) -> dict[str, str]:
        """Every image member, mapped to the role that uses it (for messages)."""
        out: dict[str, str] = {}
        if self.basis is not None:
            for i, w in enumerate(self.basis.weights):
                out[w.member] = f"weights[{i}]"
        if self.pbr is not None:
            for role, ref in self.pbr.maps().items():
                out.setdefault(ref.member, f"pbr.{role}")
        return out

    def table_members(self) -> dict[str, str]:
        """Every curve-table member, mapped to its material's field."""
        if self.basis is None:
            return {}
        return {m.table: f"materials[{i}].table" for i, m in enumerate(self.basis.materials)
                if m.table is not None}

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION,
                             "page": self.page.to_dict(), "n_theta": self.n_theta, "form": self.form}
        if self.description:
            d["description"] = self.description
        if self.basis is not None:
            d.update(self.basis.to_dict())
        if self.pbr is not None:
            d["pbr"] = self.pbr.to_dict()
        return d

    def to_json(self) -> bytes:
        """The manifest as UTF-8 JSON (floats written with ``repr``: exact round trip)."""
        return (json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n").encode("utf-8")


def check_member_name(name: str) -> str:
    """Check an archive member name is a safe relative POSIX path; return it.

    Refused: empty names, absolute paths (``/x``, ``C:x``), backslashes, ``.`` or ``..``
    components, empty components, characters other than ``A-Z a-z 0-9 _ . -`` and ``/``,
    names longer than 255 characters.

    Raises
    ------
    ValueError
        Saying which rule the name breaks.
    """
    if not name:
        raise ValueError("empty member name")
    if len(name) > 255:
        raise ValueError(f"member name of {len(name)} characters (at most 255)")
    if name.startswith("/") or "\\" in name or re.match(r"^[A-Za-z]:", name):
        raise ValueError(f"member {name[:80]!r} is an absolute path")
    parts = name.split("/")
    if any(p in ("", ".", "..") for p in parts):
        raise ValueError(f"member {name[:80]!r} has an empty, '.' or '..' path component")
    if not _MEMBER_RE.match(name):
        raise ValueError(f"member {name[:80]!r} has characters outside A-Z a-z 0-9 _ . - /")
    return name
