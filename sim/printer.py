"""The simulated printer: device model and job state machine behind a device-role Link.

It implements the device side of ``docs/protocol.md`` from the spec: identify, status and
events, jobs received pass by pass and band by band with their CRCs checked, per-pass
progress for JOB_QUERY, RESUME after a pause, ABORT, and JOB_DONE only once every pass has
been printed. The model has one ribbon per physical ink whose level falls with the dots
printed, a paper supply, a print head that takes ``row_time`` seconds per row, and a print
buffer of ``buffer_bytes``; faults (``sim.faults``) are injected on request.

What it printed is recorded as a separation folder (``halftone.folder``) per job, with a PNG
preview (``sim.render``), so a test can compare it bit for bit with what the host sent.
"""

from __future__ import annotations

import logging
import threading
import time
import zlib
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.link import LINK_VERSION, Lane, Link, LinkFailed
from devices.messages import (
    PROTOCOL_VERSION, Abort, Band, Compression, Condition, DeviceState, ErrorCode,
    ErrorReply, Identify, IdentifyReply, InkSlot, JobBegin, JobDone, JobEnd, JobFailed, JobQuery,
    JobState, JobStateReply, Message, PassBegin, PassEnd, PassProgress, ProtocolError, Resume,
    StatusEvent, StatusQuery, StatusReply,
)
from devices.transport import Transport
from halftone.folder import PHYSICAL_INKS, replacing_folder, write_separations

from .faults import DelayedTransport, FaultAt, Faults, LineFaultTransport
from .render import write_png

__all__ = ["SimConfig", "SimPass", "SimJob", "SimPrinter", "DEFAULT_INKS"]

log = logging.getLogger("sim.printer")

#: Physical inks loaded by default: the reference printer's (``halftone.folder.PHYSICAL_INKS``).
DEFAULT_INKS = PHYSICAL_INKS
# Finished jobs remembered for JOB_QUERY and repeated JOB_END (their rows are dropped).
_KEPT_JOBS = 64
_STOPPING = Condition.PAPER_OUT | Condition.RIBBON_OUT | Condition.JAM | Condition.COVER_OPEN
#: What the operator's service (``reload=``, SIGUSR1) clears.
_SERVICED = Condition.PAPER_OUT | Condition.JAM | Condition.COVER_OPEN
_CONDITION_CODE = {
    Condition.PAPER_OUT: ErrorCode.PAPER_OUT, Condition.RIBBON_OUT: ErrorCode.RIBBON_OUT,
    Condition.JAM: ErrorCode.JAM, Condition.COVER_OPEN: ErrorCode.COVER_OPEN,
}


@dataclass(frozen=True)
class SimConfig:
    """A simulated printer's hardware.

    Attributes
    ----------
    inks : tuple of str
        Physical inks loaded, in slot order.
    dpi : (int, int)
        Resolution; jobs must match it.
    max_width : int
        Widest row in dots.
    ribbon_dots : int
        Capacity of each ribbon in dots (``Faults.ribbon_dots`` overrides per ink).
    ribbon_low : float
        Level (fraction) under which RIBBON_LOW is reported.
    sheets : int
        Sheets in the tray; a reload refills it to this.
    row_time : float
        Print-head time per row, seconds (0: instantaneous).
    buffer_bytes : int
        Print buffer: received rows not yet printed beyond this stop the link (window 0).
    window, max_payload : int
        Link receive window (frames) and largest payload accepted.
    link_version : int
        Highest link protocol version spoken (1: a device from before the control lane and
        SACK, ``python -m sim serve --link-version 1``).
    control_window : int
        Receive window of the control lane (link version 2), frames.
    model, serial, firmware : str
        IDENTIFY_REPLY strings.
    record : Path, optional
        Folder to record each job into (``job-<id>/``, a separation folder with ``page.png``).
    """

    inks: tuple[str, ...] = DEFAULT_INKS
    dpi: tuple[int, int] = (600, 600)
    max_width: int = 10_200
    ribbon_dots: int = 10**12
    ribbon_low: float = 0.1
    sheets: int = 100
    row_time: float = 0.0
    buffer_bytes: int = 64 << 20
    window: int = 32
    max_payload: int = 32768
    link_version: int = LINK_VERSION
    control_window: int = 4
    model: str = "printerd-sim"
    serial: str = "SIM0001"
    firmware: str = "sim-1"
    record: Path | None = None


