"""Find printers the host can reach: serial ports and USB printer-class devices.

Each entry carries the transport URL that :func:`devices.transport.open_transport` opens, so
``python -m devices list`` output can be pasted into ``--port``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from serial.tools import list_ports

from .transport import TransportClosed

if TYPE_CHECKING:
    import usb.core

__all__ = ["SerialPortInfo", "UsbPrinterInfo", "list_serial_ports", "list_usb_printers"]


@dataclass(frozen=True)
class SerialPortInfo:
    """A serial port (native UART, USB CDC-ACM or USB-serial adapter)."""

    url: str
    device: str
    description: str
    hwid: str
    vendor_id: int | None = None
    product_id: int | None = None
    serial: str | None = None


@dataclass(frozen=True)
class UsbPrinterInfo:
    """A USB printer-class device.

    ``device_id`` is its IEEE 1284 id string, or ``None`` when it could not be read (often no
    permission on the device node); ``note`` then says why.
    """

    url: str
    vendor_id: int
    product_id: int
    bus: int | None
    address: int | None
    serial: str | None
    manufacturer: str | None
    product: str | None
    device_id: str | None
    note: str = ""

    @property
    def model(self) -> str | None:
        """``MDL`` field of the 1284 id."""
        from .usb_port import parse_device_id

        return parse_device_id(self.device_id).get("MDL") if self.device_id else None


def list_serial_ports() -> list[SerialPortInfo]:
    """Serial ports as pyserial's ``list_ports`` sees them, sorted by device path."""
    ports = []
    for p in sorted(list_ports.comports(), key=lambda p: p.device):
        ports.append(SerialPortInfo(
            url=f"serial://{p.device}", device=p.device, description=p.description or "",
            hwid=p.hwid or "", vendor_id=p.vid, product_id=p.pid, serial=p.serial_number,
        ))
    return ports


def _string(dev: usb.core.Device, attribute: str) -> str | None:
    import usb.core

    try:
        return getattr(dev, attribute)
    except (usb.core.USBError, ValueError, NotImplementedError):
        return None


def _sysfs_device_id(dev: usb.core.Device, interface: int) -> str | None:
    """The id ``usblp`` publishes in sysfs, for an interface the kernel driver holds."""
    ports = getattr(dev, "port_numbers", None)
    if not ports or dev.bus is None:
        return None
    node = Path("/sys/bus/usb/devices") / f"{dev.bus}-{'.'.join(map(str, ports))}:1.{interface}"
    for candidate in node.glob("usbmisc/lp*/device/ieee1284_id"):
        try:
            return candidate.read_text().strip() or None
        except OSError:
            return None
    return None


def _read_device_id(dev: usb.core.Device, detach: bool) -> tuple[str | None, str]:
    import usb.core
    import usb.util

    from .usb_port import get_device_id, printer_interface

    intf = printer_interface(dev)
    number = intf.bInterfaceNumber
    try:
        held = bool(dev.is_kernel_driver_active(number))
    except (NotImplementedError, usb.core.USBError):
        held = False
    if held and not detach:
        text = _sysfs_device_id(dev, number)
        if text is not None:
            return text, ""
        return None, "held by a kernel driver (usblp); list with --detach to ask the printer"
    if held:
        dev.detach_kernel_driver(number)
    try:
        return get_device_id(dev, number, intf.bAlternateSetting), ""
    finally:
        usb.util.dispose_resources(dev)  # releases the interface GET_DEVICE_ID claimed
        if held:
            dev.attach_kernel_driver(number)


def list_usb_printers(backend: object = None, detach: bool = False) -> list[UsbPrinterInfo]:
    """USB printers (class 7 on the device or an interface) with their 1284 device ids.

    Parameters
    ----------
    backend : usb.backend.IBackend, optional
        pyusb backend; libusb by default. With no backend at all the list is empty.
    detach : bool
        When a kernel driver (``usblp``) holds the printer interface and sysfs does not
        publish its id, detach the driver for the GET_DEVICE_ID request and reattach it.
        Off by default: detaching would break a job the system is printing through it.

    pyusb is optional: without it the list is empty too.
    """
    try:
        import usb.core
        import usb.util

        from .usb_port import find_printers
    except ImportError:
        return []
    try:
        devices = find_printers(backend=backend)
    except TransportClosed:
        return []  # no libusb on this host: no USB printers to list
    found = []
    for dev in devices:
        serial = _string(dev, "serial_number")
        device_id, note = None, ""
        try:
            device_id, note = _read_device_id(dev, detach)
        except (usb.core.USBError, TransportClosed, ValueError, NotImplementedError) as exc:
            note = f"device id unreadable: {exc}"
        url = f"usb://{dev.idVendor:04x}:{dev.idProduct:04x}" + (f"?serial={serial}" if serial else "")
        found.append(UsbPrinterInfo(
            url=url, vendor_id=dev.idVendor, product_id=dev.idProduct, bus=dev.bus,
            address=dev.address, serial=serial, manufacturer=_string(dev, "manufacturer"),
            product=_string(dev, "product"), device_id=device_id, note=note,
        ))
        usb.util.dispose_resources(dev)
    return found
