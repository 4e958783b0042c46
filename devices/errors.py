"""The exceptions of ``devices``: one root, :class:`DeviceError`, and a branch per layer.

::

    DeviceError
    ├── TransportError (also OSError)          a transport failed: cannot open, I/O error
    │   └── TransportClosed                    closed locally or by the peer going away
    ├── LinkFailed (also ConnectionError)      the link is dead: peer silent, reset, retries out
    │   └── NotConnected                       a device-side link has no host session
    └── PrinterError (also RuntimeError)       a job or request could not be done
        ├── DeviceProtocolError                the device broke the protocol
        ├── ConnectionLostError                the printer went away and did not come back
        ├── PrinterBusyError                   this Printer already runs a job / a request
        ├── JobRejectedError                   the device refused JOB_BEGIN (``code``)
        ├── JobLostError                       the device no longer knows the job
        └── JobFailedError                     the device ended the job (``code``, ``failed``)
            ├── JobAbortedError                ABORTED: a host (this one or another) aborted it
            ├── RibbonOutError                 RIBBON_OUT: a ribbon ran out mid-pass
            ├── JamError                       JAM: the media jammed
            └── (other codes: JobFailedError itself, e.g. PASS_CRC_MISMATCH)

Each branch keeps the builtin base it always had (``OSError``, ``ConnectionError``,
``RuntimeError``), through multiple inheritance, so code that caught those keeps working;
``except DeviceError`` catches everything the package raises on purpose. ``ValueError``
(bad arguments, a job that does not suit the printer) and ``TimeoutError`` (a deadline the
caller set) stay the builtins: they are not device conditions.

The printer-level classes are defined in :mod:`devices.driver`, next to the code that raises
them, and derive from :class:`PrinterError` here.
"""

from __future__ import annotations

__all__ = ["DeviceError", "TransportError", "TransportClosed", "LinkFailed", "NotConnected",
           "PrinterError"]


class DeviceError(Exception):
    """Root of every exception ``devices`` raises about a transport, link or printer."""


class TransportError(DeviceError, OSError):
    """A transport failed (cannot open, I/O error)."""


class TransportClosed(TransportError):
    """The transport was closed, locally or by the peer going away."""


class LinkFailed(DeviceError, ConnectionError):
    """The link is dead: peer silent, reset by the peer, retries exhausted or transport closed."""


class NotConnected(LinkFailed):
    """A device-side link has no session with a host (nothing can be sent)."""


class PrinterError(DeviceError, RuntimeError):
    """A job or request could not be done; the message says why."""
