"""CGATS.17 text files (ArgyllCMS ``.ti3`` included): reader and writer.

A file is one or more tables. Each table is a first line naming the file type
(``CGATS.17``, ``CTI3``, ``IT8.7/2``...), keyword lines (``KEYWORD "NAME"`` declares a new
keyword; ``NAME value``), ``NUMBER_OF_FIELDS n``, ``BEGIN_DATA_FORMAT`` field names
``END_DATA_FORMAT``, ``NUMBER_OF_SETS m`` and ``BEGIN_DATA`` m rows ``END_DATA``; ``#``
starts a comment. Accepted fields:

- ``SAMPLE_ID`` (required): the patch id; ``SAMPLE_NAME`` (optional): its composite name;
- values, the first present of: spectral ``SPECTRAL_NM400`` / ``SPECTRAL_NM_400`` /
  ``SPECTRAL_400`` / ``SPEC_400`` (ArgyllCMS), reflectance factors scaled by the
  ``SPECTRAL_NORM`` keyword (default 100: percent, as ArgyllCMS writes), ``XYZ_X XYZ_Y XYZ_Z``
  (white ``Y = 100``), ``LAB_L LAB_A LAB_B``;
- geometry: a per-row ``GEOMETRY`` field, else the table's ``MEASUREMENT_GEOMETRY`` keyword
  (``45as15``, ``45:0``); ArgyllCMS writes neither, so :func:`read_cgats` takes a
  ``geometry`` argument for those (chartread's instruments are 45:0 or 0:45).

Illuminant and observer: keywords ``ILLUMINANT`` (default D50, the graphic-arts condition
of ISO 13655, for XYZ and Lab; spectra are weighted under ``illuminant=`` of the reader,
default D65) and ``OBSERVER`` (default 2 degree).

References
----------
.. [CGATS17] ANSI CGATS.17-2009, Graphic technology -- Exchange format for colour and
   process control data using XML or ASCII text (ISO 28178).
.. [Argyll] G. Gill, ArgyllCMS, "CGATS file format" and ".ti3 file format" documentation.
"""

from __future__ import annotations

import re
import shlex
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.atomic import atomic_file
from . import colorimetry
from .geometry import half_difference, parse_geometry
from .samples import MeasurementError, Samples, read_bounded

__all__ = ["read_cgats", "write_cgats"]

_SPECTRAL = re.compile(r"^(?:SPEC|SPECTRAL)_(?:NM_?)?(\d+(?:\.\d+)?)$", re.IGNORECASE)


def _tables(src: str, text: str):
    """Yield ``(keywords, fields, rows)`` per table; rows are ``(line, [cells])``."""
    lines = text.splitlines()
    k = 0
    n = len(lines)

    def fail(lineno: int, problem: str) -> MeasurementError:
        return MeasurementError(f"{src}: line {lineno}: {problem}")

    while k < n:
        # skip blank lines and comments between tables
        while k < n and (not lines[k].strip() or lines[k].lstrip().startswith("#")):
            k += 1
        if k >= n:
            return
        start = k + 1
        k += 1  # the file-type line
        keywords: dict[str, str] = {}
        fields: list[str] | None = None
        n_fields = n_sets = None
        while k < n:
            lineno = k + 1
            try:
                parts = shlex.split(lines[k], comments=True)
            except ValueError:
                raise fail(lineno, "unbalanced quotes") from None
            k += 1
            if not parts:
                continue
            head = parts[0].upper()
            if head == "BEGIN_DATA_FORMAT":
                fields = []
                while k < n and lines[k].strip().upper() != "END_DATA_FORMAT":
                    fields.extend(lines[k].split("#", 1)[0].split())
                    k += 1
                if k >= n:
                    raise fail(lineno, "BEGIN_DATA_FORMAT without END_DATA_FORMAT (truncated?)")
                k += 1
                if n_fields is not None and n_fields != len(fields):
                    raise fail(lineno, f"NUMBER_OF_FIELDS is {n_fields} but the data format lists {len(fields)} fields")
            elif head == "BEGIN_DATA":
                if fields is None:
                    raise fail(lineno, "BEGIN_DATA before BEGIN_DATA_FORMAT")
                rows = []
                while k < n and lines[k].strip().upper() != "END_DATA":
                    try:
                        cells = shlex.split(lines[k], comments=True)
                    except ValueError:
                        raise fail(k + 1, "unbalanced quotes") from None
                    if cells:
                        rows.append((k + 1, cells))
                    k += 1
                if k >= n:
                    raise fail(lineno, f"BEGIN_DATA without END_DATA (truncated after {len(rows)} sets?)")
                k += 1
                if n_sets is not None and n_sets != len(rows):
                    raise fail(lineno, f"NUMBER_OF_SETS is {n_sets} but {len(rows)} sets follow")
                yield start, keywords, fields, rows
                break
            elif head in ("NUMBER_OF_FIELDS", "NUMBER_OF_SETS"):
                try:
                    v = int(parts[1])
                    if v < 0:
                        raise ValueError
                except (IndexError, ValueError):
                    raise fail(lineno, f"{head}: expected a non-negative integer") from None
                if head == "NUMBER_OF_FIELDS":
                    n_fields = v
                else:
                    n_sets = v
            elif head == "KEYWORD":
                continue
            else:
                keywords[head] = " ".join(parts[1:])
        else:
            raise MeasurementError(f"{src}: line {start}: table without BEGIN_DATA (truncated?)")


