"""Instrument readers (gamut.measure): geometry, colorimetry, CGATS/ti3, CxF3, gonio CSV.

The sample files in tests/data/instruments imitate real exports (each says which in its
header); broken variants are made from them here, so each failure names its own cause.
"""

from __future__ import annotations

from pathlib import Path

import colour
import numpy as np
import pytest

from gamut.measure import (MeasurementError, aspecular, half_difference, parse_geometry, read_cgats,
                           read_cxf, read_gonio_csv, read_measurements)
from gamut.measure.colorimetry import spectral_to_xyz, xyz_to_brdf_rgb

DATA = Path(__file__).parent / "data" / "instruments"


# -- geometry ------------------------------------------------------------------------------------

def test_half_difference_matches_closed_forms():
    # Independent closed forms (Rusinkiewicz 1998): with gamma the angle between wi and wo,
    # cos theta_d = cos(gamma / 2) and cos theta_h = (cos ti + cos to) / (2 cos(gamma / 2)).
    rng = np.random.default_rng(3)
    ti, to = rng.uniform(0, 89, 200), rng.uniform(0, 89, 200)
    pi, po = rng.uniform(0, 360, 200), rng.uniform(0, 360, 200)
    th, td = half_difference(ti, pi, to, po)
    r = np.radians
    cos_g = np.cos(r(ti)) * np.cos(r(to)) + np.sin(r(ti)) * np.sin(r(to)) * np.cos(r(pi - po))
    half = np.sqrt((1 + cos_g) / 2)
    np.testing.assert_allclose(td, np.degrees(np.arccos(half)), atol=1e-6)
    np.testing.assert_allclose(th, np.degrees(np.arccos(np.clip((np.cos(r(ti)) + np.cos(r(to))) / (2 * half), -1, 1))),
                               atol=1e-5)


@pytest.mark.parametrize("inc", [15.0, 45.0])
@pytest.mark.parametrize("asp", [-15.0, 15.0, 25.0, 45.0, 75.0, 110.0])
def test_aspecular_in_plane_closed_form(inc, asp):
    # in the plane of incidence: theta_h = |a| / 2, theta_d = |inc - a / 2|
    if abs(inc - asp) >= 90:
        with pytest.raises(ValueError, match="below the surface"):
            aspecular(inc, asp)
        return
    th, td = aspecular(inc, asp).half_difference()
    assert th == pytest.approx(abs(asp) / 2, abs=1e-9)
    assert td == pytest.approx(abs(inc - asp / 2), abs=1e-9)


def test_geometry_names():
    assert parse_geometry("45as-15").theta_o == pytest.approx(60)
    assert parse_geometry("45as110").phi_o == 180  # on the illuminator's side
    assert parse_geometry("45:0").half_difference() == pytest.approx((22.5, 22.5))
    with pytest.raises(ValueError, match="unknown geometry 'd/8'"):
        parse_geometry("d/8")


# -- colorimetry -----------------------------------------------------------------------------------

def test_flat_spectrum_is_grey_brdf_and_adaptation_maps_white():
    wl = np.arange(380, 781, 5.0)
    rgb = xyz_to_brdf_rgb(spectral_to_xyz(wl, np.full(wl.size, 0.4)))
    np.testing.assert_allclose(rgb * np.pi, 0.4, atol=2e-3)
    # D50 white -> sRGB white (Bradford), checked against colour-science's own Lab path
    d50 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D50"]
    np.testing.assert_allclose(xyz_to_brdf_rgb(colour.xy_to_XYZ(d50), "D50") * np.pi, 1.0, atol=1e-3)


# -- the sample files ---------------------------------------------------------------------------------

def test_argyll_ti3_spectral_agrees_with_its_xyz(tmp_path):
    s = read_cgats(DATA / "argyll-chartread-i1pro.ti3", geometry="45:0")
    assert s.composites() == ["paper", "cyan", "magenta", "flat50"]
    assert s.metadata["instrument"] == "X-Rite i1 Pro"
    np.testing.assert_allclose(s.theta_h, 22.5)
    np.testing.assert_allclose(s.rgb[3] * np.pi, 0.5, atol=2e-3)  # the flat 50 % patch
    # The file's XYZ columns were computed under D50: without its spectral fields the reader
    # takes them (ILLUMINANT default D50) and adapts them (Bradford); spectra weighted under
    # D50 must give the same; under D65 the neutral patches agree, the saturated ones differ
    # by the illuminant metamerism Bradford cannot undo (a few per cent).
    alt = tmp_path / "xyz.ti3"
    alt.write_text((DATA / "argyll-chartread-i1pro.ti3").read_text().replace("SPEC_", "X_SPEC_"))
    s_xyz = read_cgats(alt, geometry="45:0")
    s_d50 = read_cgats(DATA / "argyll-chartread-i1pro.ti3", geometry="45:0", illuminant="D50")
    np.testing.assert_allclose(s_d50.rgb, s_xyz.rgb, atol=1e-6)
    np.testing.assert_allclose(s.rgb[[0, 3]], s_xyz.rgb[[0, 3]], atol=1e-3 / np.pi)
    assert np.abs(s.rgb - s_xyz.rgb).max() * np.pi > 0.005


