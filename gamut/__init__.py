"""gamut: reflectance, BRDF similarity metrics, ink sets, projection and svBRDF mapping.

Knows nothing of devices: its output is per-pixel composite-ink weights.
"""
