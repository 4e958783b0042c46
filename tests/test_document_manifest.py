"""The manifest parser: valid manifests parse and re-serialise; anything else is a DocumentError.

The fuzz tests feed random JSON-like structures, mutated valid manifests and random bytes;
the only exception allowed out of the parser is :class:`DocumentError`.
"""

from __future__ import annotations

import copy
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gamut.document import DocumentError, parse_manifest, parse_manifest_bytes
from gamut.document.schema import MAX_MANIFEST_BYTES, check_member_name

PAGE = {"width_px": 1011, "height_px": 638, "ppi": 300, "width_mm": 85.6, "height_mm": 54.0}

BASIS = {
    "format": "printerd-svbrdf", "version": 1, "page": PAGE, "n_theta": 90, "form": "basis",
    "description": "a card",
    "materials": [
        {"name": "paper", "model": "lambert", "params": {"albedo": [0.8, 0.8, 0.78]}},
        {"name": "gold", "model": "ward", "params": {"rho_d": 0.1, "rho_s": [0.9, 0.7, 0.3], "alpha": 0.05}},
        {"name": "gloss", "model": "ggx", "params": {"diffuse": 0.02, "f0": 0.04, "roughness": 0.1}},
        {"name": "plastic", "model": "gltf", "params": {"base_color": [0.1, 0.2, 0.8], "metallic": 0,
                                                        "roughness": 0.3}},
        {"name": "measured", "table": "curves/measured.npy"},
    ],
    "weights": [
        {"member": "maps/w0.exr", "colorspace": "linear", "materials": ["paper", "gold", "gloss"]},
        {"member": "maps/w1.png", "colorspace": "linear", "materials": ["plastic", "measured"]},
    ],
    "weight_tolerance": 0.02,
}

PBR = {
    "format": "printerd-svbrdf", "version": 1, "page": PAGE, "form": "pbr",
    "pbr": {"workflow": "metallic-roughness",
            "base_color": {"member": "maps/base.png", "colorspace": "srgb"},
            "base_color_factor": [1, 0.9, 0.8],
            "metallic_roughness": {"member": "maps/mr.png", "colorspace": "linear"},
            "metallic_factor": 1, "roughness_factor": 0.5},
}

SPEC_GLOSS = {
    "format": "printerd-svbrdf", "version": 1, "page": PAGE, "form": "pbr",
    "pbr": {"workflow": "specular-glossiness",
            "diffuse": {"member": "maps/d.png", "colorspace": "srgb"},
            "specular_glossiness": {"member": "maps/sg.png", "colorspace": "srgb"},
            "glossiness_factor": 0.8},
}


@pytest.mark.parametrize("valid", [BASIS, PBR, SPEC_GLOSS], ids=["basis", "pbr", "spec-gloss"])
def test_valid_manifests_parse_and_round_trip(valid):
    m = parse_manifest(copy.deepcopy(valid), "x.svbrdf")
    again = parse_manifest_bytes(m.to_json(), "x.svbrdf")
    assert again == m
    assert again.page.width_px == 1011 and again.page.ppi == 300.0


def test_basis_manifest_fields():
    m = parse_manifest(copy.deepcopy(BASIS))
    assert [x.name for x in m.basis.materials] == ["paper", "gold", "gloss", "plastic", "measured"]
    assert m.basis.materials[1].params["rho_d"] == (0.1, 0.1, 0.1)  # one number means grey
    assert m.table_members() == {"curves/measured.npy": "materials[4].table"}
    assert set(m.image_members()) == {"maps/w0.exr", "maps/w1.png"}
    assert m.basis.weight_tolerance == 0.02


def _mutated(base: dict, path: list, value=None, delete: bool = False) -> dict:
    m = copy.deepcopy(base)
    node = m
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return m


