"""Parsing and validating the ``manifest.json`` of an svBRDF document.

The manifest is the only member read before anything else; every size, name and range is
checked here, so nothing later allocates from an unchecked number. The schema itself (the
dataclasses and limits) is :mod:`gamut.document.schema`; ``docs/document-format.md`` is the
specification.

Parsing is strict: unknown keys, duplicate keys, JSON ``NaN``/``Infinity``, wrong types and
out-of-range values are all refused with a :class:`~gamut.document.errors.DocumentError`
naming the field (``materials[1].params.alpha``).

References
----------
.. [glTF] The Khronos Group, "glTF 2.0 Specification", section 3.9 (materials).
.. [JSON] T. Bray, "The JavaScript Object Notation (JSON) Data Interchange Format", RFC 8259.
"""

from __future__ import annotations

import json
import math
from typing import Any

from .errors import DocumentError
from .schema import (
    COLORSPACES,
    DEFAULT_WEIGHT_TOLERANCE,
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_EXTENSIONS,
    MANIFEST_MEMBER,
    MATERIAL_NAME_RE,
    MAX_MANIFEST_BYTES,
    MAX_MATERIALS,
    MAX_N_THETA,
    MAX_PIXELS,
    MAX_SIDE_PX,
    MAX_WEIGHT_TOLERANCE,
    MM_PER_INCH,
    MODEL_PARAMETERS,
    TABLE_EXTENSIONS,
    BasisSpec,
    Manifest,
    MapRef,
    Material,
    MetallicRoughness,
    Page,
    SpecularGlossiness,
    WeightMap,
    check_member_name,
)

__all__ = ["parse_manifest", "parse_manifest_bytes"]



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
        if not MATERIAL_NAME_RE.match(text):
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
    pixel_mm = MM_PER_INCH / ppi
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
