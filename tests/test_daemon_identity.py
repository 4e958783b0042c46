"""The device's identity against the printer's config, at connect (printerd.daemon.identity):
a simulator at another dpi and without an ink of the ink set stops its printer with
``device-mismatch`` and a message naming the config's values and the device's, and its jobs
are not prepared: they stay pending (not aborted after mapping and halftoning), while a
matching printer prints."""

from __future__ import annotations

import time

import pytest

from printerd.daemon.config import PrinterConfig
from printerd.daemon.identity import identity_mismatch, physical_inks
from printerd.testing import QUICK_MAPPING, DaemonProcess, printer_table, small_document, wait_until

DPI = 100
NO_WHITE = "silver,gold,cyan,magenta,yellow,black,finish"


def test_physical_inks_of_the_shipped_ink_set_are_its_manifests(tmp_path):
    import json

    from gamut.inks import load_inkset

    assert physical_inks("alps-reference") == tuple(load_inkset("alps-reference").physical)
    manifest = tmp_path / "two.json"
    manifest.write_text(json.dumps({"physical_inks": [{"name": "cyan"}, {"name": "black"}]}))
    assert physical_inks(str(manifest)) == ("cyan", "black")
    assert physical_inks(str(tmp_path / "measured.csv")) is None   # the driver checks those
    assert physical_inks(str(tmp_path / "missing.json")) is None    # the loader reports it


def test_identity_mismatch_names_the_config_value_and_the_device_value():
    from devices.messages import IdentifyReply, InkSlot

    def ident(dpi, inks):
        return IdentifyReply(2, "model-x", "SN1", "1.0", dpi[0], dpi[1], 1000, 8, 4096,
                             tuple(InkSlot(name, 100) for name in inks))

    pc = PrinterConfig("p", inkset="alps-reference", dpi=150)
    inks = physical_inks("alps-reference")
    assert identity_mismatch(pc, ident((150, 150), inks)) is None
    assert identity_mismatch(pc, ident((150, 150), ("extra",) + inks)) is None  # more inks is fine
    message = identity_mismatch(pc, ident((300, 150), inks))
    assert "dpi = 150 in the config" in message and "300x150" in message and "model-x SN1" in message
    message = identity_mismatch(pc, ident((150, 150), [i for i in inks if i != "white"]))
    assert "needs white" in message and "dpi" not in message


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    printers = (printer_table("odd", dpi=DPI, sim_options=["--dpi", "300", "300", "--inks", NO_WHITE])
                + printer_table("ok", dpi=DPI))
    with DaemonProcess(tmp_path_factory.mktemp("identity"), extra=QUICK_MAPPING, printers=printers,
                       verbose=True).start() as d:
        yield d


def test_a_mismatched_device_stops_its_printer_with_the_reason(daemon):
    client = daemon.client()
    odd = client.printer("odd")
    assert odd["state"] == "stopped" and "device-mismatch" in odd["state_reasons"] and odd["connected"]
    message = odd["state_message"]
    assert "dpi = 100 in the config" in message and "300x300" in message, message
    assert "needs white" in message, message
    ok = client.printer("ok")
    assert ok["state"] == "idle" and ok["state_reasons"] == ["none"]
    assert "does not match printer 'odd'" in daemon.log_text()


def test_jobs_for_a_mismatched_printer_stay_pending_unprepared(daemon):
    client = daemon.client()
    doc = small_document()
    waiting = [client.submit(doc, printer="odd", title=f"odd {i}") for i in range(2)]
    time.sleep(0.5)  # the scheduler would take these first: they are older
    done = client.wait(client.submit(doc, printer="ok", title="ok")["id"])
    assert done["state"] == "completed"
    for job in waiting:
        now = client.job(job["id"])
        assert now["state"] == "pending" and now["state_reasons"] == ["job-queued"], now
        assert now["stage"] == "queued" and now["started"] is None and now["progress"] == 0.0
    # canceled, they end as any pending job does
    for job in waiting:
        client.cancel(job["id"])
        wait_until(lambda: client.job(job["id"])["state"] == "canceled", message="canceled")
