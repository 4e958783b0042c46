"""Plain gonioreflectometer CSV: one row per (patch, geometry), BRDF values per channel.

::

    # any comment lines
    patch,composite,theta_i,phi_i,theta_o,phi_o,r,g,b
    p001,paper,45,180,45,0,0.2601,0.2570,0.2411

Angles in degrees (:mod:`.geometry` conventions: directions away from the surface, polar
from the normal). ``patch`` and ``composite`` are optional (``composite`` defaults to the
patch, ``patch`` to ``"sample"``). Channels: ``r,g,b`` (linear sRGB BRDF, 1/sr) or
``X,Y,Z`` (BRDF in 1/sr as CIE XYZ under D65, converted by :mod:`.colorimetry` times pi
back and forth, i.e. linearly).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from . import colorimetry
from .geometry import half_difference
from .samples import MeasurementError, Samples, read_bounded

__all__ = ["ANGLE_COLUMNS", "read_gonio_csv"]

ANGLE_COLUMNS = ("theta_i", "phi_i", "theta_o", "phi_o")


def read_gonio_csv(path: str | Path) -> Samples:
    """Read a gonioreflectometer CSV (module docstring).

    Raises
    ------
    MeasurementError
        ``"<file>: line <k>: <column>: <problem>"``: missing columns, wrong counts, values
        that are not numbers, NaN, angles below the surface.
    """
    src, text = read_bounded(path)
    lines = [(k + 1, ln) for k, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise MeasurementError(f"{src}: empty file")
    rows = list(csv.reader([ln for _, ln in lines]))
    header = [h.strip() for h in rows[0]]
    col = {h: i for i, h in enumerate(header)}
    missing = [c for c in ANGLE_COLUMNS if c not in col]
    if missing:
        raise MeasurementError(f"{src}: line {lines[0][0]}: header: missing {', '.join(missing)}")
    if all(c in col for c in "rgb"):
        channels, kind = ("r", "g", "b"), "rgb"
    elif all(c in col for c in "XYZ"):
        channels, kind = ("X", "Y", "Z"), "xyz"
    else:
        raise MeasurementError(f"{src}: line {lines[0][0]}: header: no r,g,b or X,Y,Z columns")
    data, patch, comp, where = [], [], [], []
    for (lineno, _), row in zip(lines[1:], rows[1:]):
        if len(row) != len(header):
            raise MeasurementError(f"{src}: line {lineno}: {len(row)} values for {len(header)} columns")
        vals = []
        for c in ANGLE_COLUMNS + channels:
            cell = row[col[c]].strip()
            try:
                v = float(cell)
            except ValueError:
                raise MeasurementError(f"{src}: line {lineno}: {c}: not a number: {cell!r}") from None
            if not np.isfinite(v):
                raise MeasurementError(f"{src}: line {lineno}: {c}: non-finite value {cell!r}")
            vals.append(v)
        if not (0 <= vals[0] < 90 and 0 <= vals[2] < 90):
            raise MeasurementError(f"{src}: line {lineno}: theta_i/theta_o: outside [0, 90) deg (below the surface)")
        data.append(vals)
        p = row[col["patch"]].strip() if "patch" in col else "sample"
        patch.append(p)
        comp.append(row[col["composite"]].strip() if "composite" in col else p)
        where.append(f"{src}: line {lineno}")
    if not data:
        raise MeasurementError(f"{src}: no data rows")
    a = np.array(data)
    th, td = half_difference(a[:, 0], a[:, 1], a[:, 2], a[:, 3])
    rgb = a[:, 4:] if kind == "rgb" else colorimetry.xyz_to_brdf_rgb(a[:, 4:]) * np.pi
    geometry = tuple(f"{t:g}/{p:g}/{u:g}/{q:g}" for t, p, u, q in a[:, :4])
    return Samples(src, tuple(patch), tuple(comp), geometry, th, td, rgb, tuple(where),
                   {"format": "gonio-csv", "illuminant": "D65"})
