"""USB transport: a USB printer-class (class 7) interface through pyusb.

URL forms accepted by :func:`open_usb`:

``usb://``
    the first USB printer found;
``usb://VID:PID``
    hexadecimal vendor and product id, e.g. ``usb://1d50:6150``;
``usb://VID:PID?serial=ABC123&interface=0``
    pick one of several identical printers by serial number, or a given interface.

The printer class (USB Device Class Definition for Printing Devices 1.1) gives the interface a
bulk OUT endpoint (host to printer) and, for the bidirectional protocol 2, a bulk IN endpoint;
the class request GET_DEVICE_ID returns the IEEE 1284 device id string (``MFG:...;MDL:...;``).
On Linux the ``usblp`` kernel driver usually holds the interface: it is detached on open and
reattached on close, so the system's own printing keeps working afterwards.
"""

from __future__ import annotations

import errno
from dataclasses import dataclass
from urllib.parse import parse_qsl, urlsplit

import usb.core
import usb.util

from .transport import TRANSPORTS, Transport, TransportClosed

__all__ = [
    "PRINTER_CLASS", "UsbTarget", "UsbTransport", "open_usb", "parse_usb_url", "is_printer",
    "get_device_id", "parse_device_id", "find_printers", "printer_interface",
]

#: USB printer class code (bInterfaceClass / bDeviceClass).
PRINTER_CLASS = 7
#: Printer-class request GET_DEVICE_ID (class, interface recipient, device to host).
GET_DEVICE_ID = 0
_GET_DEVICE_ID_REQUEST_TYPE = 0xA1

# libusb reports an unplugged device as NO_DEVICE (-4) or IO (-1) and errno ENODEV/EIO.
_GONE_ERRNOS = {errno.ENODEV, errno.EIO, errno.ENOENT, errno.ESHUTDOWN, errno.EPIPE}
_LIBUSB_ERROR_NOT_SUPPORTED = -12


@dataclass(frozen=True)
class UsbTarget:
    """Which printer a ``usb://`` URL names (``None`` fields match anything)."""

    vendor_id: int | None = None
    product_id: int | None = None
    serial: str | None = None
    interface: int | None = None


def parse_usb_url(url: str) -> UsbTarget:
    """Parse ``usb://[VID:PID][?serial=...&interface=N]``; ``ValueError`` naming the bad part."""
    parts = urlsplit(url)
    if parts.scheme.lower() != "usb":
        raise ValueError(f"not a usb URL: {url!r}")
    ident = (parts.netloc + parts.path).strip("/")
    vendor = product = None
    if ident:
        vid, sep, pid = ident.partition(":")
        if not sep:
            raise ValueError(f"usb URL {url!r}: expected VID:PID in hexadecimal, got {ident!r}")
        try:
            vendor, product = int(vid, 16), int(pid, 16)
        except ValueError:
            raise ValueError(f"usb URL {url!r}: VID:PID {ident!r} is not hexadecimal") from None
        if not (0 <= vendor <= 0xFFFF and 0 <= product <= 0xFFFF):
            raise ValueError(f"usb URL {url!r}: VID:PID {ident!r} out of range 0000-ffff")
    query = dict(parse_qsl(parts.query, keep_blank_values=True))
    unknown = sorted(set(query) - {"serial", "interface"})
    if unknown:
        raise ValueError(f"usb URL {url!r}: unknown option {unknown[0]!r}; known: interface, serial")
    interface = None
    if "interface" in query:
        try:
            interface = int(query["interface"])
        except ValueError:
            raise ValueError(f"usb URL {url!r}: interface={query['interface']!r} is not an integer") from None
    return UsbTarget(vendor, product, query.get("serial") or None, interface)


def is_printer(dev: usb.core.Device) -> bool:
    """Whether ``dev`` is a printer: class 7 on the device or on one of its interfaces."""
    if dev.bDeviceClass == PRINTER_CLASS:
        return True
    for cfg in dev:
        if usb.util.find_descriptor(cfg, bInterfaceClass=PRINTER_CLASS) is not None:
            return True
    return False


def _serial_number(dev: usb.core.Device) -> str | None:
    try:
        return dev.serial_number
    except (usb.core.USBError, ValueError, NotImplementedError):
        # No permission to read strings, or the device has none.
        return None


def find_printers(target: UsbTarget = UsbTarget(), backend: object = None) -> list[usb.core.Device]:
    """All USB printers matching ``target``, through ``backend`` (pyusb's default if None)."""
    match: dict[str, int] = {}
    if target.vendor_id is not None:
        match["idVendor"] = target.vendor_id
    if target.product_id is not None:
        match["idProduct"] = target.product_id

    def wanted(dev: usb.core.Device) -> bool:
        if not is_printer(dev):
            return False
        return target.serial is None or _serial_number(dev) == target.serial

    try:
        return list(usb.core.find(find_all=True, backend=backend, custom_match=wanted, **match))
    except usb.core.NoBackendError as exc:
        raise TransportClosed(f"no USB backend (libusb) available: {exc}") from exc


