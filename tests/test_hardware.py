"""Hardware in the loop: the same round trip against a real printer.

Runs only when an environment variable names the printer, and is skipped with that reason
otherwise:

``PRINTERD_HIL_PORT``
    a serial URL or tty, e.g. ``serial:///dev/ttyUSB0?baud=921600``;
``PRINTERD_HIL_USB``
    ``VID:PID`` (hexadecimal) or a full ``usb://VID:PID?serial=...`` URL.

A real printer records nothing for us to compare, so the proof is the printer's own:
``print_job`` returns only on a ``JOB_DONE`` whose pass count, rows, byte count and CRC-32
equal what was sent (``devices.driver`` checks them). The page is small (64 x 200 dots) and
sparse, on the first three inks the printer reports, so a run costs little ribbon.
"""

from __future__ import annotations

import os

import pytest

from devices.driver import Printer
from halftone.folder import SeparationFolder
from sim.testing import random_planes


def _printer_url() -> str:
    port = os.environ.get("PRINTERD_HIL_PORT")
    if port:
        return port
    usb = os.environ.get("PRINTERD_HIL_USB")
    if usb:
        return usb if usb.startswith("usb://") else f"usb://{usb}"
    pytest.skip("no printer attached: set PRINTERD_HIL_PORT (serial URL) or PRINTERD_HIL_USB (VID:PID)")


@pytest.fixture
def printer():
    with Printer.connect(_printer_url(), reconnect_timeout=30.0, reply_timeout=10.0) as p:
        yield p


def test_hardware_round_trip_is_confirmed(printer):
    ident = printer.identity
    inks = tuple(slot.name for slot in ident.inks[:3])
    assert inks, "the printer reports no inks"
    job = SeparationFolder(planes=random_planes(inks, 200, 64, density=0.05, seed=11),
                           dpi=(float(ident.dpi_x), float(ident.dpi_y)), print_order=inks)
    events = []
    result = printer.print_job(job, progress=events.append, timeout=600)
    stride = 8
    assert (result.pass_count, result.rows, result.byte_count) == (len(inks), 200 * len(inks),
                                                                   200 * stride * len(inks))
    assert events[-1].event == "done"
    assert set(result.ink_levels) >= set(inks)


def test_hardware_status_and_identity(printer):
    status = printer.status()
    assert status.job_id == 0 or status.pass_count > 0
    assert printer.identity.max_width >= 64
