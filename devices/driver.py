"""The printer driver: connect, identify, stream a job pass by pass and band by band.

:meth:`Printer.print_job` returns only when the device has confirmed the whole job with a
``JOB_DONE`` whose totals (passes, rows, bytes, CRC-32) equal what was sent; every other
ending raises. It follows ``docs/protocol.md`` section 4 for the hard cases:

- **paper out and other pausing conditions**: the device pauses (``STATUS_EVENT``); the
  driver keeps the job, reports the pause, and sends ``RESUME`` when the condition has
  cleared (by default), when ``on_pause`` says so, or when :meth:`Printer.resume` is called;
- **conditions that end the job** (ribbon out, jam) and device errors: :class:`JobFailedError`
  naming the condition, the pass and the row;
- **disconnect mid-job**: the driver reopens the transport, reconnects, asks ``JOB_QUERY``
  and resumes from the first pass the device has not verified, at the row it has; a job the
  device lost fails cleanly (:class:`JobLostError`), never silently short;
- **protocol violations** by the device: :class:`DeviceProtocolError`;
- **a host that gives up** (timeout, Ctrl-C, any exception out of :meth:`Printer.print_job`
  while the printer is still reachable) aborts the job on the device, so the printer is not
  left busy with it; a job left behind anyway (the printer was unreachable, or
  ``abort_on_give_up=False``) is seen by a later session with :meth:`Printer.current_job`
  and dropped with :meth:`Printer.abort_job` (``python -m devices abort``).

Threading rules (``docs/devices.md``, "Threads"): a :class:`Printer` is used by one thread at
a time; :meth:`Printer.resume` and :meth:`Printer.abort` may be called from any thread while
:meth:`Printer.print_job` runs; any other call from a second thread while a job or request
runs raises :class:`PrinterBusyError` instead of interleaving with it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import secrets
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
import numpy as np
import OpenImageIO as oiio

from halftone.folder import (GrowingReader, SeparationFolder, SeparationFolderError, read_job,
                             read_separations)

from . import interrupts, packbits
from .errors import DeviceError, LinkFailed, PrinterError, TransportError
from .link import Link
from .messages import (
    PROTOCOL_VERSION, Band, Compression, Condition, DeviceState, ErrorCode, ErrorReply, Identify,
    IdentifyReply, JobBegin, JobDone, JobEnd, JobFailed, JobQuery, JobState, JobStateReply,
    Message, PassBegin, PassEnd, ProtocolError, Resume, StatusEvent, StatusQuery, StatusReply,
    Abort,
)
from .transport import Transport, open_transport
from .sizing import BAND_HEADER_SIZE, BandSizer, LossRateEstimator  # BandSizer, BAND_HEADER_SIZE re-exported

__all__ = [
    "DeviceError", "PrinterError", "DeviceProtocolError", "JobRejectedError", "JobFailedError",
    "JobAbortedError", "RibbonOutError", "JamError", "JobLostError", "ConnectionLostError",
    "PrinterBusyError", "Progress", "JobResult", "PackedJob", "pack_job", "GrowingJob", "Printer", "BandSizer",
    "BAND_HEADER_SIZE", "ABORT_WAIT",
]

log = logging.getLogger("devices.driver")

_STOPPING = Condition.PAPER_OUT | Condition.RIBBON_OUT | Condition.JAM | Condition.COVER_OPEN
# The driver's waits. None of them bounds an outcome (the caller's timeouts and the link's
# dead-peer detection do); they only say how often a waiting loop looks up from its wait.
#: Seconds one ``Link.send`` may wait for window space before device events are handled.
_SEND_SLICE = 0.2
#: Seconds between looks at device events while the frames in flight are at the band
#: sizer's limit (the wait itself ends at the acknowledgement that makes room).
_WINDOW_SLICE = 0.002
#: Seconds per wait for a device message while waiting for a reply or for JOB_DONE.
_EVENT_SLICE = 0.1
#: Pause between attempts to reach a printer again after a disconnect.
_RECONNECT_PAUSE = 0.2
#: Seconds the link handshake may take beyond ``reply_timeout`` when opening a session.
_HANDSHAKE_GRACE = 5.0
#: Seconds a host that gives up on a job waits for the device to confirm its ``ABORT``.
ABORT_WAIT = 5.0
#: Seconds per wait for the next rows of a growing folder (the link is serviced meanwhile).
_ROWS_SLICE = 0.01


class DeviceProtocolError(PrinterError):
    """The device broke the protocol (unexpected or malformed message, wrong totals)."""


class JobRejectedError(PrinterError):
    """The device refused ``JOB_BEGIN`` (``code`` says why: BUSY, UNKNOWN_INK, ...)."""

    def __init__(self, code: ErrorCode, detail: str) -> None:
        self.code = code
        super().__init__(f"printer refused the job: {code.name}: {detail}")


class JobFailedError(PrinterError):
    """The device ended the job with ``JOB_FAILED`` (``failed`` is the message).

    ``JobFailedError(failed)`` returns the subclass for the code where there is one
    (:class:`JobAbortedError`, :class:`RibbonOutError`, :class:`JamError`), so a caller can
    catch the condition by type; ``code`` carries it for every other one.
    """

    def __new__(cls, failed: JobFailed, *args: object) -> "JobFailedError":
        if cls is JobFailedError:
            cls = _FAILED_BY_CODE.get(failed.error, JobFailedError)
        return super().__new__(cls, failed, *args)

    def __init__(self, failed: JobFailed) -> None:
        self.failed = failed
        self.code = failed.error
        super().__init__(
            f"job {failed.job_id} failed: {failed.error.name} at pass {failed.pass_index} row "
            f"{failed.row} ({failed.pass_count} passes, {failed.rows} rows received)"
            + (f": {failed.detail}" if failed.detail else ""))


class JobAbortedError(JobFailedError):
    """``JOB_FAILED`` code ``ABORTED``: this host (:meth:`Printer.abort`) or another aborted it."""


class RibbonOutError(JobFailedError):
    """``JOB_FAILED`` code ``RIBBON_OUT``: a ribbon ran out during a pass."""


class JamError(JobFailedError):
    """``JOB_FAILED`` code ``JAM``: the media jammed."""


_FAILED_BY_CODE = {ErrorCode.ABORTED: JobAbortedError, ErrorCode.RIBBON_OUT: RibbonOutError,
                   ErrorCode.JAM: JamError}


class JobLostError(PrinterError):
    """The device no longer knows the job (it restarted); nothing of it may be assumed printed."""


class ConnectionLostError(PrinterError):
    """The printer went away and could not be reached again in time."""


class PrinterBusyError(PrinterError):
    """This :class:`Printer` is already running a job or a request in another thread.

    One :meth:`Printer.print_job` at a time, and no other request beside it (the replies
    would be taken by the wrong caller); read :attr:`Printer.last_status` or the progress
    events instead. Not to be confused with the device's ``BUSY`` (:class:`JobRejectedError`).
    """


@dataclass(frozen=True)
class Progress:
    """One progress report of :meth:`Printer.print_job`.

    Attributes
    ----------
    event : str
        ``"begin"``, ``"pass"`` (a pass starts), ``"band"``, ``"pass_end"``, ``"status"``,
        ``"paused"``, ``"resumed"``, ``"reconnecting"``, ``"reconnected"``, ``"waiting"``
        (all sent, waiting for the device to finish printing), ``"done"``.
    job_id, pass_index, pass_count : int
        Where the job stands.
    ink : str
        Ink of the pass.
    rows_sent, height : int
        Rows of this pass sent so far, of ``height``.
    bytes_sent, bytes_total : int
        Uncompressed row bytes sent over all passes, of the job's total.
    wire_bytes : int
        Band data bytes actually sent (after PackBits).
    status : StatusReply or StatusEvent, optional
        The device status behind ``status``/``paused``/``resumed`` events.
    message : str
        Human-readable summary.
    """

    event: str
    job_id: int
    pass_index: int
    pass_count: int
    ink: str
    rows_sent: int
    height: int
    bytes_sent: int
    bytes_total: int
    wire_bytes: int
    status: Message | None = None
    message: str = ""

    @property
    def fraction(self) -> float:
        """Share of the job's bytes sent, 0..1."""
        return self.bytes_sent / self.bytes_total if self.bytes_total else 1.0


