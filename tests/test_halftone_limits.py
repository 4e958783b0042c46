"""Ink limits: property tests of the capping rule against a per-pixel plain-Python version."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halftone import InkLimiter, apply_ink_limits, ink_coverage
from tests.inkstacks import Stacks

WITH_EMPTY = Stacks(
    names=("paper", "white", "white+cyan", "silver+cyan", "silver+white+finish", "black"),
    stacks=((), ("white",), ("white", "cyan"), ("silver", "cyan"), ("silver", "white", "finish"),
            ("black",)),
)
NO_EMPTY = Stacks(
    names=("white", "white+cyan", "cyan", "magenta", "silver+white", "finish"),
    stacks=(("white",), ("white", "cyan"), ("cyan",), ("magenta",), ("silver", "white"),
            ("finish",)),
)


def rule_one_pixel(w: list[float], inkset: Stacks, limits: dict[str, float]) -> list[float]:
    """The documented rule written out for one pixel with plain lists."""
    w = list(w)
    limited = [i for i, s in enumerate(inkset.stacks) if any(ink in limits for ink in s)]
    empty = next((i for i, s in enumerate(inkset.stacks) if not s), None)
    free = [i for i in range(len(w)) if i not in limited]
    for ink in inkset.physical:
        if ink not in limits:
            continue
        inside = [i for i, s in enumerate(inkset.stacks) if ink in s]
        c = sum(w[i] for i in inside)
        if c <= limits[ink]:
            continue
        for i in inside:
            w[i] *= limits[ink] / c
        excess = c - limits[ink]
        if empty is not None:
            w[empty] += excess
        else:
            total = sum(w[i] for i in free)
            for i in free:
                w[i] += excess * (w[i] / total if total > 0 else 1 / len(free))
    return w


weights_strategy = st.lists(st.floats(0, 1), min_size=6, max_size=6).filter(lambda v: sum(v) > 1e-3)
limit_strategy = st.dictionaries(st.sampled_from(["white", "cyan", "silver"]),
                                 st.floats(0, 1), min_size=1, max_size=3)


@settings(max_examples=200, deadline=None)
@given(raw=st.lists(weights_strategy, min_size=1, max_size=8), limits=limit_strategy,
       with_empty=st.booleans())
def test_caps_hold_weights_stay_convex_and_rule_matches(raw, limits, with_empty):
    inkset = WITH_EMPTY if with_empty else NO_EMPTY
    w = np.array(raw, dtype=np.float64)
    w /= w.sum(axis=1, keepdims=True)
    w = w.reshape(1, -1, 6)
    out = apply_ink_limits(w, inkset, limits)
    assert out.shape == w.shape
    assert (out >= -1e-12).all()
    np.testing.assert_allclose(out.sum(-1), 1.0, atol=1e-12)
    cov = ink_coverage(out, inkset)
    for ink, cap in limits.items():
        assert (cov[ink] <= cap + 1e-12).all()
    for j in range(w.shape[1]):
        expected = rule_one_pixel(list(w[0, j]), inkset, limits)
        np.testing.assert_allclose(out[0, j], expected, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(raw=st.lists(weights_strategy, min_size=1, max_size=8), cap=st.floats(0, 1))
def test_pixels_under_the_cap_are_unchanged_and_scaling_keeps_proportions(raw, cap):
    w = np.array(raw)
    w /= w.sum(axis=1, keepdims=True)
    out = apply_ink_limits(w[None], WITH_EMPTY, {"white": cap})[0]
    white = [1, 2, 4]
    cov = w[:, white].sum(1)
    under = cov <= cap
    np.testing.assert_array_equal(out[under], w[under])
    for j in np.flatnonzero(~under):
        # The white composites keep their ratios, non-white ones other than paper keep theirs.
        np.testing.assert_allclose(out[j, white], w[j, white] * cap / cov[j], atol=1e-12)
        np.testing.assert_allclose(out[j, [3, 5]], w[j, [3, 5]], atol=1e-12)


def test_pure_white_example():
    w = np.zeros((1, 1, 6))
    w[0, 0, 1] = 1.0
    out = apply_ink_limits(w, WITH_EMPTY, {"white": 0.8})
    np.testing.assert_allclose(out[0, 0], [0.2, 0.8, 0, 0, 0, 0])
    out = apply_ink_limits(np.roll(w, -1, axis=-1), NO_EMPTY, {"white": 0.8})
    # No empty composite: the excess is shared equally by the free composites (all at 0).
    np.testing.assert_allclose(out[0, 0], [0.8, 0, 0.2 / 3, 0.2 / 3, 0, 0.2 / 3])


def test_bad_limits():
    with pytest.raises(ValueError, match="'blue': not a physical ink"):
        InkLimiter(WITH_EMPTY, {"blue": 0.5})
    with pytest.raises(ValueError, match="'white' must be in \\[0, 1\\]"):
        InkLimiter(WITH_EMPTY, {"white": 1.5})
    only_white = Stacks(names=("w", "wc"), stacks=(("white",), ("white", "cyan")))
    with pytest.raises(ValueError, match="every composite contains a limited ink"):
        InkLimiter(only_white, {"white": 0.5})
    with pytest.raises(ValueError, match="negative at pixel \\(row 0, column 1\\)"):
        apply_ink_limits(np.array([[[1, 0, 0, 0, 0, 0], [1.5, -0.5, 0, 0, 0, 0]]]), WITH_EMPTY,
                         {"white": 0.5})
    with pytest.raises(ValueError, match="5 inks on its last axis; the ink set has 6"):
        apply_ink_limits(np.full((1, 1, 5), 0.2), WITH_EMPTY, {"white": 0.5})


def test_reference_inkset_limits_fall_back_to_paper():
    from gamut.inks import load_inkset

    inkset = load_inkset("alps-reference")
    n = len(inkset.names)
    w = np.random.default_rng(4).dirichlet(np.full(n, 0.3), size=(8, 8))
    limits = {"white": 0.05, "silver": 0.1}
    out = apply_ink_limits(w, inkset, limits)
    cov = ink_coverage(out, inkset)
    assert all((cov[ink] <= cap + 1e-12).all() for ink, cap in limits.items())
    paper = inkset.names.index("paper")
    untouched = [i for i, s in enumerate(inkset.stacks) if s and not {"white", "silver"} & set(s)]
    np.testing.assert_array_equal(out[..., untouched], w[..., untouched])
    assert (out[..., paper] >= w[..., paper]).all()
    np.testing.assert_allclose(out.sum(-1), 1.0, atol=1e-12)
