"""A pyusb backend presenting the simulated printer as a USB printer-class device.

``usb.core.find(backend=SimUsbBackend([device]))`` finds it like a real printer: a device
descriptor with class 0 (class per interface), one configuration with one interface of class
7 (printer), subclass 1, protocol 2 (bidirectional), a bulk OUT endpoint 0x01 and a bulk IN
endpoint 0x81 of 512-byte packets, string descriptors (manufacturer, product, serial) and the
printer-class requests GET_DEVICE_ID and GET_PORT_STATUS. Bulk transfers are carried by a
:class:`~devices.transport.Transport` whose other end the simulated printer serves (in the
same process). Like ``usblp`` on Linux, a simulated kernel driver holds the interface until the
host detaches it, so the transport's detach/reattach path runs for real.

References
----------
USB Device Class Definition for Printing Devices, release 1.1 (2000), sections 4.2
(GET_DEVICE_ID, GET_PORT_STATUS, SOFT_RESET) and 5 (descriptors).
"""

from __future__ import annotations

import errno
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from types import SimpleNamespace

import usb.backend
import usb.core

from devices.messages import Condition
from devices.transport import Transport, TransportClosed, loopback_pair

from .printer import SimPrinter

__all__ = ["SimUsbDevice", "SimUsbBackend", "SimUsbPrinter", "SIM_VENDOR_ID", "SIM_PRODUCT_ID",
           "BULK_OUT", "BULK_IN", "PACKET_SIZE"]

#: pid.codes vendor id and its test product id: never a real product.
SIM_VENDOR_ID = 0x1209
SIM_PRODUCT_ID = 0x0001
BULK_OUT = 0x01
BULK_IN = 0x81
PACKET_SIZE = 512

_LIBUSB_ERROR_IO = -1
_LIBUSB_ERROR_NO_DEVICE = -4
_LIBUSB_ERROR_BUSY = -6
_LIBUSB_ERROR_TIMEOUT = -7
_LIBUSB_ERROR_PIPE = -9
_LANGID_EN_US = 0x0409


@dataclass(eq=False)
class SimUsbDevice:
    """One simulated USB printer on the simulated bus.

    Attributes
    ----------
    channel : Transport
        Host end of the byte channel whose other end the simulated printer serves.
    serial : str
        iSerialNumber string.
    device_id : str
        IEEE 1284 device id returned by GET_DEVICE_ID.
    vendor_id, product_id : int
        idVendor, idProduct.
    address : int
        Bus address (distinguishes several simulated printers).
    paper_empty : bool or callable
        Reported by GET_PORT_STATUS; a callable is asked at each request
        (``SimUsbPrinter`` passes one reading the printer's PAPER_OUT condition).
    """

    channel: Transport
    serial: str = "SIM0001"
    device_id: str = "MFG:printerd;MDL:Simulated appearance printer;CMD:PRINTERD;CLS:PRINTER;"
    vendor_id: int = SIM_VENDOR_ID
    product_id: int = SIM_PRODUCT_ID
    address: int = 1
    manufacturer: str = "printerd"
    product: str = "printerd simulated printer"
    paper_empty: bool | Callable[[], bool] = False
    plugged: bool = True
    kernel_driver_active: bool = True
    claimed: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def unplug(self) -> None:
        """Simulate pulling the cable: enumeration stops listing it and transfers fail."""
        self.plugged = False

    def plug(self, channel: Transport | None = None) -> None:
        """Plug it back in (with a fresh channel if given); the kernel driver binds again."""
        if channel is not None:
            self.channel = channel
        self.plugged = True
        self.kernel_driver_active = True
        self.claimed = False


@dataclass
class _Handle:
    device: SimUsbDevice
    configuration: int = 0


def _no_device(what: str) -> usb.core.USBError:
    return usb.core.USBError(f"{what}: No such device (it may have been disconnected)",
                             _LIBUSB_ERROR_NO_DEVICE, errno.ENODEV)