@dataclass(frozen=True)
class JobResult:
    """A job the device confirmed.

    Attributes
    ----------
    job_id, pass_count, rows, byte_count, crc32
        The device's ``JOB_DONE`` totals (equal to what was sent).
    wire_bytes : int
        Band data bytes sent (after PackBits), including resends after reconnects.
    seconds : float
        Wall time from ``JOB_BEGIN`` to ``JOB_DONE``.
    reconnects, pauses : int
        Disconnects survived and pauses resumed.
    ink_levels : dict
        Ink -> ribbon level in percent after the job (255: unknown).
    """

    job_id: int
    pass_count: int
    rows: int
    byte_count: int
    crc32: int
    wire_bytes: int
    seconds: float
    reconnects: int
    pauses: int
    ink_levels: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class PackedJob:
    """A job's planes packed as the wire wants them (MSB first, rows padded to bytes).

    Attributes
    ----------
    inks : tuple of str
        Passes in print order.
    rows : list of ndarray
        Per pass, uint8 (height, stride).
    width, height : int
    dpi : (int, int)
    pass_crcs : tuple of int
        CRC-32 of each pass's packed rows.
    job_crc : int
        CRC-32 of all passes' packed rows concatenated in pass order.
    """

    inks: tuple[str, ...]
    rows: list[np.ndarray]
    width: int
    height: int
    dpi: tuple[int, int]
    pass_crcs: tuple[int, ...]
    job_crc: int

    @property
    def stride(self) -> int:
        return (self.width + 7) // 8

    @property
    def byte_count(self) -> int:
        return self.stride * self.height * len(self.inks)

    def rows_ready(self) -> int:
        """Rows of every pass there to send: all of them."""
        return self.height


class GrowingJob:
    """A job sent from a growing separation folder while it is written.

    The interface :meth:`Printer.print_job` uses of a :class:`PackedJob`, read from a
    :class:`halftone.folder.GrowingReader`: :meth:`rows_ready` picks up the bands that have
    appeared, and the driver waits (servicing the link) for rows not there yet. The CRCs
    are computed once all rows are there (the driver needs them at the end of the first
    pass at the earliest, when every row of every ink is there: bands carry all inks).

    Parameters
    ----------
    folder : path
        A growing folder (its ``growing.json`` written).
    check : callable, optional
        Called each time the driver waits for rows; an exception it raises ends
        :meth:`Printer.print_job` like any other (the caller's way to stop waiting for a
        writer that will not finish).

    Raises
    ------
    SeparationFolderError
        No header or a bad one.
    ValueError
        A dpi that is not whole dots per inch.
    """

    def __init__(self, folder: "str | os.PathLike", check: Callable[[], object] | None = None) -> None:
        self.reader = GrowingReader(folder)
        dpi = self.reader.dpi
        if any(d != int(d) or not 0 < d < 65536 for d in dpi):
            raise ValueError(f"separation folder dpi {dpi}: the protocol needs whole numbers 1..65535")
        self.inks = self.reader.print_order
        self.width, self.height = self.reader.width, self.reader.height
        self.dpi = (int(dpi[0]), int(dpi[1]))
        self.rows = [self.reader.packed(i) for i in range(len(self.inks))]
        self.check = check
        self._crcs: tuple[int, ...] | None = None

    stride = PackedJob.stride
    byte_count = PackedJob.byte_count

    def rows_ready(self) -> int:
        """Rows of every pass there to send (reads the bands that have appeared)."""
        return self.reader.poll()

    def waiting(self) -> None:
        """The driver waits for rows: the caller's ``check`` may end the job."""
        if self.check is not None:
            self.check()

    def _all_crcs(self) -> tuple[int, ...]:
        if self._crcs is None:
            if self.rows_ready() < self.height:
                raise RuntimeError("growing job: CRCs asked for before every row is there")
            self._crcs = tuple(zlib.crc32(r) for r in self.rows)
        return self._crcs

    @property
    def pass_crcs(self) -> tuple[int, ...]:
        return self._all_crcs()

    @property
    def job_crc(self) -> int:
        crc = 0
        for r in self.rows:
            crc = zlib.crc32(r, crc)
        self._all_crcs()
        return crc