@dataclass
class SimPass:
    """Receive and print progress of one pass."""

    ink: str
    rows: int = 0          # received contiguously from row 0
    crc: int = 0           # running CRC-32 of the received packed rows
    ended: bool = False    # PASS_END verified
    printed: int = 0       # rows printed


@dataclass
class SimJob:
    """A job as the printer holds it (survives link sessions, not a restart)."""

    begin: JobBegin
    passes: list[SimPass]
    rows: np.ndarray                    # (passes, height, stride) uint8, packed rows received
    state: JobState = JobState.RECEIVING
    error: ErrorCode = ErrorCode.OK
    job_crc: int = 0
    byte_count: int = 0
    end_verified: bool = False
    failed: JobFailed | None = None
    done: JobDone | None = None
    sheet_loaded: bool = False

    @property
    def stride(self) -> int:
        return (self.begin.width + 7) // 8

    def release_rows(self) -> None:
        """Forget the row data of a finished job (its progress and totals stay for JOB_QUERY)."""
        self.rows = np.zeros(self.rows.shape[:1] + (0, self.stride), dtype=np.uint8)

    def progress(self) -> tuple[PassProgress, ...]:
        return tuple(PassProgress(p.rows, int(p.ended)) for p in self.passes)

    def current_pass(self) -> int:
        """Index of the first pass not yet ended (== pass count when all ended)."""
        for i, p in enumerate(self.passes):
            if not p.ended:
                return i
        return len(self.passes)


class _Disconnect(Exception):
    """Raised inside message handling to end the session as a simulated cable pull."""


