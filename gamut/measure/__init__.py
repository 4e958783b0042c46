"""Instrument files in: measured samples of printed patches as theta_h BRDF samples.

Readers for what real instruments export, each returning :class:`Samples` (patch,
composite, geometry, ``theta_h``, ``theta_d``, linear sRGB BRDF values):

- :func:`read_cgats`: CGATS.17 text, the ArgyllCMS ``.ti3`` dialect included;
- :func:`read_cxf`: CxF3 XML with multi-angle geometry (aspecular angles such as 45as15);
- :func:`read_gonio_csv`: a plain gonioreflectometer table.

:func:`read_measurements` dispatches by suffix through :data:`READERS`. The fit from samples
to an ink set's curves is :mod:`.fit`; the perturbed "true" inks and the virtual instrument
that close the loop without hardware are :mod:`.truth` and :mod:`.instrument`
(``python -m gamut.measure``). Conventions (aspecular sign,
units, illuminants) are in ``docs/inks.md``, "Measured inks from instrument files".
"""

from __future__ import annotations

from pathlib import Path

from ..registry import Registry
from .cgats import read_cgats, write_cgats
from .cxf import read_cxf, write_cxf
from .geometry import Geometry, aspecular, half_difference, parse_geometry
from .gonio import read_gonio_csv
from .samples import MeasurementError, Samples, concatenate

__all__ = [
    "Geometry",
    "MeasurementError",
    "READERS",
    "Samples",
    "aspecular",
    "concatenate",
    "half_difference",
    "parse_geometry",
    "read_cgats",
    "read_cxf",
    "read_gonio_csv",
    "read_measurements",
    "write_cgats",
    "write_cxf",
]

#: Readers by file suffix.
READERS: Registry = Registry("measurement file type", {
    ".ti3": read_cgats,
    ".txt": read_cgats,
    ".cgats": read_cgats,
    ".cxf": read_cxf,
    ".xml": read_cxf,
    ".csv": read_gonio_csv,
}, error=MeasurementError)


def read_measurements(path: str | Path, **options) -> Samples:
    """Read an instrument file with the reader its suffix names (:data:`READERS`).

    Raises
    ------
    MeasurementError
        An unknown suffix (the known ones are listed) or a bad file.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in READERS:
        raise MeasurementError(f"{Path(path).name}: unknown measurement file type {suffix!r} "
                               f"(known: {', '.join(sorted(READERS))})")
    return READERS.call(suffix, path, **options)
