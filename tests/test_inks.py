"""Ink sets: the shipped reference set, the physical model, subsets, round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gamut.inks import (
    PREDICATES,
    InkSet,
    available_inksets,
    load_inkset,
    read_inkset,
    save_inkset,
    shipped_path,
)
from gamut.inks.__main__ import main as inks_main
from gamut.inks.format import resample_uniform
from gamut.inks.model import REFERENCE_MODEL, build_reference_inkset, composite_curve
from gamut.reflectance import theta_h_edges


@pytest.fixture(scope="module")
def ref() -> InkSet:
    return load_inkset("alps-reference")


def test_shipped_reference_is_listed_and_has_57_composites(ref):
    assert "alps-reference" in available_inksets()
    assert len(ref) == 57 and ref.curves.shape == (57, 90, 3)
    assert ref.physical == ("silver", "gold", "white", "cyan", "magenta", "yellow", "black", "finish")
    assert len(set(ref.names)) == 57
    assert ref.stacks[ref.index("paper")] == ()
    assert ref.stacks[ref.index("silver+cyan+yellow+finish")] == ("silver", "cyan", "yellow", "finish")


def test_shipped_file_equals_fresh_regeneration(ref, tmp_path):
    out = tmp_path / "regen.json"
    assert inks_main(["regenerate", "--out", str(out)]) == 0
    fresh = read_inkset(out)
    assert fresh.names == ref.names and fresh.stacks == ref.stacks
    assert fresh.physical_inks == ref.physical_inks and fresh.description == ref.description
    np.testing.assert_allclose(fresh.curves, ref.curves, rtol=1e-9, atol=0)
    # The text is deterministic too (same machine, same numpy).
    assert out.read_text() == shipped_path("alps-reference").read_text()


def test_shipped_file_matches_model_within_its_printed_precision(ref):
    np.testing.assert_allclose(build_reference_inkset().curves, ref.curves, rtol=1e-9, atol=0)


def test_model_matches_closed_forms():
    # Bare paper is Lambertian: albedo / pi everywhere.
    np.testing.assert_allclose(composite_curve(()), np.tile(np.array(REFERENCE_MODEL.paper_albedo) / np.pi, (90, 1)))
    # A filter over paper: at theta_h -> 0 the round trip is T^2 (normal incidence, 1 / cos = 1),
    # computed here from Snell and Beer-Lambert by hand at the first midpoint.
    t = np.array(REFERENCE_MODEL.filter_transmittance["cyan"])
    th = np.radians(0.5)
    cos_t = np.sqrt(1 - (np.sin(th) / 1.5) ** 2)
    expect = np.array(REFERENCE_MODEL.paper_albedo) / np.pi * t ** (2 / cos_t)
    np.testing.assert_allclose(composite_curve(("cyan",))[0], expect, rtol=1e-12)
    # The finish adds a grey lobe and scales what is beneath by (1 - 0.04)^2.
    base = composite_curve(("white", "magenta"))
    fin = composite_curve(("white", "magenta", "finish"))
    lobe = fin - 0.96**2 * base
    np.testing.assert_allclose(lobe[:, 0], lobe[:, 1], rtol=1e-12)
    np.testing.assert_allclose(lobe[:, 0], lobe[:, 2], rtol=1e-12)
    assert np.all(lobe > 0) and lobe[0, 0] > 10 * lobe[45, 0]


def test_finish_lobe_is_bin_mean_of_ggx_times_fresnel():
    # Independent: brute-force bin means (4000 points per bin) of F0 * D * V for GGX at
    # theta_i = theta_o = theta_h, with D and V written out from Walter et al. 2007.
    fin = composite_curve(("finish",)) - 0.96**2 * composite_curve(())
    alpha = REFERENCE_MODEL.finish_roughness ** 2
    e = theta_h_edges(90)
    for k in (0, 3, 20, 60):
        t = np.linspace(e[k], e[k + 1], 4001)
        t = 0.5 * (t[1:] + t[:-1])
        c = np.cos(t)
        d = alpha**2 / (np.pi * ((alpha**2 - 1) * c**2 + 1) ** 2)
        g1 = 2 * c / (c + np.sqrt(alpha**2 + (1 - alpha**2) * c**2))
        f = 0.04 * d * g1**2 / (4 * c * c)
        assert fin[k, 0] == pytest.approx(f.mean(), rel=1e-5)


def test_filters_darken_and_colour(ref):
    paper = ref.curves[ref.index("paper")]
    for name, dark in (("paper+cyan", 0), ("paper+magenta", 1), ("paper+yellow", 2)):
        c = ref.curves[ref.index(name)]
        assert np.all(c <= paper + 1e-15)
        assert c[0, dark] < 0.1 * c[0].max()
    assert ref.curves[ref.index("paper+black")].max() < 0.01
    silver = ref.curves[ref.index("silver")]
    assert silver[0].min() > 50 * paper[0].max() / 2  # a foil's highlight dwarfs paper


def test_subsets_by_name_predicate_and_physical(ref):
    no_foil = ref.without("silver", "gold")
    assert len(no_foil) == 29
    assert not any({"silver", "gold"} & set(s) for s in no_foil.stacks)
    assert no_foil.physical == ref.physical  # same printer
    diffuse = ref.subset(predicate="diffuse-only")
    assert len(diffuse) == 15  # paper, white x 7 filter sets each, + black
    assert all("finish" not in s and "silver" not in s and "gold" not in s for s in diffuse.stacks)
    picked = ref.subset(names=["gold", "paper"])
    assert picked.names == ("gold", "paper")
    np.testing.assert_array_equal(picked.curves[0], ref.curves[ref.index("gold")])
    custom = ref.subset(predicate=lambda c: len(c.stack) == 1)
    assert set(custom.names) == {"white", "silver", "gold", "paper+finish", "paper+cyan", "paper+magenta",
                                 "paper+yellow", "paper+black"}
    assert set(PREDICATES) >= {"all", "no-foil", "no-finish", "diffuse-only"}
    with pytest.raises(KeyError, match="unknown ink predicate"):
        ref.subset(predicate="shiny")
    with pytest.raises(KeyError, match="unknown physical ink"):
        ref.without("silverr")
    with pytest.raises(KeyError, match="no composite named"):
        ref.subset(names=["nope"])


def test_curves_are_read_only(ref):
    with pytest.raises(ValueError):
        ref.curves[0, 0, 0] = 1.0


@pytest.mark.parametrize("layout", ["inline", "npz"])
def test_save_load_round_trip(ref, tmp_path, layout):
    path = save_inkset(ref.subset(predicate="no-finish"), tmp_path / "set.json", curves=layout)
    back = load_inkset(path)
    assert back.names == ref.subset(predicate="no-finish").names
    np.testing.assert_allclose(back.curves, ref.subset(predicate="no-finish").curves, rtol=1e-9)
    doc = json.loads(path.read_text())
    assert doc["format"] == "printerd-inkset" and doc["version"] == 1
    assert ("curves" in doc) == (layout == "npz")


def test_resample_uniform_conserves_bin_integrals(ref):
    c = ref.curves[:3]
    coarse = resample_uniform(c, 30)
    # Independent: mean of each consecutive triple of 1-degree bins.
    np.testing.assert_allclose(coarse, c.reshape(3, 30, 3, 3).mean(axis=2), rtol=1e-9)
    fine = resample_uniform(c, 180)
    np.testing.assert_allclose(fine[:, ::2], c, rtol=1e-9)
    np.testing.assert_allclose(fine[:, 1::2], c, rtol=1e-9)


def test_load_with_other_grid(ref):
    p = load_inkset("alps-reference", n_theta=45)
    assert p.curves.shape == (57, 45, 3)
    np.testing.assert_allclose(p.curves, ref.curves.reshape(57, 45, 2, 3).mean(axis=2), rtol=1e-9)


def test_cli_show_check_and_errors(capsys, tmp_path):
    assert inks_main(["list"]) == 0
    assert "alps-reference" in capsys.readouterr().out
    assert inks_main(["show", "alps-reference"]) == 0
    assert "silver+cyan+finish" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "printerd-inkset", "version": 1}')
    assert inks_main(["check", str(bad)]) == 2  # bad input
    assert "bad.json: name: missing field" in capsys.readouterr().err


def test_cli_import_into_a_missing_folder_is_an_error_not_a_traceback(ref, tmp_path, capsys):
    csv_path = save_inkset(ref.subset(names=["paper"]), tmp_path / "m.csv")
    out = tmp_path / "no" / "such" / "out.json"
    assert inks_main(["import", str(csv_path), str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("python -m gamut.inks: ") and "out.json" in err and "cannot write" in err
