"""The reference physical model of a foil + white + CMYK + gloss reflectance printer.

Until a real printer is characterised, the project's gamut is modelled on the Alps-style
printer of Matusik et al. (2009), whose 57 composite inks Pereira & Rusinkiewicz (2012,
figure 2a) use: bare paper, white ink, silver and gold foil as *bases*; transparent cyan,
magenta and yellow filters over them (alone and in pairs), black over paper; and an optional
clear gloss *finish* on top. Every curve is a theta_h curve at ``theta_d = 0``
(``theta_i = theta_o = theta_h``, see :mod:`gamut.reflectance`).

The layer model (``docs/inks.md`` states it with every constant):

- **Diffuse bases** (paper, white): Lambertian, ``albedo / pi``.
- **Foil bases** (silver, gold): a GGX microfacet lobe with coloured ``F0`` (a conductor's
  normal-incidence reflectance), plus a small diffuse term for the foil's scatter
  (:func:`gamut.reflectance.cook_torrance_ggx`).
- **Filters** (C, M, Y, K): non-scattering absorbing layers of refractive index 1.5 with
  normal-incidence transmittance ``T`` per channel and pass. Light crosses the layer twice (in
  and out) along the refracted direction, so Beer-Lambert gives the factor
  ``T ** (2 / cos theta_t)``, ``sin theta_t = sin theta_h / 1.5``; stacked filters multiply.
- **Finish**: a smooth dielectric overcoat (index 1.5, ``F0 = ((n - 1) / (n + 1))^2 = 0.04``):
  a narrow GGX lobe of its own plus everything beneath attenuated by ``(1 - F)^2`` (light
  enters and leaves through the interface). At ``theta_d = 0`` the Fresnel term is exactly
  ``F0``. Refraction into the finish is not modelled for what lies beneath (its lobe
  narrowing is a second-order effect on the shape).

The constants are plausible, not measured; :mod:`gamut.inks.measured` replaces the whole
model with a real printer's data without code changes.

References
----------
.. [MAG09] W. Matusik et al., "Printing Spatially-Varying Reflectance", ACM TOG 28(5), 2009.
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, figure 2a.
.. [WMLT07] B. Walter et al., "Microfacet Models for Refraction through Rough Surfaces",
   EGSR 2007 (GGX).
.. [Kub54] P. Kubelka, "New contributions to the optics of intensely light-scattering
   materials", JOSA 44, 1954 (filters over a reflecting base, here without scattering).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..reflectance import N_THETA, cook_torrance_ggx, lambert, theta_h_midpoints
from .format import InkSet, PhysicalInk

__all__ = [
    "REFERENCE_NAME",
    "PHYSICAL_INKS",
    "PrinterModel",
    "REFERENCE_MODEL",
    "filter_transmittance",
    "composite_curve",
    "reference_stacks",
    "build_reference_inkset",
]

REFERENCE_NAME = "alps-reference"

#: The printer's physical inks in print order: foils first (they are laid on bare paper),
#: then white, the four filters, and the clear finish last.
PHYSICAL_INKS: tuple[PhysicalInk, ...] = (
    PhysicalInk("silver", "foil"),
    PhysicalInk("gold", "foil"),
    PhysicalInk("white", "opaque"),
    PhysicalInk("cyan", "filter"),
    PhysicalInk("magenta", "filter"),
    PhysicalInk("yellow", "filter"),
    PhysicalInk("black", "filter"),
    PhysicalInk("finish", "finish"),
)


@dataclass(frozen=True)
class PrinterModel:
    """Constants of the layer model (linear sRGB, per channel).

    Attributes
    ----------
    paper_albedo, white_albedo : tuple of float
        Lambertian albedos of the bare substrate and of the white ink.
    foil_f0 : dict
        Foil name -> normal-incidence reflectance (the lobe's colour).
    foil_roughness : dict
        Foil name -> GGX perceptual roughness (``alpha = roughness^2``).
    foil_diffuse : dict
        Foil name -> albedo of the foil's small diffuse scatter.
    filter_transmittance : dict
        Filter name -> transmittance per pass at normal incidence.
    layer_index : float
        Refractive index of filters and finish.
    finish_roughness : float
        GGX perceptual roughness of the finish's interface.
    """

    paper_albedo: tuple[float, float, float] = (0.82, 0.81, 0.76)
    white_albedo: tuple[float, float, float] = (0.90, 0.90, 0.89)
    foil_f0: dict[str, tuple[float, float, float]] = field(default_factory=lambda: {
        "silver": (0.95, 0.94, 0.91),
        "gold": (0.98, 0.76, 0.37),
    })
    foil_roughness: dict[str, float] = field(default_factory=lambda: {"silver": 0.25, "gold": 0.28})
    foil_diffuse: dict[str, tuple[float, float, float]] = field(default_factory=lambda: {
        "silver": (0.02, 0.02, 0.02),
        "gold": (0.02, 0.015, 0.008),
    })
    filter_transmittance: dict[str, tuple[float, float, float]] = field(default_factory=lambda: {
        "cyan": (0.22, 0.78, 0.93),
        "magenta": (0.90, 0.25, 0.72),
        "yellow": (0.96, 0.92, 0.18),
        "black": (0.10, 0.10, 0.11),
    })
    layer_index: float = 1.5
    finish_roughness: float = 0.2

    @property
    def finish_f0(self) -> float:
        """Normal-incidence Fresnel reflectance of the finish, ``((n - 1) / (n + 1))^2``."""
        n = self.layer_index
        return ((n - 1.0) / (n + 1.0)) ** 2


REFERENCE_MODEL = PrinterModel()

_BASES = ("paper", "white", "silver", "gold")
_FILTER_SETS: tuple[tuple[str, ...], ...] = (
    (), ("cyan",), ("magenta",), ("yellow",),
    ("cyan", "magenta"), ("cyan", "yellow"), ("magenta", "yellow"),
)


def filter_transmittance(filters: tuple[str, ...], model: PrinterModel = REFERENCE_MODEL,
                         n_theta: int = N_THETA) -> NDArray[np.float64]:
    """Round-trip transmittance (n_theta, 3) of a stack of filters at ``theta_i = theta_h``.

    ``prod_f T_f ** (2 / cos theta_t)`` with Snell's ``sin theta_t = sin theta_h / n``.
    """
    theta = theta_h_midpoints(n_theta)
    cos_t = np.sqrt(1.0 - (np.sin(theta) / model.layer_index) ** 2)
    out = np.ones((n_theta, 3))
    for f in filters:
        t = np.asarray(model.filter_transmittance[f], dtype=np.float64)
        out *= t[None, :] ** (2.0 / cos_t[:, None])
    return out


def composite_curve(stack: tuple[str, ...], model: PrinterModel = REFERENCE_MODEL,
                    n_theta: int = N_THETA) -> NDArray[np.float64]:
    """The modelled curve (n_theta, 3) of one stack of physical inks in print order.

    The base is the first layer if it is a foil or white, else bare paper; filters follow;
    ``"finish"``, if present, is last.
    """
    layers = list(stack)
    finish = bool(layers) and layers[-1] == "finish"
    if finish:
        layers = layers[:-1]
    if layers and layers[0] in model.foil_f0:
        foil = layers.pop(0)
        base = cook_torrance_ggx(np.asarray(model.foil_diffuse[foil]), np.asarray(model.foil_f0[foil]),
                                 model.foil_roughness[foil], n_theta=n_theta)
    elif layers and layers[0] == "white":
        layers.pop(0)
        base = lambert(np.asarray(model.white_albedo), n_theta=n_theta)
    else:
        base = lambert(np.asarray(model.paper_albedo), n_theta=n_theta)
    unknown = [f for f in layers if f not in model.filter_transmittance]
    if unknown:
        raise ValueError(f"stack {list(stack)}: {unknown} are not filters of the model (bases come first)")
    curve = base * filter_transmittance(tuple(layers), model, n_theta)
    if finish:
        f0 = model.finish_f0
        lobe = cook_torrance_ggx(np.zeros(3), np.full(3, f0), model.finish_roughness, n_theta=n_theta)
        curve = lobe + (1.0 - f0) ** 2 * curve
    return curve


def reference_stacks() -> list[tuple[str, tuple[str, ...]]]:
    """(name, stack) of the 57 reference composites, in their canonical order.

    4 bases x 7 filter sets (none, C, M, Y, CM, CY, MY) x {matte, finish} = 56, plus matte
    black on paper.
    """
    out = []
    for base in _BASES:
        for filters in _FILTER_SETS:
            for finish in (False, True):
                stack = (() if base == "paper" else (base,)) + filters + (("finish",) if finish else ())
                name = "+".join((base,) + filters + (("finish",) if finish else ()))
                out.append((name, stack))
    out.append(("paper+black", ("black",)))
    return out


def build_reference_inkset(model: PrinterModel = REFERENCE_MODEL, n_theta: int = N_THETA) -> InkSet:
    """The reference ink set, freshly computed from ``model``."""
    pairs = reference_stacks()
    curves = np.stack([composite_curve(stack, model, n_theta) for _, stack in pairs])
    return InkSet(
        name=REFERENCE_NAME,
        physical_inks=PHYSICAL_INKS,
        names=tuple(n for n, _ in pairs),
        stacks=tuple(s for _, s in pairs),
        curves=curves,
        description=(
            "Modelled Alps-style foil/white/CMYK/gloss printer (Matusik et al. 2009; Pereira & "
            "Rusinkiewicz 2012, fig. 2a): 4 bases x 7 filter sets x {matte, finish} + matte black. "
            "Regenerate with `python -m gamut.inks regenerate`; model in gamut/inks/model.py."
        ),
        source=f"{REFERENCE_NAME} (model)",
    )