def test_ti3_without_geometry_is_refused():
    with pytest.raises(MeasurementError, match=r"argyll-chartread-i1pro.ti3: line \d+: no geometry"):
        read_cgats(DATA / "argyll-chartread-i1pro.ti3")


def test_multiangle_cgats_lab():
    s = read_measurements(DATA / "multiangle-lab.txt")
    assert s.geometry == ("45as15", "45as15", "45as45", "45as45", "45as110", "45as110")
    np.testing.assert_allclose(s.theta_h, [7.5, 7.5, 22.5, 22.5, 55, 55])
    ref = colour.XYZ_to_RGB(colour.Lab_to_XYZ([95.1, -0.4, 2.1], colour.CCS_ILLUMINANTS[
        "CIE 1931 2 Degree Standard Observer"]["D50"]), "sRGB",
        colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D50"], "Bradford")
    np.testing.assert_allclose(s.rgb[0] * np.pi, ref, atol=1e-6)


def test_mat12_cxf_spectral():
    s = read_cxf(DATA / "mat12-spectral.cxf")
    assert s.composites() == ["paper+finish", "flat50"] and len(s) == 20
    assert s.metadata["instrument"].startswith("X-Rite MA-T12")
    flat = s.of("flat50")
    np.testing.assert_allclose(flat.rgb * np.pi, 0.5, atol=3e-3)
    np.testing.assert_allclose(sorted(set(flat.theta_h)), [7.5, 12.5, 22.5, 37.5, 40, 55])


def test_gonio_csv():
    s = read_gonio_csv(DATA / "gonio-inplane.csv")
    assert s.theta_h[0] == pytest.approx(0, abs=1e-9) and s.theta_d[0] == pytest.approx(45)
    assert s.theta_h[1] == pytest.approx(2.5)
    np.testing.assert_allclose(s.rgb[3], [0.261, 0.258, 0.242])


# -- broken files ------------------------------------------------------------------------------------

def _broken(tmp_path, name, edit):
    text = (DATA / name).read_text()
    out = tmp_path / name
    out.write_text(edit(text))
    return out


@pytest.mark.parametrize("edit, message", [
    (lambda t: t[: t.index("END_DATA\n", t.index("BEGIN_DATA\n"))], r"line \d+: BEGIN_DATA without END_DATA \(truncated after 2 sets"),
    (lambda t: t.replace("NUMBER_OF_SETS 2", "NUMBER_OF_SETS 3", 1), r"line \d+: NUMBER_OF_SETS is 3 but 2 sets follow"),
    (lambda t: t.replace("NUMBER_OF_FIELDS 5", "NUMBER_OF_FIELDS 6", 1), r"line \d+: NUMBER_OF_FIELDS is 6 but the data format lists 5"),
    (lambda t: t.replace('"45as45"', '"d/8"'), r"line \d+: unknown geometry 'd/8'"),
    (lambda t: t.replace("62.3", "nan", 1), r"line \d+: LAB_L: non-finite value 'nan'"),
    (lambda t: t.replace("-31.50", "x", 1), r"line \d+: LAB_A: not a number: 'x'"),
    (lambda t: t.replace("p01 \"white\" 95.1", "p01 95.1", 1), r"line \d+: 4 values for 5 fields"),
])
def test_broken_cgats(tmp_path, edit, message):
    with pytest.raises(MeasurementError, match="^multiangle-lab.txt: " + message):
        read_cgats(_broken(tmp_path, "multiangle-lab.txt", edit))


@pytest.mark.parametrize("edit, message", [
    (lambda t: t[: len(t) // 2], r"line \d+, column \d+: not well-formed XML"),
    (lambda t: t.replace('<?xml version="1.0" encoding="UTF-8"?>',
                         '<?xml version="1.0"?><!DOCTYPE x [<!ENTITY a "aaaa">]>'), r"document type declarations \(DTD, entities\) are refused"),
    (lambda t: t.replace("<cc:IlluminationAngle>45</cc:IlluminationAngle><cc:MeasurementAngle>110",
                         "<cc:IlluminationAngle>45</cc:IlluminationAngle><cc:MeasurementAngle>150"),
     r"Object\[0\] \(P001\): ReflectanceSpectrum \(CS45as110\): aspecular angle 150 deg at incidence 45 deg views at or below"),
    (lambda t: t.replace('ColorSpecification="CS45as25"', 'ColorSpecification="CS45as26"', 1),
     r"Object\[0\] \(P001\): ReflectanceSpectrum \(CS45as26\): unknown ColorSpecification"),
    (lambda t: t.replace(">0.50000 ", ">NaN ", 1), r"Object\[1\] \(P002\): ReflectanceSpectrum \(CS45as-15\): non-finite"),
])
def test_broken_cxf(tmp_path, edit, message):
    with pytest.raises(MeasurementError, match="^mat12-spectral.cxf: " + message):
        read_cxf(_broken(tmp_path, "mat12-spectral.cxf", edit))


def test_cxf_size_bound(tmp_path, monkeypatch):
    import gamut.measure.samples as samples

    monkeypatch.setattr(samples, "MAX_FILE_BYTES", 1000)
    monkeypatch.setattr(samples.read_bounded, "__defaults__", (1000,))
    with pytest.raises(MeasurementError, match="larger than 1000 bytes"):
        read_cxf(DATA / "mat12-spectral.cxf")


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("theta_o,", "theta_out,"), r"line 3: header: missing theta_o"),
    (lambda t: t.replace("0.261,", "nan,"), r"line 7: r: non-finite value 'nan'"),
    (lambda t: t.replace("45,180,40,0,", "45,180,95,0,"), r"line 5: theta_i/theta_o: outside"),
    (lambda t: t.replace("0.011\n", "\n"), r"line 6: 9 values for 9 columns|line 6: b: not a number"),
])
def test_broken_gonio(tmp_path, edit, message):
    with pytest.raises(MeasurementError, match="^gonio-inplane.csv: " + message):
        read_gonio_csv(_broken(tmp_path, "gonio-inplane.csv", edit))