def pack_job(job: "SeparationFolder | str | os.PathLike") -> PackedJob:
    """Pack a separation folder (or a path to one) for sending.

    Raises
    ------
    ValueError
        If the dpi is not integral (the protocol carries whole dots per inch).
    """
    if not hasattr(job, "planes"):
        _check_one_bit(job)
        job = read_separations(job)
    dpi = tuple(float(d) for d in job.dpi)
    if any(d != int(d) or not 0 < d < 65536 for d in dpi):
        raise ValueError(f"separation folder dpi {job.dpi}: the protocol needs whole numbers 1..65535")
    inks = tuple(job.print_order)
    rows = [np.packbits(np.asarray(job.planes[ink], dtype=bool), axis=1) for ink in inks]
    crcs = tuple(zlib.crc32(r) for r in rows)
    job_crc = 0
    for r in rows:
        job_crc = zlib.crc32(r, job_crc)
    return PackedJob(inks, rows, job.width, job.height, (int(dpi[0]), int(dpi[1])), crcs, job_crc)


def _check_one_bit(folder: "str | os.PathLike") -> None:
    """Refuse a folder whose planes are not 1-bit images (the format's rule).

    The reader thresholds what it is given, so an 8-bit contone TIFF would print as a
    thresholded picture with exit 0; the separations must be halftoned already.
    """
    job = read_job(folder)
    for name in job.print_order:
        path = job.files[name]
        inp = oiio.ImageInput.open(str(path))
        if inp is None:
            continue  # missing or unreadable: read_separations names the problem
        try:
            bits = inp.spec().get_int_attribute("oiio:BitsPerSample", 0)
        finally:
            inp.close()
        if bits != 1:
            raise SeparationFolderError(f"{path}: {bits} bits per sample; separation planes must be "
                                        "1-bit (halftoned) TIFFs")


_warm = False


def _warm_kernels() -> None:
    """Load the PackBits kernel (numba's cache) once, before a job: not at its first band."""
    global _warm
    if not _warm:
        packbits.encode(bytes(64))
        _warm = True


class _Lost(Exception):
    """The link died mid-job (internal: triggers reconnection)."""


@dataclass
class _JobRun:
    """Mutable state of one print_job call."""

    packed: PackedJob
    job_id: int
    progress: Callable[[Progress], None] | None
    on_pause: Callable[[Message], bool] | None
    pass_index: int = 0
    rows_sent: int = 0
    bytes_sent: int = 0
    wire_bytes: int = 0
    paused: bool = False
    pauses: int = 0
    reconnects: int = 0
    failed: JobFailed | None = None
    done: JobDone | None = None
    lost: str | None = None
    begun: bool = False  # JOB_BEGIN sent: the device may hold the job from here on


