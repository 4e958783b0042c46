"""Streaming a job while it is halftoned: the growing separation folder (halftone.folder's
GrowingWriter and GrowingReader) and the driver following it (devices.driver.GrowingJob,
printerd.pipeline.print_folder), against the simulated printer on a real pty.

The halftoner is held after a few bands (its progress callback waits on an event), so the
overlap is a fact the test makes, not a race it hopes to win: the printer must have sent
rows of the first pass while the rest of the page was not halftoned yet, and what the
simulator recorded must be bit for bit the folder the ordinary (complete-folder) path makes.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

import halftone
from devices.driver import Printer
from gamut.document import save
from gamut.document.examples import card
from halftone.folder import GrowingReader, GrowingWriter, SeparationFolderError, read_job
from printerd import pipeline
from sim.testing import SimProcess

DPI = 150
SETTINGS = pipeline.HalftoneSettings(band_rows=8)
HOLD_AFTER = 3  # bands halftoned before the halftoner is held


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stream-doc")
    save(card(ppi=20.0), folder / "card.svbrdf")
    return pipeline.map_document(folder / "card.svbrdf", "alps-reference", pipeline.MapSettings(method="clip"))


@pytest.fixture(scope="module")
def expected(mapped, tmp_path_factory):
    out = tmp_path_factory.mktemp("stream-expected") / "sep"
    pipeline.halftone_to_folder(mapped, "alps-reference", out, dpi=DPI, settings=SETTINGS)
    return halftone.read_separations(out)


def assert_same(got, exp):
    assert got.print_order == exp.print_order and got.shape == exp.shape
    for ink in exp.print_order:
        np.testing.assert_array_equal(got.planes[ink], exp.planes[ink], err_msg=ink)


class HeldHalftoner(threading.Thread):
    """halftone_to_folder(growing=True) in a thread, held after HOLD_AFTER bands until released."""

    def __init__(self, mapped, out, cancel=None):
        super().__init__(daemon=True)
        self.mapped, self.out, self.cancel = mapped, out, cancel
        self.begun, self.held, self.release = threading.Event(), threading.Event(), threading.Event()
        self.bands_done = 0
        self.error: BaseException | None = None

    def progress(self, stage, fraction, detail):
        if stage != "halftoning":
            return
        if fraction == 0.0:
            self.begun.set()  # the header is written before the first report
        elif detail.startswith("band "):
            self.bands_done = int(detail.split()[1])
            if self.bands_done == HOLD_AFTER:
                self.held.set()
                assert self.release.wait(60), "never released"

    def run(self):
        try:
            pipeline.halftone_to_folder(self.mapped, "alps-reference", self.out, dpi=DPI, settings=SETTINGS,
                                        growing=True, progress=self.progress, cancel=self.cancel)
        except BaseException as exc:  # noqa: BLE001 - looked at by the test
            self.error = exc


def test_the_first_pass_goes_out_while_halftoning_and_the_print_is_bit_identical(tmp_path, mapped, expected):
    record = tmp_path / "printed"
    worker = HeldHalftoner(mapped, tmp_path / "growing")
    sent_while_held = []

    def on_event(p):
        if p.event == "band" and worker.held.is_set() and not worker.release.is_set():
            sent_while_held.append((p.pass_index, p.rows_sent, worker.bands_done))
            worker.release.set()

    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI)) as sim:
        worker.start()
        assert worker.begun.wait(60)
        with Printer.connect(sim.path) as printer:
            # band_rows=4: the printer sends in bands smaller than the halftoner's, so it
            # reaches the rows not halftoned yet while the halftoner is held
            result = pipeline.print_folder(tmp_path / "growing", printer, on_event=on_event, band_rows=4)
        worker.join(60)
    assert worker.error is None
    # the first pass was on the wire, up to the rows halftoned, before the rest existed
    assert sent_while_held and sent_while_held[0][0] == 0
    assert 0 < sent_while_held[0][1] <= HOLD_AFTER * SETTINGS.band_rows
    assert result.rows == expected.height * len(expected.print_order)
    assert_same(halftone.read_separations(record / f"job-{result.job_id}"), expected)
    # the growing folder ended as an ordinary complete folder with the same planes
    assert_same(halftone.read_separations(tmp_path / "growing"), expected)


def test_cancel_while_the_printer_waits_for_rows_aborts_on_the_device(tmp_path, mapped):
    record = tmp_path / "printed"
    stop_halftoning = threading.Event()
    worker = HeldHalftoner(mapped, tmp_path / "growing", cancel=stop_halftoning)
    cancel_print = threading.Event()
    waited = threading.Event()

    def on_event(p):
        if p.event == "band" and p.rows_sent == HOLD_AFTER * SETTINGS.band_rows and not waited.is_set():
            # every row there is sent: the driver now waits for more, and no progress event
            # comes until the cancel; it is noticed while waiting
            waited.set()
            threading.Timer(0.2, cancel_print.set).start()

    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI)) as sim:
        worker.start()
        assert worker.begun.wait(60)
        with Printer.connect(sim.path) as printer:
            with pytest.raises(pipeline.Cancelled):
                pipeline.print_folder(tmp_path / "growing", printer, on_event=on_event, cancel=cancel_print,
                                      band_rows=4)
            assert printer.current_job() is None  # the device dropped it; the printer is free
        stop_halftoning.set()
        worker.release.set()
        worker.join(60)
    assert waited.is_set()
    assert isinstance(worker.error, pipeline.Cancelled)
    assert not (tmp_path / "growing").exists()  # a cancelled writer leaves nothing
    printed = sorted(p.name for p in record.iterdir())
    assert len(printed) == 1 and printed[0].endswith("-failed")


def test_growing_folder_contract(tmp_path):
    rng = np.random.default_rng(5)
    order = ["silver", "cyan", "black"]
    planes = {ink: rng.random((21, 13)) < 0.4 for ink in order}
    folder = tmp_path / "job"
    with pytest.raises(SeparationFolderError, match="growing.json: missing"):
        GrowingReader(folder)
    with GrowingWriter(folder, order, 13, 21, dpi=300, metadata={"title": "t"}) as writer:
        reader = GrowingReader(folder)
        assert (reader.width, reader.height, reader.print_order, reader.stride) == (13, 21, tuple(order), 2)
        assert reader.poll() == 0
        writer.write_band({ink: p[:8] for ink, p in planes.items()})
        assert reader.poll() == 8 and not reader.complete
        with pytest.raises(SeparationFolderError, match="job.json: missing"):
            read_job(folder)  # growing is not complete for a reader of complete folders
        writer.write_band({ink: p[8:] for ink, p in planes.items()})
        assert reader.poll() == 21 and not reader.complete  # not before job.json
    assert reader.complete
    for ink in order:  # the published rows are the planes, packed like the wire (MSB first)
        unpacked = np.unpackbits(reader.packed(ink), axis=1)[:, :13].astype(bool)
        np.testing.assert_array_equal(unpacked, planes[ink])
    got = halftone.read_separations(folder)  # a complete folder, read as ever
    for ink in order:
        np.testing.assert_array_equal(got.planes[ink], planes[ink])
    assert got.metadata == {"title": "t"}

    # a band file that is not whole rows is named
    bad = tmp_path / "bad"
    with GrowingWriter(bad, order, 13, 21, dpi=300) as writer:
        writer.write_band({ink: p[:8] for ink, p in planes.items()})
        (bad / "rows" / "00000008.bits").write_bytes(b"\0" * 5)
        with pytest.raises(SeparationFolderError, match="00000008.bits: 5 bytes is not whole rows"):
            GrowingReader(bad).poll()
        writer.write_band({ink: p[8:] for ink, p in planes.items()})

    # a complete folder missing a band is refused, not waited on
    (folder / "rows" / "00000008.bits").unlink()
    with pytest.raises(SeparationFolderError, match="00000008.bits: missing, and the folder is complete"):
        GrowingReader(folder).poll()


def test_a_failed_growing_halftone_removes_its_folder(tmp_path, mapped):
    wrong = pipeline.Mapped(mapped.weights[..., :-1], mapped.ppi, mapped.shape, (), mapped.settings)
    with pytest.raises(Exception) as raised:  # noqa: B017 - whatever the failure, checked below
        pipeline.halftone_to_folder(wrong, "alps-reference", tmp_path / "g", dpi=DPI, settings=SETTINGS,
                                    growing=True)
    assert not isinstance(raised.value, (AssertionError, NameError, AttributeError)), raised.value
    assert not (tmp_path / "g").exists()


def test_row_stream_gives_the_dots_of_the_whole_array(tmp_path, mapped, expected):
    """Halftoning weights that arrive as bands (a streamed mapping) makes the same dots."""
    w = mapped.weights
    bands = (w[r:r + 5] for r in range(0, w.shape[0], 5))
    streamed = pipeline.Mapped(pipeline.RowStream(bands, w.shape), mapped.ppi, mapped.shape, mapped.inks,
                               mapped.settings)
    out = pipeline.halftone_to_folder(streamed, "alps-reference", tmp_path / "s", dpi=DPI, settings=SETTINGS)
    assert_same(halftone.read_separations(out), expected)
    short = pipeline.RowStream(iter([w[:3]]), w.shape)
    with pytest.raises(ValueError, match="ended at row 3"):
        short[0:5]


@pytest.mark.parametrize("method", ["cluster", "clip"])
def test_streamed_mapping_halftones_to_the_dots_of_the_collected_mapping(tmp_path, method):
    """The worker's path (weights mapped band by band as the halftoner reads them) makes the
    dots of the ordinary path (the whole mapping collected, then halftoned)."""
    path = tmp_path / "card.svbrdf"
    save(card(ppi=12.0), path)
    settings = pipeline.MapSettings(method=method, n_clusters=4, seed=3)
    whole = pipeline.map_document(path, "alps-reference", settings)
    expected = halftone.read_separations(
        pipeline.halftone_to_folder(whole, "alps-reference", tmp_path / "whole", dpi=DPI, settings=SETTINGS))
    stages = []
    with pipeline.streamed_mapping(path, "alps-reference", settings, band_rows=3,
                                   progress=lambda s, f, d: stages.append(s)) as mapped:
        assert isinstance(mapped.weights, pipeline.RowStream) and mapped.shape == whole.shape
        out = pipeline.halftone_to_folder(mapped, "alps-reference", tmp_path / "streamed", dpi=DPI,
                                          settings=SETTINGS, growing=True,
                                          progress=lambda s, f, d: stages.append(s))
    assert_same(halftone.read_separations(out), expected)
    # the stages follow each other once: no mapping report among the halftoning's
    assert [s for k, s in enumerate(stages) if k == 0 or stages[k - 1] != s] == ["validating", "mapping",
                                                                                   "halftoning"]