class SimPrinter:
    """The device model. Serve it on a transport with :meth:`serve` (one session at a time).

    Parameters
    ----------
    config : SimConfig
        Hardware.
    faults : Faults
        What to inject.
    """

    def __init__(self, config: SimConfig = SimConfig(), faults: Faults = Faults()) -> None:
        self.config = config
        self.faults = faults
        capacity = {ink: faults.ribbon_dots.get(ink, config.ribbon_dots) for ink in config.inks}
        unknown = sorted(set(faults.ribbon_dots) - set(config.inks))
        if unknown:
            raise ValueError(f"fault ribbon={unknown[0]}:...: ink not loaded ({', '.join(config.inks)})")
        self.ribbon_capacity = capacity
        self.ribbon_left = dict(capacity)
        self.sheets = config.sheets
        self.jobs: dict[int, SimJob] = {}
        self.job: SimJob | None = None            # the job in progress (not DONE/FAILED)
        self.state = DeviceState.IDLE
        self.conditions = Condition.NONE
        self.error = ErrorCode.OK
        self.paused_job = False
        self.print_queue: deque[tuple[int, int, int]] = deque()  # (pass, first_row, rows)
        self.buffered = 0
        self.recorded: list[Path] = []
        self._fired: set[str] = set()
        self._service_at: float | None = None
        self._service_requested = threading.Event()
        self._link: Link | None = None
        self._lane = Lane.DATA  # the lane of the request being handled
        self._head_free_at = 0.0  # when the print head has printed its current band
        self._lock = threading.RLock()
        self.sessions = 0

    # --- operator ---------------------------------------------------------------------------

    def service(self) -> None:
        """The operator reloads paper, clears a jam and closes the cover (thread- and signal-safe)."""
        self._service_requested.set()

    # --- serving ----------------------------------------------------------------------------

    def serve(self, transport: Transport, stop: threading.Event) -> str:
        """Run one link session on ``transport`` until ``stop`` is set or the line goes.

        Returns
        -------
        str
            ``"stopped"``, ``"closed"`` (the transport failed) or ``"disconnect"`` (a
            simulated cable pull: the caller should drop the transport and offer a new one).
            The transport is not closed here.
        """
        wire: Transport = transport
        delayed = None
        if self.faults.line_faults:
            wire = LineFaultTransport(wire, self.faults)
        if self.faults.slow_ack:
            delayed = wire = DelayedTransport(wire, self.faults.slow_ack)
        link = Link(wire, role="device", window=self.config.window,
                    max_payload=self.config.max_payload, keepalive=None,
                    version=self.config.link_version, control_window=self.config.control_window,
                    on_connect=self._on_connect)
        self._link = link
        link.start()
        try:
            while not stop.is_set():
                self._timers()
                printed = self._print_step()
                # The control lane is read even when the print buffer is full: ABORT, RESUME
                # and STATUS_QUERY never wait behind bands (protocol.md 2.8). Messages are
                # handled while the head prints (a band's print time is not a pause).
                lanes = (Lane.CONTROL, Lane.DATA) if self._accepting() else (Lane.CONTROL,)
                if printed:
                    wait = 0.0
                elif self.print_queue and not self.paused_job:
                    wait = min(0.05, max(0.0, self._head_free_at - time.monotonic()))
                else:
                    wait = 0.01 if len(lanes) == 1 else 0.05
                try:
                    lane, message = link.receive_from(timeout=wait, lanes=lanes)
                except TimeoutError:
                    continue
                except ProtocolError as exc:
                    self._reply(ErrorReply(exc.code, exc.request_type, str(exc)[:255]))
                    continue
                except LinkFailed:
                    return "closed"
                # What the device sends while handling a request travels on the request's lane.
                self._lane = lane
                try:
                    self._handle(message)
                except _Disconnect:
                    return "disconnect"
                finally:
                    self._lane = Lane.DATA
            return "stopped"
        finally:
            self._link = None
            link.close()
            if delayed is not None:
                delayed.stop()

    def _on_connect(self) -> None:
        self.sessions += 1
        log.info("host connected (session %d)", self.sessions)

    def _accepting(self) -> bool:
        # With a control lane (link version 2) RESUME and ABORT overtake bands, so a full
        # print buffer closes the data window even while paused. Without one (version 1)
        # the printer keeps accepting data beyond its buffer while paused: a RESUME or
        # ABORT must never be stuck behind bands in a zero window.
        link = self._link
        if self.paused_job and not (link is not None and link.control_lane):
            return True
        return self.buffered < self.config.buffer_bytes

    def _reply(self, message: Message) -> None:
        link = self._link
        if link is None:
            return
        try:
            link.send(message, timeout=2.0, lane=self._lane)
        except (LinkFailed, TimeoutError) as exc:
            # No session: the host learns the outcome by JOB_QUERY after reconnecting.
            log.info("could not send %s: %s", message.NAME, exc)

    # --- status -----------------------------------------------------------------------------

    def status_fields(self) -> dict:
        job = self.job
        return dict(state=self.state, job_id=job.begin.job_id if job else 0,
                    pass_index=min(job.current_pass(), 255) if job else 0,
                    pass_count=len(job.passes) if job else 0,
                    conditions=self.conditions, error=self.error)

    def _set_status(self, state: DeviceState | None = None, conditions: Condition | None = None,
                    error: ErrorCode | None = None) -> None:
        before = (self.state, self.conditions, self.error)
        if state is not None:
            self.state = state
        if conditions is not None:
            self.conditions = conditions
        if error is not None:
            self.error = error
        if (self.state, self.conditions, self.error) != before:
            log.info("status %s conditions %s", self.state.name, self.conditions)
            self._reply(StatusEvent(**self.status_fields()))

    def _ink_level(self, ink: str) -> int:
        cap = self.ribbon_capacity[ink]
        return 255 if cap <= 0 else int(round(100 * self.ribbon_left[ink] / cap))

    def identify_reply(self, version: int = PROTOCOL_VERSION) -> IdentifyReply:
        c = self.config
        return IdentifyReply(
            protocol_version=min(version, PROTOCOL_VERSION), model=c.model, serial=c.serial,
            firmware=c.firmware, dpi_x=c.dpi[0], dpi_y=c.dpi[1], max_width=c.max_width,
            rx_window=c.window, max_payload=c.max_payload % 32768,
            inks=tuple(InkSlot(ink, self._ink_level(ink)) for ink in c.inks))

    # --- faults and timers ------------------------------------------------------------------

    def _due(self, name: str, at: FaultAt | None, pass_index: int, first_row: int, end_row: int) -> bool:
        """Whether one-shot fault ``name`` fires on the band of rows first_row..end_row-1."""
        if at is None or name in self._fired or at.pass_index != pass_index:
            return False
        if not first_row <= at.row < end_row:
            return False
        self._fired.add(name)
        log.info("fault: %s at pass %d row %d", name.replace("_", "-"), pass_index, at.row)
        return True

    def _timers(self) -> None:
        now = time.monotonic()
        serviced = self._service_requested.is_set() or (
            self._service_at is not None and now >= self._service_at)
        if serviced and self.conditions & _SERVICED:
            self._service_requested.clear()
            self._service_at = None
            if self.conditions & Condition.PAPER_OUT:
                self.sheets = self.config.sheets
            log.info("operator: paper reloaded, jam cleared, cover closed")
            state = DeviceState.PAUSED if self.paused_job else DeviceState.IDLE
            self._set_status(state, self.conditions & ~_SERVICED, ErrorCode.OK)
        elif serviced:
            self._service_requested.clear()
            self._service_at = None

    def _stop_for(self, condition: Condition) -> None:
        """A condition that stops the print head: pause the job."""
        self.paused_job = True
        if self.job is not None:
            self.job.state = JobState.PAUSED
        if self.faults.reload_after is not None and condition & _SERVICED:
            self._service_at = time.monotonic() + self.faults.reload_after
        self._set_status(DeviceState.PAUSED, self.conditions | condition)

    # --- printing ---------------------------------------------------------------------------

    def _print_step(self) -> bool:
        """Print one queued band if the head may run; True if it printed anything."""
        job = self.job
        if job is None or self.paused_job or not self.print_queue:
            self._maybe_finish()
            return False
        if time.monotonic() < self._head_free_at:
            return False  # the head is still printing the band before
        p, first, count = self.print_queue[0]
        ink = job.passes[p].ink
        if self._due("cover_open", self.faults.cover_open, p, first, first + count):
            # The head stops before this band; the sheet stays in the printer.
            self._stop_for(Condition.COVER_OPEN)
            return False
        if self._due("paper_out", self.faults.paper_out, p, first, first + count):
            # The tray runs empty as the sheet is re-fed for this pass: the sheet is lost.
            self.sheets = 0
            job.sheet_loaded = False
        if not job.sheet_loaded:
            if self.sheets <= 0:
                self._stop_for(Condition.PAPER_OUT)
                return False
            self.sheets -= 1
            job.sheet_loaded = True
        if self._due("jam", self.faults.jam, p, first, first + count):
            self._fail(job, ErrorCode.JAM, p, self.faults.jam.row, "paper jam: the sheet is lost")  # type: ignore[union-attr]
            self.conditions |= Condition.JAM
            if self.faults.reload_after is not None:
                self._service_at = time.monotonic() + self.faults.reload_after
            self._set_status(DeviceState.ERROR, self.conditions, ErrorCode.JAM)
            return False
        rows = job.rows[p, first:first + count]
        dots_per_row = np.bitwise_count(rows).sum(axis=1, dtype=np.int64)
        left = self.ribbon_left[ink]
        if int(dots_per_row.sum()) > left:
            # The ribbon runs out inside this band: print up to the row that exhausts it.
            cum = np.cumsum(dots_per_row)
            ok = int(np.searchsorted(cum, left, side="right"))
            job.passes[p].printed = first + ok
            self.ribbon_left[ink] = left - (int(cum[ok - 1]) if ok else 0)
            self._fail(job, ErrorCode.RIBBON_OUT, p, first + ok, f"{ink} ribbon ran out at row {first + ok}")
            self._set_status(DeviceState.ERROR, self.conditions | Condition.RIBBON_OUT, ErrorCode.RIBBON_OUT)
            return False
        if self.config.row_time:
            # The head is busy for the band's print time; the serving loop goes on handling
            # messages meanwhile (an ABORT stops the job; what is printed is kept as is).
            self._head_free_at = time.monotonic() + self.config.row_time * count
        self.ribbon_left[ink] = left - int(dots_per_row.sum())
        job.passes[p].printed = first + count
        self.print_queue.popleft()
        self.buffered -= rows.nbytes
        cap = self.ribbon_capacity[ink]
        if cap and self.ribbon_left[ink] < self.config.ribbon_low * cap and not self.conditions & Condition.RIBBON_LOW:
            self._set_status(conditions=self.conditions | Condition.RIBBON_LOW)
        self._maybe_finish()
        return True

    def _maybe_finish(self) -> None:
        job = self.job
        if job is None or not job.end_verified or self.print_queue:
            return
        if time.monotonic() < self._head_free_at:
            return  # the last band is still being printed
        if any(p.printed < job.begin.height for p in job.passes):
            return
        job.state = JobState.DONE
        job.done = JobDone(job.begin.job_id, len(job.passes), job.begin.height * len(job.passes),
                           job.byte_count, job.job_crc)
        self._record(job, complete=True)  # before JOB_DONE: the host may look at once
        job.release_rows()
        self.job = None
        log.info("job %d done", job.begin.job_id)
        self._reply(job.done)
        self._set_status(DeviceState.IDLE)

    def _fail(self, job: SimJob, error: ErrorCode, pass_index: int, row: int, detail: str) -> None:
        job.state = JobState.FAILED
        job.error = error
        job.failed = JobFailed(job.begin.job_id, error, min(pass_index, 255), row,
                               sum(p.ended for p in job.passes),
                               sum(p.rows for p in job.passes), job.byte_count, detail[:255])
        if self.job is job:
            self.job = None
            self.print_queue.clear()
            self.buffered = 0
            self.paused_job = False
        log.info("job %d failed: %s (%s)", job.begin.job_id, error.name, detail)
        self._record(job, complete=False)
        job.release_rows()
        self._reply(job.failed)

    def _record(self, job: SimJob, complete: bool) -> None:
        folder = self.config.record
        if folder is None:
            return
        b = job.begin
        planes = {}
        for i, p in enumerate(job.passes):
            printed = np.zeros_like(job.rows[i])
            printed[: p.printed] = job.rows[i, : p.printed]
            planes[p.ink] = np.unpackbits(printed, axis=1, count=b.width).astype(bool)
        name = f"job-{b.job_id}" if complete else f"job-{b.job_id}-failed"
        metadata = {"job_id": b.job_id, "status": "done" if complete else "failed",
                    "printer": self.config.model, "serial": self.config.serial}
        if not complete:
            metadata["error"] = job.error.name
            metadata["rows_printed"] = {p.ink: p.printed for p in job.passes}
        out = Path(folder) / name
        try:
            # Whole or not at all; a previous recording of that name is replaced, a folder
            # of someone else's is refused (OutputError) and left as it was.
            with replacing_folder(out) as new:
                write_separations(planes, new, dpi=(b.dpi_x, b.dpi_y),
                                  print_order=[p.ink for p in job.passes], metadata=metadata)
                write_png(new / "page.png", planes, [p.ink for p in job.passes])
        except (OSError, ValueError) as exc:
            detail = f"{exc.filename}: {exc.strerror}" if isinstance(exc, OSError) and exc.filename else exc
            log.error("recording job %d failed: %s", b.job_id, detail)
            return
        self.recorded.append(out)

    # --- messages ---------------------------------------------------------------------------

    def _handle(self, m: Message) -> None:
        handler = _HANDLERS.get(type(m))
        if handler is None:
            self._reply(ErrorReply(ErrorCode.BAD_STATE, m.TYPE, f"{m.NAME} is not a host request"))
            return
        getattr(self, handler)(m)

    def _on_identify(self, m: Identify) -> None:
        if m.protocol_version < 1:
            self._reply(ErrorReply(ErrorCode.UNSUPPORTED_VERSION, m.TYPE,
                                   f"host speaks version {m.protocol_version}, device 1"))
            return
        self._reply(self.identify_reply(m.protocol_version))

    def _on_status(self, m: StatusQuery) -> None:
        self._reply(StatusReply(**self.status_fields()))

    def _job_state(self, job_id: int) -> JobStateReply:
        job = self.jobs.get(job_id)
        if job is None:
            return JobStateReply(job_id, JobState.UNKNOWN)
        return JobStateReply(job_id, job.state, job.error, job.progress())

    def _on_job_begin(self, m: JobBegin) -> None:
        c = self.config
        current = self.job
        if current is not None:
            if current.begin == m:
                self._reply(self._job_state(m.job_id))
            else:
                self._reply(ErrorReply(ErrorCode.BUSY, m.TYPE, f"job {current.begin.job_id} in progress"))
            return
        problem = None
        if m.job_id == 0 or m.width == 0 or m.height == 0 or not m.passes:
            problem = (ErrorCode.MALFORMED, "job_id, width, height and passes must be non-zero")
        elif m.job_id in self.jobs:
            old = self.jobs[m.job_id]
            if old.begin == m:
                self._reply(self._job_state(m.job_id))
                return
            problem = (ErrorCode.BUSY, f"job id {m.job_id} already used")
        elif m.width > c.max_width:
            problem = (ErrorCode.TOO_WIDE, f"width {m.width} > max_width {c.max_width}")
        elif (m.dpi_x, m.dpi_y) != tuple(c.dpi):
            problem = (ErrorCode.BAD_RESOLUTION, f"{m.dpi_x}x{m.dpi_y} dpi, device prints {c.dpi[0]}x{c.dpi[1]}")
        elif any(ink not in c.inks for ink in m.passes):
            missing = next(ink for ink in m.passes if ink not in c.inks)
            problem = (ErrorCode.UNKNOWN_INK, f"ink {missing!r} not loaded")
        elif len(set(m.passes)) != len(m.passes):
            problem = (ErrorCode.MALFORMED, "an ink appears twice in passes")
        if problem is not None:
            self._reply(ErrorReply(problem[0], m.TYPE, problem[1]))
            return
        stride = (m.width + 7) // 8
        try:
            rows = np.zeros((len(m.passes), m.height, stride), dtype=np.uint8)
        except MemoryError:
            # A valid JOB_BEGIN (height is any u32) must not kill the device: refuse it.
            self._reply(ErrorReply(ErrorCode.INTERNAL, m.TYPE,
                                   f"cannot hold {len(m.passes)} passes of {m.height} rows of "
                                   f"{stride} bytes"))
            return
        job = SimJob(m, [SimPass(ink) for ink in m.passes], rows)
        self.jobs[m.job_id] = job
        while len(self.jobs) > _KEPT_JOBS:  # JOB_QUERY answers for recent jobs only
            del self.jobs[next(iter(self.jobs))]
        self.job = job
        self.print_queue.clear()
        self.buffered = 0
        self.paused_job = False
        log.info("job %d begins: %dx%d, passes %s", m.job_id, m.width, m.height, ",".join(m.passes))
        self._reply(self._job_state(m.job_id))
        self._set_status(DeviceState.PRINTING, error=ErrorCode.OK)

    def _job_for(self, m: Message, job_id: int) -> SimJob | None:
        """The in-progress job a pass/band message names; None (handled) otherwise."""
        job = self.job
        if job is not None and job.begin.job_id == job_id:
            return job
        old = self.jobs.get(job_id)
        if old is not None and old.state == JobState.FAILED:
            return None  # after JOB_FAILED the rest of the job is discarded silently
        if old is not None and old.state == JobState.DONE:
            return None  # a retransmission after the job printed: nothing to do
        self._reply(ErrorReply(ErrorCode.UNKNOWN_JOB, m.TYPE, f"no job {job_id} in progress"))
        return None

    def _on_pass_begin(self, m: PassBegin) -> None:
        job = self._job_for(m, m.job_id)
        if job is None:
            return
        expected = job.current_pass()
        if m.pass_index != expected or m.pass_index >= len(job.passes):
            self._fail(job, ErrorCode.BAD_PASS, m.pass_index, 0,
                       f"PASS_BEGIN {m.pass_index}, expected pass {expected}")
        elif job.passes[m.pass_index].ink != m.ink:
            self._fail(job, ErrorCode.BAD_PASS, m.pass_index, 0,
                       f"pass {m.pass_index} is {job.passes[m.pass_index].ink!r}, not {m.ink!r}")

    def _on_band(self, m: Band) -> None:
        job = self._job_for(m, m.job_id)
        if job is None:
            return
        b = job.begin
        if m.pass_index != job.current_pass():
            self._fail(job, ErrorCode.BAD_PASS, m.pass_index, m.first_row,
                       f"BAND for pass {m.pass_index}, pass in progress is {job.current_pass()}")
            return
        sp = job.passes[m.pass_index]
        if m.first_row != sp.rows or m.row_count < 1 or m.first_row + m.row_count > b.height:
            self._fail(job, ErrorCode.BAD_BAND, m.pass_index, m.first_row,
                       f"BAND rows {m.first_row}+{m.row_count}: expected first_row {sp.rows}, height {b.height}")
            return
        if m.compression not in (Compression.NONE, Compression.PACKBITS):
            self._fail(job, ErrorCode.UNSUPPORTED_COMPRESSION, m.pass_index, m.first_row,
                       f"compression {int(m.compression)}")
            return
        try:
            data = m.rows_data(b.width)
        except ProtocolError as exc:
            code = ErrorCode.DECOMPRESSION_FAILED if m.compression == Compression.PACKBITS else ErrorCode.BAD_BAND
            self._fail(job, code, m.pass_index, m.first_row, str(exc))
            return
        rows = np.frombuffer(data, dtype=np.uint8).reshape(m.row_count, job.stride)
        pad = job.stride * 8 - b.width
        if pad and np.any(rows[:, -1] & ((1 << pad) - 1)):
            self._fail(job, ErrorCode.BAD_BAND, m.pass_index, m.first_row, "padding bits after the last dot are set")
            return
        before = sp.rows
        job.rows[m.pass_index, m.first_row:m.first_row + m.row_count] = rows
        sp.rows += m.row_count
        sp.crc = zlib.crc32(data, sp.crc)
        job.job_crc = zlib.crc32(data, job.job_crc)
        job.byte_count += len(data)
        self.print_queue.append((m.pass_index, m.first_row, m.row_count))
        self.buffered += len(data)
        for name, at in (("disconnect", self.faults.disconnect), ("restart", self.faults.restart)):
            if self._due(name, at, m.pass_index, before, sp.rows):
                if name == "restart":
                    self._restart()
                raise _Disconnect()

    def _restart(self) -> None:
        """Power cycle: every job and the print buffer are lost; ribbons and paper stay."""
        self.jobs.clear()
        self.job = None
        self.print_queue.clear()
        self.buffered = 0
        self.paused_job = False
        self.state = DeviceState.IDLE
        self.conditions &= ~_STOPPING
        self.error = ErrorCode.OK

    def _on_pass_end(self, m: PassEnd) -> None:
        job = self._job_for(m, m.job_id)
        if job is None:
            return
        if m.pass_index != job.current_pass():
            self._fail(job, ErrorCode.BAD_PASS, m.pass_index, 0,
                       f"PASS_END for pass {m.pass_index}, pass in progress is {job.current_pass()}")
            return
        sp = job.passes[m.pass_index]
        if m.rows != job.begin.height or sp.rows != job.begin.height:
            self._fail(job, ErrorCode.INCOMPLETE, m.pass_index, sp.rows,
                       f"PASS_END after {sp.rows} of {job.begin.height} rows (host says {m.rows})")
        elif m.crc32 != sp.crc:
            self._fail(job, ErrorCode.PASS_CRC_MISMATCH, m.pass_index, sp.rows,
                       f"pass CRC host {m.crc32:08x}, device {sp.crc:08x}")
        else:
            sp.ended = True

    def _on_job_end(self, m: JobEnd) -> None:
        old = self.jobs.get(m.job_id)
        if old is not None and old.failed is not None:
            self._reply(old.failed)
            return
        if old is not None and old.done is not None:
            self._reply(old.done)
            return
        job = self._job_for(m, m.job_id)
        if job is None:
            return
        if m.pass_count != len(job.passes) or not all(p.ended for p in job.passes):
            self._fail(job, ErrorCode.INCOMPLETE, job.current_pass(), 0,
                       f"JOB_END with {sum(p.ended for p in job.passes)} of {len(job.passes)} passes ended")
        elif m.crc32 != job.job_crc:
            self._fail(job, ErrorCode.JOB_CRC_MISMATCH, len(job.passes), 0,
                       f"job CRC host {m.crc32:08x}, device {job.job_crc:08x}")
        else:
            job.end_verified = True
            self._maybe_finish()

    def _on_abort(self, m: Abort) -> None:
        job = self.jobs.get(m.job_id)
        if job is None:
            self._reply(ErrorReply(ErrorCode.UNKNOWN_JOB, m.TYPE, f"no job {m.job_id}"))
        elif job.failed is not None or job.done is not None:
            self._reply(job.failed or JobFailed(m.job_id, ErrorCode.BAD_STATE, detail="job already printed"))
        else:
            self._fail(job, ErrorCode.ABORTED, job.current_pass(), 0, f"aborted by the host ({m.reason.name})")
            self._set_status(DeviceState.IDLE, self.conditions & ~_STOPPING, ErrorCode.OK)

    def _on_resume(self, m: Resume) -> None:
        job = self.job
        if job is None or job.begin.job_id != m.job_id:
            self._reply(ErrorReply(ErrorCode.UNKNOWN_JOB, m.TYPE, f"no job {m.job_id} in progress"))
            return
        stopping = self.conditions & _STOPPING
        if stopping:
            code = next(c for f, c in _CONDITION_CODE.items() if stopping & f)
            self._reply(ErrorReply(code, m.TYPE, f"cannot resume: {code.name} still present"))
            return
        if self.paused_job:
            self.paused_job = False
            job.state = JobState.RECEIVING
            log.info("job %d resumed", m.job_id)
            self._set_status(DeviceState.PRINTING)
        self._reply(StatusReply(**self.status_fields()))

    def _on_job_query(self, m: JobQuery) -> None:
        self._reply(self._job_state(m.job_id))


# Method names, not functions, so that a subclass (a test's misbehaving printer) overrides.
_HANDLERS = {
    Identify: "_on_identify",
    StatusQuery: "_on_status",
    JobBegin: "_on_job_begin",
    PassBegin: "_on_pass_begin",
    Band: "_on_band",
    PassEnd: "_on_pass_end",
    JobEnd: "_on_job_end",
    Abort: "_on_abort",
    Resume: "_on_resume",
    JobQuery: "_on_job_query",
}

