"""Instrument colour values to linear sRGB BRDF values, through colour-science.

Instruments report *reflectance factors* (1 for the perfect reflecting diffuser): spectra,
or CIE XYZ / CIELAB computed under a stated illuminant and observer. The project's curves are
BRDF values (1/sr) in linear sRGB (D65 white, ``docs/reflectance.md``); the perfect diffuser
is ``1 / pi`` there. So a value becomes ``RGB / pi`` with

- spectra: ``colour.msds_to_XYZ`` (ASTM E308 weighting under the stated illuminant, default
  D65, CIE 1931 2 degree observer), normalised so the perfect diffuser has ``Y = 1``;
- XYZ or Lab under a white other than D65 (graphic-arts files use D50): Bradford chromatic
  adaptation to D65 (``colour.XYZ_to_RGB``), which maps the data's white to sRGB white;
- XYZ to linear sRGB: the IEC 61966-2-1 primaries, no transfer function.

References
----------
.. [E308] ASTM E308, Standard Practice for Computing the Colors of Objects by Using the CIE
   System.
.. [sRGB] IEC 61966-2-1:1999.
.. [Col] colour-science (``colour.msds_to_XYZ``, ``colour.XYZ_to_RGB``, ``colour.Lab_to_XYZ``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ILLUMINANTS",
    "OBSERVERS",
    "observer_name",
    "white_xy",
    "spectral_to_xyz",
    "lab_to_xyz",
    "xyz_to_brdf_rgb",
]

#: Illuminants accepted in files (colour-science names).
ILLUMINANTS = ("A", "C", "D50", "D55", "D65", "D75", "F2", "F7", "F11")

#: Observer spellings in files -> colour-science's names.
OBSERVERS = {
    "2": "CIE 1931 2 Degree Standard Observer",
    "10": "CIE 1964 10 Degree Standard Observer",
}


def observer_name(text: str | None) -> str:
    """colour-science's observer name for ``"2"``, ``"2_Degree"``, ``"10deg"``... (default 2)."""
    if text is None or not str(text).strip():
        return OBSERVERS["2"]
    digits = "".join(ch for ch in str(text) if ch.isdigit())
    if digits not in OBSERVERS:
        raise ValueError(f"unknown observer {text!r} (known: 2, 10 degree)")
    return OBSERVERS[digits]


def _illuminant(name: str) -> str:
    key = str(name).strip().upper()
    if key not in ILLUMINANTS:
        raise ValueError(f"unknown illuminant {name!r} (known: {', '.join(ILLUMINANTS)})")
    return key


def white_xy(illuminant: str = "D65", observer: str | None = None) -> NDArray[np.float64]:
    """CIE xy chromaticity of an illuminant's white for an observer."""
    import colour

    return np.asarray(colour.CCS_ILLUMINANTS[observer_name(observer)][_illuminant(illuminant)], dtype=np.float64)


def spectral_to_xyz(wavelengths: ArrayLike, factors: ArrayLike, illuminant: str = "D65",
                    observer: str | None = None) -> NDArray[np.float64]:
    """XYZ (perfect diffuser ``Y = 1``) of reflectance-factor spectra ``(..., n_wl)``.

    ``wavelengths`` (nm) must be uniformly spaced (what instruments export).
    """
    import colour

    wl = np.asarray(wavelengths, dtype=np.float64)
    r = np.asarray(factors, dtype=np.float64)
    if wl.ndim != 1 or wl.size < 3 or r.shape[-1] != wl.size:
        raise ValueError(f"{r.shape[-1]} spectral values for {wl.size} wavelengths")
    step = np.diff(wl)
    if np.any(step <= 0) or np.ptp(step) > 1e-6 * max(1.0, step[0]):
        raise ValueError("wavelengths must be uniformly spaced and increasing")
    cmfs = colour.MSDS_CMFS[observer_name(observer)]
    sd_illuminant = colour.SDS_ILLUMINANTS[_illuminant(illuminant)]
    shape = colour.SpectralShape(float(wl[0]), float(wl[-1]), float(step[0]))
    flat = r.reshape(-1, wl.size)
    msds = colour.MultiSpectralDistributions(flat.T, shape.wavelengths)
    # colour-science aligns the illuminant to the observer's range and says so every call
    with colour.utilities.suppress_warnings(colour_runtime_warnings=True):
        xyz = colour.msds_to_XYZ(msds, cmfs, sd_illuminant, method="Integration", shape=shape) / 100.0
    return np.asarray(xyz, dtype=np.float64).reshape(r.shape[:-1] + (3,))


def lab_to_xyz(lab: ArrayLike, illuminant: str = "D50", observer: str | None = None) -> NDArray[np.float64]:
    """XYZ (white ``Y = 1``) of CIELAB values relative to ``illuminant``'s white."""
    import colour

    return np.asarray(colour.Lab_to_XYZ(np.asarray(lab, dtype=np.float64), white_xy(illuminant, observer)))


def xyz_to_brdf_rgb(xyz: ArrayLike, illuminant: str = "D65", observer: str | None = None) -> NDArray[np.float64]:
    """Linear sRGB BRDF values (1/sr) of reflectance-factor XYZ under ``illuminant``.

    Bradford-adapted to D65 when the white differs; divided by pi (the perfect diffuser's
    BRDF). Negative components (colours outside sRGB) are kept: callers decide.
    """
    import colour

    xyz = np.asarray(xyz, dtype=np.float64)
    src = white_xy(illuminant, observer)
    cat = None if _illuminant(illuminant) == "D65" else "Bradford"
    rgb = colour.XYZ_to_RGB(xyz, colour.RGB_COLOURSPACES["sRGB"], illuminant=src,
                            chromatic_adaptation_transform=cat, apply_cctf_encoding=False)
    return np.asarray(rgb, dtype=np.float64) / np.pi
