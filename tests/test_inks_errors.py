"""Ink-set files that must be refused, each with a message naming the file and the field."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from gamut.inks import InkSetError, load_inkset, read_inkset, read_measured_csv, save_inkset, write_measured_csv


@pytest.fixture(scope="module")
def doc(tmp_path_factory) -> dict:
    small = load_inkset("alps-reference").subset(names=["paper", "silver+cyan", "gold+finish"])
    path = save_inkset(small, tmp_path_factory.mktemp("inks") / "small.json")
    return json.loads(path.read_text())


def _write(tmp_path, doc, name="inks.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def _refused(tmp_path, doc, message):
    path = _write(tmp_path, doc)
    with pytest.raises(InkSetError) as info:
        read_inkset(path)
    assert str(info.value).startswith("inks.json: ")
    assert message in str(info.value)
    return str(info.value)


def test_valid_document_loads(tmp_path, doc):
    assert len(read_inkset(_write(tmp_path, doc))) == 3


@pytest.mark.parametrize("field", ["format", "version", "name", "grid", "physical_inks", "composites"])
def test_missing_top_level_field(tmp_path, doc, field):
    d = copy.deepcopy(doc)
    del d[field]
    _refused(tmp_path, d, f"inks.json: {field}: missing field")


def test_missing_composite_fields(tmp_path, doc):
    for field in ("name", "stack", "curve"):
        d = copy.deepcopy(doc)
        del d["composites"][1][field]
        _refused(tmp_path, d, f"composites[1].{field}: missing field")


def test_wrong_format_and_version(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["format"] = "something-else"
    _refused(tmp_path, d, "format: expected 'printerd-inkset'")
    d = copy.deepcopy(doc)
    d["version"] = 7
    _refused(tmp_path, d, "version: unsupported version 7")


def test_unknown_physical_ink_in_stack(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["composites"][1]["stack"] = ["silver", "cyna"]
    _refused(tmp_path, d, "inks.json: composites[1].stack: unknown physical ink 'cyna'")


def test_stack_out_of_print_order_or_repeated(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["composites"][1]["stack"] = ["cyan", "silver"]
    _refused(tmp_path, d, "composites[1].stack: ['cyan', 'silver'] is not in print order")
    d["composites"][1]["stack"] = ["cyan", "cyan"]
    _refused(tmp_path, d, "composites[1].stack: a physical ink appears twice")


def test_duplicate_names(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["composites"][2]["name"] = d["composites"][0]["name"]
    _refused(tmp_path, d, "composites[2].name: duplicate composite name 'paper' (also composites[0])")
    d = copy.deepcopy(doc)
    d["physical_inks"][3]["name"] = "silver"
    _refused(tmp_path, d, "physical_inks[3].name: duplicate physical ink 'silver'")


def test_unknown_physical_kind(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["physical_inks"][0]["kind"] = "glitter"
    _refused(tmp_path, d, "physical_inks[0].kind: unknown kind 'glitter'")


def test_grid_mismatch(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["grid"]["n_theta"] = 45
    _refused(tmp_path, d, "composites[0].curve: expected 45 rows of [r, g, b] (the grid), got shape (90, 3)")
    d = copy.deepcopy(doc)
    d["composites"][2]["curve"] = d["composites"][2]["curve"][:-1]
    _refused(tmp_path, d, "composites[2].curve: expected 90 rows")
    d = copy.deepcopy(doc)
    d["grid"] = {"kind": "hexagonal"}
    _refused(tmp_path, d, "grid.kind: unknown grid kind 'hexagonal'")


def test_negative_and_nan_curves(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["composites"][1]["curve"][4][2] = -0.5
    _refused(tmp_path, d, "composites[1].curve: negative value -0.5 at [4][2]")
    d = copy.deepcopy(doc)
    d["composites"][2]["curve"][7][0] = float("nan")  # json.dumps writes NaN, json.loads reads it
    _refused(tmp_path, d, "composites[2].curve: non-finite value (NaN or inf) at [7][0]")
    d = copy.deepcopy(doc)
    d["composites"][0]["curve"][0] = ["a", 1, 2]
    _refused(tmp_path, d, "composites[0].curve: not a list of [r, g, b] numbers")


def test_wrong_types(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["composites"][0]["stack"] = "silver"
    _refused(tmp_path, d, "composites[0].stack: expected list, got str")
    d = copy.deepcopy(doc)
    d["grid"]["n_theta"] = True
    _refused(tmp_path, d, "grid.n_theta: expected int, got bool")


def test_not_json_at_all(tmp_path):
    path = tmp_path / "inks.json"
    path.write_text("{ nope")
    with pytest.raises(InkSetError, match=r"inks.json: not valid JSON \(line 1"):
        read_inkset(path)


def test_npz_companion_problems(tmp_path, doc):
    small = read_inkset(_write(tmp_path, doc, "src.json"))
    path = save_inkset(small, tmp_path / "inks.json", curves="npz")
    np.savez(tmp_path / "inks.npz", curves=small.curves[:2])
    with pytest.raises(InkSetError, match=r"inks.json: curves: inks.npz:curves has shape \(2, 90, 3\)"):
        read_inkset(path)
    d = json.loads(path.read_text())
    d["composites"][0]["curve"] = [[0, 0, 0]] * 90
    _refused(tmp_path, d, "composites[0].curve: inline curve given although 'curves' names a companion file")



def test_npz_companion_that_is_no_npz(tmp_path, doc):
    # was: numpy's pickle ValueError, or "TypeError: 'numpy.ndarray' object does not support
    # the context manager protocol" for a .npy, naming neither the manifest nor the field
    small = read_inkset(_write(tmp_path, doc, "src.json"))
    path = save_inkset(small, tmp_path / "inks.json", curves="npz")
    good = (tmp_path / "inks.npz").read_bytes()
    (tmp_path / "inks.npz").write_bytes(b"not an archive at all")
    with pytest.raises(InkSetError, match=r"inks.json: curves.file: cannot read inks.npz as an NPZ archive"):
        read_inkset(path)
    (tmp_path / "inks.npz").write_bytes(good[: len(good) // 2])
    with pytest.raises(InkSetError, match=r"inks.json: curves.file: cannot read inks.npz"):
        read_inkset(path)
    np.save(tmp_path / "single.npy", small.curves)
    d = json.loads(path.read_text())
    d["curves"]["file"] = "single.npy"
    path.write_text(json.dumps(d))
    with pytest.raises(InkSetError, match=r"inks.json: curves.file: single.npy is a single .npy array"):
        read_inkset(path)


# ---------------------------------------------------------------------------------------------
# measured data


def test_measured_csv_round_trip_and_resampling(tmp_path):
    ref = load_inkset("alps-reference").subset(predicate="no-foil")
    # Measured at 2-degree steps (a coarser instrument); interpolation back to 1-degree
    # midpoints is compared with np.interp written out here.
    angles = np.arange(0.0, 90.1, 2.0)
    path = write_measured_csv(ref, tmp_path / "measured.csv", theta_h_deg=angles)
    back = read_measured_csv(path)
    assert back.names == ref.names and back.stacks == ref.stacks
    mids = np.arange(90) + 0.5
    i = ref.index("white+cyan+finish")
    sampled = np.interp(angles, mids, ref.curves[i, :, 1])
    np.testing.assert_allclose(back.curves[i, :, 1], np.interp(mids, angles, sampled), rtol=1e-9)
    # At the grid's own midpoints the import is exact.
    exact = read_measured_csv(write_measured_csv(ref, tmp_path / "exact.csv"))
    np.testing.assert_allclose(exact.curves, ref.curves, rtol=1e-9)
    # load_inkset dispatches on the suffix; the model is replaced without code changes.
    assert load_inkset(tmp_path / "exact.csv").names == ref.names


def _csv(tmp_path, body: str):
    p = tmp_path / "m.csv"
    p.write_text("composite,stack,theta_h_deg,r,g,b\n" + body)
    return p


def test_measured_csv_errors(tmp_path):
    rows = "".join(f"paper,,{a},0.2,0.2,0.2\n" for a in range(0, 91, 5))
    assert len(read_measured_csv(_csv(tmp_path, rows))) == 1
    with pytest.raises(InkSetError, match=r"m.csv: line 3: r: not a number: 'x'"):
        read_measured_csv(_csv(tmp_path, "paper,,0,0.2,0.2,0.2\npaper,,5,x,0.2,0.2\n"))
    with pytest.raises(InkSetError, match=r"m.csv: line 2: g: negative value -0.1"):
        read_measured_csv(_csv(tmp_path, "paper,,0,0.2,-0.1,0.2\n"))
    with pytest.raises(InkSetError, match=r"m.csv: line 2: b: non-finite value 'nan'"):
        read_measured_csv(_csv(tmp_path, "paper,,0,0.2,0.1,nan\n"))
    with pytest.raises(InkSetError, match=r"m.csv: line 3: stack: 'cyan' differs from '' given earlier"):
        read_measured_csv(_csv(tmp_path, "paper,,0,0.2,0.2,0.2\npaper,cyan,5,0.2,0.2,0.2\n"))
    with pytest.raises(InkSetError, match=r"m.csv: composites\[0\].stack: unknown physical ink 'cyna'"):
        read_measured_csv(_csv(tmp_path, "".join(f"c,cyna,{a},0.2,0.2,0.2\n" for a in range(0, 91, 5))))
    with pytest.raises(InkSetError, match=r"composites\[0\] \('paper'\).theta_h_deg: angles 0..40 deg do not cover"):
        read_measured_csv(_csv(tmp_path, "".join(f"paper,,{a},0.2,0.2,0.2\n" for a in range(0, 41, 5))))
    p = tmp_path / "h.csv"
    p.write_text("name,stack,angle,r,g,b\n")
    with pytest.raises(InkSetError, match=r"h.csv: line 1: header: expected composite,stack,theta_h_deg,r,g,b"):
        read_measured_csv(p)


def test_measured_json_samples_grid(tmp_path):
    angles = [0.0, 10.0, 30.0, 60.0, 90.0]
    doc = {
        "format": "printerd-inkset", "version": 1, "name": "lab", "grid": {"kind": "samples", "theta_h_deg": angles},
        "physical_inks": [{"name": "white", "kind": "opaque"}],
        "composites": [{"name": "w", "stack": ["white"], "curve": [[a / 100, 0.1, 0.2] for a in angles]}],
    }
    inks = read_inkset(_write(tmp_path, doc))
    np.testing.assert_allclose(inks.curves[0, :, 0], (np.arange(90) + 0.5) / 100, rtol=1e-12)
    doc["grid"]["theta_h_deg"] = [0.0, 10.0, 5.0, 60.0, 90.0]
    _refused(tmp_path, doc, "grid.theta_h_deg: angles not strictly increasing at [2]")


@pytest.mark.parametrize("n_theta", [0, -3, 2.5, True])
def test_bad_n_theta_is_named(tmp_path, n_theta):
    # was: "curves: expected shape (57, n_theta, 3), got (57, 0, 3)", numpy's "Number of
    # samples, -2, must be non-negative", a bare TypeError; and 0 read a CSV at 90 bins
    with pytest.raises(ValueError, match="n_theta must be a positive integer"):
        load_inkset("alps-reference", n_theta=n_theta)
    csv_path = write_measured_csv(load_inkset("alps-reference").subset(names=["paper"]), tmp_path / "m.csv")
    with pytest.raises(ValueError, match="n_theta must be a positive integer"):
        load_inkset(csv_path, n_theta=n_theta)


@pytest.mark.parametrize("suffix", [".json", ".csv"])
def test_non_utf8_file_is_named(tmp_path, suffix):
    path = tmp_path / f"inks{suffix}"
    path.write_bytes(b"\xff\xfe not utf-8 \x80")
    with pytest.raises(InkSetError, match=rf"inks{suffix}: cannot read"):
        load_inkset(path)
