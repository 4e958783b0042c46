"""The one registry helper: every registry of the package looks names and parameters up alike."""

from __future__ import annotations

import numpy as np
import pytest

from gamut.inks import load_inkset
from gamut.metric import METRICS, get_metric
from gamut.project import PROJECTION_METHODS, ProjectionError, Projector
from gamut.registry import Registry
from gamut.svbrdf import MAPPING_METHODS, map_svbrdf
from gamut.testcases import figure9_cases, figure9_inkset
from halftone.diffuse import DIFFUSION_METHODS
from halftone.resample import RESAMPLE_METHODS, resample_bands

REGISTRIES = [(METRICS, ValueError, "unknown metric 'nope'"),
              (PROJECTION_METHODS, ProjectionError, "unknown projection method 'nope'"),
              (MAPPING_METHODS, ValueError, "unknown svBRDF mapping method 'nope'"),
              (DIFFUSION_METHODS, ValueError, "unknown method 'nope'"),
              (RESAMPLE_METHODS, ValueError, "unknown method 'nope'")]


@pytest.mark.parametrize("registry, error, message", REGISTRIES)
def test_every_registry_names_the_known_entries(registry, error, message):
    assert isinstance(registry, Registry)
    with pytest.raises(error, match=f"^{message}; known: {', '.join(registry)}$"):
        registry.lookup("nope")
    with pytest.raises(error, match="unknown"):
        registry.lookup(["unhashable"])


def test_unknown_parameters_are_found_from_the_signature():
    with pytest.raises(ValueError, match=r"^metric '1/f': unexpected keyword argument 'bins'; accepted: n_theta, p$"):
        get_metric("1/f", bins=45)
    assert get_metric("1/f", n_theta=45, p=2.0).n_theta == 45
    inks = load_inkset("alps-reference")
    projector = Projector(inks)
    with pytest.raises(ProjectionError, match="projection method 'batched': unexpected keyword argument 'start'"):
        projector.project(inks.curves[:2], method="batched", start="uniform")
    case = figure9_cases(8, 4)["edge"]
    with pytest.raises(ValueError, match="svBRDF mapping method 'clip': unexpected keyword argument 'n_clusters'"):
        map_svbrdf(case.curves(), figure9_inkset(), method="clip", n_clusters=3)
    with pytest.raises(ValueError, match="unknown method 'cubic'"):
        next(resample_bands(np.ones((2, 2, 1)), (4, 4), method="cubic"))


def test_a_type_error_inside_a_method_is_not_taken_for_a_bad_parameter(monkeypatch):
    # The old dispatch read TypeError texts: a bug inside a method that raised
    # "unexpected keyword argument" became a user error. Now it propagates as it is.
    def broken(ctx, alpha=1.0):
        raise TypeError("f() got an unexpected keyword argument 'x'")

    monkeypatch.setitem(MAPPING_METHODS, "broken", broken)
    case = figure9_cases(8, 4)["edge"]
    with pytest.raises(TypeError, match="unexpected keyword argument 'x'"):
        map_svbrdf(case.curves(), figure9_inkset(), method="broken", alpha=2.0)


def test_registry_decorator_and_var_keywords():
    reg = Registry("widget", error=KeyError)

    @reg.register("any")
    def anything(**kw):
        return kw

    reg.register("two", lambda a, b=1: a + b)
    assert reg.call("any", z=3) == {"z": 3}
    assert reg.call("two", 1, b=2) == 3
    with pytest.raises(KeyError, match="widget 'two': unexpected keyword argument 'a'; accepted: b"):
        reg.call("two", 1, a=2)
    assert list(reg) == ["any", "two"] and "two" in reg
