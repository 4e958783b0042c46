"""The same round trip over USB: driver -> usb:// transport -> pyusb -> SimUsbBackend -> simulator."""

from __future__ import annotations

import numpy as np
import pytest

from devices.driver import Printer
from devices.usb_port import parse_device_id
from halftone.folder import read_separations, write_separations
from sim.faults import Faults, parse_faults
from sim.printer import SimConfig, SimPrinter
from sim.testing import random_planes
from sim.usb_backend import SimUsbPrinter

INKS = ("gold", "white", "cyan", "black")


@pytest.fixture
def page(tmp_path):
    planes = random_planes(INKS, 160, 72, seed=5)  # 72 dots: rows end in padding bits
    return planes, write_separations(planes, tmp_path / "sent")


def _usb_sim(tmp_path, faults: Faults = Faults()) -> SimUsbPrinter:
    printer = SimPrinter(SimConfig(record=tmp_path / "rec", serial="USB0042"), faults)
    return SimUsbPrinter(printer, replug_after=0.2)


def _recorded_equal(tmp_path, job_id: int, planes: dict) -> bool:
    got = read_separations(tmp_path / "rec" / f"job-{job_id}")
    return got.print_order == INKS and all(np.array_equal(got.planes[i], planes[i]) for i in INKS)


def test_usb_round_trip_is_bit_identical(tmp_path, page):
    planes, folder = page
    with _usb_sim(tmp_path) as sim:
        assert sim.device.kernel_driver_active
        with Printer.connect(sim.url, transport_options={"backend": sim.backend}) as printer:
            assert not sim.device.kernel_driver_active  # usblp detached while we print
            assert parse_device_id(printer.transport.device_id())["SN"] == "USB0042"
            assert printer.identity.serial == "USB0042"
            result = printer.print_job(folder, timeout=30)
        assert sim.device.kernel_driver_active  # and given back
    assert _recorded_equal(tmp_path, result.job_id, planes)


def test_usb_unplug_mid_job_reconnects_and_resumes(tmp_path, page):
    planes, folder = page
    with _usb_sim(tmp_path, parse_faults(["disconnect@pass=2,row=40"])) as sim:
        with Printer.connect(sim.url, transport_options={"backend": sim.backend},
                             reconnect_timeout=10) as printer:
            result = printer.print_job(folder, band_rows=16, timeout=30)
    assert result.reconnects == 1
    assert _recorded_equal(tmp_path, result.job_id, planes)


def test_paper_reloaded_while_unplugged_is_noticed_after_reconnecting(tmp_path, page):
    """The STATUS_EVENT saying the paper is back is sent while no host is connected; the
    driver must ask for the status after reconnecting, not wait for an event that is gone."""
    planes, folder = page
    faults = parse_faults(["paper-out@pass=1", "reload=never", "disconnect@pass=2,row=0"])
    with _usb_sim(tmp_path, faults) as sim:
        def progress(event):
            if event.event == "reconnecting":
                sim.printer.service()  # the operator reloads while the cable is out
        with Printer.connect(sim.url, transport_options={"backend": sim.backend},
                             reconnect_timeout=10) as printer:
            result = printer.print_job(folder, progress=progress, band_rows=16, timeout=20)
    assert result.reconnects == 1 and result.pauses == 1
    assert _recorded_equal(tmp_path, result.job_id, planes)
