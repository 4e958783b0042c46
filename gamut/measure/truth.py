""""True" inks for closing the loop without hardware: seeded perturbations of the model.

A real printer's inks differ from :data:`gamut.inks.model.REFERENCE_MODEL`; to test
characterisation end to end on the simulator, :func:`perturbed_model` draws a printer whose
constants differ from the shipped ones within :data:`PERTURBATION` (uniform, per channel where
the constant is RGB, one generator seeded by ``seed``):

- albedos (paper, white) and foil scatter: multiplied by ``albedo`` (clipped to [0, 0.98]);
- foil colour ``F0``: multiplied by ``f0`` (clipped to 1);
- roughness (each foil, the finish): multiplied by ``roughness``;
- tint of each filter: its transmittance raised to a power in ``tint`` (a denser or lighter
  layer, per channel, so hue shifts too).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..inks.format import InkSet
from ..inks.model import REFERENCE_MODEL, PrinterModel, build_reference_inkset
from ..reflectance import N_THETA

__all__ = ["PERTURBATION", "perturbed_model", "true_inkset"]

#: Ranges (low, high) of the factors and exponents :func:`perturbed_model` draws.
PERTURBATION = {
    "albedo": (0.9, 1.1),
    "f0": (0.92, 1.04),
    "roughness": (0.8, 1.25),
    "tint": (0.85, 1.15),
}


def perturbed_model(seed: int, base: PrinterModel = REFERENCE_MODEL, ranges: dict | None = None) -> PrinterModel:
    """A printer model drawn around ``base`` (module docstring); the same seed, the same inks."""
    r = dict(PERTURBATION, **(ranges or {}))
    rng = np.random.default_rng(seed)

    def u(key, n=3):
        lo, hi = r[key]
        return rng.uniform(lo, hi, n)

    def rgb(v, key, top):
        return tuple(float(x) for x in np.clip(np.asarray(v) * u(key), 0.0, top))

    return replace(
        base,
        paper_albedo=rgb(base.paper_albedo, "albedo", 0.98),
        white_albedo=rgb(base.white_albedo, "albedo", 0.98),
        foil_f0={k: rgb(v, "f0", 1.0) for k, v in base.foil_f0.items()},
        foil_roughness={k: float(v * u("roughness", 1)[0]) for k, v in base.foil_roughness.items()},
        foil_diffuse={k: rgb(v, "albedo", 0.98) for k, v in base.foil_diffuse.items()},
        filter_transmittance={k: tuple(float(x) for x in np.asarray(v) ** u("tint"))
                              for k, v in base.filter_transmittance.items()},
        finish_roughness=float(base.finish_roughness * u("roughness", 1)[0]),
    )


def true_inkset(seed: int, n_theta: int = N_THETA) -> InkSet:
    """The reference composites computed with :func:`perturbed_model` ``(seed)``."""
    inks = build_reference_inkset(perturbed_model(seed), n_theta=n_theta)
    return InkSet(name=f"true-inks-seed{seed}", physical_inks=inks.physical_inks, names=inks.names,
                  stacks=inks.stacks, curves=inks.curves,
                  description=f"perturbed reference model, seed {seed} (gamut.measure.truth)",
                  source=f"true-inks-seed{seed}")
