"""``printerctl proof``: the daemon's mapping and halftoning run locally, pictures and report.

The card example at a low resolution through the real CLI (a subprocess, piped and on a
pty), checked against an independent computation: the report's Delta E is recomputed here
from the document's curves block-averaged by a loop and the weights of a fresh mapping, and
the separations are compared with a fresh ``halftone_to_folder`` of those weights.
"""

from __future__ import annotations

import json
import os
import pty
import select
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import halftone
from gamut.document import load, save
from gamut.document.examples import card
from gamut.metric import OneOverFMetric
from printerd import pipeline

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _printerctl(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "printerd.cli", *args], capture_output=True, text=True,
                          env=ENV, timeout=300, **kw)


def _read_png(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return np.asarray(inp.read_image(format=oiio.UINT8))
    finally:
        inp.close()


@pytest.fixture(scope="module")
def card_proof(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("proof")
    save(card(ppi=30.0), tmp / "card.svbrdf")
    # clip: the per-pixel mapping, seconds on a small card (cluster's final clip of a
    # low-resolution card, all blended edge pixels, takes minutes: issue 15)
    run = _printerctl("proof", str(tmp / "card.svbrdf"), "--out", str(tmp / "out"), "--json",
                      "--method", "clip", "--seed", "4", "--dpi", "100")
    assert run.returncode == 0, run.stderr
    return tmp, json.loads(run.stdout), run


def test_proof_writes_the_pictures_separations_and_report(card_proof):
    tmp, report, run = card_proof
    out = tmp / "out"
    assert sorted(p.name for p in out.iterdir()) == ["delta-e.png", "proof.png", "report.json", "report.md",
                                                     "separations"]
    assert json.loads((out / "report.json").read_text()) == report
    assert run.stderr == "" and "\x1b[" not in run.stdout  # piped: no progress bar
    doc = report["document"]
    assert (doc["width"], doc["height"], doc["form"]) == (101, 64, "basis")
    assert report["mapping"]["method"] == "clip" and report["mapping"]["seed"] == 4
    assert set(report["timings_s"]) == {"validate", "map", "halftone", "render", "printed"}
    # the method is clipping itself: nothing beside it
    assert set(report["comparison"]["mapped"]) == set(report["comparison"]["printed"]) == {"clip"}
    sheet = _read_png(out / "proof.png")
    # two rows of cylinders >= 192 px plus labels; three columns (target, mapped, Delta E)
    assert sheet.shape[0] > 2 * 192 and sheet.shape[1] > 3 * 192
    assert sheet.std() > 20  # not a blank page
    assert (out / "report.md").read_text().startswith("# Proof of card.svbrdf")


def test_proof_delta_e_and_separations_match_an_independent_run(card_proof):
    tmp, report, _ = card_proof
    settings = pipeline.MapSettings(method="clip", seed=4)
    mapped = pipeline.map_document(tmp / "card.svbrdf", "alps-reference", settings)
    inks = pipeline.load_inkset("alps-reference")
    with load(tmp / "card.svbrdf") as doc:
        target = doc.curves()
    # no reduction below 384 px: the Delta E grid is the document's
    assert report["delta_e"]["grid"] == [101, 64] and report["delta_e"]["block"] == 1
    printed = np.einsum("hwn,ntc->hwtc", np.asarray(mapped.weights, dtype=np.float64), inks.curves)
    de = OneOverFMetric(inks.n_theta).distance(target, printed)
    assert report["delta_e"]["mean"] == pytest.approx(float(de.mean()), rel=1e-6)
    assert report["delta_e"]["max"] == pytest.approx(float(de.max()), rel=1e-6)
    # the same dots as a fresh halftoning of the same weights (what the daemon sends)
    fresh = pipeline.halftone_to_folder(mapped, inks, tmp / "fresh", dpi=100.0)
    a, b = halftone.read_separations(tmp / "out" / "separations"), halftone.read_separations(fresh)
    assert a.print_order == b.print_order == tuple(inks.physical) and a.shape == b.shape
    for ink in inks.physical:
        np.testing.assert_array_equal(a.planes[ink], b.planes[ink], err_msg=ink)
        assert report["separations"]["coverage"][ink] == pytest.approx(float(a.planes[ink].mean()), abs=1e-6)


def test_proof_shows_the_printed_page_and_clipping_beside_the_default(tmp_path):
    """The printed column is the dots, not the weights: recomputed here from the separations
    (each composite's one-hot plane through halftone.reconstruct's own filter, each document
    pixel the mean of the dots whose centres it holds); clipping beside it is a fresh clip."""
    from gamut.metric import PointLightMetric
    from halftone.reconstruct import hvs_kernel, render_halftone
    from printerd.proof import ProofSettings, make_proof

    save(card(ppi=20.0), tmp_path / "card.svbrdf")
    res = make_proof(tmp_path / "card.svbrdf", tmp_path / "out",
                     ProofSettings(mapping=pipeline.MapSettings(method="compress"), dpi=100.0))
    c = res.report["comparison"]
    assert set(c["mapped"]) == {"compress", "clip"} and set(c["printed"]) == {"compress"}
    assert c["regions"] == "dominant basis material"
    inks = pipeline.load_inkset("alps-reference")
    with load(tmp_path / "card.svbrdf") as doc:
        target = doc.curves()
    job = halftone.read_separations(tmp_path / "out" / "separations")
    stacks = {s: i for i, s in reversed(list(enumerate(inks.stacks)))}
    idx = np.array([[stacks[tuple(ink for ink in inks.physical if job.planes[ink][y, x])]
                     for x in range(job.width)] for y in range(job.height)])
    seen = render_halftone(idx, len(inks.names), hvs_kernel(100.0, 12.0))
    h, w = target.shape[:2]
    ys, xs = ((np.arange(n) + 0.5) * m // n for n, m in ((job.height, h), (job.width, w)))
    cov = np.zeros((h, w, len(inks.names)))
    count = np.zeros((h, w))
    np.add.at(cov, (ys.astype(int)[:, None], xs.astype(int)[None, :]), seen)
    np.add.at(count, (ys.astype(int)[:, None], xs.astype(int)[None, :]), 1)
    printed = np.tensordot(cov / count[..., None], inks.curves, axes=(-1, 0))
    for light, metric in (("1/f", OneOverFMetric(inks.n_theta)), ("point", PointLightMetric(inks.n_theta))):
        de = metric.distance(target, printed)
        assert c["printed"]["compress"][light]["mean"] == pytest.approx(float(de.mean()), rel=1e-3)
    clip = pipeline.map_document(tmp_path / "card.svbrdf", inks, pipeline.MapSettings(method="clip"))
    de_clip = OneOverFMetric(inks.n_theta).distance(target, np.tensordot(clip.weights, inks.curves, axes=(-1, 0)))
    assert c["mapped"]["clip"]["1/f"]["mean"] == pytest.approx(float(de_clip.mean()), rel=1e-3)
    # the dots are not the weights: the printed page differs from the continuous mapping
    assert c["printed"]["compress"]["1/f"]["mean"] != pytest.approx(c["mapped"]["compress"]["1/f"]["mean"], rel=0.05)
    for kind in ("mapped", "printed"):
        kept = c[kind]["compress"]["contrast_kept"]
        assert 0 < kept < 1.5
    sheet = _read_png(tmp_path / "out" / "proof.png")
    assert sheet.shape[1] > 5 * 192 and sheet.shape[0] > 2 * 192  # target, mapped, printed, Delta E, clip
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| printed: compress |" in md and "| mapped: clip |" in md


def test_proof_reduces_wide_documents_by_area_averaging(tmp_path):
    from printerd.proof import ProofSettings, make_proof

    save(card(ppi=30.0), tmp_path / "card.svbrdf")
    res = make_proof(tmp_path / "card.svbrdf", tmp_path / "out",
                     ProofSettings(mapping=pipeline.MapSettings(method="clip"), proof_width=40, separations=False))
    assert res.report["delta_e"]["block"] == 3 and res.report["delta_e"]["grid"] == [34, 22]
    assert res.report["separations"] is None and not (tmp_path / "out" / "separations").exists()
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".")]  # no temporaries left


def test_proof_on_a_terminal_shows_a_progress_bar(tmp_path):
    save(card(ppi=20.0), tmp_path / "card.svbrdf")
    pid, fd = pty.fork()
    if pid == 0:  # child: stdout is the pty
        os.environ["PYTHONPATH"] = str(ROOT)
        os.environ["COLUMNS"] = "120"
        os.execv(sys.executable, [sys.executable, "-m", "printerd.cli", "proof", str(tmp_path / "card.svbrdf"),
                                  "--out", str(tmp_path / "out"), "--method", "clip", "--no-separations"])
    chunks = []
    while True:
        r, _, _ = select.select([fd], [], [], 120)
        if not r:
            break
        try:
            data = os.read(fd, 65536)
        except OSError:  # EIO: the child closed the pty
            break
        if not data:
            break
        chunks.append(data)
    _, status = os.waitpid(pid, 0)
    text = b"".join(chunks).decode("utf-8", "replace")
    assert os.waitstatus_to_exitcode(status) == 0, text
    assert "mapping" in text and "rendering" in text and "100%" in text
    assert "Delta E (1/f) mean" in text


def test_proof_of_a_bad_document_is_one_line_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.svbrdf"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    run = _printerctl("proof", str(bad), "--out", str(tmp_path / "out"))
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr and "bad.svbrdf" in run.stderr
    assert not (tmp_path / "out").exists()
    run = _printerctl("proof", str(tmp_path / "missing.svbrdf"), "--out", str(tmp_path / "out"))
    assert run.returncode == 2 and "no such file" in run.stderr


def test_proof_takes_a_configured_printers_settings(tmp_path):
    save(card(ppi=20.0), tmp_path / "card.svbrdf")
    (tmp_path / "printerd.toml").write_text(
        f'spool = "{tmp_path}/spool"\n[mapping]\nmethod = "clip"\nseed = 3\n'
        '[printers.first]\ndevice = "sim"\n[printers.wide]\ndevice = "sim"\ndpi = 120\n')
    run = _printerctl("proof", str(tmp_path / "card.svbrdf"), "--out", str(tmp_path / "out"), "--json",
                      "--config", str(tmp_path / "printerd.toml"), "--printer", "wide")
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["mapping"]["method"] == "clip" and report["mapping"]["seed"] == 3
    assert report["separations"]["dpi"] == 120.0
    assert report["separations"]["width_dots"] == halftone.printer_shape((43, 67), 20.0, 120.0)[1]
    run = _printerctl("proof", str(tmp_path / "card.svbrdf"), "--out", str(tmp_path / "out2"),
                      "--config", str(tmp_path / "printerd.toml"), "--printer", "nope")
    assert run.returncode == 2 and "--printer nope" in run.stderr and "first, wide" in run.stderr
    assert not (tmp_path / "out2").exists()
