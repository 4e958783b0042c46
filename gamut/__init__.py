"""gamut: reflectance, BRDF similarity metrics, ink sets, projection and svBRDF mapping.

Knows nothing of devices: its output is per-pixel composite-ink weights.
"""

import sys as _sys

if _sys.argv[:1] == ["-m"]:  # `python -m gamut...` (or halftone, benchmarks) is loading its module
    from .cli import install_startup_guard as _guard

    _guard()
