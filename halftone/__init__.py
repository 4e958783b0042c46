"""halftone: composite-ink weights -> one composite per printer dot -> binary separations.

Knows ink sets (names and stacks of physical inks) but not BRDFs. The pipeline, band by band::

    resample_bands -> apply_ink_limits -> Diffuser.process / diffuse -> separations
    -> write_separations

(``stream_halftone`` runs the middle stages, preparing the next band in a worker thread.)

See ``docs/halftone.md``.
"""

from .diffuse import DIFFUSION_METHODS, Diffuser, DiffusionMethod, diffuse
from .folder import (SeparationFolder, SeparationFolderError, SeparationWriter, iter_bands,
                     read_job, read_separations, write_separations)
from .inkstacks import InkStacks, check_inkset, empty_composite, stack_membership
from .limits import InkLimiter, apply_ink_limits, ink_coverage
from .pipeline import HalftoneBand, stream_halftone
from .reconstruct import hvs_error, hvs_kernel, render_halftone
from .resample import printer_shape, resample_bands
from .separate import iter_separation_bands, separations
from .validate import check_weights

__all__ = [
    "DIFFUSION_METHODS",
    "DiffusionMethod",
    "Diffuser",
    "diffuse",
    "InkStacks",
    "check_inkset",
    "empty_composite",
    "stack_membership",
    "InkLimiter",
    "apply_ink_limits",
    "ink_coverage",
    "HalftoneBand",
    "stream_halftone",
    "hvs_error",
    "hvs_kernel",
    "render_halftone",
    "printer_shape",
    "resample_bands",
    "iter_separation_bands",
    "separations",
    "check_weights",
    "SeparationFolder",
    "SeparationFolderError",
    "SeparationWriter",
    "iter_bands",
    "read_job",
    "read_separations",
    "write_separations",
]
