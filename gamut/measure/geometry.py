"""Measurement geometries and their half/difference angles (theta_h, theta_d).

Every instrument geometry, whatever the file calls it, is reduced to the two angles of
Rusinkiewicz's (1998) half/difference parametrisation: ``theta_h``, the angle between the
surface normal and the half vector ``h = (wi + wo) / |wi + wo|``, and ``theta_d``, the angle
between the incident direction and ``h``. The project's curves are functions of ``theta_h``
(``docs/reflectance.md``); ``theta_d`` is kept with every sample.

Conventions (``docs/inks.md``, "Measurement geometry"): directions point *away* from the
surface; polar angles ``theta`` from the normal, azimuths ``phi`` in degrees. An *aspecular*
geometry ``<inc>as<a>`` (ASTM E2194, DIN 6175-2) lights the sample at ``inc`` degrees in the
plane ``phi_i = 180`` and views it in the plane of incidence at ``a`` degrees from the
specular direction, counted positive *towards the illuminator*: ``45as15`` views at 30 degrees
from the normal on the specular side, ``45as110`` at 65 degrees on the illuminator's side,
``45as-15`` at 60 degrees beyond the specular direction.

References
----------
.. [Rus98] S. Rusinkiewicz, "A New Change of Variables for Efficient BRDF Representation",
   Eurographics Workshop on Rendering, 1998.
.. [E2194] ASTM E2194, Standard Practice for Multiangle Color Measurement of Metal Flake
   Pigmented Materials (aspecular angles).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Geometry",
    "aspecular",
    "parse_geometry",
    "direction",
    "half_difference",
    "ASPECULAR_PATTERN",
]

#: ``45as15``, ``45as-15``, ``15as80``: incidence and aspecular angle in degrees.
ASPECULAR_PATTERN = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*as\s*(-?\d+(?:\.\d+)?)\s*$", re.IGNORECASE)
_BIDIRECTIONAL = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*[:/]\s*(\d+(?:\.\d+)?)\s*$")


@dataclass(frozen=True)
class Geometry:
    """One bidirectional measurement geometry (degrees).

    Attributes
    ----------
    theta_i, phi_i : float
        Incident direction (towards the light): polar angle from the normal, azimuth.
    theta_o, phi_o : float
        Viewing direction (towards the detector).
    label : str
        The name the file gave it (``"45as15"``, ``"45:0"``, or the four angles).
    """

    theta_i: float
    phi_i: float
    theta_o: float
    phi_o: float
    label: str = ""

    def half_difference(self) -> tuple[float, float]:
        """``(theta_h, theta_d)`` in degrees (:func:`half_difference`)."""
        th, td = half_difference([self.theta_i], [self.phi_i], [self.theta_o], [self.phi_o])
        return float(th[0]), float(td[0])


def aspecular(incidence: float, angle: float) -> Geometry:
    """The in-plane geometry ``<incidence>as<angle>`` (module docstring for the sign).

    Raises
    ------
    ValueError
        If the incidence is outside [0, 90) or the viewing direction would lie at or below
        the surface.
    """
    if not 0.0 <= incidence < 90.0:
        raise ValueError(f"incidence {incidence:g} deg outside [0, 90)")
    view = incidence - angle  # signed polar angle of the viewer, > 0 on the specular side
    if abs(view) >= 90.0:
        raise ValueError(f"aspecular angle {angle:g} deg at incidence {incidence:g} deg views at or below the surface")
    label = f"{incidence:g}as{angle:g}"
    return Geometry(float(incidence), 180.0, float(abs(view)), 0.0 if view >= 0 else 180.0, label)


def parse_geometry(text: str) -> Geometry:
    """A geometry from its name: ``"45as15"`` (aspecular) or ``"45:0"`` / ``"45/0"``.

    ``i:o`` is in-plane illumination at ``i`` and viewing at ``o`` degrees on opposite sides
    of the normal (45:0 is 45as45; 0:45 is incidence 0, view 45).

    Raises
    ------
    ValueError
        ``unknown geometry '...'`` for anything else.
    """
    m = ASPECULAR_PATTERN.match(text)
    if m:
        g = aspecular(float(m.group(1)), float(m.group(2)))
        return Geometry(g.theta_i, g.phi_i, g.theta_o, g.phi_o, text.strip())
    m = _BIDIRECTIONAL.match(text)
    if m:
        ti, to = float(m.group(1)), float(m.group(2))
        if ti >= 90 or to >= 90:
            raise ValueError(f"unknown geometry {text!r} (angles must be below 90 deg)")
        return Geometry(ti, 180.0, to, 0.0, text.strip())
    raise ValueError(f"unknown geometry {text!r} (expected e.g. 45as15 or 45:0)")


def direction(theta_deg: ArrayLike, phi_deg: ArrayLike) -> NDArray[np.float64]:
    """Unit vectors ``(..., 3)`` for polar angle ``theta`` and azimuth ``phi`` (degrees)."""
    t = np.radians(np.asarray(theta_deg, dtype=np.float64))
    p = np.radians(np.asarray(phi_deg, dtype=np.float64))
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


def half_difference(theta_i: ArrayLike, phi_i: ArrayLike, theta_o: ArrayLike,
                    phi_o: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``theta_h`` and ``theta_d`` (degrees) of geometries given by their four angles.

    Computed with vectors ([Rus98]): ``h = normalize(wi + wo)``, ``theta_h = angle(n, h)``,
    ``theta_d = angle(wi, h)``; arctan2 of cross and dot products keeps small angles exact.

    Raises
    ------
    ValueError
        If a direction is below the surface (polar angle outside [0, 90]) or ``wi = -wo``.
    """
    ti, to = np.asarray(theta_i, dtype=np.float64), np.asarray(theta_o, dtype=np.float64)
    if np.any((ti < 0) | (ti > 90) | (to < 0) | (to > 90)) or not (np.all(np.isfinite(ti)) and np.all(np.isfinite(to))):
        raise ValueError("polar angles must lie in [0, 90] degrees")
    wi, wo = direction(ti, phi_i), direction(to, phi_o)
    s = wi + wo
    norm = np.linalg.norm(s, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("incident and viewing directions are opposite: no half vector")
    h = s / norm
    n = np.array([0.0, 0.0, 1.0])

    def angle(a: NDArray, b: NDArray) -> NDArray:
        return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))

    return angle(np.broadcast_to(n, h.shape), h), angle(wi, h)
