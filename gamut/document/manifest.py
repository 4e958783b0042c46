"""The ``manifest.json`` of an svBRDF document: schema, parsing, validation, serialisation.

The manifest is the only member read before anything else; every size, name and range is
checked here, so nothing later allocates from an unchecked number. The format is described
in full in ``docs/document-format.md``; this module is its executable form.

Parsing is strict: unknown keys, duplicate keys, JSON ``NaN``/``Infinity``, wrong types and
out-of-range values are all refused with a :class:`~gamut.document.errors.DocumentError`
naming the field (``materials[1].params.alpha``).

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
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import DocumentError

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
    "MODEL_PARAMETERS",
    "Page",
    "MapRef",
    "Material",
    "WeightMap",
    "BasisSpec",
    "MetallicRoughness",
    "SpecularGlossiness",
    "Manifest",
    "parse_manifest",
    "parse_manifest_bytes",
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
_MM_PER_INCH = 25.4
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_MEMBER_RE = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")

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
                   width_px * _MM_PER_INCH / ppi, height_px * _MM_PER_INCH / ppi)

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


# ----------------------------------------------------------------------------------------------
# field checkers: each takes the value and its dotted path, returns the clean value


class _Fields:
    """Checkers bound to one document name, so every error names the file."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, what: str) -> DocumentError:
        return DocumentError(self.source, where, what)

    def obj(self, value: Any, where: str, required: tuple[str, ...], optional: tuple[str, ...] = ()
            ) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected a JSON object, got {_kind(value)}")
        missing = [k for k in required if k not in value]
        if missing:
            raise self.fail(where, f"missing field(s) {', '.join(map(repr, missing))}")
        unknown = sorted(str(k) for k in value if k not in required and k not in optional)
        if unknown:
            raise self.fail(where, f"unknown field(s) {', '.join(map(repr, unknown))}")
        return value

    def integer(self, value: Any, where: str, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(where, f"expected an integer, got {_kind(value)}")
        if not lo <= value <= hi:
            raise self.fail(where, f"{value if abs(value) < 10**12 else 'a huge integer'} is outside [{lo}, {hi}]")
        return value

    def number(self, value: Any, where: str, lo: float, hi: float, lo_open: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f"expected a number, got {_kind(value)}")
        try:
            x = float(value)
        except OverflowError:  # an integer literal beyond the float range
            x = math.inf
        if not math.isfinite(x):
            raise self.fail(where, f"{value!r} is not finite")
        if x < lo or x > hi or (lo_open and x == lo):
            raise self.fail(where, f"{value!r} is outside {'(' if lo_open else '['}{lo:g}, {hi:g}]")
        return x

    def rgb(self, value: Any, where: str, lo: float, hi: float) -> tuple[float, float, float]:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            x = self.number(value, where, lo, hi)
            return (x, x, x)
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(where, f"expected three numbers [r, g, b] or one, got {_kind(value)}")
        r, g, b = (self.number(v, f"{where}[{i}]", lo, hi) for i, v in enumerate(value))
        return (r, g, b)

    def string(self, value: Any, where: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str):
            raise self.fail(where, f"expected a string, got {_kind(value)}")
        if choices is not None and value not in choices:
            raise self.fail(where, f"{value!r} is not one of {', '.join(map(repr, choices))}")
        return value

    def member(self, value: Any, where: str, extensions: tuple[str, ...]) -> str:
        name = self.string(value, where)
        try:
            check_member_name(name)
        except ValueError as exc:
            raise self.fail(where, str(exc)) from None
        if not name.lower().endswith(extensions):
            raise self.fail(where, f"member {name!r} must end in one of {', '.join(extensions)}")
        return name

    def name(self, value: Any, where: str) -> str:
        text = self.string(value, where)
        if not _NAME_RE.match(text):
            raise self.fail(where, f"{text!r} is not a material name (1-64 of A-Z a-z 0-9 _ . -, "
                                   "starting with a letter or digit)")
        return text


def _kind(value: Any) -> str:
    """A short description of a JSON value for messages (never the whole value)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"boolean {value}"
    if isinstance(value, int) and abs(value) > 10**12:
        return "a very large integer"
    if isinstance(value, (int, float)):
        return f"number {value!r}"
    if isinstance(value, str):
        return f"string {value[:40]!r}"
    if isinstance(value, list):
        return f"an array of {len(value)}"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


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


# ----------------------------------------------------------------------------------------------
# parsing


def parse_manifest_bytes(data: bytes, source: str = "<manifest>", max_pixels: int = MAX_PIXELS) -> Manifest:
    """Parse and validate manifest JSON bytes.

    Parameters
    ----------
    data : bytes
        UTF-8 JSON, at most :data:`MAX_MANIFEST_BYTES`.
    source : str
        The document's name, for messages.
    max_pixels : int
        Largest page (width x height) accepted; at most :data:`MAX_PIXELS`.

    Raises
    ------
    DocumentError
        On any problem, naming ``source`` and ``manifest.json`` or the offending field.
    """
    if len(data) > MAX_MANIFEST_BYTES:
        raise DocumentError(source, MANIFEST_MEMBER, f"{len(data)} bytes, at most {MAX_MANIFEST_BYTES}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DocumentError(source, MANIFEST_MEMBER, f"not UTF-8 text (byte {exc.start})") from None

    def no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in pairs:
            if k in out:
                raise _DuplicateKey(k)
            out[k] = v
        return out

    def no_constants(name: str) -> Any:
        raise _BadConstant(name)

    try:
        obj = json.loads(text, object_pairs_hook=no_duplicates, parse_constant=no_constants)
    except _DuplicateKey as exc:
        raise DocumentError(source, MANIFEST_MEMBER, f"duplicate key {exc.args[0][:40]!r}") from None
    except _BadConstant as exc:
        raise DocumentError(source, MANIFEST_MEMBER, f"{exc.args[0]} is not valid JSON") from None
    except json.JSONDecodeError as exc:
        raise DocumentError(source, MANIFEST_MEMBER,
                            f"malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise DocumentError(source, MANIFEST_MEMBER, "JSON nested too deeply") from None
    except ValueError as exc:  # e.g. an integer literal over Python's digit limit
        raise DocumentError(source, MANIFEST_MEMBER, f"malformed JSON: {str(exc)[:120]}") from None
    return parse_manifest(obj, source, max_pixels)


class _DuplicateKey(Exception):
    pass


class _BadConstant(Exception):
    pass


def parse_manifest(obj: Any, source: str = "<manifest>", max_pixels: int = MAX_PIXELS) -> Manifest:
    """Validate a decoded manifest (``json.loads`` output) and build a :class:`Manifest`.

    ``max_pixels`` lowers the page-size cap (e.g. a daemon's own limit); it cannot raise it
    above :data:`MAX_PIXELS`.

    Raises
    ------
    DocumentError
        On any problem, naming ``source`` and the field.
    """
    f = _Fields(source)
    top = f.obj(obj, "manifest", ("format", "version", "page", "form"),
                ("n_theta", "description", "materials", "weights", "weight_tolerance", "pbr"))
    if top["format"] != FORMAT_NAME:
        raise f.fail("format", f"{_kind(top['format'])} is not {FORMAT_NAME!r}")
    version = top["version"]
    if isinstance(version, bool) or not isinstance(version, int):
        raise f.fail("version", f"expected an integer, got {_kind(version)}")
    if version != FORMAT_VERSION:
        raise f.fail("version", f"unknown format version {version} (this reader knows {FORMAT_VERSION})")
    page = _parse_page(f, top["page"], min(int(max_pixels), MAX_PIXELS))
    n_theta = f.integer(top.get("n_theta", 90), "n_theta", 1, MAX_N_THETA)
    description = f.string(top.get("description", ""), "description")
    form = f.string(top["form"], "form", ("basis", "pbr"))
    if form == "basis":
        stray = [k for k in ("pbr",) if k in top]
        if stray:
            raise f.fail("pbr", "not allowed in a document of form 'basis'")
        if "materials" not in top or "weights" not in top:
            raise f.fail("manifest", "form 'basis' needs 'materials' and 'weights'")
        basis = _parse_basis(f, top)
        return Manifest(page, n_theta, form, basis=basis, description=description)
    stray = [k for k in ("materials", "weights", "weight_tolerance") if k in top]
    if stray:
        raise f.fail(stray[0], "not allowed in a document of form 'pbr'")
    if "pbr" not in top:
        raise f.fail("manifest", "form 'pbr' needs a 'pbr' object")
    return Manifest(page, n_theta, form, pbr=_parse_pbr(f, top["pbr"]), description=description)


def _parse_page(f: _Fields, value: Any, max_pixels: int) -> Page:
    d = f.obj(value, "page", ("width_px", "height_px", "ppi", "width_mm", "height_mm"))
    w = f.integer(d["width_px"], "page.width_px", 1, MAX_SIDE_PX)
    h = f.integer(d["height_px"], "page.height_px", 1, MAX_SIDE_PX)
    if w * h > max_pixels:
        raise f.fail("page", f"{w} x {h} = {w * h} pixels, more than the {max_pixels} allowed")
    ppi = f.number(d["ppi"], "page.ppi", 0.0, 1e5, lo_open=True)
    pixel_mm = _MM_PER_INCH / ppi
    sizes = []
    for axis, px in (("width", w), ("height", h)):
        mm = f.number(d[f"{axis}_mm"], f"page.{axis}_mm", 0.0, 1e7, lo_open=True)
        if abs(mm - px * pixel_mm) > pixel_mm:
            raise f.fail(f"page.{axis}_mm", f"{mm:g} mm disagrees with {px} px at {ppi:g} ppi "
                                            f"({px * pixel_mm:.4g} mm) by more than one pixel")
        sizes.append(mm)
    return Page(w, h, ppi, sizes[0], sizes[1])


def _parse_mapref(f: _Fields, value: Any, where: str, colour: bool, scalar: bool = False) -> MapRef:
    d = f.obj(value, where, ("member", "colorspace"), ("channel",) if scalar else ())
    member = f.member(d["member"], f"{where}.member", IMAGE_EXTENSIONS)
    cs = f.string(d["colorspace"], f"{where}.colorspace", COLORSPACES)
    if cs == "srgb" and not colour:
        raise f.fail(f"{where}.colorspace", "a data map (metallic, roughness, weights) must be 'linear', "
                                            "as glTF specifies")
    channel = None
    if "channel" in d:
        channel = f.integer(d["channel"], f"{where}.channel", 0, 63)
    return MapRef(member, cs, channel)


def _parse_basis(f: _Fields, top: dict[str, Any]) -> BasisSpec:
    mats = top["materials"]
    if not isinstance(mats, list) or not 1 <= len(mats) <= MAX_MATERIALS:
        raise f.fail("materials", f"expected an array of 1 to {MAX_MATERIALS} materials, got {_kind(mats)}")
    materials: list[Material] = []
    seen: dict[str, int] = {}
    for i, m in enumerate(mats):
        where = f"materials[{i}]"
        if isinstance(m, dict) and "table" in m:
            d = f.obj(m, where, ("name", "table"))
        else:
            d = f.obj(m, where, ("name", "model", "params"))
        name = f.name(d["name"], f"{where}.name")
        if name.casefold() in seen:
            raise f.fail(f"{where}.name", f"duplicate material name {name!r} "
                                          f"(also materials[{seen[name.casefold()]}])")
        seen[name.casefold()] = i
        if "table" in d:
            materials.append(Material(name, table=f.member(d["table"], f"{where}.table", TABLE_EXTENSIONS)))
            continue
        model = f.string(d["model"], f"{where}.model", tuple(MODEL_PARAMETERS))
        schema = MODEL_PARAMETERS[model]
        p = f.obj(d["params"], f"{where}.params", tuple(schema))
        params: dict[str, Any] = {}
        for key, (kind, lo, hi) in schema.items():
            pw = f"{where}.params.{key}"
            params[key] = f.rgb(p[key], pw, lo, hi) if kind == "rgb" else f.number(p[key], pw, lo, hi)
        materials.append(Material(name, model=model, params=params))
    names = {m.name for m in materials}

    wl = top["weights"]
    if not isinstance(wl, list) or not 1 <= len(wl) <= MAX_MATERIALS:
        raise f.fail("weights", f"expected an array of 1 to {MAX_MATERIALS} weight maps, got {_kind(wl)}")
    weights: list[WeightMap] = []
    covered: dict[str, str] = {}
    for i, w in enumerate(wl):
        where = f"weights[{i}]"
        d = f.obj(w, where, ("member", "colorspace", "materials"))
        member = f.member(d["member"], f"{where}.member", IMAGE_EXTENSIONS)
        f.string(d["colorspace"], f"{where}.colorspace", COLORSPACES)
        if d["colorspace"] != "linear":
            raise f.fail(f"{where}.colorspace", "weight maps are data and must be 'linear'")
        ml = d["materials"]
        if not isinstance(ml, list) or not 1 <= len(ml) <= MAX_MATERIALS:
            raise f.fail(f"{where}.materials", f"expected an array of material names, got {_kind(ml)}")
        for j, n in enumerate(ml):
            n = f.string(n, f"{where}.materials[{j}]")
            if n not in names:
                raise f.fail(f"{where}.materials[{j}]", f"no material named {n[:64]!r}")
            if n in covered:
                raise f.fail(f"{where}.materials[{j}]", f"material {n!r} already weighted by {covered[n]}")
            covered[n] = where
        weights.append(WeightMap(member, tuple(ml)))
    if len({w.member for w in weights}) != len(weights):
        raise f.fail("weights", "the same member is listed twice")
    missing = [m.name for m in materials if m.name not in covered]
    if missing:
        raise f.fail("weights", f"no weight map for material(s) {', '.join(map(repr, missing))}")
    tol = f.number(top.get("weight_tolerance", DEFAULT_WEIGHT_TOLERANCE), "weight_tolerance",
                   0.0, MAX_WEIGHT_TOLERANCE)
    return BasisSpec(tuple(materials), tuple(weights), tol)


def _parse_pbr(f: _Fields, value: Any) -> MetallicRoughness | SpecularGlossiness:
    if not isinstance(value, dict):
        raise f.fail("pbr", f"expected a JSON object, got {_kind(value)}")
    workflow = f.string(value.get("workflow"), "pbr.workflow", ("metallic-roughness", "specular-glossiness"))
    if workflow == "metallic-roughness":
        d = f.obj(value, "pbr", ("workflow",),
                  ("base_color", "base_color_factor", "metallic_roughness", "metallic", "roughness",
                   "metallic_factor", "roughness_factor"))
        packed = "metallic_roughness" in d
        if packed and ("metallic" in d or "roughness" in d):
            raise f.fail("pbr.metallic_roughness", "the packed map excludes separate 'metallic'/'roughness' maps")

        def ref(role: str, colour: bool, scalar: bool = False) -> MapRef | None:
            return _parse_mapref(f, d[role], f"pbr.{role}", colour, scalar) if role in d else None

        return MetallicRoughness(
            base_color=ref("base_color", True),
            base_color_factor=f.rgb(d.get("base_color_factor", 1.0), "pbr.base_color_factor", 0.0, 1.0),
            metallic_roughness=ref("metallic_roughness", False),
            metallic=ref("metallic", False, scalar=True),
            roughness=ref("roughness", False, scalar=True),
            metallic_factor=f.number(d.get("metallic_factor", 1.0), "pbr.metallic_factor", 0.0, 1.0),
            roughness_factor=f.number(d.get("roughness_factor", 1.0), "pbr.roughness_factor", 0.0, 1.0),
        )
    d = f.obj(value, "pbr", ("workflow",),
              ("diffuse", "diffuse_factor", "specular_glossiness", "specular_factor", "glossiness_factor"))
    return SpecularGlossiness(
        diffuse=_parse_mapref(f, d["diffuse"], "pbr.diffuse", True) if "diffuse" in d else None,
        diffuse_factor=f.rgb(d.get("diffuse_factor", 1.0), "pbr.diffuse_factor", 0.0, 1.0),
        specular_glossiness=(_parse_mapref(f, d["specular_glossiness"], "pbr.specular_glossiness", True)
                             if "specular_glossiness" in d else None),
        specular_factor=f.rgb(d.get("specular_factor", 1.0), "pbr.specular_factor", 0.0, 1.0),
        glossiness_factor=f.number(d.get("glossiness_factor", 1.0), "pbr.glossiness_factor", 0.0, 1.0),
    )
