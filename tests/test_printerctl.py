"""``printerctl validate``: run as a real subprocess, exit status and output checked."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import numpy as np
import pytest

from gamut.document import Page, basis_document, pbr_document, save
from gamut.document.images import write_image


def printerctl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "printerd.cli", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def documents(tmp_path_factory):
    d = tmp_path_factory.mktemp("docs")
    page = Page.from_pixels(40, 20, 200)
    w = np.zeros((20, 40, 2), np.float32)
    w[:, :20, 0] = 1
    w[:, 20:, 1] = 1
    save(basis_document(page, {"paper": ("lambert", {"albedo": 0.85}),
                               "foil": ("ward", {"rho_d": 0.05, "rho_s": [0.9, 0.7, 0.3], "alpha": 0.04})}, w),
         d / "card.svbrdf")
    base = np.full((20, 40, 3), 180, np.uint8)
    mr = np.zeros((20, 40, 3), np.uint8)
    mr[..., 1] = 90
    mr[..., 2] = 255
    save(pbr_document(page, base_color=base, metallic_roughness=mr), d / "gold.svbrdf")
    # save() refuses NaN weights, so the bad map is swapped into a good archive by hand.
    save(basis_document(page, {"paper": ("lambert", {"albedo": 0.85}), "ink": ("lambert", {"albedo": 0.1})}, w),
         d / "good-ink.svbrdf")
    w_bad = w.copy()
    w_bad[3, 30, 1] = np.nan
    write_image(d / "nan.exr", w_bad)
    with zipfile.ZipFile(d / "good-ink.svbrdf") as zf, zipfile.ZipFile(d / "nan.svbrdf", "w") as out:
        for info in zf.infolist():
            out.writestr(info, (d / "nan.exr").read_bytes() if info.filename == "maps/weights.exr" else zf.read(info))
    (d / "notes.svbrdf").write_text("hello\n")
    # A PNG whose header checksum is wrong: libpng complains on fd 2 by itself.
    with zipfile.ZipFile(d / "gold.svbrdf") as zf, zipfile.ZipFile(d / "crc.svbrdf", "w") as out:
        for info in zf.infolist():
            data = zf.read(info)
            if info.filename == "maps/base_color.png":
                data = data[:16] + bytes([data[16] ^ 0x01]) + data[17:]  # a bit of the width
            out.writestr(info, data)
    with zipfile.ZipFile(d / "evil.svbrdf", "w") as zf:
        zf.writestr("manifest.json", "{}")
        zf.writestr("../../etc/cron.d/x", "boom")
    with zipfile.ZipFile(d / "v9.svbrdf", "w") as zf:
        zf.writestr("manifest.json", '{"format": "printerd-svbrdf", "version": 9, "page": {}, "form": "basis"}')
    return d


def test_validate_good_basis_document(documents):
    proc = printerctl("validate", str(documents / "card.svbrdf"))
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "40 x 20 px, 200 ppi, 5.08 x 2.54 mm" in out
    assert "form: basis (2 materials)" in out
    assert "paper: lambert albedo=(0.85, 0.85, 0.85)" in out
    assert "foil: ward" in out
    assert out.rstrip().endswith("OK")
    assert proc.stderr == ""


def test_validate_good_pbr_document(documents):
    proc = printerctl("validate", str(documents / "gold.svbrdf"))
    assert proc.returncode == 0, proc.stderr
    assert "form: pbr (metallic-roughness)" in proc.stdout
    assert "base_color: maps/base_color.png (40x20, 3 ch uint8, srgb)" in proc.stdout


@pytest.mark.parametrize("name, fragment", [
    ("nan.svbrdf", "maps/weights.exr: weight of 'ink' at pixel (x=30, y=3) is nan"),
    ("notes.svbrdf", "not a zip archive"),
    ("evil.svbrdf", "unsafe member name"),
    ("v9.svbrdf", "version: unknown format version 9"),
    ("missing.svbrdf", "no such file"),
    ("crc.svbrdf", "maps/base_color.png: not a readable image"),
])
def test_validate_bad_document_one_line_exit_2(documents, name, fragment):
    path = str(documents / name)
    proc = printerctl("validate", path)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"printerctl validate: error: {path}: ")
    assert fragment in lines[0]
    assert "Traceback" not in proc.stderr


def test_validate_error_stays_one_line_for_a_name_with_a_newline(tmp_path):
    path = tmp_path / "two\nlines.svbrdf"
    path.write_bytes(b"not a zip\n")
    proc = printerctl("validate", str(path))
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("printerctl validate: error: ") and "two\\nlines.svbrdf" in lines[0], lines[0]
    assert "not a zip archive" in lines[0]


def test_validate_good_document_whose_name_is_not_utf8(documents, tmp_path):
    import os
    import shutil

    path = tmp_path / os.fsdecode(b"\xffcard.svbrdf")
    shutil.copy(documents / "card.svbrdf", path)
    proc = subprocess.run([sys.executable, "-m", "printerd.cli", "validate", str(path)], capture_output=True,
                          timeout=120, env={**os.environ, "PYTHONIOENCODING": "utf-8"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.decode().splitlines()[-1].endswith("\\udcffcard.svbrdf: OK")


def test_validate_json(documents):
    import json

    proc = printerctl("validate", "--json", str(documents / "card.svbrdf"))
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert (info["width_px"], info["height_px"], info["ppi"], info["form"]) == (40, 20, 200.0, "basis")
    assert [m["name"] for m in info["materials"]] == ["paper", "foil"]
    assert info["materials"][1]["params"]["rho_s"] == [0.9, 0.7, 0.3]


def test_usage_errors_exit_2():
    proc = printerctl()
    assert proc.returncode == 2 and "usage: printerctl" in proc.stderr
    proc = printerctl("frobnicate")
    assert proc.returncode == 2 and "invalid choice: 'frobnicate'" in proc.stderr


def test_main_returns_status_in_process(documents, capsys):
    from printerd.cli import main

    assert main(["validate", str(documents / "card.svbrdf")]) == 0
    assert main(["validate", str(documents / "notes.svbrdf")]) == 2
    assert "not a zip archive" in capsys.readouterr().err