def read_cgats(path: str | Path, geometry: str | None = None, illuminant: str = "D65") -> Samples:
    """Read a CGATS.17 / ArgyllCMS ``.ti3`` file (module docstring for what is accepted).

    Parameters
    ----------
    path : str or Path
    geometry : str, optional
        Geometry of tables that state none (``"45:0"`` for an i1Pro ``.ti3``).
    illuminant : str
        Illuminant spectra are weighted under (observer from the ``OBSERVER`` keyword).

    Returns
    -------
    Samples

    Raises
    ------
    MeasurementError
        ``"<file>: line <k>: <problem>"``: truncated tables, counts that disagree, missing
        fields, unknown geometry, non-numeric, NaN or infinite values.
    """
    src, text = read_bounded(path)
    out: dict[str, list] = {k: [] for k in ("patch", "composite", "geometry", "ti", "pi", "to", "po", "rgb", "where")}
    meta: dict[str, str] = {"format": "CGATS.17"}
    n_tables = 0
    for start, kw, fields, rows in _tables(src, text):
        n_tables += 1
        up = [f.upper() for f in fields]
        col = {f: i for i, f in enumerate(up)}
        if "SAMPLE_ID" not in col:
            raise MeasurementError(f"{src}: line {start}: data format has no SAMPLE_ID field")
        spectral = sorted((float(m.group(1)), i) for i, f in enumerate(up) if (m := _SPECTRAL.match(f)))
        observer = kw.get("OBSERVER")
        try:
            colorimetry.observer_name(observer)
        except ValueError as exc:
            raise MeasurementError(f"{src}: line {start}: OBSERVER: {exc}") from None
        for key, label in (("INSTRUMENT", "instrument"), ("CREATED", "date"), ("ORIGINATOR", "originator")):
            if key in kw:
                meta.setdefault(label, kw[key])
        if spectral:
            kind, idx = "spectral", [i for _, i in spectral]
            wl = np.array([w for w, _ in spectral])
        elif all(f in col for f in ("XYZ_X", "XYZ_Y", "XYZ_Z")):
            kind, idx = "xyz", [col["XYZ_X"], col["XYZ_Y"], col["XYZ_Z"]]
        elif all(f in col for f in ("LAB_L", "LAB_A", "LAB_B")):
            kind, idx = "lab", [col["LAB_L"], col["LAB_A"], col["LAB_B"]]
        else:
            raise MeasurementError(f"{src}: line {start}: no SPECTRAL_, XYZ_ or LAB_ fields")
        table_geom = kw.get("MEASUREMENT_GEOMETRY") or geometry
        ill = kw.get("ILLUMINANT", "D50") if kind != "spectral" else illuminant
        meta.setdefault("illuminant", ill)
        meta.setdefault("observer", colorimetry.observer_name(observer))
        values = []
        for lineno, cells in rows:
            if len(cells) != len(fields):
                raise MeasurementError(f"{src}: line {lineno}: {len(cells)} values for {len(fields)} fields")
            g_text = cells[col["GEOMETRY"]] if "GEOMETRY" in col else table_geom
            if g_text is None:
                raise MeasurementError(f"{src}: line {lineno}: no geometry (no GEOMETRY field, no "
                                       "MEASUREMENT_GEOMETRY keyword, none given)")
            try:
                g = parse_geometry(g_text)
            except ValueError as exc:
                raise MeasurementError(f"{src}: line {lineno}: {exc}") from None
            row = []
            for i in idx:
                try:
                    v = float(cells[i])
                except ValueError:
                    raise MeasurementError(f"{src}: line {lineno}: {fields[i]}: not a number: {cells[i]!r}") from None
                if not np.isfinite(v):
                    raise MeasurementError(f"{src}: line {lineno}: {fields[i]}: non-finite value {cells[i]!r}")
                row.append(v)
            values.append(row)
            pid = cells[col["SAMPLE_ID"]]
            out["patch"].append(pid)
            out["composite"].append(cells[col["SAMPLE_NAME"]] if "SAMPLE_NAME" in col else pid)
            out["geometry"].append(g.label)
            for key, v in zip(("ti", "pi", "to", "po"), (g.theta_i, g.phi_i, g.theta_o, g.phi_o)):
                out[key].append(v)
            out["where"].append(f"{src}: line {lineno}")
        if not values:
            continue
        vals = np.array(values)
        try:
            if kind == "spectral":
                norm = float(kw.get("SPECTRAL_NORM", "100"))
                xyz = colorimetry.spectral_to_xyz(wl, vals / norm, ill, observer)
            elif kind == "xyz":
                xyz = vals / 100.0
            else:
                xyz = colorimetry.lab_to_xyz(vals, ill, observer)
            rgb = colorimetry.xyz_to_brdf_rgb(xyz, ill, observer)
        except ValueError as exc:
            raise MeasurementError(f"{src}: line {start}: {exc}") from None
        out["rgb"].extend(rgb)
    if not n_tables:
        raise MeasurementError(f"{src}: no CGATS table")
    if not out["patch"]:
        raise MeasurementError(f"{src}: no data sets")
    th, td = half_difference(out["ti"], out["pi"], out["to"], out["po"])
    return Samples(src, tuple(out["patch"]), tuple(out["composite"]), tuple(out["geometry"]), th, td,
                   np.array(out["rgb"]), tuple(out["where"]), meta)