class SimUsbBackend(usb.backend.IBackend):
    """pyusb backend enumerating :class:`SimUsbDevice` objects.

    Parameters
    ----------
    devices : list of SimUsbDevice
        The simulated bus.
    """

    def __init__(self, devices: list[SimUsbDevice]) -> None:
        super().__init__()
        self.devices = devices

    # -- enumeration and descriptors -------------------------------------------------------

    def enumerate_devices(self):
        return [d for d in self.devices if d.plugged]

    def get_parent(self, dev):
        return None

    def get_device_descriptor(self, dev: SimUsbDevice):
        return SimpleNamespace(**dict(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0,
            bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=dev.vendor_id,
            idProduct=dev.product_id, bcdDevice=0x0100, iManufacturer=1, iProduct=2,
            iSerialNumber=3, bNumConfigurations=1, address=dev.address, bus=1,
            port_number=dev.address, port_numbers=(dev.address,), speed=3,  # high speed
        ))

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(f"configuration index {config}")
        return SimpleNamespace(**dict(
            bLength=9, bDescriptorType=2, wTotalLength=9 + 9 + 7 + 7, bNumInterfaces=1,
            bConfigurationValue=1, iConfiguration=0, bmAttributes=0xC0, bMaxPower=1,
            extra_descriptors=[],
        ))

    def get_interface_descriptor(self, dev, intf, alt, config):
        if config != 0 or intf != 0 or alt != 0:
            raise IndexError(f"interface {intf} alternate {alt}")
        return SimpleNamespace(**dict(
            bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0,
            bNumEndpoints=2, bInterfaceClass=7, bInterfaceSubClass=1, bInterfaceProtocol=2,
            iInterface=0, extra_descriptors=[],
        ))

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if config != 0 or intf != 0 or alt != 0 or ep not in (0, 1):
            raise IndexError(f"endpoint {ep}")
        return SimpleNamespace(**dict(
            bLength=7, bDescriptorType=5, bEndpointAddress=(BULK_OUT, BULK_IN)[ep],
            bmAttributes=0x02, wMaxPacketSize=PACKET_SIZE, bInterval=0, bRefresh=0,
            bSynchAddress=0, extra_descriptors=[],
        ))

    # -- handles, configuration, interfaces ------------------------------------------------

    def open_device(self, dev: SimUsbDevice) -> _Handle:
        if not dev.plugged:
            raise _no_device("open")
        return _Handle(dev)

    def close_device(self, dev_handle: _Handle) -> None:
        dev_handle.device.claimed = False

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        if config_value not in (0, 1):
            raise usb.core.USBError("Invalid configuration", _LIBUSB_ERROR_IO, errno.EINVAL)
        dev_handle.configuration = config_value

    def get_configuration(self, dev_handle: _Handle) -> int:
        return dev_handle.configuration

    def set_interface_altsetting(self, dev_handle, intf, altsetting) -> None:
        if intf != 0 or altsetting != 0:
            raise usb.core.USBError("Invalid alternate setting", _LIBUSB_ERROR_IO, errno.EINVAL)

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        dev = dev_handle.device
        if not dev.plugged:
            raise _no_device("claim")
        if dev.kernel_driver_active:
            raise usb.core.USBError("Resource busy (usblp holds the interface)",
                                    _LIBUSB_ERROR_BUSY, errno.EBUSY)
        dev.claimed = True

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        dev_handle.device.claimed = False

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        return dev_handle.device.kernel_driver_active

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        dev_handle.device.kernel_driver_active = False

    def attach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        if dev_handle.device.claimed:
            raise usb.core.USBError("Resource busy", _LIBUSB_ERROR_BUSY, errno.EBUSY)
        dev_handle.device.kernel_driver_active = True

    def clear_halt(self, dev_handle, ep) -> None:
        pass

    def reset_device(self, dev_handle) -> None:
        pass

    # -- transfers --------------------------------------------------------------------------

    def _check(self, dev_handle: _Handle, ep: int, expected: int) -> SimUsbDevice:
        dev = dev_handle.device
        if not dev.plugged:
            raise _no_device("transfer")
        if ep != expected:
            raise usb.core.USBError(f"endpoint {ep:#04x} is not a bulk endpoint of this device",
                                    _LIBUSB_ERROR_PIPE, errno.EPIPE)
        if not dev.claimed:
            raise usb.core.USBError("interface not claimed", _LIBUSB_ERROR_IO, errno.EIO)
        return dev

    def bulk_write(self, dev_handle: _Handle, ep: int, intf: int, data, timeout: int) -> int:
        dev = self._check(dev_handle, ep, BULK_OUT)
        try:
            dev.channel.write(bytes(data))
        except TransportClosed:
            raise _no_device("bulk write") from None
        return len(data)

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff, timeout: int) -> int:
        dev = self._check(dev_handle, ep, BULK_IN)
        size = len(buff) * buff.itemsize
        try:
            # libusb's timeout 0 means wait forever.
            data = dev.channel.read(size, None if timeout == 0 else timeout / 1000.0)
        except TransportClosed:
            raise _no_device("bulk read") from None
        if not dev.plugged:
            raise _no_device("bulk read")
        if not data:
            raise usb.core.USBTimeoutError("Operation timed out", _LIBUSB_ERROR_TIMEOUT, errno.ETIMEDOUT)
        memoryview(buff).cast("B")[: len(data)] = data
        return len(data)

    def ctrl_transfer(self, dev_handle: _Handle, bmRequestType, bRequest, wValue, wIndex,
                      data, timeout):
        dev = dev_handle.device
        if not dev.plugged:
            raise _no_device("control transfer")
        if bmRequestType == 0x80 and bRequest == 0x06:  # standard GET_DESCRIPTOR
            reply = self._descriptor(dev, wValue >> 8, wValue & 0xFF, wIndex)
        elif bmRequestType == 0xA1 and bRequest == 0x00:  # printer class GET_DEVICE_ID
            encoded = dev.device_id.encode("ascii")
            reply = (len(encoded) + 2).to_bytes(2, "big") + encoded
        elif bmRequestType == 0xA1 and bRequest == 0x01:  # GET_PORT_STATUS
            # bit 3 not error, bit 4 selected, bit 5 paper empty
            empty = dev.paper_empty() if callable(dev.paper_empty) else dev.paper_empty
            reply = bytes([0x18 | (0x20 if empty else 0)])
        elif bmRequestType == 0x21 and bRequest == 0x02:  # SOFT_RESET
            return 0
        else:
            raise usb.core.USBError("Pipe error (request not supported)", _LIBUSB_ERROR_PIPE, errno.EPIPE)
        n = min(len(reply), len(data) * data.itemsize)
        memoryview(data).cast("B")[:n] = reply[:n]
        return n

    @staticmethod
    def _descriptor(dev: SimUsbDevice, kind: int, index: int, langid: int) -> bytes:
        if kind != 3:  # pyusb reads device/config descriptors through the backend calls above
            raise usb.core.USBError("Pipe error (descriptor type)", _LIBUSB_ERROR_PIPE, errno.EPIPE)
        if index == 0:
            return bytes([4, 3]) + _LANGID_EN_US.to_bytes(2, "little")
        strings = {1: dev.manufacturer, 2: dev.product, 3: dev.serial}
        if index not in strings or langid != _LANGID_EN_US:
            raise usb.core.USBError("Pipe error (string index)", _LIBUSB_ERROR_PIPE, errno.EPIPE)
        encoded = strings[index].encode("utf-16-le")
        return bytes([2 + len(encoded), 3]) + encoded



