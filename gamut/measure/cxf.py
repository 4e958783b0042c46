"""CxF3 (ISO 17972-1) colour exchange files with multi-angle geometry: reader and writer.

The subset read is what multi-angle spectrophotometers (X-Rite MA-T6/MA-T12, BYK-mac style)
export: ``Resources/ObjectCollection/Object`` elements (``Id``, ``Name``: the patch id and
its composite name), each with ``ColorValues`` holding one value per geometry, any of

- ``ReflectanceSpectrum`` (reflectance factors 0..1, whitespace-separated, ``StartWL``
  attribute or the specification's ``WavelengthRange StartWL Increment``),
- ``ColorCIEXYZ`` (``X Y Z`` children, white ``Y = 100``),
- ``ColorCIELab`` (``L A B`` children),

each naming by ``ColorSpecification`` an entry of ``Resources/ColorSpecificationCollection``:
``TristimulusSpec`` (``Illuminant``, ``Observer``; default D50, 2 degree), and
``MeasurementSpec/GeometryChoice/SingleAngle`` with ``IlluminationAngle`` and
``MeasurementAngle``, the latter read as the *aspecular* angle (``docs/inks.md``); a
specification without angles may carry the geometry in its ``Id`` or ``Name``
(``...45as15``). Several values of one object at one geometry: the first (spectral,
then XYZ, then Lab) is used.

Safety: files larger than :data:`~.samples.MAX_FILE_BYTES` and any document type
declaration (``<!DOCTYPE``, hence any entity definition) are refused before parsing, so no
entity expansion happens.

References
----------
.. [CxF3] ISO 17972-1:2015, Graphic technology -- Colour data exchange format -- Part 1:
   Relationship to CxF3 (CxF/X); X-Rite, "CxF3 Core specification".
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.atomic import atomic_file
from . import colorimetry
from .geometry import ASPECULAR_PATTERN, aspecular, half_difference
from .samples import MeasurementError, Samples, read_bounded

__all__ = ["CXF3_NAMESPACE", "read_cxf", "write_cxf"]

CXF3_NAMESPACE = "http://colorexchangeformat.com/CxF3-core"
_ANGLE_IN_NAME = re.compile(r"(\d+(?:\.\d+)?as-?\d+(?:\.\d+)?)", re.IGNORECASE)


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _child(el: ET.Element, name: str) -> ET.Element | None:
    for c in el:
        if _local(c.tag) == name:
            return c
    return None


def _find_all(el: ET.Element, name: str) -> list[ET.Element]:
    return [e for e in el.iter() if _local(e.tag) == name]


def _text(el: ET.Element | None) -> str | None:
    return None if el is None or el.text is None else el.text.strip()


def _number(text: str | None, where: str) -> float:
    try:
        v = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise MeasurementError(f"{where}: not a number: {text!r}") from None
    if not np.isfinite(v):
        raise MeasurementError(f"{where}: non-finite value {text!r}")
    return v


def _specs(root: ET.Element, src: str) -> dict[str, dict]:
    specs = {}
    for k, cs in enumerate(_find_all(root, "ColorSpecification")):
        sid = cs.get("Id")
        if not sid:
            continue
        where = f"{src}: ColorSpecification[{k}] ({sid})"
        tri = _child(cs, "TristimulusSpec")
        ill = _text(_child(tri, "Illuminant")) if tri is not None else None
        obs = _text(_child(tri, "Observer")) if tri is not None else None
        spec = {"illuminant": ill or "D50", "observer": obs, "geometry": None, "start": None, "step": None}
        try:
            colorimetry.white_xy(spec["illuminant"], obs)
        except ValueError as exc:
            raise MeasurementError(f"{where}: TristimulusSpec: {exc}") from None
        single = next(iter(_find_all(cs, "SingleAngle")), None)
        if single is not None and _child(single, "IlluminationAngle") is not None:
            inc = _number(_text(_child(single, "IlluminationAngle")), f"{where}: IlluminationAngle")
            asp = _number(_text(_child(single, "MeasurementAngle")), f"{where}: MeasurementAngle")
            spec["geometry"] = (inc, asp)
        else:
            m = _ANGLE_IN_NAME.search(sid) or _ANGLE_IN_NAME.search(cs.get("Name", ""))
            if m:
                g = ASPECULAR_PATTERN.match(m.group(1))
                spec["geometry"] = (float(g.group(1)), float(g.group(2)))
        wr = next(iter(_find_all(cs, "WavelengthRange")), None)
        if wr is not None:
            spec["start"] = _number(wr.get("StartWL"), f"{where}: WavelengthRange.StartWL")
            spec["step"] = _number(wr.get("Increment"), f"{where}: WavelengthRange.Increment")
        specs[sid] = spec
    return specs


def read_cxf(path: str | Path, illuminant: str = "D65") -> Samples:
    """Read a CxF3 file (module docstring for the subset accepted).

    Parameters
    ----------
    path : str or Path
    illuminant : str
        Illuminant spectra are weighted under (XYZ and Lab use their specification's).

    Raises
    ------
    MeasurementError
        ``"<file>: Object[i] (<id>): <problem>"`` and the like: not XML, a DTD, an unknown
        geometry or specification, wrong spectral counts, non-numeric or NaN values.
    """
    src, text = read_bounded(path)
    if "<!DOCTYPE" in text or "<!ENTITY" in text:
        raise MeasurementError(f"{src}: document type declarations (DTD, entities) are refused")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        line, colno = exc.position
        raise MeasurementError(f"{src}: line {line}, column {colno}: not well-formed XML ({exc.msg if hasattr(exc, 'msg') else exc})") from None
    if _local(root.tag) != "CxF":
        raise MeasurementError(f"{src}: root element is <{_local(root.tag)}>, expected <CxF>")
    specs = _specs(root, src)
    meta = {"format": "CxF3"}
    info = next(iter(_find_all(root, "FileInformation")), None)
    if info is not None:
        for name, key in (("Creator", "instrument"), ("CreationDate", "date"), ("Description", "description")):
            t = _text(_child(info, name))
            if t:
                meta[key] = t
    rows = {k: [] for k in ("patch", "composite", "geometry", "ti", "pi", "to", "po", "rgb", "where")}
    objects = _find_all(root, "Object")
    if not objects:
        raise MeasurementError(f"{src}: no Object elements")
    for i, obj in enumerate(objects):
        pid = obj.get("Id") or obj.get("Name") or f"#{i}"
        owhere = f"{src}: Object[{i}] ({pid})"
        values = _child(obj, "ColorValues")
        if values is None or len(values) == 0:
            raise MeasurementError(f"{owhere}: no ColorValues")
        seen = set()
        for el in values:
            kind = _local(el.tag)
            if kind not in ("ReflectanceSpectrum", "ColorCIEXYZ", "ColorCIELab"):
                continue
            sid = el.get("ColorSpecification")
            where = f"{owhere}: {kind} ({sid})"
            if sid not in specs:
                raise MeasurementError(f"{where}: unknown ColorSpecification {sid!r}")
            spec = specs[sid]
            if spec["geometry"] is None:
                raise MeasurementError(f"{where}: unknown geometry (no SingleAngle angles, no NNasMM in the Id)")
            if spec["geometry"] in seen:
                continue
            inc, asp = spec["geometry"]
            try:
                g = aspecular(inc, asp)
                if kind == "ReflectanceSpectrum":
                    vals = np.array([_number(t, where) for t in (el.text or "").split()])
                    start = el.get("StartWL") or spec["start"]
                    if start is None or spec["step"] is None:
                        raise MeasurementError(f"{where}: no StartWL / WavelengthRange Increment")
                    wl = float(start) + spec["step"] * np.arange(vals.size)
                    xyz = colorimetry.spectral_to_xyz(wl, vals, illuminant, spec["observer"])
                    rgb = colorimetry.xyz_to_brdf_rgb(xyz, illuminant, spec["observer"])
                else:
                    names = ("X", "Y", "Z") if kind == "ColorCIEXYZ" else ("L", "A", "B")
                    v = np.array([_number(_text(_child(el, n)), f"{where}: {n}") for n in names])
                    xyz = v / 100.0 if kind == "ColorCIEXYZ" else colorimetry.lab_to_xyz(v, spec["illuminant"], spec["observer"])
                    rgb = colorimetry.xyz_to_brdf_rgb(xyz, spec["illuminant"], spec["observer"])
            except MeasurementError:
                raise
            except ValueError as exc:
                raise MeasurementError(f"{where}: {exc}") from None
            seen.add(spec["geometry"])
            rows["patch"].append(pid)
            rows["composite"].append(obj.get("Name") or pid)
            rows["geometry"].append(g.label)
            for key, v in zip(("ti", "pi", "to", "po"), (g.theta_i, g.phi_i, g.theta_o, g.phi_o)):
                rows[key].append(v)
            rows["rgb"].append(rgb)
            rows["where"].append(where)
        if not seen:
            raise MeasurementError(f"{owhere}: no ReflectanceSpectrum, ColorCIEXYZ or ColorCIELab value")
        meta.setdefault("illuminant", illuminant)
    th, td = half_difference(rows["ti"], rows["pi"], rows["to"], rows["po"])
    return Samples(src, tuple(rows["patch"]), tuple(rows["composite"]), tuple(rows["geometry"]), th, td,
                   np.array(rows["rgb"]), tuple(rows["where"]), meta)


def write_cxf(path: str | Path, patches: Sequence[tuple[str, str]], geometries: Sequence[tuple[float, float]],
              xyz: np.ndarray, creator: str, date: str, description: str = "") -> Path:
    """Write a multi-angle CxF3 file with ``ColorCIEXYZ`` values (D65, 2 degree, white 100).

    Parameters
    ----------
    patches : sequence of (patch id, composite name)
    geometries : sequence of (incidence, aspecular angle), degrees
    xyz : ndarray, shape (n_geometries, n_patches, 3)
        Reflectance-factor XYZ, white ``Y = 1``.
    """
    ns = CXF3_NAMESPACE
    ET.register_namespace("cc", ns)
    q = lambda t: f"{{{ns}}}{t}"  # noqa: E731
    root = ET.Element(q("CxF"))
    info = ET.SubElement(root, q("FileInformation"))
    ET.SubElement(info, q("Creator")).text = creator
    ET.SubElement(info, q("CreationDate")).text = date
    ET.SubElement(info, q("Description")).text = description
    res = ET.SubElement(root, q("Resources"))
    coll = ET.SubElement(res, q("ObjectCollection"))
    ids = [f"CS-D65-2-{inc:g}as{asp:g}" for inc, asp in geometries]
    for k, (pid, name) in enumerate(patches):
        obj = ET.SubElement(coll, q("Object"), {"ObjectType": "Target", "Name": name, "Id": pid})
        cv = ET.SubElement(obj, q("ColorValues"))
        for g, sid in enumerate(ids):
            el = ET.SubElement(cv, q("ColorCIEXYZ"), {"ColorSpecification": sid})
            for n, v in zip("XYZ", xyz[g, k]):
                ET.SubElement(el, q(n)).text = f"{100 * v:.6f}"
    specs = ET.SubElement(res, q("ColorSpecificationCollection"))
    for (inc, asp), sid in zip(geometries, ids):
        cs = ET.SubElement(specs, q("ColorSpecification"), {"Id": sid})
        tri = ET.SubElement(cs, q("TristimulusSpec"))
        ET.SubElement(tri, q("Illuminant")).text = "D65"
        ET.SubElement(tri, q("Observer")).text = "2_Degree"
        ET.SubElement(tri, q("Method")).text = "E308"
        ms = ET.SubElement(cs, q("MeasurementSpec"))
        ET.SubElement(ms, q("MeasurementType")).text = "Colorimetric_Reflectance"
        single = ET.SubElement(ET.SubElement(ms, q("GeometryChoice")), q("SingleAngle"))
        ET.SubElement(single, q("IlluminationAngle")).text = f"{inc:g}"
        ET.SubElement(single, q("MeasurementAngle")).text = f"{asp:g}"
    ET.indent(root)
    data = b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"
    path = Path(path)
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return path
