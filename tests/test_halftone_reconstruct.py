"""HVS reconstruction error: kernels against their closed forms, and what the error ranks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from halftone import diffuse, hvs_error, hvs_kernel
from halftone.reconstruct import dots_per_degree, lowpass


def test_nasanen_kernel_has_the_exponential_csf_as_its_spectrum():
    dpd = dots_per_degree(600, 12)
    f0 = (0.525 * math.log(11) + 3.91) / dpd  # cycles per dot
    k = hvs_kernel(600, 12, "nasanen")
    r = k.shape[0] // 2
    x = np.arange(-r, r + 1)
    assert k.shape[0] == k.shape[1] and np.isclose(k.sum(), 1.0)
    np.testing.assert_allclose(k, k.T)
    for f in (0.25 * f0, 0.5 * f0, f0, 2 * f0):
        # The kernel's DTFT along x at frequency f; truncation costs ~ s/R = 10 % of the mass.
        response = float((k.sum(axis=0) * np.cos(2 * np.pi * f * x)).sum())
        assert abs(response - math.exp(-f / f0)) < 0.1, (f / f0, response)


def test_gaussian_kernel_width():
    k = hvs_kernel(600, 12, "gaussian", sigma_arcmin=2.0)
    sigma = 2.0 / 60 * dots_per_degree(600, 12)
    r = k.shape[0] // 2
    x = np.arange(-r, r + 1)
    assert np.isclose(k.sum(), 1.0)
    assert abs(math.sqrt((k.sum(axis=0) * x * x).sum()) - sigma) < 0.01 * sigma


def test_exact_weights_have_zero_error():
    rng = np.random.default_rng(0)
    idx = rng.integers(0, 3, size=(100, 100))
    assert hvs_error(idx, np.eye(3)[idx]) < 1e-12


def test_fine_texture_is_less_visible_than_coarse():
    h = w = 128
    y, x = np.mgrid[0:h, 0:w]
    half = np.full((h, w, 2), 0.5)
    checker = (x + y) % 2
    stripes = (x // 8) % 2
    e_fine = hvs_error(checker, half)
    e_coarse = hvs_error(stripes, half)
    assert e_fine < 0.1 * e_coarse
    # Further away, the same coarse stripes are less visible.
    assert hvs_error(stripes, half, viewing_distance=36, margin=40) < e_coarse


def test_error_diffusion_beats_a_threshold_halftone():
    # A smooth ramp between two composites: diffusion vs rounding each dot to its largest weight.
    h, w = 96, 256
    t = np.linspace(0, 1, w)[None, :].repeat(h, 0)
    weights = np.stack([t, 1 - t], axis=-1)
    rounded = weights.argmax(-1)
    assert hvs_error(diffuse(weights), weights) < 0.25 * hvs_error(rounded, weights)


def test_lowpass_reflects_borders():
    plane = np.ones((20, 30, 1))
    np.testing.assert_allclose(lowpass(plane, hvs_kernel(300, 12)), 1.0, atol=1e-12)


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown HVS model 'mtf'"):
        hvs_kernel(600, 12, "mtf")
    with pytest.raises(ValueError, match="viewing_distance must be > 0"):
        hvs_kernel(600, 0)
    with pytest.raises(ValueError, match="does not match"):
        hvs_error(np.zeros((4, 4), int), np.zeros((4, 5, 2)))