class SimUsbPrinter:
    """A :class:`~sim.printer.SimPrinter` plugged into the simulated USB bus, served by a thread.

    ``usb.core.find(backend=sim.backend)`` and ``open_transport("usb://1209:0001",
    backend=sim.backend)`` reach it. A simulated cable pull unplugs the device (transfers fail
    with ENODEV, enumeration stops listing it) and plugs it back after ``replug_after``.

    Parameters
    ----------
    printer : SimPrinter
        The device model.
    replug_after : float
        Seconds the device stays unplugged after a simulated cable pull.
    """

    def __init__(self, printer: SimPrinter, replug_after: float = 0.3) -> None:
        self.printer = printer
        self.replug_after = replug_after
        host, self._device_end = loopback_pair(f"usb-{printer.config.serial}")
        ident = f"MFG:printerd;MDL:{printer.config.model};CMD:PRINTERD;CLS:PRINTER;SN:{printer.config.serial};"
        self.device = SimUsbDevice(channel=host, serial=printer.config.serial, device_id=ident,
                                   paper_empty=lambda: bool(printer.conditions & Condition.PAPER_OUT))
        self.backend = SimUsbBackend([self.device])
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The ``usb://`` URL naming this device."""
        d = self.device
        return f"usb://{d.vendor_id:04x}:{d.product_id:04x}?serial={d.serial}"

    def start(self) -> "SimUsbPrinter":
        """Start serving in a background thread."""
        self._thread = threading.Thread(target=self._run, name="sim-usb", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            outcome = self.printer.serve(self._device_end, self._stop)
            if outcome == "stopped":
                break
            self.device.unplug()
            self.device.channel.close()
            self._device_end.close()
            self._stop.wait(self.replug_after)
            host, self._device_end = loopback_pair(f"usb-{self.printer.config.serial}")
            self.device.plug(host)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving and unplug."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.device.unplug()
        self.device.channel.close()
        self._device_end.close()

    def __enter__(self) -> "SimUsbPrinter":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
