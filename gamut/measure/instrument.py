"""A virtual instrument: measures patches of known inks and writes files like a real one.

It lives in :mod:`gamut` because it needs reflectance (the simulator and the device layer
know separations, not BRDFs). Given an ink set (the "true" inks of :mod:`.truth`, on a
fine grid so narrow lobes are resolved), it reads each composite's curve at the
``theta_h`` of every geometry of an :data:`INSTRUMENTS` entry (linear interpolation between
bin midpoints; the project's curves depend on ``theta_h`` alone), multiplies by
``1 + noise * N(0, 1)`` per channel (instrument repeatability), and writes reflectance-factor
XYZ (D65, 2 degree) as CxF3 or CGATS.17, one patch per composite (``Id`` ``P001``...,
``Name`` the composite).

Instruments:

- ``ma12``: a 12-angle-style multi-angle spectrophotometer: 45 deg incidence at aspecular
  -15, 15, 25, 45, 75, 110 and 15 deg incidence at -15, 15, 45, 80 (so ``theta_h`` 7.5 to 55
  degrees, never near the specular peak);
- ``gonio``: an in-plane gonioreflectometer scan, 45 deg incidence from the specular
  direction out to ``theta_h`` 62 degrees (finely near specular), and 60 deg incidence for
  66 to 74 degrees.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..colour import SRGB_TO_XYZ_D65
from ..inks.format import InkSet
from ..reflectance import theta_h_midpoints
from .cgats import write_cgats
from .cxf import write_cxf
from .geometry import aspecular

__all__ = ["INSTRUMENTS", "instrument_geometries", "measure_inkset", "write_measurement"]

_GONIO_TH = (0, 0.5, 1, 1.5, 2, 2.5, 3, 4, 5, 6, 7, 8, 10, 12, 14, 17, 20, 24, 28, 33, 38, 44, 50, 56, 62)

#: Instrument -> its (incidence, aspecular angle) geometries in degrees.
INSTRUMENTS: dict[str, tuple[tuple[float, float], ...]] = {
    "ma12": ((45, -15), (45, 15), (45, 25), (45, 45), (45, 75), (45, 110),
             (15, -15), (15, 15), (15, 45), (15, 80)),
    "gonio": tuple((45.0, 2.0 * t) for t in _GONIO_TH) + ((60.0, 132.0), (60.0, 140.0), (60.0, 148.0)),
}


def instrument_geometries(instrument: str) -> tuple[tuple[float, float], ...]:
    """The geometries of ``instrument``; ``ValueError`` naming the known ones."""
    if instrument not in INSTRUMENTS:
        raise ValueError(f"unknown instrument {instrument!r}; known: {', '.join(INSTRUMENTS)}")
    return INSTRUMENTS[instrument]


def measure_inkset(inkset: InkSet, instrument: str, noise: float = 0.0,
                   rng: np.random.Generator | None = None) -> NDArray[np.float64]:
    """Measured linear sRGB BRDF values ``(n_geometries, n_composites, 3)``."""
    geoms = instrument_geometries(instrument)
    th = np.array([aspecular(i, a).half_difference()[0] for i, a in geoms])
    mids = np.degrees(theta_h_midpoints(inkset.n_theta))
    c = inkset.curves
    vals = np.stack([[np.interp(th, mids, c[k, :, ch]) for ch in range(3)] for k in range(len(c))])  # (K, 3, G)
    vals = np.moveaxis(vals, 2, 0)  # (G, K, 3)
    if noise:
        rng = rng if rng is not None else np.random.default_rng()
        vals = vals * (1.0 + noise * rng.standard_normal(vals.shape))
    return vals


def write_measurement(path: str | Path, inkset: InkSet, instrument: str, values: NDArray[np.float64],
                      date: str, file_format: str | None = None) -> Path:
    """Write ``values`` (:func:`measure_inkset`) as CxF3 (``.cxf``) or CGATS.17 (``.txt``)."""
    path = Path(path)
    fmt = file_format or ("cxf" if path.suffix.lower() in (".cxf", ".xml") else "cgats")
    geoms = instrument_geometries(instrument)
    patches = [(f"P{k + 1:03d}", n) for k, n in enumerate(inkset.names)]
    xyz = np.pi * values @ SRGB_TO_XYZ_D65.T  # reflectance factor = pi BRDF
    creator = f"printerd virtual {instrument} (gamut.measure.instrument)"
    if fmt == "cxf":
        return write_cxf(path, patches, geoms, xyz, creator, date, description=f"measured {inkset.name}")
    if fmt == "cgats":
        return write_cgats(path, patches, [f"{i:g}as{a:g}" for i, a in geoms], xyz,
                           {"ORIGINATOR": "printerd (gamut.measure)", "INSTRUMENT": creator, "CREATED": date})
    raise ValueError(f"unknown measurement file format {fmt!r}; known: cxf, cgats")
