"""Bad input at the gamut, halftone and benchmarks commands: one line, the documented exit code.

Issue 14's class "tracebacks": each case runs the real entry point as a subprocess and checks
that stderr holds no traceback, is one line, names the file or option, and that the exit
status is the documented one (2 bad input, 1 an output that cannot be written).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gamut.inks import load_inkset, save_inkset

N = len(load_inkset("alps-reference").names)


def _files(tmp: Path) -> None:
    np.save(tmp / "w.npy", np.full((3, 3, N), 1.0 / N))
    nan = np.full((3, 3, N), 1.0 / N)
    nan[2, 1, 0] = np.nan
    np.save(tmp / "nan.npy", nan)
    np.save(tmp / "complex.npy", np.full((3, 3, N), 1.0 / N) + 0j)
    np.savez(tmp / "w.npz", w=np.full((3, 3, N), 1.0 / N))
    (tmp / "zero.npy").write_bytes(b"")
    (tmp / "text.npy").write_text("not an array")
    np.save(tmp / "objects.npy", np.array([{}, None], dtype=object), allow_pickle=True)
    (tmp / "readonly").mkdir()
    os.chmod(tmp / "readonly", 0o500)
    csv = save_inkset(load_inkset("alps-reference").subset(names=["paper"]), tmp / "good.csv")
    (tmp / "bom.csv").write_bytes(b"\xef\xbb\xbf" + csv.read_bytes())
    text = (tmp / "good.csv").read_text().splitlines()
    (tmp / "dup.csv").write_text("\n".join(text[:2] + [text[1]]) + "\n")
    manifest = save_inkset(load_inkset("alps-reference").subset(names=["paper"]), tmp / "good.json")
    body = manifest.read_text()
    (tmp / "huge.json").write_text(body.replace('"curve": [[', '"curve": [[1e999, ', 1))
    (tmp / "nested.json").write_text("[" * 100000 + "]" * 100000)
    (tmp / "string.json").write_text(body.replace('"curve": [[', '"curve": [["0.5", ', 1))
    (tmp / "bool.json").write_text(body.replace('"curve": [[', '"curve": [[true, ', 1))


# (command, arguments ({t} is the temporary folder), exit status, text the one line must hold)
CASES = [
    ("halftone", "{t}/zero.npy {t}/out", 2, "zero.npy: empty file"),
    ("halftone", "{t}/text.npy {t}/out", 2, "text.npy: not a .npy file"),
    ("halftone", "{t}/w.npz {t}/out", 2, "w.npz: a .npz archive"),
    ("halftone", "{t}/complex.npy {t}/out", 2, "complex.npy: weights must be real"),
    ("halftone", "{t}/objects.npy {t}/out", 2, "objects.npy"),
    ("halftone", "{t}/missing.npy {t}/out", 2, "missing.npy"),
    ("halftone", " {t}/out", 2, "empty file name"),
    ("halftone", "{t}/w.npy {t}/out --band-rows -3", 2, "--band-rows"),
    ("halftone", "{t}/w.npy {t}/out --dpi nan", 2, "finite"),
    ("halftone", "{t}/w.npy {t}/readonly/job", 1, "readonly"),
    ("gamut.inks", "import {t}/good.csv {t}/readonly/x.json", 1, "x.json: cannot write"),
    ("gamut.inks", "import {t}/good.csv {t}/no/such/x.json", 1, "x.json: cannot write"),
    ("gamut.inks", "import {t}/dup.csv {t}/x.json", 2, "angle is repeated"),
    ("gamut.inks", "check {t}/huge.json", 2, "huge.json"),
    ("gamut.inks", "check {t}/nested.json", 2, "nested.json"),
    ("gamut.inks", "check {t}/string.json", 2, "string.json"),
    ("gamut.inks", "check {t}/bool.json", 2, "bool.json"),
    ("gamut.inks", "check {t}/missing.json", 2, "missing.json"),
    ("gamut.document.examples", "{t}/ex --ppi inf", 2, "--ppi"),
    ("gamut.document.examples", "{t}/ex --ppi -1", 2, "--ppi"),
    ("gamut.document.examples", "{t}/readonly/ex --ppi 5", 1, "readonly/ex"),
    # a file where a folder must be: unwritable even for root
    ("halftone", "{t}/w.npy {t}/good.json/job", 1, "good.json"),
    ("gamut.inks", "import {t}/good.csv {t}/good.json/x.json", 1, "x.json: cannot write"),
    ("gamut.document.examples", "{t}/good.json/ex --ppi 5", 1, "good.json/ex"),
    ("halftone", "{t}/nan.npy {t}/out", 2, "nan.npy: weights is not finite"),
    ("benchmarks", "no-such-benchmark", 2, "no-such-benchmark"),
    ("benchmarks", "--quick --no-such-option", 2, "--no-such-option"),
    ("gamut.figures", "--out {t}/fig --figures 3", 2, "unknown figure"),
    ("gamut.figures", "--out {t}/fig --size x", 2, "--size"),
    ("gamut.validate", "--data {t}/no-such-data --out {t}/v", 2, "no-such-data"),
    ("gamut.compare", "--out {t}/cmp --size nan", 2, "--size"),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("bad")
    _files(tmp)
    yield tmp
    os.chmod(tmp / "readonly", 0o700)


@pytest.mark.parametrize("command,args,status,named", CASES,
                         ids=[f"{c[0]}:{c[3]}" for c in CASES])
def test_bad_input_is_one_line_and_the_documented_status(files, command, args, status, named):
    if "readonly" in args and os.geteuid() == 0:
        pytest.skip("root can write into a read-only folder")
    argv = args.format(t=files).split(" ")
    proc = subprocess.run([sys.executable, "-m", command, *argv], capture_output=True, text=True, timeout=120)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == status, proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert named in proc.stderr, proc.stderr


def test_bom_in_a_csv_header_is_not_an_error(files):
    proc = subprocess.run([sys.executable, "-m", "gamut.inks", "import", str(files / "bom.csv"),
                           str(files / "bom.json")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert load_inkset(files / "bom.json").names == ("paper",)


@pytest.mark.parametrize("command,expected", [("devices", False), ("sim", False), ("halftone", True),
                                              ("benchmarks", True), ("gamut.inks", True)])
def test_the_start_up_guard_keeps_the_package_order(command, expected):
    # devices and sim import halftone.folder; the guard must not pull gamut in behind them.
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", command, "--help"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    imported = any(re.search(r"\|\s+gamut$", line.rstrip()) for line in proc.stderr.splitlines())
    assert imported is expected