@pytest.mark.parametrize("path, value, where", [
    (["n_theta"], 0, "n_theta"),
    (["n_theta"], 90.0, "n_theta"),
    (["page", "ppi"], 0, "page.ppi"),
    (["page", "ppi"], True, "page.ppi"),
    (["page", "ppi"], 10**400, "page.ppi"),
    (["page", "width_px"], 10**400, "page.width_px"),
    (["form"], "svbrdf", "form"),
    (["materials"], [], "materials"),
    (["materials", 0, "name"], "../x", "materials[0].name"),
    (["materials", 0, "model"], "phong", "materials[0].model"),
    (["materials", 0, "params", "albedo"], [0.1, 0.2], "materials[0].params.albedo"),
    (["materials", 0, "params", "albedo"], 1.5, "materials[0].params.albedo"),
    (["materials", 1, "params", "alpha"], "wide", "materials[1].params.alpha"),
    (["materials", 4, "table"], "curves/measured.json", "materials[4].table"),
    (["materials", 4, "table"], "/abs/measured.npy", "materials[4].table"),
    (["weights", 0, "colorspace"], "srgb", "weights[0].colorspace"),
    (["weights", 1, "materials"], ["plastic"], "weights"),  # "measured" left unweighted
    (["weights", 1, "materials"], ["plastic", "measured", "paper"], "weights[1].materials[2]"),
    (["weight_tolerance"], 0.5, "weight_tolerance"),
    (["description"], 5, "description"),
    (["extra"], 1, "unknown field(s) 'extra'"),
])
def test_bad_fields_are_named(path, value, where):
    with pytest.raises(DocumentError) as info:
        parse_manifest(_mutated(BASIS, path, value), "doc.svbrdf")
    assert str(info.value).startswith("doc.svbrdf: ")
    assert where in str(info.value)


@pytest.mark.parametrize("key", ["format", "version", "page", "form", "materials", "weights"])
def test_missing_required_fields(key):
    with pytest.raises(DocumentError, match="missing|needs"):
        parse_manifest(_mutated(BASIS, [key], delete=True))


def test_packed_and_separate_metallic_exclude_each_other():
    m = _mutated(PBR, ["pbr", "metallic"], {"member": "maps/m.png", "colorspace": "linear"})
    with pytest.raises(DocumentError, match="pbr.metallic_roughness: the packed map excludes"):
        parse_manifest(m)


def test_form_specific_fields_do_not_mix():
    with pytest.raises(DocumentError, match="weights: not allowed in a document of form 'pbr'"):
        parse_manifest(dict(copy.deepcopy(PBR), weights=[]))


def test_oversized_and_non_utf8_manifests():
    with pytest.raises(DocumentError, match="bytes, at most"):
        parse_manifest_bytes(b" " * (MAX_MANIFEST_BYTES + 1))
    with pytest.raises(DocumentError, match="not UTF-8"):
        parse_manifest_bytes(b'{"format": "\xff"}')
    with pytest.raises(DocumentError, match="malformed JSON"):
        parse_manifest_bytes(b'{"version": ' + b"9" * 5000 + b"}")
    with pytest.raises(DocumentError, match="nested too deeply"):
        parse_manifest_bytes(b"[" * 100000 + b"]" * 100000)


@pytest.mark.parametrize("name", ["a/../b", "/a", "a\\b", "", "a//b", "a/./b", "c:/x", "a b", "x" * 300])
def test_member_name_rules(name):
    with pytest.raises(ValueError):
        check_member_name(name)


def test_plain_member_names_pass():
    assert check_member_name("maps/base_color.v2.png") == "maps/base_color.v2.png"


# ------------------------------------------------------------------------------------------------
# fuzz

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.sampled_from([10**400, -10**400]) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=10), children, max_size=5),
    max_leaves=30,
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


def _parse_or_refuse(obj) -> None:
    try:
        parse_manifest(obj, "fuzz.svbrdf")
    except DocumentError as exc:
        assert str(exc).startswith("fuzz.svbrdf")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(json_values)
def test_fuzz_random_structures(obj):
    _parse_or_refuse(obj)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from([BASIS, PBR, SPEC_GLOSS]), st.data())
def test_fuzz_mutated_valid_manifests(base, data):
    m = copy.deepcopy(base)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths(m) if p]
        if not paths:
            break
        path = data.draw(st.sampled_from(paths))
        node = m
        for key in path[:-1]:
            node = node[key]
        if data.draw(st.booleans()):
            node[path[-1]] = data.draw(json_values)
        elif isinstance(node, dict):
            del node[path[-1]]
        else:
            node.pop(path[-1])
    _parse_or_refuse(m)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([BASIS, PBR, SPEC_GLOSS]), st.data())
def test_fuzz_mutated_manifest_bytes(base, data):
    text = bytearray(json.dumps(base).encode())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(text) - 1))
        text[i] = data.draw(st.integers(0, 255))
    try:
        parse_manifest_bytes(bytes(text), "fuzz.svbrdf")
    except DocumentError:
        pass


def test_the_specification_example_parses():
    """The manifest shown in docs/document-format.md is a valid one."""
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "document-format.md").read_text()
    block = text.split("```json", 1)[1].split("```", 1)[0]
    m = parse_manifest_bytes(block.encode(), "document-format.md")
    assert m.form == "basis" and [x.name for x in m.basis.materials] == ["paper", "gold_foil", "measured_ink"]
