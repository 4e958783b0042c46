"""printerd.fronts.ipp.attributes: the printer's IPP state follows the engine's Printer object."""

from __future__ import annotations

from printerd.fronts.ipp.attributes import job_attributes, printer_attributes, printer_uuid
from printerd.fronts.ipp.encoding import Message, Tag, decode, encode


def _printer(**over):
    p = {"name": "p", "model": "printerd-sim", "state": "idle", "state_reasons": ["none"], "state_message": "",
         "accepting": True, "dpi": 100, "media": {"ready": True},
         "inks": [{"name": "cyan", "level": 80, "color": "#00ffff", "type": "ribbon"},
                  {"name": "gold", "level": None, "color": "#d4af37", "type": "ribbon"}]}
    p.update(over)
    return p


def _group(p):
    g = printer_attributes(p, uri="ipp://h/ipp/print/p", uris=["ipp://h/ipp/print/p"], spool="/s", started=1000.0,
                           now=1010.0, state_changed=1005.0, config_changed=1000.0, queued=2)
    msg = Message((2, 0), 0, 1)
    msg.groups.append(g)
    return decode(encode(msg)).groups[0]  # through the wire format, as a client sees it


def test_an_idle_printer_with_paper():
    g = _group(_printer())
    assert g.get("printer-state").value == 3 and g.get("printer-state-reasons").values == ["none"]
    assert g.get("media-ready").values == ["na_letter_8.5x11in"]
    assert g.get("marker-names").values == ["cyan", "gold"]
    assert g.get("marker-levels").values == [80, -2]  # -2: the device does not say
    assert g.get("printer-up-time").value == 11 and g.get("printer-state-change-time").value == 6
    assert g.get("queued-job-count").value == 2
    assert g.get("printer-resolution-supported").values == [(100, 100, 3)]


def test_a_printer_out_of_paper_is_stopped_with_media_empty_and_nothing_ready():
    g = _group(_printer(state="stopped", state_reasons=["media-empty"], media={"ready": False},
                        state_message="paper out"))
    assert g.get("printer-state").value == 5
    assert g.get("printer-state-reasons").values == ["media-empty"]
    assert g.get("media-ready").tag == Tag.NO_VALUE and g.get("media-col-ready").tag == Tag.NO_VALUE
    assert g.get("printer-state-message").value == "paper out"


def test_the_uuid_is_stable_per_printer_and_spool():
    assert printer_uuid("p", "/s") == printer_uuid("p", "/s") != printer_uuid("q", "/s") != printer_uuid("p", "/t")
    assert printer_uuid("p", "/s").startswith("urn:uuid:")


def test_job_states_are_the_engines_as_ipp_enums():
    job = {"id": 7, "printer": "p", "title": "t", "requesting_user": "bob", "owner": "printerd",
           "state": "processing-stopped", "state_reasons": ["media-empty"], "message": "paper out",
           "created": 1001.0, "started": 1002.0, "completed": None, "size": 2048, "progress": 0.5}
    g = job_attributes(job, printer_uri="ipp://h/ipp/print/p", spool="/s", started=1000.0, now=1010.0)
    assert g.get("job-state").value == 6 and g.get("job-state-reasons").values == ["media-empty"]
    assert g.get("job-uri").value == "ipp://h/ipp/print/p/7" and g.get("job-k-octets").value == 2
    assert g.get("time-at-processing").value == 3 and g.get("time-at-completed").tag == Tag.NO_VALUE
    assert g.get("job-originating-user-name").value == "bob"