def printer_interface(dev: usb.core.Device, number: int | None = None) -> usb.core.Interface:
    """The printer-class interface of the active (or first) configuration.

    Prefers the bidirectional protocol (2) or IEEE 1284.4 (3) alternate setting, since the
    unidirectional protocol 1 has no IN endpoint for acknowledgements and status.
    """
    try:
        cfg = dev.get_active_configuration()
    except usb.core.USBError:
        cfg = dev[0]
    candidates = [i for i in cfg if i.bInterfaceClass == PRINTER_CLASS
                  and (number is None or i.bInterfaceNumber == number)]
    if not candidates:
        where = "" if number is None else f" number {number}"
        raise TransportClosed(f"USB device {dev.idVendor:04x}:{dev.idProduct:04x} has no printer interface{where}")
    candidates.sort(key=lambda i: (i.bInterfaceProtocol not in (2, 3), i.bAlternateSetting))
    return candidates[0]


def get_device_id(dev: usb.core.Device, interface: int = 0, alternate: int = 0,
                  config_index: int = 0, timeout_ms: int = 1000) -> str:
    """The IEEE 1284 device id by the printer-class GET_DEVICE_ID request.

    The reply is a two-byte big-endian length (counting itself) followed by the id string.
    """
    reply = bytes(dev.ctrl_transfer(_GET_DEVICE_ID_REQUEST_TYPE, GET_DEVICE_ID, config_index,
                                    (interface << 8) | alternate, 1023, timeout_ms))
    if len(reply) < 2:
        raise ValueError(f"GET_DEVICE_ID reply of {len(reply)} bytes: shorter than its length field")
    length = int.from_bytes(reply[:2], "big")
    if length < 2 or length > len(reply):
        # Some printers send the length little-endian; accept that before giving up.
        length = int.from_bytes(reply[:2], "little")
        if length < 2 or length > len(reply):
            raise ValueError(f"GET_DEVICE_ID length field {reply[:2].hex()} disagrees with "
                             f"the {len(reply)}-byte reply")
    return reply[2:length].decode("ascii", errors="replace")


def parse_device_id(text: str) -> dict[str, str]:
    """Split an IEEE 1284 device id ``KEY:value;KEY:value;`` into a dict.

    Long keys are aliased to the usual short ones (``MANUFACTURER`` -> ``MFG``,
    ``MODEL`` -> ``MDL``, ``COMMAND SET`` -> ``CMD``).
    """
    aliases = {"MANUFACTURER": "MFG", "MODEL": "MDL", "COMMAND SET": "CMD", "DESCRIPTION": "DES"}
    fields: dict[str, str] = {}
    for item in text.split(";"):
        key, sep, value = item.partition(":")
        key = key.strip().upper()
        if sep and key:
            fields[aliases.get(key, key)] = value.strip()
    return fields


def _is_gone(exc: usb.core.USBError) -> bool:
    return exc.errno in _GONE_ERRNOS or exc.backend_error_code in (-1, -4)


