"""halftone: composite-ink weights -> one composite per printer dot -> binary separations.

Knows ink sets (names and stacks of physical inks) but not BRDFs. The pipeline, band by band::

    resample_bands -> apply_ink_limits -> Diffuser.process / diffuse -> separations
    -> write_separations

(``stream_halftone`` runs the middle stages, preparing the next band in a worker thread.)

See ``docs/halftone.md``.

The separation folder (:mod:`halftone.folder`: what devices and the simulator read and write)
and the ink-set protocol (:mod:`halftone.inkstacks`) are imported with the package; everything
that needs the compiled kernels (numba) is imported on first use of its name, so that
``import halftone.folder`` stays light for the device side.
"""

import sys

_argv = getattr(sys, "orig_argv", [])
if sys.argv[:1] == ["-m"] and "-m" in _argv[:-1] and _argv[_argv.index("-m") + 1].split(".")[0] == "halftone":
    # `python -m halftone` is loading: gamut's start-up guard (gamut.cli.install_startup_guard)
    # makes a Ctrl-C from here on exit 130. Never for devices and sim, which import
    # halftone.folder but must not import gamut.
    import gamut  # noqa: F401
del _argv

import importlib
import sys
import types

from .folder import (PHYSICAL_INKS, GrowingReader, GrowingWriter, SeparationFolder,
                     SeparationFolderError, SeparationWriter, is_separation_folder, iter_bands, read_job,
                     read_separations, replacing_folder, write_separations)
from .inkstacks import InkStacks, check_inkset, empty_composite, stack_membership

# Name -> submodule, for the names whose modules import numba (PEP 562 lazy attributes).
_LAZY = {
    "DIFFUSION_METHODS": "diffuse",
    "DiffusionMethod": "diffuse",
    "Diffuser": "diffuse",
    "diffuse": "diffuse",
    "InkLimiter": "limits",
    "apply_ink_limits": "limits",
    "ink_coverage": "limits",
    "HalftoneBand": "pipeline",
    "stream_halftone": "pipeline",
    "hvs_error": "reconstruct",
    "hvs_kernel": "reconstruct",
    "render_halftone": "reconstruct",
    "printer_shape": "resample",
    "resample_bands": "resample",
    "iter_separation_bands": "separate",
    "separations": "separate",
    "check_weights": "validate",
}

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
    "PHYSICAL_INKS",
    "GrowingReader",
    "GrowingWriter",
    "SeparationFolder",
    "SeparationFolderError",
    "SeparationWriter",
    "iter_bands",
    "read_job",
    "read_separations",
    "is_separation_folder",
    "replacing_folder",
    "write_separations",
]


class _Package(types.ModuleType):
    # The submodule halftone.diffuse shares its name with the function diffuse(), which is what
    # the package exports (it did when every submodule was imported here). Importing the
    # submodule sets the package attribute to the module; keep the function instead.
    def __setattr__(self, name: str, value) -> None:
        if name == "diffuse" and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str):
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
