"""The USB transport through pyusb, against the simulated printer-class device backend."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import usb.core

from devices.discovery import list_usb_printers
from devices.transport import TransportClosed, loopback_pair, open_transport
from devices.usb_port import UsbTarget, is_printer, parse_device_id, parse_usb_url
from sim.usb_backend import SIM_PRODUCT_ID, SIM_VENDOR_ID, SimUsbBackend, SimUsbDevice


@pytest.fixture
def bus():
    host, device = loopback_pair()
    dev = SimUsbDevice(channel=host, serial="SN-A")
    yield SimUsbBackend([dev]), dev, device
    host.close()
    device.close()


def test_pyusb_finds_it_as_a_printer_class_device(bus):
    backend, dev, _ = bus
    found = list(usb.core.find(find_all=True, backend=backend, custom_match=is_printer))
    assert [(d.idVendor, d.idProduct) for d in found] == [(SIM_VENDOR_ID, SIM_PRODUCT_ID)]
    assert found[0].serial_number == "SN-A"
    assert found[0].product == dev.product
    intf = found[0][0][(0, 0)]
    assert (intf.bInterfaceClass, intf.bInterfaceSubClass, intf.bInterfaceProtocol) == (7, 1, 2)


def test_open_detaches_the_kernel_driver_and_close_gives_it_back(bus):
    backend, dev, _ = bus
    assert dev.kernel_driver_active
    port = open_transport(f"usb://{SIM_VENDOR_ID:04x}:{SIM_PRODUCT_ID:04x}", backend=backend)
    assert not dev.kernel_driver_active and dev.claimed
    fields = parse_device_id(port.device_id())
    assert fields["MFG"] == "printerd" and fields["CMD"] == "PRINTERD"
    port.close()
    assert dev.kernel_driver_active and not dev.claimed


def test_bulk_round_trip_keeps_bytes_beyond_the_callers_size(bus):
    backend, _, device = bus
    with open_transport("usb://", backend=backend) as port:
        data = bytes(range(256)) * 40  # 10240 bytes: 20 full 512-byte packets
        port.write(data)
        got = b""
        while len(got) < len(data):
            chunk = device.read(len(data), 1.0)
            assert chunk
            got += chunk
        assert got == data
        device.write(data[:1000])
        # Asking for 100 bytes still reads whole packets; the rest is kept for the next read.
        pieces = []
        while sum(map(len, pieces)) < 1000:
            pieces.append(port.read(100, 1.0))
            assert 0 < len(pieces[-1]) <= 100
        assert b"".join(pieces) == data[:1000]
        assert port.read(100, 0.01) == b""  # USB timeout maps to no data


def test_unplugging_is_transport_closed(bus):
    backend, dev, _ = bus
    port = open_transport("usb://", backend=backend)
    dev.unplug()
    with pytest.raises(TransportClosed, match="read failed"):
        port.read(10, 0.1)
    with pytest.raises(TransportClosed, match="write failed"):
        port.write(b"x")
    port.close()
    with pytest.raises(TransportClosed, match="no USB printer matches"):
        open_transport("usb://", backend=backend)


def test_two_identical_printers_need_a_serial():
    pairs = [loopback_pair() for _ in range(2)]
    devices = [SimUsbDevice(channel=h, serial=f"SN-{i}", address=i + 1) for i, (h, _) in enumerate(pairs)]
    backend = SimUsbBackend(devices)
    with pytest.raises(TransportClosed, match="add \\?serial="):
        open_transport("usb://1209:0001", backend=backend)
    with open_transport("usb://1209:0001?serial=SN-1", backend=backend) as port:
        port.write(b"second")
        assert pairs[1][1].read(10, 1.0) == b"second"
        assert not devices[1].kernel_driver_active and devices[0].kernel_driver_active
    for a, b in pairs:
        a.close()
        b.close()


def test_discovery_lists_the_1284_id_and_leaves_the_kernel_driver_bound(bus):
    backend, dev, _ = bus
    (held,) = list_usb_printers(backend)
    assert held.device_id is None and "kernel driver" in held.note
    (listed,) = list_usb_printers(backend, detach=True)
    assert listed.url == "usb://1209:0001?serial=SN-A"
    assert listed.model == "Simulated appearance printer"
    assert dev.kernel_driver_active and not dev.claimed


def test_usb_url_parsing():
    assert parse_usb_url("usb://") == UsbTarget()
    assert parse_usb_url("usb://1D50:6150?serial=X&interface=1") == UsbTarget(0x1D50, 0x6150, "X", 1)
    for bad, match in [("usb://1d50", "VID:PID"), ("usb://zz:01", "hexadecimal"),
                       ("usb://1:2?speed=9", "speed"), ("usb://1:2?interface=a", "interface"),
                       ("serial:///dev/x", "not a usb URL")]:
        with pytest.raises(ValueError, match=match):
            parse_usb_url(bad)


def test_device_id_parsing_aliases_long_keys():
    assert parse_device_id("MANUFACTURER:ACME;MODEL:Foil 8;COMMAND SET:PRINTERD,PCL;") == {
        "MFG": "ACME", "MDL": "Foil 8", "CMD": "PRINTERD,PCL"}


def test_get_port_status_reports_paper_empty(bus):
    backend, dev, _ = bus
    empty = {"now": False}
    dev.paper_empty = lambda: empty["now"]
    (found,) = usb.core.find(find_all=True, backend=backend)
    dev.kernel_driver_active = False  # as after the host detached usblp
    status = lambda: found.ctrl_transfer(0xA1, 1, 0, 0, 1)[0]  # noqa: E731
    assert status() & 0x20 == 0 and status() & 0x18 == 0x18  # selected, no error
    empty["now"] = True
    assert status() & 0x20
    with pytest.raises(usb.core.USBError, match="not supported"):
        found.ctrl_transfer(0xA1, 0x55, 0, 0, 1)


def test_list_command_prints_json_of_both_buses():
    proc = subprocess.run([sys.executable, "-m", "devices", "list", "--json"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    listing = json.loads(proc.stdout)
    assert set(listing) == {"serial", "usb"}
    assert all(p["url"].startswith("serial://") for p in listing["serial"])
    assert all(p["url"].startswith("usb://") for p in listing["usb"])
