"""gamut: reflectance, BRDF similarity metrics, ink sets, projection and svBRDF mapping.

Knows nothing of devices: its output is per-pixel composite-ink weights.
"""

import sys as _sys


def _m_package() -> str:
    """The top-level package of a ``python -m`` command still loading (else ``""``)."""
    argv = getattr(_sys, "orig_argv", [])
    if _sys.argv[:1] != ["-m"] or "-m" not in argv[:-1]:
        return ""
    return argv[argv.index("-m") + 1].split(".")[0]


# `python -m gamut...|halftone|benchmarks` is loading its module: a Ctrl-C from here on is
# exit 130 with one line. Not for devices or sim (they import halftone.folder, never gamut).
if _m_package() in ("gamut", "halftone", "benchmarks"):
    from .cli import install_startup_guard as _guard

    _guard()