class Printer:
    """A connected printer.

    Use :meth:`connect`. Thread-safety: one thread at a time makes requests (every method
    but :meth:`resume`, :meth:`abort` and :meth:`close`); a second thread calling one while a
    job or request runs gets :class:`PrinterBusyError`. :meth:`resume` and :meth:`abort` may be
    called from any thread (e.g. a UI) while :meth:`print_job` runs.

    Parameters
    ----------
    url : str
        Transport URL (``serial:///dev/ttyUSB0?baud=921600``, ``usb://1209:0001``, ...).
    transport_options : mapping
        Extra keyword arguments for :func:`devices.transport.open_transport`.
    link_options : mapping
        Extra keyword arguments for :class:`devices.link.Link`.
    reconnect_timeout : float
        Seconds to keep trying to reach the printer again after a disconnect.
    reply_timeout : float
        Seconds to wait for the answer to a request.
    connect_timeout : float, optional
        Seconds to keep sending CONNECTs to a printer that does not answer before giving up
        (default: the link's ``connect_attempts`` times ``connect_interval``, 2 s).
    transport_factory : callable, optional
        ``f(url) -> Transport`` used for every (re)connection instead of
        :func:`devices.transport.open_transport` with ``transport_options`` (an in-process
        device, a transport wrapped with faults), so no global registry need be patched.

    Attributes
    ----------
    identity : IdentifyReply
        The printer's last ``IDENTIFY`` answer.
    last_status : StatusReply or StatusEvent
        The latest status seen (replies and events), readable from any thread.
    left_behind : int or None
        Id of a job the last :meth:`print_job` gave up on without the device confirming its
        abort (the printer was unreachable, or ``abort_on_give_up=False``): it may still be
        on the printer, see :meth:`current_job` and :meth:`abort_job`. None otherwise.
    stale_events : int
        ``JOB_DONE``/``JOB_FAILED``/``ERROR`` messages about another job than the running
        one (an earlier session's, e.g. the answer to its last ``ABORT``), ignored.
    """

    def __init__(self, url: str, transport_options: Mapping[str, object] | None = None,
                 link_options: Mapping[str, object] | None = None, reconnect_timeout: float = 15.0,
                 reply_timeout: float = 5.0, connect_timeout: float | None = None,
                 transport_factory: Callable[[str], Transport] | None = None) -> None:
        for name, value in (("reconnect_timeout", reconnect_timeout), ("reply_timeout", reply_timeout),
                            ("connect_timeout", connect_timeout)):
            if value is not None and not (isinstance(value, (int, float)) and 0 < value < float("inf")):
                raise ValueError(f"{name}: {value!r} is not a positive number of seconds")
        self.url = url
        self.transport_options = dict(transport_options or {})
        self.link_options = dict(link_options or {})
        if connect_timeout is not None:
            interval = float(self.link_options.get("connect_interval", 0.25))  # type: ignore[arg-type]
            self.link_options.setdefault("connect_attempts", max(1, int(-(-connect_timeout // interval))))
        self.reconnect_timeout = reconnect_timeout
        self.reply_timeout = reply_timeout
        self.connect_timeout = connect_timeout
        self.transport_factory = transport_factory
        self.left_behind: int | None = None
        self.stale_events = 0
        # Held by the thread making requests (print_job holds it for the whole job); see
        # _exclusive. Re-entrant: print_job's own requests take it again.
        self._owner_lock = threading.RLock()
        self.transport: Transport | None = None
        self.link: Link | None = None
        self.identity: IdentifyReply | None = None
        self.last_status: Message | None = None
        self._inbox: queue.Queue = queue.Queue()
        self._resume_requested = threading.Event()
        self._abort_requested = threading.Event()
        self._run: _JobRun | None = None
        # The loss rate of the line, measured from the link's counters by every job of one
        # session: a job after the first starts with the bands the line has earned.
        self._line_loss = LossRateEstimator()

    # --- connection -------------------------------------------------------------------------

    @classmethod
    def connect(cls, url: str, **options: object) -> "Printer":
        """Open ``url``, open a link session and identify the printer.

        Keyword options are those of the constructor. Raises :class:`ConnectionLostError` if
        the printer cannot be reached, :class:`DeviceProtocolError` if it answers wrongly.
        """
        printer = cls(url, **options)  # type: ignore[arg-type]
        _warm_kernels()
        try:
            printer._open()
        except (TransportError, LinkFailed, TimeoutError, _Lost) as exc:
            printer.close()
            raise ConnectionLostError(f"cannot reach the printer at {url}: {exc}") from exc
        except BaseException:
            printer.close()
            raise
        return printer

    def _open(self) -> None:
        self._drop_link()
        if self.transport_factory is not None:
            self.transport = self.transport_factory(self.url)
        else:
            self.transport = open_transport(self.url, **self.transport_options)
        reset = getattr(self.transport, "reset_input", None)
        if reset is not None:
            reset()  # bytes an earlier session left in the tty buffer
        self._inbox = queue.Queue()
        # A new session counts from zero, and follows a failure: the prior again.
        self._line_loss = LossRateEstimator()
        self.link = Link(self.transport, role="host", on_message=self._inbox.put,
                         on_error=self._inbox.put, **self.link_options)  # type: ignore[arg-type]
        # Handshake first, polling in this thread; the background thread then takes over
        # (starting it first would begin a second handshake with a new nonce).
        handshake = self.reply_timeout if self.connect_timeout is None else self.connect_timeout
        self.link.connect(timeout=handshake + _HANDSHAKE_GRACE)
        self.link.start()
        self.identity = self._request(Identify(PROTOCOL_VERSION), (IdentifyReply,))
        if self.identity.protocol_version != PROTOCOL_VERSION:
            raise DeviceProtocolError(
                f"printer speaks protocol version {self.identity.protocol_version}, driver {PROTOCOL_VERSION}")
        log.info("connected to %s %s (%s)", self.identity.model, self.identity.serial, self.url)

    def _drop_link(self) -> None:
        link, transport = self.link, self.transport
        self.link = self.transport = None
        if link is not None:
            try:
                link.close()
            except Exception:  # a dead link may fail to say goodbye
                pass
        if transport is not None:
            transport.close()

    def close(self) -> None:
        """End the session and close the transport (idempotent)."""
        self._drop_link()

    def __enter__(self) -> "Printer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- requests ---------------------------------------------------------------------------

    @contextlib.contextmanager
    def _exclusive(self, what: str) -> Iterator[None]:
        """Hold the request lock for ``what``, or raise PrinterBusyError if another thread has it."""
        if not self._owner_lock.acquire(blocking=False):
            run = self._run
            doing = f"job {run.job_id}" if run is not None else "a request"
            raise PrinterBusyError(f"{what}: this Printer is running {doing} in another thread; "
                                   "one job or request at a time (read last_status instead)")
        try:
            yield
        finally:
            self._owner_lock.release()

    def _send(self, message: Message) -> None:
        """Send one message, handling device events while the window is full.

        Events handled here only update state (``_event``); requests they call for (resume,
        abort) are made by the job loop (``_service``), never from inside another request.
        """
        link = self.link
        if link is None:
            raise _Lost("not connected")
        while True:
            self._pump_events(0.0)
            try:
                link.send(message, timeout=_SEND_SLICE)
                return
            except TimeoutError:
                continue  # window full: the device is busy or paused
            except LinkFailed as exc:
                raise _Lost(str(exc)) from exc

    def _next_message(self, timeout: float) -> Message | None:
        interrupts.check()  # every wait of the driver for the device passes here
        try:
            item = self._inbox.get(timeout=timeout)
        except queue.Empty:
            link = self.link
            if link is not None and link.failure is not None:
                raise _Lost(str(link.failure)) from None
            return None
        if isinstance(item, ProtocolError):
            raise DeviceProtocolError(f"printer sent a malformed message: {item}")
        return item

    def _request(self, message: Message, replies: tuple[type, ...]) -> Message:
        """Send ``message`` and return the first reply of a type in ``replies`` (or ERROR).

        A reply that names a job (``JOB_STATE``, ``JOB_FAILED``, ``JOB_DONE``) must name the
        request's job; anything else arriving meanwhile is handled as an event.
        """
        job_id = getattr(message, "job_id", None)
        self._send(message)
        deadline = time.monotonic() + self.reply_timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DeviceProtocolError(f"no reply to {message.NAME} within {self.reply_timeout} s")
            reply = self._next_message(min(remaining, _EVENT_SLICE))
            if reply is None:
                continue
            if job_id is not None and isinstance(reply, (JobStateReply, JobFailed, JobDone)) \
                    and reply.job_id != job_id:
                self._event(reply)
                continue
            if isinstance(reply, replies) or isinstance(reply, ErrorReply) and reply.request_type == message.TYPE:
                if isinstance(reply, ErrorReply) and ErrorReply not in replies:
                    raise DeviceProtocolError(
                        f"printer answered {message.NAME} with ERROR {reply.error.name}: {reply.detail}")
                return reply
            self._event(reply)

    def _ask(self, what: str, message: Message, replies: tuple[type, ...]) -> Message:
        """A request outside a job: exclusive, and a lost link is ConnectionLostError."""
        with self._exclusive(what):
            try:
                return self._request(message, replies)
            except _Lost as exc:
                raise ConnectionLostError(f"{self.url}: {exc}") from exc

    def status(self) -> StatusReply:
        """Ask the printer for its status."""
        reply = self._ask("status", StatusQuery(), (StatusReply,))
        self.last_status = reply
        return reply  # type: ignore[return-value]

    def ink_levels(self) -> dict[str, int]:
        """Ink -> ribbon level in percent (255: unknown), asked afresh with IDENTIFY."""
        self.identity = self._ask("ink_levels", Identify(PROTOCOL_VERSION), (IdentifyReply,))  # type: ignore[assignment]
        return {slot.name: slot.level for slot in self.identity.inks}

    def current_job(self) -> JobStateReply | None:
        """The job the printer holds (receiving or paused), whoever sent it; None if none.

        ``STATUS_QUERY`` names the device's current job, ``JOB_QUERY`` gives its state and
        per-pass progress. A job a host left behind (a crash, a cable pulled for good, a
        ``print_job(..., abort_on_give_up=False)``) shows up here in a new session: resume it
        with :meth:`print_job` and the same ``job_id`` only if you still have its
        separations, else drop it with :meth:`abort_job`. Jobs already done or failed are
        not current (ask :meth:`job_state` for those).
        """
        status = self.status()
        if not status.job_id:
            return None
        state = self.job_state(status.job_id)
        return state if state.state in (JobState.RECEIVING, JobState.PAUSED) else None

    def job_state(self, job_id: int) -> JobStateReply:
        """``JOB_QUERY``: the device's state of ``job_id`` (``UNKNOWN`` if it never saw it)."""
        return self._ask("job_state", JobQuery(job_id), (JobStateReply,))  # type: ignore[return-value]

    def abort_job(self, job_id: int | None = None) -> JobFailed | None:
        """Abort ``job_id`` (default: the printer's current job) and wait for the device's answer.

        For a job another session left behind; the job :meth:`print_job` is running is
        aborted with :meth:`abort`. Returns the device's ``JOB_FAILED`` (code ``ABORTED``;
        for a job that had already ended, its own ``JOB_FAILED``, or code ``BAD_STATE`` if it
        printed), or None when there is no such job (no current job, or ``ERROR
        UNKNOWN_JOB``).

        Raises
        ------
        ConnectionLostError, DeviceProtocolError
        PrinterBusyError
            If :meth:`print_job` runs in another thread.
        """
        with self._exclusive("abort_job"):
            if job_id is None:
                current = self.current_job()
                if current is None:
                    return None
                job_id = current.job_id
            reply = self._ask("abort_job", Abort(job_id, ErrorCode.ABORTED), (JobFailed, ErrorReply))
        if isinstance(reply, ErrorReply):
            if reply.error == ErrorCode.UNKNOWN_JOB:
                return None
            raise DeviceProtocolError(f"printer answered ABORT of job {job_id} with ERROR "
                                      f"{reply.error.name}: {reply.detail}")
        if self.left_behind == job_id:
            self.left_behind = None
        return reply  # type: ignore[return-value]

    def resume(self) -> None:
        """Ask the running job to resume after a pause (any thread)."""
        self._resume_requested.set()

    def abort(self) -> None:
        """Ask the running job to stop (any thread); :meth:`print_job` then raises."""
        self._abort_requested.set()

    # --- events -----------------------------------------------------------------------------

    def _pump_events(self, timeout: float) -> None:
        """Handle every message waiting (waiting up to ``timeout`` for the first); no requests."""
        first = True
        while True:
            message = self._next_message(timeout if first else 0.0)
            first = False
            if message is None:
                break
            self._event(message)

    def _service(self, timeout: float) -> None:
        """The job loop's step: handle events, then make the requests they call for."""
        self._pump_events(timeout)
        self._act_on_requests()

    def _report(self, event: str, message: str = "", status: Message | None = None) -> None:
        run = self._run
        if run is None or run.progress is None:
            return
        p = run.packed
        run.progress(Progress(
            event, run.job_id, run.pass_index, len(p.inks),
            p.inks[min(run.pass_index, len(p.inks) - 1)], run.rows_sent, p.height,
            run.bytes_sent, p.byte_count, run.wire_bytes, status, message))

    def _event(self, m: Message) -> None:
        """An unsolicited message from the device."""
        run = self._run
        if isinstance(m, (StatusEvent, StatusReply)):
            self.last_status = m
            if run is None:
                return
            stopping = Condition(m.conditions) & _STOPPING
            names = "|".join(c.name for c in Condition if c and c in Condition(m.conditions)) or "none"
            if m.state == DeviceState.PAUSED:
                if not run.paused:
                    run.paused = True
                    run.pauses += 1
                    self._report("paused", f"printer paused: {names}", m)
                else:
                    self._report("status", f"printer paused, conditions: {names}", m)
                if not stopping:
                    wants = run.on_pause(m) if run.on_pause is not None else True
                    if wants:
                        self._resume_requested.set()
                elif run.on_pause is not None and run.on_pause(m):
                    self._resume_requested.set()
            elif m.state == DeviceState.PRINTING and run.paused:
                run.paused = False
                self._report("resumed", "printer resumed", m)
            else:
                self._report("status", f"printer {m.state.name.lower()}, conditions: {names}", m)
        elif isinstance(m, JobFailed):
            if run is not None and m.job_id == run.job_id:
                run.failed = m
            else:
                self._stale(m)
        elif isinstance(m, JobDone):
            if run is not None and m.job_id == run.job_id:
                run.done = m
            else:
                self._stale(m)
        elif isinstance(m, JobStateReply):
            self._stale(m)  # always awaited by _request: one arriving here answers a given-up request
        elif isinstance(m, ErrorReply):
            if m.request_type in (Abort.TYPE, JobQuery.TYPE, Resume.TYPE):
                # The answer to a request another session (or a given-up job) made: these
                # are always awaited by _request, so one arriving here is late.
                self._stale(m)
            elif run is not None and m.error in (ErrorCode.UNKNOWN_JOB, ErrorCode.JOB_LOST):
                run.lost = f"{m.error.name}: {m.detail}"
            else:
                raise DeviceProtocolError(f"printer sent ERROR {m.error.name} for message type "
                                          f"{m.request_type:#04x}: {m.detail}")
        else:
            raise DeviceProtocolError(f"printer sent {m.NAME}, which nothing asked for")

    def _stale(self, m: Message) -> None:
        # An earlier session's job ending (the device answers an ABORT whose host has gone,
        # or a job finishes after its host gave up): not this job's business, and not a
        # protocol violation by the device.
        self.stale_events += 1
        log.info("ignored %s of job %s, which is not running", m.NAME, getattr(m, "job_id", "?"))

    def _act_on_requests(self) -> None:
        run = self._run
        if run is None:
            return
        if self._abort_requested.is_set():
            self._abort_requested.clear()
            reply = self._request(Abort(run.job_id), (JobFailed,))
            if isinstance(reply, JobFailed):
                run.failed = reply
            return
        if self._resume_requested.is_set():
            self._resume_requested.clear()
            reply = self._request(Resume(run.job_id), (StatusReply,))
            if isinstance(reply, ErrorReply):
                # The condition is still there: stay paused, wait for the next event.
                self._report("status", f"cannot resume yet: {reply.error.name}")
            else:
                self._event(reply)

    def _check_run(self) -> None:
        run = self._run
        assert run is not None
        if run.failed is not None:
            raise JobFailedError(run.failed)
        if run.lost is not None:
            raise JobLostError(f"job {run.job_id}: the printer no longer knows it ({run.lost}); "
                               "no part of it may be assumed printed")

    # --- printing ---------------------------------------------------------------------------

    def _band_rows(self, stride: int, band_rows: int | None) -> int:
        assert self.link is not None and self.identity is not None
        limit = min(self.link.peer_max_payload, self.identity.max_payload_bytes) - BAND_HEADER_SIZE
        rows = min(limit // stride, 65535)
        if rows < 1:
            raise ValueError(f"a row of {stride} bytes does not fit the printer's "
                             f"{limit + BAND_HEADER_SIZE}-byte payload")
        return min(rows, band_rows) if band_rows else rows

    def _check_job(self, packed: PackedJob) -> None:
        ident = self.identity
        assert ident is not None
        loaded = {slot.name for slot in ident.inks}
        missing = [ink for ink in packed.inks if ink not in loaded]
        if missing:
            raise ValueError(f"separation ink {missing[0]!r} is not loaded in the printer "
                             f"(loaded: {', '.join(s.name for s in ident.inks)})")
        if packed.dpi != (ident.dpi_x, ident.dpi_y):
            raise ValueError(f"separation dpi {packed.dpi[0]}x{packed.dpi[1]} differs from the printer's "
                             f"{ident.dpi_x}x{ident.dpi_y}")
        if packed.width > ident.max_width:
            raise ValueError(f"separation width {packed.width} dots exceeds the printer's {ident.max_width}")
        if len(packed.inks) > 255:
            raise ValueError(f"{len(packed.inks)} passes: the protocol allows 255")

    def print_job(self, job: "SeparationFolder | PackedJob | str | os.PathLike",
                  progress: Callable[[Progress], None] | None = None,
                  on_pause: Callable[[Message], bool] | None = None, *,
                  band_rows: int | None = None, compress: bool = True,
                  job_id: int | None = None, timeout: float | None = None,
                  abort_on_give_up: bool = True) -> JobResult:
        """Print one job and return when the printer confirmed all of it.

        Parameters
        ----------
        job : SeparationFolder or path
            The separations, one pass per ink in print order.
        progress : callable, optional
            Called with a :class:`Progress` for each band and event.
        on_pause : callable, optional
            Called with the status each time it changes while the job is paused; return
            True to send RESUME. Default: resume as soon as no stopping condition is left.
            :meth:`resume` resumes from another thread.
        band_rows : int, optional
            Most rows per BAND (default: as many as fit the printer's payload).
        compress : bool
            PackBits bands that get smaller by it.
        job_id : int, optional
            Job id (random by default).
        timeout : float, optional
            Give up (abort) when the whole job takes longer.
        abort_on_give_up : bool
            When the call ends without the device having ended the job (``timeout``, an
            exception out of ``progress``, ``KeyboardInterrupt``, a protocol error), send
            ``ABORT`` and wait up to :data:`ABORT_WAIT` seconds for the device to confirm, so
            the printer is free for the next job. With False the job is left on the device,
            resumable by a later ``print_job`` with the same ``job_id`` (``JOB_BEGIN`` with
            identical fields is answered with its state). Either way, :attr:`left_behind`
            names the job if it may still be on the printer.

        Raises
        ------
        ValueError
            The job does not suit this printer (ink, dpi, width), or a plane is not 1-bit.
        JobRejectedError, JobFailedError (JobAbortedError, RibbonOutError, JamError, ...),
        JobLostError, ConnectionLostError, DeviceProtocolError
        PrinterBusyError
            Another thread is running a job or request on this Printer.
        TimeoutError
            ``timeout`` passed.
        """
        with self._exclusive("print_job"):
            return self._print_job(job, progress, on_pause, band_rows, compress, job_id, timeout,
                                   abort_on_give_up)

    def _print_job(self, job, progress, on_pause, band_rows, compress, job_id, timeout,
                   abort_on_give_up) -> JobResult:
        if timeout is not None and not (isinstance(timeout, (int, float)) and timeout > 0):
            raise ValueError(f"timeout: {timeout!r} is not a positive number of seconds")
        if self.link is None:
            raise ConnectionLostError(f"{self.url}: not connected")
        packed = job if isinstance(job, (PackedJob, GrowingJob)) else pack_job(job)
        self._check_job(packed)
        self.left_behind = None
        job_id = job_id if job_id is not None else (secrets.randbits(32) or 1)
        run = _JobRun(packed, job_id, progress, on_pause)
        self._run = run
        self._resume_requested.clear()
        self._abort_requested.clear()
        started = time.monotonic()
        deadline = None if timeout is None else started + timeout
        try:
            begin = JobBegin(job_id, packed.width, packed.height, packed.dpi[0], packed.dpi[1], packed.inks)
            run.begun = True
            reply = self._with_reconnect(lambda: self._request(begin, (JobStateReply, ErrorReply)), run, deadline)
            if isinstance(reply, ErrorReply):
                run.begun = False  # refused: the device does not hold it
                raise JobRejectedError(reply.error, reply.detail)
            self._report("begin", f"job {job_id}: {len(packed.inks)} passes of "
                                  f"{packed.width}x{packed.height} dots")
            start_pass, start_row, done = 0, 0, None
            if isinstance(reply, JobStateReply) and _held_before(reply):
                # The device already holds this job: the host restarted mid-job (the same
                # JOB_BEGIN again is answered with the job's state). Continue where the
                # device says, as after a reconnect; never print a pass twice.
                start_pass, start_row, done = self._with_reconnect_point(
                    lambda: self._continue(run, reply), run, deadline)
            while done is None:
                try:
                    self._stream(run, start_pass, start_row, band_rows, compress, deadline)
                    done = self._wait_done(run, deadline)
                except _Lost as exc:
                    start_pass, start_row, done = self._recover(run, str(exc), deadline)
            self._verify(run, done)
            seconds = time.monotonic() - started
            self._report("done", f"job {job_id} printed in {seconds:.2f} s")
            self._run = None
            try:
                levels = self.ink_levels()
            except (ConnectionLostError, DeviceProtocolError):
                levels = {}
            return JobResult(job_id, done.pass_count, done.rows, done.byte_count, done.crc32,
                             run.wire_bytes, seconds, run.reconnects, run.pauses, levels)
        except BaseException as exc:
            if run.begun and run.failed is None and run.done is None and run.lost is None \
                    and not isinstance(exc, (JobLostError, JobFailedError)):
                self.left_behind = run.job_id
                if abort_on_give_up:
                    self._give_up(run)
            raise
        finally:
            self._run = None

    def _give_up(self, run: _JobRun) -> None:
        """Abort a job this host stops sending, and wait (bounded) for the device to confirm.

        Runs while an exception (possibly KeyboardInterrupt) propagates, so it raises
        nothing of its own: a printer that cannot be told keeps the job, and
        :attr:`left_behind` says so. Messages other than the answer are dropped: the job is
        over for this host.
        """
        link = self.link
        if link is None or link.failure is not None:
            return
        deadline = time.monotonic() + ABORT_WAIT
        try:
            with interrupts.held():  # the interrupt that brought us here must not end the abort
                self._send_abort(link, run, deadline)
        except (DeviceError, TimeoutError, ValueError) as exc:
            log.info("could not abort job %d: %s", run.job_id, exc)

    def _send_abort(self, link: Link, run: _JobRun, deadline: float) -> None:
        """Send ``ABORT`` and wait until ``deadline`` for the device to confirm it."""
        link.send(Abort(run.job_id, ErrorCode.ABORTED), timeout=ABORT_WAIT)
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                m = self._inbox.get(timeout=min(remaining, _EVENT_SLICE))
            except queue.Empty:
                if link.failure is not None:
                    return
                continue
            if isinstance(m, (JobFailed, JobDone)) and m.job_id == run.job_id \
                    or isinstance(m, ErrorReply) and m.request_type == Abort.TYPE:
                # JOB_FAILED(ABORTED); UNKNOWN_JOB: it never began; JOB_DONE: printed after all.
                self.left_behind = None
                return

    def _with_reconnect(self, action: Callable[[], Message], run: _JobRun, deadline: float | None) -> Message:
        while True:
            try:
                return action()
            except _Lost as exc:
                self._reconnect(run, str(exc), deadline)

    def _stream(self, run: _JobRun, start_pass: int, start_row: int, band_rows: int | None,
                compress: bool, deadline: float | None) -> None:
        p = run.packed
        link = self.link
        assert link is not None
        sizer = BandSizer(self._band_rows(p.stride, band_rows), p.stride, link.peer_window,
                          estimator=self._line_loss)
        # The rate of the line is what the printer acknowledges: bytes written into the
        # operating system's buffers are not on the line yet (at the start they take a window
        # at once). It is known once the first frames in flight have all come back, which is
        # a few milliseconds on a pty or USB and a few frame times on a serial line.
        started = time.monotonic()
        at_start = link.stats_snapshot()
        frames_at_start = at_start.frames_acknowledged
        bytes_at_start = at_start.payload_bytes_acknowledged
        ready = p.rows_ready()
        for i in range(start_pass, len(p.inks)):
            run.pass_index = i
            first = start_row if i == start_pass else 0
            run.rows_sent = first
            self._send(PassBegin(run.job_id, i, p.inks[i]))
            self._report("pass", f"pass {i + 1}/{len(p.inks)}: {p.inks[i]}")
            plane = p.rows[i]
            y0 = first
            while y0 < p.height:
                self._act_on_requests()  # abort/resume asked for by events or other threads
                self._check_run()
                _check_deadline(deadline)
                elapsed = time.monotonic() - started
                stats = link.stats_snapshot()  # counters that agree (the link thread changes them)
                rate = ((stats.payload_bytes_acknowledged - bytes_at_start) / elapsed
                        if stats.frames_acknowledged - frames_at_start >= sizer.min_in_flight else None)
                y1 = min(p.height, y0 + sizer.update(stats.retransmissions, stats.data_transmissions,
                                                      stats.data_wire_bytes, rate))
                if ready < y1:  # a growing folder: send what is there, wait for the first row
                    ready = self._await_rows(run, y0 + 1, deadline)
                    y1 = min(y1, ready)
                raw = plane[y0:y1].tobytes()
                data, method = raw, Compression.NONE
                if compress:
                    encoded = packbits.encode(raw)
                    if len(encoded) < len(raw):
                        data, method = encoded, Compression.PACKBITS
                # Waiting here, not blocked in send: abort and resume go out meanwhile (on
                # the control lane, protocol.md 2.8).
                while link.connected and (link.in_flight >= sizer.in_flight or not link.data_window_open):
                    # Woken by the acknowledgement that makes room; device events are
                    # handled at least every _WINDOW_SLICE.
                    link.wait_for(lambda: not link.connected or (link.in_flight < sizer.in_flight
                                                                 and link.data_window_open), _WINDOW_SLICE)
                    self._service(0.0)
                    if link.failure is not None:
                        raise _Lost(str(link.failure))
                    _check_deadline(deadline)
                self._send(Band(run.job_id, i, y0, y1 - y0, method, data))
                run.rows_sent = y1
                run.bytes_sent += len(raw)
                run.wire_bytes += len(data)
                self._report("band")
                y0 = y1
            self._send(PassEnd(run.job_id, i, p.height, p.pass_crcs[i]))
            self._report("pass_end", f"pass {i + 1}/{len(p.inks)} sent")
        run.pass_index = len(p.inks) - 1
        self._send(JobEnd(run.job_id, len(p.inks), p.job_crc))
        self._report("waiting", "all passes sent; waiting for the printer to finish")

    def _await_rows(self, run: _JobRun, rows: int, deadline: float | None) -> int:
        """Wait until a growing job has ``rows`` rows, servicing the link; return what it has."""
        p = run.packed
        while (ready := p.rows_ready()) < rows:
            p.waiting()
            self._service(_ROWS_SLICE)  # acknowledgements, events, abort and resume
            link = self.link
            if link is None or link.failure is not None:
                raise _Lost(str(link.failure) if link is not None else "not connected")
            self._check_run()
            _check_deadline(deadline)
        return ready

    def _wait_done(self, run: _JobRun, deadline: float | None) -> JobDone:
        while run.done is None:
            self._check_run()
            _check_deadline(deadline)
            self._service(_EVENT_SLICE)
        return run.done

    def _verify(self, run: _JobRun, done: JobDone) -> None:
        p = run.packed
        expected = (len(p.inks), p.height * len(p.inks), p.byte_count, p.job_crc)
        got = (done.pass_count, done.rows, done.byte_count, done.crc32)
        if got != expected:
            raise DeviceProtocolError(
                f"printer confirmed job {run.job_id} with passes/rows/bytes/crc {got[:3]}/{got[3]:08x}, "
                f"sent {expected[:3]}/{expected[3]:08x}")

    def _reconnect(self, run: _JobRun, reason: str, deadline: float | None) -> None:
        run.reconnects += 1
        self._report("reconnecting", f"connection lost ({reason}); reconnecting")
        log.info("connection lost: %s", reason)
        give_up = time.monotonic() + self.reconnect_timeout
        if deadline is not None:
            give_up = min(give_up, deadline)
        last: Exception | None = None
        while time.monotonic() < give_up:
            try:
                self._open()
                self._report("reconnected", "reconnected")
                return
            except (TransportError, LinkFailed, TimeoutError, _Lost, DeviceProtocolError) as exc:
                last = exc
                self._drop_link()
                interrupts.check()
                time.sleep(_RECONNECT_PAUSE)
        self._drop_link()
        if deadline is not None and time.monotonic() >= deadline and give_up == deadline:
            # The job's own timeout ended the attempts, not reconnect_timeout.
            raise TimeoutError(f"print_job: timed out while reconnecting to {self.url} "
                               f"(connection lost: {reason})")
        raise ConnectionLostError(
            f"lost the printer at {self.url} during job {run.job_id} and could not reconnect within "
            f"{self.reconnect_timeout:g} s ({last or reason}); the printer may still hold the job: "
            f"query job {run.job_id} when it is back")

    def _recover(self, run: _JobRun, reason: str, deadline: float | None) -> tuple[int, int, JobDone | None]:
        """Reconnect and find where to resume: (pass, row, JOB_DONE if already printed)."""
        while True:
            self._reconnect(run, reason, deadline)
            try:
                state = self._request(JobQuery(run.job_id), (JobStateReply,))
                assert isinstance(state, JobStateReply)
                if state.state == JobState.UNKNOWN:
                    raise JobLostError(f"job {run.job_id}: the printer lost it (restarted?) after "
                                       f"the connection dropped; no part of it may be assumed printed")
                return self._continue(run, state)
            except _Lost as exc:
                reason = str(exc)

    def _with_reconnect_point(self, action: Callable[[], tuple[int, int, JobDone | None]], run: _JobRun,
                              deadline: float | None) -> tuple[int, int, JobDone | None]:
        try:
            return action()
        except _Lost as exc:
            return self._recover(run, str(exc), deadline)

    def _continue(self, run: _JobRun, state: JobStateReply) -> tuple[int, int, JobDone | None]:
        """Where to go on with a job the device holds in ``state``: (pass, row, JOB_DONE if printed)."""
        if state.state in (JobState.FAILED, JobState.DONE):
            self._await_rows(run, run.packed.height, None)  # JOB_END carries the job's CRC
        if state.state == JobState.FAILED:
            reply = self._request(JobEnd(run.job_id, len(run.packed.inks), run.packed.job_crc),
                                  (JobFailed, JobDone))
            if isinstance(reply, JobFailed):
                raise JobFailedError(reply)
            raise DeviceProtocolError(f"JOB_STATE said FAILED, JOB_END got {reply.NAME}")
        if state.state == JobState.DONE:
            reply = self._request(JobEnd(run.job_id, len(run.packed.inks), run.packed.job_crc),
                                  (JobDone, JobFailed))
            if isinstance(reply, JobFailed):
                raise JobFailedError(reply)
            return len(run.packed.inks), 0, reply  # type: ignore[return-value]
        point = self._resume_point(run, state)
        # The status events of the dead session may be lost (paper reloaded while
        # the cable was out): ask afresh, so a paused job whose condition has
        # cleared is resumed rather than waited on forever.
        self._event(self._request(StatusQuery(), (StatusReply,)))
        return point + (None,)

    def _resume_point(self, run: _JobRun, state: JobStateReply) -> tuple[int, int]:
        p = run.packed
        if len(state.passes) != len(p.inks):
            raise DeviceProtocolError(f"JOB_STATE lists {len(state.passes)} passes, the job has {len(p.inks)}")
        for i, progress in enumerate(state.passes):
            if progress.rows > p.height:
                raise DeviceProtocolError(f"JOB_STATE pass {i}: {progress.rows} rows of {p.height}")
            if not progress.ended:
                # Bytes already counted for rows the device holds are not sent again.
                run.bytes_sent = p.stride * (p.height * i + progress.rows)
                if state.state == JobState.PAUSED:
                    run.paused = True
                return i, progress.rows
        run.bytes_sent = p.byte_count
        return len(p.inks), 0


def _held_before(reply: JobStateReply) -> bool:
    """Whether a JOB_BEGIN reply shows a job the device had before (not a fresh one)."""
    return reply.state != JobState.RECEIVING or any(p.rows or p.ended for p in reply.passes)


def _check_deadline(deadline: float | None) -> None:
    if deadline is not None and time.monotonic() > deadline:
        raise TimeoutError("print_job: timed out")