def test_unknown_suffix(tmp_path):
    p = tmp_path / "chart.sp"
    p.write_text("x")
    with pytest.raises(MeasurementError, match=r"chart.sp: .*'.sp'"):
        read_measurements(p)


@pytest.mark.parametrize("name", sorted(p.name for p in DATA.iterdir()))
def test_cut_and_corrupted_files_fail_only_with_one_line(tmp_path, name):
    # every truncation point and single-byte corruption: read, or a MeasurementError of one
    # line naming the file; never another exception
    data = (DATA / name).read_bytes()
    rng = np.random.default_rng(len(data))
    variants = [data[:c] for c in range(0, len(data), max(1, len(data) // 60))]
    for _ in range(60):
        b = bytearray(data)
        b[rng.integers(len(b))] = int(rng.choice(list(b'0 .-"<>/\n#x')))
        variants.append(bytes(b))
    path = tmp_path / name
    for v in variants:
        path.write_bytes(v)
        try:
            read_measurements(path, **({"geometry": "45:0"} if name.endswith(".ti3") else {}))
        except MeasurementError as exc:
            assert str(exc).startswith(f"{name}: ") and "\n" not in str(exc)


def test_cgats_geometry_field_and_cxf_lab_geometry_in_id(tmp_path):
    cg = tmp_path / "rows.txt"
    cg.write_text('CGATS.17\nNUMBER_OF_FIELDS 5\nBEGIN_DATA_FORMAT\nSAMPLE_ID GEOMETRY XYZ_X XYZ_Y XYZ_Z\n'
                  'END_DATA_FORMAT\nNUMBER_OF_SETS 2\nBEGIN_DATA\np1 45as25 40 41 42\np1 15as80 30 31 32\nEND_DATA\n')
    s = read_cgats(cg)
    np.testing.assert_allclose(s.theta_h, [12.5, 40.0])
    np.testing.assert_allclose(s.theta_d, [32.5, 25.0])
    cx = tmp_path / "lab.cxf"
    cx.write_text('<cc:CxF xmlns:cc="http://colorexchangeformat.com/CxF3-core"><cc:Resources>'
                  '<cc:ObjectCollection><cc:Object Id="a" Name="white"><cc:ColorValues>'
                  '<cc:ColorCIELab ColorSpecification="MA_D50_2_45as75"><cc:L>90</cc:L><cc:A>0</cc:A><cc:B>0</cc:B>'
                  '</cc:ColorCIELab></cc:ColorValues></cc:Object></cc:ObjectCollection>'
                  '<cc:ColorSpecificationCollection><cc:ColorSpecification Id="MA_D50_2_45as75"><cc:TristimulusSpec>'
                  '<cc:Illuminant>D50</cc:Illuminant><cc:Observer>2_Degree</cc:Observer></cc:TristimulusSpec>'
                  '</cc:ColorSpecification></cc:ColorSpecificationCollection></cc:Resources></cc:CxF>')
    s = read_cxf(cx)
    assert s.geometry == ("45as75",) and s.composite == ("white",)
    y = colour.Lab_to_XYZ([90, 0, 0])[1]  # neutral: adapted to D65 it stays grey at Y
    np.testing.assert_allclose(s.rgb[0] * np.pi, y, atol=5e-4)  # Bradford of the rounded D50 white