class UsbTransport(Transport):
    """A :class:`~devices.transport.Transport` over the bulk endpoints of a printer interface.

    Use :func:`open_usb`; the transport owns the claimed interface, releases it and reattaches
    a kernel driver it detached when closed.
    """

    def __init__(self, dev: usb.core.Device, interface: usb.core.Interface,
                 ep_out: usb.core.Endpoint, ep_in: usb.core.Endpoint, url: str,
                 detached_kernel_driver: bool, write_timeout: float = 5.0) -> None:
        self._dev = dev
        self._interface = interface
        self._ep_out = ep_out
        self._ep_in = ep_in
        self._url = url
        self._detached = detached_kernel_driver
        self._write_timeout_ms = max(1, int(write_timeout * 1000))
        self._packet = max(64, int(ep_in.wMaxPacketSize))
        self._pending = b""
        self._closed = False

    @property
    def url(self) -> str:
        """The URL this transport was opened from."""
        return self._url

    @property
    def device(self) -> usb.core.Device:
        """The pyusb device."""
        return self._dev

    def device_id(self) -> str:
        """The printer's IEEE 1284 device id string."""
        try:
            return get_device_id(self._dev, self._interface.bInterfaceNumber,
                                 self._interface.bAlternateSetting)
        except usb.core.USBError as exc:
            raise TransportClosed(f"{self._url}: GET_DEVICE_ID failed: {exc}") from exc

    def write(self, data: bytes) -> None:
        """Write all of ``data`` to the bulk OUT endpoint."""
        if self._closed:
            raise TransportClosed(f"{self._url}: closed")
        view = memoryview(data)
        while view:
            try:
                sent = self._ep_out.write(view, self._write_timeout_ms)
            except usb.core.USBTimeoutError as exc:
                raise TransportClosed(f"{self._url}: printer accepted no data for "
                                      f"{self._write_timeout_ms} ms") from exc
            except usb.core.USBError as exc:
                raise TransportClosed(f"{self._url}: write failed: {exc}") from exc
            view = view[sent:]

    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        """Up to ``max_bytes`` bytes from the bulk IN endpoint; ``b""`` on timeout."""
        if self._closed:
            raise TransportClosed(f"{self._url}: closed")
        if not self._pending:
            # A bulk read must ask for whole packets, or a full packet from the device
            # overflows the buffer; keep what the caller did not ask for.
            size = max(self._packet, -(-max_bytes // self._packet) * self._packet)
            timeout_ms = 0 if timeout is None else max(1, int(round(timeout * 1000)))
            try:
                self._pending = bytes(self._ep_in.read(size, timeout_ms))
            except usb.core.USBTimeoutError:
                return b""
            except usb.core.USBError as exc:
                if exc.errno == errno.ETIMEDOUT or exc.backend_error_code == -7:
                    return b""
                raise TransportClosed(f"{self._url}: read failed: {exc}") from exc
        data, self._pending = self._pending[:max_bytes], self._pending[max_bytes:]
        return data

    def close(self) -> None:
        """Release the interface and give it back to the kernel driver (idempotent)."""
        if self._closed:
            return
        self._closed = True
        number = self._interface.bInterfaceNumber
        try:
            usb.util.release_interface(self._dev, number)
        except (usb.core.USBError, NotImplementedError):
            pass
        if self._detached:
            try:
                self._dev.attach_kernel_driver(number)
            except (usb.core.USBError, NotImplementedError):
                pass
        try:
            usb.util.dispose_resources(self._dev)
        except usb.core.USBError:
            pass


def open_usb(url: str, backend: object = None, write_timeout: float = 5.0) -> UsbTransport:
    """Open the USB printer that ``url`` names.

    Parameters
    ----------
    url : str
        See the module docstring.
    backend : usb.backend.IBackend, optional
        pyusb backend (libusb by default; the simulator's ``SimUsbBackend`` in tests).
    write_timeout : float
        Seconds a bulk OUT transfer may wait for the printer before the link is declared dead.

    Raises
    ------
    ValueError
        A malformed URL.
    TransportClosed
        No matching printer, several without a serial to choose, or it cannot be claimed.
    """
    target = parse_usb_url(url)
    found = find_printers(target, backend)
    if not found:
        raise TransportClosed(f"no USB printer matches {url!r}")
    if len(found) > 1 and target.serial is None:
        serials = ", ".join(str(_serial_number(d)) for d in found)
        raise TransportClosed(f"{len(found)} USB printers match {url!r} (serials {serials}); "
                              f"add ?serial=... to choose one")
    dev = found[0]
    try:
        try:
            dev.get_active_configuration()
        except usb.core.USBError:
            dev.set_configuration()
        intf = printer_interface(dev, target.interface)
        number = intf.bInterfaceNumber
        detached = False
        try:
            if dev.is_kernel_driver_active(number):
                dev.detach_kernel_driver(number)
                detached = True
        except NotImplementedError:
            pass  # backends without the notion (the openusb backend)
        except usb.core.USBError as exc:
            # libusb on macOS and Windows reports LIBUSB_ERROR_NOT_SUPPORTED (-12): no
            # kernel driver to detach there.
            if exc.backend_error_code != _LIBUSB_ERROR_NOT_SUPPORTED and exc.errno != errno.ENOSYS:
                raise
        usb.util.claim_interface(dev, number)
        if intf.bAlternateSetting != 0:
            intf.set_altsetting()
    except usb.core.USBError as exc:
        raise TransportClosed(f"cannot claim USB printer {url!r}: {exc}") from exc

    def endpoint(direction: int) -> usb.core.Endpoint | None:
        return usb.util.find_descriptor(
            intf, custom_match=lambda e: usb.util.endpoint_direction(e.bEndpointAddress) == direction
            and usb.util.endpoint_type(e.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK)

    ep_out, ep_in = endpoint(usb.util.ENDPOINT_OUT), endpoint(usb.util.ENDPOINT_IN)
    if ep_out is None or ep_in is None:
        usb.util.release_interface(dev, number)
        missing = "OUT" if ep_out is None else "IN"
        raise TransportClosed(f"USB printer {url!r} interface {number} has no bulk {missing} "
                              f"endpoint (a unidirectional printer cannot acknowledge frames)")
    return UsbTransport(dev, intf, ep_out, ep_in, url, detached, write_timeout)


TRANSPORTS["usb"] = open_usb
