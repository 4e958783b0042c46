"""The whole flow, one way: document -> theta_h curves -> ink weights -> dot indices ->
separations -> frames on a real pty -> what the simulated printer printed.

Each stage is tested on its own elsewhere; this test checks that the stages of
:mod:`printerd.pipeline` fit together: the document saved to disk is the one mapped, the
weights mapped are the ones halftoned, and the separation folder the halftoner wrote is,
bit for bit, what the simulator recorded.
"""

from __future__ import annotations

import numpy as np

import halftone
from devices.driver import Printer
from gamut.document import save
from gamut.document.examples import card
from gamut.inks import load_inkset
from printerd import pipeline
from sim.testing import SimProcess

PRINTER_DPI = 150.0


def test_card_document_prints_on_the_simulator_bit_exact(tmp_path):
    inkset = load_inkset("alps-reference")
    stages: list[str] = []

    def progress(stage: str, fraction: float, detail: str) -> None:
        assert 0.0 <= fraction <= 1.0, (stage, fraction, detail)
        if not stages or stages[-1] != stage:
            stages.append(stage)

    # document: a business card at a low resolution, through a real file on disk
    save(card(ppi=50.0), tmp_path / "card.svbrdf")
    info = pipeline.check_document(tmp_path / "card.svbrdf")
    mapped = pipeline.map_document(tmp_path / "card.svbrdf", inkset,
                                   pipeline.MapSettings(method="cluster", n_clusters=8, seed=0),
                                   progress=progress)
    height, width = mapped.shape
    assert (info["width_px"], info["height_px"], info["ppi"]) == (width, height, mapped.ppi)
    weights = np.asarray(mapped.weights, dtype=np.float64)
    assert weights.shape == (height, width, len(inkset.names))
    assert np.all(weights >= -1e-9) and np.allclose(weights.sum(axis=-1), 1.0, atol=1e-6)
    # a card of paper, black text and foil: the mapping uses foil and non-foil composites
    uses = weights.reshape(-1, weights.shape[-1]).max(axis=0) > 0.5
    foil = np.array([bool({"silver", "gold"} & set(s)) for s in inkset.stacks])
    assert (uses & foil).any() and (uses & ~foil).any()

    # halftone: resample to the printer's dots, diffuse, separate, stream to a folder
    shape = halftone.printer_shape((height, width), mapped.ppi, PRINTER_DPI)
    sent = pipeline.halftone_to_folder(mapped, inkset, tmp_path / "separations", dpi=PRINTER_DPI,
                                       progress=progress)
    job = halftone.read_separations(sent)
    assert job.print_order == inkset.physical and job.shape == shape
    # separations are consistent with one composite per dot: paper dots carry no ink,
    # and every dot's inks form one of the ink set's stacks
    stacks = {frozenset(s) for s in inkset.stacks}
    dots = np.stack([job.planes[ink] for ink in inkset.physical], axis=-1).reshape(-1, 8)
    seen = {frozenset(np.array(inkset.physical)[row]) for row in np.unique(dots, axis=0)}
    assert seen <= stacks

    # device: the simulated printer in another process, over a real pseudo-terminal
    record = tmp_path / "printed"
    with SimProcess("--record", str(record), "--dpi", str(int(PRINTER_DPI)),
                    str(int(PRINTER_DPI))) as sim:
        with Printer.connect(sim.path, reconnect_timeout=10.0) as printer:
            result = pipeline.print_folder(sent, printer, progress=progress, timeout=60.0)
    assert stages == ["validating", "mapping", "halftoning", "printing"]
    # JOB_DONE counts rows over all passes
    assert result.pass_count == len(inkset.physical)
    assert result.rows == shape[0] * len(inkset.physical)
    printed = halftone.read_separations(record / f"job-{result.job_id}")
    assert printed.print_order == job.print_order
    for ink in inkset.physical:
        np.testing.assert_array_equal(printed.planes[ink], job.planes[ink], err_msg=ink)