def write_cgats(path: str | Path, patches: Sequence[tuple[str, str]], geometries: Sequence[str],
                xyz: np.ndarray, keywords: dict[str, str] | None = None) -> Path:
    """Write a multi-angle CGATS.17 file: one table per geometry, XYZ (white ``Y = 100``).

    Parameters
    ----------
    patches : sequence of (patch id, composite name)
    geometries : sequence of str
        Geometry labels (each a table's ``MEASUREMENT_GEOMETRY``).
    xyz : ndarray, shape (n_geometries, n_patches, 3)
        Reflectance-factor XYZ under D65 (``ILLUMINANT D65``), white ``Y = 1``.
    keywords : dict, optional
        Further keywords (``INSTRUMENT``, ``CREATED``, ``ORIGINATOR``).
    """
    path = Path(path)
    chunks = []
    for g, table in zip(geometries, xyz):
        lines = ["CGATS.17", 'KEYWORD "MEASUREMENT_GEOMETRY"', f'MEASUREMENT_GEOMETRY "{g}"',
                 'KEYWORD "ILLUMINANT"', 'ILLUMINANT "D65"', 'KEYWORD "OBSERVER"', 'OBSERVER "2"']
        for k, v in (keywords or {}).items():
            if k not in ("ORIGINATOR", "CREATED", "DESCRIPTOR"):  # CGATS.17's own keywords
                lines.append(f'KEYWORD "{k}"')
            lines.append(f'{k} "{v}"')
        lines += ["NUMBER_OF_FIELDS 5", "BEGIN_DATA_FORMAT", "SAMPLE_ID SAMPLE_NAME XYZ_X XYZ_Y XYZ_Z",
                  "END_DATA_FORMAT", f"NUMBER_OF_SETS {len(patches)}", "BEGIN_DATA"]
        for (pid, name), v in zip(patches, table):
            lines.append(f'{pid} "{name}" ' + " ".join(f"{100 * x:.6f}" for x in v))
        lines.append("END_DATA")
        chunks.append("\n".join(lines))
    with atomic_file(path) as tmp:
        tmp.write_text("\n\n".join(chunks) + "\n", encoding="utf-8")
    return path
