"""``printerd demo``, end to end: the daemon as a child process, the simulated printer on a
pty as its child, the example documents through the API, proofs, printed pages and report.

The pictures are checked for what they must show: the proof sheet holds two rows of
renders at least 192 px high beside their labels and is not blank; the printer's page
picture has the page's size in dots and ink on it; the report says each job completed and
that the simulator's recording equals the proof's separations (compared here again).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import halftone

ROOT = Path(__file__).resolve().parents[1]


def _read_png(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return np.asarray(inp.read_image(format=oiio.UINT8))
    finally:
        inp.close()


@pytest.mark.slow
def test_demo_prints_the_examples_and_leaves_proofs_pictures_and_report(tmp_path):
    out = tmp_path / "demo out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("PRINTERD_SOCKET", None)
    run = subprocess.run([sys.executable, "-m", "printerd", "demo", "--out", str(out)], capture_output=True,
                         text=True, env=env, timeout=900, cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    last = run.stdout.strip().splitlines()[-1]
    assert last.startswith("printerd demo: done") and last.endswith(str(out))
    assert "Traceback" not in run.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["ok"] is True
    assert [d["name"] for d in report["documents"]] == ["card", "pbr-gold-plastic"]
    assert (out / "report.md").read_text().startswith("# printerd demo")
    for d in report["documents"]:
        name = d["name"]
        assert d["state"] == "completed" and d["printed_equals_proof"] is True
        assert {"mapping", "printing", "submit_to_done"} <= set(d["daemon_timings_s"])
        assert d["delta_e"]["mean"] > 0 and d["delta_e"]["max"] >= d["delta_e"]["mean"]
        # the proof sheet: labelled renders, not blank
        sheet = _read_png(out / name / "proof.png")
        assert sheet.shape[0] > 2 * 192 and sheet.shape[1] > 3 * 192 and sheet.std() > 20
        de = _read_png(out / name / "delta-e.png")
        assert min(de.shape[:2]) >= 192
        # the simulator's picture: where ink landed, in dots (not all paper, not all one colour)
        sep = d["separations"]
        page = _read_png(out / name / "ink-placement.png")
        assert page.shape[:2] == (sep["height_dots"], sep["width_dots"])
        assert page.std() > 10 and (page < 200).any(axis=-1).mean() > 0.02
        # the printed page's appearance, rendered by printerd from the recording
        looks = _read_png(out / name / "printed.png")
        assert looks.shape[0] > 2 * 192 and looks.shape[1] > 3 * 192 and looks.std() > 20
        rendered = json.loads((out / name / "printed.json").read_text())
        assert rendered["dots"] == [sep["width_dots"], sep["height_dots"]]
        assert d["printed_picture"] == f"{name}/printed.png" and (out / d["printed_animation"]).is_file()
        # and once more, independently of the demo's own comparison
        printed = halftone.read_separations(out / name / "printed")
        proof = halftone.read_separations(out / name / "separations")
        assert printed.print_order == proof.print_order
        for ink in proof.print_order:
            np.testing.assert_array_equal(printed.planes[ink], proof.planes[ink], err_msg=f"{name} {ink}")
    # the card's printed page shows its foil title and logo: more foil dots (gold or silver) in
    # the top third, left half (the gold title), than where the black text lines are. Not the
    # gold plane alone: under the 1/f metric the card's gold foil is matched best by silver +
    # yellow (12.1 Delta E; the gold composite alone 15.3), and its glossy black partly by the
    # dark gold + cyan + magenta + finish composite, so clipping puts no gold dots in the title
    # and some on the text (test_cluster_mapping_keeps_the_cards_paper_and_text_as_clipping_does)
    card = halftone.read_separations(out / "card" / "printed")
    h, w = card.shape
    foil = card.planes["gold"] | card.planes["silver"]
    assert foil[: h // 3, : w // 2].mean() > 3 * foil[h // 2:int(0.8 * h), : w // 2].mean()


@pytest.mark.slow
def test_cluster_mapping_keeps_the_cards_paper_and_text_as_clipping_does():
    """The demo's card (100 ppi) is nearly in gamut but for its foils: the cluster method must
    map it about as well as clipping (mean 1/f Delta E within 1.5x, overall and on the text
    lines), not move its in-gamut paper and text to keep the silver logo's lost highlight
    contrast (it did: 10.5 and 9.5 against clipping's 1.9 and 0.4, with sums of fourth powers).
    Its foil stays where the document's foil is; gold weight on the text lines is no more than
    clipping's (within 10 %), which uses a dark gold composite for the glossy black."""
    from gamut.document import examples
    from gamut.inks import load_inkset
    from gamut.metric import get_metric
    from printerd import pipeline

    doc = examples.card(ppi=100.0)  # the demo's card
    inks = load_inkset("alps-reference")
    metric = get_metric("1/f")
    mapped = {m: pipeline.map_document(doc, inks, pipeline.MapSettings(method=m)) for m in ("cluster", "clip")}
    h, w = mapped["cluster"].shape
    text = np.s_[h // 2:int(0.8 * h), : w // 2]
    title = np.s_[: h // 3, : w // 2]
    de = {m: metric.distance(doc.curves(), np.tensordot(r.weights.astype(np.float64), inks.curves, axes=(2, 0)))
          for m, r in mapped.items()}
    assert de["cluster"].mean() <= 1.5 * de["clip"].mean()
    assert de["cluster"][text].mean() <= 1.5 * de["clip"][text].mean()
    names = mapped["cluster"].inks

    def weight(result, foils):
        return result.weights[..., [i for i, n in enumerate(names) if foils & set(n.split("+"))]].sum(-1)

    target_gold = doc.weights_band(0, h)[..., [m.name for m in doc.materials].index("gold_foil")]
    assert target_gold[text].max() == 0  # the document has no gold there
    # No more than clipping's, to within what the default's guard allows a region (its distance
    # up to 1.06x clipping's): 0.0167 against 0.0164 measured; the failure this guards against
    # (gold moved onto the text) was several times clipping's.
    assert weight(mapped["cluster"], {"gold"})[text].mean() <= 1.1 * weight(mapped["clip"], {"gold"})[text].mean()
    foil = weight(mapped["cluster"], {"gold", "silver"})
    assert foil[title].mean() > 3 * foil[text].mean()
